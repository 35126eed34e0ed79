"""`tdrive bench detector`: the stage detector, its learned peer and the plain threshold classifier.

Each run is a closed loop of `run_scene` (the `StageDetector` drives the controller); the readings
its detector was given are kept (`closed_loop`), and `ThresholdClassifier` and the learned peer
(`tdrive_sim.bench.learned`) classify the very same readings. Training runs (`plan`): the shipped
scenes at noise seeds 1-3 and `envelope.tuning_cases()`; the learned peer is fitted on them alone.
Held out: `envelope.held_out_cases(200)` and noise seeds 11-20 (prototype) and 11 (other scenes); a
held-out case counts for the targets when a constant preload of `FEASIBILITY_PRELOADS` deploys it.
Scores per run (`score`): accuracy, recall per regime, signed change-time error (negative: early),
chatter, accuracy against the truth re-labelled at other step shares (`STEP_SHARES`), cost per
sample. The runs go through `tdrive_sim.sweep.run_cases`; `--quick`: a handful of 8 s runs,
feasibility not checked. The measured summary is the JSON; `detector_report` holds the targets as data
(the stage detector's accuracy >= 0.97 and median |error| <= 20 ms on every feasible held-out run; exit
1 otherwise) and renders docs/bench/detector.md and its figure; ``--from FILE`` reports a kept one again.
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

from tdrive_sim.bench import detector_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, default_out_dir, machine_info, output_options,
                                     progress, read_measured, rounded, write_report)
from tdrive_sim.bench.detector_report import (DETECTORS, HELD_OUT_COUNT, STEP_SHARES, TARGETS, TRAINING_ROWS_PER_RUN,
                                              meets_targets)
from tdrive_sim.cli import UsageError

NAME = 'detector'
TRAINING_SEEDS = (1, 2, 3)
HELD_OUT_SEEDS = tuple(range(11, 21))
OTHER_SCENE_SEEDS = (11,)
SEED_SCENE = 'prototype'
QUICK_DURATION = 8.0
QUICK_CASES = 2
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
                        help="`tdrive bench control`'s envelope results (out/bench/control_envelope_held-out.parquet,"
                             ' made by the same code): the feasibility of the cases it has, instead of constant-preload'
                             ' runs here')
    add_report_arguments(parser, NAME, 'detector.md, detector.json and detector.png')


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


def _public(result: dict) -> dict:
    """A run's record for the report: no arrays, per-change lists or matrices; the overrides are in
    the split's lists, by key."""
    out = {k: v for k, v in result.items() if not k.startswith('_') and k != 'overrides'}
    for d in DETECTORS:
        if d in out:
            out[d] = {k: v for k, v in out[d].items() if k not in ('errors_ms', 'confusion', 'samples')}
    return rounded(out, 5)


def _jobs(jobs: int | None) -> int:
    if jobs is not None and jobs < 1:
        raise UsageError(f'--jobs must be at least 1; got {jobs}')
    if jobs is None:
        usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (os.cpu_count() or 1)
        jobs = max(1, min(2, usable))
    return jobs


def _scored(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """The runs that were scored, and those that raised."""
    return [r for r in rows if 'stage_detector' in r], [r for r in rows if 'stage_detector' not in r]


def summarize_runs(training: list[dict], held: list[dict]) -> dict:
    """Each detector aggregated over each group of runs (held out: all, and the feasible ones)."""
    groups = {'training': training, 'held_out': held,
              'held_out_feasible': [r for r in held if r['feasible'] is not False]}
    return {g: {d: aggregate(members, d) for d in DETECTORS} for g, members in groups.items()}


def run(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    jobs = _jobs(args.jobs)
    check_out_dir(args.out)
    return report(measure(args, jobs), args)


def measure(args: argparse.Namespace, jobs: int) -> dict:
    """The training runs, the learned peer's fit, the held-out runs: the measured summary (no verdicts)."""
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
    return {
        'bench': NAME, 'command': command_line(args), 'quick': bool(args.quick),
        'quick_duration_s': QUICK_DURATION if args.quick else None, 'jobs': jobs, 'machine': machine,
        'labels': [regime.value for regime in REGIMES],
        'target_values': {'accuracy_min': TARGETS['accuracy']['min'],
                          'error_abs_median_ms_max': TARGETS['delay']['max']},
        'aggregate': summarize_runs(training, held),
        'learned': {'features': list(FEATURE_NAMES), 'grid': {k: list(v) for k, v in GRID.items()}, 'folds': FOLDS,
                    'params': fitted.params, 'cv': fitted.cv, 'rows': fitted.rows, 'fit_time_s': fitted.fit_time_s,
                    'fitted_on': fitted.groups},
        'learned_batch_us': float(np.median([r['learned']['us_per_sample_batch'] for r in training + held])),
        'split': {'tuning_seed': TUNING_SEED, 'held_out_seed': HELD_OUT_SEED, 'overlap': overlap,
                  'fitted_on_held_out': fitted_on_held_out,
                  'training': [{k: c[k] for k in ('label', 'scene', 'overrides', 'key')} for c in training_plan],
                  'held_out': [{k: c[k] for k in ('label', 'scene', 'overrides', 'key')} for c in held_plan]},
        'wall_time_s': time.perf_counter() - started,
        'failed_runs': [{k: r.get(k) for k in ('label', 'key', 'message')} for r in failed],
        'runs': [_public(r) for r in training + held],
    }


def report(summary: dict, args: argparse.Namespace) -> int:
    """Judge a measured summary; write detector.md, the compact detector.json and detector.png under --out
    (and the JSON to --json FILE); print the figures. 1 when a target is missed."""
    summary.update(detector_report.judge(summary))
    out = args.out if args.out is not None else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    summary['figure'] = f'{NAME}.png' if detector_report.figure(summary['runs'], out / f'{NAME}.png') else None
    markdown_path, json_path = write_report(NAME, detector_report.markdown(summary), summary, out,
                                            json_copy=args.json, json_text=_compact_json(summary))
    detector_report.print_summary(summary)
    print(f'report: {markdown_path}, {json_path}' + (f", {out / summary['figure']}" if summary['figure'] else ''))
    return 0 if summary['targets_met'] else 1
