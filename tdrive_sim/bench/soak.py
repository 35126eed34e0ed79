"""`tdrive bench soak [--minutes 10]`: the stack at 1 kHz for minutes, with the recorder; no drops and
no memory growth.

The whole stack as processes, as `tdrive bench loop` runs it (`loop.run_stack`: the prototype scene,
1000 Hz, real_time_factor 1, the recorder on, no anchor pair), for ``--minutes`` of sim time; every
process's VmRSS and CPU time read each second from /proc. Asserted: no message dropped (the
recorder lost nothing, nothing was lost in transport, no sample went unanswered but the last one,
which the plant publishes just before it exits), and the resident memory of every process grew by
less than 5 % from the first minute of stepping to the last (the mean VmRSS of each).

Run on demand, not in the test suite: it writes docs/bench/soak.md and soak.json (or --out; the
assertions as data and the markdown in `soak_report`, ``--from FILE`` again from a kept summary) and
exits 1 when an assertion fails.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from tdrive_sim.bench import loop, soak_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, machine_info, output_options, progress,
                                     read_measured, rounded, write_report)
from tdrive_sim.bench.report_common import verdict_lines
from tdrive_sim.cli import UsageError

NAME = 'soak'
DEFAULT_MINUTES = 10.0
RATE = 1000.0
SAMPLE_PERIOD_S = 1.0
WINDOW_S = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `tdrive bench soak`."""
    parser.add_argument('--minutes', type=float, default=DEFAULT_MINUTES,
                        help=f'sim time to run, in minutes (default {DEFAULT_MINUTES:g}; at least 2)')
    parser.add_argument('--rate', type=float, default=RATE, help=f'sensor rate, Hz (default {RATE:g})')
    parser.add_argument('--keep', type=Path, default=None, metavar='DIR',
                        help='keep the run (params, logs, bag, metrics) under DIR (default: removed at the end)')
    add_report_arguments(parser, NAME)


def rss_growth(samples: list, t0: float, t1: float, window: float = WINDOW_S) -> dict:
    """Mean VmRSS over the first and the last `window` s of [t0, t1], and the growth between them.

    Parameters
    ----------
    samples : list of tuple
        (monotonic time s, CPU clock ticks, VmRSS kB) of one process, one a second.
    t0, t1 : float
        The stepping window (s, the samples' clock).
    window : float
        The length of a window (s).

    Returns
    -------
    dict
        ``first_mb``, ``last_mb``, ``growth`` (relative) and ``max_mb``; None values where a window
        has no sample.

    """
    first = [s[2] for s in samples if t0 <= s[0] <= t0 + window]
    last = [s[2] for s in samples if t1 - window <= s[0] <= t1]
    if not first or not last:
        return {'first_mb': None, 'last_mb': None, 'growth': None}
    a, b = sum(first) / len(first) / 1024.0, sum(last) / len(last) / 1024.0
    return {'first_mb': a, 'last_mb': b, 'growth': (b - a) / a if a > 0 else None,
            'max_mb': max(s[2] for s in samples if t0 <= s[0] <= t1) / 1024.0}


def rss_per_minute(samples: list, t0: float, t1: float, window: float = WINDOW_S) -> list[float | None]:
    """Mean VmRSS of each successive `window` s of [t0, t1] (the last one may be shorter).

    Parameters
    ----------
    samples, t0, t1, window
        As in `rss_growth`.

    Returns
    -------
    list of float or None
        MB per window; None for a window without a sample.

    """
    out = []
    start = t0
    while start < t1 - 1e-9:
        end = start + window
        values = [s[2] for s in samples if start <= s[0] < end or (end >= t1 and start <= s[0] <= t1)]
        out.append(sum(values) / len(values) / 1024.0 if values else None)
        start += window
    return out


def command_line(args: argparse.Namespace) -> str:
    """The command that repeats this run, for the report."""
    parts = [f'tdrive bench soak --minutes {args.minutes:g}']
    if args.rate != RATE:
        parts.append(f'--rate {args.rate:g}')
    parts += output_options(args)
    return ' '.join(parts)


def run(args: argparse.Namespace) -> int:
    """Run the soak (or read a kept one), write its report; 0 when both assertions hold, 1 otherwise."""
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    if not args.minutes >= 2:
        raise UsageError(f'--minutes must be at least 2 (a first and a last minute); got {args.minutes:g}')
    if not 1.0 <= args.rate <= 20000.0:
        raise UsageError('--rate must be in [1, 20000] Hz')
    check_out_dir(args.out)
    return report(measure(args), args)


def measure(args: argparse.Namespace) -> dict:
    """The soak run and its memory per minute: the measured summary (no verdicts)."""
    keep = args.keep is not None
    work = Path(args.keep) if keep else Path(tempfile.mkdtemp(prefix='tdrive-bench-soak-'))
    work.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    progress(NAME, f'{args.rate:g} Hz for {args.minutes:g} min of sim time, recorder on (load {loop.loadavg()[0]})')
    try:
        result = loop.run_stack('soak', work, rate=args.rate, duration=args.minutes * 60.0, anchor=False,
                                sample_rss=True, sample_period=SAMPLE_PERIOD_S)
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    samples = result.pop('samples', {})
    result.pop('run_dir', None)
    pm = result.get('plant_metrics') or {}
    t1 = samples['plant'][-1][0] if samples.get('plant') else None
    t0 = t1 - pm['wall_time_s'] if t1 is not None and pm else None
    summary = {
        'bench': NAME, 'command': command_line(args), 'machine': machine, 'rate_hz': args.rate,
        'minutes': args.minutes,
        'rss': {name: (rss_growth(samples.get(name, []), t0, t1) if t0 is not None else {'growth': None})
                for name in loop.NODES},
        'run': result,
        'rss_per_minute_mb': {name: rss_per_minute(samples.get(name, []), t0, t1) for name in loop.NODES}
        if t0 is not None else {},
    }
    if args.minutes < DEFAULT_MINUTES:
        summary['note'] = (f'A {args.minutes:g}-minute run (the soak is specified for {DEFAULT_MINUTES:g}): it checks '
                           'the soak itself; with only two minutes the first and the last minute are adjacent.')
    return rounded(summary)


def report(summary: dict, args: argparse.Namespace) -> int:
    """Judge a measured summary, write its markdown and JSON, and print the verdicts."""
    summary['assertions'] = soak_report.judge(summary)
    markdown_path, json_path = write_report(NAME, soak_report.markdown(summary), summary, args.out,
                                            json_copy=args.json)
    print('\n'.join(verdict_lines(summary['assertions'])))
    print(f'report: {markdown_path}, {json_path}')
    return 0 if all(assertion['pass'] for assertion in summary['assertions'].values()) else 1
