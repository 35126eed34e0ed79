"""The soak's report: its measured JSON (`tdrive_sim.bench.soak`) to markdown.

`TARGETS` holds the two assertions as data; `judge` applies them to a summary and `markdown`
renders it. Run it again on a kept JSON with ``tdrive bench soak --from FILE``.
"""
from __future__ import annotations

import json
import math

from tdrive_sim.bench.loop_report import NODES, SCENE
from tdrive_sim.bench.report_common import fmt, machine_section, meets

TARGETS = {
    'no_drops': {'what': 'messages dropped (recorder and transport) and samples unanswered but the last',
                 'max': 0},
    'rss_growth': {'what': "every process's mean VmRSS, growth from the first minute of stepping to the last",
                   'below': 0.05},
}
"""The assertions: the plant publishes its last sample just before it exits, so that one may go
unanswered; memory that grows by 5 % in minutes is a leak, not the allocator settling."""


def judge(summary: dict) -> dict:
    """Each assertion on a measured summary: pass, and the figures it rests on."""
    dropped = summary['run'].get('dropped') or {}
    unanswered = dropped.get('samples_unanswered')
    beyond_last = None if unanswered is None else max(unanswered - 1, 0)
    no_drops = (bool(dropped) and not dropped.get('unknown')
                and all(meets(TARGETS['no_drops'], n) for n in (dropped.get('total'), beyond_last)))
    growth = {name: entry.get('growth') for name, entry in summary['rss'].items()}
    below = TARGETS['rss_growth']['below']
    return {'no_drops': {'pass': no_drops, 'measured': {'total': dropped.get('total'),
                                                        'samples_unanswered': beyond_last}},
            'rss_growth': {'pass': all(g is not None and g < below for g in growth.values()), 'measured': growth}}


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
        f"The whole stack as processes (as `tdrive run` / `tdrive bench loop` start it), scene `{SCENE}`, "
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
    lines.append(f"| RSS growth of every process < {100 * TARGETS['rss_growth']['below']:g} % (first minute to last) | "
                 f"worst {fmt(None if worst is None else 100 * worst, '.2f')} % | "
                 f"{'PASS' if a['rss_growth']['pass'] else 'FAIL'} |")
    lines += ['', '## Memory and CPU per process', '',
              '| process | RSS first minute MB | last minute MB | growth | max MB | CPU % of one core |',
              '|---|---|---|---|---|---|']
    for name in NODES:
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
