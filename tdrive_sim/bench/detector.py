"""`tdrive bench detector`: the stage detector, its learned peer and the plain threshold classifier.

Each run is a closed loop of `run_scene` (the `StageDetector` drives the controller); the readings
its detector was given are kept (`closed_loop`), and `ThresholdClassifier` and the learned peer
(`tdrive_sim.bench.learned`) classify the very same readings. Training runs (`plan`): the shipped
scenes at noise seeds 1-3 and `envelope.tuning_cases()`; the learned peer is fitted on them alone.
Held out: `envelope.held_out_cases(200)` and noise seeds 11-20 (prototype) and 11 (other scenes); a
held-out case counts for the targets when a constant preload of `FEASIBILITY_PRELOADS` deploys it.
Scores per run (`score`): accuracy, recall per regime, signed change-time error (negative: early),
chatter, accuracy against the truth re-labelled at other step shares (`STEP_SHARES`), cost per
sample. Targets: stage detector accuracy >= 0.97 and median |error| <= 20 ms on every feasible
held-out run; exit 1 otherwise. The runs go through `tdrive_sim.sweep.run_cases`. `--quick`: a
handful of 8 s runs, feasibility not checked. docs/bench/detector.md says the rest.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
import pickle
import tempfile
from pathlib import Path

import numpy as np

from tdrive_sim.bench.common import check_out_dir, default_out_dir, machine_info, output_options, progress
from tdrive_sim.bench.report_common import machine_section
from tdrive_sim.cli import UsageError

NAME = 'detector'
ACCURACY_TARGET = 0.97
DELAY_TARGET_MS = 20.0
TRAINING_SEEDS = (1, 2, 3)
HELD_OUT_SEEDS = tuple(range(11, 21))
OTHER_SCENE_SEEDS = (11,)
SEED_SCENE = 'prototype'
HELD_OUT_COUNT = 200
STEP_SHARES = (0.01, 0.03, 0.05, 0.10)
"""Truth step shares the accuracy is also scored at (the plant's own: 3 %)."""
QUICK_DURATION = 8.0
QUICK_CASES = 2
DETECTORS = ('stage_detector', 'learned', 'threshold')
TITLES = {'stage_detector': 'stage detector', 'learned': 'learned', 'threshold': 'threshold'}
TRAINING_ROWS_PER_RUN = 2000
"""Rows of each training run the learned peer is fitted on (evenly spaced: neighbours are alike)."""
STREAM_SAMPLES = 100
"""Samples of each run the learned peer's streaming cost is measured on."""
_STEADY, _TRANSITIONAL = 3, 4
_MODEL = None
"""(path, model): the learned peer a worker process loaded (`_model`)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--quick', action='store_true',
                        help=f'a handful of runs of {QUICK_DURATION:g} s of sim time, feasibility not checked')
    parser.add_argument('--jobs', type=int, default=None,
                        help='worker processes of the runs (default: the usable cores, at most 2)')
    parser.add_argument('--feasibility', type=Path, default=None, metavar='TABLE',
                        help="`tdrive bench control`'s envelope results (out/bench/control_envelope_held-out.parquet):"
                             ' the feasibility of the cases it has, instead of constant-preload runs here')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of detector.md and detector.json (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE',
                        help='also write the summary dict to FILE')


# ---------------------------------------------------------------------------------------------------
# Scores


def regime_changes(regimes: np.ndarray) -> int:
    """Regime changes in a sequence of regime indices."""
    return int(np.count_nonzero(np.diff(np.asarray(regimes)))) if len(regimes) > 1 else 0


def change_errors(true: np.ndarray, detected: np.ndarray, t: np.ndarray) -> list[dict]:
    """Every true regime change and the detector's signed change-time error.

    The error is the time of the detector's switch to the new true regime less the true change's:
    negative when the detector already reported it (its switch, no earlier than the start of the
    previous true stretch), positive when it reports it later, before the next true change; None
    (missed) when it never does.

    Parameters
    ----------
    true, detected : numpy.ndarray
        Regime indices per sample.
    t : numpy.ndarray
        Sample stamps (s).

    Returns
    -------
    list of dict
        t_s, from, to, error_s (None if missed), stretch_s (length of the new true stretch).

    """
    true, detected, t = np.asarray(true), np.asarray(detected), np.asarray(t, dtype=float)
    starts = np.flatnonzero(np.diff(true)) + 1
    bounds = [0, *starts.tolist(), true.size]
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    out = []
    for j, i in enumerate(starts):
        previous, end, target = bounds[j], bounds[j + 2], true[i]
        if detected[i] == target:
            other = np.flatnonzero(detected[previous:i] != target)
            error = float(t[previous + other[-1] + 1 if other.size else previous] - t[i])
        else:
            hits = np.flatnonzero(detected[i:end] == target)
            error = float(t[i + hits[0]] - t[i]) if hits.size else None
        out.append({'t_s': float(t[i]), 'from': int(true[i - 1]), 'to': int(target), 'error_s': error,
                    'stretch_s': float(t[end - 1] - t[i]) + period})
    return out


def error_stats(errors_ms: list[float]) -> dict:
    """Median signed and absolute error (ms), p90 of the absolute, early and late shares."""
    e = np.asarray(errors_ms, dtype=float)
    if not e.size:
        return {'error_median_ms': None, 'error_abs_median_ms': None, 'error_abs_p90_ms': None,
                'early_share': None, 'late_share': None}
    return {'error_median_ms': float(np.median(e)), 'error_abs_median_ms': float(np.median(np.abs(e))),
            'error_abs_p90_ms': float(np.percentile(np.abs(e), 90)),
            'early_share': float(np.mean(e < 0.0)), 'late_share': float(np.mean(e > 0.0))}


def relabel(true: np.ndarray, step_fraction: np.ndarray, share: float) -> np.ndarray:
    """The truth with the step decision at another share: steady and transitional samples re-decided
    on `step_fraction > share` (the truth's last test); unloaded, static and sliding ones kept."""
    true = np.asarray(true, dtype=int)
    rolling = (true == _STEADY) | (true == _TRANSITIONAL)
    return np.where(rolling, np.where(np.asarray(step_fraction) > share, _TRANSITIONAL, _STEADY), true)


def score(true, detected, t, step_fraction=None) -> dict:
    """Accuracy, confusion, recall, change-time errors and chatter of one detector on one run.

    Parameters
    ----------
    true, detected : numpy.ndarray
        Regime indices per sample.
    t : numpy.ndarray
        Sample stamps (s).
    step_fraction : numpy.ndarray, optional
        The truth's step share per sample; with it, the accuracy at every `STEP_SHARES`.

    Returns
    -------
    dict
        See the module docstring; `errors_ms` and `confusion` are for pooling over runs.

    """
    from tdrive_control.model.regimes import REGIMES
    true, detected = np.asarray(true, dtype=int), np.asarray(detected, dtype=int)
    n = len(REGIMES)
    confusion = np.zeros((n, n), dtype=int)
    np.add.at(confusion, (true, detected), 1)
    changes = change_errors(true, detected, t)
    errors = [c['error_s'] * 1e3 for c in changes if c['error_s'] is not None]
    out = {
        'samples': int(true.size),
        'accuracy': float(np.mean(true == detected)) if true.size else 0.0,
        'recall': {regime.value: (float(confusion[k, k] / confusion[k].sum()) if confusion[k].sum() else None)
                   for k, regime in enumerate(REGIMES)},
        'true_changes': len(changes),
        'published_changes': regime_changes(detected),
        'missed_changes': len(changes) - len(errors),
        **error_stats(errors),
        'errors_ms': [round(e, 6) for e in errors],
        'confusion': confusion.tolist(),
    }
    if step_fraction is not None:
        out['accuracy_by_share'] = {f'{share:g}': float(np.mean(relabel(true, step_fraction, share) == detected))
                                    if true.size else 0.0 for share in STEP_SHARES}
    return out


def meets_targets(result: dict) -> bool:
    """Accuracy and the median |change-time error| of one detector on one run within the targets."""
    error = result['error_abs_median_ms']
    return result['accuracy'] >= ACCURACY_TARGET and (error is None or error <= DELAY_TARGET_MS)


def aggregate(results: list[dict], detector: str) -> dict:
    """One detector over runs: accuracy min and mean, pooled recall, errors, chatter and cost."""
    scored = [r for r in results if detector in r]
    if not scored:
        return {}
    from tdrive_control.model.regimes import REGIMES
    d = [r[detector] for r in scored]
    confusion = np.sum([x['confusion'] for x in d], axis=0)
    errors = [e for x in d for e in x['errors_ms']]
    worst = min(scored, key=lambda r: r[detector]['accuracy'])
    true_changes = sum(x['true_changes'] for x in d)
    out = {
        'runs': len(d),
        'accuracy_min': worst[detector]['accuracy'], 'accuracy_min_run': worst['label'],
        'accuracy_mean': float(np.mean([x['accuracy'] for x in d])),
        'runs_meeting_targets': sum(meets_targets(x) for x in d),
        'recall': {regime.value: (float(confusion[k, k] / confusion[k].sum()) if confusion[k].sum() else None)
                   for k, regime in enumerate(REGIMES)},
        'true_changes': true_changes, 'published_changes': sum(x['published_changes'] for x in d),
        'missed_changes': sum(x['missed_changes'] for x in d),
        **error_stats(errors),
        'us_per_sample': float(np.median([x['us_per_sample'] for x in d])),
        'confusion': confusion.tolist(),
    }
    out['chatter'] = out['published_changes'] / true_changes if true_changes else None
    if all('accuracy_by_share' in x for x in d):
        out['accuracy_by_share'] = {share: {'min': min(x['accuracy_by_share'][share] for x in d),
                                            'mean': float(np.mean([x['accuracy_by_share'][share] for x in d]))}
                                    for share in d[0]['accuracy_by_share']}
    return out


def split_overlap(training: list[dict], held_out: list[dict]) -> list[str]:
    """Keys of the cases that are in both lists (none, or the split is broken)."""
    return sorted({c['key'] for c in training} & {c['key'] for c in held_out})


# ---------------------------------------------------------------------------------------------------
# Runs


def _spec(group: str, kind: str, label: str, scene: str, overrides, values: dict | None = None) -> dict:
    from tdrive_sim.envelope import Case
    overrides = list(overrides)
    return {'group': group, 'kind': kind, 'label': label, 'scene': scene, 'overrides': overrides,
            'key': Case(scene, tuple(overrides)).key, 'values': dict(values or {})}


def _shortened(overrides, quick: bool) -> list[str]:
    if not quick:
        return list(overrides)
    return [o for o in overrides if not o.startswith('duration=')] + [f'duration={QUICK_DURATION:g}']


def plan(quick: bool) -> tuple[list[dict], list[dict]]:
    """The training runs and the held-out runs (module docstring); `quick` keeps a few, shortened."""
    from tdrive_sim.envelope import held_out_cases, tuning_cases
    from tdrive_sim.scene import available_scenes
    scenes = available_scenes()
    training = [_spec('training', 'shipped', f'{name} seed {seed}', name,
                      _shortened([f'sensors.seed={seed}'], quick))
                for name in scenes for seed in (TRAINING_SEEDS[:1] if quick else TRAINING_SEEDS)]
    tuning = tuning_cases()[:QUICK_CASES] if quick else tuning_cases()
    training += [_spec('training', 'envelope', f'tuning {k} ({case.scene}, {case.values["rate"]:g} Hz)',
                       case.scene, _shortened(case.overrides, quick), case.values) for k, case in enumerate(tuning)]
    cases = held_out_cases(HELD_OUT_COUNT)
    held_out = [_spec('held_out', 'envelope', f'held-out {k} ({case.scene}, {case.values["rate"]:g} Hz)',
                      case.scene, _shortened(case.overrides, quick), case.values)
                for k, case in enumerate(cases[:QUICK_CASES] if quick else cases)]
    seeds = [(SEED_SCENE, seed) for seed in (HELD_OUT_SEEDS[:1] if quick else HELD_OUT_SEEDS)]
    if not quick:
        seeds += [(name, seed) for name in scenes if name != SEED_SCENE for seed in OTHER_SCENE_SEEDS]
    held_out += [_spec('held_out', 'shipped', f'{name} seed {seed}', name,
                       _shortened([f'sensors.seed={seed}'], quick)) for name, seed in seeds]
    return training, held_out


def closed_loop(scene):
    """`run_scene` with its `StageDetector` recording every reading it is given and the time its
    updates take; (summary, record, readings, s per sample)."""
    from unittest import mock

    from tdrive_control.detector import StageDetector
    from tdrive_sim import offline
    loops: list[StageDetector] = []

    class Recording(StageDetector):
        def __init__(self, params=None):
            super().__init__(params)
            self.readings, self.seconds = [], 0.0
            loops.append(self)

        def update(self, reading):
            started = time.perf_counter()
            detection = super().update(reading)
            self.seconds += time.perf_counter() - started
            self.readings.append(reading)
            return detection

    with mock.patch.object(offline, 'StageDetector', Recording):
        summary, record = offline.run_scene(scene)
    detector = loops[0]
    return summary, record, detector.readings, detector.seconds / max(len(detector.readings), 1)


def classify(detector, readings) -> tuple[np.ndarray, float]:
    """Regime indices of every reading; wall time per sample (s)."""
    regimes = np.zeros(len(readings), dtype=int)
    started = time.perf_counter()
    for k, reading in enumerate(readings):
        regimes[k] = detector.update(reading).regime.index
    return regimes, (time.perf_counter() - started) / max(len(readings), 1)


def streaming_cost(model, rows: np.ndarray, wheel_radius: float) -> float:
    """Wall time per sample (s) of the learned peer run one sample at a time on `rows`."""
    from tdrive_sim.bench.learned import LearnedDetector
    detector = LearnedDetector(model, wheel_radius)
    started = time.perf_counter()
    for row in rows:
        detector.update(float(row[0]), row)
    return (time.perf_counter() - started) / max(len(rows), 1)


def learned_result(model, t, rows, true, share, wheel_radius: float) -> dict:
    """The learned peer on one run (batch prediction, causal features) and its streaming cost."""
    from tdrive_sim.bench.learned import batch_features, predict
    started = time.perf_counter()
    detected = predict(model, batch_features(t, rows, wheel_radius))
    batch = (time.perf_counter() - started) / max(len(t), 1)
    cost = streaming_cost(model, rows[:STREAM_SAMPLES], wheel_radius)
    return {**score(true, detected, t, share), 'us_per_sample': cost * 1e6,
            'us_per_sample_batch': batch * 1e6}


def known_feasibility(table: str, key: str) -> dict | None:
    """The case's feasibility from `tdrive bench control`'s envelope results (its Parquet table), or
    None when the table has no finished row for `key`."""
    if not table or not Path(table).is_file():
        return None
    from tdrive_sim.sweep import read_results
    row = next((r for r in read_results(table) if r.get('key') == key and r.get('status') == 'ok'), None)
    if row is None:
        return None
    if row.get('feasible_at_N'):
        return {'feasible': True, 'reason': f'a constant {row["feasible_at_N"]:g} N deploys it (tdrive bench control)'}
    return {'feasible': False, 'reason': f'no constant preload deploys it: {row["infeasible_reason"]} '
                                         '(tdrive bench control)'}


def feasibility(scene_name: str, overrides: list[str]) -> dict:
    """Whether a constant preload of `FEASIBILITY_PRELOADS` deploys the case, and why (not)."""
    from tdrive_sim.envelope import FEASIBILITY_PRELOADS
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene
    tried = []
    for preload in FEASIBILITY_PRELOADS:
        status = run_scene(load_scene(scene_name, overrides), constant_preload=preload)[0]['status']
        if status == 'deployed':
            return {'feasible': True, 'reason': f'a constant {preload:g} N deploys it'}
        tried.append(f'{preload:g} N {status}')
    return {'feasible': False, 'reason': 'no constant preload deploys it: ' + ', '.join(tried)}


def _model(path: str):
    """The fitted learned peer pickled at `path`, loaded once per process."""
    global _MODEL
    if _MODEL is None or _MODEL[0] != path:
        import pickle
        with open(path, 'rb') as file:
            _MODEL = (path, pickle.load(file))
    return _MODEL[1]


def evaluate(spec: dict, check_feasibility: bool = False, keep_arrays: bool = False, model_path: str = '',
             feasibility_table: str = '') -> dict:
    """One run: the loop and the detectors scored on its readings (the learned one when `model_path`
    names the fitted peer's pickle); with `keep_arrays`, its readings, truth and step shares too. The
    feasibility comes from `feasibility_table` when it has the case, else from constant-preload runs."""
    from tdrive_sim.baselines import ThresholdClassifier, ThresholdParams
    from tdrive_sim.offline import detector_params
    from tdrive_sim.scene import load_scene
    started = time.perf_counter()
    scene = load_scene(spec['scene'], spec['overrides'])
    summary, record, readings, per_sample = closed_loop(scene)
    n = len(readings)
    t, true, share = record.t, np.asarray(record.true_regime, dtype=int), record.columns['step_fraction']
    out = {**spec, 'status': summary['status'], 'rate_hz': scene.run.rate, 'sim_time_s': summary['sim_time_s'],
           'samples': n, 'readings_match_run': bool(n == t.size and np.allclose([r.stamp for r in readings], t)),
           'relabel_matches_truth': bool(np.array_equal(relabel(true, share, 0.03), true))}
    params = detector_params(scene)
    out['stage_detector'] = {**score(true, record.detected_regime, t, share), 'us_per_sample': per_sample * 1e6}
    shared = ('wheel_radius', 'contact_modulus', 'contact_on', 'moving_on')
    plain = ThresholdParams(**{name: getattr(params, name) for name in shared})
    regimes, per_sample = classify(ThresholdClassifier(plain), readings)
    out['threshold'] = {**score(true, regimes, t, share), 'us_per_sample': per_sample * 1e6}
    rows = np.array([(r.stamp, r.axial_velocity, r.wheel_velocity, r.arm_angle, r.embedment, r.preload)
                     for r in readings]).reshape(n, 6)
    if model_path:
        from threadpoolctl import threadpool_limits
        with threadpool_limits(1):  # one sample at a time: threads only add their start-up
            out['learned'] = learned_result(_model(model_path), t, rows, true, share, params.wheel_radius)
    if keep_arrays:
        out['_arrays'] = {'t': t, 'rows': rows, 'true': true, 'share': share, 'wheel_radius': params.wheel_radius}
    if check_feasibility and scene.run.control == 'open-loop':
        out.update({'feasible': None, 'reason': "open loop: the scene's thrust profile, no preload to choose"})
    elif check_feasibility:
        out.update(known_feasibility(feasibility_table, spec['key']) or feasibility(spec['scene'], spec['overrides']))
    else:
        out.update({'feasible': None, 'reason': 'not checked (--quick)' if spec['group'] == 'held_out'
                    else 'training run'})
    out['wall_time_s'] = time.perf_counter() - started
    return out


def evaluate_case(case: dict) -> dict:
    """`evaluate` of a sweep case: the run's spec with `evaluate`'s options as fields."""
    options = ('check_feasibility', 'keep_arrays', 'model_path', 'feasibility_table')
    return evaluate({k: v for k, v in case.items() if k not in options}, **{k: case[k] for k in options})


def run_all(specs: list[dict], jobs: int, label: str, **options) -> list[dict]:
    """`evaluate` of every spec through the sweep engine (`jobs` worker processes), in the order of
    `specs`; a run that raised is its spec with the sweep's `message` and no scores."""
    from tdrive_sim.sweep import run_cases

    def show(state) -> None:
        if state.done == 0 or state.done % 10 == 0 or state.remaining == 0:
            progress(NAME, f'{label}: {state.line()}')

    rows = run_cases(evaluate_case, [{**spec, **options} for spec in specs], workers=jobs, progress=show)
    for row in rows:
        if 'stage_detector' not in row:
            progress(NAME, f'{label}: {row["label"]} failed: {row["message"]}')
    return [{k: v for k, v in row.items() if k not in ('worker', *options)} for row in rows]


def fit_learned(training: list[dict]):
    """The learned peer fitted on the training runs' rows (cross-validated over the runs)."""
    from tdrive_sim.bench.learned import batch_features, fit
    features, labels, groups = [], [], []
    for r in training:
        a = r['_arrays']
        x = batch_features(a['t'], a['rows'], a['wheel_radius'])
        stride = max(1, math.ceil(len(x) / TRAINING_ROWS_PER_RUN))
        features.append(x[::stride])
        labels.append(a['true'][::stride])
        groups += [r['key']] * len(x[::stride])
    return fit(np.concatenate(features), np.concatenate(labels), np.asarray(groups))


# ---------------------------------------------------------------------------------------------------
# Report


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench detector']
    if args.quick:
        parts.append('--quick')
    if args.jobs is not None:
        parts.append(f'--jobs {args.jobs}')
    if args.feasibility is not None:
        parts.append(f'--feasibility {args.feasibility}')
    parts += output_options(args)
    return ' '.join(parts)


def _f(value, spec: str = '.4f', none: str = '-') -> str:
    return none if value is None else format(value, spec)


def _pct(value) -> str:
    return _f(None if value is None else 100.0 * value, '.0f') + (' %' if value is not None else '')


SIDE_BY_SIDE = (
    ('runs', lambda a: str(a['runs'])),
    ('accuracy, min', lambda a: _f(a['accuracy_min'])),
    ('accuracy, mean', lambda a: _f(a['accuracy_mean'])),
    ('runs meeting both targets', lambda a: str(a['runs_meeting_targets'])),
    *((f'recall {name}', (lambda a, name=name: _f(a['recall'][name], '.3f')))
      for name in ('unloaded', 'static', 'sliding', 'steady_rolling', 'transitional_rolling')),
    ('change-time error, median (ms, signed)', lambda a: _f(a['error_median_ms'], '.1f')),
    ('change-time error, median of abs (ms)', lambda a: _f(a['error_abs_median_ms'], '.1f')),
    ('change-time error, p90 of abs (ms)', lambda a: _f(a['error_abs_p90_ms'], '.0f')),
    ('early / late share of changes', lambda a: f'{_pct(a["early_share"])} / {_pct(a["late_share"])}'),
    ('changes missed / true', lambda a: f'{a["missed_changes"]} / {a["true_changes"]}'),
    ('chatter: published / true changes',
     lambda a: f'{a["published_changes"]} / {a["true_changes"]} ({_f(a["chatter"], ".2f")})'),
    ('cost per sample (us, streaming)', lambda a: _f(a['us_per_sample'], '.1f')),
)


def _side_by_side(agg: dict, groups: tuple[str, ...]) -> list[str]:
    head = ['| | ' + ' | '.join(f'{GROUP_TITLES[g]}: {TITLES[d]}' for g in groups for d in DETECTORS) + ' |',
            '|---|' + '---|' * (len(groups) * len(DETECTORS))]

    def row(name: str, cell) -> str:
        cells = (cell(agg[g][d]) if agg[g].get(d) else '-' for g in groups for d in DETECTORS)
        return f'| {name} | ' + ' | '.join(cells) + ' |'
    return head + [row(name, cell) for name, cell in SIDE_BY_SIDE]


GROUP_TITLES = {'training': 'training', 'held_out': 'held out, all', 'held_out_feasible': 'held out'}


def _share_table(agg: dict, groups: tuple[str, ...]) -> list[str]:
    lines = ['| truth step share | ' + ' | '.join(f'{GROUP_TITLES[g]}: {TITLES[d]} min / mean' for g in groups
                                                  for d in DETECTORS) + ' |',
             '|---|' + '---|' * (len(groups) * len(DETECTORS))]
    for share in (f'{s:g}' for s in STEP_SHARES):
        cells = []
        for g in groups:
            for d in DETECTORS:
                a = agg[g].get(d, {}).get('accuracy_by_share', {}).get(share)
                cells.append(f'{a["min"]:.4f} / {a["mean"]:.4f}' if a else '-')
        lines.append(f'| {100 * float(share):g} %{" (the plant)" if share == "0.03" else ""} | '
                     + ' | '.join(cells) + ' |')
    return lines


def _axis_table(runs: list[dict]) -> list[str]:
    """Mean accuracy of each detector over the held-out envelope cases, split at each axis's median."""
    from tdrive_sim.envelope import AXES
    cases = [r for r in runs if r['kind'] == 'envelope' and 'learned' in r]
    if not cases:
        return []
    lines = ['| axis | cases | ' + ' | '.join(TITLES[d] for d in DETECTORS) + ' | learned more accurate |',
             '|---|---|' + '---|' * (len(DETECTORS) + 1)]

    def row(name: str, members: list[dict]) -> str:
        means = ' | '.join(f'{np.mean([m[d]["accuracy"] for m in members]):.4f}' for d in DETECTORS)
        wins = sum(m['learned']['accuracy'] > m['stage_detector']['accuracy'] for m in members)
        return f'| {name} | {len(members)} | {means} | {wins} |'

    for scene in sorted({r['scene'] for r in cases}):
        lines.append(row(f'scene {scene}', [r for r in cases if r['scene'] == scene]))
    for rate in sorted({r['values']['rate'] for r in cases}):
        lines.append(row(f'rate {rate:g} Hz', [r for r in cases if r['values']['rate'] == rate]))
    for axis in AXES:
        values = np.array([r['values'][axis.name] for r in cases])
        middle = float(np.median(values))
        unit = 'x' if axis.factor else ''
        lines.append(row(f'{axis.name} <= {middle:.3g}{unit}', [r for r, v in zip(cases, values) if v <= middle]))
        lines.append(row(f'{axis.name} > {middle:.3g}{unit}', [r for r, v in zip(cases, values) if v > middle]))
    return lines


def _run_row(r: dict) -> str:
    cells = ' | '.join(_f(r[d]['accuracy']) if d in r else '-' for d in DETECTORS)
    errors = ' / '.join(_f(r[d]['error_abs_median_ms'], '.0f') if d in r else '-' for d in DETECTORS[:2])
    chatter = ' / '.join(f'{r[d]["published_changes"]}' if d in r else '-' for d in DETECTORS)
    feasible = {True: 'yes', False: '**no**', None: 'open loop' if r['reason'].startswith('open') else '-'}[
        r['feasible']]
    return (f'| {r["label"]} | `{r["key"]}` | {r["status"]} | {feasible} | {cells} | {errors} | '
            f'{chatter} / {r["stage_detector"]["true_changes"]} |')


RUN_HEAD = ['| run | key | status | feasible | accuracy: stage detector | learned | threshold '
            '| median abs error ms: stage / learned | changes published: stage / learned / threshold / true |',
            '|---|---|---|---|---|---|---|---|---|']


def _method(summary: dict) -> list[str]:
    learned = summary['learned']
    return [
        'Each run is the closed loop of `run_scene` (plant, noisy sensors, `StageDetector`, the preload '
        'controller on the detected regime). The readings the loop\'s detector was given are kept, and the '
        '`ThresholdClassifier` and the learned peer classify the very same readings. Scores are per sample '
        'against the plant\'s ground truth.',
        '',
        '- **Split.** Training: the shipped scenes at noise seeds 1-3 and the envelope\'s tuning draws '
        f'(`tuning_cases()`, seed {summary["split"]["tuning_seed"]}); the stage detector\'s thresholds and the '
        'learned peer (fit and hyperparameters) come from these alone. Held out: '
        f'`held_out_cases({HELD_OUT_COUNT})` (seed {summary["split"]["held_out_seed"]}) and noise seeds 11-20 '
        'of the prototype, 11 of every other scene. Both lists, with scene, overrides and key, are in '
        'detector.json (`split`); no key is in both, and the learned peer was fitted on the training keys only.',
        '- **Feasible.** A held-out case counts for the targets when a constant preload of 60, 80 or 100 N '
        '(`run_scene(..., constant_preload=P)`, tried in that order; taken from `tdrive bench control`\'s '
        'envelope results with `--feasibility` where they have the case) deploys it (an open-loop scene, whose '
        'thrust is its own profile, counts as it is); the others are listed with the reason and scored, but '
        'out of the targets ("held out, all" includes them).',
        '- **Change-time error.** For each true regime change: the time of the detector\'s switch to the new '
        'regime less the truth\'s. Negative when it had already switched (no earlier than the start of the '
        'previous true stretch), positive when it switches later (before the next true change), *missed* '
        'when it never does. Early and late shares are of the changes it reported; the rest were on the sample.',
        '- **Chatter.** Regime changes published against true changes.',
        '- **Truth step share.** The truth calls rolling transitional when more than 3 % of the contact '
        'force is off one flat stretch of wall; the table re-labels the steady and transitional samples at '
        '1, 5 and 10 % (from the recorded `step_fraction`) with no detector retuned or refitted.',
        f'- **Learned peer** (`tdrive_sim/bench/learned.py`): scikit-learn\'s HistGradientBoostingClassifier '
        f'on {len(learned["features"])} causal features of the detector\'s inputs (axial speed, wheel surface '
        'speed, arm angle, embedment, preload and the slip speed: each raw, its exponential means over 5 and '
        '20 ms and their changes over 10 and 20 ms; in seconds, so every rate shares them), labels the '
        f'truth\'s regimes, {learned["rows"]} rows ({TRAINING_ROWS_PER_RUN} evenly spaced per training run), '
        f'hyperparameters by {learned["folds"]}-fold GroupKFold over the training runs: '
        + ', '.join(f'`{k}={v}`' for k, v in learned['params'].items() if k in learned['grid']) + '. '
        'Its cost is one `predict` per sample as a node would run it (a batch over the run costs '
        f'{_f(summary["learned_batch_us"], ".1f")} us per sample).',
    ]


def markdown(summary: dict) -> str:
    machine, agg, runs = summary['machine'], summary['aggregate'], summary['runs']
    held = [r for r in runs if r['group'] == 'held_out']
    mark = {True: 'met', False: '**NOT met**'}
    lines = ['# Stage detector against a learned peer and the threshold classifier', '',
             f'Made by `{summary["command"]}` on {machine["date"]}'
             + (f' (quick: {QUICK_DURATION:g} s per run, a few runs, feasibility not checked).'
                if summary['quick'] else '.'), '', *_method(summary), '',
             '## Side by side', '',
             f'Training runs ({agg["training"]["stage_detector"]["runs"]}), the held-out runs in the targets '
             f'({agg["held_out_feasible"].get("stage_detector", {}).get("runs", 0)}: feasible, or open loop) and '
             f'every held-out run ({agg["held_out"]["stage_detector"]["runs"]}):', '',
             *_side_by_side(agg, ('training', 'held_out_feasible', 'held_out')), '',
             '## Accuracy against the truth\'s step share', '',
             'Min / mean accuracy over the runs with the truth re-labelled; the detectors as they are.', '',
             *_share_table(agg, ('training', 'held_out_feasible')), '',
             '## Targets (stage detector, every feasible held-out run)', '',
             '| target | worst run | |', '|---|---|---|']
    worst = summary['worst']
    lines += [f'| accuracy >= {ACCURACY_TARGET:g} | {_f(worst["accuracy"])} ({worst["accuracy_run"]}) '
              f'| {mark[summary["targets"]["accuracy"]]} |',
              f'| median abs change-time error <= {DELAY_TARGET_MS:g} ms | {_f(worst["error_ms"], ".1f")} ms '
              f'({worst["error_run"]}) | {mark[summary["targets"]["delay"]]} |', '']
    failing = [r for r in held if r['feasible'] is not False and not meets_targets(r['stage_detector'])]
    if failing:
        lines += ['Feasible held-out runs where the stage detector misses a target:', '', *RUN_HEAD,
                  *(_run_row(r) for r in failing), '']
    infeasible = [r for r in held if r['feasible'] is False]
    lines += [f'Infeasible held-out cases ({len(infeasible)}), out of the targets:', '']
    lines += ['| run | key | reason |', '|---|---|---|', *(f'| {r["label"]} | `{r["key"]}` | {r["reason"]} |'
                                                           for r in infeasible)] if infeasible else ['none']
    lines += ['', '## Where the learned peer wins and where it loses', '',
              'Mean accuracy over the held-out envelope cases, split at the median of each drawn axis '
              '(factors of the model\'s value marked x), and the cases where the learned peer is the more '
              'accurate:', '', *_axis_table(held), '']
    if summary.get('figure'):
        lines += [f'![accuracy against the drawn axes]({summary["figure"]})', '']
    lines += _extremes(held)
    lines += ['## Learned peer: cross-validation on the training runs', '',
              '| ' + ' | '.join(summary['learned']['grid']) + ' | accuracy, mean over folds | spread |',
              '|' + '---|' * (len(summary['learned']['grid']) + 2)]
    lines += [f'| {" | ".join(str(c["params"][k]) for k in summary["learned"]["grid"])} | '
              f'{c["accuracy_mean"]:.4f} | {c["accuracy_std"]:.4f} |' for c in summary['learned']['cv']]
    lines += ['', f'Fitted in {summary["learned"]["fit_time_s"]:.0f} s (the search and the refit).', '',
              '## Training runs', '', *RUN_HEAD, *(_run_row(r) for r in runs if r['group'] == 'training'), '',
              '## Held-out runs', '', *RUN_HEAD, *(_run_row(r) for r in held), '']
    checks = [r['label'] for r in runs if not (r['readings_match_run'] and r['relabel_matches_truth'])]
    lines += ['## Checks', '',
              f'- Runs that raised (not scored): {len(summary["failed_runs"])}'
              + ''.join(f'; {f["label"]} (`{f["key"]}`): {f["message"]}' for f in summary['failed_runs']) + '.',
              '- Every sample of the loop reached its detector, and the re-labelling at 3 % equals the truth: '
              + ('every run.' if not checks else 'NOT for ' + ', '.join(checks) + '.'),
              f'- Training and held-out keys in common: {len(summary["split"]["overlap"])}; training keys the '
              f'learned peer was fitted on that are held out: {len(summary["split"]["fitted_on_held_out"])}.',
              f'- Wall time of the bench: {summary["wall_time_s"]:.0f} s, the runs on {summary["jobs"]} workers of '
              'the sweep engine (`tdrive_sim.sweep.run_cases`, a dask LocalCluster).',
              '', *machine_section(machine)]
    return '\n'.join(lines) + '\n'


def _extremes(held: list[dict], count: int = 5) -> list[str]:
    both = [r for r in held if 'learned' in r and r['feasible'] is not False]
    if not both:
        return []
    ranked = sorted(both, key=lambda r: r['learned']['accuracy'] - r['stage_detector']['accuracy'])
    out = []
    for title, members in (('learned peer ahead by most', ranked[::-1][:count]),
                           ('stage detector ahead by most', ranked[:count])):
        out += [f'Feasible held-out runs, {title}:', '', *RUN_HEAD, *(_run_row(r) for r in members), '']
    return out


def _compact_json(data: dict, depth: int = 0) -> str:
    """JSON of one line per key down to the third level of dicts, and one per element of a list of dicts."""
    items = []
    for key, value in data.items():
        if isinstance(value, list) and value and isinstance(value[0], dict):
            text = '[\n' + ',\n'.join('  ' + json.dumps(v, allow_nan=False, separators=(',', ':'))
                                      for v in value) + '\n ]'
        elif depth < 2 and isinstance(value, dict) and any(isinstance(v, (dict, list)) for v in value.values()):
            text = _compact_json(value, depth + 1).replace('\n', '\n ')
        else:
            text = json.dumps(value, allow_nan=False, separators=(',', ':'))
        items.append(f' {json.dumps(key)}: {text}')
    return '{\n' + ',\n'.join(items) + '\n}'


def _rounded(value, digits: int = 5):
    """Floats to `digits` significant digits, in nested dicts and lists too."""
    if isinstance(value, float):
        return float(f'{value:.{digits}g}')
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v, digits) for v in value]
    return value


def _public(result: dict) -> dict:
    """A run's record for the report: no arrays, per-change lists or matrices; the overrides are in
    the split's lists, by key."""
    out = {k: v for k, v in result.items() if not k.startswith('_') and k != 'overrides'}
    for d in DETECTORS:
        if d in out:
            out[d] = {k: v for k, v in out[d].items() if k not in ('errors_ms', 'confusion', 'samples')}
    return _rounded(out)


def _jobs(jobs: int | None) -> int:
    if jobs is not None and jobs < 1:
        raise UsageError(f'--jobs must be at least 1; got {jobs}')
    if jobs is None:
        usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (os.cpu_count() or 1)
        jobs = max(1, min(2, usable))
    return jobs


def summarize_runs(training: list[dict], held: list[dict]) -> dict:
    """Aggregates per group and detector, the targets and the worst runs."""
    groups = {'training': training, 'held_out': held,
              'held_out_feasible': [r for r in held if r['feasible'] is not False]}
    agg = {g: {d: aggregate(members, d) for d in DETECTORS} for g, members in groups.items()}
    scored = groups['held_out_feasible']
    worst_accuracy = min(scored, key=lambda r: r['stage_detector']['accuracy'])
    worst_error = max(scored, key=lambda r: r['stage_detector']['error_abs_median_ms'] or 0.0)
    return {
        'aggregate': agg,
        'targets': {'accuracy': worst_accuracy['stage_detector']['accuracy'] >= ACCURACY_TARGET,
                    'delay': (worst_error['stage_detector']['error_abs_median_ms'] or 0.0) <= DELAY_TARGET_MS},
        'worst': {'accuracy': worst_accuracy['stage_detector']['accuracy'], 'accuracy_run': worst_accuracy['label'],
                  'error_ms': worst_error['stage_detector']['error_abs_median_ms'],
                  'error_run': worst_error['label']},
    }


def _scored(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """The runs that were scored, and those that raised."""
    return [r for r in rows if 'stage_detector' in r], [r for r in rows if 'stage_detector' not in r]


def run(args: argparse.Namespace) -> int:
    jobs = _jobs(args.jobs)
    check_out_dir(args.out)
    from tdrive_control.model.regimes import REGIMES
    from tdrive_sim.bench.learned import FEATURE_NAMES, FOLDS, GRID
    from tdrive_sim.envelope import HELD_OUT_SEED, TUNING_SEED
    machine = machine_info()
    training_plan, held_plan = plan(args.quick)
    overlap = split_overlap(training_plan, held_plan)
    if overlap:
        raise RuntimeError(f'training and held-out runs share cases: {", ".join(overlap)}')
    started = time.perf_counter()
    progress(NAME, f'{len(training_plan)} training runs, {len(held_plan)} held out, {jobs} at a time')
    training, failed = _scored(run_all(training_plan, jobs, 'training', check_feasibility=False, keep_arrays=True,
                                       model_path='', feasibility_table=''))
    fitted = fit_learned(training)
    fitted_on_held_out = sorted(set(fitted.groups) & {c['key'] for c in held_plan})
    if fitted_on_held_out:
        raise RuntimeError(f'the learned peer was fitted on held-out cases: {", ".join(fitted_on_held_out)}')
    progress(NAME, f'learned peer fitted in {fitted.fit_time_s:.0f} s: {fitted.params}')
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):  # as in the held-out workers, so that the costs compare
        for r in training:
            a = r.pop('_arrays')
            r['learned'] = learned_result(fitted.model, a['t'], a['rows'], a['true'], a['share'], a['wheel_radius'])
    with tempfile.TemporaryDirectory() as directory:
        model_path = str(Path(directory) / 'learned.pickle')
        with open(model_path, 'wb') as file:
            pickle.dump(fitted.model, file)
        held, failed_held = _scored(run_all(held_plan, jobs, 'held out', check_feasibility=not args.quick,
                                            keep_arrays=False, model_path=model_path,
                                            feasibility_table=str(args.feasibility or '')))
    failed += failed_held
    summary = {
        'bench': NAME, 'command': command_line(args), 'quick': bool(args.quick), 'jobs': jobs, 'machine': machine,
        'labels': [regime.value for regime in REGIMES],
        'target_values': {'accuracy_min': ACCURACY_TARGET, 'error_abs_median_ms_max': DELAY_TARGET_MS},
        **summarize_runs(training, held),
        'learned': {'features': list(FEATURE_NAMES), 'grid': {k: list(v) for k, v in GRID.items()}, 'folds': FOLDS,
                    'params': fitted.params, 'cv': fitted.cv, 'rows': fitted.rows, 'fit_time_s': fitted.fit_time_s,
                    'fitted_on': fitted.groups},
        'learned_batch_us': float(np.median([r['learned']['us_per_sample_batch'] for r in training + held])),
        'split': {'tuning_seed': TUNING_SEED, 'held_out_seed': HELD_OUT_SEED, 'overlap': overlap,
                  'fitted_on_held_out': fitted_on_held_out,
                  'training': [{k: c[k] for k in ('label', 'scene', 'overrides', 'key')} for c in training_plan],
                  'held_out': [{k: c[k] for k in ('label', 'scene', 'overrides', 'key')} for c in held_plan]},
        'wall_time_s': time.perf_counter() - started,
    }
    summary['failed_runs'] = [{k: r.get(k) for k in ('label', 'key', 'message')} for r in failed]
    summary['targets_met'] = all(summary['targets'].values()) and not failed
    summary['runs'] = [_public(r) for r in training + held]
    write(summary, args)
    print_summary(summary)
    return 0 if summary['targets_met'] else 1


FIGURE_AXES = ('contact_modulus', 'friction_scale', 'load', 'relaxation_time', 'step_angle', 'rate')


def figure(runs: list[dict], path: Path) -> bool:
    """detector.png: each held-out envelope case's accuracy, stage detector and learned peer, against
    the drawn axes; False (no figure) without such cases."""
    cases = [r for r in runs if r['group'] == 'held_out' and r['kind'] == 'envelope' and 'learned' in r]
    if not cases:
        return False
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 3, figsize=(12, 7), sharey=True)
    for ax, name in zip(axes.flat, FIGURE_AXES):
        x = [r['values'][name] for r in cases]
        for d, marker in (('stage_detector', 'o'), ('learned', 'x')):
            ax.scatter(x, [r[d]['accuracy'] for r in cases], s=12, marker=marker, label=TITLES[d], alpha=0.7)
        ax.axhline(ACCURACY_TARGET, color='grey', lw=0.8, ls='--')
        ax.set_xlabel(name + (' (factor of the model)' if name in ('contact_modulus', 'relaxation_time', 'load')
                              else ' (rad)' if name == 'step_angle' else ' (Hz)' if name == 'rate' else ''))
        ax.set_ylim(max(0.0, min(min(r[d]['accuracy'] for r in cases) for d in ('stage_detector', 'learned'))
                        - 0.02), 1.005)
    for ax in axes[:, 0]:
        ax.set_ylabel('per-sample accuracy')
    fig.suptitle('Held-out envelope cases: stage detector and learned peer (dashed: the 0.97 target)')
    fig.tight_layout(rect=(0, 0, 0.88, 1))
    fig.legend(*axes.flat[0].get_legend_handles_labels(), loc='center right')
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def write(summary: dict, args: argparse.Namespace) -> None:
    """detector.md, the compact detector.json and detector.png under --out (and --json FILE)."""
    out = args.out if args.out is not None else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    summary['figure'] = f'{NAME}.png' if figure(summary['runs'], out / f'{NAME}.png') else None
    (out / f'{NAME}.md').write_text(markdown(summary), encoding='utf-8')
    text = _compact_json(summary) + '\n'
    (out / f'{NAME}.json').write_text(text, encoding='utf-8')
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text, encoding='utf-8')


def print_summary(summary: dict) -> None:
    for group in ('training', 'held_out_feasible'):
        for d in DETECTORS:
            a = summary['aggregate'][group].get(d)
            if a:
                print(f'{GROUP_TITLES[group]}, {TITLES[d]}: {a["runs"]} runs, accuracy min {a["accuracy_min"]:.4f} '
                      f'mean {a["accuracy_mean"]:.4f}, sliding recall {_f(a["recall"]["sliding"], ".3f")}, '
                      f'error median {_f(a["error_median_ms"], ".1f")} ms (abs {_f(a["error_abs_median_ms"], ".1f")}), '
                      f'changes {a["published_changes"]}/{a["true_changes"]}, {a["us_per_sample"]:.1f} us/sample')
    print(f'targets (accuracy >= {ACCURACY_TARGET:g}, median abs change-time error <= {DELAY_TARGET_MS:g} ms on '
          f'every feasible held-out run): {"met" if summary["targets_met"] else "NOT met"}')
