"""The loop bench's report: its measured JSON (`tdrive_sim.bench.loop`) to markdown and one plot.

`TARGETS` holds the targets as data; `judge` applies them to a summary, `markdown` and `plot` render
it. Every ratio is against the anchor pair of the same rate, measured in the same run. Run it again
on a kept JSON with ``tdrive bench loop --from FILE``. What the figures mean: docs/loop.md.
"""
from __future__ import annotations

import math
from pathlib import Path

from tdrive_control.interfaces import CLOCK_TOPIC, REGIME_TOPIC, SENSORS_TOPIC, THRUST_TOPIC, TRUTH_TOPIC
from tdrive_sim.bench.report_common import bound_text, fmt, machine_section, meets

SCENE = 'prototype'
"""The scene of every run of the stack (the loop bench's and the soak's)."""
NODES = ('plant', 'stage_detector', 'preload_controller', 'recorder')
COMPOSED_NODES = ('plant', 'tdrive_control_stack', 'recorder')
MODES = ('separate', 'composed')
STREAMS = (SENSORS_TOPIC, TRUTH_TOPIC, CLOCK_TOPIC, REGIME_TOPIC, THRUST_TOPIC)
TARGETS = {
    'rate_held': {'what': 'rate held by the plant, the detector and the controller, recorder on', 'min': 0.995},
    'dropped': {'what': 'messages dropped on any stream (regimes to the controller counted)', 'max': 0},
    'p99_periods': {'what': 'sample-to-command p99, in control periods', 'max': 1.0},
    'lockstep_speed': {'what': 'lockstep: sim time over wall time', 'min': 2.0},
    'lockstep_identical': {'what': 'lockstep: two runs of one seed give identical command sequences', 'equals': True},
}
"""The targets at the default rate (docs/loop.md); `rate_held` etc. are also shown at every rate."""
PLOT = 'loop.png'


def _ratio(a, b) -> float | None:
    if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in (a, b)) or b == 0:
        return None
    return a / b


def run_figures(run: dict) -> dict:
    """What the targets read of one real-time run: held fraction, drops, p99 in periods."""
    if 'rates_hz' not in run:
        return {}
    held = min(run['rates_hz'].values()) / run['rate_hz']
    p99 = run['plant_metrics']['latency_ms']['p99']
    return {'rate_held': held, 'dropped': run['dropped']['total'] + run['dropped']['samples_unanswered'],
            'p99_periods': p99 * 1e-3 * run['rate_hz'], 'p99_ms': p99}


def passes(name: str, value) -> bool:
    """Whether `value` meets the target `name` of `TARGETS`."""
    return meets(TARGETS[name], value)


def judge(summary: dict) -> dict:
    """Each target per mode at the default rate: pass, and the figure it rests on."""
    out: dict = {}
    rate = summary['default_rate_hz']
    for mode in summary['modes']:
        run = next((r for r in summary['runs'] if r['mode'] == mode and r['rate_hz'] == rate), None)
        figures = run_figures(run) if run else {}
        for name in ('rate_held', 'dropped', 'p99_periods'):
            value = figures.get(name)
            out[f'{name}:{mode}'] = {'pass': passes(name, value), 'measured': value}
        lock = (summary.get('lockstep') or {}).get(mode)
        if lock:
            out[f'lockstep_speed:{mode}'] = {'pass': passes('lockstep_speed', lock.get('speed')),
                                             'measured': lock.get('speed')}
            identical = bool(lock['determinism'].get('identical'))
            out[f'lockstep_identical:{mode}'] = {'pass': passes('lockstep_identical', identical),
                                                 'measured': identical}
    return out


def anchor_for(summary: dict, rate: float) -> dict:
    return next((a for a in summary.get('anchors', []) if a['rate_hz'] == rate), {})


def _nodes(run: dict) -> tuple[str, ...]:
    return COMPOSED_NODES if run['mode'] == 'composed' else NODES


def markdown(summary: dict) -> str:
    m = summary['machine']
    rate0 = summary['default_rate_hz']
    lines = [
        '# The ROS loop: rate held, sample-to-command latency, drops, CPU; separate and composed',
        '',
        f"Made by `{summary['command']}` on {m['date']}, {m['cpu']}, {m['cores']} cores ({m['cores_usable']} "
        f"usable), {m['python']}. Load average at the start {summary['load_start'][0]}, at the end "
        f"{summary['load_end'][0]}. Each run: the stack as `tdrive run` starts it (scene `{summary['scene']}`, "
        f"{summary['duration_s']:g} s of sim time at real time, recorder on): `separate` = plant, stage_detector, "
        'preload_controller, recorder as four processes; `composed` = detector and controller as two nodes of '
        'one process (`tdrive run --composed`). After both modes of a rate, the anchor: a bare rclpy ping/echo '
        'pair (`tdrive_sim/nodes/loop_anchor.py`) at the same rate. How to read it: `docs/loop.md`.',
        '',
        f'## Targets (at the default rate, {rate0:g} Hz)',
        '',
        '| target | mode | measured | |',
        '|---|---|---|---|',
    ]
    for key, verdict in summary['targets'].items():
        name, mode = key.split(':')
        value = verdict['measured']
        text = fmt(value, '.4g') if isinstance(value, float) else str(value)
        bound = TARGETS[name]
        lines.append(f"| {bound['what']} ({bound_text(bound)}) | {mode} | {text} | "
                     f"{'PASS' if verdict['pass'] else 'FAIL'} |")
    lines += ['', '## Rate held and latency, rate for rate', '', PLOT_LINE, '',
              '| rate Hz | mode | plant / detector / controller msg/s | held | sample -> command p50 / p99 / max ms '
              '| p99 in periods | dropped | stack / anchor p99 | CPU µs per sample (all processes) '
              '| stack / anchor CPU | load start -> end |',
              '|---|---|---|---|---|---|---|---|---|---|---|']
    for run in summary['runs']:
        if 'rates_hz' not in run:
            lines.append(f"| {run['rate_hz']:g} | {run['mode']} | {run.get('error') or run.get('bag_error')} "
                         '|  |  |  |  |  |  |  |  |')
            continue
        fig = run_figures(run)
        lat = run['plant_metrics']['latency_ms']
        anchor = anchor_for(summary, run['rate_hz'])
        rtt = (anchor.get('ping') or {}).get('rtt_ms', {})
        cpu = sum(v for v in run['cpu_us_per_sample'].values() if v is not None)
        pair = anchor.get('cpu_us_per_sample')
        lines.append(
            f"| {run['rate_hz']:g} | {run['mode']} | "
            + ' / '.join(fmt(run['rates_hz'][n], '.1f') for n in ('plant', 'stage_detector', 'preload_controller'))
            + f" | {fmt(100 * fig['rate_held'], '.2f')} % {'✓' if passes('rate_held', fig['rate_held']) else '✗'} | "
            f"{fmt(lat['p50'], '.2f')} / {fmt(lat['p99'], '.2f')} / {fmt(lat['max'], '.1f')} | "
            f"{fmt(fig['p99_periods'], '.2f')} {'✓' if passes('p99_periods', fig['p99_periods']) else '✗'} | "
            f"{fig['dropped']} {'✓' if passes('dropped', fig['dropped']) else '✗'} | "
            f"{fmt(_ratio(lat['p99'], rtt.get('p99')), '.1f')}x | {fmt(cpu, '.0f')} | "
            f"{fmt(_ratio(cpu, pair), '.1f')}x | {run['load_start'][0]} -> {run['load_end'][0]} |")
    lines += ['', '## The anchor pair', '',
              '| rate Hz | pings/s | round trip p50 / p99 ms | one hop p50 / p99 ms | CPU µs per sample ping + echo '
              '| unanswered |', '|---|---|---|---|---|---|']
    for anchor in summary.get('anchors', []):
        ping, echo = anchor.get('ping') or {}, anchor.get('echo') or {}
        rtt, hop = ping.get('rtt_ms', {}), echo.get('hop_ms', {})
        lines.append(f"| {anchor['rate_hz']:g} | {fmt(ping.get('sample_rate_hz'), '.1f')} | "
                     f"{fmt(rtt.get('p50'), '.3f')} / "
                     f"{fmt(rtt.get('p99'), '.3f')} | {fmt(hop.get('p50'), '.3f')} / {fmt(hop.get('p99'), '.3f')} | "
                     f"{fmt(anchor.get('cpu_us_per_sample'), '.0f')} | "
                     f"{ping.get('published', 0) - ping.get('answered', 0)} of {ping.get('published', 0)} |")
    lines += ['', '## Messages dropped', '',
              'Recorder: what a publisher says it published (its /diagnostics: plant, detector, controller) against '
              'what the bag holds. Transport: what the next node says it received against what was published to '
              'it: samples not received by the detector / the controller, regimes not received by the '
              'controller, commands not received by the plant. Unanswered: samples the plant got no command for.',
              '',
              '| run | sensors / truth / clock / regime / thrust lost in bag | samples not received: detector / '
              'controller | regimes not received: controller | commands not received: plant | unanswered | total | '
              'regime pairing own / latest / none |',
              '|---|---|---|---|---|---|---|---|']
    runs = list(summary['runs'])
    for mode, lock in (summary.get('lockstep') or {}).items():
        runs += lock.get('runs', [])
    for run in runs:
        d = run.get('dropped')
        if not d:
            continue
        rec, tr = d['recorder'], d['transport']
        pair = run.get('controller_regime_pairing') or {}
        lines.append(
            f"| {run['label']} | "
            + ' / '.join(fmt(rec.get(t), 'd') for t in STREAMS)
            + f" | {fmt(tr['samples_not_received_by_detector'], 'd')} / "
            f"{fmt(tr['samples_not_received_by_controller'], 'd')} | "
            f"{fmt(tr['regimes_not_received_by_controller'], 'd')} "
            f"| {fmt(tr['commands_not_received_by_plant'], 'd')} | {d['samples_unanswered']} | {d['total']} | "
            + ' / '.join(fmt(pair.get(k), 'd') for k in ('regime_matched', 'regime_latest', 'regime_none')) + ' |')
    lines += ['', '## CPU per process (% of one core over the stepping window; µs per sample)', '',
              '| rate Hz | mode | per process | RSS MB |', '|---|---|---|---|']
    for run in summary['runs']:
        if 'cpu_percent' not in run:
            continue
        names = _nodes(run)
        lines.append(f"| {run['rate_hz']:g} | {run['mode']} | " + '; '.join(
            f"{n} {fmt(run['cpu_percent'][n], '.0f')} % ({fmt(run['cpu_us_per_sample'][n], '.0f')} µs)" for n in names)
            + ' | ' + ' / '.join(fmt(run['rss_mb'][n], '.0f') for n in names) + ' |')
    lock = summary.get('lockstep')
    if lock:
        lines += ['', f"## Lockstep at {summary['lockstep_rate_hz']:g} Hz (`tdrive run --lockstep`)", '',
                  '| mode | run | sim s | wall s | sim / wall | timeouts | CPU µs per sample (all) |',
                  '|---|---|---|---|---|---|---|']
        for mode, entry in lock.items():
            for run in entry['runs']:
                pm = run.get('plant_metrics') or {}
                cpu = sum(v for v in (run.get('cpu_us_per_sample') or {}).values() if v is not None)
                lines.append(f"| {mode} | {run['label']} | {fmt(pm.get('sim_time_s'), '.2f')} | "
                             f"{fmt(pm.get('wall_time_s'), '.2f')} | {fmt(run.get('speed'), '.2f')}x | "
                             f"{pm.get('lockstep_timeouts', '-')} | {fmt(cpu, '.0f')} |")
        anchor = summary.get('lockstep_anchor') or {}
        ping = anchor.get('ping') or {}
        lines += ['', f"Anchor pair in lockstep: {fmt(ping.get('sample_rate_hz'), '.0f')} exchanges/s (two hops "
                  'each); determinism: ' + '; '.join(
                      f"{mode} {'identical' if e['determinism'].get('identical') else 'NOT identical'} "
                      f"({e['determinism'].get('commands')} commands)" for mode, e in lock.items()) + '.']
    hops = lockstep_hops(summary)
    if hops:
        lines += ['', f"## A lockstep sample, hop by hop ({summary['lockstep_rate_hz']:g} Hz, separate)", '',
                  'The critical path of one sample with `regime_pairing previous`: the detector works beside it, '
                  'on the other core. Work from the in-process profile (medians), the two hops from the anchor '
                  'pair in lockstep (a ping-pong exchange: two hops and nothing else), the whole from the runs.',
                  '', '| part | µs |', '|---|---|']
        lines += [f'| {name} | {fmt(value, ".0f")} |' for name, value in hops.items()]
    prof = summary.get('profile')
    if prof:
        lines += ['', '## Per-sample work of each node (in-process, no DDS; `tdrive_sim/bench/loop_profile.py`)', '']
        if 'callbacks' in prof:
            lines += ['| step | median µs | mean µs | p99 µs |', '|---|---|---|---|']
            for name, s in prof['callbacks']['us_per_sample'].items():
                lines.append(f"| {name} | {fmt(s['median'], '.0f')} | {fmt(s['mean'], '.0f')} | "
                             f"{fmt(s['p99'], '.0f')} |")
        if 'pure' in prof:
            lines += ['', '| pure call | median µs | mean µs | p99 µs |', '|---|---|---|---|']
            for name, s in prof['pure'].items():
                lines.append(f"| `{name}` | {fmt(s['median'], '.0f')} | {fmt(s['mean'], '.0f')} | "
                             f"{fmt(s['p99'], '.0f')} |")
        if 'serialization_us' in prof:
            lines += ['', '| message | bytes | serialize µs | deserialize µs |', '|---|---|---|---|']
            for name, s in prof['serialization_us'].items():
                lines.append(f"| {name} | {s['bytes']} | {s['serialize']:.1f} | {s['deserialize']:.1f} |")
    lines += ['', *machine_section(m)]
    return '\n'.join(lines) + '\n'


def lockstep_hops(summary: dict) -> dict | None:
    """µs per lockstep sample: each step of its critical path, their sum, and the measured whole."""
    prof = summary.get('profile') or {}
    lock = (summary.get('lockstep') or {}).get('separate')
    ping = (summary.get('lockstep_anchor') or {}).get('ping') or {}
    if 'callbacks' not in prof or 'serialization_us' not in prof or not lock or not lock.get('speed') \
            or not ping.get('sample_rate_hz'):
        return None
    cb, ser = prof['callbacks']['us_per_sample'], prof['serialization_us']
    parts = {
        'plant: step, publish the sample, then its truth and /clock (these beside the answer)':
        cb['plant']['median'] - cb['plant_on_thrust']['median'],
        'controller: take the sample, answer, publish the command': cb['preload_controller']['median']
        + ser['sensors (JointState)']['deserialize'],
        'plant: take the command': cb['plant_on_thrust']['median'] + ser['thrust_cmd (WrenchStamped)']['deserialize'],
        'two DDS hops and wake-ups (the anchor pair in lockstep)': 1e6 / ping['sample_rate_hz'],
    }
    parts['sum'] = sum(parts.values())
    parts['measured per sample (lockstep, slower of two runs)'] = 1e6 / (lock['speed'] * summary['lockstep_rate_hz'])
    parts['rest: the detector and the recorder on the same 2 cores, timers'] = \
        parts['measured per sample (lockstep, slower of two runs)'] - parts['sum']
    return parts


PLOT_LINE = f'![Held rate and p99 against the requested rate, per mode, with the anchor]({PLOT})'


def plot(summary: dict, path: Path) -> Path:
    """Held rate (fraction of the requested) and sample-to-command p99 against the requested rate."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (held_ax, p99_ax) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for mode, style in zip(MODES, ('o-', 's--')):
        runs = sorted((r for r in summary['runs'] if r['mode'] == mode and 'rates_hz' in r), key=lambda r: r['rate_hz'])
        if not runs:
            continue
        rates = [r['rate_hz'] for r in runs]
        held_ax.plot(rates, [100 * run_figures(r)['rate_held'] for r in runs], style, label=mode)
        p99_ax.plot(rates, [run_figures(r)['p99_ms'] for r in runs], style, label=mode)
    anchors = sorted((a for a in summary.get('anchors', []) if a.get('ping')), key=lambda a: a['rate_hz'])
    if anchors:
        rates = [a['rate_hz'] for a in anchors]
        held_ax.plot(rates, [100 * a['ping']['sample_rate_hz'] / a['rate_hz'] for a in anchors], 'k^:',
                     label='anchor pair')
        p99_ax.plot(rates, [a['ping']['rtt_ms']['p99'] for a in anchors], 'k^:', label='anchor pair')
    all_rates = sorted({r['rate_hz'] for r in summary['runs']})
    held_ax.axhline(100 * TARGETS['rate_held']['min'], color='grey', lw=0.8)
    p99_ax.plot(all_rates, [1e3 / r for r in all_rates], color='grey', lw=0.8, label='one period')
    for ax in (held_ax, p99_ax):
        ax.set_xscale('log')
        ax.set_xticks(all_rates, [f'{r:g}' for r in all_rates])
        ax.set_xlabel('requested rate (Hz)')
        ax.legend(fontsize=8)
    held_ax.set_ylabel('rate held (% of requested, slowest node)')
    p99_ax.set_ylabel('sample -> command p99 (ms)')
    p99_ax.set_yscale('log')
    fig.suptitle(f"tdrive bench loop: {summary['scene']}, recorder on, {summary['machine']['cores']} cores")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
