"""The whole stack in ONE process: the plant, the stage detector and the preload controller nodes on
one executor, with an isolated `rclpy.Context` on a ROS domain of their own, checked through their
topics by a probe node in the same executor.

The scenes are the shipped ones (`load_scene`) made short with overrides, and run in lockstep at
`real_time_factor` 0: the plant steps only when the command answering its last sample has arrived,
so the closed loop is deterministic and nothing here depends on the speed of a loaded machine. The
executor is spun in the test's own thread until a condition holds or a generous deadline passes
(`ros_graph.RosGraph.spin_until`); there are no sleeps.

What is checked against what:
- the regimes: the truth's sequence and the detector's, by stamp, against each other;
- the controller: its commands on tdrive/thrust_cmd against the pure `PreloadController` run offline
  on the very samples the probe received (and the regime the node paired each with, which must be the
  detector's regime of the same or the previous sample); the measured preload in steady rolling against
  the model's target;
- the plant: the thrust in its ground truth against the first-order lag of exactly those commands;
  the deployment against the scene's travel.
"""
from __future__ import annotations

import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_control.controller import ControlInput, ControllerParams, PreloadController
from tdrive_control.model.regimes import Regime
from tdrive_control.nodes.preload_controller import PreloadControllerNode
from tdrive_control.nodes.stage_detector import StageDetectorNode
from tdrive_control.interfaces import PLANT_COMMAND_STATUS as COMMAND_STATUS, PLANT_SIMULATION_STATUS as SIM_STATUS
from tdrive_sim.nodes.plant import PlantNode
from tdrive_sim.scene import load_scene
from tdrive_control.nodes.stamps import stamp_ns
from ros_graph import RosGraph
from ros_messages import joint, level, values_of

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]

WAIT_S = 120.0          # bound of a whole scene's run (a loaded 2-core machine takes ~5 ms per lockstep step)
GRAPH_WAIT_S = 30.0     # bound of any other wait
PERIOD_NS = 1_000_000   # 1 kHz in every scene here (set: the shipped scenes run at 250 Hz)
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""The probe keeps 1000 per topic (as the recorder): it never loses what the nodes publish."""

# Short runs need a quick drive: the calibrated speed loop takes about 2 s to bring the wheel up to
# speed, this one (proportional gain 2, integral time 50 ms) a tenth of a second.
QUICK_DRIVE = ['speed_gain=2.0', 'speed_integral_time=0.05']
# The prototype (gravity, 60 N load, 4 mm steps), short: the drive starts at 0.6 s, the first step is
# met at about 1.95 s and the travel (12 mm) is reached on the step's face at about 3.08 s.
PROTOTYPE_SHORT = ['rate=1000.0', 'duration=3.2', 'drive_start=0.6', 'drive_ramp=0.1', 'first_step=0.02',
                   'travel=0.012',
                   'lockstep=true', 'real_time_factor=0.0', 'command_timeout=2.0', 'wait_for_subscribers=3',
                   *QUICK_DRIVE]
# One continuous tube, short travel: deployed at about 1.45 s.
CONTINUOUS_SHORT = ['rate=1000.0', 'duration=1.6', 'drive_start=0.5', 'drive_ramp=0.1', 'travel=0.004', 'lockstep=true',
                    'real_time_factor=0.0', 'command_timeout=2.0', 'wait_for_subscribers=3', 'exit_when_done=true',
                    *QUICK_DRIVE]
ORDER = (Regime.UNLOADED, Regime.STATIC, Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING)


# --- helpers ------------------------------------------------------------------------------------------

def plant_overrides(scene) -> list[Parameter]:
    """Every plant parameter of a loaded scene as a start-up override (lists typed double[])."""
    out = []
    for name, value in scene.plant_parameters().items():
        if isinstance(value, tuple):
            out.append(Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value]))
        else:
            out.append(Parameter(name, value=value))
    return out


def collapse(sequence) -> list:
    """A sequence without consecutive repeats."""
    out = []
    for item in sequence:
        if not out or out[-1] != item:
            out.append(item)
    return out


class InProcessStack(RosGraph):
    """The plant, detector and controller nodes in one graph, whose probe keeps every topic."""

    def __init__(self, domain_id: int, scene, *, namespace: str):
        super().__init__(domain_id, namespace=namespace, wait_s=GRAPH_WAIT_S)
        self.done: list[str] = []
        self.regime_used: dict[int, Regime] = {}
        self.modulus_used: dict[int, float] = {}
        try:
            self.sensors = self.subscribe('tdrive/sensors', JointState, PROBE_QOS)
            self.truth = self.subscribe('tdrive/sim/truth', DiagnosticArray, PROBE_QOS)
            self.regimes = self.subscribe('tdrive/regime', DiagnosticArray, PROBE_QOS)
            self.thrusts = self.subscribe('tdrive/thrust_cmd', WrenchStamped, PROBE_QOS)
            self.clock = self.subscribe('/clock', Clock, PROBE_QOS)
            self.diagnostics = self.subscribe('/diagnostics', DiagnosticArray, 100)
            sim_time = [Parameter('use_sim_time', value=True)]
            self.detector = self.add(StageDetectorNode(namespace=namespace, context=self.context,
                                                       parameter_overrides=sim_time))
            self.controller = self.add(PreloadControllerNode(namespace=namespace, context=self.context,
                                                             parameter_overrides=sim_time))
            # Observe (never change) which regime the controller pairs each sample with.
            original = self.controller.regimes.regime_for

            def spy(key: int) -> Regime:
                regime = original(key)
                self.regime_used[key] = regime
                payload = self.controller.regimes.payload
                self.modulus_used[key] = math.nan if payload is None else payload
                return regime
            self.controller.regimes.regime_for = spy
            # The plant last: it waits (wait_for_subscribers 3) for the detector, the controller and
            # the probe before its first step, so no sample goes out unheard.
            self.plant = self.add(PlantNode(namespace=namespace, context=self.context,
                                            parameter_overrides=plant_overrides(scene)))
            self.plant.on_done = self.done.append
        except BaseException:
            self.close()
            raise

    def run_scene(self) -> None:
        """Spin until the plant has stepped the scene through and the last sample is answered."""
        plant = self.plant
        self.spin_until(lambda: plant._state in ('finished', 'failed'),
                        lambda: f'the scene to finish (sim time {plant.sim.time:.3f} s, state {plant._state})',
                        WAIT_S)
        assert plant._state == 'finished', f'the plant failed: {plant.sim.failure}'
        published = plant.loop_metrics()['samples_published']
        self.spin_until(lambda: len(self.sensors) >= published and len(self.truth) >= published
                        and len(self.thrusts) >= published and len(self.regimes) >= published,
                        lambda: f'every topic to carry all {published} samples (sensors {len(self.sensors)}, '
                                f'truth {len(self.truth)}, regime {len(self.regimes)}, thrust {len(self.thrusts)})')
        # the "finished" report on /diagnostics, and with exit_when_done the exit, which follows the
        # last sample's answer
        self.spin_until(lambda: self.last_status(SIM_STATUS, lambda s: values_of(s)['state'] == 'finished'),
                        'the plant\'s finished report on /diagnostics')
        if plant.node_params.exit_when_done:
            self.spin_until(lambda: bool(self.done), 'the plant\'s exit once its last sample is answered')

    def last_status(self, name: str, predicate=lambda s: True) -> DiagnosticStatus | None:
        for msg in reversed(self.diagnostics):
            for status in msg.status:
                if status.name == name and predicate(status):
                    return status
        return None


@pytest.fixture
def stack(reserved_domain, ros_graphs):
    """Make the stack of a scene on this test's own domain; torn down at the end, nothing left."""
    made: list[InProcessStack] = []

    def make(scene) -> InProcessStack:
        built = ros_graphs(InProcessStack, scene, domain_id=reserved_domain,
                           namespace=f'/stack_{reserved_domain}_{len(made)}')
        made.append(built)
        return built
    return make


def by_stamp(messages) -> dict:
    out = {}
    for msg in messages:
        key = stamp_ns(msg.header.stamp)
        assert key not in out, f'two messages stamped {key} ns on one topic'
        out[key] = msg
    return out


# --- the tests ------------------------------------------------------------------------------------------

def test_prototype_closed_loop_follows_the_model_through_a_step(stack):
    scene = load_scene('prototype', PROTOTYPE_SHORT)
    s = stack(scene)
    s.run_scene()
    plant = s.plant
    n = int(round(scene.run.duration * scene.run.rate)) + 1   # the first sample at t = 0, then one per step

    # Every topic carries every sample exactly once, stamps 0, 1, 2 ... ms (nothing lost, nothing doubled).
    sensors, truth, regimes, thrusts = (by_stamp(m) for m in (s.sensors, s.truth, s.regimes, s.thrusts))
    stamps = [k * PERIOD_NS for k in range(n)]
    for name, series in (('sensors', sensors), ('truth', truth), ('regime', regimes), ('thrust', thrusts)):
        assert sorted(series) == stamps, f'tdrive/{name}: {len(series)} of {n} samples, or stamps not 0..{n - 1} ms'
    clock = sorted(stamp_ns(m.clock) for m in s.clock)
    every = round(scene.plant_node.clock_period * scene.run.rate)
    assert every == 10
    assert clock == [t for k, t in enumerate(stamps) if k % every == 0 or k == n - 1], \
        '/clock does not tick every clock_period (and on the last sample)'
    metrics = plant.loop_metrics()
    assert metrics['samples_published'] == n
    assert metrics['commands_received'] == n == metrics['samples_answered']   # the last one too: still spinning
    assert metrics['lockstep_timeouts'] == 0, 'a step was taken without the answer to its sample'
    assert metrics['commands_rejected'] == 0

    # --- regimes: the truth runs unloaded -> static -> steady rolling -> transitional rolling ---------
    true = [Regime(truth[k].status[0].message) for k in stamps]
    detected = [Regime(regimes[k].status[0].message) for k in stamps]
    assert collapse(true)[:4] == list(ORDER), f'true regime sequence {collapse(true)[:8]}'
    onset_true = {r: true.index(r) for r in ORDER}
    assert all(r in detected for r in ORDER), f'the detector never saw {[r for r in ORDER if r not in detected]}'
    onset_detected = {r: detected.index(r) for r in ORDER}
    assert [onset_detected[r] for r in ORDER] == sorted(onset_detected[r] for r in ORDER), \
        f'detected regimes first seen out of order: {onset_detected}'
    for r in ORDER[1:]:
        assert abs(onset_detected[r] - onset_true[r]) <= 50, \
            f'{r.value} detected at {onset_detected[r]} ms, true onset {onset_true[r]} ms'
    agreement = sum(a is b for a, b in zip(true, detected)) / n
    assert agreement >= 0.9, f'the detector agrees with the truth on only {agreement:.1%} of the samples'
    for k in stamps:  # the regime message is well formed: stage number of its regime, confidence in [0, 1]
        values = values_of(regimes[k].status[0])
        assert int(values['stage']) in detected[k // PERIOD_NS].paper_stages
        assert 0.0 <= float(values['confidence']) <= 1.0

    # --- the controller: its commands are the pure controller's on the same samples --------------------
    assert sorted(s.regime_used) == stamps, 'the controller did not pair every sample with a regime'
    model = PreloadController(ControllerParams())
    targets = {}
    for i, k in enumerate(stamps):
        used = s.regime_used[k]
        # the node's pairing rule: the detector's regime of this very sample, else of the one before
        allowed = {detected[i]} | ({detected[i - 1]} if i else {Regime.UNLOADED})
        assert used in allowed, (f'sample {k} ns paired with {used.value}, '
                                 f'detector said {sorted(a.value for a in allowed)}')
        msg = sensors[k]
        command = model.update(ControlInput(k * 1e-9, used, joint(msg, 'axial', 'position'),
                                            joint(msg, 'axial', 'velocity'), joint(msg, 'arm', 'position'),
                                            joint(msg, 'embedment', 'position'), joint(msg, 'preload', 'effort'),
                                            joint(msg, 'wheel', 'velocity'), s.modulus_used[k]))
        targets[k] = command.preload_target
        sent = thrusts[k].wrench.force.x
        assert math.isfinite(sent) and 0.0 <= sent <= ControllerParams().thrust_max
        assert sent == pytest.approx(command.thrust, abs=1e-9), \
            f'thrust at {k * 1e-6:.0f} ms: node {sent!r} N, pure controller {command.thrust!r} N ({command.status})'
        assert thrusts[k].header.frame_id == 'tdrive_preload'

    # --- the plant applies them: the true thrust is the first-order lag of exactly these commands ------
    tau, dt = scene.plant.thrust_time_constant, 1.0 / scene.run.rate
    decay = math.exp(-dt / tau)
    worst = 0.0
    for i in range(n - 1):
        before, after = (float(values_of(truth[stamps[j]].status[0])['thrust']) for j in (i, i + 1))
        command = min(max(thrusts[stamps[i]].wrench.force.x, 0.0), scene.plant.thrust_max)
        expected = command + (before - command) * decay
        worst = max(worst, abs(after - expected) / (abs(command - before) + 1e-3))
    assert worst < 1e-3, f'the true thrust strays from the lag of the commands by up to {worst:.2e} of a step'

    # --- steady rolling: the measured preload holds the model's target --------------------------------
    start = onset_true[Regime.STEADY_ROLLING] + 300           # settled: 0.3 s after the onset
    end = onset_true[Regime.TRANSITIONAL_ROLLING]
    # (the samples the truth AND the controller take for steady rolling: the detector may see the step
    # coming a few ms early, and the target then rises at once)
    window = [k for k in stamps[start:end]
              if true[k // PERIOD_NS] is Regime.STEADY_ROLLING and s.regime_used[k] is Regime.STEADY_ROLLING]
    assert len(window) > 500, f'only {len(window)} settled steady-rolling samples'
    errors = [joint(sensors[k], 'preload', 'effort') - targets[k] for k in window]
    mean = sum(errors) / len(errors)
    assert max(abs(e) for e in errors) < 3.0, f'preload off its target by up to {max(errors, key=abs):+.2f} N'
    assert abs(mean) < 1.5, f'preload off its target by {mean:+.2f} N on average'
    assert all(25.0 < targets[k] < 40.0 for k in window), 'steady-rolling target outside the model\'s ~30 N'
    # in the transition the controller raises the preload (beta leans the reaction back)
    transition = [k for k in stamps[end:end + 800] if true[k // PERIOD_NS] is Regime.TRANSITIONAL_ROLLING]
    assert max(targets[k] for k in transition) > max(targets[k] for k in window) + 5.0

    # --- every value on the topics is finite where it is defined ---------------------------------------
    for k in stamps:
        msg = sensors[k]
        for name, field in (('axial', 'position'), ('axial', 'velocity'), ('wheel', 'position'),
                            ('wheel', 'velocity'), ('arm', 'position'), ('embedment', 'position'),
                            ('preload', 'effort')):
            assert math.isfinite(joint(msg, name, field)), f'{name} {field} not finite at {k} ns'

    # --- the deployment: the travel is reached on the step's face, and the plant says so ---------------
    positions = [float(values_of(truth[k].status[0])['position']) for k in stamps]
    reached = next((i for i, x in enumerate(positions) if x >= scene.plant.travel), None)
    assert reached is not None, f'travel {scene.plant.travel} m not reached (max {max(positions):.5f} m)'
    assert plant.sim.deployed
    finished = s.last_status(SIM_STATUS)
    assert values_of(finished)['deployed'] == 'true' and values_of(finished)['state'] == 'finished'
    assert 'deployed' in finished.message and level(finished) == 0
    command = s.last_status(COMMAND_STATUS)
    assert level(command) == 0 and values_of(command)['stale'] == 'false', command.message
    # the drive stops at the travel: the wheel slows down from the drive speed to rest
    omega_drive = scene.plant.drive_speed / scene.plant.wheel_radius
    late = [abs(joint(sensors[k], 'wheel', 'velocity')) for k in stamps[-20:]]
    assert max(late) < 0.2 * omega_drive, f'wheel still turning at {max(late):.3f} rad/s after the deployment'
    # the controller saw no stale or bad input on the way (its diagnostics say so)
    assert s.controller.bad_samples == 0 and s.controller.errors == 0 and s.controller.nonfinite == 0
    assert s.detector.skipped == 0 and s.detector.classified == n


def test_continuous_scene_deploys_and_exits_when_done(stack):
    scene = load_scene('continuous', CONTINUOUS_SHORT)
    s = stack(scene)
    s.run_scene()
    plant = s.plant
    assert s.done == ['finished'], 'exit_when_done: on_done was not called once with "finished"'
    metrics = plant.loop_metrics()
    assert metrics['samples_answered'] == metrics['samples_published'], 'the plant left before its last answer'
    truth = by_stamp(s.truth)
    stamps = sorted(truth)
    true = [Regime(truth[k].status[0].message) for k in stamps]
    # a continuous tube: no transition at all; unloaded -> static -> steady rolling, then rest at the travel
    assert Regime.TRANSITIONAL_ROLLING not in true
    assert collapse(true)[:3] == [Regime.UNLOADED, Regime.STATIC, Regime.STEADY_ROLLING], collapse(true)
    positions = [float(values_of(truth[k].status[0])['position']) for k in stamps]
    assert max(positions) >= scene.plant.travel
    assert plant.sim.deployed
    assert values_of(s.last_status(SIM_STATUS))['deployed'] == 'true'
    # the stage number in the truth: 1, 2, then 4 (steady rolling on the first tube), never 5 or 6
    stages = {int(values_of(truth[k].status[0])['stage']) for k in stamps}
    assert stages <= {1, 2, 3, 4} and {1, 2, 4} <= stages, stages
    assert plant.loop_metrics()['lockstep_timeouts'] == 0
