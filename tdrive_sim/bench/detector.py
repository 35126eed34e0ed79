"""`tdrive bench detector`: the stage detector in the closed loop, against the plain threshold classifier.

Each run is a closed loop of `tdrive_sim.offline.run_scene` (plant, sensors, `StageDetector`,
controller driven by the detector's regime). Its sensor stream is then reproduced exactly: a fresh
simulator of the same scene is stepped with the thrust commands the run recorded (the plant and the
noise generator are deterministic, so the same commands give the same states and the same noisy
readings; the bench checks that the replay's ground truth equals the run's, sample for sample, and
that a fresh `StageDetector` on the replayed readings reproduces the run's detections). The plain
`ThresholdClassifier` (no filter, hysteresis, dwell or learning) is run on the very same readings.

Runs:

- every shipped scene (`config/scenes/*.yaml`) at its own settings, default seed (1). Seeds 1-3 at
  nominal parameters are the detector's training set: its thresholds were chosen on them;
- held out (never used for tuning): noise seeds 11-20 on the prototype scene and seed 11 on every
  other scene; plant variants with `contact_modulus`, `friction_scale` and `load` each 20 % low and
  20 % high, one at a time, on the prototype and the orbit scene (the detector's model keeps the
  nominal values: it does not know);
- stress, beyond that range and not held to the targets: the prototype with 100 N of load (x1.67)
  or 0.6 of the friction, the orbit scene with half the friction. The wheel slips, loses contact and
  falls back at the steps there: the runs show the sliding and unloaded decisions in the loop.

Scores, per run and detector, against the plant's ground truth (`TruthThresholds`):

- accuracy: share of samples classified as the true regime; the confusion matrix (rows true, columns
  reported; labels in REGIMES order); the stage accuracy (the paper's stage number, 4 vs 6 included);
- delay of each true regime change: from the change to the first sample at which the detector
  reports the new true regime, before the next true change; 0 if it was already reported. A change
  whose true regime ends before the detector reports it is `missed` (the plant's truth flickers for
  a few ms where a speed sits on its threshold); the median and p90 are over the reported changes,
  and `delay_median_with_missed_ms` counts each miss as the length of its true stretch, a bound;
- chatter: regime changes published against true regime changes.

Targets (the issue): accuracy >= 0.97 and median delay <= 20 ms on every run. The command exits 1 if
the stage detector misses one on any run, 0 otherwise; the report says which.
`--quick` runs every scene and a few held-out runs for 8 s of sim time only (the first step), to
check the bench itself; the committed report is a full run.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tdrive_sim.bench.common import (check_out_dir, machine_info, machine_section, output_options, progress,
                                     write_report)
from tdrive_sim.cli import UsageError

NAME = 'detector'
ACCURACY_TARGET = 0.97
DELAY_TARGET_MS = 20.0
TRAINING_SEEDS = (1, 2, 3)
HELD_OUT_SEEDS = tuple(range(11, 21))
OTHER_SCENE_SEEDS = (11,)
VARIANT_PARAMETERS = ('contact_modulus', 'friction_scale', 'load')
VARIANT_FACTORS = (0.8, 1.2)
VARIANT_SCENES = ('prototype', 'orbit')
SEED_SCENE = 'prototype'
STRESS = (('prototype', 'load', 100.0 / 60.0), ('prototype', 'friction_scale', 0.6), ('orbit', 'friction_scale', 0.5))
"""Beyond the issue's 20 %: (scene, parameter, factor); reported, not held to the targets."""
QUICK_DURATION = 8.0
DETECTORS = ('stage_detector', 'threshold')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--quick', action='store_true',
                        help=f'every scene and a few held-out runs, {QUICK_DURATION:g} s of sim time each')
    parser.add_argument('--jobs', type=int, default=None,
                        help='runs in parallel (default: the usable cores, at most 2)')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of detector.md and detector.json (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE',
                        help='also write the summary dict to FILE')


# ---------------------------------------------------------------------------------------------------
# Scores


def regime_changes(regimes: np.ndarray) -> int:
    return int(np.count_nonzero(np.diff(np.asarray(regimes)))) if len(regimes) > 1 else 0


def change_delays(true: np.ndarray, detected: np.ndarray, t: np.ndarray) -> list[dict]:
    """Every true regime change: its time, regimes, the delay (s, None if missed) and the length of
    the true stretch it starts (s)."""
    true, detected, t = np.asarray(true), np.asarray(detected), np.asarray(t)
    starts = np.flatnonzero(np.diff(true)) + 1
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    out = []
    for j, i in enumerate(starts):
        end = starts[j + 1] if j + 1 < len(starts) else true.size
        hits = np.flatnonzero(detected[i:end] == true[i])
        out.append({'t_s': float(t[i]), 'from': int(true[i - 1]), 'to': int(true[i]),
                    'delay_s': float(t[i + hits[0]] - t[i]) if hits.size else None,
                    'stretch_s': float(t[end - 1] - t[i]) + period})
    return out


def _percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) * 1e3 if values else 0.0


def score(true, detected, t, true_stage=None, detected_stage=None) -> dict:
    """Accuracy, confusion, delays and chatter of one detector on one run (see module docstring)."""
    from tdrive_control.model.regimes import REGIMES
    true, detected = np.asarray(true, dtype=int), np.asarray(detected, dtype=int)
    n = len(REGIMES)
    confusion = np.zeros((n, n), dtype=int)
    np.add.at(confusion, (true, detected), 1)
    changes = change_delays(true, detected, t)
    reported = [c['delay_s'] for c in changes if c['delay_s'] is not None]
    bounded = [c['delay_s'] if c['delay_s'] is not None else c['stretch_s'] for c in changes]
    out = {
        'samples': int(true.size),
        'accuracy': float(np.mean(true == detected)) if true.size else 0.0,
        'confusion': confusion.tolist(),
        'recall': {regime.value: (float(confusion[k, k] / confusion[k].sum()) if confusion[k].sum() else None)
                   for k, regime in enumerate(REGIMES)},
        'true_changes': len(changes),
        'published_changes': regime_changes(detected),
        'missed_changes': len(changes) - len(reported),
        'missed_stretches_ms': [round(c['stretch_s'] * 1e3, 3) for c in changes if c['delay_s'] is None],
        'delay_median_ms': _percentile_ms(reported, 50),
        'delay_p90_ms': _percentile_ms(reported, 90),
        'delay_max_ms': max(reported) * 1e3 if reported else 0.0,
        'delay_median_with_missed_ms': _percentile_ms(bounded, 50),
        'delays_ms': [round(delay * 1e3, 3) for delay in reported],
        'changes': [{**c, 'delay_ms': None if c['delay_s'] is None else round(c['delay_s'] * 1e3, 3)}
                    for c in changes],
    }
    for c in out['changes']:
        del c['delay_s']
    if true_stage is not None and detected_stage is not None:
        out['stage_accuracy'] = float(np.mean(np.asarray(true_stage) == np.asarray(detected_stage)))
    return out


def meets_targets(result: dict) -> bool:
    return result['accuracy'] >= ACCURACY_TARGET and result['delay_median_ms'] <= DELAY_TARGET_MS


# ---------------------------------------------------------------------------------------------------
# Runs


def plan(quick: bool) -> list[dict]:
    """The runs: group, label, scene name and overrides."""
    from tdrive_sim.scene import available_scenes, load_scene
    extra = [f'duration={QUICK_DURATION:g}'] if quick else []
    runs = [{'group': 'shipped', 'label': name, 'scene': name, 'overrides': list(extra)}
            for name in available_scenes()]
    seeds = HELD_OUT_SEEDS[:2] if quick else HELD_OUT_SEEDS
    runs += [{'group': 'held_out_seed', 'label': f'{SEED_SCENE} seed {seed}', 'scene': SEED_SCENE,
              'overrides': [f'sensors.seed={seed}', *extra]} for seed in seeds]
    if not quick:
        runs += [{'group': 'held_out_seed', 'label': f'{name} seed {seed}', 'scene': name,
                  'overrides': [f'sensors.seed={seed}']}
                 for name in available_scenes() if name != SEED_SCENE for seed in OTHER_SCENE_SEEDS]
    for name in (VARIANT_SCENES[:1] if quick else VARIANT_SCENES):
        if name not in available_scenes():
            continue
        plant = load_scene(name).plant
        for parameter in VARIANT_PARAMETERS:
            for factor in (VARIANT_FACTORS[:1] if quick else VARIANT_FACTORS):
                value = getattr(plant, parameter) * factor
                runs.append({'group': 'held_out_variant', 'label': f'{name} {parameter} x{factor:g}',
                             'scene': name, 'overrides': [f'{parameter}={value!r}', *extra]})
    if not quick:
        for name, parameter, factor in STRESS:
            value = getattr(load_scene(name).plant, parameter) * factor
            runs.append({'group': 'stress', 'label': f'{name} {parameter} x{factor:.3g}', 'scene': name,
                         'overrides': [f'{parameter}={value!r}']})
    return runs


def replay(scene, record):
    """The run's sensor stream again: a fresh simulator stepped with the recorded thrust commands.
    Returns (readings, true regime indices, true stages)."""
    from tdrive_control.detector import Reading
    from tdrive_sim.offline import simulator_for
    sim = simulator_for(scene)
    n = record.t.size
    commands = np.concatenate(([0.0], record.thrust_command[:-1])) if n else np.zeros(0)
    readings, regimes, stages = [], np.zeros(n, dtype=int), np.zeros(n, dtype=int)
    for k, command in enumerate(commands):
        sim.step(float(command))
        if sim.failure:
            break
        truth, sample = sim.truth(), sim.sensors()
        readings.append(Reading(sample.stamp, sample.axial_velocity, sample.wheel_velocity, sample.arm_angle,
                                sample.embedment, sample.preload))
        regimes[k], stages[k] = truth.regime.index, truth.stage
    return readings, regimes[:len(readings)], stages[:len(readings)]


def classify(detector, readings) -> tuple[np.ndarray, np.ndarray, float]:
    """Regime indices and stages of every reading; wall time per sample (s)."""
    regimes, stages = np.zeros(len(readings), dtype=int), np.zeros(len(readings), dtype=int)
    started = time.perf_counter()
    for k, reading in enumerate(readings):
        detection = detector.update(reading)
        regimes[k], stages[k] = detection.regime.index, detection.stage
    return regimes, stages, (time.perf_counter() - started) / max(len(readings), 1)


def evaluate(run: dict) -> dict:
    """One run: the closed loop, its replay, both detectors scored."""
    from tdrive_control.detector import StageDetector, ThresholdClassifier
    from tdrive_sim.offline import detector_params, run_scene
    from tdrive_sim.scene import load_scene
    started = time.perf_counter()
    scene = load_scene(run['scene'], run['overrides'])
    summary, record = run_scene(scene)
    readings, true_regime, true_stage = replay(scene, record)
    replay_ok = (len(readings) == record.t.size and np.array_equal(true_regime, record.true_regime)
                 and np.array_equal(true_stage, record.true_stage))
    out = {**run, 'status': summary['status'], 'sim_time_s': summary['sim_time_s'], 'samples': len(readings),
           'replay_matches_run': bool(replay_ok)}
    t = record.t[:len(readings)]
    params = detector_params(scene)
    regimes, stages, per_sample = classify(StageDetector(params), readings)
    out['detections_reproduced'] = bool(np.array_equal(regimes, record.detected_regime[:len(readings)]))
    out['stage_detector'] = {**score(true_regime, regimes, t, true_stage, stages), 'us_per_sample': per_sample * 1e6}
    regimes, stages, per_sample = classify(ThresholdClassifier(params), readings)
    out['threshold'] = {**score(true_regime, regimes, t, true_stage, stages), 'us_per_sample': per_sample * 1e6}
    del out['threshold']['changes']  # the per-change list (thousands where it chatters): the counts say enough
    out['meets_targets'] = meets_targets(out['stage_detector'])
    out['wall_time_s'] = time.perf_counter() - started
    return out


def aggregate(results: list[dict], detector: str) -> dict:
    if not results:
        return {}
    delays = [delay for r in results for delay in r[detector]['delays_ms']]
    return {
        'runs': len(results),
        'accuracy_min': min(r[detector]['accuracy'] for r in results),
        'accuracy_mean': float(np.mean([r[detector]['accuracy'] for r in results])),
        'delay_median_ms_max': max(r[detector]['delay_median_ms'] for r in results),
        'pooled_delay_median_ms': float(np.median(delays)) if delays else 0.0,
        'pooled_delay_p90_ms': float(np.percentile(delays, 90)) if delays else 0.0,
        'true_changes': sum(r[detector]['true_changes'] for r in results),
        'published_changes': sum(r[detector]['published_changes'] for r in results),
        'missed_changes': sum(r[detector]['missed_changes'] for r in results),
        'runs_meeting_targets': sum(meets_targets(r[detector]) for r in results),
    }


# ---------------------------------------------------------------------------------------------------
# Report


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench detector']
    if args.quick:
        parts.append('--quick')
    if args.jobs is not None:
        parts.append(f'--jobs {args.jobs}')
    parts += output_options(args)
    return ' '.join(parts)


def _row(r: dict) -> str:
    d, c = r['stage_detector'], r['threshold']
    return (f'| {r["label"]} | {r["status"]} | {d["accuracy"]:.4f} | {c["accuracy"]:.4f} | '
            f'{d["delay_median_ms"]:.0f} / {d["delay_p90_ms"]:.0f} | '
            f'{c["delay_median_ms"]:.0f} / {c["delay_p90_ms"]:.0f} | '
            f'{d["missed_changes"]} / {c["missed_changes"]} | '
            f'{d["published_changes"]} / {c["published_changes"]} / {d["true_changes"]} | '
            f'{d["stage_accuracy"]:.4f} | {"yes" if r["meets_targets"] else "**no**"} |')


TABLE_HEAD = [
    '| run | status | accuracy: detector | threshold | delay median / p90 ms: detector | threshold '
    '| missed: detector / threshold | changes published: detector / threshold / true | stage accuracy '
    '(detector) | targets met |',
    '|---|---|---|---|---|---|---|---|---|---|',
]


def _confusion(matrix: list[list[int]], labels: list[str]) -> list[str]:
    short = [label.replace('_rolling', '') for label in labels]
    lines = ['| true \\ reported | ' + ' | '.join(short) + ' |', '|---|' + '---|' * len(short)]
    for label, row in zip(short, matrix):
        lines.append(f'| {label} | ' + ' | '.join(str(v) for v in row) + ' |')
    return lines


def markdown(summary: dict) -> str:
    machine, labels = summary['machine'], summary['labels']
    runs = summary['runs']
    shipped = [r for r in runs if r['group'] == 'shipped']
    held = [r for r in runs if r['group'].startswith('held_out')]
    stress = [r for r in runs if r['group'] == 'stress']
    agg = summary['aggregate']
    mark = {True: 'met', False: '**NOT met**'}
    lines = [
        '# Stage detector: accuracy, delay and chatter in the closed loop, against the threshold classifier',
        '',
        f'Made by `{summary["command"]}` on {machine["date"]}'
        + (' (quick: 8 s of sim time per run, a subset of the held-out runs).' if summary['quick'] else '.'),
        '',
        'Each run is the closed loop of `run_scene` (plant, sensors with noise, `StageDetector`, the '
        'preload controller driven by the detected regime). Its sensor stream is replayed exactly (the '
        'recorded thrust commands into a fresh simulator: same states, same noise) and the plain '
        '`ThresholdClassifier` (raw readings, on-thresholds only: no filter, hysteresis, dwell, damping '
        'correction or learning) classifies the very same readings. Scores are against the plant\'s '
        'ground truth, per sample. Delay: from a true regime change to the first sample reporting the '
        'new regime, before the next true change (0 if already reported); a change whose true stretch '
        'ends first is *missed*. Chatter: regime changes published against true changes. Seeds 1-3 at '
        'nominal parameters are the training set (the detector\'s thresholds were chosen on them); '
        'everything under "held out" was never used for tuning, and there the detector keeps its '
        'nominal model while the plant differs. The threshold classifier\'s short delays come from its '
        'chatter: flipping between regimes on the noise, it often reports the new one already when the '
        'truth changes (its accuracy and change counts show the price).',
        '',
        '## Targets (stage detector, every run)',
        '',
        '| target | worst run | |',
        '|---|---|---|',
        f'| accuracy >= {ACCURACY_TARGET:g} | {summary["worst"]["accuracy"]:.4f} ({summary["worst"]["accuracy_run"]}) '
        f'| {mark[summary["targets"]["accuracy"]]} |',
        f'| median delay <= {DELAY_TARGET_MS:g} ms | {summary["worst"]["delay_median_ms"]:.1f} ms '
        f'({summary["worst"]["delay_run"]}) | {mark[summary["targets"]["delay"]]} |',
        '',
        '| runs | detector: min accuracy | mean | pooled delay median / p90 ms | changes published / true '
        '| missed | threshold: min accuracy | mean | pooled delay median / p90 ms | changes published |',
        '|---|---|---|---|---|---|---|---|---|---|',
    ]
    for group, name in (('shipped', 'shipped scenes'), ('held_out', 'held out'), ('all', 'shipped and held out'),
                        ('stress', 'stress (not in the targets)')):
        d, c = agg[group]['stage_detector'], agg[group]['threshold']
        if not d:
            continue
        lines.append(f'| {name} ({d["runs"]}) | {d["accuracy_min"]:.4f} | {d["accuracy_mean"]:.4f} | '
                     f'{d["pooled_delay_median_ms"]:.0f} / {d["pooled_delay_p90_ms"]:.0f} | '
                     f'{d["published_changes"]} / {d["true_changes"]} | {d["missed_changes"]} | '
                     f'{c["accuracy_min"]:.4f} | {c["accuracy_mean"]:.4f} | '
                     f'{c["pooled_delay_median_ms"]:.0f} / {c["pooled_delay_p90_ms"]:.0f} | '
                     f'{c["published_changes"]} |')
    lines += ['', '## Shipped scenes (default seed 1, a training seed)', '', *TABLE_HEAD]
    lines += [_row(r) for r in shipped]
    lines += ['', '### Confusion matrices (samples; rows true, columns reported)', '']
    for r in shipped:
        for detector, title in (('stage_detector', 'stage detector'), ('threshold', 'threshold classifier')):
            lines += [f'{r["label"]}, {title}:', '', *_confusion(r[detector]['confusion'], labels), '']
    lines += ['### Regime changes (stage detector)', '',
              'Each true change of the shipped scenes: time, regimes and the detector\'s delay.', '',
              '| run | t s | from | to | delay ms |', '|---|---|---|---|---|']
    for r in shipped:
        for c in r['stage_detector']['changes']:
            delay = 'missed ({:.0f} ms stretch)'.format(c['stretch_s'] * 1e3) if c['delay_ms'] is None \
                else f'{c["delay_ms"]:.0f}'
            lines.append(f'| {r["label"]} | {c["t_s"]:.3f} | {labels[c["from"]]} | {labels[c["to"]]} | {delay} |')
    lines += ['', '## Held out: noise seeds and plant variants never used for tuning', '', *TABLE_HEAD]
    lines += [_row(r) for r in held]
    if stress:
        lines += ['', '## Stress: beyond the issue\'s 20 % (not held to the targets)', '',
                  'The wheel slips at the steps, loses contact and falls back; the sliding decision rests on '
                  'the model\'s friction (the detector does not learn the friction), so a device with half '
                  'the friction slides where the detector still sees partial slip.', '', *TABLE_HEAD]
        lines += [_row(r) for r in stress]
    checks = [r['label'] for r in runs if not (r['replay_matches_run'] and r['detections_reproduced'])]
    timing = [r['stage_detector']['us_per_sample'] for r in runs]
    timing_thr = [r['threshold']['us_per_sample'] for r in runs]
    lines += [
        '',
        '## Checks and cost',
        '',
        f'- Replay equals the closed loop (truth sample for sample, and the detector\'s detections '
        f'reproduced): {"every run" if not checks else "NOT for " + ", ".join(checks)}.',
        f'- Classification cost, median over runs: stage detector {np.median(timing):.1f} us per sample, '
        f'threshold classifier {np.median(timing_thr):.1f} us per sample (Python, this machine).',
        f'- Wall time of the bench: {summary["wall_time_s"]:.0f} s with {summary["jobs"]} parallel runs.',
        '',
        *machine_section(machine),
    ]
    return '\n'.join(lines) + '\n'


def run(args: argparse.Namespace) -> int:
    jobs = args.jobs
    if jobs is not None and jobs < 1:
        raise UsageError(f'--jobs must be at least 1; got {jobs}')
    check_out_dir(args.out)
    if jobs is None:
        usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (os.cpu_count() or 1)
        jobs = max(1, min(2, usable))
    from tdrive_control.model.regimes import REGIMES
    machine = machine_info()
    runs = plan(args.quick)
    started = time.perf_counter()
    progress(NAME, f'{len(runs)} closed-loop runs, {jobs} at a time')
    results: list[dict | None] = [None] * len(runs)

    def done(index: int, result: dict) -> None:
        results[index] = result
        d = result['stage_detector']
        progress(NAME, f'[{sum(r is not None for r in results)}/{len(runs)}] {result["label"]}: '
                       f'accuracy {d["accuracy"]:.4f} (threshold {result["threshold"]["accuracy"]:.4f}), '
                       f'delay median {d["delay_median_ms"]:.0f} ms, {result["wall_time_s"]:.0f} s')

    if jobs == 1:
        for index, spec in enumerate(runs):
            done(index, evaluate(spec))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(evaluate, spec): index for index, spec in enumerate(runs)}
            from concurrent.futures import as_completed
            for future in as_completed(futures):
                done(futures[future], future.result())
    scored = [r for r in results if r['group'] != 'stress']
    groups = {'shipped': [r for r in results if r['group'] == 'shipped'],
              'held_out': [r for r in results if r['group'].startswith('held_out')], 'all': scored,
              'stress': [r for r in results if r['group'] == 'stress']}
    worst_accuracy = min(scored, key=lambda r: r['stage_detector']['accuracy'])
    worst_delay = max(scored, key=lambda r: r['stage_detector']['delay_median_ms'])
    targets = {'accuracy': worst_accuracy['stage_detector']['accuracy'] >= ACCURACY_TARGET,
               'delay': worst_delay['stage_detector']['delay_median_ms'] <= DELAY_TARGET_MS}
    summary = {
        'bench': NAME,
        'command': command_line(args),
        'quick': bool(args.quick),
        'jobs': jobs,
        'machine': machine,
        'labels': [regime.value for regime in REGIMES],
        'targets': targets,
        'targets_met': all(targets.values()),
        'target_values': {'accuracy_min': ACCURACY_TARGET, 'delay_median_ms_max': DELAY_TARGET_MS},
        'training': {'seeds': list(TRAINING_SEEDS), 'parameters': 'nominal'},
        'worst': {'accuracy': worst_accuracy['stage_detector']['accuracy'], 'accuracy_run': worst_accuracy['label'],
                  'delay_median_ms': worst_delay['stage_detector']['delay_median_ms'],
                  'delay_run': worst_delay['label']},
        'aggregate': {group: {detector: aggregate(members, detector) for detector in DETECTORS}
                      for group, members in groups.items()},
        'wall_time_s': time.perf_counter() - started,
        'runs': results,
    }
    write_report(NAME, markdown(summary), summary, args.out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    for group in ('shipped', 'held_out'):
        d, c = summary['aggregate'][group]['stage_detector'], summary['aggregate'][group]['threshold']
        if d:
            print(f'{group}: {d["runs"]} runs; stage detector accuracy min {d["accuracy_min"]:.4f}, pooled delay '
                  f'median {d["pooled_delay_median_ms"]:.0f} ms, changes {d["published_changes"]}/{d["true_changes"]}; '
                  f'threshold accuracy min {c["accuracy_min"]:.4f}, changes {c["published_changes"]}')
    print(f'targets (accuracy >= {ACCURACY_TARGET:g}, median delay <= {DELAY_TARGET_MS:g} ms on every run): '
          f'{"met" if summary["targets_met"] else "NOT met"}')
    return 0 if summary['targets_met'] else 1
