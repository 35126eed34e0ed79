"""The exit bench's report: its measured JSON (`tdrive_sim.bench.exit`) to markdown.

No targets: the figures are the exit's time error (the detector's exit less the truth's, negative when
early) of the law in use and of the fit, per group of training runs. ``tdrive bench exit --from FILE``
renders a kept JSON again.
"""
from __future__ import annotations

from tdrive_sim.bench.report_common import machine_section

GROUPS = ('grid', 'tuning', 'shipped')


def markdown(summary: dict) -> str:
    fit = summary['fit']
    lines = [
        '# Step exit law (`tdrive bench exit`)', '',
        f"Made by `{summary['command']}`. The stage detector leaves a step `step_exit_law . exit_law_terms(k, e, m, f)`"
        ''' half-widths past its foot (docs/detector.md, "The step's foot"). Fitted by least squares on the'''
        ' training runs only (the prototype geometry grid, the 24 tuning draws, the shipped prototype and'
        f" orbit at noise seeds 1-3, these weighted {summary['shipped_weight']:g}); no held-out draw is run here.",
        '',
        f"Truth crossings: {fit['crossings']}, with one detected foot: {fit['crossings_found']};"
        f" fitted on {fit['points']} (steps over 1 mm).", '',
        '## Exit time error (ms: the detector\'s exit less the truth\'s)', '',
        '| law | ' + ' | '.join(f'{g}: median / abs median / abs p90 (crossings)' for g in GROUPS) + ' |',
        '|---|' + '---|' * len(GROUPS)]
    for name, groups in fit['errors'].items():
        cells = [f"{groups[g]['median_ms']:.0f} / {groups[g]['abs_median_ms']:.0f} / {groups[g]['abs_p90_ms']:.0f}"
                 f" ({groups[g]['crossings']})" if g in groups else '-' for g in GROUPS]
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    lines += ['', '## Coefficients', '',
              'The fit (paste into `STEP_EXIT_LAW`, tdrive_control/detector.py, to use it):', '',
              '    (' + ', '.join(f'{c:.4g}' for c in fit['coefficients']) + ')', '',
              'In use:', '', '    (' + ', '.join(f'{c:.4g}' for c in summary['in_use']) + ')', '',
              '## Runs', '', '| group | run | scene | status |', '|---|---|---|---|',
              *(f"| {r['group']} | {r['label']} | {r['scene']} | {r['status_run']} |" for r in summary['runs']), '',
              *machine_section(summary['machine'])]
    return '\n'.join(lines)
