"""`tdrive bench control`: the model controller against constant-preload baselines, over the held-out
envelope of devices, and the friction-preload curves of the model and the closed loop (Fig. 11, 22, 23).

1. Baselines, on every closed-loop shipped scene: the controller (detector in the loop); a constant
   preload at the paper's maximum (60 N per wheel); a constant preload at the controller's own mean.
2. The envelope (`tdrive_sim.envelope`): `--cases` held-out devices, each run with the controller and
   with constant preloads of 60, 80 and 100 N until one deploys (a case none deploys is infeasible,
   with the reason), through the sweep engine (`tdrive_sim.sweep.run_cases`); the targets of
   docs/envelope.md on every feasible case.
3. Curves: the model's combined coefficient of each regime against the preload, and the plant's
   coefficient and friction force against the preload in the closed-loop prototype run, by stage.

The measured summary is the JSON; `control_report` counts the targets (as data) and renders the
markdown; ``--from FILE`` reports a kept summary again.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tdrive_sim.bench import control_report
from tdrive_sim.bench.common import add_report_arguments
from tdrive_sim.envelope import FEASIBILITY_PRELOADS

NAME = 'control'
PAPER_MAX_PRELOAD_PER_WHEEL = 180.0 / 3.0
"""Fig. 13: the model's largest radial preload, 180 N for one layer of three wheels."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--cases', type=int, default=200, help='held-out envelope cases')
    parser.add_argument('--tuning', action='store_true',
                        help='run the tuning draws instead of the held-out ones (what the settings were chosen on)')
    parser.add_argument('--workers', type=int, default=None, help='sweep worker processes (default: one per core)')
    parser.add_argument('--scheduler', default=None, help='a running dask scheduler to run the cases on')
    parser.add_argument('--jobs', type=int, default=2, help='parallel processes of the baselines')
    parser.add_argument('--scenes', nargs='*', help='scenes for the baselines (default: every shipped one)')
    add_report_arguments(parser, NAME, 'control.md, control.json and friction_curves.png')


def _run(job: tuple) -> dict:
    """One closed-loop run in a worker process: (scene, overrides, constant_preload) -> key figures."""
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene

    name, overrides, constant = job
    summary, record = run_scene(load_scene(name, overrides), constant_preload=constant)
    import numpy as np
    return {'scene': name, 'overrides': list(overrides), 'constant_preload': constant, 'status': summary['status'],
            'slip_events': summary['slip_events'], 'jam_events': summary['jam_events'],
            'thrust_mean_N': summary['thrust_mean_N'], 'thrust_max_N': summary['thrust_max_N'],
            'preload_mean_N': float(np.mean(record.preload)) if record.t.size else 0.0,
            'regime_accuracy': summary.get('regime_accuracy'), 'progress': summary['progress'],
            'transitions': [round(t['preload_peak_N'], 2) for t in summary['transitions']],
            'wall_time_s': summary['wall_time_s'], 'sim_time_s': summary['sim_time_s']}


def _pool_map(jobs: list, processes: int, label: str) -> list:
    from multiprocessing import get_context

    results = []
    with get_context('spawn').Pool(processes) as pool:
        for k, result in enumerate(pool.imap(_run, jobs), 1):
            results.append(result)
            print(f'\r{label}: {k}/{len(jobs)}', end='', file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return results


def baselines(scenes: list[str], jobs: int) -> list[dict]:
    controller = _pool_map([(name, (), None) for name in scenes], jobs, 'model controller')
    constant = [(name, (), PAPER_MAX_PRELOAD_PER_WHEEL) for name in scenes]
    constant += [(row['scene'], (), round(row['preload_mean_N'], 2)) for row in controller]
    fixed = _pool_map(constant, jobs, 'constant-preload baselines')
    rows = []
    for k, name in enumerate(scenes):
        model, maximum, mean = controller[k], fixed[k], fixed[len(scenes) + k]
        rows.append({'scene': name, 'model': model, 'constant_max': maximum, 'constant_mean': mean,
                     'thrust_saving_vs_max': 1.0 - model['thrust_mean_N'] / maximum['thrust_mean_N']})
    return rows


def envelope_case(case: dict) -> dict:
    """One envelope device: the controller, then constant preloads until one deploys (feasibility)."""
    overrides = tuple(case['overrides'].split('\n'))
    row = {'scene': case['scene'], 'overrides': case['overrides']}
    model = _run((case['scene'], overrides, None))
    figures = ('status', 'slip_events', 'jam_events', 'thrust_mean_N', 'regime_accuracy', 'progress')
    row.update({f'model_{k}': model[k] for k in figures})
    row['feasible_at_N'] = None
    reasons = []
    for preload in FEASIBILITY_PRELOADS:
        fixed = _run((case['scene'], overrides, preload))
        row[f'constant_{preload:g}_status'] = fixed['status']
        row[f'constant_{preload:g}_thrust_mean_N'] = fixed['thrust_mean_N']
        if fixed['status'] == 'deployed':
            row['feasible_at_N'] = preload
            break
        reasons.append(f"{preload:g} N: {fixed['status']} at {fixed['progress']:.0%}")
    row['infeasible_reason'] = '' if row['feasible_at_N'] else '; '.join(reasons)
    row['status'] = 'ok'
    return row


def envelope(cases: list, workers: int | None, scheduler: str | None, results: Path) -> list[dict]:
    from tdrive_sim.sweep import run_cases

    flat = [{'key': c.key, 'scene': c.scene, 'overrides': '\n'.join(c.overrides),
             **{f'drawn_{name}': value for name, value in c.values.items()}} for c in cases]
    rows = run_cases(envelope_case, flat, results=results, workers=workers, scheduler=scheduler,
                     progress=lambda p: print(f'\renvelope: {p.line()}', end='', file=sys.stderr, flush=True))
    print(file=sys.stderr)
    drawn = {case['key']: case for case in flat}
    # each row with what its case drew: the case's values win, since a row read back from the results
    # table carries the drawn columns of every case as nulls where its own case had none
    return [{**row, **drawn[row['key']]} for row in rows]


def curves(out_dir: Path) -> dict:
    """Fig. 11/23-like (mu against preload per regime) and Fig. 22-like (friction force per stage)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from tdrive_control.model.contact import HertzContact
    from tdrive_control.model.friction import RubberModel, friction_coefficient_at_preload
    from tdrive_control.model.regimes import REGIMES, Regime
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene

    rubber = RubberModel()
    contact = HertzContact(e_star=rubber.e_star)
    preload = np.linspace(5.0, 80.0, 151)
    speed = 5.8e-3
    _summary, record = run_scene(load_scene('prototype'))
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8))
    for regime in REGIMES[1:]:
        mu = friction_coefficient_at_preload(regime, preload=preload, contact=contact, rubber=rubber, speed=speed,
                                             slip_speed=speed)
        line, = left.plot(preload, mu, label=f'model: {regime.value}')
        mask = record.true_regime == regime.index
        if np.any(mask):
            left.plot(record.preload[mask][::50], record.columns['mu'][mask][::50], '.', ms=3,
                      color=line.get_color(), alpha=0.5)
    left.set(xlabel='radial preload F_y (N)', ylabel='friction coefficient',
             title='Combined coefficient against preload\n(lines: model eq. 44-47; dots: closed-loop plant)')
    left.legend(fontsize=8)
    for stage in range(2, 7):
        mask = record.true_stage == stage
        if np.any(mask):
            right.plot(record.preload[mask][::20], np.abs(record.columns['traction'][mask][::20]), '.', ms=3,
                       label=f'stage {stage}')
    right.set(xlabel='radial preload F_y (N)', ylabel='friction (traction) force (N)',
              title='Friction force against preload per stage\n(closed-loop prototype; cf. Fig. 22)')
    right.legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / 'friction_curves.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)

    def model_mu(regime, preload: float) -> float:
        return float(friction_coefficient_at_preload(regime, preload=preload, contact=contact, rubber=rubber,
                                                     speed=speed, slip_speed=speed))
    at = {regime.value: {f'{f:g} N': model_mu(regime, f) for f in (20.0, 40.0, 60.0)}
          for regime in REGIMES if regime is not Regime.UNLOADED}
    return {'plot': path.name, 'model_mu': at}


def run(args: argparse.Namespace) -> int:
    from tdrive_sim.bench.common import check_out_dir, read_measured
    from tdrive_sim.cli import UsageError

    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    if args.cases < 0 or args.jobs < 1 or (args.workers is not None and args.workers < 1):
        raise UsageError('--cases must be >= 0, --jobs and --workers >= 1')
    check_out_dir(args.out)
    return report(measure(args), args)


def measure(args: argparse.Namespace) -> dict:
    """The baselines, the envelope's cases and the curves (drawn into the report's directory): the
    measured summary (the envelope's counts are the report's)."""
    from tdrive_sim.bench.common import machine_info, results_for_this_code
    from tdrive_sim.envelope import held_out_cases, tuning_cases
    from tdrive_sim.scene import available_scenes, load_scene

    scenes = args.scenes or [name for name in available_scenes() if load_scene(name).run.control == 'closed-loop']
    rows = baselines(scenes, args.jobs)
    split = 'tuning' if args.tuning else 'held-out'
    cases = tuning_cases(args.cases) if args.tuning else held_out_cases(args.cases)
    # resumable by the same code; not a report
    results = results_for_this_code(Path('out') / 'bench' / f'control_envelope_{split}.parquet')
    envelope_rows = envelope(cases, args.workers, args.scheduler, results)
    figure = curves(out_dir(args))
    return {'baselines': rows, 'envelope': {'split': split, 'cases': envelope_rows}, 'curves': figure,
            'machine': machine_info()}


def out_dir(args: argparse.Namespace) -> Path:
    """The report's directory (made if missing)."""
    from tdrive_sim.bench.common import default_out_dir

    out = args.out if args.out is not None else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    return out


def report(summary: dict, args: argparse.Namespace) -> int:
    """Count the envelope's targets, write the markdown and JSON, and print the report's head."""
    from tdrive_sim.bench.common import write_report

    envelope = summary['envelope']
    summary['envelope'] = {'split': envelope['split'], 'targets': control_report.judge(envelope['cases']),
                           'cases': envelope['cases']}
    text = control_report.markdown(summary)
    markdown_path, json_path = write_report(NAME, text, summary, out_dir(args), json_copy=args.json)
    print('\n'.join(text.split('\n')[:16 + 4 * len(summary['baselines'])]))
    print(f'report: {markdown_path}, {json_path}')
    return 0
