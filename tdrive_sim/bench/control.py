"""`tdrive bench control`: the model controller against constant-preload baselines, its robustness over
plant variants, and the friction-preload curves of the model and the closed loop (Fig. 11, 22, 23).

1. Baselines, on every shipped scene: the model controller (detector in the loop); a constant preload
   at the paper's maximum (180 N for a layer of three wheels: 60 N per wheel); a constant preload at
   the model controller's own mean preload on that scene.
2. Robustness: seeded plant variants of the prototype - contact stiffness, friction and load each off
   by up to `--spread` from the controller's model, and a fresh sensor-noise seed - in closed loop.
3. Curves: the model's combined coefficient of each regime against the preload, and the plant's
   coefficient and friction force against the preload in the closed-loop prototype run, by stage.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

SWEEP_DURATION = 40.0
"""s of sim time for a variant: the nominal deployment takes about 24 s, and a variant that slips
back from a step needs time to try it again (a deployment that recovers from a slip still deploys)."""
PAPER_MAX_PRELOAD_PER_WHEEL = 180.0 / 3.0
"""Fig. 13: the model's largest radial preload, 180 N for one layer of three wheels."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--variants', type=int, default=100, help='plant variants in the robustness sweep')
    parser.add_argument('--spread', type=float, default=0.2, help='largest relative deviation of a variant')
    parser.add_argument('--rate', type=float, default=500.0,
                        help='control rate of the sweep runs (Hz; the baselines run at the scenes\' own)')
    parser.add_argument('--seed', type=int, default=2026, help='seed of the variant draw')
    parser.add_argument('--jobs', type=int, default=2, help='parallel processes')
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


def variants(count: int, spread: float, seed: int, rate: float) -> list[tuple]:
    import numpy as np

    rng = np.random.default_rng(seed)
    from tdrive_sim.physics.params import PlantParams
    nominal = PlantParams()
    jobs = []
    for k in range(count):
        stiffness, friction, load = 1.0 + spread * rng.uniform(-1.0, 1.0, 3)
        overrides = (f'contact_modulus={nominal.contact_modulus * stiffness:.6g}', f'friction_scale={friction:.6g}',
                     f'load={nominal.load * load:.6g}', f'sensors.seed={1000 + k}', f'rate={rate:g}',
                     f'duration={SWEEP_DURATION:g}')
        jobs.append(('prototype', overrides, None))
    return jobs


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
    at = {regime.value: {f'{f:g} N': float(friction_coefficient_at_preload(regime, preload=f, contact=contact,
                                                                          rubber=rubber, speed=speed,
                                                                          slip_speed=speed))
                         for f in (20.0, 40.0, 60.0)} for regime in REGIMES if regime is not Regime.UNLOADED}
    return {'plot': path.name, 'model_mu': at}


def run(args: argparse.Namespace) -> int:
    from tdrive_sim.bench.common import check_out_dir, default_out_dir, machine_info, write_report
    from tdrive_sim.cli import UsageError
    from tdrive_sim.scene import available_scenes

    if args.variants < 0 or not 0.0 <= args.spread < 1.0 or args.jobs < 1 or not 10.0 <= args.rate <= 20000.0:
        raise UsageError('--variants >= 0, --spread in [0, 1), --jobs >= 1 and --rate in [10, 20000] Hz')
    out = Path(args.out) if args.out else None
    check_out_dir(out)
    scenes = args.scenes or available_scenes()
    out_dir = out or default_out_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = baselines(scenes, args.jobs)
    sweep = _pool_map(variants(args.variants, args.spread, args.seed, args.rate), args.jobs, 'variants')
    deployed = sum(row['status'] == 'deployed' for row in sweep)
    figure = curves(out_dir)
    lines = ['# The model controller against constant-preload baselines, and over plant variants', '',
             f'Made by `tdrive bench control --variants {args.variants} --spread {args.spread:g} --rate {args.rate:g} '
             f'--seed {args.seed}`.', '',
             '## Baselines (every shipped scene, detector in the loop)', '',
             '| scene | controller | status | slips | jams | thrust mean (N) | thrust max (N) | preload mean (N) |',
             '|---|---|---|---|---|---|---|---|']
    for row in rows:
        for label, key in (('model', 'model'), ('constant 60 N (paper max)', 'constant_max'),
                           (f"constant {row['constant_mean']['constant_preload']:g} N (model's mean)", 'constant_mean')):
            r = row[key]
            lines.append(f"| {row['scene']} | {label} | {r['status']} | {r['slip_events']} | {r['jam_events']} | "
                         f"{r['thrust_mean_N']:.1f} | {r['thrust_max_N']:.1f} | {r['preload_mean_N']:.1f} |")
        lines.append(f"| {row['scene']} | thrust saved against the paper's maximum | | | | "
                     f"{row['thrust_saving_vs_max']:.0%} | | |")
    lines += ['', f'## Robustness: {args.variants} prototype variants (stiffness, friction, load each within '
                  f'+-{args.spread:.0%}; fresh noise seeds; {args.rate:g} Hz)', '',
              f'Deployed: {deployed} of {len(sweep)} ({deployed / max(len(sweep), 1):.1%}); with zero slip events: '
              f"{sum(r['status'] == 'deployed' and r['slip_events'] == 0 for r in sweep)}.", '',
              '| variant | status | slips | jams | thrust mean (N) | overrides |', '|---|---|---|---|---|---|']
    for k, r in enumerate(sweep):
        lines.append(f"| {k} | {r['status']} | {r['slip_events']} | {r['jam_events']} | {r['thrust_mean_N']:.1f} | "
                     f"{' '.join(r['overrides'][:3])} |")
    lines += ['', '## Friction against preload', '', f"![friction curves]({figure['plot']})", '']
    machine = machine_info()
    lines += ['## Machine', '', *(f'- {key}: {value}' for key, value in machine.items()), '']
    data = {'baselines': rows, 'sweep': sweep, 'deployed_share': deployed / max(len(sweep), 1), 'curves': figure,
            'machine': machine}
    write_report('control', '\n'.join(lines), data, out_dir)
    print('\n'.join(lines[:12 + 4 * len(rows)]))
    print(f'robustness: {deployed}/{len(sweep)} deployed')
    if args.json:
        import json
        Path(args.json).write_text(json.dumps(data, indent=2))
    return 0
