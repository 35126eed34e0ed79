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
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tdrive_sim.envelope import FEASIBILITY_PRELOADS

PAPER_MAX_PRELOAD_PER_WHEEL = 180.0 / 3.0
"""Fig. 13: the model's largest radial preload, 180 N for one layer of three wheels."""


ACCURACY_TARGET = 0.97
SHIPPED_ACCURACY_TARGET = 0.99
SHIPPED_SAVING_TARGET = 0.40
"""At least this much less mean thrust than a constant 60 N on the shipped scenes."""
SAVING_SHARE_TARGET = 0.90
"""Less mean thrust than a constant 60 N on at least this share of the cases that constant deploys."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--cases', type=int, default=200, help='held-out envelope cases')
    parser.add_argument('--tuning', action='store_true',
                        help='run the tuning draws instead of the held-out ones (what the settings were chosen on)')
    parser.add_argument('--workers', type=int, default=None, help='sweep worker processes (default: one per core)')
    parser.add_argument('--scheduler', default=None, help='a running dask scheduler to run the cases on')
    parser.add_argument('--jobs', type=int, default=2, help='parallel processes of the baselines')
    parser.add_argument('--scenes', nargs='*', help='scenes for the baselines (default: every shipped one)')
    parser.add_argument('--out', default=None, help='report directory (default docs/bench)')
    parser.add_argument('--json', metavar='FILE', help='also write the summary to FILE')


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
                     progress=lambda p: print(f'\renvelope: {p}', end='', file=sys.stderr, flush=True))
    print(file=sys.stderr)
    drawn = {case['key']: case for case in flat}
    return [{**drawn[row['key']], **row} for row in rows]  # each row with what its case drew


def targets(rows: list[dict]) -> dict:
    """The envelope's targets, counted over the feasible cases (docs/envelope.md)."""
    feasible = [r for r in rows if r.get('feasible_at_N')]
    met = [r for r in feasible if r['model_status'] == 'deployed' and r['model_slip_events'] == 0
           and r['model_jam_events'] == 0 and (r['model_regime_accuracy'] or 0.0) >= ACCURACY_TARGET]
    at_60 = [r for r in feasible if r['feasible_at_N'] == 60.0]
    saving = [r for r in at_60 if r['model_thrust_mean_N'] < r['constant_60_thrust_mean_N']]
    return {'cases': len(rows), 'feasible': len(feasible), 'infeasible': len(rows) - len(feasible),
            'all_targets_met': len(met),
            'deployed': sum(r['model_status'] == 'deployed' for r in feasible),
            'zero_slips': sum(r['model_slip_events'] == 0 for r in feasible),
            'zero_jams': sum(r['model_jam_events'] == 0 for r in feasible),
            'accuracy_met': sum((r['model_regime_accuracy'] or 0.0) >= ACCURACY_TARGET for r in feasible),
            'feasible_at_60': len(at_60), 'less_thrust_than_60': len(saving),
            'less_thrust_share': len(saving) / max(len(at_60), 1)}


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
    from tdrive_sim.bench.common import check_out_dir, default_out_dir, machine_info, write_report
    from tdrive_sim.cli import UsageError
    from tdrive_sim.envelope import held_out_cases, tuning_cases
    from tdrive_sim.scene import available_scenes, load_scene

    if args.cases < 0 or args.jobs < 1 or (args.workers is not None and args.workers < 1):
        raise UsageError('--cases must be >= 0, --jobs and --workers >= 1')
    out = Path(args.out) if args.out else None
    check_out_dir(out)
    scenes = args.scenes or [name for name in available_scenes() if load_scene(name).run.control == 'closed-loop']
    out_dir = out or default_out_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = baselines(scenes, args.jobs)
    split = 'tuning' if args.tuning else 'held-out'
    cases = tuning_cases(args.cases) if args.tuning else held_out_cases(args.cases)
    results = Path('out') / 'bench' / f'control_envelope_{split}.parquet'  # resumable; not a report
    results.parent.mkdir(parents=True, exist_ok=True)
    envelope_rows = envelope(cases, args.workers, args.scheduler, results)
    counts = targets(envelope_rows)
    figure = curves(out_dir)
    lines = report_lines(args, rows, envelope_rows, counts, split, figure)
    machine = machine_info()
    lines += ['## Machine', '', *(f'- {key}: {value}' for key, value in machine.items()), '']
    data = {'baselines': rows, 'envelope': {'split': split, 'targets': counts, 'cases': envelope_rows},
            'curves': figure, 'machine': machine}
    write_report('control', '\n'.join(lines), data, out_dir)
    print('\n'.join(lines[:16 + 4 * len(rows)]))
    if args.json:
        import json
        Path(args.json).write_text(json.dumps(data, indent=2))
    return 0


def report_lines(args, rows: list[dict], envelope_rows: list[dict], counts: dict, split: str,
                 figure: dict) -> list[str]:
    lines = ['# The model controller against constant-preload baselines, and over the envelope', '',
             f"Made by `tdrive bench control --cases {args.cases}{' --tuning' if args.tuning else ''}`.", '',
             '## Baselines (every closed-loop shipped scene, detector in the loop)', '',
             '| scene | controller | status | slips | jams | thrust mean (N) | thrust max (N) | preload mean (N) | '
             'accuracy |', '|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        mean_label = f"constant {row['constant_mean']['constant_preload']:g} N (model's mean)"
        for label, key in (('model', 'model'), ('constant 60 N (paper max)', 'constant_max'),
                           (mean_label, 'constant_mean')):
            r = row[key]
            lines.append(f"| {row['scene']} | {label} | {r['status']} | {r['slip_events']} | {r['jam_events']} | "
                         f"{r['thrust_mean_N']:.1f} | {r['thrust_max_N']:.1f} | {r['preload_mean_N']:.1f} | "
                         f"{r['regime_accuracy'] or 0:.4f} |")
        lines.append(f"| {row['scene']} | thrust saved against a constant 60 N | | | | "
                     f"{row['thrust_saving_vs_max']:.0%} (target {SHIPPED_SAVING_TARGET:.0%}) | | | |")
    c = counts
    lines += ['', f'## The envelope: {c["cases"]} {split} cases (docs/envelope.md)', '',
              f'- feasible (a constant 60, 80 or 100 N deploys it): {c["feasible"]}; infeasible: {c["infeasible"]}',
              f'- every target met (deployed, 0 slips, 0 jams, accuracy >= {ACCURACY_TARGET}): '
              f'{c["all_targets_met"]} of {c["feasible"]}',
              f'- deployed {c["deployed"]}, without a slip {c["zero_slips"]}, without a jam {c["zero_jams"]}, '
              f'accuracy >= {ACCURACY_TARGET}: {c["accuracy_met"]}',
              f'- less mean thrust than a constant 60 N, on the {c["feasible_at_60"]} cases it deploys: '
              f'{c["less_thrust_than_60"]} ({c["less_thrust_share"]:.0%}; target {SAVING_SHARE_TARGET:.0%})', '',
              '| case | scene | feasible at | controller | slips | jams | accuracy | thrust (N) | '
              'constant 60 N thrust | drawn |', '|---|---|---|---|---|---|---|---|---|---|']
    for r in envelope_rows:
        drawn = ', '.join(f"{k[6:]}={v:.3g}" for k, v in r.items() if k.startswith('drawn_') and isinstance(v, float))
        feasible = f"{r['feasible_at_N']:g} N" if r.get('feasible_at_N') else f"no ({r.get('infeasible_reason')})"
        lines.append(f"| {r['key']} | {r['scene']} | {feasible} | {r.get('model_status')} | "
                     f"{r.get('model_slip_events')} | {r.get('model_jam_events')} | "
                     f"{r.get('model_regime_accuracy') or 0:.3f} | {r.get('model_thrust_mean_N') or 0:.1f} | "
                     f"{r.get('constant_60_thrust_mean_N') or 0:.1f} | {drawn} |")
    lines += ['', '## Friction against preload', '', f"![friction curves]({figure['plot']})", '']
    return lines
