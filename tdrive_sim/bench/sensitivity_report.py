"""The sensitivity bench's report: its measured JSON (`tdrive_sim.bench.sensitivity`) to markdown.

No targets: the figures are each comparable Table 1 cell's relative error (docs/paper.md), counted
within `WITHIN`, per setting, step share and held-out seed. Run it again on a kept JSON with
``tdrive bench sensitivity --from FILE`` (the figure, paper_friction.png, is drawn by the run).
"""
from __future__ import annotations

from tdrive_sim.bench.report_common import machine_section

MARGIN, RELEASE = 'preload_controller.traction_margin', 'preload_controller.preload_release_rate_max'
SHIPPED = {MARGIN: 1.9, RELEASE: 7.5}
"""The controller's shipped values of the two settings (`tdrive sim --list-parameters`)."""
SETTINGS = (('as shipped', {}), ('traction margin -10 %', {MARGIN: 0.9}), ('traction margin +10 %', {MARGIN: 1.1}),
            ('release rate -50 %', {RELEASE: 0.5}), ('release rate +50 %', {RELEASE: 1.5}))
"""Each case of the sensitivity: its label and the factors on the shipped values."""
STEP_SHARES = (0.01, 0.03, 0.05, 0.10)
PLANT_SHARE = 0.03
"""The plant's own step share: the settings' and the seeds' tables are scored at it."""
WITHIN = 0.10
"""A cell's relative error counted as close to Table 1's."""
CELLS = ('2:preload_N', '2:embedment_mm', '4:speed_mm_s', '4:preload_N', '4:embedment_mm', '5:speed_mm_s',
         '5:preload_N', '5:embedment_mm', '6:speed_mm_s', '6:preload_N', '6:embedment_mm')
SHORT = {'speed_mm_s': 'v', 'preload_N': 'F', 'embedment_mm': 'd'}


def _header() -> list[str]:
    names = [f"{cell.split(':')[0]} {SHORT[cell.split(':')[1]]}" for cell in CELLS]
    return ['| run | ' + ' | '.join(names) + f' | within {100 * WITHIN:g} % | fall ratios (ADAMS 0.789, 0.813) |',
            '|---|' + '---:|' * len(names) + '---:|---|']


def _line(label: str, figures: dict) -> str:
    errors = [figures['cells'].get(cell) for cell in CELLS]
    within = sum(e is not None and abs(e) <= WITHIN for e in errors)
    cells = ['-' if e is None else f'{e:+.1%}' for e in errors]
    ratios = ', '.join(f'{r:.3f}' for r in figures['fall_ratios']) or '-'
    return f'| {label} | ' + ' | '.join(cells) + f' | {within} of {len(CELLS)} | {ratios} |'


def markdown(summary: dict) -> str:
    rows, shipped, settings = summary['rows'], summary['shipped'], len(SETTINGS)
    lines = ['# Table 1 sensitivity: the comparable cells against the settings', '',
             f"Made by `{summary['command']}` on {summary['machine']['date']}: the shipped prototype (26 s of sim "
             f"time at {summary['rate_hz']:g} Hz, sensor noise on, the detector's regimes) through "
             '`tdrive_sim.sweep.run_cases`, one sensor seed a case. Cells: relative error of our extreme per stage '
             "over the deployment against Table 1's (v speed, F preload, d embedment); stage 2's speed and stage 3 "
             'are not comparable (docs/paper.md). Fall ratios: of the three transition preload peaks.', '',
             '## The controller\'s settings (seed 1, the truth\'s step share 3 %)', '',
             f"Traction margin shipped {shipped[MARGIN]:g}, release rate (`preload_release_rate_max`) shipped "
             f"{shipped[RELEASE]:g} N/s.", '', *_header()]
    for row in rows[:settings]:
        lines.append(_line(row['label'], row['shares'][f'{PLANT_SHARE:g}']))
    lines += ['', "## The truth's step share (seed 1, as shipped)", '',
              'The share of the contact force off the flat wall above which the truth calls the rolling '
              'transitional (stage 5); the run is the same, only its labels move.', '', *_header()]
    for share in summary['step_shares']:
        lines.append(_line(f'{share:.0%}' + (' (the plant)' if share == PLANT_SHARE else ''),
                           rows[0]['shares'][f'{share:g}']))
    lines += ['', '## Held-out noise seeds (as shipped, step share 3 %)', '',
              'No setting was fitted on these seeds.', '', *_header()]
    for row in rows[settings:]:
        lines.append(_line(f"seed {row['sensors.seed']}", row['shares'][f'{PLANT_SHARE:g}']))
    lines += ['', '## Runs', '', '| run | status | slips | jams | detector accuracy | thrust mean (N) | wall (s) |',
              '|---|---|---:|---:|---:|---:|---:|']
    for row in rows:
        lines.append(f"| {row['label']} | {row['status']} | {row['slip_events']} | {row['jam_events']} | "
                     f"{row['regime_accuracy']:.4f} | {row['thrust_mean_N']:.2f} | {row['wall_time_s']:.1f} |")
    lines += ['', '![Fig. 22/23 analogue](paper_friction.png)', '', *machine_section(summary['machine'])]
    return '\n'.join(lines) + '\n'
