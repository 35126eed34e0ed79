"""`tdrive bench soak [--minutes 10]`: the stack at 1 kHz for minutes, with the recorder; no drops and
no memory growth.

The whole stack as processes, as `tdrive bench loop` runs it (`loop.run_stack`: the prototype scene,
1000 Hz, real_time_factor 1, the recorder on, no anchor pair), for ``--minutes`` of sim time; every
process's VmRSS and CPU time read each second from /proc. Asserted: no message dropped (the
recorder lost nothing, nothing was lost in transport, no sample went unanswered but the last one,
which the plant publishes just before it exits), and the resident memory of every process grew by
less than 5 % from the first minute of stepping to the last (the mean VmRSS of each).

Run on demand, not in the test suite: it writes docs/bench/soak.md and soak.json (or --out) and
exits 1 when an assertion fails.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path

from tdrive_sim.bench import loop
from tdrive_sim.bench.common import check_out_dir, machine_info, output_options, progress, rounded, write_report
from tdrive_sim.bench.report_common import fmt, machine_section, short
from tdrive_sim.cli import UsageError

NAME = 'soak'
DEFAULT_MINUTES = 10.0
RATE = 1000.0
RSS_GROWTH_LIMIT = 0.05
SAMPLE_PERIOD_S = 1.0
WINDOW_S = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `tdrive bench soak`."""
    parser.add_argument('--minutes', type=float, default=DEFAULT_MINUTES,
                        help=f'sim time to run, in minutes (default {DEFAULT_MINUTES:g}; at least 2)')
    parser.add_argument('--rate', type=float, default=RATE, help=f'sensor rate, Hz (default {RATE:g})')
    parser.add_argument('--keep', type=Path, default=None, metavar='DIR',
                        help='keep the run (params, logs, bag, metrics) under DIR (default: removed at the end)')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of soak.md and soak.json (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary dict to FILE')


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


def markdown(summary: dict) -> str:
    """docs/bench/soak.md from the summary `run` builds."""
    m, r = summary['machine'], summary['run']
    pm = r.get('plant_metrics') or {}
    lines = [
        '# Soak: the stack at 1 kHz with the recorder, for minutes',
        '',
        f"Made by `{summary['command']}` on {m['date']}, {m['cpu']}, {m['cores']} cores, {m['python']}. "
        f"Load average (1, 5, 15 min) at the start: {', '.join(map(str, r['load_start']))}; at the end: "
        f"{', '.join(map(str, r['load_end']))}.",
        '',
        f"The whole stack as processes (as `tdrive run` / `tdrive bench loop` start it), scene `{loop.SCENE}`, "
        f"{summary['rate_hz']:g} Hz, real_time_factor 1, {summary['minutes']:g} min of sim time: "
        f"{pm.get('sim_time_s', math.nan):.1f} s of sim time in {pm.get('wall_time_s', math.nan):.1f} s of wall time "
        f"({pm.get('sample_rate_hz', math.nan):.0f} samples/s).",
        '',
        '## Assertions',
        '',
        '| assertion | measured | |',
        '|---|---|---|',
    ]
    a = summary['assertions']
    d = a['no_drops']['measured']
    lines.append(f"| no messages dropped | {d.get('total')} dropped (recorder and transport), "
                 f"{d.get('samples_unanswered')} samples unanswered (the last one excepted) | "
                 f"{'PASS' if a['no_drops']['pass'] else 'FAIL'} |")
    growth = a['rss_growth']['measured']
    worst = max((g for g in growth.values() if g is not None), default=None)
    lines.append(f"| RSS growth of every process < {100 * RSS_GROWTH_LIMIT:g} % (first minute to last) | "
                 f"worst {fmt(None if worst is None else 100 * worst, '.2f')} % | "
                 f"{'PASS' if a['rss_growth']['pass'] else 'FAIL'} |")
    lines += ['', '## Memory and CPU per process', '',
              '| process | RSS first minute MB | last minute MB | growth | max MB | CPU % of one core |',
              '|---|---|---|---|---|---|']
    for name in loop.NODES:
        g = summary['rss'].get(name, {})
        lines.append(f"| {name} | {fmt(g.get('first_mb'), '.1f')} | {fmt(g.get('last_mb'), '.1f')} | "
                     f"{fmt(None if g.get('growth') is None else 100 * g['growth'], '+.2f')} % | "
                     f"{fmt(g.get('max_mb'), '.1f')} | {fmt((r.get('cpu_percent') or {}).get(name), '.0f')} |")
    per_minute = summary.get('rss_per_minute_mb') or {}
    if per_minute:
        n = max(len(v) for v in per_minute.values())
        lines += ['', 'Mean RSS (MB) of each wall-clock minute of the stepping window:', '',
                  '| process | ' + ' | '.join(f'min {i + 1}' for i in range(n)) + ' |',
                  '|---|' + '---|' * n]
        for name, values in per_minute.items():
            lines.append(f'| {name} | ' + ' | '.join(fmt(v, '.1f') for v in values) + ' |')
    dr = r.get('dropped') or {}
    if dr:
        lines += ['', '## Drops', '', '```', json.dumps({k: dr[k] for k in ('recorder', 'transport',
                                                                            'recorder_late_start_s',
                                                                            'samples_unanswered', 'total')},
                                                        indent=2), '```']
    lines += ['', f"Loop latency (sample -> command, plant's steady clock): p50 "
              f"{fmt((pm.get('latency_ms') or {}).get('p50'), '.2f')} ms, p99 "
              f"{fmt((pm.get('latency_ms') or {}).get('p99'), '.2f')} ms; plant lag events "
              f"{pm.get('lag_events')}."]
    if summary.get('note'):
        lines += ['', summary['note']]
    lines += ['', *machine_section(m)]
    return '\n'.join(lines) + '\n'


def run(args: argparse.Namespace) -> int:
    """Run the soak, write its report; 0 when both assertions hold, 1 otherwise."""
    if not args.minutes >= 2:
        raise UsageError(f'--minutes must be at least 2 (a first and a last minute); got {args.minutes:g}')
    if not 1.0 <= args.rate <= 20000.0:
        raise UsageError('--rate must be in [1, 20000] Hz')
    check_out_dir(args.out)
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
    rss = {name: (rss_growth(samples.get(name, []), t0, t1) if t0 is not None else {'growth': None})
           for name in loop.NODES}
    dropped = result.get('dropped') or {}
    unanswered = dropped.get('samples_unanswered')
    unanswered_beyond_last = None if unanswered is None else max(unanswered - 1, 0)
    no_drops = (bool(dropped) and dropped.get('total') == 0 and unanswered_beyond_last == 0
                and not dropped.get('unknown'))
    growth = {name: g.get('growth') for name, g in rss.items()}
    rss_ok = all(g is not None and g < RSS_GROWTH_LIMIT for g in growth.values())
    summary = {
        'bench': NAME, 'command': command_line(args), 'machine': machine, 'rate_hz': args.rate,
        'minutes': args.minutes,
        'assertions': {'no_drops': {'pass': no_drops, 'measured': {'total': dropped.get('total'),
                                                                   'samples_unanswered': unanswered_beyond_last}},
                       'rss_growth': {'pass': rss_ok, 'measured': growth}},
        'rss': rss, 'run': result,
        'rss_per_minute_mb': {name: rss_per_minute(samples.get(name, []), t0, t1) for name in loop.NODES}
        if t0 is not None else {},
    }
    if args.minutes < DEFAULT_MINUTES:
        summary['note'] = (f'A {args.minutes:g}-minute run (the soak is specified for {DEFAULT_MINUTES:g}): it checks '
                           'the soak itself; with only two minutes the first and the last minute are adjacent.')
    summary = rounded(summary)
    markdown_path, json_path = write_report(NAME, markdown(summary), summary, args.out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    for name, assertion in summary['assertions'].items():
        print(f"{name}: {'PASS' if assertion['pass'] else 'FAIL'} ({short(assertion['measured'])})")
    print(f'report: {markdown_path}, {json_path}')
    return 0 if no_drops and rss_ok else 1
