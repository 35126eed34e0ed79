"""The `plant` node: a thin rclpy shell over `PlantSimulator` (no physics here).

Run it with a scene, the standard way::

    ros2 run tdrive plant --ros-args --params-file config/scenes/prototype.yaml

A steady-clock timer steps the simulator one control period per sample (`StepScheduler`: real time,
free running, or lockstep) and publishes ``tdrive/sensors``, ``tdrive/sim/truth`` and ``/clock``;
``tdrive/thrust_cmd`` is taken by `CommandSupervisor` (non-finite rejected, out of range clamped,
the last good thrust held with the drive stopped when commands go stale). Parameters: every entry of
`tdrive_sim.scene.plant_declarations()`, read-only but `MUTABLE`. Topics, QoS, timing and the
sample and truth layouts: docs/design.md.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from tdrive_control.interfaces import (CLOCK_TOPIC, REGIME_TOPIC, SENSORS_TOPIC, SIM_HARDWARE_ID, THRUST_TOPIC,
                                       TRUTH_TOPIC)
from tdrive_control.nodes.diagnostics import Diagnostics, status
from tdrive_control.nodes.qos import CLOCK_QOS, LATCHED_STREAM_QOS, STREAM_QOS
from tdrive_control.nodes.ros_executor import node_main, steady_ns
from tdrive_control.nodes.ros_parameters import ParameterBinding
from tdrive_control.nodes.stamps import seconds_ns, stamp_ns, stamp_seconds
from tdrive_control.nodes.throttled_log import ThrottledLog
from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.sensors import SensorParams
from tdrive_sim.physics.simulator import PlantSimulator
from tdrive_sim.nodes.plant_messages import PlantMessages
from tdrive_sim.plant_loop import (MUTABLE, CommandSupervisor, GraphCounts, LoopFigures, PlantReport, StepScheduler,
                                   build_params, sensor_model_for)
from tdrive_sim.scene import RunParams, plant_declarations

NODE_NAME = 'plant'
GRAPH_POLL_PERIOD = 0.02
"""Wall seconds between looks, before stepping, for the awaited peers in the graph."""
EXIT_POLL_PERIOD = 0.002
"""Wall seconds between checks for the last sample's answer before an exit_when_done exit."""
FREE_RUN_STEPS = 1
"""Steps per call of the free-running timer (1: the executor serves other work between every step)."""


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
        self.commands = CommandSupervisor(self.plant.thrust_max, run.command_timeout, bool(run.thrust_times))
        if not self.commands.has_profile:
            self.sim.hold_drive(True)  # no profile: zero thrust, drive stopped until the first command
        self.scheduler = StepScheduler(run.rate, run.real_time_factor)
        self.figures = LoopFigures()
        self.report = PlantReport(self.sim, self.commands, self.scheduler, self.figures)
        self._state = 'running'
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._step_timer = self._exit_timer = self._graph_timer = None
        self._exit_deadline_ns = 0
        self.on_done = None
        """Called once when stepping ends (finished or failed); `main` uses it for exit_when_done."""
        self.messages = PlantMessages()
        self._clock_every = max(1, round(run.clock_period * run.rate))  # steps between /clock messages
        self.diagnostics = Diagnostics(self, self._statuses, levels=self._levels,
                                       on_window=lambda: self.report.new_window(steady_ns()))
        events = self.diagnostics.publisher_events()
        self._sensors_pub = self.create_publisher(JointState, SENSORS_TOPIC, STREAM_QOS, event_callbacks=events)
        self._truth_pub = self.create_publisher(DiagnosticArray, TRUTH_TOPIC, LATCHED_STREAM_QOS,
                                                event_callbacks=events)
        self._clock_pub = (self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS, event_callbacks=events)
                           if run.publish_clock else None)
        self._thrust_sub = self.create_subscription(WrenchStamped, THRUST_TOPIC, self.on_thrust, STREAM_QOS,
                                                    event_callbacks=self.diagnostics.subscription_events(False))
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
            'thrust before the first command: '
            + ('the open-loop profile' if self.commands.has_profile else '0 N, drive held'))

    def _on_parameters(self, objects: tuple[PlantParams, RunParams, SensorParams], changed: set) -> None:
        """An accepted run-time change (only the MUTABLE parameters can change)."""
        self.plant, run, sensors = objects
        old_run, self.run = self.run, run
        self.commands.command_timeout = run.command_timeout
        if sensors != self.sensor_params:
            self.sensor_params = sensors
            self.sim.sensor_model = sensor_model_for(sensors, self.sim.sensor_model)
        if run.real_time_factor != old_run.real_time_factor and self._state == 'running':
            self._start_stepping()

    # --- stepping -------------------------------------------------------------------------------

    def _check_graph(self) -> None:
        """Start stepping once the awaited peers are in the graph (docs/design.md, "The plant")."""
        run, regimes, commands = self.run, self.run.wait_for_regime_subscribers, self.run.wait_for_command_subscribers
        counts = GraphCounts(self._sensors_pub.get_subscription_count(), self._thrust_sub.get_publisher_count(),
                             self.count_publishers(REGIME_TOPIC) if regimes else 0,
                             self.count_subscribers(REGIME_TOPIC) if regimes else 0,
                             self.count_subscribers(THRUST_TOPIC) if commands else 0)
        ready = counts.ready(run, self.commands.has_profile)
        if not ready and steady_ns() < self._graph_deadline_ns:
            return
        self.destroy_timer(self._graph_timer)
        self._graph_timer = None
        if not ready:
            self.get_logger().warning(f'graph_timeout {run.graph_timeout:g} s: {counts.describe(run)}; stepping anyway')
        self._state = 'running'
        self._start_stepping()

    def _start_stepping(self) -> None:
        """(Re)make the stepping timer for the current real_time_factor, anchored at now."""
        if self.run.lockstep:
            # Event-driven: the sample goes out now, the next step follows its answer (`on_thrust`),
            # and a watchdog steps on without it after command_timeout of wall time.
            if self._step_timer is None:
                self._publish_sample()
                self._step_timer = self.create_timer(min(self.run.command_timeout, 0.05), self._lockstep_watchdog,
                                                     clock=self._steady)
            return
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
        now = steady_ns()
        self.scheduler.restart(now, self.sim.ticks, self.run.real_time_factor)
        self.report.new_window(now)  # the achieved rate is measured from here
        self._step_timer = self.create_timer(self.scheduler.timer_period(), self._tick, clock=self._steady)

    def _stop_stepping(self, state: str) -> None:
        self._state = state
        self.figures.stopped_ns = steady_ns()
        if self._step_timer is not None:
            self._step_timer.cancel()  # called from its own callback: cancel, not destroy
        self.scheduler.awaiting = None
        self.diagnostics.publish()
        if self.on_done is None or not self.run.exit_when_done:
            return
        if state == 'finished' and self.commands.last_command is not None and self.figures.awaiting:
            # the answer to the last sample is on its way: wait (at most command_timeout of wall time),
            # or it would be counted as lost for no fault of the loop
            self._exit_deadline_ns = steady_ns() + int(self.run.command_timeout * 1e9)
            self._exit_timer = self.create_timer(EXIT_POLL_PERIOD, self._exit_when_answered, clock=self._steady)
            return
        self.on_done(state)

    def _exit_when_answered(self) -> None:
        if self._exit_timer is not None and (not self.figures.awaiting or steady_ns() >= self._exit_deadline_ns):
            self._exit_timer.cancel()
            self._exit_timer = None
            self.on_done(self._state)

    def _lockstep_watchdog(self) -> None:
        if self.scheduler.overdue(steady_ns(), self.run.command_timeout):
            self.step_once()

    def _tick(self) -> None:
        """The stepping timer: the steps due (free running: `FREE_RUN_STEPS`)."""
        free = self.scheduler.real_time_factor == 0.0
        for _ in range(FREE_RUN_STEPS if free else self.scheduler.due(steady_ns(), self.sim.ticks)):
            if not self.step_once():
                return

    def _thrust_for_step(self) -> float:
        """The thrust to hold over the next step; stale commands stop the drive."""
        sim, commands = self.sim, self.commands
        thrust, stale = commands.thrust(sim.time, self.run.open_loop_thrust)
        if stale is not None:
            sim.hold_drive(stale)
            if stale:
                self.get_logger().error(commands.stale_note(sim.time))
            else:
                self.get_logger().info('thrust commands are back: drive resumed')
            self.diagnostics.publish()
        return thrust

    def step_once(self) -> bool:
        """One control period; False once stepping has stopped."""
        if self._state != 'running' or not self.context.ok():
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
        sim, messages = self.sim, self.messages
        sample = sim.sensors()
        stamp = messages.write_sensors(sample)
        # the sample first: the controller answers it while the truth is made and sent
        self._sensors_pub.publish(messages.joint)
        messages.write_truth(sim.truth(), stamp)
        self._truth_pub.publish(messages.truth)
        if self._clock_pub is not None and (sim.ticks % self._clock_every == 0 or sim.ticks >= self._end_tick):
            self._clock_pub.publish(messages.clock)
            self.figures.clocks += 1
        now = steady_ns()
        self.figures.sent(seconds_ns(sample.stamp), now)
        if self.run.lockstep and self._state == 'running':
            self.scheduler.await_answer(sample.stamp, now)

    # --- thrust commands ------------------------------------------------------------------------

    def on_thrust(self, msg: WrenchStamped) -> None:
        """Take one thrust command (the subscription's callback; the loop bench's profile calls it too)."""
        stamp = stamp_seconds(msg.header.stamp)
        verdict = self.commands.take(msg.wrench.force.x, stamp, self.sim.time)
        if verdict.warning is not None:
            self.throttled_log.warning('rejected' if verdict.applied is None else 'clamped', verdict.warning)
        if verdict.applied is None:
            self.diagnostics.publish_if_levels_changed()
            return
        if verdict.first:
            has_profile = self.commands.has_profile
            self.get_logger().info('first thrust command: following the commands'
                                   + (' (open-loop profile ends)' if has_profile else '; drive released'))
            if not has_profile:
                self.sim.hold_drive(False)
        self.figures.answered(stamp_ns(msg.header.stamp), steady_ns())
        self.diagnostics.publish_if_levels_changed()
        if self.scheduler.answered(stamp, self.run.period):
            self.step_once()  # the answer to the last sample (lockstep): take the next step now

    # --- diagnostics ----------------------------------------------------------------------------

    def _levels(self) -> tuple[int, int]:
        """The status levels, without building the statuses (cheap: called on every command)."""
        return self.report.levels(self._state, self.run, steady_ns(), self.diagnostics.incompatible_qos)

    def _statuses(self) -> list[DiagnosticStatus]:
        return [status(level, name, message, SIM_HARDWARE_ID, values) for level, name, message, values
                in self.report.statuses(self._state, self.run, steady_ns(), self.diagnostics.incompatible_qos)]

    def loop_metrics(self) -> dict:
        """The loop's figures: samples out and answered, latency sample -> command (steady clock)."""
        return self.report.loop_metrics(self._state, self.run, steady_ns())

    def flush_publishers(self, timeout_s: float = 1.0) -> None:
        """Before exiting: wait (bounded) until the reliable readers acknowledged the last samples."""
        for publisher in (self._sensors_pub, self._truth_pub):
            try:
                publisher.wait_for_all_acked(Duration(seconds=timeout_s))
            except Exception:  # noqa: BLE001 - the context may be going down already: nothing to wait for
                return

    def write_metrics(self) -> None:
        """Write `loop_metrics` to metrics_file, if one is set (at exit)."""
        if self.run.metrics_file:
            Path(self.run.metrics_file).write_text(json.dumps(self.loop_metrics(), indent=2, allow_nan=True))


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
