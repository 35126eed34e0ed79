"""The plant node in one process, launch-free, checked through its topics and parameter services.

Each test runs on its own `rclpy.Context` initialised with its own ROS domain id (`ros_domain_id`
in conftest.py) and its own namespace, with the plant and a probe node in one executor spun on a
background thread (`ros_graph.RosGraph`). Every wait has a deadline; before spinning, the graph waits
for DDS discovery without stepping the plant. The scenes are short and free-running
(real_time_factor 0) unless the test is about the pacing, and noise-free where values matter.
"""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_control.parameters import ParameterError
from tdrive_control.nodes.stamps import stamp_ns
from tdrive_control.interfaces import (JOINT_NAMES, PLANT_COMMAND_STATUS as COMMAND_STATUS,
                                       PLANT_SIMULATION_STATUS as SIM_STATUS, TRUTH_KEYS, TRUTH_STATUS)
from tdrive_control.nodes.qos import LATCHED_STREAM_QOS, STREAM_QOS
from tdrive_sim.nodes.plant import PlantNode
from tdrive_sim.scene import load_scene
from ros_graph import WAIT_S, RosGraph
from ros_messages import level, overrides, values_of

REPO = Path(__file__).resolve().parents[1]
PERIOD_NS = 1_000_000  # rate 1000 Hz in every scene here (set: the shipped scenes run at 250 Hz)
NOMINAL_ARM = math.radians(30.0)

pytestmark = pytest.mark.timeout(60)


# A quick drive for these short runs: the calibrated speed loop takes about 2 s to bring the wheel up to
# speed, this one (proportional gain 2, integral time 50 ms) a tenth of a second.
QUICK_DRIVE = dict(speed_gain=2.0, speed_integral_time=0.05)
# The prototype scene, free-running and noise-free.
PROTOTYPE = dict(rate=1000.0, real_time_factor=0.0, sensors__noise=False, thrust_times=[0.05, 0.25],
                 thrust_values=[0.0, 85.0],
                 **QUICK_DRIVE)
# No open-loop profile: zero thrust and the drive held until the first command; the drive starts early.
COMMANDED = dict(rate=1000.0, real_time_factor=0.0, sensors__noise=False, thrust_times=[], thrust_values=[],
                 drive_start=0.05,
                 drive_ramp=0.05, **QUICK_DRIVE)


def status_of(msg: DiagnosticArray, name: str) -> DiagnosticStatus | None:
    for status in msg.status:
        if status.name == name:
            return status
    return None


class Graph(RosGraph):
    """The plant and a probe recording every topic (answering samples with `command_for`), the
    executor spun on a thread once every pairing has matched."""

    def __init__(self, domain_id: int, parameters: dict, *, command_for=None, start: bool = True):
        super().__init__(domain_id, namespace=f'/plant_test_{domain_id}')
        self.sent: list[tuple[int, float]] = []  # (stamp of the sample answered, thrust sent)
        self.command_for = command_for
        self.plant = None
        try:
            self.sensors = self.subscribe('tdrive/sensors', JointState, STREAM_QOS, callback=self._answer)
            self.truth = self.subscribe('tdrive/sim/truth', DiagnosticArray, STREAM_QOS)
            self.diagnostics = self.subscribe('/diagnostics', DiagnosticArray, 10)
            # A time source's subscription (best effort, depth 1) and a recorder's (reliable).
            self.clock_best_effort = self.subscribe('/clock', Clock, QoSProfile(
                depth=1, reliability=ReliabilityPolicy.BEST_EFFORT), key='clock best effort')
            self.clock_reliable = self.subscribe('/clock', Clock, STREAM_QOS, key='clock reliable')
            # A default-QoS publisher (reliable, depth 10), as a controller would have.
            self.thrust_pub = self.probe.create_publisher(WrenchStamped, 'tdrive/thrust_cmd', 10)
            self.plant = PlantNode(namespace=self.namespace, context=self.context,
                                   parameter_overrides=overrides(**parameters))
            if start:
                self.start()
        except BaseException:
            if self.plant is not None:
                self.plant.destroy_node()
            self.close()
            raise

    def start(self) -> None:
        """Wait until every pairing has matched (so nothing is published unheard), then spin."""
        plant = self.plant
        self.poll_graph(lambda: plant._sensors_pub.get_subscription_count() >= 1
                        and plant._truth_pub.get_subscription_count() >= 1
                        and plant._clock_pub.get_subscription_count() >= 2
                        and plant.diagnostics.publisher.get_subscription_count() >= 1
                        and self.thrust_pub.get_subscription_count() >= 1, 'the topics to match')
        self.add(plant)
        super().start()

    def _answer(self, msg: JointState) -> None:
        if self.command_for is None:
            return
        stamp = stamp_ns(msg.header.stamp)
        value = self.command_for(stamp * 1e-9)
        if value is not None:
            cmd = WrenchStamped()
            cmd.header.stamp = msg.header.stamp
            cmd.wrench.force.x = value
            self.thrust_pub.publish(cmd)
            with self.condition:
                self.sent.append((stamp, value))

    # --- waiting --------------------------------------------------------------------------------

    def wait_sim_time(self, seconds: float) -> None:
        target = int(round(seconds * 1e9))
        self.spin_until(lambda: self.sensors and stamp_ns(self.sensors[-1].header.stamp) >= target,
                        f'sim time {seconds} s')

    def wait_diagnostics(self, predicate, what: str, timeout: float = WAIT_S) -> DiagnosticArray:
        """The first /diagnostics message (old or new) for which predicate(msg) holds."""
        return self.spin_until(lambda: next((m for m in self.diagnostics if predicate(m)), None), what, timeout)

    @staticmethod
    def poll_graph(predicate, what: str, timeout: float = WAIT_S) -> None:
        """Wait for DDS discovery without spinning (nothing may be stepped before it)."""
        deadline = time.monotonic() + timeout
        pause = threading.Event()
        while not predicate():
            assert time.monotonic() < deadline, f'timed out after {timeout} s waiting for {what}'
            pause.wait(0.01)


def os_threads() -> int:
    return len(list(Path('/proc/self/task').iterdir()))


_first_graph_done: list[bool] = []
"""Set once the first graph of the process has closed: the RMW and logging start a few threads once per
process; after that, every test's graphs must give back all the threads they started."""


@pytest.fixture
def no_os_threads_left():
    """After the test's graphs closed (this fixture is torn down after `ros_graphs`): no OS thread left
    beyond those the process had before the test (and, after the first graph, the RMW's own)."""
    tasks = Path('/proc/self/task')
    before = os_threads() if tasks.is_dir() else 0
    yield
    if not tasks.is_dir():
        return
    if not _first_graph_done:
        _first_graph_done.append(True)
        return
    # a shut-down context's DDS threads exit on their own schedule: give them up to 2 s to go
    deadline = time.monotonic() + 2.0
    while os_threads() > before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert os_threads() <= before, f'OS threads left behind (executor, DDS): {os_threads()} after, {before} before'


@pytest.fixture
def graphs(no_os_threads_left, ros_graphs):
    """Make Graphs on this test's domain; all closed at the end, and nothing may be left running."""
    return lambda parameters, **kwargs: ros_graphs(Graph, parameters, **kwargs)


# --- the sensor stream, /clock and the truth --------------------------------------------------------

def test_a_late_reader_gets_the_truth_and_the_clock_from_the_first_sample(graphs):
    """The truth and /clock writers are transient-local: a recorder that discovers them after the plant
    started stepping (the plant waits for its sensor readers, not for these) still records every
    message - on one CI run a recorder subscribed to the truth 200 ms late and lost the first 200."""
    graph = graphs(dict(PROTOTYPE, duration=0.3))
    clocks = 30   # every 10 ms of the 300 samples (the last is one of them)
    graph.spin_until(lambda: len(graph.truth) >= 300 and len(graph.clock_reliable) >= clocks, 'every message')
    late_truth: list[DiagnosticArray] = []
    late_clock: list[Clock] = []
    node = Node('late_recorder', namespace=graph.namespace, context=graph.context)
    node.create_subscription(DiagnosticArray, 'tdrive/sim/truth', late_truth.append, LATCHED_STREAM_QOS)
    node.create_subscription(Clock, '/clock', late_clock.append,
                             QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    graph.executor.add_node(node)
    try:
        graph.spin_until(lambda: len(late_truth) >= 300 and len(late_clock) >= clocks,
                         'the history for the late reader')
    finally:
        graph.executor.remove_node(node)
        node.destroy_node()
    assert [stamp_ns(m.header.stamp) for m in late_truth] == [stamp_ns(m.header.stamp) for m in graph.truth]
    assert stamp_ns(late_truth[0].header.stamp) == PERIOD_NS
    assert [stamp_ns(m.clock) for m in late_clock] == [stamp_ns(m.clock) for m in graph.clock_reliable]


def test_sensors_stream_every_sample_with_sim_time_stamps_and_clock(graphs):
    graph = graphs(dict(PROTOTYPE, duration=1.2))
    finished = graph.wait_diagnostics(
        lambda m: (s := status_of(m, SIM_STATUS)) is not None and values_of(s)['state'] == 'finished',
        'the plant to report that it finished')
    assert 'finished' in status_of(finished, SIM_STATUS).message
    assert 'stepping stopped' in status_of(finished, SIM_STATUS).message
    graph.spin_until(lambda: len(graph.sensors) >= 1200, 'all 1200 samples')

    samples = list(graph.sensors)
    assert len(samples) == 1200, 'one sample per control period up to duration, none after'
    stamps = [stamp_ns(m.header.stamp) for m in samples]
    assert stamps[0] == PERIOD_NS
    assert all(b - a == PERIOD_NS for a, b in zip(stamps, stamps[1:])), 'stamps step by exactly one period'
    for msg in samples:
        assert list(msg.name) == list(JOINT_NAMES)
        assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 5
        # NaN where a channel has no such quantity: position of all but preload, velocity of axial
        # and wheel, effort of preload
        assert [math.isnan(v) for v in msg.position] == [False, False, False, False, True]
        assert [math.isnan(v) for v in msg.velocity] == [False, False, True, True, True]
        assert [math.isnan(v) for v in msg.effort] == [True, True, True, True, False]

    def channel(msg, array, joint):
        return getattr(msg, array)[JOINT_NAMES.index(joint)]

    early = [m for m in samples if stamp_ns(m.header.stamp) <= 50 * PERIOD_NS]     # no thrust yet
    late = [m for m in samples if stamp_ns(m.header.stamp) >= 1150 * PERIOD_NS]    # rolling
    assert all(channel(m, 'position', 'embedment') == 0.0 and channel(m, 'effort', 'preload') == 0.0
               for m in early), 'no embedment and no preload before contact'
    assert all(channel(m, 'position', 'embedment') > 1e-4 and channel(m, 'effort', 'preload') > 10.0
               for m in late), 'embedment (m) and preload (N) after contact'
    assert all(channel(m, 'position', 'embedment') < 0.02 for m in late), 'embedment in metres, not mm'
    for m in late:
        arm = channel(m, 'position', 'arm')
        assert abs(arm - NOMINAL_ARM) < 0.1, f'arm angle {arm} rad, far from the nominal {NOMINAL_ARM} rad'
        axial_speed, wheel_speed = channel(m, 'velocity', 'axial'), channel(m, 'velocity', 'wheel')
        assert 1e-3 < axial_speed < 0.05, f'axial speed {axial_speed} m/s'
        assert 0.05 < wheel_speed < 1.0, f'wheel speed {wheel_speed} rad/s'
        surface_speed = wheel_speed * 0.025  # wheel_radius
        assert abs(axial_speed / surface_speed - 1.0) < 0.3, 'rolling: axial speed ~ wheel surface speed'
    assert channel(early[-1], 'position', 'arm') < channel(late[-1], 'position', 'arm'), 'the arm swings out'

    # /clock: sim time, increasing, up to the last sample; served to best-effort and reliable readers.
    for clocks in (graph.clock_best_effort, graph.clock_reliable):
        assert clocks, 'no /clock received'
        ticks = [stamp_ns(c.clock) for c in clocks]
        assert all(b > a for a, b in zip(ticks, ticks[1:]))
    reliable = [stamp_ns(c.clock) for c in graph.clock_reliable]
    every = round(0.01 / (PERIOD_NS * 1e-9))  # the default clock_period, 10 ms, in steps
    assert reliable == [s for s in stamps if (s // PERIOD_NS) % every == 0 or s == stamps[-1]], \
        'a reliable /clock reader sees every clock_period of sample time and the last sample'
    assert stamp_ns(graph.clock_best_effort[-1].clock) == stamps[-1]


def test_plant_steps_only_once_its_sensor_and_truth_readers_have_matched(graphs):
    # the probe reads the sensors and the truth (1 each); until a second reader of each has matched
    # the plant's writers, nothing is stepped
    graph = graphs(dict(PROTOTYPE, duration=0.2, wait_for_subscribers=2, wait_for_truth_subscribers=2,
                        graph_timeout=60.0))
    time.sleep(1.0)
    assert graph.plant._state == 'waiting for the graph' and not graph.sensors, 'stepped without the readers'
    graph.probe.create_subscription(JointState, 'tdrive/sensors', lambda msg: None, STREAM_QOS)
    time.sleep(0.5)
    assert graph.plant._state == 'waiting for the graph' and not graph.sensors, 'stepped without a truth reader'
    graph.probe.create_subscription(DiagnosticArray, 'tdrive/sim/truth', lambda msg: None, STREAM_QOS)
    graph.spin_until(lambda: len(graph.sensors) >= 200, 'the plant to step once its readers have matched')


def test_plant_steps_anyway_after_graph_timeout_and_says_what_was_missing(graphs):
    # 3 sensor readers never match (the probe is the one); after 0.5 s of wall time it steps regardless
    started = time.monotonic()  # before the plant: its deadline is later
    graph = graphs(dict(PROTOTYPE, duration=0.2, wait_for_subscribers=3, graph_timeout=0.5))
    graph.spin_until(lambda: len(graph.sensors) >= 1, 'the plant to step after its graph_timeout', timeout=10.0)
    assert time.monotonic() - started >= 0.5, 'stepped before graph_timeout without its readers'
    graph.spin_until(lambda: len(graph.sensors) >= 200, 'every sample')
    assert graph.plant._state != 'waiting for the graph'


def test_truth_follows_the_regimes_in_order_with_the_sample_stamps(graphs):
    graph = graphs(dict(PROTOTYPE, duration=1.0))
    graph.spin_until(lambda: len(graph.truth) >= 1000, 'all 1000 truth samples')
    truth = list(graph.truth)
    assert [stamp_ns(m.header.stamp) for m in truth] == [stamp_ns(m.header.stamp) for m in graph.sensors]
    regimes = []
    for msg in truth:
        assert len(msg.status) == 1
        status = msg.status[0]
        assert status.name == TRUTH_STATUS
        values = values_of(status)
        assert list(values) == list(TRUTH_KEYS)
        assert values['torque_saturated'] in ('true', 'false')
        float(values['preload']), float(values['thrust'])  # numbers, written so they read back
        stage = int(values['stage'])
        assert {'unloaded': 1, 'static': 2, 'sliding': 3, 'transitional_rolling': 5}.get(
            status.message, stage) == stage and stage in range(1, 7)
        if not regimes or regimes[-1] != status.message:
            regimes.append(status.message)
    assert regimes[:2] == ['unloaded', 'static'], regimes
    assert 'unloaded' not in regimes[1:], regimes
    assert set(regimes) <= {'unloaded', 'static', 'sliding', 'steady_rolling', 'transitional_rolling'}
    assert regimes[-1] == 'steady_rolling', regimes
    # the thrust in the truth follows the open-loop profile (85 N from 0.25 s, a 20 ms lag)
    assert float(values_of(truth[-1].status[0])['thrust']) == pytest.approx(85.0, abs=0.5)
    assert float(values_of(truth[20].status[0])['thrust']) < 1.0


# --- thrust commands ------------------------------------------------------------------------------

def test_bad_thrust_commands_are_rejected_or_clamped_and_reported(graphs):
    phases = [(0.3, 50.0), (0.45, math.nan), (0.6, math.inf), (0.7, -math.inf), (0.85, 500.0), (0.95, -10.0)]

    def command_for(t):
        for end, value in phases:
            if t < end:
                return value
        return None  # silent from 0.95 s; command_timeout is longer than the rest of the run

    graph = graphs(dict(COMMANDED, duration=1.0, command_timeout=5.0), command_for=command_for)
    warned = graph.wait_diagnostics(
        lambda m: (s := status_of(m, COMMAND_STATUS)) is not None and level(s) == 1 and 'rejected' in s.message,
        'a WARN about rejected commands')
    assert 'not finite' in status_of(warned, COMMAND_STATUS).message
    graph.wait_diagnostics(
        lambda m: (s := status_of(m, COMMAND_STATUS)) is not None and level(s) == 1 and 'clamped' in s.message,
        'a WARN about clamped commands')
    final = graph.wait_diagnostics(
        lambda m: values_of(status_of(m, SIM_STATUS))['state'] == 'finished', 'the plant to finish')
    counts = values_of(status_of(final, COMMAND_STATUS))
    sent = [value for _, value in graph.sent]
    assert int(counts['received']) == len(sent)
    assert int(counts['rejected']) == sum(not math.isfinite(v) for v in sent) > 0
    assert int(counts['clamped']) == sum(math.isfinite(v) and not 0.0 <= v <= 120.0 for v in sent) > 0
    assert counts['stale'] == 'false'

    def thrust_at(t):
        target = int(round(t * 1e9))
        msg = next(m for m in graph.truth if stamp_ns(m.header.stamp) >= target)
        return float(values_of(msg.status[0])['thrust'])

    assert thrust_at(0.29) == pytest.approx(50.0, abs=0.1)
    assert thrust_at(0.44) == pytest.approx(50.0, abs=0.1), 'a NaN command must not move the thrust'
    assert thrust_at(0.69) == pytest.approx(50.0, abs=0.1), '+inf and -inf must not move the thrust'
    assert thrust_at(0.84) == pytest.approx(120.0, abs=0.5), '500 N is clamped to thrust_max'
    assert thrust_at(0.99) == pytest.approx(0.0, abs=0.5), '-10 N is clamped to 0'


def test_stale_commands_stop_the_drive_and_report_error_until_commands_return(graphs):
    # no commands before 0.3 s (drive held although drive_start is 0.05 s), commands to 0.7 s,
    # silence to 0.9 s (stale from 0.8 s at command_timeout 0.1 s), commands again to the end
    def command_for(t):
        return 85.0 if 0.3 <= t < 0.7 or t >= 0.9 else None

    graph = graphs(dict(COMMANDED, duration=1.1, command_timeout=0.1), command_for=command_for)
    error = graph.wait_diagnostics(
        lambda m: (s := status_of(m, COMMAND_STATUS)) is not None and level(s) == 2, 'an ERROR for stale commands')
    values = values_of(status_of(error, COMMAND_STATUS))
    assert values['stale'] == 'true' and values['drive_held'] == 'true'
    assert 'stale' in status_of(error, COMMAND_STATUS).message
    last_before_gap = max(stamp for stamp, _ in graph.sent if stamp < 800 * PERIOD_NS) * 1e-9
    reported_at = float(values_of(status_of(error, SIM_STATUS))['sim_time_s'])
    # reported as soon as the timeout has passed in sim time (the command itself reaches the plant a
    # few free-running steps after the sample it answers)
    assert reported_at <= last_before_gap + 0.1 + 0.01, 'stale is reported within the timeout (sim time)'
    assert 0.1 < float(values['command_age_s']) <= 0.1 + 0.0015
    assert float(values['last_command_stamp_s']) == pytest.approx(last_before_gap, abs=1e-6), 'where commands stopped'
    graph.wait_diagnostics(
        lambda m: float(values_of(status_of(m, SIM_STATUS))['sim_time_s']) > 0.9
        and level(status_of(m, COMMAND_STATUS)) == 0, 'an OK once commands are back')
    graph.wait_sim_time(1.1)

    def wheel_speed(t):
        target = int(round(t * 1e9))
        msg = next(m for m in graph.sensors if stamp_ns(m.header.stamp) >= target)
        return msg.velocity[JOINT_NAMES.index('wheel')]

    def thrust(t):
        target = int(round(t * 1e9))
        msg = next(m for m in graph.truth if stamp_ns(m.header.stamp) >= target)
        return float(values_of(msg.status[0])['thrust'])

    assert all(wheel_speed(t) == 0.0 for t in (0.1, 0.2, 0.29)), 'drive held until the first command'
    assert thrust(0.29) == 0.0, 'zero thrust until the first command'
    assert wheel_speed(0.69) > 0.1, 'the drive runs while commands arrive'
    assert abs(wheel_speed(0.89)) < 0.01, 'the drive stops while commands are stale'
    assert thrust(0.89) == pytest.approx(85.0, abs=0.1), 'the last good thrust is held'
    assert wheel_speed(1.09) > 0.1, 'the drive resumes when commands return'
    warned = [m for m in graph.diagnostics if 'waiting for the first command' in status_of(m, COMMAND_STATUS).message]
    assert all(level(status_of(m, COMMAND_STATUS)) == 1 for m in warned)


# --- parameters -----------------------------------------------------------------------------------

def test_parameter_sets_are_validated_and_read_only_parameters_stay(graphs):
    graph = graphs(dict(PROTOTYPE, duration=0.05))
    result = graph.set_parameter(graph.plant, Parameter('real_time_factor', value=5000.0))
    assert not result.successful
    assert result.reason.startswith('real_time_factor:') and '[0, 1000]' in result.reason, result.reason
    assert graph.get_parameter(graph.plant, 'real_time_factor').double_value == 0.0, 'the old value is kept'

    result = graph.set_parameter(graph.plant, Parameter('command_timeout', value='soon'))
    assert not result.successful and result.reason.startswith('command_timeout:'), result.reason
    assert graph.get_parameter(graph.plant, 'command_timeout').double_value == pytest.approx(0.1)

    result = graph.set_parameter(graph.plant, Parameter('command_timeout', value=2))  # an integer for a double
    assert result.successful, result.reason
    value = graph.get_parameter(graph.plant, 'command_timeout')
    assert value.type == ParameterType.PARAMETER_DOUBLE and value.double_value == 2.0

    result = graph.set_parameter(graph.plant, Parameter('load', value=30.0))
    assert not result.successful and 'read-only' in result.reason and 'load' in result.reason, result.reason
    assert graph.get_parameter(graph.plant, 'load').double_value == 60.0

    described = graph.call(graph.plant, DescribeParameters, 'describe_parameters',
                           DescribeParameters.Request(names=['load', 'real_time_factor', 'thrust_times',
                                                             'integrator', 'step_count'])).descriptors
    load, rtf, times, integrator, steps = described
    assert load.read_only and not rtf.read_only
    assert load.type == ParameterType.PARAMETER_DOUBLE and '[N]' in load.description
    assert (load.floating_point_range[0].from_value, load.floating_point_range[0].to_value) == (0.0, 1e5)
    assert times.type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert integrator.type == ParameterType.PARAMETER_STRING and 'RK45' in integrator.additional_constraints
    assert (steps.integer_range[0].from_value, steps.integer_range[0].to_value) == (0, 10)
    assert list(graph.get_parameter(graph.plant, 'thrust_times').double_array_value) == [0.05, 0.25]


def test_start_up_overrides_are_validated_like_a_scene(ros_domain_id):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        with pytest.raises(ParameterError, match=r'^load: must be in \[0, 100000\] N, got -5.0$'):
            PlantNode(context=context, parameter_overrides=overrides(load=-5.0))
        with pytest.raises(ParameterError, match='thrust_values: must have as many entries as thrust_times'):
            PlantNode(context=context, parameter_overrides=overrides(thrust_times=[0.1], thrust_values=[]))
        node = PlantNode(context=context, parameter_overrides=overrides(load=60, real_time_factor=0))
        try:
            assert node.get_parameter('load').type_ == Parameter.Type.DOUBLE and node.plant.load == 60.0
            assert node.get_parameter('real_time_factor').value == 0.0
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        context.destroy()


def test_params_file_loads_the_scene_as_tdrive_sim_does(ros_domain_id):
    path = REPO / 'config' / 'scenes' / 'prototype.yaml'
    context = rclpy.Context()
    rclpy.init(args=['plant', '--ros-args', '--params-file', str(path), '-p', 'real_time_factor:=0.0'],
               context=context, domain_id=ros_domain_id)
    try:
        node = PlantNode(context=context)
        try:
            scene = load_scene('prototype', ['real_time_factor=0.0'])
            assert (node.plant, node.run, node.node_params, node.sensor_params) == \
                (scene.plant, scene.run, scene.plant_node, scene.sensors)
            assert node.node_params.real_time_factor == 0.0 and node.loop.node is node.node_params
            assert node.get_parameter('duration').value == 26.0  # the scene's, not the default 30 s
            assert list(node.get_parameter('thrust_values').value) == [0.0, 85.0]
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        context.destroy()


def test_params_file_with_integers_for_doubles_and_empty_lists(ros_domain_id, tmp_path):
    path = tmp_path / 'scene.yaml'
    path.write_text('plant:\n  ros__parameters:\n    duration: 2\n    load: 60\n    thrust_times: [0, 1]\n'
                    '    thrust_values: [0, 85]\n    sensors:\n      preload_noise: 1\n')
    empty = tmp_path / 'empty.yaml'
    empty.write_text('plant:\n  ros__parameters:\n    thrust_times: []\n    thrust_values: []\n')
    for params_file, expected in ((path, ((0.0, 1.0), (0.0, 85.0))), (empty, ((), ()))):
        context = rclpy.Context()
        rclpy.init(args=['plant', '--ros-args', '--params-file', str(params_file)], context=context,
                   domain_id=ros_domain_id)
        try:
            node = PlantNode(context=context)
            try:
                assert (node.run.thrust_times, node.run.thrust_values) == expected
                for name in ('thrust_times', 'thrust_values'):
                    assert node.get_parameter(name).type_ == Parameter.Type.DOUBLE_ARRAY
                if params_file == path:
                    assert node.get_parameter('duration').type_ == Parameter.Type.DOUBLE
                    assert (node.run.duration, node.plant.load, node.sensor_params.preload_noise) == (2.0, 60.0, 1.0)
            finally:
                node.destroy_node()
        finally:
            rclpy.shutdown(context=context)
            context.destroy()


def test_executable_help_and_bad_parameters(tmp_path):
    command = [sys.executable, '-m', 'tdrive_sim.nodes.plant']
    shown = subprocess.run(command + ['--help'], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert shown.returncode == 0 and '--ros-args --params-file' in shown.stdout
    bad = subprocess.run(command + ['--ros-args', '--params-file', str(REPO / 'config/scenes/prototype.yaml'),
                                    '-p', 'load:=-5.0'], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1] == 'plant: load: must be in [0, 100000] N, got -5.0'
    assert 'Traceback' not in bad.stderr


# --- pacing -----------------------------------------------------------------------------------------

def test_real_time_factor_paces_the_steps_on_the_steady_clock(graphs):
    graph = graphs(dict(PROTOTYPE, duration=10.0, real_time_factor=1.0, rate=200.0))
    graph.spin_until(lambda: len(graph.sensors) >= 10, 'the first samples')
    started, count = time.monotonic(), len(graph.sensors)
    graph.spin_until(lambda: len(graph.sensors) >= count + 200, '200 samples at 200 Hz')
    elapsed = time.monotonic() - started
    assert 0.85 <= elapsed <= 1.35, f'200 steps at 200 Hz and real_time_factor 1 took {elapsed:.2f} s'
    result = graph.set_parameter(graph.plant, Parameter('real_time_factor', value=0.0))
    assert result.successful, result.reason
    count = len(graph.sensors)
    started = time.monotonic()
    graph.spin_until(lambda: len(graph.sensors) >= count + 400, 'free running after real_time_factor 0', timeout=10.0)
    assert time.monotonic() - started < 1.5, 'real_time_factor 0 runs faster than real time'
