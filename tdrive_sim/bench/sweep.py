"""`tdrive bench sweep`: the sweep engine's throughput, serial against a 2-worker LocalCluster.

The same cases (the prototype scene at --rate for --duration of sim time, one sensor seed each) run
in this process, one after the other (`run_cases(..., workers=1)`), then on a LocalCluster of
--workers processes, in one run; both through `tdrive_sim.sweep.run_cases` with the default case
function. A run's time is the whole call: for the cluster, its start and stop too. Cases per minute
and their ratio are the figures; the target is a ratio of at least 1.7 with 2 workers. The rows of
both runs must agree (status and figures per key: the same closed loop in another process).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tdrive_sim.bench.common import (check_out_dir, machine_info, machine_section, output_options, progress,
                                     write_report)
from tdrive_sim.cli import UsageError

NAME = 'sweep'
RATIO_TARGET = 1.7
COMPARED = ('status', 'slip_events', 'jam_events', 'thrust_mean_N', 'thrust_max_N', 'regime_accuracy')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--cases', type=int, default=20, help='cases in each run (default 20)')
    parser.add_argument('--rate', type=float, default=500.0, help='control rate of the cases, Hz (default 500)')
    parser.add_argument('--duration', type=float, default=None,
                        help="sim time of each case, s (default: the prototype's 26 s)")
    parser.add_argument('--workers', type=int, default=2, help='worker processes of the cluster run (default 2)')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of sweep.md and sweep.json (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary dict to FILE')


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench sweep', f'--cases {args.cases}', f'--rate {args.rate:g}', f'--workers {args.workers}']
    if args.duration is not None:
        parts.append(f'--duration {args.duration:g}')
    return ' '.join(parts + output_options(args))


def bench_cases(cases: int, rate: float, duration: float | None) -> list[dict]:
    """The prototype at `rate` (and `duration`), `cases` replicates: one sensor seed each."""
    from tdrive_sim.sweep import parse_sweep, sweep_cases

    fixed = {'rate': rate} if duration is None else {'rate': rate, 'duration': duration}
    return sweep_cases(parse_sweep({'scene': 'prototype', 'fixed': fixed, 'replicates': cases}, name=NAME))


def timed_run(cases: list[dict], workers: int) -> tuple[dict, list[dict]]:
    """One run of the cases: its time, cases per minute and mean time per case, and its rows."""
    from tdrive_sim.sweep import run_case, run_cases

    started = time.perf_counter()
    rows = run_cases(run_case, cases, workers=workers)
    wall = time.perf_counter() - started
    case_times = [row['wall_time_s'] for row in rows if row.get('wall_time_s') is not None]
    return {'workers': workers, 'cases': len(rows), 'errors': sum(row['status'] == 'error' for row in rows),
            'wall_s': round(wall, 3), 'cases_per_min': round(60.0 * len(rows) / wall, 3),
            'case_time_mean_s': round(sum(case_times) / max(len(case_times), 1), 3),
            'processes': len({row['worker'] for row in rows})}, rows


def disagreements(serial: list[dict], parallel: list[dict]) -> list[str]:
    """Keys whose rows differ between the two runs in any of COMPARED."""
    by_key = {row['key']: row for row in parallel}
    return [row['key'] for row in serial
            if any(row.get(name) != by_key.get(row['key'], {}).get(name) for name in COMPARED)]


def markdown(summary: dict) -> str:
    serial, parallel = summary['serial'], summary['parallel']
    met = 'met' if summary['targets_met'] else 'NOT met'
    lines = ['# Sweep engine: serial against a LocalCluster', '',
             f"Made by `{summary['command']}` on {summary['machine']['date']}.", '',
             f"{summary['cases']} cases: the prototype at {summary['rate_hz']:g} Hz for {summary['sim_time_s']:g} s "
             'of sim time, one sensor seed each, through `tdrive_sim.sweep.run_cases` with `run_case`: first in '
             f"this process, then on a LocalCluster of {parallel['workers']} worker processes (one thread each). "
             "A run's time is the whole call, the cluster's start and stop included.", '',
             '## Target', '', '| target | measured | |', '|---|---|---|',
             f"| {parallel['workers']} workers >= {RATIO_TARGET:g}x the serial cases per minute "
             f"| {summary['ratio']:.2f}x | {met} |", '',
             '## Runs', '',
             '| run | processes | wall (s) | cases per minute | mean time per case (s) | errors |',
             '|---|---|---|---|---|---|']
    for label, run in (('serial, in this process', serial), (f"LocalCluster, {parallel['workers']} workers", parallel)):
        lines.append(f"| {label} | {run['processes']} | {run['wall_s']:.1f} | {run['cases_per_min']:.1f} "
                     f"| {run['case_time_mean_s']:.2f} | {run['errors']} |")
    lines += ['', f"Rows that differ between the runs (status and figures per key): {len(summary['disagreements'])}.",
              'The mean time per case is the closed loop\'s own time in its process: where it grows on the cluster, '
              'the cores were shared (with the client, or with other work on the machine).', '',
              *machine_section(summary['machine'])]
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    if not 2 <= args.cases <= 10000:
        raise UsageError(f'--cases: must be in [2, 10000], got {args.cases}')
    if not 2 <= args.workers <= 1024:
        raise UsageError(f'--workers: must be in [2, 1024], got {args.workers}')
    check_out_dir(args.out)
    from tdrive_control.parameters import ParameterError

    try:
        cases = bench_cases(args.cases, args.rate, args.duration)
    except ParameterError as error:
        raise UsageError(str(error)) from None
    machine = machine_info()
    progress(NAME, f'{len(cases)} cases, serial')
    serial, serial_rows = timed_run(cases, 1)
    progress(NAME, f'{len(cases)} cases, LocalCluster of {args.workers} workers')
    parallel, parallel_rows = timed_run(cases, args.workers)
    ratio = parallel['cases_per_min'] / serial['cases_per_min']
    differing = disagreements(serial_rows, parallel_rows)
    targets = {'ratio': ratio >= RATIO_TARGET if args.workers == 2 else None, 'rows_agree': not differing}
    summary = {'bench': NAME, 'command': command_line(args), 'machine': machine, 'cases': len(cases),
               'rate_hz': args.rate, 'sim_time_s': serial_rows[0]['sim_time_s'], 'serial': serial,
               'parallel': parallel, 'ratio': round(ratio, 3), 'ratio_target': RATIO_TARGET,
               'disagreements': differing, 'targets': targets,
               'targets_met': all(ok is not False for ok in targets.values()),
               'load_average_1min_after': machine_info().get('load_average_1min')}
    markdown_path, json_path = write_report(NAME, markdown(summary), summary, args.out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    print(f"serial {serial['cases_per_min']:.1f} cases/min, {parallel['workers']} workers "
          f"{parallel['cases_per_min']:.1f} cases/min: {ratio:.2f}x (target >= {RATIO_TARGET:g}x); "
          f"rows that differ: {len(differing)}")
    print(f'report: {markdown_path}, {json_path}')
    return 0 if not differing else 1
