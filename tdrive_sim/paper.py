"""A run against the paper (docs/paper.md): Table 1 side by side, the transition peaks, the friction trends.

- Table 1 is read over the deployment only (the summary's `table1`). Stage 2's speed and stage 3's row
  are shown beside ours as not comparable (`NOT_COMPARABLE` says why); the other cells carry their error.
- The three transition preload peaks fall from step to step: their ratios against ADAMS's per-wheel
  peaks (150, 118.4, 96.3 N a layer of three: ratios 0.79 and 0.81).
- The friction trends (the paper's Fig. 22/23): friction force (mu F_N) and coefficient against the
  preload, per stage - the model's lines (eq. 44-47, the tube's conformity for stages 4 and 6,
  `tdrive_control.model.conformity`) and the plant's points - and their order at equal preload.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tdrive_control.model.conformity import conformal_contact, tube_radius
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.friction import TABLE1_E_STAR, RubberModel, friction_coefficient
from tdrive_control.model.reference import ADAMS_PRELOAD_PEAKS_N, TABLE1, WHEELS_PER_LAYER
from tdrive_control.model.regimes import Regime, regime_of_stage

TABLE1_KEYS = ('speed_mm_s', 'preload_N', 'embedment_mm')
TOLERANCE = 0.10
"""Relative error within which a comparable Table 1 cell counts as reproduced."""
_PROTOCOL = 'from a prototype protocol the paper does not describe'
_STAGE3 = ("stage 3 is a break-away slide inside the compressed contact, which a controller must not make "
           "to fill a cell; Table 1's row comes " + _PROTOCOL)
NOT_COMPARABLE = {
    (2, 'speed_mm_s'): "stage 2 is preloaded with no motion yet (both speeds under 0.5 mm/s by the truth's "
                       "definition); Table 1's 4.82 mm/s comes " + _PROTOCOL,
    **{(3, key): _STAGE3 for key in TABLE1_KEYS},
}
"""Table 1 cells that cannot be compared under the physical stage definitions, and why."""
ADAMS_PEAKS_PER_WHEEL_N = tuple(peak / WHEELS_PER_LAYER for peak in ADAMS_PRELOAD_PEAKS_N)
ADAMS_FALL_RATIOS = tuple(b / a for a, b in zip(ADAMS_PEAKS_PER_WHEEL_N, ADAMS_PEAKS_PER_WHEEL_N[1:]))
FALL_RATIO_TOLERANCE = 0.05
STAGE_TUBES = {2: 0, 3: 0, 4: 0, 5: 0, 6: 3}
"""The stage tube of each stage's model line: stage 6's is the narrowest (the fourth) tube."""
STAGE_SPEEDS_M_S = {stage: TABLE1[stage].speed_mm_s * 1e-3 for stage in TABLE1}
"""Each stage's speed for the model lines (eq. 40's rolling term, the sliding frequency): Table 1's."""
FIGURE_PRELOADS_N = np.linspace(5.0, 60.0, 111)


def not_comparable(stage: int, key: str) -> str | None:
    """Why a Table 1 cell cannot be compared, or None if it can."""
    return NOT_COMPARABLE.get((int(stage), key))


def table1_comparison(table1: dict) -> dict:
    """Table 1 side by side: every cell (ours, the paper's, the error where comparable) and a tally."""
    cells = []
    for stage, paper in TABLE1.items():
        row = table1.get(str(stage))
        for key in TABLE1_KEYS:
            reason = not_comparable(stage, key)
            ours = None if row is None else row[key]['value']
            error = None if reason is not None or ours is None else ours / getattr(paper, key) - 1.0
            cells.append({'stage': stage, 'key': key, 'ours': ours, 'paper': getattr(paper, key),
                          'relative_error': error, 'comparable': reason is None,
                          'within_tolerance': None if error is None else abs(error) <= TOLERANCE,
                          **({'not_comparable': reason} if reason else {})})
    scored = [cell for cell in cells if cell['relative_error'] is not None]
    missing = [f"{cell['stage']}:{cell['key']}" for cell in cells if cell['comparable'] and cell['ours'] is None]
    largest = max(scored, key=lambda cell: abs(cell['relative_error']), default=None)
    return {'cells': cells, 'tolerance': TOLERANCE, 'comparable': len(scored) + len(missing),
            'within_tolerance': sum(cell['within_tolerance'] for cell in scored), 'not_reached': missing,
            'largest_error': None if largest is None else {k: largest[k] for k in ('stage', 'key', 'relative_error')}}


def peak_comparison(transitions: list[dict]) -> dict:
    """The transition preload peaks, their fall ratios, and ADAMS's per wheel."""
    peaks = [transition['preload_peak_N'] for transition in transitions]
    ratios = [b / a for a, b in zip(peaks, peaks[1:]) if a > 0.0]
    differences = [ours - adams for ours, adams in zip(ratios, ADAMS_FALL_RATIOS)]
    complete = len(ratios) == len(ADAMS_FALL_RATIOS)
    return {'peaks_N': peaks, 'fall_ratios': ratios, 'adams_peaks_per_wheel_N': list(ADAMS_PEAKS_PER_WHEEL_N),
            'adams_fall_ratios': list(ADAMS_FALL_RATIOS), 'ratio_differences': differences,
            'tolerance': FALL_RATIO_TOLERANCE,
            'within_tolerance': complete and all(abs(d) <= FALL_RATIO_TOLERANCE for d in differences)}


def relabel_stages(true_regime: np.ndarray, true_stage: np.ndarray, step_fraction: np.ndarray,
                   position: np.ndarray, first_edge: float, share: float) -> np.ndarray:
    """The paper stages the truth would give with its step share at `share` (the plant's is 3 %): a
    rolling sample is stage 5 when more than that share of the contact force is off the flat wall,
    else 4 before the wheel's centre first passed the first step's edge and 6 after; the others kept."""
    rolling = np.isin(true_regime, (Regime.STEADY_ROLLING.index, Regime.TRANSITIONAL_ROLLING.index))
    passed = np.maximum.accumulate(position) > first_edge
    return np.where(rolling, np.where(step_fraction > share, 5, np.where(passed, 6, 4)), true_stage)


# --- the friction trends (Fig. 22/23) --------------------------------------------------------------

def model_line(stage: int, preload, rubber: RubberModel | None = None, contact: HertzContact | None = None):
    """The model's coefficient of a paper stage at the preloads (N): eq. 44-47 at the pressure of the
    wheel's contact inside its stage tube, at the stage's Table 1 speed."""
    rubber = rubber or RubberModel()
    contact = conformal_contact(contact or HertzContact(TABLE1_E_STAR), tube_radius(STAGE_TUBES[stage]))
    speed = STAGE_SPEEDS_M_S[stage]
    return friction_coefficient(regime_of_stage(stage), pressure=contact.mean_pressure_at_force(preload),
                                speed=speed, slip_speed=speed, rubber=rubber, radius=0.025)


def model_order(preload: float) -> dict:
    """The model's friction force per stage at one preload, and the stages from the most to the least."""
    forces = {stage: float(model_line(stage, preload)) * preload for stage in (3, 4, 5, 6)}
    ranked = sorted(forces, key=forces.get, reverse=True)
    return {'preload_N': preload, 'force_N': {str(s): f for s, f in forces.items()},
            'order': ' > '.join(str(s) for s in ranked)}


def stage_points(stage: np.ndarray, preload: np.ndarray, mu: np.ndarray, normal_force: np.ndarray,
                 within: np.ndarray, speed: np.ndarray) -> dict[int, tuple[np.ndarray, ...]]:
    """The plant's points per paper stage 2-6 over `within`: (preload, friction force mu F_N, mu, |speed|)."""
    ok = within & np.isfinite(preload) & np.isfinite(mu) & np.isfinite(normal_force)
    out = {}
    for number in TABLE1:
        mask = ok & (stage == number)
        if np.any(mask):
            out[number] = (preload[mask], mu[mask] * normal_force[mask], mu[mask], np.abs(speed[mask]))
    return out


def plant_order(points: dict, rolling_speed: float) -> dict | None:
    """The plant's friction per rolling stage at one preload where stages 4, 5 and 6 all have points
    rolling at `rolling_speed` or faster (the drive's start and the stop left out: there the static
    coefficient blends into the rolling one), the middle of their common preload range, from a
    straight-line fit of each stage's points in that range."""
    rolling = {}
    for number in (4, 5, 6):
        if number in points:
            fast = points[number][3] >= rolling_speed
            if np.count_nonzero(fast) >= 2:
                rolling[number] = (points[number][0][fast], points[number][1][fast])
    if len(rolling) < 2:
        return None
    low = max(float(np.min(p)) for p, _f in rolling.values())
    high = min(float(np.max(p)) for p, _f in rolling.values())
    if high <= low:
        return {'preload_N': None, 'note': 'the rolling stages share no preload range'}
    preload = 0.5 * (low + high)
    forces = {}
    for number, (p, f) in rolling.items():
        near = (p >= low) & (p <= high)
        if not np.any(near):  # its points skip the common range (a gap in its preloads): no reading at it
            continue
        slope, offset = np.polyfit(p[near], f[near], 1) if np.ptp(p[near]) > 0.0 else (0.0, float(np.mean(f[near])))
        forces[str(number)] = float(slope * preload + offset)
    ranked = sorted(forces, key=forces.get, reverse=True)
    return {'preload_N': preload, 'range_N': [low, high], 'rolling_speed_mm_s': rolling_speed * 1e3,
            'force_N': forces, 'order': ' > '.join(ranked)}


def friction_trends(points: dict | None, rolling_speed: float) -> dict:
    """The orders at equal preload: the paper's, the model's (at Table 1's stage 6 preload), the plant's."""
    out = {'paper_order': '4 > 5 > 6 > 3', 'model': model_order(TABLE1[6].preload_N)}
    if points:
        out['plant'] = plant_order(points, rolling_speed)
    return out


def compare(table1: dict, transitions: list[dict], points=None, rolling_speed: float = 0.0) -> dict:
    """The summary's `paper` entry; rolling_speed: the least speed of the points the plant's order reads."""
    return {'table1': table1_comparison(table1), 'peaks': peak_comparison(transitions),
            'friction': friction_trends(points, rolling_speed)}


def plot_friction_trends(points: dict, path: str | Path, title: str = '') -> bool:
    """Fig. 22/23 analogue: friction force and coefficient against preload, model lines and plant points."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colors = {2: '#1f77b4', 3: '#ff7f0e', 4: '#2ca02c', 5: '#d62728', 6: '#9467bd'}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.12, top=0.86, wspace=0.22)
    for number in TABLE1:
        mu = model_line(number, FIGURE_PRELOADS_N)
        label = f'stage {number} model' + (' (4th tube)' if STAGE_TUBES[number] else '')
        style = '--' if number == 6 else '-'
        axes[0].plot(FIGURE_PRELOADS_N, mu * FIGURE_PRELOADS_N, style, color=colors[number], lw=1.5, label=label)
        axes[1].plot(FIGURE_PRELOADS_N, mu, style, color=colors[number], lw=1.5, label=label)
        if number in points:
            preload, force, coefficient, _speed = points[number]
            step = max(preload.size // 400, 1)  # a few hundred points a stage keep the figure readable
            for ax, y in zip(axes, (force, coefficient)):
                ax.scatter(preload[::step], y[::step], s=2, color=colors[number], alpha=0.5,
                           label=f'stage {number} plant')
    axes[0].set_ylabel('friction force mu F_N (N)')
    axes[1].set_ylabel('friction coefficient mu')
    axes[1].set_ylim(0.6, 1.2)
    for ax in axes:
        ax.set_xlabel('radial preload (N)')
        ax.legend(fontsize=6, ncols=2, markerscale=3)
    fig.suptitle(title or 'friction against preload per stage: model lines (eq. 44-47), plant points '
                          '(the paper: 4 > 5 > 6 > 3 at equal preload)', fontsize=9)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True
