"""`tdrive bench loop`: the ROS loop - rate held, end-to-end latency, drops and CPU per node.

For each sensor rate (`--rates`, default 250 500 1000 Hz) the whole stack runs as processes, the way
`tdrive run` runs it: the installed executables (`tdrive_sim.orchestrate.Stack`) on a reserved ROS
domain, one params file made from the prototype scene (its ``rate`` and ``duration`` overridden,
real_time_factor 1, the plant waiting for its three sensor subscribers and exiting when done, the
other nodes on sim time, the recorder on). Measured, per run:

- rate each node held: the plant's samples/s (its metrics file: samples published over the wall
  time from its first sample to its exit); the detector's and the controller's messages/s = what
  they say they published on their last /diagnostics in the bag (``classified``, ``commands``) over
  the same wall time (the bag's counts of tdrive/regime and tdrive/thrust_cmd are given beside);
- end-to-end latency p50/p99: the plant's metrics (a sample published -> the thrust command
  answering it received, on the steady clock);
- messages dropped: per recorded topic, what the publisher says it published against what the bag
  holds (tdrive/sensors, truth and /clock against the plant's count; tdrive/regime against the
  detector's; tdrive/thrust_cmd against the controller's), the first recorded stamp of each topic
  (a late DDS match between a publisher and the recorder shows as a late start), and in transport:
  samples the detector and the controller never received, commands the plant never received;
  samples left unanswered (plant: published - answered) are given too;
- CPU per node: utime + stime from /proc/<pid>/stat, sampled every 0.1 s, over the plant's stepping
  window, as % of one core (and as CPU microseconds per sample); resident memory (VmRSS) too;
- the machine's load average at the start and at the end of the run.

The anchor: in the same run, right after the stack (so that neither loads the other's window), a
bare rclpy pair in two processes on its own reserved domain (`anchor_main`, started with
``python -c``): the "ping" publishes a sensor-sized JointState at the same rate on a steady-clock
timer (the plant's catch-up scheme), the "echo" answers each with a WrenchStamped of the same stamp,
both with the stack's QoS and executor (EventsExecutor, spun in slices). The ping measures what the
plant measures (sample out -> its answer in, steady clock), the echo the one-way hop (the ping's
steady-clock send time rides in the message). The stack's figures are then given as ratios to the
anchor's: the anchor is what rclpy and DDS cost on this machine at this moment, the rest is the
stack's own; the machine may be shared, so ratios are what to compare.

Lockstep: two runs at 1 kHz with ``lockstep true, real_time_factor 0`` and the same seed (and, as
`tdrive run --lockstep` sets it, the controller's ``regime_wait`` 0.1 s: each command waits for the
regime of its own sample): sim time
over wall time achieved (the plant's metrics), against a bare ping-pong in lockstep (each ping sent
when the last one's answer arrived) in the first run; and whether the two bags hold identical
thrust sequences (stamps and values, and the sensor streams too) - the determinism lockstep is for.

Profile (in this process, no DDS traffic): the three nodes are built in-process on a reserved
domain and their callbacks called directly in loop order (plant step and publish -> detector
`_on_sensors` -> controller `_on_regime` + `_on_sensors` -> plant `_on_thrust`), timed per sample and
profiled with cProfile; beside them the pure `PlantSimulator.step` (+ sensors and truth),
`StageDetector.update`, `PreloadController.update`, and the (de)serialization of every message of a
sample (what each subscriber pays on top of its callback).

Targets (reported PASS/FAIL; the command exits 1 when one fails): 1 kHz held by every node with the
recorder on (each >= 99 % of the rate), zero messages dropped, end-to-end p99 <= 2 ms; lockstep
>= 2x real time at 1 kHz. `--quick` runs 1 kHz only (unless --rates), 3 s runs, short lockstep runs
and a short profile, to check the bench itself; the committed report is a default run.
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

from tdrive_control.interfaces import (CLOCK_TOPIC, DIAGNOSTICS_TOPIC, JOINT_NAMES, REGIME_STATUS, REGIME_TOPIC,
                                       SENSORS_TOPIC, THRUST_TOPIC, TRUTH_KEYS, TRUTH_STATUS, TRUTH_TOPIC,
                                       command_status, sensors_status)
from tdrive_sim.bench.common import (check_out_dir, machine_info, machine_section, output_options, progress,
                                     write_report)
from tdrive_sim.cli import UsageError

NAME = 'loop'
SCENE = 'prototype'
DEFAULT_RATES = (250.0, 500.0, 1000.0)
DEFAULT_DURATION = 10.0
QUICK_RATES = (1000.0,)
QUICK_DURATION = 3.0
QUICK_LOCKSTEP_DURATION = 2.0
QUICK_PROFILE_SAMPLES = 500
PROFILE_SAMPLES = 3000
LOCKSTEP_RATE = 1000.0
SEED = 1

TARGET_RATE_HZ = 1000.0
RATE_TOLERANCE = 0.01
"""A node holds the rate when it publishes at least (1 - this) times it."""
TARGET_P99_MS = 2.0
TARGET_LOCKSTEP_SPEED = 2.0

NODES = ('plant', 'stage_detector', 'preload_controller', 'recorder')
START_ORDER = ('recorder', 'stage_detector', 'preload_controller', 'plant')
ANCHORS = ('anchor_ping', 'anchor_echo')
SAMPLE_PERIOD_S = 0.1
"""How often /proc/<pid>/stat and status are read."""
SETTLE_S = 1.5
"""Wall seconds between the plant's exit and stopping the others, so that each node's periodic
/diagnostics (every 1 s), with its final counts, reaches the bag."""
PING_TOPIC, PONG_TOPIC = 'bench/ping', 'bench/pong'
ANCHOR_GRACE_S = 0.5
"""The ping waits this long after its last sample for the answers still on their way."""
ANCHOR_LOCKSTEP_TIMEOUT_S = 0.1
"""Lockstep ping: the next ping goes without the answer after this wall time (the plant's command_timeout)."""
MAX_CATCH_UP_S = 0.05
MIN_TIMER_PERIOD = 5e-4
RECORDED = {SENSORS_TOPIC: 'plant', TRUTH_TOPIC: 'plant', CLOCK_TOPIC: 'plant /clock',
            REGIME_TOPIC: 'stage_detector', THRUST_TOPIC: 'preload_controller'}
"""Recorded topic -> the node whose count of published messages it is checked against."""
BAG_TOPICS = (SENSORS_TOPIC, REGIME_TOPIC, THRUST_TOPIC, DIAGNOSTICS_TOPIC)
CLK_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--rates', type=float, nargs='+', metavar='HZ', default=None,
                        help='sensor rates to run (default 250 500 1000; --quick: 1000)')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help=f'sim time of each real-time run (default {DEFAULT_DURATION:g}; '
                             f'--quick {QUICK_DURATION:g})')
    parser.add_argument('--lockstep-duration', type=float, default=None, metavar='S',
                        help='sim time of each lockstep run (default: --duration; --quick '
                             f'{QUICK_LOCKSTEP_DURATION:g}); 0 skips the lockstep runs')
    parser.add_argument('--profile-samples', type=int, default=None, metavar='N',
                        help=f'samples of the in-process profile (default {PROFILE_SAMPLES}; --quick '
                             f'{QUICK_PROFILE_SAMPLES}); 0 skips it')
    parser.add_argument('--no-anchor', action='store_true', help='no bare rclpy pair after the stack')
    parser.add_argument('--quick', action='store_true', help='1 kHz only, short runs: checks the bench itself')
    parser.add_argument('--keep', type=Path, default=None, metavar='DIR',
                        help='keep every run (params, logs, bag, metrics) under DIR (default: a temporary '
                             'directory, removed at the end)')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of loop.md and loop.json (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary dict to FILE')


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

    def last_alive(self, name: str) -> float | None:
        samples = self.samples.get(name) or []
        return samples[-1][0] if samples else None


def cpu_percent(samples: list[tuple[float, int, int]], t0: float, t1: float) -> float:
    """CPU time over [t0, t1] as % of one core, from the samples inside it (NaN with fewer than two)."""
    inside = [s for s in samples if t0 - 1e-9 <= s[0] <= t1 + 1e-9]
    if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
        return math.nan
    return 100.0 * (inside[-1][1] - inside[0][1]) / CLK_TCK / (inside[-1][0] - inside[0][0])


def rss_mb(samples: list[tuple[float, int, int]], t0: float, t1: float) -> float:
    inside = [s[2] for s in samples if t0 - 1e-9 <= s[0] <= t1 + 1e-9]
    return max(inside) / 1024.0 if inside else math.nan


def quantile_ms(values_ns: list[int], q: float) -> float:
    """The plant's quantile (sorted, index min(int(q n), n - 1)), in ms; NaN without values."""
    if not values_ns:
        return math.nan
    ordered = sorted(values_ns)
    return ordered[min(int(q * len(ordered)), len(ordered) - 1)] * 1e-6


def loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, 'getloadavg') else [math.nan] * 3


# ---------------------------------------------------------------------------------------------------
# The anchor: a bare rclpy publisher/subscriber pair, two processes

ANCHOR_CODE = 'import sys; from tdrive_sim.bench.loop import anchor_main; sys.exit(anchor_main(sys.argv[1:]))'


def anchor_main(argv: list[str]) -> int:
    """`python -c ANCHOR_CODE ping|echo --rate HZ --duration S --mode realtime|lockstep --metrics FILE`."""
    parser = argparse.ArgumentParser(prog='loop-anchor')
    parser.add_argument('role', choices=('ping', 'echo'))
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--duration', type=float, default=10.0)
    parser.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime')
    parser.add_argument('--metrics', required=True)
    parser.add_argument('--graph-timeout', type=float, default=60.0)
    args = parser.parse_args(argv)

    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future
    from sensor_msgs.msg import JointState

    from tdrive_control.nodes.ros_executor import make_executor, spin_in_slices
    from tdrive_control.nodes.qos import STREAM_QOS
    from tdrive_control.nodes.stamps import stamp_ns, time_from_ns

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = Future()

    def on_signal(signum, frame):  # noqa: ARG001
        if not stop.done():
            stop.set_result('signal')

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    node = Node(f'bench_anchor_{args.role}')
    clock_ns = time.monotonic_ns  # CLOCK_MONOTONIC: rclpy's steady clock, shared by the processes
    metrics: dict = {'role': args.role, 'rate_hz': args.rate, 'mode': args.mode}

    if args.role == 'echo':
        hops: list[int] = []
        pong = WrenchStamped()
        pong.header.frame_id = 'tdrive_preload'
        pub = node.create_publisher(WrenchStamped, PONG_TOPIC, STREAM_QOS)
        counts = {'received': 0}

        def on_ping(msg) -> None:
            now = clock_ns()
            hops.append(now - int(round(msg.effort[0] * 1e9)))
            counts['received'] += 1
            pong.header.stamp = msg.header.stamp
            pong.wrench.force.x = 1.0
            pub.publish(pong)

        node.create_subscription(JointState, PING_TOPIC, on_ping, STREAM_QOS)

        def finish() -> None:
            metrics.update({'received': counts['received'], 'hop_ms': {
                'p50': quantile_ms(hops, 0.5), 'p99': quantile_ms(hops, 0.99), 'max': quantile_ms(hops, 1.0)}})
    else:
        n_total = max(int(round(args.rate * args.duration)), 1)
        period_ns = 1e9 / args.rate
        joint = JointState(name=list(JOINT_NAMES))
        nan = math.nan
        sent: dict[int, int] = {}
        rtts: list[int] = []
        state = {'published': 0, 'answered': 0, 'started': None, 'done': None, 'lag_events': 0, 'timeouts': 0,
                 'anchor_ns': 0, 'anchor_k': 0, 'awaiting': None, 'awaiting_since': 0, 'timer': None}
        pub = node.create_publisher(JointState, PING_TOPIC, STREAM_QOS)

        def publish_one() -> None:
            k = state['published']
            key = int(round(k * period_ns))
            joint.header.stamp = time_from_ns(key)
            joint.position = [0.0, 0.0, 0.0, 0.0, nan]
            joint.velocity = [0.0, 0.0, nan, nan, nan]
            now = clock_ns()
            joint.effort = [now * 1e-9, nan, nan, nan, 0.0]
            pub.publish(joint)
            sent[key] = now
            if state['started'] is None:
                state['started'] = now
            state['published'] = k + 1
            state['awaiting'], state['awaiting_since'] = key, now
            if state['published'] >= n_total and state['done'] is None:
                state['done'] = now

        def on_pong(msg) -> None:
            key = stamp_ns(msg.header.stamp)
            at = sent.pop(key, None)
            if at is None:
                return
            rtts.append(clock_ns() - at)
            state['answered'] += 1
            if args.mode == 'lockstep' and key == state['awaiting'] and state['published'] < n_total:
                publish_one()

        pong_sub = node.create_subscription(WrenchStamped, PONG_TOPIC, on_pong, STREAM_QOS)

        def realtime_tick() -> None:
            now = clock_ns()
            due = min(state['anchor_k'] + int((now - state['anchor_ns']) * 1e-9 * args.rate), n_total)
            backlog = due - state['published']
            limit = max(2, int(math.ceil(MAX_CATCH_UP_S * args.rate)))
            if backlog > limit:
                state['lag_events'] += 1
                backlog = limit
                state['anchor_ns'], state['anchor_k'] = now, state['published'] + limit
            for _ in range(backlog):
                publish_one()

        def lockstep_watchdog() -> None:
            if (state['published'] < n_total and state['awaiting'] is not None
                    and clock_ns() - state['awaiting_since'] > ANCHOR_LOCKSTEP_TIMEOUT_S * 1e9):
                state['timeouts'] += 1
                publish_one()

        def check_done() -> None:
            if state['done'] is not None and (state['answered'] >= state['published']
                                              or clock_ns() - state['done'] > ANCHOR_GRACE_S * 1e9):
                state['end'] = clock_ns()
                if not stop.done():
                    stop.set_result('done')

        deadline = clock_ns() + args.graph_timeout * 1e9

        def check_graph() -> None:
            if state['timer'] is not None:
                return
            ready = pub.get_subscription_count() >= 1 and pong_sub.get_publisher_count() >= 1
            if not (ready or clock_ns() > deadline):
                return
            state['anchor_ns'], state['anchor_k'] = clock_ns(), 0
            if args.mode == 'lockstep':
                publish_one()
                state['timer'] = node.create_timer(0.02, lockstep_watchdog)
            else:
                state['timer'] = node.create_timer(max(1.0 / args.rate, MIN_TIMER_PERIOD), realtime_tick)

        node.create_timer(0.02, check_graph)
        node.create_timer(0.02, check_done)

        def finish() -> None:
            end = state.get('end') or clock_ns()
            wall = (end - state['started']) * 1e-9 if state['started'] else 0.0
            metrics.update({'published': state['published'], 'answered': state['answered'],
                            'rtt_ms': {'p50': quantile_ms(rtts, 0.5), 'p99': quantile_ms(rtts, 0.99),
                                       'max': quantile_ms(rtts, 1.0)},
                            'wall_time_s': wall, 'sample_rate_hz': state['published'] / wall if wall > 0 else 0.0,
                            'lag_events': state['lag_events'], 'lockstep_timeouts': state['timeouts']})

    executor = make_executor()
    executor.add_node(node)
    try:
        spin_in_slices(executor, node.context, stop)
    except KeyboardInterrupt:
        pass
    finally:
        finish()
        Path(args.metrics).write_text(json.dumps(metrics, indent=2))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _die_with_parent() -> None:
    from tdrive_sim.orchestrate import _die_with_parent as die
    die()


def start_anchor(role: str, domain: int, rate: float, duration: float, mode: str, run_dir: Path) -> subprocess.Popen:
    from tdrive_sim.orchestrate import ros_environment

    log = open(run_dir / 'logs' / f'anchor_{role}.log', 'wb')
    try:
        return subprocess.Popen(
            [sys.executable, '-c', ANCHOR_CODE, role, '--rate', repr(rate), '--duration', repr(duration),
             '--mode', mode, '--metrics', str(run_dir / f'anchor_{role}.json')],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=ros_environment(domain),
            preexec_fn=_die_with_parent)
    finally:
        log.close()


def stop_process(process: subprocess.Popen, grace: float = 5.0) -> int | None:
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace / 2), (signal.SIGKILL, grace)):
        if process.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=wait)
    return process.poll()


# ---------------------------------------------------------------------------------------------------
# One run of the stack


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
              anchor: bool = True, seed: int = SEED, sample_rss: bool = False,
              sample_period: float = SAMPLE_PERIOD_S) -> dict:
    """Run the stack once, then the anchor pair at the same rate; everything measured, as a dict."""
    from tdrive_sim.orchestrate import Stack, reserved_domain_id, wait_for

    run_dir = work / label
    (run_dir / 'logs').mkdir(parents=True, exist_ok=True)
    bag_path, metrics_path = run_dir / 'bag', run_dir / 'plant_metrics.json'
    rtf = 0.0 if lockstep else 1.0
    overrides = [f'rate={rate!r}', f'duration={duration!r}', f'real_time_factor={rtf!r}', f'sensors.seed={seed}']
    if lockstep:
        overrides.append('lockstep=true')
    scene, params_file = write_params_file(run_dir, overrides, bag_path, metrics_path)
    wall_limit = duration * 3 + 90 if not lockstep else duration * 50 + 90
    result: dict = {'label': label, 'rate_hz': rate, 'duration_s': duration, 'lockstep': lockstep,
                    'real_time_factor': rtf, 'seed': seed, 'load_start': loadavg()}
    sampler = ProcSampler(sample_period)
    anchors: dict[str, subprocess.Popen] = {}
    started = time.monotonic()
    with contextlib.ExitStack() as exits:
        domain = exits.enter_context(reserved_domain_id())
        stack = exits.enter_context(Stack(domain, run_dir / 'logs'))
        try:
            for name in START_ORDER:
                child = stack.start(name, ['--params-file', str(params_file)])
                sampler.add(name, child.process.pid)
            sampler.start()
            plant = stack.children['plant']
            wait_for(lambda: plant.returncode is not None or bool(stack.failed()), wall_limit, poll=0.05)
            plant_done = time.monotonic()
            time.sleep(max(SETTLE_S - (time.monotonic() - plant_done), 0.0))
        finally:
            result['exit_codes'] = stack.stop_all()
    if anchor:  # right after the stack, alone on the machine as the stack was
        mode = 'lockstep' if lockstep else 'realtime'
        with reserved_domain_id() as anchor_domain:
            try:
                for role in ('echo', 'ping'):
                    process = anchors[f'anchor_{role}'] = start_anchor(role, anchor_domain, rate, duration, mode,
                                                                       run_dir)
                    sampler.add(f'anchor_{role}', process.pid)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    anchors['anchor_ping'].wait(timeout=duration * (50 if lockstep else 2) + 60)
            finally:
                for process in anchors.values():
                    stop_process(process)
                result['exit_codes'].update({name: p.poll() for name, p in anchors.items()})
    sampler.stop()
    result['wall_total_s'] = time.monotonic() - started
    result['load_end'] = loadavg()
    result.update(_measure(run_dir, bag_path, metrics_path, sampler, rate, lockstep))
    result['run_dir'] = str(run_dir)
    if sample_rss:
        result['samples'] = {name: list(s) for name, s in sampler.samples.items()}
    return result


def _measure(run_dir: Path, bag_path: Path, metrics_path: Path, sampler: ProcSampler, rate: float,
             lockstep: bool) -> dict:
    from tdrive_sim.bag import read_bag

    out: dict = {}
    try:
        loop = json.loads(metrics_path.read_text())
    except (OSError, ValueError) as error:
        out['error'] = f'no plant metrics ({metrics_path}): {error}'
        return out
    out['plant_metrics'] = loop
    wall = float(loop['wall_time_s'])
    t1 = sampler.last_alive('plant')
    t0 = t1 - wall if t1 is not None else None
    out['window'] = {'wall_s': wall}
    published = int(loop['samples_published'])
    answered = int(loop['samples_answered'])

    # CPU and memory, over the plant's stepping window
    cpu, rss = {}, {}
    for name in NODES:
        samples = sampler.samples.get(name, [])
        cpu[name] = cpu_percent(samples, t0, t1) if t0 is not None else math.nan
        rss[name] = rss_mb(samples, t0, t1) if t0 is not None else math.nan
    out['cpu_percent'], out['rss_mb'] = cpu, rss
    out['cpu_us_per_sample'] = {name: (value * 1e4 / (published / wall) if wall > 0 and published else math.nan)
                                for name, value in cpu.items()}

    # the anchor
    ping, echo = (_read_json(run_dir / f'anchor_{role}.json') for role in ('ping', 'echo'))
    if ping is not None:
        a1 = sampler.last_alive('anchor_ping')
        a_wall = float(ping.get('wall_time_s') or 0.0)
        a0 = a1 - a_wall if a1 is not None else None
        anchor = {'ping': ping, 'echo': echo}
        if a0 is not None and a_wall > 0:
            anchor['cpu_percent'] = {role: cpu_percent(sampler.samples.get(f'anchor_{role}', []), a0, a1)
                                     for role in ('ping', 'echo')}
        out['anchor'] = anchor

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
    commands = _int(ctl_out.values, 'commands') if ctl_out else None
    published_by = {'plant': published,
                    'stage_detector': classified if classified is not None else counts.get(REGIME_TOPIC),
                    'preload_controller': commands if commands is not None else counts.get(THRUST_TOPIC)}
    out['published'] = published_by
    out['published_source'] = {'plant': 'metrics', 'stage_detector': 'diagnostics' if classified is not None else 'bag',
                               'preload_controller': 'diagnostics' if commands is not None else 'bag'}
    out['rates_hz'] = {name: (n / wall if n is not None and wall > 0 else math.nan)
                       for name, n in published_by.items()}
    out['recorded_rates_hz'] = {topic: counts.get(topic, 0) / wall if wall > 0 else math.nan
                                for topic in (SENSORS_TOPIC, REGIME_TOPIC, THRUST_TOPIC)}
    first_sample = float(bag.sensors.stamp.min()) if bag.sensors is not None and len(bag.sensors) else None
    first = {SENSORS_TOPIC: first_sample,
             REGIME_TOPIC: float(bag.regime.stamp.min()) if bag.regime is not None and len(bag.regime) else None,
             THRUST_TOPIC: float(bag.thrust.stamp.min()) if bag.thrust is not None and len(bag.thrust) else None}
    expected = {**published_by, 'plant /clock': int(loop['clocks_published'])}
    recorder_lost = {topic: max((expected[node] or 0) - counts.get(topic, 0), 0) for topic, node in RECORDED.items()}
    transport = {
        'samples_not_received_by_detector': max(published - det_received, 0) if det_received is not None else None,
        'samples_not_received_by_controller': max(published - ctl_received, 0) if ctl_received is not None else None,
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


# ---------------------------------------------------------------------------------------------------
# Profile, in this process


def profile(samples: int, work: Path) -> dict:
    """Per-sample time of each node's callbacks (in loop order, no DDS traffic), their cProfile
    top entries, the pure code's per-sample time, and the per-message (de)serialization cost."""
    import cProfile
    import pstats

    out: dict = {'samples': samples}
    with contextlib.suppress(Exception):
        out['pure'] = profile_pure(samples)
    try:
        out['serialization_us'] = profile_serialization()
    except Exception as error:  # noqa: BLE001
        out['serialization_error'] = f'{type(error).__name__}: {error}'
    try:
        import rclpy

        from tdrive_control.nodes.preload_controller import PreloadControllerNode
        from tdrive_control.nodes.stage_detector import StageDetectorNode
        from tdrive_sim.nodes.plant import PlantNode
        from tdrive_sim.orchestrate import reserved_domain_id
    except Exception as error:  # noqa: BLE001
        out['callbacks_error'] = f'cannot import the nodes: {type(error).__name__}: {error}'
        return out
    run_dir = work / 'profile'
    run_dir.mkdir(parents=True, exist_ok=True)
    _, params_file = write_params_file(run_dir, ['rate=1000.0', f'duration={samples / 1000.0 + 1.0!r}',
                                                 'real_time_factor=1.0', f'sensors.seed={SEED}'],
                                       run_dir / 'bag', run_dir / 'metrics.json')
    import yaml
    document = yaml.safe_load(params_file.read_text())
    document['plant']['ros__parameters'].update({'wait_for_subscribers': 0, 'exit_when_done': False,
                                                 'metrics_file': ''})
    params_file.write_text(yaml.safe_dump(document, sort_keys=False))
    with reserved_domain_id() as domain:
        context = rclpy.Context()
        rclpy.init(args=['profile', '--ros-args', '--params-file', str(params_file), '--log-level', 'warn'],
                   context=context,
                   domain_id=domain)
        nodes = []
        try:
            plant = PlantNode(context=context)
            detector = StageDetectorNode(context=context)
            controller = PreloadControllerNode(context=context)
            nodes = [plant, detector, controller]
            parts = {name: [] for name in ('plant', 'stage_detector', 'preload_controller', 'plant_on_thrust')}
            profilers = {name: cProfile.Profile() for name in ('plant', 'stage_detector', 'preload_controller')}
            pc = time.perf_counter_ns

            def one(profiled: bool) -> bool:
                prof = profilers if profiled else None
                a = pc()
                if prof:
                    prof['plant'].enable()
                ok = plant._step_once()
                if prof:
                    prof['plant'].disable()
                b = pc()
                if not ok:
                    return False
                if prof:
                    prof['stage_detector'].enable()
                detector._on_sensors(plant.messages.joint)
                if prof:
                    prof['stage_detector'].disable()
                c = pc()
                if prof:
                    prof['preload_controller'].enable()
                controller._on_regime(detector._regime_msg)
                controller._on_sensors(plant.messages.joint)
                if prof:
                    prof['preload_controller'].disable()
                d = pc()
                if prof:
                    prof['plant'].enable()
                plant._on_thrust(controller._thrust_msg)
                if prof:
                    prof['plant'].disable()
                e = pc()
                if not profiled:
                    parts['plant'].append(b - a + e - d)
                    parts['stage_detector'].append(c - b)
                    parts['preload_controller'].append(d - c)
                    parts['plant_on_thrust'].append(e - d)
                return True

            timed = 0
            for _ in range(samples):
                if not one(False):
                    break
                timed += 1
            for _ in range(min(samples, 1000)):
                if not one(True):
                    break
            held = getattr(controller, 'held', None)
            # /clock: every node on sim time handles each of the plant's /clock messages (rclpy's TimeSource)
            from rosgraph_msgs.msg import Clock as ClockMsg
            clock_times = []
            source = getattr(controller, '_time_source', None)
            if source is not None:
                msg = ClockMsg()
                for k in range(min(samples, 2000)):
                    msg.clock.sec, msg.clock.nanosec = 0, k * 1000
                    a = pc()
                    source.clock_callback(msg)
                    clock_times.append(pc() - a)
            out['callbacks'] = {
                'timed_samples': timed,
                'us_per_sample': {name: _stats_us(values) for name, values in parts.items()},
                'clock_callback_us': _stats_us(clock_times),
                'controller_held': held,
                'note': 'plant = step + publish sensors/truth/clock + _on_thrust; detector = _on_sensors '
                        '(update + publish regime); controller = _on_regime + _on_sensors (update + publish '
                        'thrust); messages passed as objects: no deserialization (see serialization_us)',
            }
            top = {}
            for name, prof in profilers.items():
                stats = pstats.Stats(prof)
                total = stats.total_tt or 1e-12
                rows = sorted(((key, value) for key, value in stats.stats.items()), key=lambda kv: -kv[1][2])[:8]
                top[name] = [{'function': f'{Path(k[0]).name}:{k[1]}({k[2]})', 'calls': v[1],
                              'tottime_share': round(v[2] / total, 3)} for k, v in rows]
            out['cprofile_top_tottime'] = top
        except Exception as error:  # noqa: BLE001 - the nodes' internals changed: say so, keep the rest
            out['callbacks_error'] = f'{type(error).__name__}: {error}'
        finally:
            for node in nodes:
                with contextlib.suppress(Exception):
                    node.destroy_node()
            rclpy.try_shutdown(context=context)
            with contextlib.suppress(Exception):
                context.destroy()
    return out


def _stats_us(values_ns: list[int]) -> dict:
    if not values_ns:
        return {'median': math.nan, 'mean': math.nan, 'p99': math.nan}
    ordered = sorted(values_ns)
    n = len(ordered)
    return {'median': ordered[n // 2] * 1e-3, 'mean': sum(ordered) / n * 1e-3,
            'p99': ordered[min(int(0.99 * n), n - 1)] * 1e-3}


def profile_pure(samples: int) -> dict:
    """The pure per-sample work of the closed loop, as `tdrive sim` runs it."""
    from tdrive_control.controller import ControlInput, PreloadController
    from tdrive_control.detector import Reading, StageDetector
    from tdrive_sim.offline import controller_params, detector_params, simulator_for
    from tdrive_sim.scene import load_scene

    scene = load_scene(SCENE, [f'duration={samples / 1000.0 + 1.0!r}'])
    sim = simulator_for(scene)
    detector, controller = StageDetector(detector_params(scene)), PreloadController(controller_params(scene))
    parts: dict[str, list[int]] = {'PlantSimulator.step': [], 'sensors+truth': [], 'StageDetector.update': [],
                                   'PreloadController.update': []}
    pc = time.perf_counter_ns
    command = 0.0
    for _ in range(samples):
        a = pc()
        sim.step(command)
        b = pc()
        sim.truth()
        s = sim.sensors()
        c = pc()
        detection = detector.update(Reading(s.stamp, s.axial_velocity, s.wheel_velocity, s.arm_angle, s.embedment,
                                            s.preload))
        d = pc()
        command = controller.update(ControlInput(s.stamp, detection.regime, s.axial_position, s.axial_velocity,
                                                 s.arm_angle, s.embedment, s.preload)).thrust
        e = pc()
        for name, dt in zip(parts, (b - a, c - b, d - c, e - d)):
            parts[name].append(dt)
    return {name: _stats_us(values) for name, values in parts.items()}


def profile_serialization(repeats: int = 2000) -> dict:
    """µs per message to serialize (publish) and deserialize (take) each message of one sample."""
    from rclpy.serialization import deserialize_message, serialize_message

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import JointState

    joint = JointState(name=list(JOINT_NAMES), position=[0.1] * 5, velocity=[0.2] * 5, effort=[0.3] * 5)
    truth = DiagnosticArray(status=[DiagnosticStatus(name=TRUTH_STATUS, message='steady_rolling', values=[
        KeyValue(key=k, value=repr(0.123456789012345)) for k in TRUTH_KEYS])])
    regime = DiagnosticArray(status=[DiagnosticStatus(name=REGIME_STATUS, message='steady_rolling', values=[
        KeyValue(key=k, value=repr(0.123456789012345)) for k in
        ('stage', 'confidence', 'preload', 'rolling_speed', 'creep_used', 'embedment', 'flat_depth', 'residual',
         'ratio')])])
    messages = {'sensors (JointState)': joint, 'truth (DiagnosticArray)': truth, 'clock (Clock)': ClockMsg(),
                'regime (DiagnosticArray)': regime, 'thrust_cmd (WrenchStamped)': WrenchStamped()}
    out = {}
    for label, msg in messages.items():
        kind = type(msg)
        data = serialize_message(msg)
        started = time.perf_counter()
        for _ in range(repeats):
            serialize_message(msg)
        ser = (time.perf_counter() - started) / repeats * 1e6
        started = time.perf_counter()
        for _ in range(repeats):
            deserialize_message(data, kind)
        de = (time.perf_counter() - started) / repeats * 1e6
        out[label] = {'serialize': ser, 'deserialize': de, 'bytes': len(data)}
    return out


# ---------------------------------------------------------------------------------------------------
# Targets, report


def judge(runs: list[dict], lockstep: dict | None) -> dict:
    """PASS/FAIL of each target, with the figure it rests on."""
    targets: dict = {}
    at_1k = next((r for r in runs if r.get('rate_hz') == TARGET_RATE_HZ and 'rates_hz' in r), None)
    if at_1k is None:
        failed = next((r for r in runs if r.get('rate_hz') == TARGET_RATE_HZ), None)
        why = ('no 1 kHz run' if failed is None
               else f"the 1 kHz run failed: {failed.get('error') or failed.get('bag_error')}")
        for name in ('rate_held_1khz', 'zero_dropped_1khz', 'p99_latency_1khz'):
            targets[name] = {'pass': False, 'measured': why}
    else:
        rates = at_1k['rates_hz']
        low = {name: hz for name, hz in rates.items() if not hz >= TARGET_RATE_HZ * (1 - RATE_TOLERANCE)}
        targets['rate_held_1khz'] = {'pass': not low, 'measured': rates, 'below': sorted(low)}
        dropped = at_1k['dropped']
        targets['zero_dropped_1khz'] = {'pass': dropped['total'] == 0 and dropped['samples_unanswered'] == 0
                                        and not dropped['unknown'],
                                        'measured': {'total': dropped['total'],
                                                     'samples_unanswered': dropped['samples_unanswered']}}
        p99 = at_1k['plant_metrics']['latency_ms']['p99']
        targets['p99_latency_1khz'] = {'pass': bool(p99 <= TARGET_P99_MS), 'measured': p99}
    if lockstep and lockstep.get('runs'):
        speed = lockstep['runs'][0].get('speed')
        targets['lockstep_speed_1khz'] = {'pass': bool(speed is not None and speed >= TARGET_LOCKSTEP_SPEED),
                                          'measured': speed}
        targets['lockstep_deterministic'] = {'pass': bool(lockstep['determinism'].get('identical')),
                                             'measured': lockstep['determinism']}
    return targets


def _f(value, fmt: str = '.1f', none: str = '-') -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return none
    return format(value, fmt)


def _ratio(a, b) -> float | None:
    if a is None or b is None or not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        return None
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return None
    return a / b


def add_ratios(run: dict) -> None:
    anchor = run.get('anchor')
    if not anchor or 'plant_metrics' not in run:
        return
    ping = anchor.get('ping') or {}
    lat = run['plant_metrics']['latency_ms']
    rtt = ping.get('rtt_ms', {})
    cpu = run.get('cpu_percent', {})
    acpu = anchor.get('cpu_percent', {})
    answered_stack = run['plant_metrics']['samples_answered'] / max(run['plant_metrics']['samples_published'], 1)
    answered_anchor = ping.get('answered', 0) / max(ping.get('published', 0), 1)
    run['vs_anchor'] = {
        'latency_p50': _ratio(lat['p50'], rtt.get('p50')),
        'latency_p99': _ratio(lat['p99'], rtt.get('p99')),
        'answered_fraction': _ratio(answered_stack, answered_anchor),
        'sample_rate': _ratio(run['plant_metrics']['sample_rate_hz'], ping.get('sample_rate_hz')),
        'cpu_plant_over_ping': _ratio(cpu.get('plant'), acpu.get('ping')),
        'cpu_controller_over_echo': _ratio(cpu.get('preload_controller'), acpu.get('echo')),
        'cpu_stack_over_pair': _ratio(sum(v for v in cpu.values() if math.isfinite(v)),
                                      sum(v for v in acpu.values() if v is not None and math.isfinite(v)) or None),
    }


def markdown(summary: dict) -> str:
    m = summary['machine']
    lines = [
        '# The ROS loop: rate held, end-to-end latency, drops, CPU per node',
        '',
        f"Made by `{summary['command']}` on {m['date']}, {m['cpu']}, {m['cores']} cores "
        f"({m['cores_usable']} usable), {m['platform']}, {m['python']}. Load average (1, 5, 15 min) at the "
        f"start: {', '.join(map(str, summary['load_start']))}; at the end: {', '.join(map(str, summary['load_end']))}. "
        'The machine is shared: compare the ratios to the anchor pair, which ran right after each stack run.',
        '',
        f"Each run: the whole stack as processes (plant, stage_detector, preload_controller, recorder), as "
        f"`tdrive run` starts it, scene `{SCENE}` with `rate` overridden, {summary['duration_s']:g} s of sim time at "
        'real_time_factor 1, the recorder on; right after it the anchor, a bare rclpy JointState -> WrenchStamped '
        'ping-pong in two processes at the same rate, same QoS and executor (see `tdrive_sim/bench/loop.py`). '
        'Latency: sample published -> its command received, on the plant\'s steady clock; the anchor\'s round '
        'trip is the same measure with no work between.',
        '',
        '## Targets',
        '',
        '| target | measured | |',
        '|---|---|---|',
    ]
    t = summary['targets']

    def verdict(name):
        return 'PASS' if t[name]['pass'] else 'FAIL'

    if 'rate_held_1khz' in t:
        rates = t['rate_held_1khz']['measured']
        text = ', '.join(f'{k} {_f(v, ".0f")}' for k, v in rates.items()) if isinstance(rates, dict) else rates
        lines.append(f'| 1 kHz held by every node, recorder on (>= {100 * (1 - RATE_TOLERANCE):g} %) | {text} /s '
                     f'| {verdict("rate_held_1khz")} |')
        d = t['zero_dropped_1khz']['measured']
        text = (f"{d['total']} dropped, {d['samples_unanswered']} samples unanswered" if isinstance(d, dict) else d)
        lines.append(f'| zero messages dropped at 1 kHz | {text} | {verdict("zero_dropped_1khz")} |')
        p99 = t['p99_latency_1khz']['measured']
        p99_text = _f(p99, '.2f') if not isinstance(p99, str) else p99
        lines.append(f'| end-to-end p99 <= {TARGET_P99_MS:g} ms at 1 kHz | {p99_text} ms '
                     f'| {verdict("p99_latency_1khz")} |')
    if 'lockstep_speed_1khz' in t:
        lines.append(f"| lockstep >= {TARGET_LOCKSTEP_SPEED:g}x real time at 1 kHz | "
                     f"{_f(t['lockstep_speed_1khz']['measured'], '.2f')}x | {verdict('lockstep_speed_1khz')} |")
        det = t['lockstep_deterministic']['measured']
        lines.append(f"| two lockstep runs, same seed: identical thrust sequences | "
                     f"{'identical' if det.get('identical') else _determinism_text(det)} | "
                     f"{verdict('lockstep_deterministic')} |")
    lines += ['', '## Rate held and latency', '',
              '| rate Hz | plant samples/s | detector msg/s | controller msg/s | e2e p50 / p99 / max ms | '
              'anchor round trip p50 / p99 ms | anchor hop p50 / p99 ms | anchor samples/s | stack / anchor: latency '
              'p50, p99; sample rate; answered | plant lag events | load start -> end |',
              '|---|---|---|---|---|---|---|---|---|---|---|']
    for r in summary['runs']:
        if 'rates_hz' not in r:
            lines.append(f"| {r['rate_hz']:g} | {r.get('error') or r.get('bag_error')} |  |  |  |  |  |  |  |  |  |")
            continue
        lat = r['plant_metrics']['latency_ms']
        a = r.get('anchor') or {}
        rtt = (a.get('ping') or {}).get('rtt_ms', {})
        hop = (a.get('echo') or {}).get('hop_ms', {})
        v = r.get('vs_anchor', {})
        lines.append(
            f"| {r['rate_hz']:g} | {_f(r['rates_hz']['plant'])} | {_f(r['rates_hz']['stage_detector'])} | "
            f"{_f(r['rates_hz']['preload_controller'])} | {_f(lat['p50'], '.2f')} / {_f(lat['p99'], '.2f')} / "
            f"{_f(lat['max'], '.1f')} | {_f(rtt.get('p50'), '.3f')} / {_f(rtt.get('p99'), '.3f')} | "
            f"{_f(hop.get('p50'), '.3f')} / {_f(hop.get('p99'), '.3f')} | "
            f"{_f((a.get('ping') or {}).get('sample_rate_hz'))} | {_f(v.get('latency_p50'), '.1f')}x, "
            f"{_f(v.get('latency_p99'), '.1f')}x; {_f(v.get('sample_rate'), '.2f')}; "
            f"{_f(v.get('answered_fraction'), '.2f')} | "
            f"{r['plant_metrics'].get('lag_events')} | {r['load_start'][0]} -> {r['load_end'][0]} |")
    lines += ['', '## Messages dropped', '',
              'Published (the publisher\'s own count: plant metrics, detector/controller /diagnostics) against '
              'recorded (the bag); in transport, what the next node never received; late start = first recorded '
              'stamp minus the first sample\'s (a publisher the recorder matched late); "last lost" = the plant\'s '
              'final sample is not in the bag (the plant exits right after publishing it). Regime pairing: how '
              'the controller found the regime of each sample (its own stamp / the latest before / none yet). '
              'Anchor: pings unanswered.',
              '',
              '| run | sensors / truth / clock lost in bag | regime lost in bag | thrust lost in bag | '
              'regime / thrust late start s | last lost | samples not received: detector / controller | '
              'commands not received: plant | samples unanswered | total | regime pairing matched / latest / none '
              '| anchor unanswered |',
              '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in summary['runs'] + (summary.get('lockstep') or {}).get('runs', []):
        if 'dropped' not in r:
            continue
        d = r['dropped']
        rec, tr, late = d['recorder'], d['transport'], d['recorder_late_start_s']
        ping = (r.get('anchor') or {}).get('ping')
        pair = r.get('controller_regime_pairing') or {}
        label = r['label'] if r.get('lockstep') else f"{r['rate_hz']:g} Hz"
        lines.append(
            f"| {label} | {rec[SENSORS_TOPIC]} / {rec[TRUTH_TOPIC]} / {rec[CLOCK_TOPIC]} | "
            f"{rec[REGIME_TOPIC]} | {rec[THRUST_TOPIC]} | {_f(late[REGIME_TOPIC], '.3f')} / "
            f"{_f(late[THRUST_TOPIC], '.3f')} | {'yes' if d.get('last_sample_missing_in_bag') else 'no'} | "
            f"{_f(tr['samples_not_received_by_detector'], 'd')} / "
            f"{_f(tr['samples_not_received_by_controller'], 'd')} | {_f(tr['commands_not_received_by_plant'], 'd')} | "
            f"{d['samples_unanswered']} of {r['plant_metrics']['samples_published']} | {d['total']} | "
            f"{_f(pair.get('regime_matched'), 'd')} / {_f(pair.get('regime_latest'), 'd')} / "
            f"{_f(pair.get('regime_none'), 'd')} | "
            + (f"{ping.get('published', 0) - ping.get('answered', 0)} of {ping.get('published', 0)} |" if ping
               else '- |'))
    lines += ['', '## CPU per node (% of one core over the stepping window; CPU µs per sample)', '',
              '| rate Hz | plant | stage_detector | preload_controller | recorder | anchor ping / echo | '
              'stack / anchor pair | RSS MB plant / det / ctl / rec |',
              '|---|---|---|---|---|---|---|---|']
    for r in summary['runs']:
        if 'cpu_percent' not in r:
            continue
        c, u, rss = r['cpu_percent'], r['cpu_us_per_sample'], r['rss_mb']
        a = (r.get('anchor') or {}).get('cpu_percent', {})
        lines.append(
            f"| {r['rate_hz']:g} | " + ' | '.join(f"{_f(c[n], '.0f')} % ({_f(u[n], '.0f')} µs)" for n in NODES)
            + f" | {_f(a.get('ping'), '.0f')} % / {_f(a.get('echo'), '.0f')} % | "
            f"{_f(r.get('vs_anchor', {}).get('cpu_stack_over_pair'), '.1f')}x | "
            + ' / '.join(_f(rss[n], '.0f') for n in NODES) + ' |')
    ls = summary.get('lockstep')
    if ls:
        lines += ['', '## Lockstep (lockstep true, real_time_factor 0, controller regime_wait 0.1 s) at 1 kHz', '',
                  '| run | sim s | wall s | sim / wall | lockstep timeouts | anchor ping-pong exchanges/s | '
                  'stack / anchor speed | CPU % plant / det / ctl / rec | load start -> end |',
                  '|---|---|---|---|---|---|---|---|---|']
        for r in ls['runs']:
            if 'plant_metrics' not in r:
                lines.append(f"| {r['label']} | {r.get('error')} |  |  |  |  |  |  |  |")
                continue
            pm = r['plant_metrics']
            ping = (r.get('anchor') or {}).get('ping') or {}
            c = r['cpu_percent']
            lines.append(
                f"| {r['label']} | {pm['sim_time_s']:.2f} | {pm['wall_time_s']:.2f} | {_f(r.get('speed'), '.2f')}x | "
                f"{pm['lockstep_timeouts']} | {_f(ping.get('sample_rate_hz'), '.0f')} | "
                f"{_f(r.get('speed_vs_anchor'), '.2f')} | " + ' / '.join(_f(c[n], '.0f') for n in NODES)
                + f" | {r['load_start'][0]} -> {r['load_end'][0]} |")
        det = ls['determinism']
        lines += ['', f"Determinism (two runs, seed {SEED}): thrust sequences "
                  f"{'identical' if det.get('identical') else 'NOT identical: ' + _determinism_text(det)}; "
                  f"sensor streams {'identical' if ls.get('sensors_identical') else 'differ'}."]
    prof = summary.get('profile')
    if prof:
        lines += ['', '## Profile: per-sample work of each node (in-process, no DDS)', '']
        if 'callbacks' in prof:
            cb = prof['callbacks']['us_per_sample']
            lines += [f"{prof['callbacks']['timed_samples']} samples at 1 kHz of the prototype scene, each node's "
                      'callbacks called in loop order in this process (plant step + publish of sensors, truth, '
                      'clock, then `_on_thrust`; detector `_on_sensors`; controller `_on_regime` + `_on_sensors`); '
                      'messages passed as objects, so deserialization is not in these (see below).', '',
                      '| node | median µs | mean µs | p99 µs |', '|---|---|---|---|']
            for name in ('plant', 'stage_detector', 'preload_controller', 'plant_on_thrust'):
                s = cb[name]
                lines.append(f"| {name} | {_f(s['median'], '.0f')} | {_f(s['mean'], '.0f')} | {_f(s['p99'], '.0f')} |")
            clock = prof['callbacks'].get('clock_callback_us') or {}
            lines += ['', f"rclpy's /clock callback (`TimeSource.clock_callback`, run by every node on sim time for "
                      f"each of the plant's 1 kHz /clock messages): median {_f(clock.get('median'), '.0f')} µs, "
                      f"mean {_f(clock.get('mean'), '.0f')} µs."]
        elif 'callbacks_error' in prof:
            lines.append(f"Callbacks not profiled: {prof['callbacks_error']}")
        if 'pure' in prof:
            lines += ['', 'The pure code per sample (as `tdrive sim` runs it):', '',
                      '| call | median µs | mean µs | p99 µs |', '|---|---|---|---|']
            for name, s in prof['pure'].items():
                lines.append(f"| `{name}` | {_f(s['median'], '.0f')} | {_f(s['mean'], '.0f')} "
                             f"| {_f(s['p99'], '.0f')} |")
        if 'serialization_us' in prof:
            lines += ['', 'Message (de)serialization, µs per message (`rclpy.serialization`):', '',
                      '| message | bytes | serialize | deserialize |', '|---|---|---|---|']
            for name, s in prof['serialization_us'].items():
                lines.append(f"| {name} | {s['bytes']} | {s['serialize']:.1f} | {s['deserialize']:.1f} |")
        if 'cprofile_top_tottime' in prof:
            lines += ['', 'cProfile, top own-time entries per node (share of that node\'s profiled time):', '']
            for name, rows in prof['cprofile_top_tottime'].items():
                lines.append(f"- {name}: " + '; '.join(f"`{row['function']}` {100 * row['tottime_share']:.0f} %"
                                                       for row in rows[:6]))
    b = summary.get('budget')
    if b:
        lines += ['', f"Where each node's CPU per sample goes at {b['rate_hz']:g} Hz: measured in the stack against "
                  'what the in-process figures above account for (median callbacks + deserializing its inputs + '
                  'handling /clock); the rest is DDS (a send to every matched reader, reliable acknowledgements), the '
                  'executor and the timers. The recorder takes raw CDR (no deserialization) of five topics per '
                  'sample and writes them.', '',
                  '| node | measured µs/sample | callbacks | deserialize inputs | /clock in | rest |',
                  '|---|---|---|---|---|---|']
        for name, e in b['nodes'].items():
            lines.append(f"| {name} | {_f(e.get('measured'), '.0f')} | {_f(e.get('callbacks'), '.0f')} | "
                         f"{_f(e.get('deserialize inputs'), '.0f')} | {_f(e.get('/clock in'), '.0f')} | "
                         f"{_f(e.get('rest'), '.0f')} |")
    if summary.get('findings'):
        lines += ['', '## Findings', ''] + [f'- {text}' for text in summary['findings']]
    lines += ['', *machine_section(m)]
    return '\n'.join(lines) + '\n'


def _determinism_text(det: dict) -> str:
    if 'reason' in det:
        return det['reason']
    text = (f"{det.get('commands')} commands, {det.get('common_stamps')} common stamps, "
            f"{det.get('differing_values')} values differ (max {_f(det.get('max_abs_difference_N'), '.3g')} N)")
    if 'first_difference_s' in det:
        text += f", first at {det['first_difference_s']:.3f} s"
    if det.get('only_in_first') or det.get('only_in_second'):
        text += f", stamps only in one: {det.get('only_in_first')} / {det.get('only_in_second')}"
    return text


def budget(summary: dict) -> dict | None:
    """Per node at the highest rate: measured CPU µs per sample in the stack against what the in-process
    profile accounts for (its callbacks, the deserialization of its inputs, /clock); the rest is DDS
    (sending to every matched reader, acknowledgements), the executor and timers."""
    prof = summary.get('profile') or {}
    runs = [r for r in summary['runs'] if 'cpu_us_per_sample' in r]
    if not runs or 'callbacks' not in prof or 'serialization_us' not in prof:
        return None
    run = max(runs, key=lambda r: r['rate_hz'])
    cb = prof['callbacks']['us_per_sample']
    ser = prof['serialization_us']
    clock = (prof['callbacks'].get('clock_callback_us') or {}).get('median') or 0.0
    de = {name: entry['deserialize'] for name, entry in ser.items()}
    clock_in = clock + de['clock (Clock)']
    parts = {
        'plant': {'callbacks': cb['plant']['median'], 'deserialize inputs': de['thrust_cmd (WrenchStamped)'],
                  '/clock in': 0.0},
        'stage_detector': {'callbacks': cb['stage_detector']['median'],
                           'deserialize inputs': de['sensors (JointState)'], '/clock in': clock_in},
        'preload_controller': {'callbacks': cb['preload_controller']['median'],
                               'deserialize inputs': de['sensors (JointState)'] + de['regime (DiagnosticArray)'],
                               '/clock in': clock_in},
    }
    out = {'rate_hz': run['rate_hz'], 'nodes': {}}
    for name in NODES:
        measured = run['cpu_us_per_sample'].get(name)
        entry = dict(parts.get(name, {}))
        accounted = sum(entry.values()) if entry else None
        entry.update({'measured': measured, 'accounted': accounted,
                      'rest': (measured - accounted) if measured is not None and accounted is not None else None})
        out['nodes'][name] = entry
    return out


def findings(summary: dict) -> list[str]:
    """Plain-language reading of the figures (what dominates, what failed and why)."""
    from tdrive_control.nodes.qos import STREAM_DEPTH

    out = []
    cores = summary['machine'].get('cores_usable') or 1
    for r in summary['runs']:
        if 'cpu_us_per_sample' not in r:
            continue
        u = r['cpu_us_per_sample']
        budget = sum(v for v in u.values() if v is not None and math.isfinite(v))
        heavy = max((n for n in NODES if u[n] is not None and math.isfinite(u[n])), key=lambda n: u[n], default=None)
        if heavy:
            out.append(f"{r['rate_hz']:g} Hz: the stack spent {budget:.0f} CPU µs per sample, i.e. "
                       f"{budget * r['rate_hz'] / 1e4:.0f} % of one core at this rate ({cores} usable cores, load "
                       f"{r['load_start'][0]} at the start); the most in {heavy} ({u[heavy]:.0f} µs per sample).")
        rtt = ((r.get('anchor') or {}).get('ping') or {}).get('rtt_ms', {})
        if rtt.get('p99') is not None and rtt['p99'] > TARGET_P99_MS:
            out.append(f"{r['rate_hz']:g} Hz: even the bare anchor pair had a round trip p99 of {rtt['p99']:.2f} ms "
                       f"(> {TARGET_P99_MS:g} ms) right after the stack, alone but for whatever else ran on the "
                       'machine: rclpy on this machine at this moment cannot meet the latency target.')
    for r in summary['runs'] + (summary.get('lockstep') or {}).get('runs', []):
        d = r.get('dropped') or {}
        label = r['label'] if r.get('lockstep') else f"{r['rate_hz']:g} Hz"
        for topic, late in (d.get('recorder_late_start_s') or {}).items():
            if late is not None and late > 0.01:
                out.append(f"{label}: the bag's first {topic} message is {late:.3f} s (sim) after the first sample: "
                           'its publisher and the recorder matched late (the plant waits only for its own peers), '
                           'so the bag misses the start.')
        if d.get('last_sample_missing_in_bag'):
            out.append(f"{label}: the plant's final sample is not in the bag: the plant exits (exit_when_done) right "
                       'after publishing it, before the reliable writer has delivered it, and never waits for its '
                       'answer (1 sample unanswered by construction).')
        pair = r.get('controller_regime_pairing') or {}
        if (pair.get('regime_none') or 0) > 1:
            out.append(f"{label}: the controller answered {pair['regime_none']} samples before the first regime "
                       'reached it (the detector matched it late, or started late), with its default regime; '
                       f"{pair.get('regime_latest')} with the latest earlier regime, {pair.get('regime_matched')} "
                       'with the regime of their own stamp.')
        lost = (d.get('transport') or {}).get('samples_not_received_by_detector') or 0
        if r.get('lockstep') and lost > 1:
            out.append(f"{label}: the detector never received {lost} samples (keep-last {STREAM_DEPTH}: it fell more "
                       f'than {STREAM_DEPTH} samples behind the plant, which waits for the thrust command only).')
    ls = summary.get('lockstep')
    if ls and not ls['determinism'].get('identical'):
        causes = []
        pairs = [r.get('controller_regime_pairing') or {} for r in ls['runs']]
        if any((p.get('regime_latest') or 0) + (p.get('regime_none') or 0) > 1 for p in pairs):
            causes.append('the controller answered samples with a regime other than their own (pairing matched / '
                          'latest / none per run: ' + '; '.join(
                              f"{p.get('regime_matched')} / {p.get('regime_latest')} / {p.get('regime_none')}"
                              for p in pairs) + ')')
        timeouts = [(r.get('plant_metrics') or {}).get('lockstep_timeouts') for r in ls['runs']]
        if any(t for t in timeouts):
            causes.append(f'the plant stepped on without the answer (lockstep timeouts per run: {timeouts})')
        late = [((r.get('dropped') or {}).get('recorder_late_start_s') or {}).get(THRUST_TOPIC)
                for r in ls['runs']]
        if any(x for x in late if x):
            causes.append(f'the bag misses the first thrust commands of a run (late start s: {late})')
        out.append('The two lockstep runs are not identical: ' + ('; '.join(causes) or 'cause not identified') + '.')
    return out


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench loop']
    if args.rates is not None:
        parts.append('--rates ' + ' '.join(f'{r:g}' for r in args.rates))
    if args.duration is not None:
        parts.append(f'--duration {args.duration:g}')
    if args.lockstep_duration is not None:
        parts.append(f'--lockstep-duration {args.lockstep_duration:g}')
    if args.profile_samples is not None:
        parts.append(f'--profile-samples {args.profile_samples}')
    if args.no_anchor:
        parts.append('--no-anchor')
    if args.quick:
        parts.append('--quick')
    parts += output_options(args)
    return ' '.join(parts)


def _clean(value):
    """Infinity and NaN to None, recursively (the report's JSON is strict)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def run(args: argparse.Namespace) -> int:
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
    check_out_dir(args.out)

    keep = args.keep is not None
    work = Path(args.keep) if keep else Path(tempfile.mkdtemp(prefix='tdrive-bench-loop-'))
    work.mkdir(parents=True, exist_ok=True)
    summary: dict = {'bench': NAME, 'command': command_line(args), 'machine': machine_info(), 'load_start': loadavg(),
                     'scene': SCENE, 'duration_s': duration, 'rates_hz': list(rates),
                     'lockstep_duration_s': lockstep_duration}
    try:
        runs = []
        for rate in rates:
            progress(NAME, f'{rate:g} Hz, {duration:g} s of sim time, recorder and anchor on '
                           f'(load {loadavg()[0]})')
            result = run_stack(f'rate-{rate:g}', work, rate=rate, duration=duration, anchor=not args.no_anchor)
            add_ratios(result)
            runs.append(result)
            _progress_run(result)
        summary['runs'] = runs
        if lockstep_duration > 0:
            lock_runs = []
            for i in (1, 2):
                progress(NAME, f'lockstep run {i} of 2 at {LOCKSTEP_RATE:g} Hz, {lockstep_duration:g} s of sim time '
                               f'(load {loadavg()[0]})')
                result = run_stack(f'lockstep-{i}', work, rate=LOCKSTEP_RATE, duration=lockstep_duration,
                                   lockstep=True, anchor=(i == 1 and not args.no_anchor))
                pm = result.get('plant_metrics')
                if pm and pm['wall_time_s'] > 0:
                    result['speed'] = pm['sim_time_s'] / pm['wall_time_s']
                    ping = (result.get('anchor') or {}).get('ping') or {}
                    if ping.get('sample_rate_hz'):
                        result['speed_vs_anchor'] = result['speed'] * LOCKSTEP_RATE / ping['sample_rate_hz']
                lock_runs.append(result)
                progress(NAME, f"  sim/wall {_f(result.get('speed'), '.2f')}x, "
                               f"timeouts {pm['lockstep_timeouts'] if pm else '-'}")
            determinism = compare_thrust(lock_runs[0].get('thrust_sequence'), lock_runs[1].get('thrust_sequence'))
            sensors_same = (lock_runs[0].get('sensor_digest') is not None
                            and lock_runs[0].get('sensor_digest') == lock_runs[1].get('sensor_digest'))
            for r in lock_runs:
                r.pop('thrust_sequence', None)
            summary['lockstep'] = {'runs': lock_runs, 'determinism': determinism, 'sensors_identical': sensors_same}
            determinism_text = 'identical' if determinism.get('identical') else _determinism_text(determinism)
            progress(NAME, f'  determinism: {determinism_text}')
        if samples > 0:
            progress(NAME, f'profile: {samples} samples in-process')
            summary['profile'] = profile(samples, work)
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    summary['load_end'] = loadavg()
    summary['targets'] = judge(summary['runs'], summary.get('lockstep'))
    summary['targets_met'] = all(t['pass'] for t in summary['targets'].values())
    summary['budget'] = budget(summary)
    summary['findings'] = findings(summary)
    if not keep:
        for r in summary['runs'] + (summary.get('lockstep') or {}).get('runs', []):
            r.pop('run_dir', None)
    summary = _clean(summary)
    markdown_path, json_path = write_report(NAME, markdown(summary), summary, args.out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    for name, target in summary['targets'].items():
        print(f"{name}: {'PASS' if target['pass'] else 'FAIL'} ({_short(target['measured'])})")
    print(f'report: {markdown_path}, {json_path}')
    return 0 if summary['targets_met'] else 1


def _short(value) -> str:
    if isinstance(value, dict):
        return ', '.join(f'{k} {_short(v)}' for k, v in value.items() if not isinstance(v, (dict, list)))
    if isinstance(value, float):
        return f'{value:.3g}'
    return str(value)


def _progress_run(r: dict) -> None:
    if 'rates_hz' not in r:
        progress(NAME, f"  failed: {r.get('error') or r.get('bag_error')}")
        return
    lat = r['plant_metrics']['latency_ms']
    rates = ', '.join(f'{k} {_f(v, ".0f")}' for k, v in r['rates_hz'].items())
    progress(NAME, f"  rates {rates}; "
                   f"e2e p50 {_f(lat['p50'], '.2f')} p99 {_f(lat['p99'], '.2f')} ms; dropped {r['dropped']['total']}, "
                   f"unanswered {r['dropped']['samples_unanswered']}; load {r['load_start'][0]} -> {r['load_end'][0]}")
