"""`tdrive bench exit`: the stage detector's step exit law, fitted on the training crossings.

The detector leaves a step a fitted travel past the step's foot (`StageDetector._exit_travel`,
docs/detector.md "The step's foot"). This bench makes that fit. It runs the closed loop (detector and
controller as shipped) on the training runs only: the prototype with its faces at 30-90 degrees, steps
of 2-6 mm and rubber 0.6 and 1.6 times E* (`GRID`), the envelope's 24 tuning draws
(`tdrive_sim.envelope.tuning_cases`) and the shipped prototype and orbit at noise seeds 1-3. For every
step the truth crosses it keeps the detector's step features at the foot and the travel from the foot to
the truth's exit, in half-widths sqrt(R d). It fits `step_exit_law` by weighted least squares (the
shipped runs count `SHIPPED_WEIGHT` times: they are the scenes a user runs first), and scores the fit
leave-one-run-out (each run's crossings predicted by the fit on the others) against the coefficients
in use, in ms of the exit's time. Held-out envelope draws are never run here. `exit_report` renders it.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from tdrive_sim.bench import exit_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, default_out_dir, machine_info, output_options,
                                     progress, read_measured, write_report)
from tdrive_sim.cli import UsageError

NAME = 'exit'
GRID_ANGLES = (30, 45, 60, 75, 90)
GRID_HEIGHTS = (0.002, 0.004, 0.006)
SHIPPED_WEIGHT = 5.0
TRANSITIONAL = 4
"""The regime index of transitional rolling (`Regime.TRANSITIONAL_ROLLING.index`)."""
MIN_CROSSING_S = 1.0
"""A truth crossing shorter than this is no step (a flicker of the truth's share at a slip)."""


def grid() -> list[tuple[str, str, list[str]]]:
    """The prototype geometry grid: (group, label, overrides)."""
    from tdrive_control.model.friction import TABLE1_E_STAR
    out = []

    def angle(a: float) -> str:
        return f'step_angle={min(math.radians(a), 1.5708):.6g}'
    for a in GRID_ANGLES:
        for h in GRID_HEIGHTS:
            out.append(('grid', f'{a} deg, {h * 1e3:g} mm', [angle(a), f'step_height={h}']))
    for a in (30, 60, 90):
        for h in (0.002, 0.006):
            for scale in (0.6, 1.6):
                out.append(('grid', f'{a} deg, {h * 1e3:g} mm, E* x{scale:g}',
                            [angle(a), f'step_height={h}', f'contact_modulus={TABLE1_E_STAR * scale:.6g}']))
    for a in (45, 75):
        for scale in (0.6, 1.0, 1.6):
            out.append(('grid', f'{a} deg, 3 mm, E* x{scale:g}, 250 Hz',
                        [angle(a), 'step_height=0.003', f'contact_modulus={TABLE1_E_STAR * scale:.6g}', 'rate=250']))
    return out


def cases(quick: bool) -> list[dict]:
    """The training runs as sweep cases."""
    from tdrive_sim.envelope import tuning_cases
    from tdrive_sim.sweep import case_key
    runs = [(group, label, 'prototype', sets) for group, label, sets in grid()]
    runs += [('tuning', f'tuning {k}', c.scene, list(c.overrides)) for k, c in enumerate(tuning_cases())]
    runs += [('shipped', f'{name} seed {seed}', name, [f'sensors.seed={seed}'])
             for name in ('prototype', 'orbit') for seed in (1, 2, 3)]
    if quick:
        runs = [r for r in runs if r[0] == 'shipped'][:2] + [r for r in runs if r[0] == 'grid'][:1]
    return [{'key': case_key(scene, {'overrides': ' '.join(sets)}), 'group': group, 'label': label, 'scene': scene,
             'overrides': json.dumps(sets)} for group, label, scene, sets in runs]


def run_crossings(case: dict) -> dict:
    """One run: every truth step crossing with the detector's step features at its foot (a row)."""
    from unittest import mock

    from tdrive_control.detector import StageDetector
    from tdrive_sim import offline
    from tdrive_sim.scene import load_scene
    seen: list[tuple[int, object]] = []
    travel: list[float] = []

    class Recording(StageDetector):
        def update(self, reading):
            detection = super().update(reading)
            if self.step is not (seen[-1][1] if seen else None):
                seen.append((len(travel), self.step))
            travel.append(self.travel)
            return detection

    scene = load_scene(case['scene'], json.loads(case['overrides']))
    with mock.patch.object(offline, 'StageDetector', Recording):
        summary, record = offline.run_scene(scene)
    t, true = record.t, np.asarray(record.true_regime, dtype=int)
    inside = true == TRANSITIONAL
    starts = np.flatnonzero(~inside[:-1] & inside[1:]) + 1
    ends = np.flatnonzero(inside[:-1] & ~inside[1:]) + 1
    rate = scene.run.rate
    crossings = []
    for start, end in zip(starts, ends[ends > starts[0]] if starts.size else ends):
        if t[end] - t[start] < MIN_CROSSING_S:
            continue
        steps = [step for index, step in seen if start - 2 * rate < index < end + 2 * rate and step is not None]
        if len(steps) != 1:
            crossings.append({'found': False})
            continue
        step = steps[0]
        near = slice(max(end - 20, 0), min(end + 20, len(t) - 1))
        speed = (travel[near.stop] - travel[near.start]) / max(t[near.stop] - t[near.start], 1e-9)
        half_width = math.sqrt(scene.plant.wheel_radius * step.depth)
        crossings.append({'found': True, 'target': (travel[end] - step.foot) / half_width,
                          'k': step.height / step.depth, 'e': step.entry_excess, 'm': 1.0 - min(step.approach_low, 1.0),
                          'f': step.foot_ratio - 1.0, 'height_mm': step.height * 1e3,
                          'ms_per_half_width': half_width / max(speed, 1e-4) * 1e3})
    return {'status_run': summary['status'], 'crossings': json.dumps(crossings)}


def fit(rows: list[dict], current: tuple[float, ...]) -> dict:
    """The weighted least-squares fit, its leave-one-run-out errors and those of `current` (ms)."""
    from tdrive_control.detector import exit_law_terms
    points = []
    for run, row in enumerate(rows):
        for c in row['crossings']:
            if c['found'] and c['height_mm'] > 1.0 and -0.5 < c['target'] < 2.0:
                points.append((run, row['group'], exit_law_terms(c['k'], c['e'], c['m'], c['f']), c['target'],
                               c['ms_per_half_width']))
    if len({p[0] for p in points}) < 3:
        raise UsageError('exit: fewer than three runs with a step crossing to fit on')
    run = np.array([p[0] for p in points])
    group = np.array([p[1] for p in points])
    X = np.array([p[2] for p in points])
    y = np.array([p[3] for p in points])
    ms = np.array([p[4] for p in points])
    weight = np.sqrt(np.where(group == 'shipped', SHIPPED_WEIGHT, 1.0))

    def solve(mask):
        return np.linalg.lstsq(X[mask] * weight[mask, None], y[mask] * weight[mask], rcond=None)[0]
    coefficients = solve(np.ones(len(y), dtype=bool))
    held = np.zeros(len(y))
    for r in np.unique(run):
        mine = run == r
        held[mine] = X[mine] @ solve(~mine)
    errors = {'fitted, leave-one-run-out': (np.maximum(held, 0.0) - y) * ms,
              'fitted, in sample': (np.maximum(X @ coefficients, 0.0) - y) * ms,
              'in use': (np.maximum(X @ np.asarray(current), 0.0) - y) * ms}
    table = {}
    for name, e in errors.items():
        for g in ('grid', 'tuning', 'shipped'):
            mine = e[group == g]
            if not mine.size:
                continue
            table.setdefault(name, {})[g] = {
                'crossings': int(mine.size), 'median_ms': float(np.median(mine)),
                'abs_median_ms': float(np.median(np.abs(mine))), 'abs_p90_ms': float(np.percentile(np.abs(mine), 90))}
    found = sum(c['found'] for row in rows for c in row['crossings'])
    total = sum(len(row['crossings']) for row in rows)
    return {'coefficients': [float(c) for c in coefficients], 'errors': table, 'crossings_found': found,
            'crossings': total, 'points': len(y)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--workers', type=int, default=2, help='worker processes (default 2)')
    parser.add_argument('--quick', action='store_true', help='three runs only: checks the bench itself')
    add_report_arguments(parser, NAME, 'exit.md and exit.json')


def run(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    if not 1 <= args.workers <= 64:
        raise UsageError(f'--workers: must be in [1, 64], got {args.workers}')
    check_out_dir(args.out)
    return report(measure(args), args)


def measure(args: argparse.Namespace) -> dict:
    from tdrive_control.detector import DetectorParams
    from tdrive_sim.sweep import run_cases
    machine = machine_info()
    todo = cases(args.quick)
    progress(NAME, f'{len(todo)} training runs on {args.workers} worker(s)')
    rows = [{**case, **row} for case, row in zip(todo, run_cases(run_crossings, todo, workers=args.workers))]
    failed = [row for row in rows if row.get('status') == 'error']
    if failed:
        raise UsageError(f"exit: run {failed[0]['label']} failed: {failed[0].get('message')}")
    for row in rows:
        row['crossings'] = json.loads(row['crossings'])
    current = DetectorParams().step_exit_law
    command = ' '.join(['tdrive bench exit', *(['--quick'] if args.quick else []), *output_options(args)])
    return {'bench': NAME, 'command': command, 'machine': machine, 'quick': args.quick,
            'shipped_weight': SHIPPED_WEIGHT, 'in_use': list(current), 'fit': fit(rows, current),
            'runs': [{k: row[k] for k in ('group', 'label', 'scene', 'status_run')} for row in rows]}


def report(summary: dict, args: argparse.Namespace) -> int:
    out = args.out if args.out is not None else default_out_dir()
    markdown_path, json_path = write_report(NAME, exit_report.markdown(summary), summary, out, json_copy=args.json)
    print(f'report: {markdown_path}, {json_path}')
    return 0
