"""`tdrive bench loop`: the ROS loop measured - rate held, sample-to-command latency, drops, CPU.

For each rate (`--rates`, default 250 333 500 1000 Hz) and mode (`separate`: four processes as
`tdrive run` starts them; `composed`: `tdrive run --composed`) the stack runs once, recorder on, and
after both modes the anchor pair (`tdrive_sim.nodes.loop_anchor`) at that rate. Then two lockstep runs
per mode at the default rate (determinism), the in-process profile (`loop_profile`), and the report
(`loop_report`: targets as data, markdown and the plot). The measured summary is the JSON; ``--from
FILE`` reports a kept one again. Exit status 1 when a target is missed. docs/loop.md says what each
figure is and how it is measured.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from tdrive_control.interfaces import (CLOCK_TOPIC, DIAGNOSTICS_TOPIC, JOINT_NAMES, REGIME_TOPIC, SENSORS_TOPIC,
                                       THRUST_TOPIC, TRUTH_TOPIC, command_status, sensors_status)
from tdrive_sim.bench import loop_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, machine_info, output_options, progress,
                                     read_measured, rounded, write_report)
from tdrive_sim.bench.loop_report import COMPOSED_NODES, MODES, NODES, SCENE
from tdrive_sim.bench.report_common import fmt, verdict_lines
from tdrive_sim.cli import UsageError

NAME = 'loop'
DEFAULT_RATE = 250.0
"""The rate the targets are judged at: the default control rate (docs/loop.md)."""
DEFAULT_RATES = (250.0, 333.0, 500.0, 1000.0)
DEFAULT_DURATION = 10.0
QUICK_RATES = (250.0,)
QUICK_DURATION = 2.0
QUICK_LOCKSTEP_DURATION = 2.0
QUICK_PROFILE_SAMPLES = 200
PROFILE_SAMPLES = 2000
SEED = 1

START_ORDER = ('recorder', 'stage_detector', 'preload_controller', 'plant')
SAMPLE_PERIOD_S = 0.1
"""How often /proc/<pid>/stat and status are read."""
SETTLE_S = 1.5
"""Wall seconds between the plant's exit and stopping the others, so that each node's periodic
/diagnostics (every 1 s), with its final counts, reaches the bag."""
RECORDED = {SENSORS_TOPIC: 'plant', TRUTH_TOPIC: 'plant', CLOCK_TOPIC: 'plant /clock',
            REGIME_TOPIC: 'stage_detector', THRUST_TOPIC: 'preload_controller'}
"""Recorded topic -> the node whose count of published messages it is checked against."""
BAG_TOPICS = (SENSORS_TOPIC, REGIME_TOPIC, THRUST_TOPIC, DIAGNOSTICS_TOPIC)
CLK_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--rates', type=float, nargs='+', metavar='HZ', default=None,
                        help='rates to run (default 250 333 500 1000; --quick: 250); the targets are judged at '
                             f'{DEFAULT_RATE:g}')
    parser.add_argument('--modes', nargs='+', choices=MODES, default=list(MODES),
                        help='separate processes, and/or detector and controller composed in one')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help=f'sim time of each real-time run (default {DEFAULT_DURATION:g}; '
                             f'--quick {QUICK_DURATION:g})')
    parser.add_argument('--lockstep-duration', type=float, default=None, metavar='S',
                        help='sim time of each lockstep run (default: --duration; --quick '
                             f'{QUICK_LOCKSTEP_DURATION:g}); 0 skips the lockstep runs')
    parser.add_argument('--profile-samples', type=int, default=None, metavar='N',
                        help=f'samples of the in-process profile (default {PROFILE_SAMPLES}; --quick '
                             f'{QUICK_PROFILE_SAMPLES}); 0 skips it')
    parser.add_argument('--no-anchor', action='store_true', help='no bare rclpy pair after each rate')
    parser.add_argument('--quick', action='store_true', help='250 Hz only, short runs: checks the bench itself')
    parser.add_argument('--keep', type=Path, default=None, metavar='DIR',
                        help='keep every run (params, logs, bag, metrics) under DIR (default: a temporary '
                             'directory, removed at the end)')
    add_report_arguments(parser, NAME, 'loop.md, loop.json and loop.png')


# ---------------------------------------------------------------------------------------------------
# /proc sampling


def read_proc(pid: int) -> tuple[int, int, str] | None:
    """(utime + stime in clock ticks, VmRSS in kB, state) of a live process; None when it is gone."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii', errors='replace') as stat:
            text = stat.read()
        fields = text[text.rindex(')') + 2:].split()
        state, ticks = fields[0], int(fields[11]) + int(fields[12])
        rss = 0
        with open(f'/proc/{pid}/status', encoding='ascii', errors='replace') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    rss = int(line.split()[1])
                    break
    except (OSError, ValueError, IndexError):
        return None
    return ticks, rss, state


class ProcSampler(threading.Thread):
    """Reads CPU time and RSS of named processes every `period` s (monotonic time stamps)."""

    def __init__(self, period: float = SAMPLE_PERIOD_S):
        super().__init__(daemon=True, name='proc-sampler')
        self.period = period
        self.pids: dict[str, int] = {}
        self.samples: dict[str, list[tuple[float, int, int]]] = {}
        self._halt = threading.Event()
        self._lock = threading.Lock()

    def add(self, name: str, pid: int) -> None:
        with self._lock:
            self.pids[name] = pid
            self.samples.setdefault(name, [])
        self._sample_one(name, pid)

    def _sample_one(self, name: str, pid: int) -> None:
        now = time.monotonic()
        got = read_proc(pid)
        if got is not None and got[2] not in ('Z', 'X'):  # a zombie's counters are not read
            self.samples[name].append((now, got[0], got[1]))

    def run(self) -> None:
        while not self._halt.is_set():
            with self._lock:
                pids = dict(self.pids)
            for name, pid in pids.items():
                self._sample_one(name, pid)
            self._halt.wait(self.period)

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout=2.0)


def cpu_percent(samples: list[tuple[float, int, int]], t0: float, t1: float) -> float:
    """CPU time over [t0, t1] as % of one core, from the samples inside it (NaN with fewer than two)."""
    inside = [s for s in samples if t0 - 1e-9 <= s[0] <= t1 + 1e-9]
    if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
        return math.nan
    return 100.0 * (inside[-1][1] - inside[0][1]) / CLK_TCK / (inside[-1][0] - inside[0][0])


def rss_mb(samples: list[tuple[float, int, int]], t0: float, t1: float) -> float:
    inside = [s[2] for s in samples if t0 - 1e-9 <= s[0] <= t1 + 1e-9]
    return max(inside) / 1024.0 if inside else math.nan


def loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, 'getloadavg') else [math.nan] * 3


# ---------------------------------------------------------------------------------------------------
# The anchor and the stack


def stop_process(process: subprocess.Popen, grace: float = 5.0) -> int | None:
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace / 2), (signal.SIGKILL, grace)):
        if process.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=wait)
    return process.poll()


def start_anchor(role: str, domain: int, rate: float, duration: float, mode: str, run_dir: Path) -> subprocess.Popen:
    from tdrive_sim.orchestrate import LOOP_NICE, child_setup, ros_environment

    log = open(run_dir / 'logs' / f'anchor_{role}.log', 'wb')
    try:
        return subprocess.Popen(
            [sys.executable, '-m', 'tdrive_sim.nodes.loop_anchor', role, '--rate', repr(rate), '--duration',
             repr(duration), '--mode', mode, '--metrics', str(run_dir / f'anchor_{role}.json')],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=ros_environment(domain),
            preexec_fn=child_setup(LOOP_NICE))  # the stack's priority: a fair anchor
    finally:
        log.close()


def run_anchor(label: str, work: Path, *, rate: float, duration: float, lockstep: bool = False) -> dict:
    """The bare ping/echo pair at `rate`, alone on its own domain: its figures and CPU per sample."""
    from tdrive_sim.orchestrate import reserved_domain_id

    run_dir = work / label
    (run_dir / 'logs').mkdir(parents=True, exist_ok=True)
    sampler = ProcSampler()
    anchors: dict[str, subprocess.Popen] = {}
    mode = 'lockstep' if lockstep else 'realtime'
    with reserved_domain_id() as domain:
        try:
            for role in ('echo', 'ping'):
                process = anchors[role] = start_anchor(role, domain, rate, duration, mode, run_dir)
                sampler.add(role, process.pid)
            sampler.start()
            with contextlib.suppress(subprocess.TimeoutExpired):
                anchors['ping'].wait(timeout=duration * (50 if lockstep else 2) + 60)
        finally:
            for process in anchors.values():
                stop_process(process)
            sampler.stop()
    out: dict = {'rate_hz': rate, 'mode': mode, 'exit_codes': {role: p.poll() for role, p in anchors.items()}}
    ping, echo = (_read_json(run_dir / f'anchor_{role}.json') for role in ('ping', 'echo'))
    out['ping'], out['echo'] = ping, echo
    if ping and ping.get('window_ns'):
        t0, t1 = (x * 1e-9 for x in ping['window_ns'])
        out['cpu_percent'] = {role: cpu_percent(sampler.samples.get(role, []), t0, t1) for role in ('ping', 'echo')}
        rate_done = ping['published'] / ping['wall_time_s']
        out['cpu_us_per_sample'] = sum(v for v in out['cpu_percent'].values() if math.isfinite(v)) * 1e4 / rate_done
    return out


def write_params_file(run_dir: Path, overrides: list[str], bag: Path, metrics: Path) -> tuple[object, Path]:
    """The scene (validated) and its params file, made as `tdrive run` makes it."""
    from tdrive_sim.orchestrate import write_stack_params
    from tdrive_sim.scene import load_scene

    scene = load_scene(SCENE, overrides)
    return scene, write_stack_params(scene, bag, metrics, run_dir / 'params.yaml')


def _int(values: dict, key: str) -> int | None:
    try:
        return int(values[key])
    except (KeyError, TypeError, ValueError):
        return None


def run_stack(label: str, work: Path, *, rate: float, duration: float, lockstep: bool = False,
              mode: str = 'separate', anchor: bool = False, seed: int = SEED, sample_rss: bool = False,
              sample_period: float = SAMPLE_PERIOD_S) -> dict:
    """Run the stack once (`mode` separate or composed); everything measured, as a dict. With `anchor`
    the ping/echo pair follows at the same rate (`result['anchor']`)."""
    from tdrive_sim.orchestrate import LOOP_NICE, Stack, nice_of, reserved_domain_id, start_order, wait_for

    run_dir = work / label
    (run_dir / 'logs').mkdir(parents=True, exist_ok=True)
    bag_path, metrics_path = run_dir / 'bag', run_dir / 'plant_metrics.json'
    rtf = 0.0 if lockstep else 1.0
    overrides = [f'rate={rate!r}', f'duration={duration!r}', f'real_time_factor={rtf!r}', f'sensors.seed={seed}']
    if lockstep:
        overrides.append('lockstep=true')
    scene, params_file = write_params_file(run_dir, overrides, bag_path, metrics_path)
    names = start_order(scene, composed=(mode == 'composed'))
    wall_limit = duration * 3 + 90 if not lockstep else duration * 50 + 90
    result: dict = {'label': label, 'mode': mode, 'rate_hz': rate, 'duration_s': duration, 'lockstep': lockstep,
                    'real_time_factor': rtf, 'seed': seed, 'load_start': loadavg()}
    sampler = ProcSampler(sample_period)
    started = time.monotonic()
    with contextlib.ExitStack() as exits:
        domain = exits.enter_context(reserved_domain_id())
        stack = exits.enter_context(Stack(domain, run_dir / 'logs', LOOP_NICE, lockstep))
        try:
            for name in names:
                child = stack.start(name, ['--params-file', str(params_file)])
                sampler.add(name, child.process.pid)
                result.setdefault('nice', {})[name] = nice_of(child.process.pid)
            sampler.start()
            plant = stack.children['plant']
            wait_for(lambda: plant.returncode is not None or bool(stack.failed()), wall_limit, poll=0.05)
            plant_done = time.monotonic()
            time.sleep(max(SETTLE_S - (time.monotonic() - plant_done), 0.0))
        finally:
            result['exit_codes'] = stack.stop_all()
    sampler.stop()
    result['wall_total_s'] = time.monotonic() - started
    result['load_end'] = loadavg()
    result.update(_measure(run_dir, bag_path, metrics_path, sampler, lockstep,
                           tuple(n for n in (NODES if mode == 'separate' else COMPOSED_NODES) if n in names)))
    result['run_dir'] = str(run_dir)
    if sample_rss:
        result['samples'] = {name: list(s) for name, s in sampler.samples.items()}
    if anchor:
        result['anchor'] = run_anchor(f'{label}-anchor', work, rate=rate, duration=duration, lockstep=lockstep)
    return result


def _measure(run_dir: Path, bag_path: Path, metrics_path: Path, sampler: ProcSampler, lockstep: bool,
             nodes: tuple[str, ...]) -> dict:
    from tdrive_sim.bag import read_bag

    out: dict = {}
    try:
        loop = json.loads(metrics_path.read_text())
    except (OSError, ValueError) as error:
        out['error'] = f'no plant metrics ({metrics_path}): {error}'
        return out
    out['plant_metrics'] = loop
    wall = float(loop['wall_time_s'])
    window = loop.get('stepping_window_ns')  # CLOCK_MONOTONIC, as the sampler's time.monotonic()
    t0, t1 = (window[0] * 1e-9, window[1] * 1e-9) if window else (None, None)
    out['window'] = {'wall_s': wall}
    published = int(loop['samples_published'])
    answered = int(loop['samples_answered'])

    # CPU and memory, over the plant's stepping window
    cpu, rss = {}, {}
    for name in nodes:
        samples = sampler.samples.get(name, [])
        cpu[name] = cpu_percent(samples, t0, t1) if t0 is not None else math.nan
        rss[name] = rss_mb(samples, t0, t1) if t0 is not None else math.nan
    out['cpu_percent'], out['rss_mb'] = cpu, rss
    out['cpu_us_per_sample'] = {name: (value * 1e4 / (published / wall) if wall > 0 and published else math.nan)
                                for name, value in cpu.items()}

    # the bag
    try:
        bag = read_bag(bag_path, topics=BAG_TOPICS)  # not the truth: its counts come from the metadata
    except (OSError, ValueError) as error:
        out['bag_error'] = str(error)
        return out
    counts = {name.lstrip('/') if name != CLOCK_TOPIC else name: n for name, n in bag.counts.items()}
    out['bag_counts'] = counts
    det = bag.last_diagnostics(sensors_status('stage_detector'))
    ctl_in = bag.last_diagnostics(sensors_status('preload_controller'))
    ctl_out = bag.last_diagnostics(command_status('preload_controller'))
    classified = _int(det.values, 'classified') if det else None
    det_received = _int(det.values, 'received') if det else None
    ctl_received = _int(ctl_in.values, 'received') if ctl_in else None
    ctl_regimes = _int(ctl_in.values, 'regimes_received') if ctl_in else None
    commands = _int(ctl_out.values, 'commands') if ctl_out else None
    published_by = {'plant': published,
                    'stage_detector': classified if classified is not None else counts.get(REGIME_TOPIC),
                    'preload_controller': commands if commands is not None else counts.get(THRUST_TOPIC)}
    out['published'] = published_by
    out['published_source'] = {'plant': 'metrics', 'stage_detector': 'diagnostics' if classified is not None else 'bag',
                               'preload_controller': 'diagnostics' if commands is not None else 'bag'}
    out['rates_hz'] = {name: (n / wall if n is not None and wall > 0 else math.nan)
                       for name, n in published_by.items()}
    first_sample = float(bag.sensors.stamp.min()) if bag.sensors is not None and len(bag.sensors) else None
    first = {SENSORS_TOPIC: first_sample,
             REGIME_TOPIC: float(bag.regime.stamp.min()) if bag.regime is not None and len(bag.regime) else None,
             THRUST_TOPIC: float(bag.thrust.stamp.min()) if bag.thrust is not None and len(bag.thrust) else None}
    expected = {**published_by, 'plant /clock': int(loop['clocks_published'])}
    recorder_lost = {topic: max((expected[node] or 0) - counts.get(topic, 0), 0) for topic, node in RECORDED.items()}
    transport = {
        'samples_not_received_by_detector': max(published - det_received, 0) if det_received is not None else None,
        'samples_not_received_by_controller': max(published - ctl_received, 0) if ctl_received is not None else None,
        'regimes_not_received_by_controller': max(classified - ctl_regimes, 0)
        if classified is not None and ctl_regimes is not None else None,
        'commands_not_received_by_plant': max((commands or 0) - int(loop['commands_received']), 0)
        if commands is not None else None,
    }
    out['dropped'] = {
        'recorder': recorder_lost,
        'recorder_late_start_s': {topic: (stamp - first_sample if stamp is not None and first_sample is not None
                                          else None) for topic, stamp in first.items()},
        'transport': transport,
        'samples_unanswered': published - answered,
        'total': int(sum(recorder_lost.values()) + sum(v or 0 for v in transport.values())),
    }
    out['dropped']['unknown'] = [k for k, v in transport.items() if v is None]
    if bag.sensors is not None and len(bag.sensors):
        last = int(round(float(loop['sim_time_s']) * 1e9))
        recorded = set(int(round(x * 1e9)) for x in bag.sensors.stamp)
        out['dropped']['last_sample_missing_in_bag'] = last not in recorded
    if ctl_out:
        out['controller_regime_pairing'] = {k: _int(ctl_out.values, k)
                                            for k in ('regime_matched', 'regime_latest', 'regime_none')}
    if lockstep and bag.thrust is not None:
        out['thrust_sequence'] = {'stamp_ns': [int(round(s * 1e9)) for s in bag.thrust.stamp],
                                  'force': [float(f) for f in bag.thrust.force]}
        if bag.sensors is not None:
            out['sensor_digest'] = _sensor_digest(bag)
    return out


def _sensor_digest(bag) -> str:
    import hashlib

    import numpy as np

    sensors = bag.sensors
    order = np.argsort(sensors.stamp, kind='stable')
    digest = hashlib.sha256(np.ascontiguousarray(sensors.stamp[order]).tobytes())
    for joint in JOINT_NAMES:
        for quantity in ('position', 'velocity', 'effort'):
            with contextlib.suppress(Exception):
                digest.update(np.ascontiguousarray(sensors._get(joint, quantity)[order]).tobytes())
    return digest.hexdigest()


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def compare_thrust(a: dict | None, b: dict | None) -> dict:
    """Two lockstep runs' thrust sequences: identical, or where they part."""
    if not a or not b:
        return {'identical': False, 'reason': 'a run has no thrust sequence'}
    sa, fa, sb, fb = a['stamp_ns'], a['force'], b['stamp_ns'], b['force']
    out = {'commands': [len(sa), len(sb)], 'identical': sa == sb and fa == fb}
    common = {s: f for s, f in zip(sa, fa)}
    both = [(s, common[s], f) for s, f in zip(sb, fb) if s in common]
    differing = [(s, x, y) for s, x, y in both if x != y]
    out['common_stamps'] = len(both)
    out['differing_values'] = len(differing)
    out['max_abs_difference_N'] = max((abs(x - y) for _, x, y in differing), default=0.0)
    if differing:
        out['first_difference_s'] = differing[0][0] * 1e-9
    out['only_in_first'] = len(set(sa) - set(sb))
    out['only_in_second'] = len(set(sb) - set(sa))
    return out


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench loop']
    if args.rates is not None:
        parts.append('--rates ' + ' '.join(f'{r:g}' for r in args.rates))
    if list(args.modes) != list(MODES):
        parts.append('--modes ' + ' '.join(args.modes))
    for option, value in (('--duration', args.duration), ('--lockstep-duration', args.lockstep_duration),
                          ('--profile-samples', args.profile_samples)):
        if value is not None:
            parts.append(f'{option} {value:g}')
    if args.no_anchor:
        parts.append('--no-anchor')
    if args.quick:
        parts.append('--quick')
    parts += output_options(args)
    return ' '.join(parts)


def measure(args: argparse.Namespace) -> dict:
    """Every run the options ask for: the measured summary (no verdicts)."""
    rates = tuple(args.rates) if args.rates else (QUICK_RATES if args.quick else DEFAULT_RATES)
    duration = args.duration if args.duration is not None else (QUICK_DURATION if args.quick else DEFAULT_DURATION)
    lockstep_duration = (args.lockstep_duration if args.lockstep_duration is not None
                         else (QUICK_LOCKSTEP_DURATION if args.quick else duration))
    samples = args.profile_samples if args.profile_samples is not None else (
        QUICK_PROFILE_SAMPLES if args.quick else PROFILE_SAMPLES)
    if any(not (1.0 <= r <= 20000.0) for r in rates):
        raise UsageError('--rates: each rate must be in [1, 20000] Hz')
    if not duration > 0 or lockstep_duration < 0 or samples < 0:
        raise UsageError('--duration must be > 0; --lockstep-duration and --profile-samples >= 0')
    keep = args.keep is not None
    work = Path(args.keep) if keep else Path(tempfile.mkdtemp(prefix='tdrive-bench-loop-'))
    work.mkdir(parents=True, exist_ok=True)
    summary: dict = {'bench': NAME, 'command': command_line(args), 'machine': machine_info(), 'load_start': loadavg(),
                     'scene': SCENE, 'duration_s': duration, 'rates_hz': list(rates), 'modes': list(args.modes),
                     'default_rate_hz': DEFAULT_RATE, 'lockstep_rate_hz': DEFAULT_RATE,
                     'lockstep_duration_s': lockstep_duration, 'runs': [], 'anchors': []}
    try:
        for rate in rates:
            for mode in args.modes:
                progress(NAME, f'{rate:g} Hz {mode}, {duration:g} s of sim time (load {loadavg()[0]})')
                run = run_stack(f'{mode}-{rate:g}', work, rate=rate, duration=duration, mode=mode)
                summary['runs'].append(run)
                _progress_run(run)
            if not args.no_anchor:
                progress(NAME, f'{rate:g} Hz anchor pair')
                summary['anchors'].append(run_anchor(f'anchor-{rate:g}', work, rate=rate, duration=duration))
        if lockstep_duration > 0:
            summary['lockstep'] = {}
            for mode in args.modes:
                runs = []
                for i in (1, 2):
                    progress(NAME, f'lockstep {mode} run {i} of 2 at {DEFAULT_RATE:g} Hz (load {loadavg()[0]})')
                    run = run_stack(f'lockstep-{mode}-{i}', work, rate=DEFAULT_RATE, duration=lockstep_duration,
                                    lockstep=True, mode=mode)
                    pm = run.get('plant_metrics')
                    run['speed'] = pm['sim_time_s'] / pm['wall_time_s'] if pm and pm['wall_time_s'] > 0 else None
                    progress(NAME, f"  sim/wall {fmt(run['speed'], '.2f')}x")
                    runs.append(run)
                determinism = compare_thrust(runs[0].get('thrust_sequence'), runs[1].get('thrust_sequence'))
                determinism['sensors_identical'] = (runs[0].get('sensor_digest') is not None
                                                    and runs[0].get('sensor_digest') == runs[1].get('sensor_digest'))
                # what would make them differ: a step without its answer, a sample without its regime
                determinism['lockstep_timeouts'] = [(r.get('plant_metrics') or {}).get('lockstep_timeouts')
                                                    for r in runs]
                determinism['regime_pairing'] = [r.get('controller_regime_pairing') for r in runs]
                for run in runs:
                    run.pop('thrust_sequence', None)
                speeds = [r['speed'] for r in runs if r.get('speed')]
                summary['lockstep'][mode] = {'runs': runs, 'determinism': determinism,
                                             'speed': min(speeds) if speeds else None}
            if not args.no_anchor:
                summary['lockstep_anchor'] = run_anchor('anchor-lockstep', work, rate=DEFAULT_RATE,
                                                        duration=lockstep_duration, lockstep=True)
        if samples > 0:
            from tdrive_sim.bench.loop_profile import profile

            progress(NAME, f'profile: {samples} samples in-process')
            summary['profile'] = profile(samples, work)
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    summary['load_end'] = loadavg()
    for run in summary['runs'] + [r for e in (summary.get('lockstep') or {}).values() for r in e['runs']]:
        if not keep:
            run.pop('run_dir', None)
    return rounded(summary)


def run(args: argparse.Namespace) -> int:
    check_out_dir(args.out)
    summary = read_measured(args.from_json, args.out) if args.from_json is not None else measure(args)
    summary['targets'] = loop_report.judge(summary)
    summary['targets_met'] = all(t['pass'] for t in summary['targets'].values())
    markdown_path, json_path = write_report(NAME, loop_report.markdown(summary), summary, args.out,
                                            json_copy=args.json)
    loop_report.plot(summary, markdown_path.parent / loop_report.PLOT)
    print('\n'.join(verdict_lines(summary['targets'])))
    print(f'report: {markdown_path}, {json_path}')
    return 0 if summary['targets_met'] else 1


def _progress_run(r: dict) -> None:
    if 'rates_hz' not in r:
        progress(NAME, f"  failed: {r.get('error') or r.get('bag_error')}")
        return
    lat = r['plant_metrics']['latency_ms']
    rates = ', '.join(f'{k} {fmt(v, ".0f")}' for k, v in r['rates_hz'].items())
    progress(NAME, f"  rates {rates}; e2e p50 {fmt(lat['p50'], '.2f')} p99 {fmt(lat['p99'], '.2f')} ms; dropped "
                   f"{r['dropped']['total']}, unanswered {r['dropped']['samples_unanswered']}; load "
                   f"{r['load_start'][0]} -> {r['load_end'][0]}")
