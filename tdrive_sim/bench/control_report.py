"""The control bench's report: its measured JSON (`tdrive_sim.bench.control`) to markdown.

`TARGETS` holds the targets as data (docs/envelope.md); `judge` counts them over the envelope's
cases and `markdown` renders the summary. Run it again on a kept JSON with
``tdrive bench control --from FILE`` (the figure, friction_curves.png, is drawn by the run).
"""
from __future__ import annotations

from tdrive_sim.bench.report_common import meets

TARGETS = {
    'accuracy': {'what': "a feasible case's per-sample regime accuracy", 'min': 0.97},
    'shipped_saving': {'what': 'less mean thrust than a constant 60 N on a shipped scene', 'min': 0.40},
    'saving_share': {'what': 'share of the cases a constant 60 N deploys that take less mean thrust than it',
                     'min': 0.90},
}
"""The targets (docs/envelope.md): a feasible envelope case meets every target when it deploys with no
slip and no jam at this accuracy."""


def command_line(cases: int, tuning: bool) -> str:
    """The command that made a summary of `cases` envelope cases (the tuning draws or the held-out ones)."""
    return f"tdrive bench control --cases {cases}{' --tuning' if tuning else ''}"


def judge(rows: list[dict]) -> dict:
    """The envelope's targets, counted over the feasible cases (docs/envelope.md)."""
    feasible = [r for r in rows if r.get('feasible_at_N')]
    met = [r for r in feasible if r['model_status'] == 'deployed' and r['model_slip_events'] == 0
           and r['model_jam_events'] == 0 and meets(TARGETS['accuracy'], r['model_regime_accuracy'] or 0.0)]
    at_60 = [r for r in feasible if r['feasible_at_N'] == 60.0]
    saving = [r for r in at_60 if r['model_thrust_mean_N'] < r['constant_60_thrust_mean_N']]
    return {'cases': len(rows), 'feasible': len(feasible), 'infeasible': len(rows) - len(feasible),
            'all_targets_met': len(met),
            'deployed': sum(r['model_status'] == 'deployed' for r in feasible),
            'zero_slips': sum(r['model_slip_events'] == 0 for r in feasible),
            'zero_jams': sum(r['model_jam_events'] == 0 for r in feasible),
            'accuracy_met': sum(meets(TARGETS['accuracy'], r['model_regime_accuracy'] or 0.0) for r in feasible),
            'feasible_at_60': len(at_60), 'less_thrust_than_60': len(saving),
            'less_thrust_share': len(saving) / max(len(at_60), 1)}


def markdown(summary: dict) -> str:
    rows, envelope, figure = summary['baselines'], summary['envelope'], summary['curves']
    envelope_rows, counts, split = envelope['cases'], envelope['targets'], envelope['split']
    lines = ['# The model controller against constant-preload baselines, and over the envelope', '',
             f"Made by `{command_line(counts['cases'], split == 'tuning')}`.", '',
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
                     f"{row['thrust_saving_vs_max']:.0%} (target {TARGETS['shipped_saving']['min']:.0%}) | | | |")
    c = counts
    accuracy, saving_share = TARGETS['accuracy']['min'], TARGETS['saving_share']['min']
    lines += ['', f'## The envelope: {c["cases"]} {split} cases (docs/envelope.md)', '',
              f'- feasible (a constant 60, 80 or 100 N deploys it): {c["feasible"]}; infeasible: {c["infeasible"]}',
              f'- every target met (deployed, 0 slips, 0 jams, accuracy >= {accuracy}): '
              f'{c["all_targets_met"]} of {c["feasible"]}',
              f'- deployed {c["deployed"]}, without a slip {c["zero_slips"]}, without a jam {c["zero_jams"]}, '
              f'accuracy >= {accuracy}: {c["accuracy_met"]}',
              f'- less mean thrust than a constant 60 N, on the {c["feasible_at_60"]} cases it deploys: '
              f'{c["less_thrust_than_60"]} ({c["less_thrust_share"]:.0%}; target {saving_share:.0%})', '',
              '| case | scene | feasible at | controller | slips | jams | accuracy | thrust (N) | '
              'constant 60 N thrust | drawn |', '|---|---|---|---|---|---|---|---|---|---|']
    for r in envelope_rows:
        drawn = ', '.join(f"{k[6:]}={v:.3g}" for k, v in r.items() if k.startswith('drawn_') and isinstance(v, float))
        feasible = f"{r['feasible_at_N']:g} N" if r.get('feasible_at_N') else f"no ({r.get('infeasible_reason')})"
        lines.append(f"| {r['key']} | {r['scene']} | {feasible} | {r.get('model_status')} | "
                     f"{r.get('model_slip_events')} | {r.get('model_jam_events')} | "
                     f"{r.get('model_regime_accuracy') or 0:.3f} | {r.get('model_thrust_mean_N') or 0:.1f} | "
                     f"{r.get('constant_60_thrust_mean_N') or 0:.1f} | {drawn} |")
    lines += ['', '## Friction against preload', '', f"![friction curves]({figure['plot']})", '',
              '## Machine', '', *(f'- {key}: {value}' for key, value in summary['machine'].items()), '']
    return '\n'.join(lines)
