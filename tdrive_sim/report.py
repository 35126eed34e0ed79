"""The report of a recorded run: tables, plots and the summary (`tdrive report BAG`).

`build` makes a `RunRecord` of any rosbag2 bag of the stack (`tdrive_sim.bag.read_bag`), one entry
per ground-truth sample, and scores it with `tdrive_sim.summary` exactly as `tdrive sim` scores an
offline run; then it adds what only a recorded run has: the detector matched by stamp (`detector`),
the loop latency (`latency`, and `plant_latency` as the plant measured it), the message counts and
what was lost (`dropped`). `write_report` also writes the plots and report.md; `report_bag` returns
the summary, and writes it as JSON when given a path.

How the record, the latency's basis and the losses are read from a bag: docs/design.md, "The report
of a recorded run"; the summary's keys: docs/design.md, "Summary keys".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdrive_control.interfaces import PLANT_COMMAND_STATUS, PLANT_SIMULATION_STATUS, SENSORS_TOPIC
from tdrive_control.model.reference import TABLE1
from tdrive_control.model.regimes import REGIMES
from tdrive_sim.bag import Bag, match_stamps, published_counts, read_bag, sample_gaps
from tdrive_sim import paper
from tdrive_sim.summary import RunRecord, confusion, deploying, summarize

SAME_CLOCK_S = 1.0
"""Log times within this of the sensor stamps (median) are taken as the same clock."""
REGIME_COLORS = {
    'unloaded': '#bdbdbd', 'static': '#4c72b0', 'sliding': '#dd8452',
    'steady_rolling': '#55a868', 'transitional_rolling': '#c44e52',
}
STAGE_COLORS = {1: '#7f7f7f', 2: '#1f77b4', 3: '#ff7f0e', 4: '#2ca02c', 5: '#d62728', 6: '#9467bd'}


@dataclass
class Report:
    summary: dict
    notes: list[str] = field(default_factory=list)      # what could not be shown, and why
    files: dict[str, Path] = field(default_factory=dict)


# --- from the bag to the record and the figures of merit -------------------------------------------

def _forward_fill(values: np.ndarray, have: np.ndarray, initial: float = 0.0) -> np.ndarray:
    idx = np.where(have, np.arange(values.size), -1)
    np.maximum.accumulate(idx, out=idx)
    out = np.where(idx >= 0, values[np.maximum(idx, 0)], initial)
    return out


def record_from_bag(bag: Bag, scene=None, notes: list[str] | None = None) -> RunRecord | None:
    """The run's RunRecord (None without ground truth). Detected regimes are left out (see `detector`)."""
    notes = notes if notes is not None else []
    truth = bag.truth
    if truth is None or len(truth) == 0:
        return None
    order = np.argsort(truth.stamp, kind='stable')
    t = truth.stamp[order]
    fields = {name: values[order] for name, values in truth.fields.items()}
    if bag.thrust is not None and len(bag.thrust):
        idx = match_stamps(t, bag.thrust.stamp)
        have = idx >= 0
        thrust = _forward_fill(np.where(have, bag.thrust.force[np.maximum(idx, 0)], 0.0), have)
    else:
        thrust = np.nan_to_num(fields['thrust'])
        notes.append('no tdrive/thrust_cmd: the thrust figures are the applied thrust from the truth')
    drive_speed, drive_start, travel, failure = 0.0, 0.0, math.inf, None
    plant = bag.last_diagnostics(PLANT_SIMULATION_STATUS)
    if plant is not None and plant.values.get('failure'):
        failure = plant.values['failure']
    if scene is not None:
        drive_speed, drive_start, travel = scene.plant.drive_speed, scene.plant.drive_start, scene.plant.travel
    else:
        if plant is not None and plant.values.get('deployed') == 'true' and t.size:
            travel = float(np.nanmax(fields['position']))
        notes.append('no scene given (--scene): deployment taken from the plant\'s /diagnostics, '
                     'jam events not counted (they need the drive speed)')
    return RunRecord(t=t, position=fields['position'], velocity=fields['velocity'], preload=fields['preload'],
                     embedment=fields['embedment'], thrust_command=thrust, true_regime=truth.regime[order].astype(int),
                     true_stage=truth.stage[order], torque_saturated=truth.torque_saturated[order],
                     detected_regime=None, drive_speed=drive_speed, drive_start=drive_start, travel=travel,
                     failure=failure, columns={name: fields[name] for name in ('mu', 'normal_force') if name in fields})


def detector(bag: Bag) -> dict | None:
    """Detected against true regime, matched by stamp: accuracy, confusion, how many matched."""
    if bag.truth is None or bag.regime is None or not len(bag.truth) or not len(bag.regime):
        return None
    idx = match_stamps(bag.truth.stamp, bag.regime.stamp)
    ok = (idx >= 0) & (bag.truth.regime >= 0)
    detected = bag.regime.regime[np.maximum(idx, 0)]
    ok &= detected >= 0
    true, det = bag.truth.regime[ok].astype(int), detected[ok].astype(int)
    if true.size == 0:
        return {'regime_matched': 0, 'truth_samples': int(len(bag.truth))}
    return {'regime_accuracy': float(np.mean(det == true)),
            'confusion': {'labels': [r.value for r in REGIMES], 'matrix': confusion(true, det)},
            'regime_matched': int(true.size), 'truth_samples': int(len(bag.truth))}


def latency(bag: Bag) -> tuple[dict | None, np.ndarray]:
    """Loop latency per thrust command (ms) and its summary; its basis: docs/design.md, "The report"."""
    sensors, thrust = bag.sensors, bag.thrust
    if thrust is None or not len(thrust):
        return None, np.zeros(0)
    if sensors is not None and len(sensors):
        offset = float(np.median(sensors.log_ns * 1e-9 - sensors.stamp))
        idx = match_stamps(thrust.stamp, sensors.stamp)
        ok = idx >= 0
        if abs(offset) < SAME_CLOCK_S:
            basis = 'log time of the thrust command minus the stamp of the sensor sample it answers'
            values = (thrust.log_ns[ok] * 1e-9 - thrust.stamp[ok]) * 1e3
        else:
            basis = ('receive time of the thrust command minus receive time of the sensor sample it answers '
                     '(log times are not on the stamps\' clock)')
            values = (thrust.log_ns[ok] - sensors.log_ns[idx[ok]]) * 1e-6
    else:
        offset = float(np.median(thrust.log_ns * 1e-9 - thrust.stamp))
        if abs(offset) >= SAME_CLOCK_S:
            return None, np.zeros(0)
        basis = 'log time of the thrust command minus its stamp (no tdrive/sensors in the bag)'
        values = (thrust.log_ns * 1e-9 - thrust.stamp) * 1e3
    if values.size == 0:
        return None, values
    out = {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
           'max': float(np.max(values)), 'n': int(values.size), 'basis': basis}
    if bag.clock is not None and len(bag.clock) > 1 and abs(offset) < SAME_CLOCK_S:
        # sim-time log times advance in steps of the /clock period: the resolution of these figures
        steps = np.diff(np.sort(bag.clock.t))
        steps = steps[steps > 0]
        if steps.size:
            out['resolution_ms'] = float(np.median(steps)) * 1e3
    return out, values


def plant_latency(bag: Bag) -> dict | None:
    """The loop latency the plant measured itself (sample published -> its command received, steady
    clock), from its last 'plant: thrust command' status in the bag, if it reports one."""
    record = bag.last_diagnostics(PLANT_COMMAND_STATUS)
    if record is None or 'latency_p50_ms' not in record.values:
        return None
    try:
        p50, p99 = float(record.values['latency_p50_ms']), float(record.values['latency_p99_ms'])
    except (KeyError, ValueError):
        return None
    if not (math.isfinite(p50) and math.isfinite(p99)):
        return None
    out = {'p50': p50, 'p99': p99, 'basis': 'measured by the plant: sample published to its command received '
                                            '(steady clock), from its last /diagnostics in the bag'}
    if record.values.get('samples_answered', '').isdigit():
        out['n'] = int(record.values['samples_answered'])
    return out


def dropped(bag: Bag) -> dict:
    """What the bag shows was lost: sensor samples missing from the stamp sequence, samples the
    detector or the controller did not answer, and publisher-reported counts
    (`tdrive_sim.bag.published_counts` of the /diagnostics in the bag) against the bag's. The total
    counts what the recorder lost: missing sensor samples, or publisher counts above the bag's."""
    out: dict = {}
    if bag.sensors is not None and len(bag.sensors):
        stamps = np.rint(bag.sensors.stamp * 1e9).astype(np.int64)
        gaps = sample_gaps(np.sort(stamps))
        out['sensors_missing'] = gaps['missing']
        out['sensors_gaps'] = gaps['gaps']
        for name, series in (('regime_unanswered', bag.regime), ('thrust_unanswered', bag.thrust)):
            if series is not None:
                out[name] = int(np.sum(match_stamps(bag.sensors.stamp, series.stamp) < 0))
    published: dict[str, int] = {}
    for record in bag.diagnostics:
        if record.name.startswith('recorder'):
            continue
        for topic, n in published_counts(record.name, record.values).items():
            published[topic] = max(n, published.get(topic, 0))
    counts = {name.lstrip('/'): count for name, count in bag.counts.items()}
    lost = {topic: max(n - counts.get(topic, 0), 0) for topic, n in published.items()}
    if lost:
        out['publisher_reported_lost'] = lost
    # a reader's `received:<topic>` (the controller's of tdrive/regime) against its publisher's count
    received = {key[len('received:'):]: int(value) for record in bag.diagnostics
                if not record.name.startswith('recorder')
                for key, value in record.values.items() if key.startswith('received:') and value.isdigit()}
    in_transport = {topic: max(published[topic] - n, 0) for topic, n in received.items() if topic in published}
    if in_transport:
        out['reader_reported_lost'] = in_transport
    # the publisher's count of sensor samples covers the gaps in their stamps: count them once
    sensors = lost.get(SENSORS_TOPIC, out.get('sensors_missing', 0))
    out['total'] = int(sensors + sum(n for topic, n in lost.items() if topic != SENSORS_TOPIC)
                       + sum(in_transport.values()))
    return out


def _regime_names(indices: np.ndarray) -> list[str]:
    return [REGIMES[i].value if 0 <= i < len(REGIMES) else 'unknown' for i in indices]


def build(bag: Bag, scene=None, scene_name: str | None = None) -> Report:
    """The summary and notes of a bag (no files written)."""
    notes: list[str] = []
    if bag.recovered:
        notes.append(f'the bag {bag.recovered}')
    for topic, why in bag.skipped.items():
        notes.append(f'{topic} not read: {why}')
    name = scene_name or (scene.name if scene is not None else bag.path.name)
    record = record_from_bag(bag, scene, notes)
    if record is not None:
        summary = summarize(record, name, bag.duration_s)
        summary['wall_time_s'] = bag.duration_s
    else:
        notes.append('no tdrive/sim/truth: no status, transitions, Table 1, events, detector accuracy '
                     'or friction plot (they are scored against the ground truth)')
        summary = {'scene': name, 'wall_time_s': bag.duration_s}
        if bag.sensors is not None and len(bag.sensors):
            summary['sim_time_s'] = float(np.max(bag.sensors.stamp))
        if bag.thrust is not None and len(bag.thrust):
            summary['thrust_mean_N'] = float(np.mean(bag.thrust.force))
            summary['thrust_max_N'] = float(np.max(bag.thrust.force))
    found = detector(bag)
    if found is not None:
        summary.update(found)
        if 'regime_accuracy' not in found:
            notes.append('no tdrive/regime message matches a truth sample by stamp: no detector accuracy')
    elif bag.regime is None:
        notes.append('no tdrive/regime: no detector accuracy or confusion matrix')
    lat, _values = latency(bag)
    if lat is not None:
        summary['latency_ms'] = lat
        if lat.get('resolution_ms', 0.0) >= 0.1:
            notes.append(f"the log times are sim time, which advances in {lat['resolution_ms']:.3g} ms steps of "
                         '/clock: the bag\'s latency figures have that resolution (record with system time for '
                         'finer ones)')
    else:
        notes.append('no loop latency (it needs tdrive/thrust_cmd, and tdrive/sensors or sim-time log times)')
    measured = plant_latency(bag)
    if measured is not None:
        summary['latency_plant_ms'] = measured
    if bag.sensors is not None and len(bag.sensors) > 1:
        span = (bag.sensors.log_ns.max() - bag.sensors.log_ns.min()) * 1e-9
        stamps = bag.sensors.stamp
        summary['rate_hz'] = float((len(bag.sensors) - 1) / span) if span > 0 else None
        steps = np.diff(np.sort(stamps))
        steps = steps[steps > 0]
        summary['sample_rate_hz'] = float(1.0 / np.median(steps)) if steps.size else None  # nominal, by stamps
    lost = dropped(bag)
    summary['dropped'] = lost['total']
    summary['dropped_detail'] = lost
    summary['messages'] = bag.counts
    summary['bag'] = str(bag.path)
    summary['storage'] = bag.storage
    summary['missing_topics'] = bag.missing
    if bag.recovered:
        summary['recovered'] = bag.recovered
    summary['notes'] = notes  # the same list as Report.notes
    return Report(summary=summary, notes=notes)


# --- the figures ---------------------------------------------------------------------------------------

def _runs(values: np.ndarray) -> list[tuple[int, int]]:
    if values.size == 0:
        return []
    edges = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate(([0], edges))
    stops = np.concatenate((edges, [values.size]))
    return list(zip(starts.tolist(), stops.tolist()))


def _bands(ax, t: np.ndarray, regimes: np.ndarray, y0: float, height: float) -> None:
    if t.size == 0:
        return
    order = np.argsort(t, kind='stable')
    t, regimes = t[order], regimes[order]
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    for a, b in _runs(regimes):
        name = _regime_names(regimes[a:a + 1])[0]
        end = t[b] if b < t.size else t[-1] + period
        ax.broken_barh([(t[a], end - t[a])], (y0, height), transform=ax.get_xaxis_transform(),
                       facecolors=REGIME_COLORS.get(name, '#ffffff'), edgecolors='none')


def plot_timeseries(bag: Bag, path: Path) -> bool:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    sensors, truth, thrust = bag.sensors, bag.truth, bag.thrust
    if not any(x is not None and len(x) for x in (sensors, truth, thrust)):
        return False
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(10, 9))
    fig.subplots_adjust(left=0.08, right=0.93, bottom=0.06, top=0.91, hspace=0.12)
    panels = (('speed (mm/s)', lambda s: s.axial_velocity * 1e3, 'velocity', 1e3),
              ('preload (N)', lambda s: s.preload, 'preload', 1.0),
              ('embedment (mm)', lambda s: s.embedment * 1e3, 'embedment', 1e3))
    for ax, (label, measured, key, scale) in zip(axes, panels):
        if sensors is not None and len(sensors):
            ax.plot(sensors.stamp, measured(sensors), lw=0.8, label='measured (tdrive/sensors)')
        if truth is not None and len(truth):
            ax.plot(truth.stamp, truth.fields[key] * scale, lw=0.8, ls='--', label='true (tdrive/sim/truth)')
        ax.set_ylabel(label)
    ax = axes[3]
    if thrust is not None and len(thrust):
        ax.step(thrust.stamp, thrust.force, where='post', lw=0.8, label='command (tdrive/thrust_cmd)')
    if truth is not None and len(truth):
        ax.plot(truth.stamp, truth.fields['thrust'], lw=0.8, ls='--', label='applied (truth)')
    ax.set_ylabel('thrust (N)')
    ax.set_xlabel('sim time (s)')
    for ax in axes:
        ax.margins(y=0.25)
        if bag.regime is not None and len(bag.regime):
            _bands(ax, bag.regime.stamp, bag.regime.regime, 0.94, 0.06)
        if truth is not None and len(truth):
            _bands(ax, truth.stamp, truth.regime, 0.875, 0.06)
        for y, text in ((0.97, 'detected'), (0.905, 'true')):
            ax.text(1.003, y, text, transform=ax.transAxes, fontsize=6, va='center', ha='left')
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc='lower right', fontsize=7)
    handles = [Patch(color=c, label=n) for n, c in REGIME_COLORS.items()]
    fig.legend(handles=handles, loc='upper center', ncols=len(handles), fontsize=8,
               title='regime bands along the top of each panel: upper = detected, lower = true', title_fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_friction(bag: Bag, path: Path) -> bool:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    truth = bag.truth
    if truth is None or not len(truth):
        return False
    preload = truth.fields['preload']
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.13, top=0.9, wspace=0.22)
    for stage in sorted(set(truth.stage.tolist())):
        mask = (truth.stage == stage) & np.isfinite(preload)
        if not np.any(mask):
            continue
        label = f'stage {stage}' if stage > 0 else 'stage ?'
        for ax, key in zip(axes, ('traction', 'mu')):
            ax.scatter(preload[mask], truth.fields[key][mask], s=4, color=STAGE_COLORS.get(stage, 'k'), label=label)
    axes[0].set_ylabel('friction force, traction (N)')
    axes[1].set_ylabel('friction coefficient mu')
    for ax in axes:
        ax.set_xlabel('preload (N)')
        ax.legend(fontsize=7, markerscale=3)
    fig.suptitle('friction against preload, by true stage (tdrive/sim/truth)')
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_paper(bag: Bag, scene, path: Path) -> bool:
    """The paper's Fig. 22/23 analogue over the deployment (`tdrive_sim.paper.plot_friction_trends`)."""
    record = record_from_bag(bag, scene)
    if record is None or not {'mu', 'normal_force'} <= set(record.columns):
        return False
    points = paper.stage_points(record.true_stage, record.preload, record.columns['mu'],
                                record.columns['normal_force'], deploying(record), record.velocity)
    return bool(points) and paper.plot_friction_trends(points, path)


def plot_latency(values: np.ndarray, summary: dict | None, path: Path) -> bool:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    if values.size == 0 or summary is None:
        return False
    fig, ax = plt.subplots(figsize=(7, 4))
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.13, top=0.9)
    ax.hist(values, bins=min(60, max(10, values.size // 20)), color='#4c72b0')
    for key, style in (('p50', '-'), ('p99', '--')):
        ax.axvline(summary[key], color='k', ls=style, lw=1, label=f"{key} {summary[key]:.3f} ms")
    ax.set_xlabel('loop latency (ms)')
    ax.set_ylabel('thrust commands')
    ax.set_title(summary['basis'], fontsize=8)
    ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


# --- the Markdown -------------------------------------------------------------------------------------

def markdown(bag: Bag, report: Report) -> str:
    s = report.summary
    lines = [f'# tdrive report: {bag.path.name}', '',
             f'- bag: `{bag.path}` ({bag.storage}), {bag.duration_s:.2f} s of log time'
             + (f'; {bag.recovered}' if bag.recovered else ''),
             f"- scene: {s.get('scene')}"]
    if 'status' in s:
        lines.append(f"- status: **{s['status']}** after {s['sim_time_s']:.3f} s of sim time, progress "
                     f"{s.get('progress', 0):.0%}; slip events {s['slip_events']}, jam events {s['jam_events']}")
    if 'thrust_mean_N' in s:
        lines.append(f"- thrust: mean {s['thrust_mean_N']:.2f} N, max {s['thrust_max_N']:.2f} N")
    lines += ['', '## Messages', '', '| topic | type | messages |', '|---|---|---:|']
    for name, info in sorted(bag.topics.items()):
        lines.append(f'| `{name}` | {info.msgtype} | {info.count} |')
    if s.get('rate_hz'):
        sampled = f", sampled at {s['sample_rate_hz']:.1f} Hz by their stamps" if s.get('sample_rate_hz') else ''
        lines.append(f"\nSensor samples received at {s['rate_hz']:.1f} Hz (log time){sampled}.")
    d = s.get('dropped_detail', {})
    lines += ['', '## Dropped', '', f"- total: {s.get('dropped', 0)}"]
    for key in ('sensors_missing', 'sensors_gaps', 'regime_unanswered', 'thrust_unanswered'):
        if key in d:
            lines.append(f'- {key.replace("_", " ")}: {d[key]}')
    for topic, n in d.get('publisher_reported_lost', {}).items():
        lines.append(f'- {topic}: {n} published but not in the bag')
    lines += ['', '## Table 1', '']
    if 'table1' in s:
        lines += table1_markdown(s)
    else:
        lines.append('Not available: the bag has no ground truth (tdrive/sim/truth).')
    lines += ['', '## Detector accuracy and confusion matrix', '']
    if 'regime_accuracy' in s:
        labels = s['confusion']['labels']
        lines += [f"Accuracy {s['regime_accuracy']:.2%} over {s['regime_matched']} samples matched by stamp "
                  f"(of {s['truth_samples']} truth samples). Rows: true regime; columns: detected.", '',
                  '| true \\ detected | ' + ' | '.join(labels) + ' |', '|---|' + '---:|' * len(labels)]
        for label, row in zip(labels, s['confusion']['matrix']):
            lines.append(f'| {label} | ' + ' | '.join(str(v) for v in row) + ' |')
    else:
        lines.append('Not available: it needs tdrive/regime and tdrive/sim/truth with matching stamps.')
    lines += ['', '## Loop latency', '']
    if 'latency_ms' in s:
        lat = s['latency_ms']
        resolution = f" (resolution {lat['resolution_ms']:.3g} ms)" if 'resolution_ms' in lat else ''
        lines.append(f"p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, max {lat['max']:.3f} ms over {lat['n']} "
                     f"thrust commands{resolution}; {lat['basis']}.")
    else:
        lines.append('Not available: it needs tdrive/thrust_cmd and tdrive/sensors (or sim-time log times).')
    if 'latency_plant_ms' in s:
        lat = s['latency_plant_ms']
        lines.append(f"\nAs the plant measured it: p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms"
                     + (f" over {lat['n']} samples" if 'n' in lat else '') + f"; {lat['basis']}.")
    lines += ['', '## Plots', '']
    for key, title in (('timeseries', 'Speed, preload, embedment and thrust; detected and true regimes'),
                       ('friction', 'Friction force and coefficient against preload, by stage'),
                       ('paper', 'The paper\'s Fig. 22/23: friction against preload per stage, model and plant'),
                       ('latency', 'Loop latency')):
        if key in report.files:
            lines.append(f'![{title}]({report.files[key].name})')
        else:
            lines.append(f'- {title}: not drawn (no data for it in the bag)')
    if report.notes:
        lines += ['', '## What this report cannot show', ''] + [f'- {note}' for note in report.notes]
    return '\n'.join(lines) + '\n'


def table1_markdown(s: dict) -> list[str]:
    """The paper comparison of a summary: Table 1 side by side, the parked device, the transition peaks
    against ADAMS, the friction orders (README and docs/paper.md give the same tables)."""
    comparison = s['paper']
    lines = ['Extreme values per paper stage over the deployment (start until the travel is complete), as Table 1 '
             'reports them: ours, the paper\'s, relative error (n/c: not comparable, see below).', '',
             '| stage | speed (mm/s) | paper | err | preload (N) | paper | err | embedment (mm) | paper | err |',
             '|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
    cells = {(cell['stage'], cell['key']): cell for cell in comparison['table1']['cells']}
    reasons = {}
    for stage in TABLE1:
        row = []
        for key in paper.TABLE1_KEYS:
            cell = cells[stage, key]
            ours = 'not reached' if cell['ours'] is None else f"{cell['ours']:.3f}"
            error = 'n/c' if not cell['comparable'] else ''
            if cell['relative_error'] is not None:
                error = f"{cell['relative_error']:+.1%}"
            row.append(f"{ours} | {cell['paper']:.3f} | {error}")
            if not cell['comparable']:
                reasons.setdefault(cell['not_comparable'], []).append(f'{stage} {key.split("_")[0]}')
        lines.append(f'| {stage} | ' + ' | '.join(row) + ' |')
    tally = comparison['table1']
    lines += ['', f"{tally['within_tolerance']} of the {tally['comparable']} comparable cells within "
                  f"{tally['tolerance']:.0%}" + (f"; not reached: {', '.join(tally['not_reached'])}"
                                                 if tally['not_reached'] else '') + '.']
    lines += [f"- not comparable ({', '.join(names)}): {reason}" for reason, names in reasons.items()]
    if s.get('parked'):
        park = s['parked']
        lines += ['', f"Parked (after the travel is complete, from {park['from_s']:.3f} s for "
                      f"{park['duration_s']:.3f} s; no paper stage, left out of the extremes): speed up to "
                      f"{park['speed_mm_s']:.3f} mm/s, preload "
                      f"{park['preload_N']:.2f} N, embedment {park['embedment_mm']:.3f} mm."]
    peaks = comparison['peaks']
    if peaks['peaks_N']:
        lines += ['', 'Transition preload peaks against ADAMS (per wheel, a third of its layer of three):', '',
                  '| | peaks (N) | fall ratios |', '|---|---|---|',
                  '| ours | ' + ', '.join(f'{p:.1f}' for p in peaks['peaks_N']) + ' | '
                  + ', '.join(f'{r:.3f}' for r in peaks['fall_ratios']) + ' |',
                  '| ADAMS | ' + ', '.join(f'{p:.1f}' for p in peaks['adams_peaks_per_wheel_N']) + ' | '
                  + ', '.join(f'{r:.3f}' for r in peaks['adams_fall_ratios']) + ' |',
                  '', 'Fall ratios less ADAMS\'s: ' + ', '.join(f'{d:+.3f}' for d in peaks['ratio_differences'])
                  + f" (within +-{peaks['tolerance']:.2f}: {'yes' if peaks['within_tolerance'] else 'no'})."]
    if s.get('transitions'):
        lines += ['', 'Transitions (stage 5):', '']
        for k, tr in enumerate(s['transitions'], 1):
            lines.append(f"- {k}: {tr['t_s']:.3f} s to {tr['end_s']:.3f} s, preload peak {tr['preload_peak_N']:.1f} N, "
                         f"speed {tr['speed_min_mm_s']:.2f} to {tr['speed_max_mm_s']:.2f} mm/s")
    friction = comparison['friction']
    model = friction['model']
    lines += ['', f"Friction force at equal preload: the paper {friction['paper_order']}; the model at "
                  f"{model['preload_N']:.1f} N {model['order']} ("
                  + ', '.join(f'{k}: {v:.2f} N' for k, v in model['force_N'].items()) + ')']
    plant = friction.get('plant')
    if plant and plant.get('preload_N') is not None:
        lines[-1] += (f"; the plant at {plant['preload_N']:.1f} N {plant['order']} ("
                      + ', '.join(f'{k}: {v:.2f} N' for k, v in plant['force_N'].items()) + ')')
    lines[-1] += '.'
    return lines


# --- all of it -----------------------------------------------------------------------------------------

def write_report(bag_path: str | Path, out_dir: str | Path, scene=None, scene_name: str | None = None) -> Report:
    """Read the bag, write the plots and report.md into out_dir; the Report (summary, notes, files)."""
    bag = read_bag(bag_path)
    report = build(bag, scene, scene_name)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lat, values = latency(bag)
    for key, draw in (('timeseries', lambda p: plot_timeseries(bag, p)),
                      ('friction', lambda p: plot_friction(bag, p)),
                      ('paper', lambda p: plot_paper(bag, scene, p)),
                      ('latency', lambda p: plot_latency(values, lat, p))):
        target = out / f'{key}.png'
        if draw(target):
            report.files[key] = target
    report.files['report'] = out / 'report.md'
    report.files['report'].write_text(markdown(bag, report), encoding='utf-8')
    return report


def report_bag(bag_path: str | Path, out_dir: str | Path, scene=None, json_path: str | Path | None = None) -> dict:
    """`write_report` for callers that have a scene name (or a Scene, or nothing): the summary dict.

    A name that does not load as a scene is kept as the summary's scene name (with a note). Raises
    `tdrive_sim.bag.BagError` (a ValueError) for a path that is not a readable bag."""
    name = None
    if isinstance(scene, str):
        from tdrive_control.parameters import ParameterError
        from tdrive_sim.scene import load_scene

        name = scene
        try:
            scene = load_scene(scene)
        except (ParameterError, OSError):
            scene = None
    report = write_report(bag_path, out_dir, scene, name)
    if name is not None and scene is None:
        report.notes.append(f'scene {name!r} could not be loaded: scored without it')
    report.summary['report_files'] = {key: str(path) for key, path in report.files.items()}
    if json_path is not None:
        import json

        Path(json_path).write_text(json.dumps(report.summary, indent=2), encoding='utf-8')
    return report.summary


__all__ = ['Report', 'build', 'detector', 'dropped', 'latency', 'markdown', 'plant_latency', 'record_from_bag',
           'report_bag',
           'write_report']
