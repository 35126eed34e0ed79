"""The sweep bench's report: its measured JSON (`tdrive_sim.bench.sweep`) to markdown.

`TARGETS` holds the targets as data; `judge` applies them to a summary and `markdown` renders it.
Run it again on a kept JSON with ``tdrive bench sweep --from FILE``.
"""
from __future__ import annotations

from tdrive_sim.bench.report_common import machine_section, meets

TARGETS = {
    'ratio': {'what': 'cases per minute on 2 workers over serial', 'min': 1.7, 'workers': 2},
    'rows_agree': {'what': 'rows that differ between the runs (status and figures per key)', 'max': 0},
}
"""The targets: two worker processes nearly double the throughput (the cluster's start and stop
counted), and the same case gives the same row in either process. The ratio is judged at 2 workers only."""


def judge(summary: dict) -> dict[str, bool | None]:
    """Each target met or not by a measured summary; the ratio None at another number of workers."""
    ratio = TARGETS['ratio']
    return {'ratio': meets(ratio, summary['ratio']) if summary['parallel']['workers'] == ratio['workers'] else None,
            'rows_agree': meets(TARGETS['rows_agree'], len(summary['disagreements']))}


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
             f"| {parallel['workers']} workers >= {TARGETS['ratio']['min']:g}x the serial cases per minute "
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
    return '\n'.join(lines) + '\n'
