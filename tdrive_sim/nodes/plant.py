"""The `plant` node: a thin rclpy shell over `PlantSimulator` (no physics here).

Run it with a scene, the standard way::

    ros2 run tdrive plant --ros-args --params-file config/scenes/prototype.yaml

Parameters
----------
Every entry of `tdrive_sim.scene.plant_declarations()` is declared, with a descriptor carrying the
unit, the doc, the range (`floating_point_range` / `integer_range`; for the list parameters the
element range is in the description and `additional_constraints`) and the choices. The values are
turned into `PlantParams`, `RunParams` and `SensorParams` by `tdrive_control.parameters.build`, the
same code `tdrive sim` validates a scene with; a bad value at start-up prints that one-line reason
and exits with status 2.

* Changeable while running (`MUTABLE`): ``real_time_factor`` (the stepping timer is re-made and
  re-anchored), ``command_timeout``, and the sensors' noise levels and resolutions
  (``sensors.*_noise``, ``sensors.*_resolution``; the noise stream goes on from the same generator;
  levels matter only where ``sensors.noise`` is true). Everything else describes the device, the
  tube, the integrator or the run's structure and is ``read_only``.
* The handling below is `tdrive_control.nodes.ros_parameters.ParameterBinding`, as in the control nodes.
* An integer given for a double (``load: 60`` in YAML, ``ros2 param set /plant real_time_factor 2``),
  or integers in a double list, is accepted on purpose and stored as a double: the parameters are
  declared dynamically typed, checked by our callback (registered before declaring, so a start-up
  override is checked too), then given their final static-typed descriptor with the converted value
  (`Node.set_descriptor`). At run time a pre-set callback does the same conversion.
* A rejected set returns ``SetParametersResult(successful=False, reason=...)`` with the one-line
  `ParameterError` message (naming the parameter and its range) and keeps the old value. rclpy
  applies a descriptor's range and type before any on-set callback, with its own wording (a type
  mismatch does not even name the parameter); so the pre-set callback validates first and, for a
  bad value, passes the current value on and notes the reason, which the on-set callback returns.
* A list parameter with an empty default (``thrust_times``) is a ``double[]``: rclpy cannot infer a
  type from an empty Python list (it guesses byte[]), so it is typed explicitly.
* Names in the parameter file that the plant does not declare are logged as a warning (a ``/**:``
  section may well hold other nodes' settings), not an error as in `tdrive sim`.

Stepping
--------
A steady-clock timer advances the simulator one control period per sample; sim time therefore
never depends on the node's own ROS clock (which would follow the /clock it publishes). At
``real_time_factor > 0`` the timer runs at ``rate * real_time_factor`` (period at least
`MIN_TIMER_PERIOD`; faster rates take several steps a tick) and each tick takes the steps due since
an anchor on the steady clock, so jitter is caught up and the long-run rate is exact; when more than
`MAX_CATCH_UP_S` behind, the debt is dropped (counted as ``lag_events``). ``real_time_factor == 0``
runs free: a zero-period timer taking `FREE_RUN_STEPS` steps per call, so the executor serves the
subscriptions, parameter services and shutdown between steps. At ``duration`` the stepping stops and
/diagnostics says so (``state: finished``); a plant failure (non-finite state) stops it with ERROR.
With ``exit_when_done`` the node then exits, but once a controller has answered, only after the
answer to the last sample has arrived (at most ``command_timeout`` of wall time later): the loop
figures then count no sample as unanswered merely because the plant left first.

Topics (QoS chosen on purpose)
------------------------------
* ``tdrive/sensors`` (sensor_msgs/JointState), ``tdrive/sim/truth`` (diagnostic_msgs/DiagnosticArray)
  and the ``tdrive/thrust_cmd`` subscription (geometry_msgs/WrenchStamped): reliable, keep-last
  `STREAM_DEPTH` (1000 = 1 s at 1 kHz: a subscriber that falls behind for a moment loses nothing; a
  reliable writer drops what falls out of its own history; `tdrive_control.nodes.qos`),
  volatile. Default-QoS publishers and subscribers (reliable, depth 10) match them; a best-effort
  thrust publisher does not, and an incompatible-QoS event is logged and shown on /diagnostics.
* ``/clock`` (rosgraph_msgs/Clock), when ``publish_clock``: one message every ``clock_period`` of sim
  time (default 10 ms; 0: every step), on the step that reaches it, and on the last step. Every
  node on sim time takes each /clock message, so at 1 kHz a clock per step would double the
  messages the detector takes and add a third of the controller's; 10 ms is finer than any timeout
  or timer the nodes keep on ROS time, and a node's "now" then trails the newest sample by less
  than 10 ms. Reliable, keep-last 1, volatile. Time sources subscribe best-effort depth 1 (the ROS
  convention), and a reliable
  publisher serves best-effort and reliable subscribers alike.
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): default QoS (reliable, depth 10), as
  diagnostic_aggregator expects; published every `DIAGNOSTICS_PERIOD` s of wall time and at once
  whenever a status level changes (stale commands, rejections, failure, finish).

The sensor sample (``tdrive/sensors``): names exactly ``axial``, ``wheel``, ``arm``, ``embedment``,
``preload``; position, velocity and effort always have five entries, NaN where a channel has no
such quantity (as JointState allows): axial (position m, velocity m/s), wheel (position rad,
velocity rad/s), arm (position rad: the displacement angle), embedment (position m), preload
(effort N). header.stamp is the sample's sim time; frame_id is empty (joint states have no frame).

The truth (``tdrive/sim/truth``): one DiagnosticStatus named ``tdrive/sim/truth``, level OK, message
= the regime's name, values (strings, floats written with repr so they read back exactly):
stage, position, velocity, preload, normal_force, traction, mu, thrust, embedment,
torque_saturated (``true``/``false``); header.stamp = the same sample's stamp.

Thrust commands
---------------
force.x (``wrench.force.x``) is the thrust in N. A non-finite value is rejected: not applied,
counted, WARN on /diagnostics, and it does not refresh the command's age (a controller sending only
NaN goes stale). A value outside [0, thrust_max] is clamped, applied, counted and reported (WARN).
Before the first command, a scene with an open-loop profile (``thrust_times`` non-empty) follows it
and nothing is stale; a scene without one holds zero thrust with the drive stopped (WARN "waiting
for the first command") until the first command. After the first command the profile is no longer
used. When no good command has arrived for more than ``command_timeout`` of sim time, the last good
thrust is held, the drive stopped (`PlantSimulator.hold_drive`), and /diagnostics reports ERROR at
once; the next good command resumes the drive.

Executor and shutdown
---------------------
`main` spins `rclpy.experimental.EventsExecutor` (far cheaper than the SingleThreadedExecutor here;
the latter if the former cannot be made) in slices with a timeout (`spin_in_slices`): in rclpy
7.1.6 an EventsExecutor spun without a timeout fires a periodic timer once and then stalls. SIGINT
and SIGTERM complete a future the spin waits on (rclpy's own handler would raise KeyboardInterrupt
inside the 1 kHz timer callback, which the EventsExecutor reports as a FATAL callback exception), so
Ctrl-C ends the node cleanly with status 0.

A params file's ``plant:`` section applies to the node ``/plant``; in a namespace, write
``/**/plant:`` (ROS 2's rule, not ours). The node's own ROS clock is never used for stepping, so
``use_sim_time`` on the plant only changes the stamp of /diagnostics.
"""
from __future__ import annotations

import argparse
import math
import sys
from array import array
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from tdrive_control.parameters import ParameterError, build, declarations
from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.sensors import SensorModel, SensorParams
from tdrive_sim.physics.simulator import PlantSimulator
from tdrive_sim.scene import SENSOR_PREFIX, RunParams, plant_declarations
from tdrive_control.nodes.ros_executor import node_main, steady_ns
from tdrive_control.interfaces import (CLOCK_TOPIC, JOINT_NAMES, PLANT_COMMAND_STATUS, PLANT_SIMULATION_STATUS,
                                       REGIME_TOPIC, SENSORS_TOPIC, SIM_HARDWARE_ID, THRUST_TOPIC, TRUTH_KEYS,
                                       TRUTH_STATUS, TRUTH_TOPIC)
from tdrive_control.nodes.diagnostics import Diagnostics
from tdrive_control.nodes.qos import CLOCK_QOS, LATCHED_STREAM_QOS, STREAM_QOS
from tdrive_control.nodes.stamps import seconds_ns, stamp_ns, stamp_seconds, time_from_seconds
from tdrive_control.nodes.ros_parameters import ParameterBinding
from tdrive_control.nodes.throttled_log import ThrottledLog

NODE_NAME = 'plant'
SIM_STATUS = PLANT_SIMULATION_STATUS
COMMAND_STATUS = PLANT_COMMAND_STATUS
HARDWARE_ID = SIM_HARDWARE_ID

LATENCY_LOG_STEP = math.log(1.02)
LATENCY_BINS = 815
"""Latency histogram: bins 2 % wide from 1 us to 10 s (the last holds anything slower): bounded memory
and a cheap quantile however long the run."""
PENDING_ANSWERS = 10000
"""Samples whose answer the loop figures wait for at most (10 s at 1 kHz)."""
GRAPH_POLL_PERIOD = 0.02
"""s (wall): how often the plant checks, before it starts, whether its awaited peers are matched."""
"""Wall seconds between periodic /diagnostics reports."""
MIN_TIMER_PERIOD = 5e-4
"""Shortest stepping-timer period (s); faster stepping takes several steps per tick."""
MAX_CATCH_UP_S = 0.05
EXIT_POLL_PERIOD = 0.002
"""Wall seconds between checks for the last sample's answer before an exit_when_done exit."""
"""Wall seconds of steps a real-time tick may catch up; more behind than that is dropped."""
FREE_RUN_STEPS = 1
"""Steps per call of the free-running timer (1: the executor serves other work between every step)."""

MUTABLE = frozenset({'real_time_factor', 'command_timeout'}
                    | {SENSOR_PREFIX + name for name in declarations(SensorParams)
                       if name.endswith('_noise') or name.endswith('_resolution')})
"""Parameters that may change while the node runs; every other one is read-only."""

# --- parameters ---------------------------------------------------------------------------------

def build_params(values: dict[str, Any]) -> tuple[PlantParams, RunParams, SensorParams]:
    """The parameter dataclasses from flat plant-node values (ParameterError if not valid)."""
    plant_fields, run_fields = set(declarations(PlantParams)), set(declarations(RunParams))
    plant = build(PlantParams, {k: v for k, v in values.items() if k in plant_fields})
    run = build(RunParams, {k: v for k, v in values.items() if k in run_fields})
    sensors = build(SensorParams, {k[len(SENSOR_PREFIX):]: v for k, v in values.items()
                                   if k.startswith(SENSOR_PREFIX)}, prefix=SENSOR_PREFIX)
    if not math.isfinite(run.duration * run.rate) or run.duration * run.rate > 1e8:
        raise ParameterError('duration: too many control ticks at this rate (at most 1e8)')
    return plant, run, sensors


def _f(value: float) -> str:
    return repr(float(value))


# --- the node -----------------------------------------------------------------------------------

class PlantNode(Node):
    """The plant: steps `PlantSimulator`, publishes its sensors, truth and /clock, takes thrust."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.throttled_log = ThrottledLog(self.get_logger())
        decls = plant_declarations()
        self.parameters = ParameterBinding(self, decls, build_params, self._on_parameters,
                                           read_only=set(decls) - MUTABLE)
        self.plant, self.run, self.sensor_params = self.parameters.objects
        run = self.run
        self.sim = PlantSimulator(self.plant, self.sensor_params, period=run.period, integrator=run.integrator,
                                  substeps=run.substeps)
        self._end_tick = int(round(run.duration * run.rate))
        self._has_profile = bool(run.thrust_times)

        # command state
        self._received = self._rejected = self._clamped = 0
        self._window_rejected = self._window_clamped = 0
        self._last_bad: str = ''
        self._last_command: float | None = None   # the last good (applied) command, N
        self._last_command_time = 0.0              # sim time it arrived
        self._last_command_stamp = 0.0             # stamp of the sample it answered
        self._stale = False
        self._stale_events = 0
        if not self._has_profile:
            self.sim.hold_drive(True)  # no profile: zero thrust, drive stopped until the first command

        # stepping state
        self._state = 'running'
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._step_timer = None
        self._anchor_ns = 0
        self._anchor_tick = 0
        self._lag_events = 0
        self._window_start_tick = 0
        self._window_start_sim = 0.0

        # messages reused every step (publish serializes at once)
        # NaN where a channel has no such quantity; the others are written in place each sample, into
        # the message's own array('d') fields (assigning a list would re-validate every element)
        nan = math.nan
        self._joint_msg = JointState(name=list(JOINT_NAMES), position=array('d', [0.0, 0.0, 0.0, 0.0, nan]),
                                     velocity=array('d', [0.0, 0.0, nan, nan, nan]),
                                     effort=array('d', [nan, nan, nan, nan, 0.0]))
        self._truth_values = [KeyValue(key=key) for key in TRUTH_KEYS]
        self._truth_status = DiagnosticStatus(level=DiagnosticStatus.OK, name=TRUTH_STATUS, hardware_id=HARDWARE_ID,
                                              values=self._truth_values)
        self._truth_msg = DiagnosticArray(status=[self._truth_status])
        self._clock_msg = ClockMsg()
        self._clock_every = max(1, round(run.clock_period * run.rate))  # steps between /clock messages

        self.diagnostics = Diagnostics(self, self._statuses, levels=self._levels, on_window=self._new_window)
        pub_events = self.diagnostics.publisher_events()
        self._sensors_pub = self.create_publisher(JointState, SENSORS_TOPIC, STREAM_QOS, event_callbacks=pub_events)
        self._truth_pub = self.create_publisher(DiagnosticArray, TRUTH_TOPIC, LATCHED_STREAM_QOS,
                                                event_callbacks=pub_events)
        self._clock_pub = (self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS, event_callbacks=pub_events)
                           if run.publish_clock else None)
        self._thrust_sub = self.create_subscription(
            WrenchStamped, THRUST_TOPIC, self._on_thrust, STREAM_QOS,
            event_callbacks=self.diagnostics.subscription_events(message_lost=False))
        self.on_done = None
        self._exit_timer = None
        self._exit_deadline_ns = 0
        self._stopped_ns: int | None = None  # when stepping ended (the loop figures' window ends there)
        """Called once when stepping ends (finished or failed); `main` uses it for exit_when_done."""
        # loop figures: when each sample went out (steady clock), and how long its answer took
        self._published_at: dict[int, int] = {}
        self._published = 0
        self._clocks_published = 0
        self._latency_counts = [0] * LATENCY_BINS  # a histogram: bounded memory however long the run
        self._answered = 0
        self._started_ns: int | None = None
        self._awaiting: float | None = None  # lockstep: stamp of the sample whose answer is awaited
        self._awaiting_since_ns = 0
        self._lockstep_timeouts = 0
        self._graph_timer = None
        self.diagnostics.baseline()
        if run.wait_for_subscribers > 0:
            self._state = 'waiting for the graph'
            self._graph_deadline_ns = steady_ns() + int(run.graph_timeout * 1e9)
            self._graph_timer = self.create_timer(GRAPH_POLL_PERIOD, self._check_graph, clock=self._steady)
        else:
            self._start_stepping()
        self.get_logger().info(
            f'stepping {run.integrator} at {run.rate:g} Hz for {run.duration:g} s of sim time, '
            f'real_time_factor {run.real_time_factor:g}{" (free run)" if run.real_time_factor == 0 else ""}; '
            f'thrust before the first command: {"the open-loop profile" if self._has_profile else "0 N, drive held"}')

    # --- parameters -----------------------------------------------------------------------------

    def _on_parameters(self, objects: tuple[PlantParams, RunParams, SensorParams], changed: set) -> None:
        """An accepted run-time change (only the MUTABLE parameters can change)."""
        self.plant, run, sensors = objects
        old_run, self.run = self.run, run
        if sensors != self.sensor_params:
            self.sensor_params = sensors
            model = SensorModel(sensors)
            old = self.sim.sensor_model
            if model.generator is not None and old.generator is not None:
                model.generator = old.generator  # the noise stream goes on
            self.sim.sensor_model = model
        if run.real_time_factor != old_run.real_time_factor and self._state == 'running':
            self._start_stepping()

    # --- stepping -------------------------------------------------------------------------------

    def _check_graph(self) -> None:
        """Start stepping once the awaited subscribers (and a thrust publisher) are matched, and the
        rest of the loop is in the graph: the regime's publisher and readers, the command's readers.

        The sensor readers and the thrust writer are the plant's own matches; the others are between
        other nodes, which the plant sees only in the graph (discovery), a moment before or after
        those nodes match each other. Without this wait a recorder (or the controller) that matches
        the detector or the controller late misses their first messages: a bag that starts late, a
        lockstep run whose first commands had no regime."""
        run = self.run
        subscribers = self._sensors_pub.get_subscription_count()
        commanders = self._thrust_sub.get_publisher_count()
        regime_readers = self.count_subscribers(REGIME_TOPIC) if run.wait_for_regime_subscribers else 0
        regime_writers = self.count_publishers(REGIME_TOPIC) if run.wait_for_regime_subscribers else 0
        command_readers = self.count_subscribers(THRUST_TOPIC) if run.wait_for_command_subscribers else 0
        ready = (subscribers >= run.wait_for_subscribers and (self._has_profile or commanders >= 1)
                 and (not run.wait_for_regime_subscribers
                      or (regime_writers >= 1 and regime_readers >= run.wait_for_regime_subscribers))
                 and command_readers >= run.wait_for_command_subscribers)
        late = steady_ns() >= self._graph_deadline_ns
        if not (ready or late):
            return
        self.destroy_timer(self._graph_timer)
        self._graph_timer = None
        if not ready:
            self.get_logger().warning(
                f'graph_timeout {run.graph_timeout:g} s: {subscribers} of {run.wait_for_subscribers} '
                f'sensor subscribers, {commanders} thrust publishers, {regime_writers} regime publishers and '
                f'{regime_readers} of {run.wait_for_regime_subscribers} subscribers, {command_readers} of '
                f'{run.wait_for_command_subscribers} command subscribers; stepping anyway')
        self._state = 'running'
        self._start_stepping()

    def _start_stepping(self) -> None:
        """(Re)make the stepping timer for the current real_time_factor, anchored at now."""
        if self.run.lockstep:
            # Event-driven: the sample goes out now, the next step follows its answer (`_on_thrust`),
            # and a watchdog steps on without it after command_timeout of wall time.
            if self._step_timer is None:
                self._publish_sample()
                self._step_timer = self.create_timer(min(self.run.command_timeout, 0.05), self._lockstep_watchdog,
                                                     clock=self._steady)
            return
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
            self._step_timer = None
        rtf = self.run.real_time_factor
        self._anchor_ns = steady_ns()
        self._anchor_tick = self.sim.ticks
        # a new report window too: the achieved rate is measured from here
        self.diagnostics.window_start_ns = self._anchor_ns
        self._window_start_tick, self._window_start_sim = self.sim.ticks, self.sim.time
        if rtf == 0.0:
            self._step_timer = self.create_timer(0.0, self._free_run_tick, clock=self._steady)
        else:
            period = max(1.0 / (self.run.rate * rtf), MIN_TIMER_PERIOD)
            self._step_timer = self.create_timer(period, self._real_time_tick, clock=self._steady)

    def _stop_stepping(self, state: str) -> None:
        self._state = state
        self._stopped_ns = steady_ns()
        if self._step_timer is not None:
            self._step_timer.cancel()  # called from its own callback: cancel, not destroy
        self._awaiting = None
        self.diagnostics.publish()
        if self.on_done is None or not self.run.exit_when_done:
            return
        if state == 'finished' and self._last_command is not None and self._published_at:
            # the answer to the last sample is still on its way: wait for it (at most command_timeout
            # of wall time), or it would be counted as lost for no fault of the loop
            self._exit_deadline_ns = steady_ns() + int(self.run.command_timeout * 1e9)
            self._exit_timer = self.create_timer(EXIT_POLL_PERIOD, self._exit_when_answered, clock=self._steady)
            return
        self.on_done(state)

    def _exit_when_answered(self) -> None:
        if self._exit_timer is not None and (not self._published_at or steady_ns() >= self._exit_deadline_ns):
            self._exit_timer.cancel()
            self._exit_timer = None
            self.on_done(self._state)

    def _lockstep_watchdog(self) -> None:
        waited = (steady_ns() - self._awaiting_since_ns) * 1e-9
        if self._awaiting is not None and waited > self.run.command_timeout:
            self._lockstep_timeouts += 1
            self._awaiting = None
            self._step_once()

    def _free_run_tick(self) -> None:
        for _ in range(FREE_RUN_STEPS):
            if not self._step_once():
                return

    def _real_time_tick(self) -> None:
        now = steady_ns()
        steps_per_s = self.run.rate * self.run.real_time_factor
        due = self._anchor_tick + int((now - self._anchor_ns) * 1e-9 * steps_per_s)
        backlog = due - self.sim.ticks
        limit = max(2, int(math.ceil(MAX_CATCH_UP_S * steps_per_s)))
        if backlog > limit:  # too far behind: drop the debt and go on from here
            self._lag_events += 1
            backlog = limit
            self._anchor_ns, self._anchor_tick = now, self.sim.ticks + limit
        for _ in range(backlog):
            if not self._step_once():
                return

    def _thrust_for_step(self) -> float:
        """The thrust to hold over the next step, and the drive hold for stale commands."""
        sim = self.sim
        if self._last_command is None:
            if self._has_profile:
                return self.run.open_loop_thrust(sim.time)
            return 0.0  # drive held since start-up
        stale = sim.time - self._last_command_time > self.run.command_timeout + 1e-9
        if stale != self._stale:
            self._stale = stale
            sim.hold_drive(stale)
            if stale:
                self._stale_events += 1
                self.get_logger().error(
                    f'no thrust command for {sim.time - self._last_command_time:.3f} s of sim time '
                    f'(command_timeout {self.run.command_timeout:g} s): holding {self._last_command:g} N, '
                    f'drive stopped')
            else:
                self.get_logger().info('thrust commands are back: drive resumed')
            self.diagnostics.publish()
        return self._last_command

    def _step_once(self) -> bool:
        """One control period; False once stepping has stopped."""
        if self._state != 'running':
            return False
        if not self.context.ok():
            return False
        sim = self.sim
        sim.step(self._thrust_for_step())
        if sim.failure is not None:
            self.get_logger().error(f'plant failed: {sim.failure}; stepping stopped')
            self._stop_stepping('failed')
            return False
        self._publish_sample()
        if sim.ticks >= self._end_tick:
            self.get_logger().info(f'duration {self.run.duration:g} s reached: stepping stopped')
            self._stop_stepping('finished')
            return False
        return True

    def _publish_sample(self) -> None:
        sim = self.sim
        sample = sim.sensors()
        truth = sim.truth()
        stamp = time_from_seconds(sample.stamp)
        joint = self._joint_msg
        joint.header.stamp = stamp
        position, velocity = joint.position, joint.velocity
        position[0], position[1], position[2], position[3] = (sample.axial_position, sample.wheel_position,
                                                              sample.arm_angle, sample.embedment)
        velocity[0], velocity[1] = sample.axial_velocity, sample.wheel_velocity
        joint.effort[4] = sample.preload
        self._sensors_pub.publish(joint)

        self._truth_msg.header.stamp = stamp
        self._truth_status.message = truth.regime.value
        for item, value in zip(self._truth_values, (
                str(truth.stage), _f(truth.position), _f(truth.velocity), _f(truth.preload),
                _f(truth.normal_force), _f(truth.traction), _f(truth.mu), _f(truth.thrust), _f(truth.embedment),
                'true' if truth.torque_saturated else 'false')):
            item.value = value
        self._truth_pub.publish(self._truth_msg)

        if self._clock_pub is not None and (sim.ticks % self._clock_every == 0 or sim.ticks >= self._end_tick):
            self._clock_msg.clock = stamp
            self._clock_pub.publish(self._clock_msg)
            self._clocks_published += 1
        now = steady_ns()
        if self._started_ns is None:
            self._started_ns = now
        self._published += 1
        self._published_at[seconds_ns(sample.stamp)] = now
        if len(self._published_at) > PENDING_ANSWERS:  # unanswered for long: forget the oldest
            del self._published_at[next(iter(self._published_at))]
        if self.run.lockstep and self._state == 'running':
            self._awaiting = sample.stamp
            self._awaiting_since_ns = now

    # --- thrust commands ------------------------------------------------------------------------

    def _on_thrust(self, msg: WrenchStamped) -> None:
        self._received += 1
        value = msg.wrench.force.x
        if not math.isfinite(value):
            self._rejected += 1
            self._window_rejected += 1
            self._last_bad = f'rejected {value!r} N (not finite)'
            self.throttled_log.warning('rejected', f'thrust command {value!r} N rejected: not finite')
            self.diagnostics.publish_if_levels_changed()
            return
        limit = self.plant.thrust_max
        applied = min(max(value, 0.0), limit)
        if applied != value:
            self._clamped += 1
            self._window_clamped += 1
            self._last_bad = f'clamped {value:g} N to {applied:g} N (range [0, {limit:g}] N)'
            self.throttled_log.warning('clamped', f'thrust command {value:g} N clamped to {applied:g} N')
        if self._last_command is None:
            self.get_logger().info('first thrust command: following the commands'
                                   + (' (open-loop profile ends)' if self._has_profile else '; drive released'))
            if not self._has_profile:
                self.sim.hold_drive(False)
        sent = self._published_at.pop(stamp_ns(msg.header.stamp), None)
        if sent is not None:
            latency_us = max((steady_ns() - sent) * 1e-3, 1.0)
            self._latency_counts[min(int(math.log(latency_us) / LATENCY_LOG_STEP), LATENCY_BINS - 1)] += 1
            self._answered += 1
        self._last_command = applied
        self._last_command_time = self.sim.time
        self._last_command_stamp = stamp_seconds(msg.header.stamp)
        self.diagnostics.publish_if_levels_changed()
        if self._awaiting is not None and abs(stamp_seconds(msg.header.stamp) - self._awaiting) < 0.5 * self.run.period:
            self._awaiting = None  # the answer to the last sample: take the next step now
            self._step_once()

    # --- diagnostics ----------------------------------------------------------------------------

    def _window_rates(self) -> tuple[float, float, float]:
        """Wall seconds of the current report window, steps per second and sim over wall speed."""
        wall = self.diagnostics.window_seconds()
        return (wall, (self.sim.ticks - self._window_start_tick) / wall,
                (self.sim.time - self._window_start_sim) / wall)

    def _simulation_level(self, wall: float, step_rate: float) -> tuple[int, str]:
        sim, run = self.sim, self.run
        target = run.rate * run.real_time_factor
        level, message = DiagnosticStatus.OK, 'running'
        if self._state == 'failed':
            level, message = DiagnosticStatus.ERROR, f'plant failed: {sim.failure}; stepping stopped'
        elif self._state == 'finished':
            message = f'finished: duration {run.duration:g} s reached, stepping stopped'
        elif self._state != 'running':
            message = self._state
        elif run.lockstep:
            message = f'lockstep ({self._lockstep_timeouts} answers late past command_timeout)'
        elif run.real_time_factor == 0.0:
            message = 'running free (real_time_factor 0)'
        elif wall > 0.5 and step_rate < 0.9 * target:
            level, message = DiagnosticStatus.WARN, f'behind real time: {step_rate:.0f} of {target:.0f} steps/s'
        if sim.deployed and self._state != 'failed':
            message += '; deployed'
        if self.diagnostics.incompatible_qos:
            if level == DiagnosticStatus.OK:
                level = DiagnosticStatus.WARN
            message += f'; incompatible QoS with {self.diagnostics.incompatible_qos} peer(s)'
        return level, message

    def _command_level(self) -> tuple[int, str]:
        if self._stale:
            age = self.sim.time - self._last_command_time
            return DiagnosticStatus.ERROR, (
                f'stale: no good command for {age:.3f} s (command_timeout {self.run.command_timeout:g} s): '
                f'thrust held at {self._last_command:g} N, drive stopped'
                + (f'; {self._window_rejected} rejected, {self._window_clamped} clamped (last: {self._last_bad})'
                   if self._window_rejected or self._window_clamped else ''))
        if self._window_rejected or self._window_clamped:
            parts = []
            if self._window_rejected:
                parts.append(f'{self._window_rejected} non-finite command(s) rejected')
            if self._window_clamped:
                parts.append(f'{self._window_clamped} command(s) clamped to [0, {self.plant.thrust_max:g}] N')
            return DiagnosticStatus.WARN, '; '.join(parts) + f' (last: {self._last_bad})'
        if self._last_command is None and not self._has_profile:
            return DiagnosticStatus.WARN, 'waiting for the first command: zero thrust, drive stopped'
        if self._last_command is None:
            return DiagnosticStatus.OK, 'open-loop thrust profile until the first command'
        return DiagnosticStatus.OK, 'ok'

    def _statuses(self) -> list[DiagnosticStatus]:
        sim, run = self.sim, self.run
        wall, step_rate, rtf_achieved = self._window_rates()
        level, message = self._simulation_level(wall, step_rate)
        simulation = DiagnosticStatus(level=level, name=SIM_STATUS, message=message, hardware_id=HARDWARE_ID, values=[
            KeyValue(key='state', value=self._state),
            KeyValue(key='sim_time_s', value=f'{sim.time:.6f}'),
            KeyValue(key='ticks', value=str(sim.ticks)),
            KeyValue(key='rate_hz', value=f'{run.rate:g}'),
            KeyValue(key='step_rate_hz', value=f'{step_rate:.1f}'),
            KeyValue(key='real_time_factor', value=f'{run.real_time_factor:g}'),
            KeyValue(key='real_time_factor_achieved', value=f'{rtf_achieved:.3f}'),
            KeyValue(key='lag_events', value=str(self._lag_events)),
            KeyValue(key='deployed', value='true' if sim.deployed else 'false'),
            KeyValue(key='failure', value=sim.failure or ''),
            KeyValue(key='incompatible_qos', value=str(self.diagnostics.incompatible_qos)),
        ])
        if self._last_command is None:
            source, age = ('profile' if self._has_profile else 'none'), math.nan
        else:
            source, age = 'commands', sim.time - self._last_command_time
        level, message = self._command_level()
        command = DiagnosticStatus(level=level, name=COMMAND_STATUS, message=message, hardware_id=HARDWARE_ID, values=[
            KeyValue(key='source', value=source),
            KeyValue(key='received', value=str(self._received)),
            KeyValue(key='rejected', value=str(self._rejected)),
            KeyValue(key='clamped', value=str(self._clamped)),
            KeyValue(key='stale', value='true' if self._stale else 'false'),
            KeyValue(key='stale_events', value=str(self._stale_events)),
            KeyValue(key='last_command_N', value='' if self._last_command is None else _f(self._last_command)),
            # the sample the last command answered: after a dropout, where the controller stopped
            KeyValue(key='last_command_stamp_s',
                     value='' if self._last_command is None else f'{self._last_command_stamp:.6f}'),
            KeyValue(key='applied_thrust_N', value=_f(sim.thrust_command)),
            KeyValue(key='command_age_s', value=f'{age:.6f}'),
            KeyValue(key='command_timeout_s', value=f'{run.command_timeout:g}'),
            KeyValue(key='drive_held', value='true' if sim.model.drive_held else 'false'),
        ])
        loop = self.loop_metrics()
        command.values += [KeyValue(key='samples_published', value=str(loop['samples_published'])),
                           KeyValue(key='samples_answered', value=str(loop['samples_answered'])),
                           KeyValue(key='latency_p50_ms', value=f"{loop['latency_ms']['p50']:.3f}"),
                           KeyValue(key='latency_p99_ms', value=f"{loop['latency_ms']['p99']:.3f}")]
        return [simulation, command]

    def loop_metrics(self) -> dict:
        """The loop's figures: samples out and answered, latency sample -> command (steady clock)."""
        counts, answered = self._latency_counts, self._answered

        def quantile(q: float) -> float:
            """Upper edge of the histogram bin holding the q-quantile (ms): within 2 % of it."""
            if not answered:
                return math.nan
            rank, seen = min(int(q * answered), answered - 1), 0
            for index, count in enumerate(counts):
                seen += count
                if seen > rank:
                    return math.exp((index + 1) * LATENCY_LOG_STEP) * 1e-3
            return math.exp(LATENCY_BINS * LATENCY_LOG_STEP) * 1e-3

        end = self._stopped_ns if self._stopped_ns is not None else steady_ns()
        elapsed = (end - self._started_ns) * 1e-9 if self._started_ns is not None else 0.0
        return {'samples_published': self._published, 'clocks_published': self._clocks_published,
                'samples_answered': answered,
                'commands_received': self._received, 'commands_rejected': self._rejected,
                'latency_ms': {'p50': quantile(0.5), 'p99': quantile(0.99), 'max': quantile(1.0),
                               'count': answered, 'relative_resolution': math.exp(LATENCY_LOG_STEP) - 1.0},
                'sample_rate_hz': self._published / elapsed if elapsed > 0 else 0.0,
                'wall_time_s': elapsed, 'sim_time_s': self.sim.time, 'rate_hz': self.run.rate,
                'lockstep': self.run.lockstep, 'lockstep_timeouts': self._lockstep_timeouts,
                'stale_events': self._stale_events, 'lag_events': self._lag_events, 'state': self._state}

    def flush_publishers(self, timeout_s: float = 1.0) -> None:
        """Before exiting: wait (bounded) until the reliable readers acknowledged the last samples."""
        from rclpy.duration import Duration
        for publisher in (self._sensors_pub, self._truth_pub):
            try:
                publisher.wait_for_all_acked(Duration(seconds=timeout_s))
            except Exception:  # noqa: BLE001 - the context may be going down already: nothing to wait for
                return

    def write_metrics(self) -> None:
        """Write `loop_metrics` to metrics_file, if one is set (at exit)."""
        if self.run.metrics_file:
            import json
            Path(self.run.metrics_file).write_text(json.dumps(self.loop_metrics(), indent=2, allow_nan=True))

    def _levels(self) -> tuple[int, int]:
        """The status levels, without building the statuses (cheap: called on every command)."""
        wall, step_rate, _ = self._window_rates()
        return self._simulation_level(wall, step_rate)[0][0], self._command_level()[0][0]

    def _new_window(self) -> None:
        """A new window for the rates and the rejected/clamped counts."""
        self._window_start_tick, self._window_start_sim = self.sim.ticks, self.sim.time
        self._window_rejected = self._window_clamped = 0


# --- the executable -----------------------------------------------------------------------------

def build_arg_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog='plant',
        usage='plant [-h] [--ros-args --params-file SCENE.yaml [-p NAME:=VALUE ...]]',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The tdrive plant node: steps the simulated drive, publishes tdrive/sensors,\n'
                    'tdrive/sim/truth, /clock and /diagnostics, and takes tdrive/thrust_cmd.',
        epilog='A scene is a ROS parameter file (section plant: ros__parameters:), e.g.\n'
               '  ros2 run tdrive plant --ros-args --params-file config/scenes/prototype.yaml\n'
               '  ros2 run tdrive plant --ros-args --params-file config/scenes/prototype.yaml '
               '-p real_time_factor:=0.0\n'
               'Parameters, units and ranges: ros2 param describe /plant NAME, or tdrive sim --list-parameters.\n'
               'Bad parameters: a one-line reason on stderr and exit status 2.')


def main(args: list[str] | None = None) -> int:
    def make_node(stop):
        node = PlantNode()
        node.on_done = lambda state: stop.done() or stop.set_result(state)
        return node

    def on_stop(node) -> None:
        node.write_metrics()
        node.flush_publishers()

    return node_main(build_arg_parser(), args, make_node, on_stop=on_stop,
                     exit_code=lambda stop, node: 1 if stop.done() and stop.result() == 'failed' else 0)


if __name__ == '__main__':
    sys.exit(main())
