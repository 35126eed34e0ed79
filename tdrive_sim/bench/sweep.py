"""`tdrive bench sweep`: the sweep engine's throughput, serial against a 2-worker LocalCluster.

The same cases (the prototype scene at --rate for --duration of sim time, one sensor seed each) run
in this process, one after the other (`run_cases(..., workers=1)`), and on a LocalCluster of
--workers processes (`local_cluster`, then `run_cases(..., scheduler=...)`), in one run. The two
take turns in --rounds rounds of the same cases, so that load from elsewhere on a shared machine
falls on both alike. The cluster's time includes its start and stop. Cases per minute and their
ratio are the figures; `sweep_report` holds the targets (a ratio of at least 1.7 with 2 workers, and
the rows of both agreeing: the same closed loop in another process) and renders the markdown;
``--from FILE`` reports a kept summary again.
"""
from __future__ import annotations

import argparse
import time

from tdrive_sim.bench import sweep_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, machine_info, output_options, progress,
                                     read_measured, write_report)
from tdrive_sim.cli import UsageError

NAME = 'sweep'
COMPARED = ('status', 'slip_events', 'jam_events', 'thrust_mean_N', 'thrust_max_N', 'regime_accuracy')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--cases', type=int, default=20, help='cases in each run (default 20)')
    parser.add_argument('--rate', type=float, default=500.0, help='control rate of the cases, Hz (default 500)')
    parser.add_argument('--duration', type=float, default=None,
                        help="sim time of each case, s (default: the prototype's 26 s)")
    parser.add_argument('--workers', type=int, default=2, help='worker processes of the cluster run (default 2)')
    parser.add_argument('--rounds', type=int, default=5,
                        help='turns of the two runs, each on cases/rounds of the cases (default 5)')
    add_report_arguments(parser, NAME)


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


def run(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    if not 2 <= args.cases <= 10000:
        raise UsageError(f'--cases: must be in [2, 10000], got {args.cases}')
    if not 2 <= args.workers <= 1024:
        raise UsageError(f'--workers: must be in [2, 1024], got {args.workers}')
    if not 1 <= args.rounds <= args.cases or args.cases % args.rounds:
        raise UsageError(f'--rounds: must divide --cases ({args.cases}), got {args.rounds}')
    check_out_dir(args.out)
    return report(measure(args), args)


def measure(args: argparse.Namespace) -> dict:
    """The two runs of the cases the options ask for: the measured summary (no verdicts)."""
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
    return {'bench': NAME, 'command': command_line(args), 'machine': machine, 'cases': len(cases),
            'rounds': args.rounds, 'rate_hz': args.rate, 'sim_time_s': runs['serial_rows'][0]['sim_time_s'],
            'serial': serial, 'parallel': parallel, 'cluster_start_s': round(runs['start_s'], 3),
            'cluster_stop_s': round(runs['stop_s'], 3),
            'ratio': round(parallel['cases_per_min'] / serial['cases_per_min'], 3),
            'ratio_target': sweep_report.TARGETS['ratio']['min'],
            'disagreements': disagreements(runs['serial_rows'], runs['cluster_rows']),
            'load_average_1min_after': machine_info().get('load_average_1min')}


def report(summary: dict, args: argparse.Namespace) -> int:
    """Judge a measured summary, write its markdown and JSON, and print the figures; 1 when rows differ."""
    summary['targets'] = sweep_report.judge(summary)
    summary['targets_met'] = all(ok is not False for ok in summary['targets'].values())
    markdown_path, json_path = write_report(NAME, sweep_report.markdown(summary), summary, args.out,
                                            json_copy=args.json)
    serial, parallel = summary['serial'], summary['parallel']
    print(f"serial {serial['cases_per_min']:.1f} cases/min, {parallel['workers']} workers "
          f"{parallel['cases_per_min']:.1f} cases/min: {summary['ratio']:.2f}x "
          f"(target >= {sweep_report.TARGETS['ratio']['min']:g}x); rows that differ: {len(summary['disagreements'])}")
    print(f'report: {markdown_path}, {json_path}')
    return 0 if summary['targets']['rows_agree'] else 1
