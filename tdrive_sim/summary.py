"""Scoring a run from its record: status, events, transitions, Table 1 (docs/design.md, "Summary keys").

The same functions score an offline run (`tdrive sim`) and a bag (`tdrive report`): both produce a
`RunRecord` of per-sample arrays from the plant's ground truth. `summarize` gives the summary's
common keys; `slip_events`, `jam_events` and `status` follow the definitions in docs/design.md,
"Summary keys", with the thresholds below; `table1` and `paper_comparison` read the deployment only
(`deploying`), `parked` the time after it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tdrive_control.model.reference import TABLE1
from tdrive_control.model.regimes import REGIMES, Regime
from tdrive_sim import paper

SLIP_MIN_DURATION = 0.01
"""s: the shortest stretch of sliding or running back that counts as a slip event."""
BACKSLIDE_SPEED = 2e-3
"""m/s: the carriage running back faster than this is slipping, whatever the regime."""
JAM_MIN_DURATION = 0.2
"""s: the shortest stretch of a stalled carriage at the torque limit that counts as a jam event."""
JAM_SPEED_SHARE = 0.1
"""Share of the drive speed below which the carriage counts as stalled."""
TRANSITION_MERGE_GAP = 0.2
"""s: stretches of stage 5 at most this far apart are one transition."""
ROLLING_SHARE = 0.5
"""Share of the drive speed above which the paper comparison reads the plant's rolling friction."""


@dataclass
class RunRecord:
    """Per-sample arrays of a run (SI units); regimes as indices into REGIMES."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    preload: np.ndarray
    embedment: np.ndarray
    thrust_command: np.ndarray
    true_regime: np.ndarray
    true_stage: np.ndarray
    torque_saturated: np.ndarray
    detected_regime: np.ndarray | None = None
    drive_speed: float = 0.0
    drive_start: float = 0.0
    travel: float = math.inf
    failure: str | None = None
    extra: dict = field(default_factory=dict)
    columns: dict = field(default_factory=dict)
    """Further per-sample arrays by name; the paper comparison reads `mu` and `normal_force` if there."""


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of the True stretches of a boolean array."""
    if mask.size == 0:
        return []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2], edges[1::2]))


def _long_runs(mask: np.ndarray, t: np.ndarray, min_duration: float) -> list[tuple[int, int]]:
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return [(a, b) for a, b in _runs(mask) if (b - a) * period >= min_duration - 1e-12]


def deploying(record: RunRecord) -> np.ndarray:
    """Samples before the deployment completed (after it the drive stops and holds)."""
    deployed_at = np.flatnonzero(record.position >= record.travel)
    return np.arange(record.t.size) < (deployed_at[0] if deployed_at.size else record.t.size)


def slip_events(record: RunRecord) -> list[tuple[int, int]]:
    rolled = np.cumsum(record.true_regime == Regime.STEADY_ROLLING.index) > 0
    sliding = (record.true_regime == Regime.SLIDING.index) & rolled
    backwards = record.velocity < -BACKSLIDE_SPEED
    return _long_runs((sliding | backwards) & deploying(record), record.t, SLIP_MIN_DURATION)


def jam_events(record: RunRecord) -> list[tuple[int, int]]:
    drive_on = (record.t > record.drive_start) & deploying(record)
    stuck = record.velocity < JAM_SPEED_SHARE * record.drive_speed
    return _long_runs(drive_on & stuck & record.torque_saturated, record.t, JAM_MIN_DURATION)


def status(record: RunRecord, slips, jams) -> str:
    if record.failure:
        return 'error'
    if record.position.size and np.max(record.position) >= record.travel:
        return 'deployed'
    if record.t.size == 0:
        return 'error'
    last = record.t.size - 1
    if jams and jams[-1][1] > last:
        return 'jammed'
    ends_slipping = record.true_regime[last] == Regime.SLIDING.index or record.velocity[last] < -BACKSLIDE_SPEED
    if ends_slipping or slips:
        return 'slipped'
    return 'incomplete'


def transitions(record: RunRecord) -> list[dict]:
    spans = _runs(record.true_stage == 5)
    merged: list[list[int]] = []
    for a, b in spans:
        if merged and record.t[a] - record.t[merged[-1][1] - 1] <= TRANSITION_MERGE_GAP:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    out = []
    for a, b in merged:
        speed = record.velocity[a:b] * 1e3
        out.append({'t_s': float(record.t[a]), 'end_s': float(record.t[b - 1]),
                    'preload_peak_N': float(np.max(record.preload[a:b])),
                    'speed_min_mm_s': float(np.min(speed)), 'speed_max_mm_s': float(np.max(speed))})
    return out


def _extremes(record: RunRecord, mask: np.ndarray) -> dict:
    return {'speed_mm_s': float(np.max(np.abs(record.velocity[mask]))) * 1e3,
            'preload_N': float(np.max(record.preload[mask])),
            'embedment_mm': float(np.max(record.embedment[mask])) * 1e3}


def table1(record: RunRecord) -> dict:
    """Extreme values per paper stage 2-6 over the deployment (as Table 1 reports them) against the
    paper's; a cell Table 1 cannot be compared with says why (`tdrive_sim.paper.NOT_COMPARABLE`)."""
    out = {}
    during = deploying(record)
    for stage, row in TABLE1.items():
        mask = (record.true_stage == stage) & during
        if not np.any(mask):
            out[str(stage)] = None
            continue
        cells = {}
        for key, value in _extremes(record, mask).items():
            cell = {'value': value, 'paper': getattr(row, key), 'relative_error': value / getattr(row, key) - 1.0}
            reason = paper.not_comparable(stage, key)
            cells[key] = {**cell, 'comparable': reason is None, **({'not_comparable': reason} if reason else {})}
        out[str(stage)] = cells
    return out


def parked(record: RunRecord) -> dict | None:
    """The device after the deployment (no paper stage): from when, for how long, its extremes."""
    after = ~deploying(record)
    if not np.any(after):
        return None
    start = int(np.argmax(after))
    return {'from_s': float(record.t[start]), 'duration_s': float(record.t[-1] - record.t[start]),
            **_extremes(record, after)}


def paper_comparison(record: RunRecord, table: dict, transitions_: list[dict]) -> dict:
    """`tdrive_sim.paper.compare` of the run, with the plant's friction points where the record has them."""
    points = None
    if 'mu' in record.columns and 'normal_force' in record.columns:
        points = paper.stage_points(record.true_stage, record.preload, record.columns['mu'],
                                    record.columns['normal_force'], deploying(record), record.velocity)
    return paper.compare(table, transitions_, points, ROLLING_SHARE * record.drive_speed)


def confusion(true: np.ndarray, detected: np.ndarray) -> list[list[int]]:
    n = len(REGIMES)
    matrix = np.zeros((n, n), dtype=int)
    np.add.at(matrix, (true, detected), 1)
    return matrix.tolist()


def summarize(record: RunRecord, scene: str, wall_time: float) -> dict:
    slips, jams = slip_events(record), jam_events(record)
    summary = {
        'scene': scene,
        'status': status(record, slips, jams),
        'sim_time_s': float(record.t[-1]) if record.t.size else 0.0,
        'wall_time_s': wall_time,
        'progress': float(min(np.max(record.position) / record.travel, 1.0)) if record.t.size else 0.0,
        'transitions': transitions(record),
        'table1': table1(record),
        'parked': parked(record),
        'slip_events': len(slips),
        'jam_events': len(jams),
        'thrust_mean_N': float(np.mean(record.thrust_command)) if record.t.size else 0.0,
        'thrust_max_N': float(np.max(record.thrust_command)) if record.t.size else 0.0,
        'regime_time_s': {r.value: float(np.sum(record.true_regime == r.index) * np.median(np.diff(record.t)))
                          if record.t.size > 1 else 0.0 for r in REGIMES},
    }
    summary['paper'] = paper_comparison(record, summary['table1'], summary['transitions'])
    if record.failure:
        summary['failure'] = record.failure
    if record.detected_regime is not None:
        summary['regime_accuracy'] = float(np.mean(record.detected_regime == record.true_regime))
        summary['confusion'] = {'labels': [r.value for r in REGIMES],
                                'matrix': confusion(record.true_regime, record.detected_regime)}
    summary.update(record.extra)
    return summary
