"""Faults of the stack: what each node does when a peer dies, goes silent or sends nonsense.

1. The controller killed (SIGKILL) mid-run, the plant and the controller being the installed
   executables: the plant holds the last thrust, stops the drive, reports ERROR on /diagnostics within
   its command_timeout (of sim time), and resumes when a controller is started again.
2. Sensor dropout (in process): the controller and the detector, fed by the probe, then not: both
   report stale input on /diagnostics (wall-clock watchdog), the controller sends nothing, and holds its
   thrust when a stale reading (sim time) comes; fresh samples clear it.
3. NaN, +inf, -inf and out-of-range thrust commands sent to the plant (in process, lockstep, the probe
   being the controller): rejected or clamped, counted and reported; nothing non-finite reaches the
   state, the sensors or the truth.
4. Parameters set out of range (and of a wrong type, read-only, against a cross-field rule) on the
   running plant, detector and controller through rclpy's parameter client: rejected with a reason that
   names the parameter, the old value kept, the nodes still running; a good value is taken.
5. The recorder killed (SIGKILL) beside a running plant: the bag is readable as it stands, by rosbags'
   standard reader, and holds a gap-free prefix of what was published, short of the end by at most
   ``flush_every`` (plus slack for a loaded machine).

Every process is reaped in a finally block; every wait is bounded; the in-process graphs have their own
context on a domain of their own.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_control.detector import DetectorParams
from tdrive_control.model.contact import HertzContact
from tdrive_control.nodes.preload_controller import PreloadControllerNode
from tdrive_control.nodes.stage_detector import StageDetectorNode
from tdrive_sim.bag import read_bag
from tdrive_control.interfaces import PLANT_COMMAND_STATUS as COMMAND_STATUS, PLANT_SIMULATION_STATUS as SIM_STATUS
from tdrive_sim.nodes.plant import PlantNode
from tdrive_sim.orchestrate import Stack
from tdrive_sim.scene import load_scene, resolve_scene
from tdrive_control.nodes.stamps import stamp_ns, time_from_ns
from ros_graph import RosGraph, pid_gone, stack_alive
from ros_messages import joint, level, overrides, values_of

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]

START_S = 90.0          # bound for processes to start and discover each other on a loaded machine
WAIT_S = 60.0           # bound of any other wait
RATE_HZ = 1000.0
"""The rate of every run here (the shipped scenes run at 250 Hz; these timings are sized for 1 kHz)."""
PERIOD_NS = 1_000_000
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
OK, WARN, ERROR = 0, 1, 2
NAN = math.nan


# --- helpers ------------------------------------------------------------------------------------------

MEANINGFUL = (('axial', 'position'), ('axial', 'velocity'), ('wheel', 'position'), ('wheel', 'velocity'),
              ('arm', 'position'), ('embedment', 'position'), ('preload', 'effort'))
"""The sensor channels that carry a value (the other entries of the JointState arrays are NaN by design)."""


@pytest.fixture
def probe(reserved_domain, ros_graphs) -> RosGraph:
    """A probe graph on this test's reserved domain; closed at the end, nothing left running."""
    return ros_graphs(domain_id=reserved_domain, wait_s=WAIT_S)


def write_params(path: Path, plant: dict, **sections) -> Path:
    """The prototype scene with `plant` overrides and other nodes' sections, as a ROS params file."""
    document = yaml.safe_load(resolve_scene('prototype').read_text())
    document['plant']['ros__parameters'].update({'rate': RATE_HZ, **plant})
    for node, values in sections.items():
        document[node] = {'ros__parameters': values}
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    load_scene(str(path))
    return path


def kill(child) -> int:
    """SIGKILL a stack child (its whole session) and reap it; its exit status."""
    child.killed = True
    with contextlib.suppress(ProcessLookupError):
        os.killpg(child.process.pid, signal.SIGKILL)
    return child.process.wait(timeout=WAIT_S)


# --- 1. the controller killed mid-run --------------------------------------------------------------

def test_controller_killed_plant_holds_stops_reports_and_resumes(probe, tmp_path):
    rtf, timeout = 0.25, 0.1   # a quarter of real time: a loaded machine keeps the pace; timeout of sim time
    params = write_params(tmp_path / 'params.yaml', {
        'duration': 600.0, 'thrust_times': [], 'thrust_values': [], 'drive_start': 0.2, 'drive_ramp': 0.1,
        'real_time_factor': rtf, 'command_timeout': timeout, 'wait_for_subscribers': 2,   # controller, probe
        'graph_timeout': START_S, 'sensors': {'noise': False}},
        preload_controller={'use_sim_time': True})
    scene = load_scene(str(params))
    omega_drive = scene.plant.drive_speed / scene.plant.wheel_radius
    sensors = probe.got.setdefault('tdrive/sensors', [])
    probe.subscribe('tdrive/sensors', JointState, PROBE_QOS)
    probe.subscribe('tdrive/sim/truth', DiagnosticArray, PROBE_QOS)
    probe.subscribe('tdrive/thrust_cmd', WrenchStamped, PROBE_QOS)
    probe.subscribe('/diagnostics', DiagnosticArray, 100)
    thrusts, truths = probe.got['tdrive/thrust_cmd'], probe.got['tdrive/sim/truth']
    stack = Stack(probe.domain_id, tmp_path / 'logs')
    alive = stack_alive(stack)
    first = None
    try:
        first = stack.start('preload_controller', ['--params-file', str(params)])
        plant = stack.start('plant', ['--params-file', str(params)])

        def omega(msg):
            return joint(msg, 'wheel', 'velocity')

        def rolling(since: int = 0, count: int = 20) -> bool:
            """The carriage moves at the drive speed (the wheel rolls, loaded: not merely spinning)."""
            recent = sensors[max(since, len(sensors) - count):]
            return len(recent) >= count and all(joint(m, 'axial', 'velocity') > 0.8 * scene.plant.drive_speed
                                                and omega(m) > 0.8 * omega_drive for m in recent)

        # running: the controller's commands drive the plant and the wheel rolls at the drive speed; the
        # probe hears the commands too (its reader may match the controller after the plant's did)
        probe.spin_until(lambda: rolling() and len(thrusts) >= 5,
                         lambda: 'the carriage to move '
                                 f'(sim {stamp_ns(sensors[-1].header.stamp) * 1e-9 if sensors else 0:.3f} s)',
                         START_S, alive)
        before = probe.statuses(COMMAND_STATUS)
        assert before and level(before[-1][1]) == OK and values_of(before[-1][1])['stale'] == 'false', before[-1:]
        stale_events = int(values_of(before[-1][1])['stale_events'])

        # --- SIGKILL the controller ---
        reports_at_kill = len(probe.got['/diagnostics'])
        assert kill(first) == -signal.SIGKILL
        kill_wall = time.monotonic()
        index, error = probe.spin_until(
            lambda: next(((i, s) for i, s in probe.statuses(COMMAND_STATUS, reports_at_kill) if level(s) == ERROR),
                         None),
            'the plant to report the stale command as ERROR', WAIT_S, alive)
        report_wall = time.monotonic()
        sent_before_kill = len(thrusts)
        values = values_of(error)
        simulation = next(s for s in probe.got['/diagnostics'][index].status if s.name == SIM_STATUS)
        # the last command the plant took, by the stamp of the sample it answered: one the controller sent
        # (the same double) if the probe heard it; what was in flight when the controller died may have
        # reached the plant and not the probe, or the probe and not the plant - a few samples either way
        last_stamp, last_thrust = float(values['last_command_stamp_s']), float(values['last_command_N'])
        heard = {round(stamp_ns(t.header.stamp) * 1e-6): t.wrench.force.x for t in thrusts}
        last_ms, newest_ms = round(last_stamp * 1e3), max(heard)
        if last_ms in heard:
            assert heard[last_ms] == last_thrust, (last_thrust, heard[last_ms])
        assert abs(last_ms - newest_ms) <= 5, (last_ms, newest_ms)
        assert values['stale'] == 'true' and values['drive_held'] == 'true' and 'stale' in error.message
        assert int(values['stale_events']) == stale_events + 1
        # within its command_timeout of sim time: the command's age when reported is the timeout plus at
        # most a step (stale means older than the timeout)
        age = float(values['command_age_s'])
        assert timeout < age <= timeout + 2.5e-3, f'reported stale at a command age of {age} s'
        # the plant holds that command, exactly
        assert float(values['applied_thrust_N']) == last_thrust
        # reported at once: the sim time of the report is the last command's (it answers the sample of
        # its stamp, and arrives within a step or two) plus the timeout
        reported_at = float(values_of(simulation)['sim_time_s'])
        assert last_stamp + timeout < reported_at <= last_stamp + timeout + 3e-3, (reported_at, last_stamp)
        assert report_wall - kill_wall < (timeout / rtf) + 30.0   # bounded in wall time too

        # --- the drive stops: the wheel comes to rest; the thrust settles at the held command ---
        stale_at = probe.spin_until(
            lambda: next((i for i, m in enumerate(sensors) if stamp_ns(m.header.stamp) * 1e-9 > last_stamp + timeout),
                         None), 'the samples after the timeout', WAIT_S, alive)
        probe.spin_until(lambda: len(sensors) > stale_at + 50 and all(abs(omega(m)) < 0.05 * omega_drive
                                                                      for m in sensors[-50:]),
                         lambda: f'the wheel to stop (omega {omega(sensors[-1]):.4f} rad/s)', WAIT_S, alive)
        stopped_by = stamp_ns(sensors[-50].header.stamp) * 1e-9 - stamp_ns(sensors[stale_at].header.stamp) * 1e-9
        assert stopped_by < 2.0, f'the wheel took {stopped_by:.2f} s of sim time to stop'
        held = [float(values_of(m.status[0])['thrust']) for m in truths[-50:]]
        assert all(abs(f - last_thrust) < 0.05 for f in held), f'thrust not held at {last_thrust} N: {held[-3:]}'
        for m in sensors[stale_at:]:
            assert all(math.isfinite(joint(m, *channel)) for channel in MEANINGFUL)
        assert len(thrusts) == sent_before_kill, 'commands after the controller died'

        # --- a controller again: the plant resumes the drive ---
        reports_at_restart = len(probe.got['/diagnostics'])
        resumed_from = len(sensors)
        second = stack.start('preload_controller', ['--params-file', str(params)])
        probe.spin_until(lambda: any(level(s) == OK and values_of(s)['stale'] == 'false'
                                     and values_of(s)['drive_held'] == 'false'
                                     for _i, s in probe.statuses(COMMAND_STATUS, reports_at_restart)),
                         'the plant to report the commands back (OK, drive released)', START_S, alive)
        probe.spin_until(lambda: rolling(resumed_from), 'the carriage to move again', WAIT_S, alive)
        probe.spin_until(lambda: len(thrusts) > sent_before_kill, 'the new controller\'s commands', WAIT_S, alive)
        codes = stack.stop_all(grace=10.0)
        assert codes['plant'] == 0 and codes['preload_controller'] == 0, codes
        assert second.stop_signals == ['SIGINT']
    finally:
        stack.stop_all(grace=10.0)
        if first is not None and first.process.poll() is None:
            kill(first)
    assert first.returncode == -signal.SIGKILL
    assert all(pid_gone(p) for p in (first.process.pid, plant.process.pid, second.process.pid))


# --- 2. sensor dropout -------------------------------------------------------------------------------

CONTACT = HertzContact(e_star=DetectorParams().contact_modulus, radius=DetectorParams().wheel_radius)


def sample(k: int, x0: float = 0.0, v: float = 0.005, preload: float = 30.0) -> JointState:
    """Sample k (stamp k ms) of steady rolling at v with the given preload."""
    msg = JointState(name=['axial', 'wheel', 'arm', 'embedment', 'preload'])
    msg.header.stamp = time_from_ns(k * PERIOD_NS)
    msg.position = [x0 + v * k * 1e-3, v / 0.025 * k * 1e-3, math.radians(30.0), float(CONTACT.depth(preload)), NAN]
    msg.velocity = [v, v / 0.025, NAN, NAN, NAN]
    msg.effort = [NAN, NAN, NAN, NAN, preload]
    return msg


def test_sensor_dropout_controller_holds_and_reports_stale(probe):
    ns = '/dropout'
    # stale after 1 s (wall for the input watchdog, sim time for a reading): a loaded machine may pause
    # the feeding loop for a moment without that counting as a dropout (at 0.5 s this test failed in one
    # of eight suite runs on 2 shared cores)
    stale = overrides(use_sim_time=True, stale_timeout=1.0)
    controller = probe.add(PreloadControllerNode(namespace=ns, context=probe.context, parameter_overrides=stale))
    detector = probe.add(StageDetectorNode(namespace=ns, context=probe.context, parameter_overrides=stale))
    node = probe.probe
    sensors_pub = node.create_publisher(JointState, f'{ns}/tdrive/sensors', PROBE_QOS)
    clock_pub = node.create_publisher(Clock, '/clock', 10)
    probe.subscribe(f'{ns}/tdrive/thrust_cmd', WrenchStamped, PROBE_QOS)
    probe.subscribe(f'{ns}/tdrive/regime', DiagnosticArray, PROBE_QOS)
    probe.subscribe('/diagnostics', DiagnosticArray, 100)
    thrusts, regimes = probe.got[f'{ns}/tdrive/thrust_cmd'], probe.got[f'{ns}/tdrive/regime']
    probe.spin_until(lambda: sensors_pub.get_subscription_count() >= 2 and clock_pub.get_subscription_count() >= 2
                     and controller._thrust_pub.get_subscription_count() >= 1
                     and detector._regime_pub.get_subscription_count() >= 2, 'the topics to match')
    c_stale, d_stale = controller.stale_timeout, detector.stale_timeout

    sent_at = [0.0]   # monotonic time of the last sample published: no node can have it earlier

    def feed(ks):
        for i in range(0, len(ks), 25):   # chunks within the queues' depth, each answered before the next
            for k in ks[i:i + 25]:
                clock_pub.publish(Clock(clock=time_from_ns(k * PERIOD_NS)))
                sensors_pub.publish(sample(k))
            sent_at[0] = time.monotonic()
            target = ks[min(i + 24, len(ks) - 1)] * PERIOD_NS
            probe.spin_until(lambda: thrusts and stamp_ns(thrusts[-1].header.stamp) >= target
                             and regimes and stamp_ns(regimes[-1].header.stamp) >= target, 'the answers')

    def fed_ok(name):
        return any(level(s) == OK and values_of(s)['received'] != '0' for _i, s in probe.statuses(name))

    # fed until both report their input OK (they report every second of wall time)
    k = 0
    deadline = time.monotonic() + WAIT_S
    while not (fed_ok('preload_controller: sensors') and fed_ok('stage_detector: sensors')):
        assert time.monotonic() < deadline, 'no OK report of the sensor input while fed'
        feed(list(range(k + 1, k + 26)))
        k += 25
    fed = k
    assert [stamp_ns(t.header.stamp) for t in thrusts] == [j * PERIOD_NS for j in range(1, fed + 1)]
    held_thrust = thrusts[-1].wrench.force.x
    assert math.isfinite(held_thrust) and held_thrust > 0.0
    for name in ('preload_controller: sensors', 'stage_detector: sensors'):
        assert all(values_of(s)['stale'] == 'false' for _i, s in probe.statuses(name))

    # --- the input stops: both report stale (ERROR), after their stale_timeout of wall time ---
    reports = len(probe.got['/diagnostics'])
    stopped = sent_at[0]
    found = {}
    for name, timeout in (('preload_controller: sensors', c_stale), ('stage_detector: sensors', d_stale)):
        status = probe.spin_until(
            lambda: next((s for _i, s in probe.statuses(name, reports) if level(s) == ERROR), None),
            f'{name} to report stale input')
        found[name] = (status, time.monotonic() - stopped)
        values = values_of(status)
        assert values['stale'] == 'true' and 'stale' in status.message and int(values['stale_events']) == 1
        assert float(values['input_age_s']) > timeout, values
    # not early: nothing was stale before its stale_timeout had passed
    for name, timeout in (('preload_controller: sensors', c_stale), ('stage_detector: sensors', d_stale)):
        assert found[name][1] > timeout, found[name]
        assert found[name][1] < timeout + 20.0, f'{name} took {found[name][1]:.2f} s to report stale'
    probe.spin_for(max(c_stale, d_stale) * 3)   # the dropout goes on
    # the controller holds: nothing is sent while nothing arrives
    assert len(thrusts) == fed
    command = probe.statuses('preload_controller: thrust command')[-1][1]
    assert float(values_of(command)['thrust_N']) == held_thrust

    # --- a stale reading (sim time moved on, the sample is old): the last thrust, held, ERROR ---
    reports = len(probe.got['/diagnostics'])
    now_k = fed + 2000   # sim time 2 s on: the next sample is older than stale_timeout (1 s)
    clock_pub.publish(Clock(clock=time_from_ns(now_k * PERIOD_NS)))
    probe.spin_until(lambda: controller.get_clock().now().nanoseconds == now_k * PERIOD_NS, 'the clock to move on')
    sensors_pub.publish(sample(fed + 1))
    probe.spin_until(lambda: len(thrusts) == fed + 1, 'the answer to the stale reading')
    assert thrusts[-1].wrench.force.x == held_thrust
    assert stamp_ns(thrusts[-1].header.stamp) == (fed + 1) * PERIOD_NS
    status = probe.spin_until(lambda: next((s for _i, s in probe.statuses('preload_controller: thrust command', reports)
                                            if level(s) == ERROR), None), 'the controller to report the held command')
    assert 'held: stale reading' in status.message, status.message

    # --- fresh samples again: answered, stale cleared ---
    reports = len(probe.got['/diagnostics'])
    feed(list(range(now_k + 1, now_k + 101)))
    assert len(thrusts) == fed + 101
    for name in ('preload_controller: sensors', 'stage_detector: sensors'):
        probe.spin_until(lambda: any(level(s) == OK and values_of(s)['stale'] == 'false'
                                     for _i, s in probe.statuses(name, reports)), f'{name} back to OK')
    command = probe.spin_until(lambda: next((s for _i, s in probe.statuses('preload_controller: thrust command',
                                                                           reports)
                                             if 'held' not in values_of(s)['status']), None), 'commands not held')
    assert level(command) < ERROR
    assert all(math.isfinite(t.wrench.force.x) for t in thrusts)


# --- 3. non-finite and out-of-range thrust commands -------------------------------------------------

def test_bad_thrust_commands_rejected_or_clamped_nothing_non_finite(probe):
    ns = '/badthrust'
    good, timeout = 45.0, 0.2
    # the probe's answer to sample k (stamped k ms); every other sample is answered with `good`
    answers = {40: [NAN],                 # non-finite, alone: rejected; the plant steps on without it
               60: [math.inf, good],      # rejected, then a good one for the same sample
               80: [-math.inf, good],
               100: [-10.0],              # out of range: clamped (to 0), applied
               120: [1e6],                # clamped to thrust_max
               140: [120.5],
               160: [NAN]}
    rejected = sum(1 for values in answers.values() for v in values if not math.isfinite(v))
    clamped = 3
    plant = probe.add(PlantNode(namespace=ns, context=probe.context, parameter_overrides=overrides(
        rate=RATE_HZ, duration=0.25, thrust_times=[], thrust_values=[], drive_start=0.05, drive_ramp=0.05,
        lockstep=True,
        real_time_factor=0.0, command_timeout=timeout, wait_for_subscribers=1)))
    thrust_max = plant.plant.thrust_max
    applied: dict[int, float] = {}   # the thrust the plant held over the step that produced sample k
    thrust_pub = probe.probe.create_publisher(WrenchStamped, f'{ns}/tdrive/thrust_cmd', PROBE_QOS)

    def answer(msg: JointState) -> None:
        k = stamp_ns(msg.header.stamp) // PERIOD_NS
        applied[k] = plant.sim.thrust_command   # lockstep on one executor: the plant waits for this answer
        for value in answers.get(k, [good]):
            cmd = WrenchStamped()
            cmd.header.stamp = msg.header.stamp
            cmd.wrench.force.x = value
            thrust_pub.publish(cmd)

    probe.subscribe(f'{ns}/tdrive/sensors', JointState, PROBE_QOS, callback=answer)
    probe.subscribe(f'{ns}/tdrive/sim/truth', DiagnosticArray, PROBE_QOS)
    probe.subscribe('/diagnostics', DiagnosticArray, 100)
    sensors, truth = probe.got[f'{ns}/tdrive/sensors'], probe.got[f'{ns}/tdrive/sim/truth']
    probe.spin_until(lambda: plant._state in ('finished', 'failed'), lambda: f'the scene (state {plant._state})')
    assert plant._state == 'finished', plant.sim.failure
    n = 251
    probe.spin_until(lambda: len(sensors) >= n and len(truth) >= n, 'every sample')
    probe.spin_until(lambda: any(values_of(s)['state'] == 'finished' for _i, s in probe.statuses(SIM_STATUS)),
                     'the finished report')
    metrics = plant.loop_metrics()
    assert metrics['commands_rejected'] == rejected
    assert metrics['lockstep_timeouts'] == 2, 'the two lone non-finite answers must not step the plant'
    # what the plant held over each step: the last good command, clamped into [0, thrust_max]
    held = 0.0
    for k in range(1, n):
        finite = [v for v in answers.get(k - 1, [good]) if math.isfinite(v)]
        if finite:
            held = min(max(finite[-1], 0.0), thrust_max)
        assert applied[k] == held, f'step {k}: the plant held {applied[k]!r} N, expected {held!r} N'
    assert {applied[101], applied[121], applied[141]} == {0.0, thrust_max}
    # nothing non-finite anywhere: state, sensors, truth
    assert np.isfinite(plant.sim.state).all()
    for msg in sensors:
        assert all(math.isfinite(joint(msg, *channel)) for channel in MEANINGFUL)
    for msg in truth:
        values = values_of(msg.status[0])
        assert all(math.isfinite(float(values[key])) for key in ('position', 'velocity', 'preload', 'thrust',
                                                                 'normal_force', 'traction', 'mu', 'embedment'))
        assert 0.0 <= float(values['thrust']) <= thrust_max
    # reported: WARN naming what was rejected and what clamped; the counts in the values
    statuses = [s for _i, s in probe.statuses(COMMAND_STATUS)]
    assert any(level(s) == WARN and 'rejected' in s.message for s in statuses), [s.message for s in statuses]
    assert any(level(s) == WARN and 'clamped' in s.message for s in statuses), [s.message for s in statuses]
    final = values_of(statuses[-1])
    assert final['rejected'] == str(rejected) and final['clamped'] == str(clamped), final
    assert final['stale'] == 'false' and final['stale_events'] == '0'
    assert all(math.isfinite(float(values_of(s)['applied_thrust_N'])) for s in statuses)
    assert not any(level(s) == ERROR for _i, s in probe.statuses(SIM_STATUS))


# --- 4. parameters out of range on running nodes --------------------------------------------------------

def test_out_of_range_parameters_rejected_with_reason_old_value_kept(probe, ros_graphs):
    ns = '/params'
    plant = probe.add(PlantNode(namespace=ns, context=probe.context, parameter_overrides=overrides(
        duration=3600.0, real_time_factor=0.1, sensors__noise=False)))
    sim_time = overrides(use_sim_time=True)
    detector = probe.add(StageDetectorNode(namespace=ns, context=probe.context, parameter_overrides=sim_time))
    controller = probe.add(PreloadControllerNode(namespace=ns, context=probe.context, parameter_overrides=sim_time))
    # running: the executor spins on a thread, as the executables do; the clients are another graph
    probe.start()
    clients = ros_graphs(domain_id=probe.domain_id, wait_s=WAIT_S)

    def wait(future, what):
        clients.spin_until(lambda: probe.spin_error or future.done(), f'the answer to {what}')
        assert probe.spin_error is None, probe.spin_error
        return future.result()

    def client(node):
        made = AsyncParameterClient(clients.probe, node.get_fully_qualified_name())
        clients.spin_until(made.services_are_ready, f'parameter services of {node.get_name()}')
        return made

    def value(c, name):
        msg = wait(c.get_parameters([name]), f'get {name}').values[0]
        return {ParameterType.PARAMETER_DOUBLE: msg.double_value, ParameterType.PARAMETER_INTEGER: msg.integer_value,
                ParameterType.PARAMETER_BOOL: msg.bool_value,
                ParameterType.PARAMETER_STRING: msg.string_value}[msg.type]

    def rejected(c, node, name, new):
        old = value(c, name)
        result = wait(c.set_parameters([Parameter(name, value=new)]), f'set {name}').results[0]
        assert not result.successful, f'{node.get_name()}: {name} = {new!r} accepted'
        assert name in result.reason, f'{node.get_name()}: the reason does not name {name}: {result.reason!r}'
        kept = value(c, name)
        assert kept == old, f'{node.get_name()}: {name} changed from {old!r} to {kept!r} by a rejected set'
        return result.reason

    plant_c, detector_c, controller_c = client(plant), client(detector), client(controller)
    ticks = plant.sim.ticks
    # the plant: mutable parameters out of range / of a wrong type; a read-only one
    reason = rejected(plant_c, plant, 'real_time_factor', 5000.0)
    assert '1000' in reason, reason   # the range is given
    rejected(plant_c, plant, 'command_timeout', -1.0)
    rejected(plant_c, plant, 'command_timeout', math.nan)
    rejected(plant_c, plant, 'real_time_factor', 'fast')
    rejected(plant_c, plant, 'load', 120.0)          # read-only while running
    assert plant.node_params.real_time_factor == 0.1 and plant.node_params.command_timeout == 0.1
    # the detector and the controller: out of range, and against a cross-field rule
    rejected(detector_c, detector, 'stale_timeout', 0.0)
    rejected(detector_c, detector, 'contact_off', 5.0)   # above contact_on 0.8
    rejected(controller_c, controller, 'feedback_gain', -1.0)
    rejected(controller_c, controller, 'thrust_max', math.inf)
    reason = rejected(controller_c, controller, 'slip_boost', 5.0)   # above slip_boost_max 1.8
    assert 'slip_boost_max' in reason
    assert controller.controller.params.feedback_gain == 0.5 and detector.detector.params.contact_off == 0.4
    # a good value is taken, by the node and by its pure object
    result = wait(controller_c.set_parameters([Parameter('feedback_gain', value=0.75)]), 'set gain').results[0]
    assert result.successful, result.reason
    assert value(controller_c, 'feedback_gain') == 0.75 and controller.controller.params.feedback_gain == 0.75
    result = wait(plant_c.set_parameters([Parameter('command_timeout', value=1)]), 'set timeout').results[0]
    assert result.successful, result.reason   # an integer for a double is accepted on purpose
    assert value(plant_c, 'command_timeout') == 1.0 and plant.node_params.command_timeout == 1.0
    # and the plant kept stepping all along
    probe.spin_until(lambda: plant.sim.ticks > ticks + 10, 'the plant to step on')
    assert plant._state == 'running'
    # a sensor parameter: the reason must name it as the node has it (sensors.preload_noise)
    rejected(plant_c, plant, 'sensors.preload_noise', 1e9)


# --- 5. the recorder killed ----------------------------------------------------------------------------

def test_recorder_sigkill_leaves_a_readable_prefix(probe, tmp_path):
    flush_every = 0.25
    slack = 1.0   # wall seconds of slack on the documented bound, for a loaded, shared machine
    bag_path = tmp_path / 'bag'
    params = write_params(tmp_path / 'params.yaml', {
        'duration': 600.0, 'real_time_factor': 0.5, 'wait_for_subscribers': 2,   # recorder, probe
        'graph_timeout': START_S},
        recorder={'bag': str(bag_path), 'flush_every': flush_every, 'use_sim_time': True})
    probe.subscribe('tdrive/sensors', JointState, PROBE_QOS)
    probe.subscribe('tdrive/sim/truth', DiagnosticArray, PROBE_QOS)
    sensors, arrival = probe.got['tdrive/sensors'], probe.arrival['tdrive/sensors']
    truth = probe.got['tdrive/sim/truth']
    stack = Stack(probe.domain_id, tmp_path / 'logs')
    alive = stack_alive(stack)
    recorder = plant = None
    try:
        recorder = stack.start('recorder', ['--params-file', str(params)])
        plant = stack.start('plant', ['--params-file', str(params)])
        # two seconds of wall time (a second of sim time: 1000 samples, several checkpoints)
        probe.spin_until(lambda: len(sensors) >= 1000, lambda: f'1000 samples (have {len(sensors)})', START_S, alive)
        killed_at = time.monotonic()
        assert kill(recorder) == -signal.SIGKILL
        codes = stack.stop_all(grace=10.0)
        assert codes['plant'] == 0, codes
    finally:
        stack.stop_all(grace=10.0)
        if recorder is not None and recorder.process.poll() is None:
            kill(recorder)
    assert pid_gone(recorder.process.pid) and pid_gone(plant.process.pid)

    # rosbags' standard reader opens the bag as the last checkpoint left it: no repair
    with AnyReader([bag_path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        by_topic = {}
        for conn, _t, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    bag = read_bag(bag_path)
    assert bag.recovered is None, bag.recovered
    recorded = by_topic['/tdrive/sensors']
    m = len(recorded)
    assert m > 0 and bag.counts['/tdrive/sensors'] == m == len(bag.sensors)
    # a gap-free prefix of what the plant published: samples 1, 2, ... ms (the first step's is the first;
    # the plant waited for the recorder)
    assert [stamp_ns(s.header.stamp) for s in recorded] == [k * PERIOD_NS for k in range(1, m + 1)]
    truth_stamps = [stamp_ns(s.header.stamp) for s in by_topic['/tdrive/sim/truth']]
    assert truth_stamps == [k * PERIOD_NS for k in range(1, len(truth_stamps) + 1)]
    # field for field what the probe received of the same samples
    sent = {stamp_ns(s.header.stamp): s for s in sensors}
    common = [s for s in recorded if stamp_ns(s.header.stamp) in sent]
    assert len(common) >= 0.9 * m
    for got in common:
        msg = sent[stamp_ns(got.header.stamp)]
        for field in ('position', 'velocity', 'effort'):
            assert np.array_equal(np.asarray(getattr(got, field)), np.asarray(getattr(msg, field)), equal_nan=True)
    truths = {stamp_ns(s.header.stamp): s for s in truth}
    for got in by_topic['/tdrive/sim/truth']:
        msg = truths.get(stamp_ns(got.header.stamp))
        if msg is not None:
            assert ([(kv.key, kv.value) for kv in got.status[0].values]
                    == [(kv.key, kv.value) for kv in msg.status[0].values])
    # it lost at most flush_every (plus slack) before the kill: every sample the probe had received by
    # then (so the plant had published it) is in the bag
    due = max((stamp_ns(s.header.stamp) for s, t in zip(sensors, arrival) if t <= killed_at - flush_every - slack),
              default=0)
    assert m * PERIOD_NS >= due, \
        f'the bag ends at sample {m}; sample {due // PERIOD_NS} had arrived {flush_every + slack} s before the kill'
    assert due > 0
