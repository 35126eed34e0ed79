"""`tdrive bench sweep`: the sweep engine's throughput, serial against a 2-worker LocalCluster.

The same cases (the prototype scene at --rate for --duration of sim time, one sensor seed each) run
in this process, one after the other (`run_cases(..., workers=1)`), and on a LocalCluster of
--workers processes (`local_cluster`, then `run_cases(..., scheduler=...)`), in one run. The two
take turns in --rounds rounds of the same cases, so that load from elsewhere on a shared machine
falls on both alike. The cluster's time includes its start and stop. Cases per minute and their
ratio are the figures; the target is a ratio of at least 1.7 with 2 workers. The rows of both must
agree (status and figures per key: the same closed loop in another process).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tdrive_sim.bench.common import (check_out_dir, machine_info, output_options, progress,
                                     write_report)
from tdrive_sim.bench.report_common import machine_section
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
    parser.add_argument('--rounds', type=int, default=5,
                        help='turns of the two runs, each on cases/rounds of the cases (default 5)')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of sweep.md and sweep.json (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary dict to FILE')


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench sweep', f'--cases {args.cases}', f'--rate {args.rate:g}', f'--workers {args.workers}',
             f'--rounds {args.rounds}']
    if args.duration is not None:
        parts.append(f'--duration {args.duration:g}')
    return ' '.join(parts + output_options(args))


def bench_cases(cases: int, rate: float, duration: float | None) -> list[dict]:
    """The prototype at `rate` (and `duration`), `cases` replicates: one sensor seed each."""
    from tdrive_sim.sweep import parse_sweep, sweep_cases

    fixed = {'rate': rate} if duration is None else {'rate': rate, 'duration': duration}
    return sweep_cases(parse_sweep({'scene': 'prototype', 'fixed': fixed, 'replicates': cases}, name=NAME))


def run_figures(label: str, workers: int, wall: float, rows: list[dict]) -> dict:
    """A run's time, cases per minute and mean time per case (the closed loop's own, in its process)."""
    case_times = [row['wall_time_s'] for row in rows if row.get('wall_time_s') is not None]
    errors = sum(row['status'] == 'error' for row in rows)
    return {'run': label, 'workers': workers, 'cases': len(rows), 'errors': errors,
            'wall_s': round(wall, 3), 'cases_per_min': round(60.0 * len(rows) / wall, 3),
            'case_time_mean_s': round(sum(case_times) / max(len(case_times), 1), 3),
            'processes': len({row['worker'] for row in rows})}


def timed(function, *args, **kwargs) -> tuple[float, object]:
    started = time.perf_counter()
    result = function(*args, **kwargs)
    return time.perf_counter() - started, result


def turns(cases: list[dict], workers: int, rounds: int) -> dict:
    """Serial and cluster runs of the cases, taking turns round by round; their times and rows."""
    from tdrive_sim.sweep import local_cluster, run_case, run_cases

    size = len(cases) // rounds
    out = {'serial_s': 0.0, 'cluster_s': 0.0, 'serial_rows': [], 'cluster_rows': []}
    out['start_s'], cluster = timed(local_cluster, workers)
    try:
        for k in range(rounds):
            chunk = cases[k * size:(k + 1) * size]
            progress(NAME, f'round {k + 1} of {rounds}: {len(chunk)} cases serial, then on {workers} workers')
            wall, rows = timed(run_cases, run_case, chunk, workers=1)
            out['serial_s'] += wall
            out['serial_rows'] += rows
            wall, rows = timed(run_cases, run_case, chunk, scheduler=cluster.scheduler_address)
            out['cluster_s'] += wall
            out['cluster_rows'] += rows
    finally:
        out['stop_s'], _ = timed(cluster.close)
    out['cluster_s'] += out['start_s'] + out['stop_s']
    return out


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
             'of sim time, one sensor seed each, through `tdrive_sim.sweep.run_cases` with `run_case`: in this '
             f"process, and on a LocalCluster of {parallel['workers']} worker processes (one thread each), taking "
             f"turns in {summary['rounds']} rounds of {summary['cases'] // summary['rounds']} cases. The cluster's "
             f"time includes its start ({summary['cluster_start_s']:.1f} s) and stop "
             f"({summary['cluster_stop_s']:.1f} s).", '',
             '## Target', '', '| target | measured | |', '|---|---|---|',
             f"| {parallel['workers']} workers >= {RATIO_TARGET:g}x the serial cases per minute "
             f"| {summary['ratio']:.2f}x | {met} |", '',
             '## Runs', '',
             '| run | processes | wall (s) | cases per minute | mean time per case (s) | errors |',
             '|---|---|---|---|---|---|']
    for run in (serial, parallel):
        lines.append(f"| {run['run']} | {run['processes']} | {run['wall_s']:.1f} | {run['cases_per_min']:.1f} "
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
    if not 1 <= args.rounds <= args.cases or args.cases % args.rounds:
        raise UsageError(f'--rounds: must divide --cases ({args.cases}), got {args.rounds}')
    check_out_dir(args.out)
    from tdrive_control.parameters import ParameterError

    try:
        cases = bench_cases(args.cases, args.rate, args.duration)
    except ParameterError as error:
        raise UsageError(str(error)) from None
    machine = machine_info()
    runs = turns(cases, args.workers, args.rounds)
    serial = run_figures('serial, in this process', 1, runs['serial_s'], runs['serial_rows'])
    parallel = run_figures(f'LocalCluster, {args.workers} workers', args.workers, runs['cluster_s'],
                           runs['cluster_rows'])
    ratio = parallel['cases_per_min'] / serial['cases_per_min']
    differing = disagreements(runs['serial_rows'], runs['cluster_rows'])
    targets = {'ratio': ratio >= RATIO_TARGET if args.workers == 2 else None, 'rows_agree': not differing}
    summary = {'bench': NAME, 'command': command_line(args), 'machine': machine, 'cases': len(cases),
               'rounds': args.rounds, 'rate_hz': args.rate, 'sim_time_s': runs['serial_rows'][0]['sim_time_s'],
               'serial': serial, 'parallel': parallel, 'cluster_start_s': round(runs['start_s'], 3),
               'cluster_stop_s': round(runs['stop_s'], 3), 'ratio': round(ratio, 3), 'ratio_target': RATIO_TARGET,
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
