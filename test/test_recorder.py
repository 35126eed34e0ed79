"""The recorder: in process (message for message against what was published), its parameters, and
the installed executable stopped by SIGINT, SIGTERM and SIGKILL (the bag writer's checkpoints and
recovery without ROS are in test_bag_writer.py).

Each ROS test has its own graph (`ros_graphs` in conftest.py: a context on the test's own domain);
every wait is bounded and spins the executor instead of sleeping; every process is reaped.

What a SIGKILL may lose (the recorder's documented bound): the messages received since its last
checkpoint - at most `flush_every` seconds of them - plus those DDS had not yet delivered to it. The
SIGKILL test asserts that bound with one second of slack for a loaded, shared machine, and that what
the bag holds is a gap-free prefix of what was published.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_sim.bag import read_bag
from tdrive_sim.nodes import recorder
from tdrive_control.nodes.qos import LATCHED_STREAM_QOS, STREAM_DEPTH
from tdrive_sim.nodes.recorder import RecorderNode, adapted_qos
from tdrive_control.nodes.stamps import time_from_ns
from ros_graph import RosGraph

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

WAIT_S = 60.0
N = 25                                  # messages per topic in the in-process test
JOINTS = ('axial', 'wheel', 'arm', 'embedment', 'preload')
NAN = float('nan')
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)   # as the plant offers /clock
REGIME_NAMES = ('unloaded', 'static', 'sliding', 'steady_rolling', 'transitional_rolling')


def sensors_msg(k: int) -> JointState:
    msg = JointState(name=list(JOINTS))
    msg.header.stamp = time_from_ns(1_000_000_000 + k * 1_000_000)
    msg.position = [k * 1e-4, k * 0.01, 0.5 + k * 1e-3, k * 1e-5, NAN]
    msg.velocity = [0.005 + k * 1e-6, 0.1 + k * 1e-3, NAN, NAN, NAN]
    msg.effort = [NAN, NAN, NAN, NAN, 30.0 + k]
    return msg


def regime_msg(k: int) -> DiagnosticArray:
    msg = DiagnosticArray(status=[DiagnosticStatus(name='stage_detector: regime', message=REGIME_NAMES[k % 5],
                                                   values=[KeyValue(key='stage', value=str(k % 6 + 1)),
                                                           KeyValue(key='confidence', value=repr(k / N))])])
    msg.header.stamp = time_from_ns(1_000_000_000 + k * 1_000_000)
    return msg


def thrust_msg(k: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = time_from_ns(1_000_000_000 + k * 1_000_000)
    msg.wrench.force.x = 40.0 + k * 0.25
    return msg


def truth_msg(k: int) -> DiagnosticArray:
    keys = ('stage', 'position', 'velocity', 'preload', 'normal_force', 'traction', 'mu', 'thrust', 'embedment',
            'torque_saturated')
    values = [str(k % 6 + 1)] + [repr(k * 0.1 + j) for j in range(8)] + ['true' if k % 2 else 'false']
    msg = DiagnosticArray(status=[DiagnosticStatus(name='tdrive/sim/truth', message=REGIME_NAMES[(k + 1) % 5],
                                                   values=[KeyValue(key=a, value=b) for a, b in zip(keys, values)])])
    msg.header.stamp = time_from_ns(1_000_000_000 + k * 1_000_000)
    return msg


def clock_msg(k: int) -> Clock:
    return Clock(clock=time_from_ns(1_000_000_000 + k * 1_000_000))


def diagnostics_msg(k: int) -> DiagnosticArray:
    return DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.OK, name='probe', message=f'report {k}',
                                                    values=[KeyValue(key='published:tdrive/sensors', value=str(N))])])


TOPICS = {  # topic -> (message class, QoS the probe offers, maker)
    '/tdrive/sensors': (JointState, STREAM_QOS, sensors_msg),
    '/tdrive/regime': (DiagnosticArray, STREAM_QOS, regime_msg),
    '/tdrive/thrust_cmd': (WrenchStamped, STREAM_QOS, thrust_msg),
    '/tdrive/sim/truth': (DiagnosticArray, STREAM_QOS, truth_msg),
    '/clock': (Clock, CLOCK_QOS, clock_msg),
    '/diagnostics': (DiagnosticArray, 10, diagnostics_msg),
}


def assert_same(decoded, sent) -> None:
    """A rosbags-decoded message equals the rclpy message that was published (field by field)."""
    for name in sent.get_fields_and_field_types():
        ours, theirs = getattr(sent, name), getattr(decoded, name)
        if hasattr(ours, 'get_fields_and_field_types'):
            assert_same(theirs, ours)
        elif isinstance(ours, (list, tuple)) and ours and hasattr(ours[0], 'get_fields_and_field_types'):
            assert len(theirs) == len(ours), name
            for a, b in zip(theirs, ours):
                assert_same(a, b)
        elif isinstance(ours, bytes):  # a `byte` field: bytes in rclpy, an integer in rosbags
            assert theirs == int.from_bytes(ours, 'little'), name
        elif isinstance(ours, (list, tuple, np.ndarray)) or hasattr(ours, 'tolist'):
            np.testing.assert_array_equal(np.asarray(theirs), np.asarray(list(ours)), err_msg=name)
        else:
            assert theirs == ours or (isinstance(ours, float) and math.isnan(ours) and math.isnan(theirs)), name


def probe_statuses(reader) -> list:
    conns = [c for c in reader.connections if c.topic == '/diagnostics']
    out = []
    for conn, _t, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        out += [msg for s in msg.status if s.name == 'probe']
    return out


# --- in process ----------------------------------------------------------------------------------

def test_records_every_topic_message_for_message(ros_graphs, tmp_path):
    bag = tmp_path / 'bag'
    graph = ros_graphs()
    rec = graph.add(RecorderNode(context=graph.context, parameter_overrides=[
        Parameter('bag', value=str(bag)), Parameter('flush_every', value=0.2),
        Parameter('diagnostics_period', value=0.2)]))
    probe = graph.probe
    try:
        pubs = {topic: probe.create_publisher(cls, topic, qos) for topic, (cls, qos, _) in TOPICS.items()}
        graph.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 'the recorder to subscribe')
        sent = {topic: [] for topic in TOPICS}
        wall_start = time.time_ns()
        for k in range(N):
            for topic, (_cls, _qos, make) in TOPICS.items():
                msg = make(k)
                pubs[topic].publish(msg)
                sent[topic].append(msg)
            for _ in range(3):
                graph.executor.spin_once(timeout_sec=0.002)
        streams = [t for t in TOPICS if t != '/diagnostics']
        graph.spin_until(lambda: all(rec.topics[t].received >= N for t in streams), 'every message recorded')

        # The bag is complete at a checkpoint, while the recorder is still running.
        def checkpointed_with_every_probe_report():
            rec.sink.checkpoint()
            with AnyReader([bag]) as reader:
                return len(probe_statuses(reader)) == N
        graph.spin_until(checkpointed_with_every_probe_report, 'a readable checkpoint holding every message')
        assert rec.topics['/tdrive/sensors'].published == N
        assert rec.loss()['/tdrive/sensors']['lost'] == 0
        assert rec.loss()['/tdrive/sensors']['stamp_missing'] == 0
        hashes = {topic: {str(i.topic_type_hash) for i in probe.get_publishers_info_by_topic(topic)
                          if i.node_name == 'probe'} for topic in TOPICS}
    finally:
        rec.close()
        summary = rec.summary_text()
    wall_end = time.time_ns()
    assert summary.startswith('recording summary:')
    assert f'{N} received, {N} published, 0 lost' in summary

    # Read back with rosbags: decoded messages equal what was published, in order.
    with AnyReader([bag]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert set(TOPICS) <= set(by_topic)
        for topic in TOPICS:
            conn = by_topic[topic]
            assert conn.msgtype == f'{TOPICS[topic][0].__module__.split(".")[0]}/msg/{TOPICS[topic][0].__name__}'
            got = []
            for _c, t_ns, raw in reader.messages(connections=[conn]):
                assert wall_start <= t_ns <= wall_end  # receive time on the ROS (system) clock
                got.append((t_ns, reader.deserialize(raw, conn.msgtype)))
            log_times = [t for t, _ in got]
            assert log_times == sorted(log_times)
            if topic == '/diagnostics':
                got = [(t, m) for t, m in got if m.status and m.status[0].name == 'probe']
            assert len(got) == N, topic
            for (_t, decoded), msg in zip(got, sent[topic]):
                assert_same(decoded, msg)
            # metadata: the publishers' offered QoS and rclpy's type hash
            qos = conn.ext.offered_qos_profiles
            assert qos, topic
            assert all(q.reliability == QosReliability.RELIABLE and q.durability == QosDurability.VOLATILE for q in qos)
            assert conn.digest in hashes[topic], (topic, conn.digest, hashes[topic])
        assert reader.message_count >= 6 * N

    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['storage_identifier'] == 'mcap' and metadata['version'] == 9
    topics = {t['topic_metadata']['name']: t for t in metadata['topics_with_message_count']}
    assert topics['/tdrive/sensors']['message_count'] == N
    assert topics['/tdrive/sensors']['topic_metadata']['offered_qos_profiles'][0]['reliability'] == 'reliable'
    assert topics['/clock']['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    # the message definitions are in the storage file (rosbags' reader gets them from the MCAP schemas)
    with Reader(bag) as plain:
        assert all(c.msgdef.data for c in plain.connections)
    # the report's reader sees the same
    loaded = read_bag(bag)
    np.testing.assert_array_equal(loaded.sensors.preload, [30.0 + k for k in range(N)])
    assert loaded.recovered is None


def test_a_late_recorder_gets_what_transient_local_writers_sent_before_it_matched(ros_graphs, tmp_path):
    """The detector's and the controller's writers are transient-local: the recorder adapts its
    reader to them and records their history; a volatile writer's topic gets a volatile reader."""
    graph = ros_graphs()
    probe = graph.probe
    thrust_pub = probe.create_publisher(WrenchStamped, '/tdrive/thrust_cmd', LATCHED_STREAM_QOS)
    sensors_pub = probe.create_publisher(JointState, '/tdrive/sensors', STREAM_QOS)
    early = [thrust_msg(k) for k in range(5)]
    for msg in early:
        thrust_pub.publish(msg)   # before any recorder exists
    bag = tmp_path / 'bag'
    rec = graph.add(RecorderNode(context=graph.context, parameter_overrides=[Parameter('bag', value=str(bag))]))
    try:
        graph.spin_until(lambda: rec.topics['/tdrive/thrust_cmd'].received >= len(early),
                         'the history of the transient-local writer')
        graph.spin_until(lambda: sensors_pub.get_subscription_count() >= 1, 'the sensors reader')
        readers = {topic: rec._subscriptions_by_topic[topic].qos_profile
                   for topic in ('/tdrive/thrust_cmd', '/tdrive/sensors')}
    finally:
        rec.close()
    assert readers['/tdrive/thrust_cmd'].durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert readers['/tdrive/sensors'].durability == DurabilityPolicy.VOLATILE
    assert all(q.reliability == ReliabilityPolicy.RELIABLE for q in readers.values())
    with AnyReader([bag]) as reader:
        conn = next(c for c in reader.connections if c.topic == '/tdrive/thrust_cmd')
        got = [reader.deserialize(raw, conn.msgtype) for _c, _t, raw in reader.messages(connections=[conn])]
    assert len(got) == len(early)
    for decoded, msg in zip(got, early):
        assert_same(decoded, msg)


def test_parameters_are_declared_read_only_with_their_types_and_ranges(ros_graphs, tmp_path):
    """Through the declarations (`RecorderParams`): an integer is taken for seconds, topics is a string[]."""
    graph = ros_graphs()
    rec = graph.add(RecorderNode(context=graph.context, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('flush_every', value=1),
        Parameter('topics', value=['tdrive/sensors'])]))
    try:
        assert rec.flush_every == 1.0 and isinstance(rec.get_parameter('flush_every').value, float)
        assert rec.topic_types == {'tdrive/sensors': 'sensor_msgs/msg/JointState'}
        descriptors = {d.name: d for d in rec.describe_parameters(['bag', 'topics', 'storage', 'flush_every',
                                                                   'diagnostics_period'])}
        assert all(d.read_only for d in descriptors.values())
        assert descriptors['topics'].type == ParameterType.PARAMETER_STRING_ARRAY
        assert descriptors['storage'].additional_constraints == 'one of mcap, sqlite3'
        seconds = descriptors['diagnostics_period'].floating_point_range[0]
        assert (seconds.from_value, seconds.to_value) == (1e-3, 3600.0)
        assert not rec.set_parameters([Parameter('storage', value='sqlite3')])[0].successful
    finally:
        rec.close()


def test_adapted_qos_follows_the_publishers():
    reliable_latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
    best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
    latched = adapted_qos([reliable_latched])
    assert (latched.reliability, latched.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    mixed = adapted_qos([reliable_latched, best_effort])   # a reader both can serve
    assert (mixed.reliability, mixed.durability) == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
    assert adapted_qos([reliable_latched]).depth == STREAM_DEPTH


# --- checkpoints and recovery, without ROS ----------------------------------------------------------

# --- the executable --------------------------------------------------------------------------------

def recorder_command() -> list[str]:
    installed = Path(sys.executable).parent / 'recorder'
    return [str(installed)] if installed.exists() else [sys.executable, '-m', 'tdrive_sim.nodes.recorder']


class RecorderProcess:
    """The recorder executable in its own process and session, on the test's domain; always reaped."""

    def __init__(self, bag: Path, domain: int, *params: str) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
        argv = recorder_command() + ['--ros-args', '-p', f'bag:={bag}', '-p', 'topics:=[tdrive/sensors]',
                                     '-p', 'diagnostics_period:=0.1']
        for param in params:
            argv += ['-p', param]
        self.process = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        start_new_session=True)

    def stop(self, sig: int, timeout: float = WAIT_S) -> tuple[int, str, str]:
        self.process.send_signal(sig)
        out, err = self.process.communicate(timeout=timeout)
        return self.process.returncode, out, err

    def reap(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        try:
            self.process.communicate(timeout=WAIT_S)
        except (subprocess.TimeoutExpired, ValueError):
            pass


class Probe(RosGraph):
    """A sensors publisher and a /diagnostics listener for the recorder's reports."""

    def __init__(self, domain_id: int) -> None:
        super().__init__(domain_id)
        self.pub = self.probe.create_publisher(JointState, 'tdrive/sensors', STREAM_QOS)
        self.reports: list[dict] = []
        self.subscribe('/diagnostics', DiagnosticArray, 50, callback=self._on_diagnostics)
        self.sent = 0

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name == 'recorder':
                self.reports.append({kv.key: kv.value for kv in status.values})

    def wait_until_matched(self) -> None:
        """Both ends matched: our publisher sees the recorder's subscription, and the recorder's
        /diagnostics counts our publisher (until its participant has discovered our writer, a reader
        drops what the writer sends, and a reliable writer of depth 50 may push it out unacknowledged)."""
        self.spin_until(lambda: self.pub.get_subscription_count() and self.reports
                        and int(self.reports[-1].get('publishers:/tdrive/sensors', 0)) >= 1,
                        'the recorder process to subscribe and to see our publisher', WAIT_S)

    def received(self) -> int:
        return int(self.reports[-1].get('received:/tdrive/sensors', 0)) if self.reports else 0

    def publish(self, count: int, rate: float = 1000.0) -> None:
        start = time.monotonic()
        for i in range(count):
            self.pub.publish(sensors_msg(self.sent))
            self.sent += 1
            ahead = start + (i + 1) / rate - time.monotonic()
            if ahead > 0:
                self.executor.spin_once(timeout_sec=ahead)


def sensor_positions(bag: Path) -> np.ndarray:
    with AnyReader([bag]) as reader:  # rosbags' standard reader: no recovery needed
        conns = [c for c in reader.connections if c.topic == '/tdrive/sensors']
        return np.array([reader.deserialize(raw, c.msgtype).position[0] for c, _t, raw in reader.messages(conns)])


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_executable_closes_the_bag_on_sigint_and_sigterm(ros_graphs, ros_domain_id, tmp_path, sig):
    bag = tmp_path / 'bag'
    proc = RecorderProcess(bag, ros_domain_id)
    probe = ros_graphs(Probe)
    try:
        probe.wait_until_matched()
        probe.publish(300)
        probe.spin_until(lambda: probe.received() >= 300, lambda: 'the recorder to report every sample '
                         f'(last report: {probe.reports[-1] if probe.reports else None})')
        code, out, err = proc.stop(sig)
    finally:
        proc.reap()
    assert code == 0, err
    assert 'recording summary' in out and '300 received' in out, out
    np.testing.assert_allclose(sensor_positions(bag), [k * 1e-4 for k in range(300)])
    with Reader(bag) as reader:  # closed normally: rosbags' own metadata and summary
        assert reader.message_count == 300


def test_executable_sigkill_leaves_a_readable_bag(ros_graphs, ros_domain_id, tmp_path):
    flush_every, rate, burst = 0.25, 1000.0, 2000
    bag = tmp_path / 'bag'
    proc = RecorderProcess(bag, ros_domain_id, f'flush_every:={flush_every}')
    probe = ros_graphs(Probe)
    try:
        probe.wait_until_matched()
        probe.publish(200)
        first = probe.spin_until(lambda: probe.received() >= 200 and probe.reports[-1], 'the first 200')
        # a checkpoint that holds all of them: they are in the bag whatever happens next (it may have come
        # before the report that counted them, and no other comes while nothing new arrives)
        probe.spin_until(lambda: int(probe.reports[-1]['checkpointed']) >= int(first['messages']),
                         'a checkpoint with the first 200')
        probe.publish(burst, rate)
        last_report = probe.received()  # at most diagnostics_period (0.1 s) old
        proc.process.kill()
        proc.process.wait(timeout=WAIT_S)
    finally:
        proc.reap()
    positions = sensor_positions(bag)
    saved = positions.size
    lost = 200 + burst - saved
    print(f'SIGKILL after {200 + burst} samples at {rate:g} Hz, flush_every {flush_every} s: {saved} in the bag, '
          f'{lost} lost; the recorder had reported {last_report} received shortly before')
    np.testing.assert_allclose(positions, [k * 1e-4 for k in range(saved)])  # a prefix, no holes
    assert saved >= 200
    # the bound: flush_every seconds of messages, plus what DDS had not delivered (1 s of slack here)
    assert lost <= rate * (flush_every + 1.0)
    assert read_bag(bag).recovered is None


def test_executable_help_and_refusals(tmp_path, monkeypatch, ros_domain_id, capsys):
    result = subprocess.run(recorder_command() + ['--help'], capture_output=True, text=True, timeout=WAIT_S)
    assert result.returncode == 0 and 'usage: recorder' in result.stdout
    monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain_id))
    existing = tmp_path / 'existing'
    existing.mkdir()
    (existing / 'keep.txt').write_text('mine')
    for params, needle in (([f'bag:={existing}'], 'exists already'),
                           ([f'bag:={tmp_path / "new"}', 'flush_every:=0'], 'flush_every'),
                           ([f'bag:={tmp_path / "new"}', 'storage:=rosbag1'], 'storage'),
                           ([f'bag:={tmp_path / "new"}', 'topics:=[nope]'], 'unknown topic')):
        argv = ['recorder', '--ros-args'] + [x for p in params for x in ('-p', p)]
        assert recorder.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith('recorder: ') and needle in err and '\n' not in err, err
    assert [p.name for p in existing.iterdir()] == ['keep.txt']
    assert not (tmp_path / 'new').exists()
