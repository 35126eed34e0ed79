"""`tdrive sweep SWEEP.yaml [--workers N | --scheduler ADDRESS] [--out RESULTS] [--json FILE]`: many cases
of the offline closed loop, one results row each (`tdrive_sim.sweep`); `tdrive sweep report RESULTS
[--out DIR] [--json FILE]`: plots of the figures against each swept parameter (`tdrive_sim.sweep_report`).

Progress (done, failed, cases per minute, time left) goes to stderr, the closing summary to stdout.
Run again, a sweep skips the cases its results table holds (but those with status error).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('sweep', metavar='SWEEP.yaml|report',
                        help='sweep file or shipped sweep name (e.g. example); or `report`, then RESULTS')
    parser.add_argument('results', nargs='?', metavar='RESULTS', help='with `report`: the results table to plot')
    parser.add_argument('--workers', type=int, metavar='N',
                        help='worker processes on this machine (default: one per core; 1: in this process)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='run on an existing dask cluster, by its scheduler address (tcp://HOST:8786)')
    parser.add_argument('--out', metavar='PATH',
                        help='the results table (default out/sweeps/NAME.parquet); with `report`: the plots\' '
                             'directory (default RESULTS_report beside it)')
    parser.add_argument('--json', metavar='FILE', help='write the summary as JSON to FILE')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')


def run(args: argparse.Namespace) -> int:
    from tdrive_sim.cli import UsageError

    if args.sweep == 'report':
        if args.results is None:
            raise UsageError('report: the results table is required: tdrive sweep report RESULTS')
        if args.workers is not None or args.scheduler is not None:
            raise UsageError('report: --workers and --scheduler are for running a sweep')
        return _report(args)
    if args.results is not None:
        raise UsageError(f'unexpected argument {args.results!r} (only `tdrive sweep report` takes RESULTS)')
    if args.workers is not None and args.scheduler is not None:
        raise UsageError('--workers: not with --scheduler (the cluster has its own workers)')
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise UsageError(f'--workers: must be in [1, 1024], got {args.workers}')
    return _sweep(args)


def _sweep(args: argparse.Namespace) -> int:
    import collections
    import sys
    import time

    from tdrive_control.parameters import ParameterError
    from tdrive_sim.cli import UsageError
    from tdrive_sim.sweep import load_sweep, run_case, run_cases, stderr_progress, sweep_cases

    try:
        spec = load_sweep(args.sweep)
        cases = sweep_cases(spec)
    except ParameterError as error:
        raise UsageError(f'{args.sweep}: {error}') from None
    results = Path(args.out) if args.out else Path('out') / 'sweeps' / f'{spec.name}.parquet'
    if results.is_dir():
        raise UsageError(f'--out: names the results file; {results} is a directory')
    where = args.scheduler or (f'{args.workers} worker(s)' if args.workers else 'one worker per core')
    print(f'tdrive sweep {spec.name}: {len(cases)} cases on {where}, results {results}', file=sys.stderr)
    started = time.monotonic()
    final = {}

    def show(state) -> None:
        final['state'] = state
        if not args.quiet:
            stderr_progress(f'tdrive sweep {spec.name}')(state)

    try:
        rows = run_cases(run_case, cases, results=results, workers=args.workers, scheduler=args.scheduler,
                         progress=show)
    except ParameterError as error:
        raise UsageError(str(error)) from None
    finally:
        if not args.quiet:
            print(file=sys.stderr)
    state = final['state']
    summary = {'sweep': spec.name, 'results': str(results), 'cases': len(cases), 'ran': state.done,
               'skipped': state.skipped, 'failed': state.failed, 'wall_time_s': round(time.monotonic() - started, 3),
               'cases_per_min': round(state.rate_per_min, 2), 'workers': args.scheduler or args.workers,
               'statuses': dict(collections.Counter(row['status'] for row in rows))}
    print(f"sweep {spec.name}: {summary['cases']} cases, {summary['ran']} run ({summary['failed']} failed), "
          f"{summary['skipped']} from before, in {summary['wall_time_s']:.1f} s "
          f"({summary['cases_per_min']:.1f} cases/min); "
          + ', '.join(f'{status} {count}' for status, count in sorted(summary['statuses'].items())))
    print(f'results: {results}')
    _write_json(args.json, summary)
    return 0


def _report(args: argparse.Namespace) -> int:
    from tdrive_sim.cli import UsageError
    from tdrive_sim.sweep_report import write_report

    results = Path(args.results)
    if not results.is_file():
        raise UsageError(f'RESULTS: no file {results}')
    out = Path(args.out) if args.out else results.with_name(f'{results.stem}_report')
    if out.exists() and not out.is_dir():
        raise UsageError(f'--out must be a directory; {out} is a file')
    try:
        summary = write_report(results, out)
    except ValueError as error:
        raise UsageError(f'{results}: {error}') from None
    print(f"{summary['cases']} cases, swept: {', '.join(summary['swept']) or 'nothing'}; report {out / 'report.md'}")
    _write_json(args.json, summary)
    return 0


def _write_json(path: str | None, summary: dict) -> None:
    import json

    if path:
        with open(path, 'w', encoding='utf-8') as stream:
            json.dump(summary, stream, indent=2)
