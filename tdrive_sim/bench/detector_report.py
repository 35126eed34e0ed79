"""The detector bench's report: its measured JSON (`tdrive_sim.bench.detector`) to markdown and a figure.

`TARGETS` holds the targets as data; `judge` applies them to the feasible held-out runs of a
summary, `markdown` and `figure` render it. The names the run and its report share (detectors,
groups, step shares) live here. Run it again on a kept JSON with ``tdrive bench detector --from
FILE``; docs/bench/detector.md is its output.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tdrive_sim.bench.report_common import fmt, machine_section, meets

TARGETS = {
    'accuracy': {'what': "the stage detector's per-sample accuracy on every feasible held-out run", 'min': 0.97},
    'delay': {'what': 'its median abs change-time error (ms) on every feasible held-out run', 'max': 20.0},
}
"""The stage detector's targets; the learned peer and the threshold classifier are scored alike, for comparison."""
DETECTORS = ('stage_detector', 'learned', 'threshold')
TITLES = {'stage_detector': 'stage detector', 'learned': 'learned', 'threshold': 'threshold'}
GROUP_TITLES = {'training': 'training', 'held_out': 'held out, all', 'held_out_feasible': 'held out'}
HELD_OUT_COUNT = 200
"""Held-out envelope cases (`envelope.held_out_cases`)."""
STEP_SHARES = (0.01, 0.03, 0.05, 0.10)
"""Truth step shares the accuracy is also scored at (the plant's own: 3 %)."""
TRAINING_ROWS_PER_RUN = 2000
"""Rows of each training run the learned peer is fitted on (evenly spaced: neighbours are alike)."""


def meets_targets(result: dict) -> bool:
    """Accuracy and the median |change-time error| of one detector on one run within the targets (a run
    without a change has no error to miss)."""
    error = result['error_abs_median_ms']
    return meets(TARGETS['accuracy'], result['accuracy']) and (error is None or meets(TARGETS['delay'], error))


def judge(summary: dict) -> dict:
    """The targets over the feasible held-out runs of a summary, their worst runs, and whether every
    target was met with no run failed."""
    scored = [r for r in summary['runs'] if r['group'] == 'held_out' and r['feasible'] is not False]
    worst_accuracy = min(scored, key=lambda r: r['stage_detector']['accuracy'])
    worst_error = max(scored, key=lambda r: r['stage_detector']['error_abs_median_ms'] or 0.0)
    targets = {'accuracy': meets(TARGETS['accuracy'], worst_accuracy['stage_detector']['accuracy']),
               'delay': meets(TARGETS['delay'], worst_error['stage_detector']['error_abs_median_ms'] or 0.0)}
    return {'targets': targets,
            'worst': {'accuracy': worst_accuracy['stage_detector']['accuracy'],
                      'accuracy_run': worst_accuracy['label'],
                      'error_ms': worst_error['stage_detector']['error_abs_median_ms'],
                      'error_run': worst_error['label']},
            'targets_met': all(targets.values()) and not summary['failed_runs']}


def _pct(value) -> str:
    return fmt(None if value is None else 100.0 * value, '.0f') + (' %' if value is not None else '')


SIDE_BY_SIDE = (
    ('runs', lambda a: str(a['runs'])),
    ('accuracy, min', lambda a: fmt(a['accuracy_min'], '.4f')),
    ('accuracy, mean', lambda a: fmt(a['accuracy_mean'], '.4f')),
    ('runs meeting both targets', lambda a: str(a['runs_meeting_targets'])),
    *((f'recall {name}', (lambda a, name=name: fmt(a['recall'][name], '.3f')))
      for name in ('unloaded', 'static', 'sliding', 'steady_rolling', 'transitional_rolling')),
    ('change-time error, median (ms, signed)', lambda a: fmt(a['error_median_ms'], '.1f')),
    ('change-time error, median of abs (ms)', lambda a: fmt(a['error_abs_median_ms'], '.1f')),
    ('change-time error, p90 of abs (ms)', lambda a: fmt(a['error_abs_p90_ms'], '.0f')),
    ('early / late share of changes', lambda a: f'{_pct(a["early_share"])} / {_pct(a["late_share"])}'),
    ('changes missed / true', lambda a: f'{a["missed_changes"]} / {a["true_changes"]}'),
    ('chatter: published / true changes',
     lambda a: f'{a["published_changes"]} / {a["true_changes"]} ({fmt(a["chatter"], ".2f")})'),
    ('cost per sample (us, streaming)', lambda a: fmt(a['us_per_sample'], '.1f')),
)


def _side_by_side(agg: dict, groups: tuple[str, ...]) -> list[str]:
    head = ['| | ' + ' | '.join(f'{GROUP_TITLES[g]}: {TITLES[d]}' for g in groups for d in DETECTORS) + ' |',
            '|---|' + '---|' * (len(groups) * len(DETECTORS))]

    def row(name: str, cell) -> str:
        cells = (cell(agg[g][d]) if agg[g].get(d) else '-' for g in groups for d in DETECTORS)
        return f'| {name} | ' + ' | '.join(cells) + ' |'
    return head + [row(name, cell) for name, cell in SIDE_BY_SIDE]


def _share_table(agg: dict, groups: tuple[str, ...]) -> list[str]:
    lines = ['| truth step share | ' + ' | '.join(f'{GROUP_TITLES[g]}: {TITLES[d]} min / mean' for g in groups
                                                  for d in DETECTORS) + ' |',
             '|---|' + '---|' * (len(groups) * len(DETECTORS))]
    for share in (f'{s:g}' for s in STEP_SHARES):
        cells = []
        for g in groups:
            for d in DETECTORS:
                a = agg[g].get(d, {}).get('accuracy_by_share', {}).get(share)
                cells.append(f'{a["min"]:.4f} / {a["mean"]:.4f}' if a else '-')
        lines.append(f'| {100 * float(share):g} %{" (the plant)" if share == "0.03" else ""} | '
                     + ' | '.join(cells) + ' |')
    return lines


def _axis_table(runs: list[dict]) -> list[str]:
    """Mean accuracy of each detector over the held-out envelope cases, split at each axis's median."""
    from tdrive_sim.envelope import AXES
    cases = [r for r in runs if r['kind'] == 'envelope' and 'learned' in r]
    if not cases:
        return []
    lines = ['| axis | cases | ' + ' | '.join(TITLES[d] for d in DETECTORS) + ' | learned more accurate |',
             '|---|---|' + '---|' * (len(DETECTORS) + 1)]

    def row(name: str, members: list[dict]) -> str:
        means = ' | '.join(f'{np.mean([m[d]["accuracy"] for m in members]):.4f}' for d in DETECTORS)
        wins = sum(m['learned']['accuracy'] > m['stage_detector']['accuracy'] for m in members)
        return f'| {name} | {len(members)} | {means} | {wins} |'

    for scene in sorted({r['scene'] for r in cases}):
        lines.append(row(f'scene {scene}', [r for r in cases if r['scene'] == scene]))
    for rate in sorted({r['values']['rate'] for r in cases}):
        lines.append(row(f'rate {rate:g} Hz', [r for r in cases if r['values']['rate'] == rate]))
    for axis in AXES:
        values = np.array([r['values'][axis.name] for r in cases])
        middle = float(np.median(values))
        unit = 'x' if axis.factor else ''
        lines.append(row(f'{axis.name} <= {middle:.3g}{unit}', [r for r, v in zip(cases, values) if v <= middle]))
        lines.append(row(f'{axis.name} > {middle:.3g}{unit}', [r for r, v in zip(cases, values) if v > middle]))
    return lines


def _run_row(r: dict) -> str:
    cells = ' | '.join(fmt(r[d]['accuracy'], '.4f') if d in r else '-' for d in DETECTORS)
    errors = ' / '.join(fmt(r[d]['error_abs_median_ms'], '.0f') if d in r else '-' for d in DETECTORS[:2])
    chatter = ' / '.join(f'{r[d]["published_changes"]}' if d in r else '-' for d in DETECTORS)
    feasible = {True: 'yes', False: '**no**', None: 'open loop' if r['reason'].startswith('open') else '-'}[
        r['feasible']]
    return (f'| {r["label"]} | `{r["key"]}` | {r["status"]} | {feasible} | {cells} | {errors} | '
            f'{chatter} / {r["stage_detector"]["true_changes"]} |')


RUN_HEAD = ['| run | key | status | feasible | accuracy: stage detector | learned | threshold '
            '| median abs error ms: stage / learned | changes published: stage / learned / threshold / true |',
            '|---|---|---|---|---|---|---|---|---|']


def _method(summary: dict) -> list[str]:
    learned = summary['learned']
    return [
        'Each run is the closed loop of `run_scene` (plant, noisy sensors, `StageDetector`, the preload '
        'controller on the detected regime). The readings the loop\'s detector was given are kept, and the '
        '`ThresholdClassifier` and the learned peer classify the very same readings. Scores are per sample '
        'against the plant\'s ground truth.',
        '',
        '- **Split.** Training: the shipped scenes at noise seeds 1-3 and the envelope\'s tuning draws '
        f'(`tuning_cases()`, seed {summary["split"]["tuning_seed"]}); the stage detector\'s thresholds and the '
        'learned peer (fit and hyperparameters) come from these alone. Held out: '
        f'`held_out_cases({HELD_OUT_COUNT})` (seed {summary["split"]["held_out_seed"]}) and noise seeds 11-20 '
        'of the prototype, 11 of every other scene. Both lists, with scene, overrides and key, are in '
        'detector.json (`split`); no key is in both, and the learned peer was fitted on the training keys only.',
        '- **Feasible.** A held-out case counts for the targets when a constant preload of 60, 80 or 100 N '
        '(`run_scene(..., constant_preload=P)`, tried in that order; taken from `tdrive bench control`\'s '
        'envelope results with `--feasibility` where they have the case) deploys it (an open-loop scene, whose '
        'thrust is its own profile, counts as it is); the others are listed with the reason and scored, but '
        'out of the targets ("held out, all" includes them).',
        '- **Change-time error.** For each true regime change: the time of the detector\'s switch to the new '
        'regime less the truth\'s. Negative when it had already switched (no earlier than the start of the '
        'previous true stretch), positive when it switches later (before the next true change), *missed* '
        'when it never does. Early and late shares are of the changes it reported; the rest were on the sample.',
        '- **Chatter.** Regime changes published against true changes.',
        '- **Truth step share.** The truth calls rolling transitional when more than 3 % of the contact '
        'force is off one flat stretch of wall; the table re-labels the steady and transitional samples at '
        '1, 5 and 10 % (from the recorded `step_fraction`) with no detector retuned or refitted.',
        f'- **Learned peer** (`tdrive_sim/bench/learned.py`): scikit-learn\'s HistGradientBoostingClassifier '
        f'on {len(learned["features"])} causal features of the detector\'s inputs (axial speed, wheel surface '
        'speed, arm angle, embedment, preload and the slip speed: each raw, its exponential means over 5 and '
        '20 ms and their changes over 10 and 20 ms; in seconds, so every rate shares them), labels the '
        f'truth\'s regimes, {learned["rows"]} rows ({TRAINING_ROWS_PER_RUN} evenly spaced per training run), '
        f'hyperparameters by {learned["folds"]}-fold GroupKFold over the training runs: '
        + ', '.join(f'`{k}={v}`' for k, v in learned['params'].items() if k in learned['grid']) + '. '
        'Its cost is one `predict` per sample as a node would run it (a batch over the run costs '
        f'{fmt(summary["learned_batch_us"], ".1f")} us per sample).',
    ]


def markdown(summary: dict) -> str:
    machine, agg, runs = summary['machine'], summary['aggregate'], summary['runs']
    held = [r for r in runs if r['group'] == 'held_out']
    mark = {True: 'met', False: '**NOT met**'}
    lines = ['# Stage detector against a learned peer and the threshold classifier', '',
             f'Made by `{summary["command"]}` on {machine["date"]}'
             + (f' (quick: {summary["quick_duration_s"]:g} s per run, a few runs, feasibility not checked).'
                if summary['quick'] else '.'), '', *_method(summary), '',
             '## Side by side', '',
             f'Training runs ({agg["training"]["stage_detector"]["runs"]}), the held-out runs in the targets '
             f'({agg["held_out_feasible"].get("stage_detector", {}).get("runs", 0)}: feasible, or open loop) and '
             f'every held-out run ({agg["held_out"]["stage_detector"]["runs"]}):', '',
             *_side_by_side(agg, ('training', 'held_out_feasible', 'held_out')), '',
             '## Accuracy against the truth\'s step share', '',
             'Min / mean accuracy over the runs with the truth re-labelled; the detectors as they are.', '',
             *_share_table(agg, ('training', 'held_out_feasible')), '',
             '## Targets (stage detector, every feasible held-out run)', '',
             '| target | worst run | |', '|---|---|---|']
    worst = summary['worst']
    lines += [f'| accuracy >= {TARGETS["accuracy"]["min"]:g} | {fmt(worst["accuracy"], ".4f")} '
              f'({worst["accuracy_run"]}) | {mark[summary["targets"]["accuracy"]]} |',
              f'| median abs change-time error <= {TARGETS["delay"]["max"]:g} ms | {fmt(worst["error_ms"], ".1f")} ms '
              f'({worst["error_run"]}) | {mark[summary["targets"]["delay"]]} |', '']
    failing = [r for r in held if r['feasible'] is not False and not meets_targets(r['stage_detector'])]
    if failing:
        lines += ['Feasible held-out runs where the stage detector misses a target:', '', *RUN_HEAD,
                  *(_run_row(r) for r in failing), '']
    infeasible = [r for r in held if r['feasible'] is False]
    lines += [f'Infeasible held-out cases ({len(infeasible)}), out of the targets:', '']
    lines += ['| run | key | reason |', '|---|---|---|', *(f'| {r["label"]} | `{r["key"]}` | {r["reason"]} |'
                                                           for r in infeasible)] if infeasible else ['none']
    lines += ['', '## Where the learned peer wins and where it loses', '',
              'Mean accuracy over the held-out envelope cases, split at the median of each drawn axis '
              '(factors of the model\'s value marked x), and the cases where the learned peer is the more '
              'accurate:', '', *_axis_table(held), '']
    if summary.get('figure'):
        lines += [f'![accuracy against the drawn axes]({summary["figure"]})', '']
    lines += _extremes(held)
    lines += ['## Learned peer: cross-validation on the training runs', '',
              '| ' + ' | '.join(summary['learned']['grid']) + ' | accuracy, mean over folds | spread |',
              '|' + '---|' * (len(summary['learned']['grid']) + 2)]
    lines += [f'| {" | ".join(str(c["params"][k]) for k in summary["learned"]["grid"])} | '
              f'{c["accuracy_mean"]:.4f} | {c["accuracy_std"]:.4f} |' for c in summary['learned']['cv']]
    lines += ['', f'Fitted in {summary["learned"]["fit_time_s"]:.0f} s (the search and the refit).', '',
              '## Training runs', '', *RUN_HEAD, *(_run_row(r) for r in runs if r['group'] == 'training'), '',
              '## Held-out runs', '', *RUN_HEAD, *(_run_row(r) for r in held), '']
    checks = [r['label'] for r in runs if not (r['readings_match_run'] and r['relabel_matches_truth'])]
    lines += ['## Checks', '',
              f'- Runs that raised (not scored): {len(summary["failed_runs"])}'
              + ''.join(f'; {f["label"]} (`{f["key"]}`): {f["message"]}' for f in summary['failed_runs']) + '.',
              '- Every sample of the loop reached its detector, and the re-labelling at 3 % equals the truth: '
              + ('every run.' if not checks else 'NOT for ' + ', '.join(checks) + '.'),
              f'- Training and held-out keys in common: {len(summary["split"]["overlap"])}; training keys the '
              f'learned peer was fitted on that are held out: {len(summary["split"]["fitted_on_held_out"])}.',
              f'- Wall time of the bench: {summary["wall_time_s"]:.0f} s, the runs on {summary["jobs"]} workers of '
              'the sweep engine (`tdrive_sim.sweep.run_cases`, a dask LocalCluster).',
              '', *machine_section(machine)]
    return '\n'.join(lines) + '\n'


def _extremes(held: list[dict], count: int = 5) -> list[str]:
    both = [r for r in held if 'learned' in r and r['feasible'] is not False]
    if not both:
        return []
    ranked = sorted(both, key=lambda r: r['learned']['accuracy'] - r['stage_detector']['accuracy'])
    out = []
    for title, members in (('learned peer ahead by most', ranked[::-1][:count]),
                           ('stage detector ahead by most', ranked[:count])):
        out += [f'Feasible held-out runs, {title}:', '', *RUN_HEAD, *(_run_row(r) for r in members), '']
    return out


FIGURE_AXES = ('contact_modulus', 'friction_scale', 'load', 'relaxation_time', 'step_angle', 'rate')


def figure(runs: list[dict], path: Path) -> bool:
    """detector.png: each held-out envelope case's accuracy, stage detector and learned peer, against
    the drawn axes; False (no figure) without such cases."""
    cases = [r for r in runs if r['group'] == 'held_out' and r['kind'] == 'envelope' and 'learned' in r]
    if not cases:
        return False
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 3, figsize=(12, 7), sharey=True)
    for ax, name in zip(axes.flat, FIGURE_AXES):
        x = [r['values'][name] for r in cases]
        for d, marker in (('stage_detector', 'o'), ('learned', 'x')):
            ax.scatter(x, [r[d]['accuracy'] for r in cases], s=12, marker=marker, label=TITLES[d], alpha=0.7)
        ax.axhline(TARGETS['accuracy']['min'], color='grey', lw=0.8, ls='--')
        ax.set_xlabel(name + (' (factor of the model)' if name in ('contact_modulus', 'relaxation_time', 'load')
                              else ' (rad)' if name == 'step_angle' else ' (Hz)' if name == 'rate' else ''))
        ax.set_ylim(max(0.0, min(min(r[d]['accuracy'] for r in cases) for d in ('stage_detector', 'learned'))
                        - 0.02), 1.005)
    for ax in axes[:, 0]:
        ax.set_ylabel('per-sample accuracy')
    fig.suptitle('Held-out envelope cases: stage detector and learned peer '
                 f"(dashed: the {TARGETS['accuracy']['min']:g} target)")
    fig.tight_layout(rect=(0, 0, 0.88, 1))
    fig.legend(*axes.flat[0].get_legend_handles_labels(), loc='center right')
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def print_summary(summary: dict) -> None:
    """Each group's figures per detector and the verdict, one line each, on stdout."""
    for group in ('training', 'held_out_feasible'):
        for d in DETECTORS:
            a = summary['aggregate'][group].get(d)
            if a:
                print(f'{GROUP_TITLES[group]}, {TITLES[d]}: {a["runs"]} runs, accuracy min {a["accuracy_min"]:.4f} '
                      f'mean {a["accuracy_mean"]:.4f}, sliding recall {fmt(a["recall"]["sliding"], ".3f")}, '
                      f'error median {fmt(a["error_median_ms"], ".1f")} ms '
                      f'(abs {fmt(a["error_abs_median_ms"], ".1f")}), '
                      f'changes {a["published_changes"]}/{a["true_changes"]}, {a["us_per_sample"]:.1f} us/sample')
    print(f'targets (accuracy >= {TARGETS["accuracy"]["min"]:g}, median abs change-time error <= '
          f'{TARGETS["delay"]["max"]:g} ms on every feasible held-out run): '
          f'{"met" if summary["targets_met"] else "NOT met"}')
