"""The installed executables as separate processes, launch-free, checked through their topics and the
bag they leave.

`test_stack_topics_and_bag_agree_message_for_message` starts the recorder, the stage detector, the
preload controller and the plant (`tdrive_sim.orchestrate.Stack`, on a reserved ROS domain) from a
params file written from the prototype scene, with a probe node of this process subscribed to every
topic. The plant runs in lockstep (deterministic, no timing dependence); when it reports the scene
finished, every process is stopped with SIGINT (in the order of `Stack.stop_all`). The bag is then read
back twice - with `tdrive_sim.bag.read_bag` and independently with rosbags' `AnyReader` - and compared
message for message (decoded fields, by stamp) with what the probe received.

What "message for message" allows: every message both the bag and the probe hold is compared field
for field and must be equal; each side must hold every published message of a topic but for at most
`LOSS_TOLERANCE` of them; and what the bag lacks of tdrive/sensors must be exactly what the recorder reports lost (its
loss accounting covers that topic only). On a loaded machine a subscriber that falls behind a reliable
keep-last-50 writer by more than 50 messages loses messages although its own queue is 1000 deep (seen
here: the recorder lost the same 23-sample window of every topic in a 2 s run at load 3, the probe 1-17 %
under heavier load; a stand-alone publisher/subscriber pair shows it too, and a 1000-deep writer does
not). The stage detector is not in the lockstep loop (the plant waits for the controller's answer
only), and its own queue is 50 deep: on a loaded machine it classifies only part of the samples (seen:
1546 and 1613 of 2001) and reports none of it lost. These are findings of this suite's report, not
tolerated silently: the test prints what each side lacks.

`test_tdrive_run_json_and_no_process_left` runs `tdrive run prototype --duration 3 --lockstep --json F`
as a subprocess, checks its exit status and summary, and that none of the processes it started is left
(their pids, found in /proc while it runs, are gone afterwards).

Every wait is bounded; every process is reaped in a finally block.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_control.interfaces import TOPIC_TYPES
from tdrive_control.model.regimes import REGIMES
from tdrive_sim.bag import TRUTH_FLOAT_FIELDS, read_bag
from tdrive_sim.orchestrate import EXECUTABLES, Stack, executable, reserved_domain_id
from tdrive_sim.scene import load_scene, resolve_scene
from tdrive_control.nodes.stamps import stamp_ns
from ros_graph import RosGraph, pid_gone, stack_alive

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(300)]

REPO = Path(__file__).resolve().parents[1]
START_S = 90.0          # bound for the processes to start and discover each other (loaded 2-core machine)
RUN_S = 150.0           # bound for a whole lockstep run
STOP_GRACE_S = 10.0
PERIOD_NS = 1_000_000
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""The probe's queues hold a whole run (2001 samples): DDS takes every message into them at once, and
this process, sharing 2 cores with the stack, takes them out when it gets to (at 1000 deep, one CI run
lost 241 samples it had not taken for over 2.5 s)."""
STREAM_TOPICS = ('/tdrive/sensors', '/tdrive/sim/truth', '/tdrive/regime', '/tdrive/thrust_cmd')
DURATION_S = 2.0
LOSS_TOLERANCE = 0.05
"""Share of a topic's messages one subscriber may miss on a loaded machine (see the module doc)."""


# --- the probe --------------------------------------------------------------------------------------

class Probe(RosGraph):
    """A graph of this process on the stack's domain whose probe keeps every message of every topic."""

    TOPICS = {'/tdrive/sensors': JointState, '/tdrive/sim/truth': DiagnosticArray,
              '/tdrive/regime': DiagnosticArray, '/tdrive/thrust_cmd': WrenchStamped, '/clock': Clock,
              '/diagnostics': DiagnosticArray}

    def __init__(self, domain_id: int):
        super().__init__(domain_id)
        self.reports_before_first_sample: int | None = None
        for topic, cls in self.TOPICS.items():
            self.subscribe(topic, cls, 100 if topic == '/diagnostics' else PROBE_QOS,
                           callback=self._first_sample if topic == '/tdrive/sensors' else None)

    def _first_sample(self, msg) -> None:
        if self.reports_before_first_sample is None:
            self.reports_before_first_sample = len(self.got['/diagnostics'])


# --- decoding, the same way for rclpy's messages and rosbags' ----------------------------------------

def _floats(values) -> list[float]:
    return [float(v) for v in values]


def _level(level) -> int:
    if isinstance(level, (bytes, bytearray)):
        return level[0]
    return int(level)


def _status(status) -> tuple:
    return (status.name, _level(status.level), status.message, status.hardware_id,
            tuple((kv.key, kv.value) for kv in status.values))


def decode(topic: str, msg) -> tuple:
    """A comparable tuple of a message's fields (an rclpy message or a rosbags one)."""
    if topic == '/tdrive/sensors':
        return (tuple(msg.name), _floats(msg.position), _floats(msg.velocity), _floats(msg.effort),
                msg.header.frame_id)
    if topic == '/tdrive/thrust_cmd':
        w = msg.wrench
        return (msg.header.frame_id, w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
    if topic == '/clock':
        return ()
    return tuple(_status(s) for s in msg.status)


def key_of(topic: str, msg) -> int:
    return stamp_ns(msg.clock if topic == '/clock' else msg.header.stamp)


def same(a: tuple, b: tuple) -> bool:
    """Equal, NaN equal to NaN (JointState has NaN where a joint lacks a quantity)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def by_stamp(topic: str, messages) -> dict[int, tuple]:
    out: dict[int, tuple] = {}
    for msg in messages:
        key = key_of(topic, msg)
        assert key not in out, f'{topic}: two messages stamped {key} ns'
        out[key] = decode(topic, msg)
    return out


def read_with_anyreader(bag: Path) -> tuple[dict[str, list], dict[str, str], dict[str, int]]:
    """Every message of the bag, deserialized by rosbags (no tdrive code): by topic; types; counts."""
    messages: dict[str, list] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        for conn, _t_ns, raw in reader.messages():
            messages.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return messages, types, counts


# --- the stack of processes --------------------------------------------------------------------------

def write_params(path: Path, bag: Path, metrics: Path) -> Path:
    """The prototype scene's file, made short and lockstep, with the other nodes' sections."""
    document = yaml.safe_load(resolve_scene('prototype').read_text())
    plant = document['plant']['ros__parameters']
    plant.update({
        'rate': 1000.0, 'duration': DURATION_S, 'drive_start': 0.3, 'drive_ramp': 0.1,
        'thrust_times': [], 'thrust_values': [],      # no open-loop profile: the controller's thrust from the start
        'lockstep': True, 'real_time_factor': 0.0, 'command_timeout': 2.0,
        'wait_for_subscribers': 4,                   # recorder, detector, controller and the probe
        # the plant stays up when done (tdrive run's exit_when_done is tested below): a process that exits
        # right after its last publish may take that sample with it (see the report of this suite)
        'graph_timeout': START_S, 'exit_when_done': False, 'metrics_file': str(metrics),
    })
    document['stage_detector'] = {'ros__parameters': {'use_sim_time': True}}
    document['preload_controller'] = {'ros__parameters': {'use_sim_time': True}}
    document['recorder'] = {'ros__parameters': {'use_sim_time': True, 'bag': str(bag), 'flush_every': 0.5}}
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    load_scene(str(path))  # the file is a valid scene (as tdrive sim and tdrive run read it)
    return path


def ranges(indices) -> str:
    """'3-7, 12' for {3, 4, 5, 6, 7, 12}."""
    out, items = [], sorted(indices)
    for i in items:
        if out and i == out[-1][1] + 1:
            out[-1][1] = i
        else:
            out.append([i, i])
    return ', '.join(f'{a}-{b}' if a != b else f'{a}' for a, b in out) or 'none'


def finished_report(diagnostics) -> bool:
    return any(s.name == 'plant: simulation' and {kv.key: kv.value for kv in s.values}['state'] == 'finished'
               for msg in diagnostics for s in msg.status)


def quiet_values(diagnostics, node: str) -> dict[str, str] | None:
    """The values of the last report of `node` on /diagnostics (all its statuses) if its input was
    stale (no more samples) then."""
    for msg in reversed(diagnostics):
        values = {kv.key: kv.value for s in msg.status if s.name.startswith(node + ':') for kv in s.values}
        if values:
            return values if values.get('stale') == 'true' else None
    return None


def quiet_report(diagnostics, node: str, key: str, count: int) -> bool:
    """`node` reported its input quiet, and `key` in that report equals `count` (what the probe got)."""
    values = quiet_values(diagnostics, node)
    return values is not None and int(values[key]) == count


@pytest.fixture
def domain():
    with reserved_domain_id() as reserved:
        yield reserved


def test_installed_executables_exist():
    for name in EXECUTABLES:
        path = executable(name)
        assert path.is_file() and os.access(path, os.X_OK), path


def test_stack_topics_and_bag_agree_message_for_message(domain, ros_graphs, tmp_path):
    bag_path, metrics = tmp_path / 'bag', tmp_path / 'plant_metrics.json'
    params = write_params(tmp_path / 'params.yaml', bag_path, metrics)
    n = int(round(DURATION_S * 1000)) + 1
    probe = ros_graphs(Probe, domain_id=domain)
    stack = Stack(domain, tmp_path / 'logs')
    alive = stack_alive(stack)
    codes: dict = {}
    try:
        for name in ('recorder', 'stage_detector', 'preload_controller'):
            stack.start(name, ['--params-file', str(params)])
        node = probe.probe
        # The probe matched with the detector's and the controller's publishers, and the recorder is up,
        # before the plant starts (it then waits for four sensor subscribers and a thrust publisher:
        # the recorder subscribes a topic once its first publisher is in the graph).
        probe.spin_until(lambda: probe.subscriptions['/tdrive/regime'].get_publisher_count() >= 1
                         and probe.subscriptions['/tdrive/thrust_cmd'].get_publisher_count() >= 1
                         and node.count_subscribers('/tdrive/regime') >= 3      # controller, recorder, probe
                         and node.count_subscribers('/tdrive/thrust_cmd') >= 2  # recorder, probe
                         and node.count_subscribers('/tdrive/sensors') >= 3,   # detector, controller, probe
                         'the detector, the controller and the recorder to come up', START_S, alive)
        stack.start('plant', ['--params-file', str(params)])
        got = probe.got
        probe.spin_until(lambda: finished_report(got['/diagnostics']), 'the plant to step the scene through',
                         START_S + RUN_S, alive)
        # The last sample and its answer (the controller is in the lockstep loop: it answers every sample;
        # each topic is delivered in order, so what has not arrived before its last message is lost).
        # The detector is not in the loop: it is done when its own report says its input went quiet.
        last = (n - 1) * PERIOD_NS

        def arrived(topic):
            return any(stamp_ns(m.header.stamp) == last for m in got[topic][-50:])

        def sensors_not_arrived():
            return set(range(n)) - {stamp_ns(m.header.stamp) // PERIOD_NS for m in got['/tdrive/sensors']}
        probe.spin_until(lambda: all(arrived(t)
                                     for t in ('/tdrive/sensors', '/tdrive/sim/truth', '/tdrive/thrust_cmd')),
                         lambda: f'the last sample and its answer (sensors {len(got["/tdrive/sensors"])}, '
                                 f'thrust {len(got["/tdrive/thrust_cmd"])}; missing sensors '
                                 f'{ranges(sensors_not_arrived())})',
                         30.0, alive)
        for name, key, topic in (('stage_detector', 'classified', '/tdrive/regime'),
                                 ('preload_controller', 'commands', '/tdrive/thrust_cmd')):
            probe.spin_until(lambda: quiet_values(got['/diagnostics'], name), f'{name} to report its input quiet',
                             30.0, alive)
            with contextlib.suppress(AssertionError):  # then its output, all of it unless some was lost
                probe.spin_until(lambda: quiet_report(got['/diagnostics'], name, key, len(got[topic])),
                                 f'{name}\'s output', 5.0, alive)
        codes = stack.stop_all(grace=STOP_GRACE_S)
    finally:
        stack.stop_all(grace=STOP_GRACE_S)
    pids = {c.name: c.process.pid for c in stack.children.values()}
    # every process ended on the first SIGINT, with status 0; none is left
    assert codes == {name: 0 for name in EXECUTABLES}, {c.name: (c.returncode, c.stop_signals, c.log_tail())
                                                        for c in stack.children.values()}
    assert all(stack.children[name].stop_signals == ['SIGINT'] for name in EXECUTABLES)
    assert all(pid_gone(pid) for pid in pids.values()), pids

    # --- what was published: every sample once, stamps 0..n-1 ms, each answered once ---------------
    stamps = [k * PERIOD_NS for k in range(n)]
    loop = json.loads(metrics.read_text())
    assert loop['samples_published'] == n and loop['state'] == 'finished' and loop['lockstep'] is True
    assert loop['clocks_published'] == len([k for k in range(n) if k % 10 == 0 or k == n - 1])  # clock_period 10 ms
    assert loop['lockstep_timeouts'] == 0, 'a step was taken without the answer to its sample'
    assert loop['commands_received'] == n == loop['samples_answered'] and loop['commands_rejected'] == 0
    reports = {name: quiet_values(probe.got['/diagnostics'], name) for name in ('stage_detector', 'preload_controller')}
    assert int(reports['preload_controller']['commands']) == n   # the controller is in the loop: every sample
    classified = int(reports['stage_detector']['classified'])   # the detector is not (see the module doc)
    assert classified >= 0.5 * n, f'the detector classified only {classified} of {n} samples'
    published = {'/tdrive/sensors': n, '/tdrive/sim/truth': n, '/clock': loop['clocks_published'],
                 '/tdrive/thrust_cmd': n, '/tdrive/regime': classified}

    # --- the bag, read by rosbags alone, against the probe: the same messages, field for field -----
    received = {topic: by_stamp(topic, messages) for topic, messages in probe.got.items() if topic != '/diagnostics'}
    messages, types, counts = read_with_anyreader(bag_path)
    assert types == {'/' + topic.lstrip('/'): msgtype for topic, msgtype in TOPIC_TYPES.items()}  # every topic
    assert all(counts[topic] == len(messages.get(topic, [])) for topic in counts), 'metadata counts != messages'
    recorded = {topic: by_stamp(topic, msgs) for topic, msgs in messages.items() if topic != '/diagnostics'}
    lost = {}
    for topic, count in published.items():
        bag_side, probe_side = recorded[topic], received[topic]
        # stamps of samples that exist, each once (by_stamp), and nearly all of them on both sides: on a
        # loaded machine a subscriber that falls far behind can lose messages (see the module doc); what
        # the recorder lost of tdrive/sensors it must report, checked below
        for side, name in ((bag_side, 'the bag'), (probe_side, 'the probe')):
            assert set(side) <= set(stamps), f'{topic}: {name} holds stamps no sample had'
            assert len(side) <= count and count - len(side) <= LOSS_TOLERANCE * n, \
                f'{topic}: {name} holds {len(side)} of the {count} published; missing e.g. ' \
                f'{sorted(set(stamps) - set(side))[:5]}'
        lost[topic] = sorted(k // PERIOD_NS for k in set(probe_side) - set(bag_side))
        common = sorted(set(bag_side) & set(probe_side))
        assert len(common) >= count - 2 * LOSS_TOLERANCE * n
        different = [k for k in common if not same(bag_side[k], probe_side[k])]
        assert not different, f'{topic}: {len(different)} messages differ, first at {different[0]} ns: ' \
                              f'bag {bag_side[different[0]]} probe {probe_side[different[0]]}'
    # /diagnostics: every report the probe received from the first sensor sample on (earlier ones may
    # predate the recorder's subscription) is in the bag, field for field, the plant's last one among them
    early_reports = probe.reports_before_first_sample
    diag_bag = Counter((stamp_ns(m.header.stamp), s) for m in messages['/diagnostics']
                       for s in decode('/diagnostics', m))
    diag_probe = Counter((stamp_ns(m.header.stamp), s) for m in probe.got['/diagnostics'][early_reports:]
                         for s in decode('/diagnostics', m))
    assert sum(diag_probe.values()) >= 5, diag_probe
    missing = diag_probe - diag_bag
    assert not missing, f'{sum(missing.values())} /diagnostics statuses the probe received are not in the bag: ' \
                        f'{list(missing)[:2]}'
    assert any(s[0] == 'plant: simulation' and dict(s[4])['state'] == 'finished' for _t, s in diag_probe), \
        'the plant\'s finished report is not in both the bag and the probe'

    # --- the bag, read by tdrive_sim.bag.read_bag: exactly what rosbags decoded ---------------------
    bag = read_bag(bag_path)
    assert bag.recovered is None and bag.storage == 'mcap' and bag.missing == []
    assert bag.counts == counts

    def rows(topic):
        return [messages[topic][i]
                for i in np.argsort([stamp_ns(m.header.stamp) for m in messages[topic]], kind='stable')]

    def kv(msg, key):
        return {item.key: item.value for item in msg.status[0].values}[key]

    sensors = rows('/tdrive/sensors')
    np.testing.assert_array_equal(np.rint(bag.sensors.stamp * 1e9).astype(np.int64),
                                  [stamp_ns(m.header.stamp) for m in sensors])
    for name in ('axial', 'wheel', 'arm', 'embedment', 'preload'):
        for quantity in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(getattr(bag.sensors.joints[name], quantity),
                                          [getattr(m, quantity)[list(m.name).index(name)] for m in sensors],
                                          err_msg=f'{name} {quantity}')
    truth = rows('/tdrive/sim/truth')
    np.testing.assert_array_equal(np.rint(bag.truth.stamp * 1e9).astype(np.int64),
                                  [stamp_ns(m.header.stamp) for m in truth])
    assert [REGIMES[i].value for i in bag.truth.regime] == [m.status[0].message for m in truth]
    assert list(bag.truth.stage) == [int(kv(m, 'stage')) for m in truth]
    for field in TRUTH_FLOAT_FIELDS:
        np.testing.assert_array_equal(bag.truth.field(field), [float(kv(m, field)) for m in truth], err_msg=field)
    regimes = rows('/tdrive/regime')
    assert [REGIMES[i].value for i in bag.regime.regime] == [m.status[0].message for m in regimes]
    np.testing.assert_array_equal(bag.regime.confidence, [float(kv(m, 'confidence')) for m in regimes])
    thrusts = rows('/tdrive/thrust_cmd')
    np.testing.assert_array_equal(bag.thrust.force, [m.wrench.force.x for m in thrusts])
    np.testing.assert_array_equal(np.sort(np.rint(bag.clock.t * 1e9).astype(np.int64)), sorted(recorded['/clock']))
    # the recorder's log times are sim time (use_sim_time): in order, within a second of the stamps
    assert np.all(np.diff(bag.sensors.log_ns) >= 0)
    assert np.max(np.abs(bag.sensors.log_ns * 1e-9 - bag.sensors.stamp)) < 1.0

    # --- the run itself: the closed loop moved the carriage; the recorder accounts for its losses ----
    assert np.max(bag.truth.field('position')) > 1e-3, 'the carriage did not move'
    recorder_report = bag.last_diagnostics('recorder')
    assert recorder_report is not None
    summary_text = stack.children['recorder'].log_path.read_text()
    assert 'recording summary' in summary_text
    missing_sensors = n - len(recorded['/tdrive/sensors'])
    assert f'{n} published, {missing_sensors} lost, stamp gaps' in summary_text, summary_text
    assert int(recorder_report.values['stamp_missing:/tdrive/sensors']) <= missing_sensors
    if any(lost.values()):  # tolerated above, but never silent in the test output
        print('messages the probe received and the bag lacks:', {t: ranges(v) for t, v in lost.items() if v})
    short = {t: published[t] - len(received[t]) for t in published if published[t] > len(received[t])}
    if short:
        print('messages published and not received by the probe:', short)


def proc_children(pid: int) -> dict[int, str]:
    """The live child processes of `pid` (from /proc): pid -> command line."""
    out = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            ppid = int(stat[stat.rindex(')') + 2:].split()[1])
            if ppid == pid:
                out[int(entry.name)] = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except (OSError, ValueError):
            continue
    return out


def test_tdrive_run_json_and_no_process_left(tmp_path):
    summary_path, bag_path = tmp_path / 'summary.json', tmp_path / 'run' / 'bag'
    command = [sys.executable, '-m', 'tdrive_sim.cli', 'run', 'prototype', '--set', 'rate=1000', '--duration', '3',
               '--lockstep',
               '--json', str(summary_path), '--bag', str(bag_path), '--quiet']
    process = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, start_new_session=True)
    children: dict[int, str] = {}
    try:
        deadline = time.monotonic() + START_S + RUN_S
        while process.poll() is None:
            assert time.monotonic() < deadline, 'tdrive run did not finish in time'
            for pid, cmd in proc_children(process.pid).items():   # (empty between fork and exec)
                children[pid] = cmd or children.get(pid, '')
            time.sleep(0.05)   # polling /proc for the children (there is nothing to wait on)
        output = process.communicate(timeout=30)[0]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, 9)
            process.wait(timeout=30)
    # the four nodes were its children, and none of them is left
    names = sorted(next((n for n in EXECUTABLES if f'/{n} ' in cmd + ' '), cmd) for cmd in children.values())
    assert names == sorted(EXECUTABLES), children
    left = {pid: cmd for pid, cmd in children.items() if not pid_gone(pid)}
    assert not left, f'processes left behind by tdrive run: {left}'

    summary = json.loads(summary_path.read_text())
    # 3 s of the prototype's 26 s scene: the travel is not done, and under control it neither slips
    # nor jams (a real run: progress 0.053, no slip or jam event), so the status is incomplete; the
    # documented exit status of a run that is neither error nor interrupted is 0
    assert summary['status'] == 'incomplete', (summary['status'], output)
    assert summary['slip_events'] == 0 and summary['jam_events'] == 0 and summary['parked'] is None
    assert 0.0 < summary['progress'] < 0.2, summary['progress']
    assert process.returncode == 0, output
    assert summary['scene'] == 'prototype' and summary['interrupted'] is False
    assert summary['process_exit_codes'] == {name: 0 for name in EXECUTABLES}, output
    assert summary['sim_time_s'] == pytest.approx(3.0, abs=2e-3)
    assert summary['sample_rate_hz'] == pytest.approx(1000.0)   # sim time: one sample per 1 ms period
    # steps per wall second depend on the machine and its load (a real run: 398), so no tighter bound
    assert isinstance(summary['rate_hz'], float) and 0.0 < summary['rate_hz'] <= 1e5
    # every sample classified and matched with its own stamp's regime; the run gave 0.996
    assert summary['regime_matched'] == summary['truth_samples'] == 3001
    assert summary['regime_accuracy'] > 0.98, summary['regime_accuracy']
    latency = summary['latency_ms']
    # lockstep waits for every answer (at most its patience, orchestrate.LOCKSTEP_PATIENCE, then a
    # timeout): none is late, and 99 % come within 100 ms (a real run: p99 4.6 ms, max 13 ms, on the
    # shared machine), which a controller that stalls or queues samples would not give
    assert summary['loop']['lockstep_timeouts'] == 0, summary['loop']
    assert 0.0 < latency['p50'] <= latency['p99'] < 100.0, latency
    assert isinstance(summary['dropped'], int) and summary['dropped'] == summary['dropped_detail']['total']
    assert summary['loop']['samples_published'] == 3001 and summary['loop']['lockstep'] is True
    assert summary['loop']['clocks_published'] == 301   # every clock_period (10 ms) from tick 0, and the last
    # the summary's counts are the bag's, read both ways; every sample published is in the bag or
    # counted as dropped (what the recorder lost is reported, never silent). This fails when the plant,
    # exiting at once after its last publish (exit_when_done), takes both its last sample and its
    # finished report (the published count) with it: a bug of the plant's exit, see the suite's report.
    bag = read_bag(bag_path)
    messages, _types, counts = read_with_anyreader(bag_path)
    assert summary['messages'] == bag.counts == counts
    assert len(bag.sensors) == len(messages['/tdrive/sensors'])
    assert len(bag.sensors) + summary['dropped'] == 3001, (len(bag.sensors), summary['dropped_detail'])
    assert summary['dropped'] <= 0.05 * 3001, summary['dropped_detail']
    assert summary['unanswered_samples'] == summary['loop']['samples_published'] - summary['loop']['samples_answered']
    assert summary['unanswered_samples'] in (0, 1)  # at most the last sample, answered after the plant left


def _tdrive_run(tmp_path, name: str, *options: str) -> tuple[dict, object]:
    summary_path, bag_path = tmp_path / f'{name}.json', tmp_path / name / 'bag'
    result = subprocess.run([sys.executable, '-m', 'tdrive_sim.cli', 'run', 'prototype', '--set', 'rate=250',
                             '--duration', '2', '--lockstep', '--json', str(summary_path), '--bag', str(bag_path),
                             '--quiet', *options], cwd=tmp_path, capture_output=True, text=True,
                            timeout=START_S + RUN_S)
    assert result.returncode == 0, result.stdout + result.stderr
    return json.loads(summary_path.read_text()), read_bag(bag_path)


def test_composed_run_gives_the_separate_runs_commands(tmp_path):
    """Run --composed: detector and controller in one process (tdrive_control_stack); in lockstep its
    commands are the separate processes' to the bit, and every stream is accounted for."""
    separate, separate_bag = _tdrive_run(tmp_path, 'separate')
    composed, composed_bag = _tdrive_run(tmp_path, 'composed', '--composed')
    assert composed['process_exit_codes'] == {'recorder': 0, 'tdrive_control_stack': 0, 'plant': 0}
    for summary in (separate, composed):
        detail = summary['dropped_detail']
        assert summary['dropped'] == 0 and detail['reader_reported_lost'] == {'tdrive/regime': 0}, detail
        assert set(detail['publisher_reported_lost']) == {'tdrive/sensors', 'tdrive/regime', 'tdrive/thrust_cmd'}
        assert summary['loop']['samples_answered'] == summary['loop']['samples_published'] == 501
    assert len(composed_bag.thrust) == 501
    assert composed_bag.thrust.stamp.tolist() == separate_bag.thrust.stamp.tolist()
    assert composed_bag.thrust.force.tolist() == separate_bag.thrust.force.tolist()
