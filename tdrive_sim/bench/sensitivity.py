"""`tdrive bench sensitivity`: how much each comparable Table 1 cell depends on a setting (docs/paper.md).

The shipped prototype (26 s, one sensor seed a case) through `tdrive_sim.sweep.run_cases`: as shipped,
with the controller's traction margin at -10 % and +10 %, and its preload release rate at -50 % and
+50 %; then as shipped on the held-out noise seeds (default 2-4), which no setting was fitted on. Every
run is scored with the truth's step share at 1, 3 (the plant's), 5 and 10 %, relabelled from the
recorded step share (`tdrive_sim.paper.relabel_stages`; the controller never reads the truth, so the
run is the same). The figures: each comparable cell's relative error and the peaks' fall ratios less
ADAMS's. The baseline run also draws the paper's Fig. 22/23 (paper_friction.png).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from tdrive_sim.bench.common import (check_out_dir, default_out_dir, machine_info, output_options,
                                     progress, write_report)
from tdrive_sim.bench.report_common import machine_section
from tdrive_sim.cli import UsageError

NAME = 'sensitivity'
MARGIN, RELEASE = 'preload_controller.traction_margin', 'preload_controller.preload_release_rate_max'
SHIPPED = {MARGIN: 1.9, RELEASE: 7.5}
"""The controller's shipped values of the two settings (`tdrive sim --list-parameters`)."""
SETTINGS = (('as shipped', {}), ('traction margin -10 %', {MARGIN: 0.9}), ('traction margin +10 %', {MARGIN: 1.1}),
            ('release rate -50 %', {RELEASE: 0.5}), ('release rate +50 %', {RELEASE: 1.5}))
"""Each case of the sensitivity: its label and the factors on the shipped values."""
STEP_SHARES = (0.01, 0.03, 0.05, 0.10)
PLANT_SHARE = 0.03


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--seeds', default='2,3,4', help='held-out sensor seeds run as shipped (default 2,3,4)')
    parser.add_argument('--rate', type=float, default=1000.0, help='control rate of the cases, Hz (default 1000)')
    parser.add_argument('--workers', type=int, default=1, help='worker processes (default 1: in this process)')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of sensitivity.md, .json and paper_friction.png (default docs/bench)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary dict to FILE')


def cases(seeds: list[int], rate: float) -> list[dict]:
    """The sweep's cases: the settings at seed 1, then the shipped settings at each held-out seed."""
    from tdrive_sim.sweep import case_key

    out = []
    for label, factors in SETTINGS:
        out.append({'label': label, 'rate': rate, 'sensors.seed': 1,
                    **{name: round(SHIPPED[name] * factor, 6) for name, factor in factors.items()}})
    out += [{'label': f'as shipped, seed {seed}', 'rate': rate, 'sensors.seed': seed} for seed in seeds]
    return [{'key': case_key('prototype', {k: v for k, v in case.items() if k != 'label'}), 'scene': 'prototype',
             'replicate': 0, **case} for case in out]


def scored(record, first_edge: float, share: float) -> dict:
    """The paper comparison of a record with the truth's step share at `share`."""
    from tdrive_sim import paper, summary

    stages = paper.relabel_stages(record.true_regime, record.true_stage, record.columns['step_fraction'],
                                  record.position, first_edge, share)
    relabelled = dataclasses.replace(record, true_stage=stages)
    return paper.compare(summary.table1(relabelled), summary.transitions(relabelled))


def run_paper_case(case: dict) -> dict:
    """A case through the offline loop: its figures, and per step share the cells' errors and the ratios."""
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene

    overrides = [f'{k}={v}' for k, v in case.items() if k not in ('key', 'scene', 'replicate', 'label')]
    scene = load_scene(case['scene'], overrides)
    summary, record = run_scene(scene)
    row = {**case, **{name: summary.get(name) for name in ('status', 'slip_events', 'jam_events', 'regime_accuracy',
                                                           'thrust_mean_N', 'wall_time_s')}}
    shares = {}
    for share in STEP_SHARES:
        comparison = scored(record, scene.plant.step_edges[0], share)
        shares[f'{share:g}'] = {
            'cells': {f"{c['stage']}:{c['key']}": c['relative_error'] for c in comparison['table1']['cells']
                      if c['comparable']},
            'fall_ratios': comparison['peaks']['fall_ratios'],
            'ratio_differences': comparison['peaks']['ratio_differences'],
            'peaks_N': comparison['peaks']['peaks_N']}
    row['shares'] = json.dumps(shares)  # one column: the results table is flat
    return row


def draw_baseline_figure(path: Path, rate: float) -> None:
    """The paper's Fig. 22/23 from the shipped prototype at seed 1."""
    from tdrive_sim import paper
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene
    from tdrive_sim.summary import deploying

    _summary, record = run_scene(load_scene('prototype', [f'rate={rate:g}']))
    points = paper.stage_points(record.true_stage, record.preload, record.columns['mu'],
                                record.columns['normal_force'], deploying(record), record.velocity)
    paper.plot_friction_trends(points, path)


CELLS = ('2:preload_N', '2:embedment_mm', '4:speed_mm_s', '4:preload_N', '4:embedment_mm', '5:speed_mm_s',
         '5:preload_N', '5:embedment_mm', '6:speed_mm_s', '6:preload_N', '6:embedment_mm')
SHORT = {'speed_mm_s': 'v', 'preload_N': 'F', 'embedment_mm': 'd'}


def _header() -> list[str]:
    names = [f"{cell.split(':')[0]} {SHORT[cell.split(':')[1]]}" for cell in CELLS]
    return ['| run | ' + ' | '.join(names) + ' | within 10 % | fall ratios (ADAMS 0.789, 0.813) |',
            '|---|' + '---:|' * len(names) + '---:|---|']


def _line(label: str, figures: dict) -> str:
    errors = [figures['cells'].get(cell) for cell in CELLS]
    within = sum(e is not None and abs(e) <= 0.10 for e in errors)
    cells = ['-' if e is None else f'{e:+.1%}' for e in errors]
    ratios = ', '.join(f'{r:.3f}' for r in figures['fall_ratios']) or '-'
    return f'| {label} | ' + ' | '.join(cells) + f' | {within} of {len(CELLS)} | {ratios} |'


def markdown(summary: dict) -> str:
    rows = summary['rows']
    lines = ['# Table 1 sensitivity: the comparable cells against the settings', '',
             f"Made by `{summary['command']}` on {summary['machine']['date']}: the shipped prototype (26 s of sim "
             f"time at {summary['rate_hz']:g} Hz, sensor noise on, the detector's regimes) through "
             '`tdrive_sim.sweep.run_cases`, one sensor seed a case. Cells: relative error of our extreme per stage '
             "over the deployment against Table 1's (v speed, F preload, d embedment); stage 2's speed and stage 3 "
             'are not comparable (docs/paper.md). Fall ratios: of the three transition preload peaks.', '',
             '## The controller\'s settings (seed 1, the truth\'s step share 3 %)', '',
             f"Traction margin shipped {SHIPPED[MARGIN]:g}, release rate (`preload_release_rate_max`) shipped "
             f"{SHIPPED[RELEASE]:g} N/s.", '', *_header()]
    for row in rows[:len(SETTINGS)]:
        lines.append(_line(row['label'], row['shares'][f'{PLANT_SHARE:g}']))
    lines += ['', "## The truth's step share (seed 1, as shipped)", '',
              'The share of the contact force off the flat wall above which the truth calls the rolling '
              'transitional (stage 5); the run is the same, only its labels move.', '', *_header()]
    for share in STEP_SHARES:
        lines.append(_line(f'{share:.0%}' + (' (the plant)' if share == PLANT_SHARE else ''),
                           rows[0]['shares'][f'{share:g}']))
    lines += ['', '## Held-out noise seeds (as shipped, step share 3 %)', '',
              'No setting was fitted on these seeds.', '', *_header()]
    for row in rows[len(SETTINGS):]:
        lines.append(_line(f"seed {row['sensors.seed']}", row['shares'][f'{PLANT_SHARE:g}']))
    lines += ['', '## Runs', '', '| run | status | slips | jams | detector accuracy | thrust mean (N) | wall (s) |',
              '|---|---|---:|---:|---:|---:|---:|']
    for row in rows:
        lines.append(f"| {row['label']} | {row['status']} | {row['slip_events']} | {row['jam_events']} | "
                     f"{row['regime_accuracy']:.4f} | {row['thrust_mean_N']:.2f} | {row['wall_time_s']:.1f} |")
    lines += ['', '![Fig. 22/23 analogue](paper_friction.png)', '', *machine_section(summary['machine'])]
    return '\n'.join(lines)


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(',') if part.strip()]
    except ValueError:
        raise UsageError(f'--seeds: must be comma-separated integers in [0, 2147483647], got {text!r}') from None
    if not all(0 <= seed <= 2 ** 31 - 1 for seed in seeds):
        raise UsageError(f'--seeds: must be comma-separated integers in [0, 2147483647], got {text!r}')
    return seeds


def run(args: argparse.Namespace) -> int:
    seeds = parse_seeds(args.seeds)
    if not 1.0 <= args.rate <= 20000.0:
        raise UsageError(f'--rate: must be in [1, 20000] Hz, got {args.rate!r}')
    if not 1 <= args.workers <= 64:
        raise UsageError(f'--workers: must be in [1, 64], got {args.workers}')
    check_out_dir(args.out)
    from tdrive_sim.sweep import run_cases

    machine = machine_info()
    todo = cases(seeds, args.rate)
    progress(NAME, f'{len(todo)} runs of the prototype on {args.workers} worker(s)')
    rows = run_cases(run_paper_case, todo, workers=args.workers)
    errors = [row for row in rows if row.get('status') == 'error']
    if errors:
        raise UsageError(f"a case failed: {errors[0].get('message')}")
    for row in rows:
        row['shares'] = json.loads(row['shares'])
    out = args.out if args.out is not None else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    progress(NAME, 'the baseline once more for the figure')
    draw_baseline_figure(out / 'paper_friction.png', args.rate)
    command = ' '.join(['tdrive bench sensitivity', f'--seeds {args.seeds}', f'--rate {args.rate:g}',
                        *output_options(args)])
    summary = {'bench': NAME, 'command': command, 'machine': machine, 'rate_hz': args.rate, 'shipped': SHIPPED,
               'step_shares': list(STEP_SHARES), 'rows': rows}
    markdown_path, json_path = write_report(NAME, markdown(summary), summary, out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    print(f'report: {markdown_path}, {json_path}, {out / "paper_friction.png"}')
    return 0
