"""`tdrive bench sensitivity`: how much each comparable Table 1 cell depends on a setting (docs/paper.md).

The shipped prototype (26 s, one sensor seed a case) through `tdrive_sim.sweep.run_cases`: as shipped,
with the controller's traction margin at -10 % and +10 %, and its preload release rate at -50 % and
+50 %; then as shipped on the held-out noise seeds (default 2-4), which no setting was fitted on. Every
run is scored with the truth's step share at 1, 3 (the plant's), 5 and 10 %, relabelled from the
recorded step share (`tdrive_sim.paper.relabel_stages`; the controller never reads the truth, so the
run is the same). The figures: each comparable cell's relative error and the peaks' fall ratios less
ADAMS's. The baseline run also draws the paper's Fig. 22/23 (paper_friction.png). The measured
summary is the JSON; `sensitivity_report` renders the markdown, ``--from FILE`` again from a kept one.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from tdrive_sim.bench import sensitivity_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, default_out_dir, machine_info, output_options,
                                     progress, read_measured, write_report)
from tdrive_sim.bench.sensitivity_report import SETTINGS, SHIPPED, STEP_SHARES
from tdrive_sim.cli import UsageError

NAME = 'sensitivity'
FIGURE = 'paper_friction.png'
"""The paper's Fig. 22/23 from the baseline run, drawn by the run (not by `--from`)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--seeds', default='2,3,4', help='held-out sensor seeds run as shipped (default 2,3,4)')
    parser.add_argument('--rate', type=float, default=1000.0, help='control rate of the cases, Hz (default 1000)')
    parser.add_argument('--workers', type=int, default=1, help='worker processes (default 1: in this process)')
    add_report_arguments(parser, NAME, 'sensitivity.md, sensitivity.json and paper_friction.png')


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


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(',') if part.strip()]
    except ValueError:
        raise UsageError(f'--seeds: must be comma-separated integers in [0, 2147483647], got {text!r}') from None
    if not all(0 <= seed <= 2 ** 31 - 1 for seed in seeds):
        raise UsageError(f'--seeds: must be comma-separated integers in [0, 2147483647], got {text!r}')
    return seeds


def run(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    seeds = parse_seeds(args.seeds)
    if not 1.0 <= args.rate <= 20000.0:
        raise UsageError(f'--rate: must be in [1, 20000] Hz, got {args.rate!r}')
    if not 1 <= args.workers <= 64:
        raise UsageError(f'--workers: must be in [1, 64], got {args.workers}')
    check_out_dir(args.out)
    return report(measure(args, seeds), args)


def measure(args: argparse.Namespace, seeds: list[int]) -> dict:
    """Every case's run and scores, and the figure drawn from the baseline: the measured summary."""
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
    out = out_dir(args)
    progress(NAME, 'the baseline once more for the figure')
    draw_baseline_figure(out / FIGURE, args.rate)
    command = ' '.join(['tdrive bench sensitivity', f'--seeds {args.seeds}', f'--rate {args.rate:g}',
                        *output_options(args)])
    return {'bench': NAME, 'command': command, 'machine': machine, 'rate_hz': args.rate, 'shipped': SHIPPED,
            'step_shares': list(STEP_SHARES), 'rows': rows}


def out_dir(args: argparse.Namespace) -> Path:
    """The report's directory (made if missing)."""
    out = args.out if args.out is not None else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    return out


def report(summary: dict, args: argparse.Namespace) -> int:
    """Write a measured summary's markdown and JSON (the figure is the run's)."""
    markdown_path, json_path = write_report(NAME, sensitivity_report.markdown(summary), summary, out_dir(args),
                                            json_copy=args.json)
    print(f'report: {markdown_path}, {json_path}, {markdown_path.parent / FIGURE}'
          + ('' if (markdown_path.parent / FIGURE).is_file() else ' (not drawn: --from reports, the run draws it)'))
    return 0
