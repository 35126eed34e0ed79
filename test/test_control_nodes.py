"""The stage detector and the preload controller nodes in one process, launch-free.

Each test has its own `rclpy.Context` on its own ROS domain (`ros_domain_id` in conftest.py) and
namespace, and one executor (the nodes' own: EventsExecutor) holding the node under test and a
probe node that publishes JointState samples and records what comes back. The executor is spun in
the test's thread until a condition holds or a deadline passes (`Graph.spin_until`); there are no
sleeps. Outputs are checked against the pure code fed the same inputs, so a node that misreads a
joint, drops or duplicates a sample, loses state or ignores a parameter fails.
"""
from __future__ import annotations

import dataclasses
import math
import os
import threading
import time

import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_control.controller import ControlInput, ControllerParams, ControlStatus, PreloadController
from tdrive_control.detector import DECISION_FEATURES, DetectorParams, Reading, StageDetector
from tdrive_control.interfaces import IDENTIFICATION_KEYS
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.regimes import Regime
from tdrive_control.nodes import preload_controller, stage_detector
from tdrive_control.nodes.preload_controller import PreloadControllerNode
from tdrive_control.nodes.qos import LATCHED_STREAM_QOS, STREAM_QOS
from tdrive_control.nodes.stamps import stamp_ns, stamp_seconds, time_from_ns
from tdrive_control.nodes.ros_executor import make_executor
from tdrive_control.nodes.stage_detector import DetectorNodeParams, StageDetectorNode
from tdrive_control.parameters import ParameterError, declarations
from ros_graph import RosGraph
from ros_messages import level, values_of

pytestmark = pytest.mark.timeout(60)

WAIT_S = 20.0            # bound of any wait (the machine is shared); a pass takes far less
CHUNK = 25               # samples published before waiting for their answers (< the depth of 50)
PERIOD_NS = 1_000_000    # 1 kHz sample stamps
START_NS = 1_000_000_000
JOINTS = ('axial', 'wheel', 'arm', 'embedment', 'preload')
NOMINAL_ARM = math.radians(30.0)
R = DetectorParams().wheel_radius
CONTACT = HertzContact(e_star=DetectorParams().contact_modulus, radius=R)


# --- samples ----------------------------------------------------------------------------------------

@dataclasses.dataclass
class Sample:
    """One sensor sample, as the plant would publish it (SI units)."""

    stamp_ns: int
    x: float = 0.0
    v: float = 0.0
    omega: float = 0.0
    arm: float = NOMINAL_ARM
    preload: float = 0.0
    embedment: float | None = None
    order: tuple[str, ...] = JOINTS

    def __post_init__(self):
        if self.embedment is None:
            self.embedment = float(CONTACT.depth(self.preload)) if self.preload > 0 else 0.0

    @property
    def stamp(self) -> Time:
        return time_from_ns(self.stamp_ns)

    @property
    def seconds(self) -> float:
        return stamp_seconds(self.stamp)

    def msg(self) -> JointState:
        nan = math.nan
        channels = {  # (position, velocity, effort), NaN where a joint has no such quantity
            'axial': (self.x, self.v, nan), 'wheel': (0.0, self.omega, nan), 'arm': (self.arm, nan, nan),
            'embedment': (self.embedment, nan, nan), 'preload': (nan, nan, self.preload)}
        msg = JointState(name=list(self.order))
        msg.header.stamp = self.stamp
        msg.position = [channels[n][0] for n in self.order]
        msg.velocity = [channels[n][1] for n in self.order]
        msg.effort = [channels[n][2] for n in self.order]
        return msg

    def reading(self) -> Reading:
        return Reading(self.seconds, self.v, self.omega, self.arm, self.embedment, self.preload)

    def control_input(self, regime: Regime) -> ControlInput:
        return ControlInput(self.seconds, regime, self.x, self.v, self.arm, self.embedment, self.preload)


def phase(start: int, count: int, **kwargs) -> list[Sample]:
    """`count` samples at 1 kHz from sample index `start`; the axial position follows the speed."""
    v = kwargs.get('v', 0.0)
    return [Sample(START_NS + (start + i) * PERIOD_NS, x=v * (start + i) * 1e-3, **kwargs) for i in range(count)]


OK, WARN, ERROR = 0, 1, 2


def regime_msg(stamp_ns_: int, regime: Regime) -> DiagnosticArray:
    msg = DiagnosticArray(status=[DiagnosticStatus(name='tdrive/regime', message=regime.value, hardware_id='tdrive',
                                                   values=[KeyValue(key='stage', value=str(regime.paper_stages[0]))])])
    msg.header.stamp = time_from_ns(stamp_ns_)
    return msg


# --- the graph --------------------------------------------------------------------------------------

class Graph(RosGraph):
    """The probe publishes sensor samples (and regimes and /clock for a controller) and keeps the
    regimes, commands and diagnostics that come back."""

    def __init__(self, domain_id: int):
        super().__init__(domain_id, namespace=f'/control_test_{domain_id}')
        self.sensors_pub = self.probe.create_publisher(JointState, 'tdrive/sensors', STREAM_QOS)
        self.regime_pub = None
        self.clock_pub = None
        self.regimes: list[DiagnosticArray] = []
        self.thrusts = self.subscribe('tdrive/thrust_cmd', WrenchStamped, STREAM_QOS)
        self.diagnostics = self.subscribe('/diagnostics', DiagnosticArray, 10)

    # nodes under test
    def detector(self, **overrides) -> StageDetectorNode:
        node = self.add(StageDetectorNode(namespace=self.namespace, context=self.context,
                                          parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()]))
        self.regimes = self.subscribe('tdrive/regime', DiagnosticArray, STREAM_QOS)
        self.spin_until(lambda: self.sensors_pub.get_subscription_count() >= 1
                        and node._regime_pub.get_subscription_count() >= 1, 'the topics to match')
        return node

    def controller(self, *, feed_regimes: bool = True, **overrides) -> PreloadControllerNode:
        overrides.setdefault('use_sim_time', True)  # no /clock yet: ROS time 0, so nothing is stale
        node = self.add(PreloadControllerNode(namespace=self.namespace, context=self.context,
                                              parameter_overrides=[Parameter(k, value=v)
                                                                   for k, v in overrides.items()]))
        if feed_regimes:
            # the controller's regime reader is transient-local: so must its feeder be
            self.regime_pub = self.probe.create_publisher(DiagnosticArray, 'tdrive/regime', LATCHED_STREAM_QOS)
        self.clock_pub = self.probe.create_publisher(Clock, '/clock', 1)
        self.spin_until(lambda: self.sensors_pub.get_subscription_count() >= 1
                        and node._thrust_pub.get_subscription_count() >= 1
                        and (self.regime_pub is None or self.regime_pub.get_subscription_count() >= 1)
                        and self.clock_pub.get_subscription_count() >= 1, 'the topics to match')
        return node

    # feeding
    def send(self, samples: list[Sample], outputs: list) -> None:
        """Publish samples in chunks; after each, wait until `outputs` has grown by one per sample."""
        start = len(outputs)
        for i in range(0, len(samples), CHUNK):
            for sample in samples[i:i + CHUNK]:
                self.sensors_pub.publish(sample.msg())
            target = start + min(i + CHUNK, len(samples))
            self.spin_until(lambda: len(outputs) >= target, f'{target - start} answers')

    def send_regimes(self, node: PreloadControllerNode, items: list[tuple[int, Regime]]) -> None:
        """Publish regimes and wait until the controller has taken them all."""
        target = node.regimes.received + len(items)
        for i in range(0, len(items), CHUNK):
            for stamp, regime in items[i:i + CHUNK]:
                self.regime_pub.publish(regime_msg(stamp, regime))
            done = node.regimes.received + len(items[i:i + CHUNK])
            self.spin_until(lambda: node.regimes.received >= min(done, target), 'the regimes to arrive')


@pytest.fixture
def graph(ros_graphs) -> Graph:
    """A Graph for this test; closed at the end, and nothing may be left running."""
    return ros_graphs(Graph)


# --- the stage detector -------------------------------------------------------------------------------

DETECTOR_STATUS = 'stage_detector: sensors'
CONTROLLER_INPUT = 'preload_controller: sensors'
CONTROLLER_STATUS = 'preload_controller: thrust command'


def check_regime_messages(received: list[DiagnosticArray], samples: list[Sample]) -> None:
    """One message per sample, with its stamp, as the pure detector classifies the same readings."""
    reference = StageDetector(DetectorParams())
    check_regime_messages_against(received, samples, [reference.update(s.reading()) for s in samples])


def check_regime_messages_against(received: list[DiagnosticArray], samples: list[Sample], detections,
                                  features: tuple[str, ...] = IDENTIFICATION_KEYS) -> None:
    assert [stamp_ns(m.header.stamp) for m in received] == [s.stamp_ns for s in samples]
    for msg, expected in zip(received, detections):
        assert len(msg.status) == 1
        status = msg.status[0]
        assert (status.name, status.hardware_id) == ('tdrive/regime', 'tdrive')
        assert status.message == expected.regime.value
        values = values_of(status)
        assert list(values) == ['stage', 'confidence', *(features or expected.features)]
        assert int(values['stage']) == expected.stage
        assert float(values['confidence']) == expected.confidence
        assert level(status) == (WARN if expected.confidence < 0.6 else OK)
        for key in features or expected.features:
            assert float(values[key]) == expected.features[key], key  # repr: reads back exactly


def test_detector_classifies_every_sample_with_its_stamp(graph):
    graph.detector()
    shuffled = ('preload', 'embedment', 'wheel', 'arm', 'axial')  # by name, not by index
    unloaded = phase(0, 40)
    static = phase(40, 40, preload=30.0)
    rolling = phase(80, 60, v=0.01, omega=0.01 / R, preload=30.0, order=shuffled)
    slip = phase(140, 60, omega=0.2 / R, preload=30.0)   # the wheel spins, the tube stands
    samples = unloaded + static + rolling + slip
    graph.send(samples, graph.regimes)
    # a sentinel: anything extra for the samples above would have arrived before its answer
    sentinel = phase(200, 1, omega=0.2 / R, preload=30.0)
    graph.send(sentinel, graph.regimes)
    assert len(graph.regimes) == len(samples) + 1, 'exactly one regime per sample'
    check_regime_messages(graph.regimes, samples + sentinel)

    def last(of: list[Sample]) -> tuple[str, str]:
        msg = graph.regimes[samples.index(of[-1])]
        return msg.status[0].message, values_of(msg.status[0])['stage']

    # the clear-cut cases, by name and paper stage
    assert last(unloaded) == ('unloaded', '1')
    assert last(static) == ('static', '2')
    assert last(rolling) == ('steady_rolling', '4')
    assert last(slip) == ('sliding', '3')


def test_a_control_node_takes_samples_only_once_its_output_has_its_readers(graph):
    """wait_for_subscribers: no sensor subscription (so the plant would not step) until that many
    readers matched the answering output; read-only; after graph_timeout it takes them anyway."""
    node = graph.add(StageDetectorNode(namespace=graph.namespace, context=graph.context,
                                       parameter_overrides=[Parameter('wait_for_subscribers', value=2)]))
    graph.regimes = graph.subscribe('tdrive/regime', DiagnosticArray, STREAM_QOS)
    graph.spin_until(lambda: node._regime_pub.get_subscription_count() >= 1, 'the first regime reader')
    time.sleep(0.5)
    assert graph.sensors_pub.get_subscription_count() == 0, 'took samples with 1 of 2 regime readers'
    graph.subscribe('tdrive/regime', DiagnosticArray, STREAM_QOS, key='second regime reader')
    graph.spin_until(lambda: graph.sensors_pub.get_subscription_count() >= 1, 'the sensors once 2 readers matched')
    result = graph.set_parameter(node, Parameter('wait_for_subscribers', value=0))
    assert not result.successful and 'read-only' in result.reason, result.reason
    samples = phase(0, 20)
    graph.send(samples, graph.regimes)
    check_regime_messages(graph.regimes, samples)

    # nobody reads the thrust but the probe: 3 readers never match, and after 0.3 s it answers anyway
    controller = graph.add(PreloadControllerNode(namespace=graph.namespace, context=graph.context,
                                                 parameter_overrides=[Parameter('wait_for_subscribers', value=3),
                                                                      Parameter('graph_timeout', value=0.3),
                                                                      Parameter('use_sim_time', value=True)]))
    graph.spin_until(lambda: controller._sensors_sub is not None, 'the controller to give up waiting', timeout=5.0)
    assert controller._thrust_pub.get_subscription_count() == 1


def test_detector_publishes_the_decision_features_on_request(graph):
    graph.detector(features='decision')
    samples = phase(0, 20, preload=30.0) + phase(20, 20, v=0.01, omega=0.01 / R, preload=30.0)
    graph.send(samples, graph.regimes)
    reference = StageDetector(DetectorParams())
    check_regime_messages_against(graph.regimes, samples, [reference.update(s.reading()) for s in samples],
                                  features=DECISION_FEATURES + IDENTIFICATION_KEYS)


def test_detector_publishes_every_feature_on_request_and_rejects_an_unknown_set(graph):
    node = graph.detector(features='all')
    samples = phase(0, 20, preload=30.0) + phase(20, 20, v=0.01, omega=0.01 / R, preload=30.0)
    graph.send(samples, graph.regimes)
    reference = StageDetector(DetectorParams())
    detections = [reference.update(s.reading()) for s in samples]
    assert len(detections[-1].features) > len(DECISION_FEATURES)
    check_regime_messages_against(graph.regimes, samples, detections, features=())
    result = graph.set_parameter(node, Parameter('features', value='some'))
    assert not result.successful
    assert 'features' in result.reason and all(name in result.reason for name in ('identification', 'decision', 'all'))
    assert node.get_parameter('features').value == 'all', 'a rejected value keeps the old one'


def test_detector_skips_malformed_samples_and_reports_them(graph):
    node = graph.detector()
    good = phase(0, 30, v=0.01, omega=0.01 / R, preload=30.0)
    no_preload = Sample(good[9].stamp_ns + 1, preload=30.0, order=('axial', 'wheel', 'arm', 'embedment'))
    nan_wheel = Sample(good[14].stamp_ns + 1, omega=math.nan, preload=30.0)
    short = Sample(good[19].stamp_ns + 1, preload=30.0).msg()
    short.effort = list(short.effort)[:4]   # five names, four efforts: the preload has none
    inf_preload = Sample(good[24].stamp_ns + 1, preload=math.inf)
    twice = Sample(good[27].stamp_ns + 1, preload=30.0).msg()
    twice.name = ['axial', 'wheel', 'arm', 'embedment', 'axial']

    def publish(item) -> None:
        graph.sensors_pub.publish(item if isinstance(item, JointState) else item.msg())

    sequence = (good[:10] + [no_preload] + good[10:15] + [nan_wheel] + good[15:20] + [short] + good[20:25]
                + [inf_preload] + good[25:28] + [twice] + good[28:])
    for i in range(0, len(sequence), CHUNK):
        for item in sequence[i:i + CHUNK]:
            publish(item)
        answered = sum(1 for item in sequence[:i + CHUNK] if item in good)
        graph.spin_until(lambda: len(graph.regimes) >= answered, f'{answered} regimes')
    graph.send(phase(30, 1, v=0.01, omega=0.01 / R, preload=30.0), graph.regimes)  # sentinel
    # no regime for the malformed samples, and the detector's state is untouched by them
    check_regime_messages(graph.regimes, good + phase(30, 1, v=0.01, omega=0.01 / R, preload=30.0))
    assert (node.skipped, node.classified) == (5, 31)

    first = graph.diagnostic(DETECTOR_STATUS, lambda s: values_of(s)['skipped'] == '1',
                             'the first skip reported at once')
    assert level(first) == WARN and "no joint 'preload'" in first.message
    final = graph.diagnostic(DETECTOR_STATUS, lambda s: values_of(s)['skipped'] == '5', 'all 5 skips reported')
    assert level(final) >= WARN
    assert 'named more than once' in values_of(final)['last_skip']
    assert values_of(final)['classified'] == '31'
    reasons = {values_of(s)['last_skip'] for m in graph.diagnostics for s in m.status if s.name == DETECTOR_STATUS}
    assert any("no joint 'preload'" in r for r in reasons)

    # input stale on the wall clock once samples stop (stale_timeout 0.1 s), and back with the next
    stale = graph.diagnostic(DETECTOR_STATUS, lambda s: values_of(s)['stale'] == 'true' and
                             values_of(s)['received'] == '36', 'stale input reported')
    assert level(stale) == ERROR and 'stale' in stale.message
    graph.send(phase(31, 1, v=0.01, omega=0.01 / R, preload=30.0), graph.regimes)
    back = graph.diagnostic(DETECTOR_STATUS, lambda s: values_of(s)['stale'] == 'false' and
                            values_of(s)['received'] == '37', 'input back, reported at once')
    assert level(back) != ERROR


def test_detector_reports_an_incompatible_sensor_publisher(graph):
    graph.detector()
    best_effort = graph.probe.create_publisher(JointState, 'tdrive/sensors',
                                               QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    status = graph.diagnostic(DETECTOR_STATUS, lambda s: values_of(s)['incompatible_qos'] != '0',
                              'the QoS mismatch reported')
    assert level(status) >= WARN and 'incompatible QoS' in status.message
    graph.probe.destroy_publisher(best_effort)


# --- the preload controller ---------------------------------------------------------------------------

def check_thrusts(received: list[WrenchStamped], samples: list[Sample], expected: list[float], thrust_max: float):
    assert [stamp_ns(m.header.stamp) for m in received] == [s.stamp_ns for s in samples]
    for msg, want in zip(received, expected):
        assert msg.header.frame_id == 'tdrive_preload'
        force, torque = msg.wrench.force, msg.wrench.torque
        assert math.isfinite(force.x) and 0.0 <= force.x <= thrust_max
        assert (force.y, force.z, torque.x, torque.y, torque.z) == (0.0,) * 5
        assert force.x == want


def test_controller_answers_every_sample_with_the_regime_of_its_stamp(graph):
    node = graph.controller()
    samples = phase(0, 60, preload=0.0)   # static, loaded by nothing yet: preload below target
    graph.send_regimes(node, [(s.stamp_ns, Regime.STATIC) for s in samples])
    graph.send(samples, graph.thrusts)

    reference = PreloadController(ControllerParams())
    expected = [reference.update(s.control_input(Regime.STATIC)).thrust for s in samples]
    check_thrusts(graph.thrusts, samples, expected, ControllerParams().thrust_max)
    thrusts = [m.wrench.force.x for m in graph.thrusts]
    assert all(b > a for a, b in zip(thrusts, thrusts[1:])), 'thrust rises while the preload is below target'
    assert node.regimes.matched == len(samples) and node.regimes.latest == 0

    # Samples whose regime has not arrived: the latest regime at or before their stamp is used
    # (unloaded here, not the newer 'sliding' published for a later stamp), and counted.
    later = phase(60, 10, preload=0.0)
    graph.send_regimes(node, [(later[0].stamp_ns - 500_000, Regime.UNLOADED),
                              (later[-1].stamp_ns + 10 * PERIOD_NS, Regime.SLIDING)])
    graph.send(later, graph.thrusts)
    expected += [reference.update(s.control_input(Regime.UNLOADED)).thrust for s in later]
    check_thrusts(graph.thrusts, samples + later, expected, ControllerParams().thrust_max)
    assert node.regimes.latest == len(later)
    status = graph.diagnostic(CONTROLLER_STATUS, lambda s: values_of(s)['regime_latest'] == '10',
                              'the fallback counted on /diagnostics')
    assert values_of(status)['regime_matched'] == '60'


def test_controller_pairing_previous_answers_with_the_regime_of_the_sample_before(graph):
    """regime_pairing previous (what a lockstep run sets): sample k gets the regime of sample k - 1 even
    when its own has arrived, the first sample the default; with regime_wait it waits for that one."""
    node = graph.controller(regime_pairing='previous', regime_wait=0.5)
    samples = phase(0, 40, preload=0.0)
    regimes = [Regime.STATIC if i % 10 < 5 else Regime.SLIDING for i in range(len(samples))]
    graph.send_regimes(node, [(s.stamp_ns, r) for s, r in zip(samples, regimes)])
    graph.send(samples, graph.thrusts)

    reference = PreloadController(ControllerParams())
    used = [Regime.UNLOADED] + regimes[:-1]
    expected = [reference.update(s.control_input(r)).thrust for s, r in zip(samples, used)]
    check_thrusts(graph.thrusts, samples, expected, ControllerParams().thrust_max)
    assert (node.regimes.matched, node.regimes.latest, node.regimes.none) == (len(samples) - 1, 0, 1)
    own = PreloadController(ControllerParams())
    assert [own.update(s.control_input(r)).thrust for s, r in zip(samples, regimes)] != expected


def test_controller_holds_the_last_thrust_on_bad_input_and_reports_it(graph):
    node = graph.controller(feed_regimes=False)   # no detector: controls as 'unloaded' (engaging)
    samples = phase(0, 10, preload=5.0)
    graph.send(samples, graph.thrusts)
    held = graph.thrusts[-1].wrench.force.x
    assert held > 0.0

    # a NaN preload: the held thrust, published for that very sample, reported with the reason
    nan = Sample(samples[-1].stamp_ns + PERIOD_NS, preload=math.nan)
    graph.send([nan], graph.thrusts)
    assert stamp_ns(graph.thrusts[-1].header.stamp) == nan.stamp_ns
    assert graph.thrusts[-1].wrench.force.x == held
    status = graph.diagnostic(CONTROLLER_STATUS, lambda s: 'held' in s.message, 'the hold reported')
    assert level(status) == WARN and 'non-finite' in status.message
    inputs = graph.diagnostic(CONTROLLER_INPUT, lambda s: values_of(s)['bad_samples'] == '1', 'the bad sample')
    assert level(inputs) >= WARN and 'preload effort is nan' in inputs.message

    # a sample without the arm joint, and an arm angle the model cannot invert (alpha < 0: the pure
    # controller holds with the reason): both held, never a crash or a NaN
    no_arm = Sample(nan.stamp_ns + PERIOD_NS, preload=5.0, order=('axial', 'wheel', 'embedment', 'preload'))
    bad_arm = Sample(no_arm.stamp_ns + PERIOD_NS, preload=5.0, arm=0.2)
    graph.send([no_arm, bad_arm], graph.thrusts)
    assert [m.wrench.force.x for m in graph.thrusts[-2:]] == [held, held]
    outside = graph.diagnostic(CONTROLLER_STATUS, lambda s: 'outside the model' in s.message, 'the hold reported')
    assert level(outside) >= WARN and 'alpha' in outside.message

    # good input again: control resumes where the pure controller, fed the same, is
    resumed = Sample(bad_arm.stamp_ns + PERIOD_NS, preload=15.0)
    graph.send([resumed], graph.thrusts)
    assert not node.last_command.status.held
    reference = PreloadController(ControllerParams())
    expected = []
    for sample in samples + [nan, no_arm, bad_arm, resumed]:
        regime_input = sample.control_input(Regime.UNLOADED)
        if sample is no_arm:
            regime_input = dataclasses.replace(regime_input, arm_angle=math.nan)
        try:
            expected.append(reference.update(regime_input).thrust)
        except ValueError:
            expected.append(reference.thrust)
    check_thrusts(graph.thrusts, samples + [nan, no_arm, bad_arm, resumed], expected, 120.0)
    assert expected[-1] != held

    # a stale reading, in ROS time (sim time from /clock): held, ERROR
    clock = Clock()
    clock.clock = Time(sec=100)
    graph.clock_pub.publish(clock)
    graph.spin_until(lambda: node.get_clock().now().nanoseconds >= 100 * 1_000_000_000, 'sim time 100 s')
    thrust = graph.thrusts[-1].wrench.force.x
    old = Sample(resumed.stamp_ns + PERIOD_NS, preload=5.0)
    graph.send([old], graph.thrusts)
    assert graph.thrusts[-1].wrench.force.x == thrust
    assert node.last_command.status is ControlStatus.HELD_STALE
    stale = graph.diagnostic(CONTROLLER_STATUS, lambda s: 'stale reading' in s.message, 'the stale reading')
    assert level(stale) == ERROR

    # no samples for stale_timeout (0.05 s) of wall time: the watchdog reports stale input
    watchdog = graph.diagnostic(CONTROLLER_INPUT, lambda s: values_of(s)['stale'] == 'true', 'the watchdog')
    assert level(watchdog) == ERROR
    assert len(graph.thrusts) == 15, 'one command per sample, bad ones included'


# --- parameters ---------------------------------------------------------------------------------------

def test_parameters_are_declared_with_their_descriptors(graph):
    detector, controller = graph.detector(), graph.controller(feed_regimes=False)
    for node, classes in ((detector, (DetectorParams, DetectorNodeParams)), (controller, (ControllerParams,))):
        for cls in classes:
            for name, decl in declarations(cls).items():
                descriptor = node.describe_parameter(name)
                assert not descriptor.dynamic_typing and not descriptor.read_only, name
                if decl.kind is str:  # a choice: no numeric range, the choices in the description
                    assert descriptor.type == ParameterType.PARAMETER_STRING, name
                    assert not descriptor.floating_point_range and all(c in descriptor.description
                                                                       for c in decl.choices), name
                elif decl.kind is bool:
                    assert descriptor.type == ParameterType.PARAMETER_BOOL, name
                    assert not descriptor.floating_point_range and not descriptor.integer_range, name
                elif decl.kind is tuple:  # a list of numbers: ROS ranges are for scalars, so it is in words
                    assert descriptor.type == ParameterType.PARAMETER_DOUBLE_ARRAY, name
                    assert not descriptor.floating_point_range, name
                else:
                    assert descriptor.type == ParameterType.PARAMETER_DOUBLE, name
                    assert len(descriptor.floating_point_range) == 1, name
                    span = descriptor.floating_point_range[0]
                    assert (span.from_value, span.to_value) == (decl.low, decl.high), name
                assert decl.doc in descriptor.description and decl.describe_range() in descriptor.description
                value = node.get_parameter(name).value
                assert (list(value) if decl.kind is tuple else value) == (list(decl.default) if decl.kind is tuple
                                                                          else decl.default), name
    # and through the service, as `ros2 param describe` sees it
    described = graph.call(detector, DescribeParameters, 'describe_parameters',
                           DescribeParameters.Request(names=['contact_on'])).descriptors[0]
    assert 'preload above which the wheel is loaded [N]' in described.description
    assert described.floating_point_range[0].to_value == 1e3


def test_parameter_out_of_range_is_rejected_with_its_reason_and_the_old_value_kept(graph):
    detector, controller = graph.detector(), graph.controller(feed_regimes=False)
    cases = [
        (detector, 'contact_on', -1.0, 'contact_on: must be in [0, 1000] N'),
        (detector, 'contact_off', 0.9, 'contact_off: must not exceed contact_on'),   # check(): cross-field
        (detector, 'filter_time', 'fast', 'filter_time: must be a number'),
        (detector, 'stale_timeout', 0.0, 'stale_timeout: must be in'),
        (controller, 'feedback_gain', 1000.0, 'feedback_gain: must be in [0, 100]'),
        (controller, 'slip_boost', 2.0, 'slip_boost: must not exceed slip_boost_max'),
        (controller, 'thrust_max', -5, 'thrust_max: must be in'),
    ]
    for node, name, value, reason in cases:
        before = node.get_parameter(name).value
        result = graph.set_parameter(node, Parameter(name, value=value))
        assert not result.successful, (name, value)
        assert result.reason.startswith(reason), result.reason
        assert '\n' not in result.reason
        assert node.get_parameter(name).value == before
        assert graph.get_parameter(node, name).double_value == before
    assert detector.detector.params == DetectorParams()
    assert controller.controller.params == ControllerParams()

    # an integer for a double is accepted and stored as a double
    result = graph.set_parameter(detector, Parameter('filter_time', value=0))
    assert result.successful, result.reason
    stored = graph.get_parameter(detector, 'filter_time')
    assert (stored.type, stored.double_value) == (ParameterType.PARAMETER_DOUBLE, 0.0)
    assert detector.detector.params.filter_time == 0.0


def test_bad_start_up_parameters_raise_a_one_line_reason(graph):
    with pytest.raises(ParameterError, match=r'^dwell_time: must be in \[0, 1\] s, got 5\.0$'):
        StageDetectorNode(namespace=graph.namespace, context=graph.context,
                          parameter_overrides=[Parameter('dwell_time', value=5.0)])
    with pytest.raises(ParameterError, match=r'^slip_boost: must not exceed slip_boost_max'):
        PreloadControllerNode(namespace=graph.namespace, context=graph.context,
                              parameter_overrides=[Parameter('slip_boost', value=5.0)])
    node = graph.detector(dwell_time=0, stale_timeout=2)   # integers for doubles: accepted
    assert node.get_parameter('dwell_time').type_ == Parameter.Type.DOUBLE
    assert (node.detector.params.dwell_time, node.stale_timeout) == (0.0, 2.0)


def test_a_gain_change_takes_effect_at_run_time_and_the_controller_keeps_its_state(graph):
    node = graph.controller(thrust_rate_max=1000000)   # int for a double; the rate limit out of the way
    params = ControllerParams(thrust_rate_max=1e6)
    before, after = phase(0, 30, preload=20.0), phase(30, 30, preload=20.0)
    graph.send_regimes(node, [(s.stamp_ns, Regime.STATIC) for s in before + after])
    graph.send(before, graph.thrusts)
    result = graph.set_parameter(node, Parameter('feedback_gain', value=3))   # int for a double
    assert result.successful, result.reason
    graph.send(after, graph.thrusts)

    changed = PreloadController(params)
    expected = [changed.update(s.control_input(Regime.STATIC)).thrust for s in before]
    changed.set_params(dataclasses.replace(params, feedback_gain=3.0))
    expected += [changed.update(s.control_input(Regime.STATIC)).thrust for s in after]
    check_thrusts(graph.thrusts, before + after, expected, params.thrust_max)

    unchanged = PreloadController(params)
    no_change = [unchanged.update(s.control_input(Regime.STATIC)).thrust for s in before + after]
    restarted = PreloadController(dataclasses.replace(params, feedback_gain=3.0))
    fresh = [restarted.update(s.control_input(Regime.STATIC)).thrust for s in after]
    received = [m.wrench.force.x for m in graph.thrusts[len(before):]]
    assert received != no_change[len(before):], 'the new gain shows in the output'
    assert received != fresh, 'the controller went on with its state (integral, thrust, last stamp)'


def test_a_threshold_change_takes_effect_in_the_detector_at_run_time(graph):
    node = graph.detector(features='decision')
    # the preload steps from 30 N to 35 N with the change: the filtered features show whether the
    # detector went on with its state or started afresh
    before, after = phase(0, 20, preload=30.0), phase(20, 20, preload=35.0)
    graph.send(before, graph.regimes)
    assert graph.regimes[-1].status[0].message == 'static'
    assert graph.set_parameter(node, Parameter('contact_on', value=50.0)).successful
    assert graph.set_parameter(node, Parameter('contact_off', value=40.0)).successful   # 35 N is now below contact
    graph.send(after, graph.regimes)

    reference = StageDetector(DetectorParams())
    expected = [reference.update(s.reading()) for s in before]
    reference.params = dataclasses.replace(reference.params, contact_on=50.0, contact_off=40.0)
    expected += [reference.update(s.reading()) for s in after]
    check_regime_messages_against(graph.regimes, before + after, expected, DECISION_FEATURES + IDENTIFICATION_KEYS)
    assert graph.regimes[-1].status[0].message == 'unloaded'
    afresh = StageDetector(reference.params)
    restarted = [afresh.update(s.reading()).features['preload'] for s in after]
    assert [float(values_of(m.status[0])['preload']) for m in graph.regimes[len(before):]] != restarted


# --- the executables ----------------------------------------------------------------------------------

@pytest.mark.parametrize('module', [stage_detector, preload_controller])
def test_main_help_and_bad_parameters(module, capsys, monkeypatch, ros_domain_id):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain_id))
    name = module.NODE_NAME
    with pytest.raises(SystemExit) as exit_info:
        module.main([name, '--help', '--ros-args', '-p', 'use_sim_time:=true'])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith(f'usage: {name}')

    bad = 'contact_on:=-1' if module is stage_detector else 'feedback_gain:=1000.0'
    assert module.main([name, '--ros-args', '-p', bad]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'Traceback' not in err, err
    assert err.startswith(f'{name}: {bad.split(":=")[0]}: must be in'), err
    assert not rclpy.ok(), 'the default context is shut down again'


def test_main_spins_and_stops_on_an_external_shutdown(monkeypatch, ros_domain_id):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain_id))
    namespace = f'/control_test_main_{ros_domain_id}_{os.getpid()}'
    outcome: list = []
    # A daemon: should main() never spin properly, the test fails instead of hanging on it (a
    # shutdown from another thread hangs an EventsExecutor that is in a plain spin()).
    runner = threading.Thread(target=lambda: outcome.append(stage_detector.main(
        ['stage_detector', '--ros-args', '-r', f'__ns:={namespace}'])), name='main', daemon=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    watcher = Node('watcher', namespace=namespace, context=context)
    diagnostics: list = []
    watcher.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    executor = make_executor(context)
    executor.add_node(watcher)
    spinning = False
    try:
        runner.start()
        deadline = time.monotonic() + WAIT_S
        # the periodic /diagnostics (a timer) proves the node spins with its timers alive
        while not any(s.name == DETECTOR_STATUS for m in diagnostics for s in m.status):
            assert time.monotonic() < deadline, 'no /diagnostics from the running node: its timers do not fire'
            executor.spin_once(timeout_sec=0.05)
        spinning = True
        rclpy.shutdown()   # the default context main() runs on, as a signal handler would
        runner.join(WAIT_S)
        assert not runner.is_alive(), 'main() did not return after the shutdown'
        assert outcome == [0]
    finally:
        if runner.is_alive() and spinning:
            rclpy.try_shutdown()
            runner.join(5)
        executor.shutdown()
        watcher.destroy_node()
        rclpy.shutdown(context=context)
        context.destroy()
