"""The `plant` node: a thin rclpy shell over `PlantSimulator` (no physics here).

Run it with a scene, the standard way::

    ros2 run tdrive plant --ros-args --params-file config/scenes/prototype.yaml

A steady-clock timer steps the simulator one control period per sample (real time, free running,
or lockstep) and publishes ``tdrive/sensors``, ``tdrive/sim/truth`` and ``/clock``; it takes
``tdrive/thrust_cmd`` (non-finite rejected, out of range clamped, the last good thrust held with the
drive stopped when commands go stale). Those decisions are the pure `tdrive_sim.plant_run.PlantRun`'s.
Parameters: `tdrive_sim.scene.plant_declarations()` (the scene's and `PlantNodeParams`), read-only but `MUTABLE`.
Topics, QoS, timing and the sample and truth layouts: docs/design.md.
"""
from __future__ import annotations

import argparse
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from tdrive_control.interfaces import CLOCK_TOPIC, SENSORS_TOPIC, SIM_HARDWARE_ID, THRUST_TOPIC, TRUTH_TOPIC
from tdrive_control.nodes.diagnostics import Diagnostics, status
from tdrive_control.nodes.qos import CLOCK_QOS, LATCHED_STREAM_QOS, STREAM_QOS
from tdrive_control.nodes.ros_executor import GraphWait, node_main, steady_ns, wait_for_acks
from tdrive_control.nodes.ros_parameters import ParameterBinding
from tdrive_control.nodes.stamps import seconds_ns, stamp_ns, stamp_seconds
from tdrive_control.nodes.throttled_log import ThrottledLog
from tdrive_sim.nodes.plant_messages import PlantMessages
from tdrive_sim.plant_loop import MUTABLE, GraphCounts, build_params
from tdrive_sim.plant_run import PlantRun
from tdrive_sim.scene import plant_declarations

NODE_NAME = 'plant'
EXIT_POLL_PERIOD = 0.002
"""Wall seconds between checks for the last sample's answer before an exit_when_done exit."""


class PlantNode(Node):
    """The plant: steps `PlantSimulator`, publishes its sensors, truth and /clock, takes thrust."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.throttled_log = ThrottledLog(self.get_logger())
        decls = plant_declarations()
        self.parameters = ParameterBinding(self, decls, build_params, self._on_parameters,
                                           read_only=set(decls) - MUTABLE)
        self.plant, self.run, self.node_params, self.sensor_params = self.parameters.objects
        self.loop = PlantRun(*self.parameters.objects)
        self.sim, self.scheduler, self.report = self.loop.sim, self.loop.scheduler, self.loop.report
        self._state = 'running'
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._step_timer = self._exit_timer = self._graph_wait = None
        self._exit_deadline_ns = 0
        self.on_done = None
        """Called once when stepping ends (finished or failed); `main` uses it for exit_when_done."""
        self.messages = PlantMessages()
        self.diagnostics = Diagnostics(self, self._statuses, levels=self._levels,
                                       on_window=lambda: self.report.new_window(steady_ns()))
        events = self.diagnostics.publisher_events()
        self._sensors_pub = self.create_publisher(JointState, SENSORS_TOPIC, STREAM_QOS, event_callbacks=events)
        self._truth_pub = self.create_publisher(DiagnosticArray, TRUTH_TOPIC, LATCHED_STREAM_QOS,
                                                event_callbacks=events)
        self._clock_pub = (self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS, event_callbacks=events)
                           if self.node_params.publish_clock else None)
        self._thrust_sub = self.create_subscription(WrenchStamped, THRUST_TOPIC, self.on_thrust, STREAM_QOS,
                                                    event_callbacks=self.diagnostics.subscription_events(False))
        self.diagnostics.baseline()
        if self.node_params.wait_for_subscribers > 0 or self.node_params.wait_for_truth_subscribers > 0:
            self._state = 'waiting for the graph'
            self._graph_wait = GraphWait(self, lambda: self.loop.graph_ready(self._graph_counts()),
                                         self.node_params.graph_timeout, self._graph_answered)
        else:
            self._start_stepping()
        self.get_logger().info(self.loop.start_note())

    def _on_parameters(self, objects: tuple, changed: set) -> None:
        """An accepted run-time change (only the MUTABLE parameters can change)."""
        self.plant, self.run, self.node_params, self.sensor_params = objects
        if self.loop.set_params(self.node_params, self.sensor_params) and self._state == 'running':
            self._start_stepping()

    # --- stepping -------------------------------------------------------------------------------

    def _graph_counts(self) -> GraphCounts:
        return GraphCounts(self._sensors_pub.get_subscription_count(), self._truth_pub.get_subscription_count(),
                           self._thrust_sub.get_publisher_count())

    def _graph_answered(self, ready: bool) -> None:
        """Start stepping once the awaited peers have matched (docs/design.md, "The plant")."""
        if not ready:
            self.get_logger().warning(f'graph_timeout {self.node_params.graph_timeout:g} s: '
                                      f'{self._graph_counts().describe(self.node_params)}; stepping anyway')
        self._state = 'running'
        self._start_stepping()

    def _start_stepping(self) -> None:
        """(Re)make the stepping timer for the current real_time_factor, anchored at now."""
        if self.node_params.lockstep:
            # Event-driven: the sample goes out now, the next step follows its answer (`on_thrust`),
            # and a watchdog steps on without it after command_timeout of wall time.
            if self._step_timer is None:
                self._publish_sample()
                self._step_timer = self.create_timer(min(self.node_params.command_timeout, 0.05),
                                                     self._lockstep_watchdog, clock=self._steady)
            return
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
        self._step_timer = self.create_timer(self.loop.restart_pace(steady_ns()), self._tick, clock=self._steady)

    def _stop_stepping(self, state: str) -> None:
        self._state = state
        wait_for_answer = self.loop.stop(state, steady_ns())
        if self._step_timer is not None:
            self._step_timer.cancel()  # called from its own callback: cancel, not destroy
        self.diagnostics.publish()
        if self.on_done is None or not self.node_params.exit_when_done:
            return
        if wait_for_answer:  # at most command_timeout of wall time
            self._exit_deadline_ns = steady_ns() + int(self.node_params.command_timeout * 1e9)
            self._exit_timer = self.create_timer(EXIT_POLL_PERIOD, self._exit_when_answered, clock=self._steady)
            return
        self.on_done(state)

    def _exit_when_answered(self) -> None:
        if self._exit_timer is not None and (not self.loop.figures.awaiting or steady_ns() >= self._exit_deadline_ns):
            self._exit_timer.cancel()
            self._exit_timer = None
            self.on_done(self._state)

    def _lockstep_watchdog(self) -> None:
        if self.scheduler.overdue(steady_ns(), self.node_params.command_timeout):
            self.step_once()

    def _tick(self) -> None:
        """The stepping timer: the steps due."""
        for _ in range(self.loop.steps_due(steady_ns())):
            if not self.step_once():
                return

    def step_once(self) -> bool:
        """One control period; False once stepping has stopped."""
        if self._state != 'running' or not self.context.ok():
            return False
        thrust, stale, note = self.loop.thrust_for_step()
        if stale is not None:
            if stale:
                self.get_logger().error(note)
            else:
                self.get_logger().info(note)
            self.diagnostics.publish()
        self.sim.step(thrust)
        if self.sim.failure is not None:
            self.get_logger().error(f'plant failed: {self.sim.failure}; stepping stopped')
            self._stop_stepping('failed')
            return False
        self._publish_sample()
        if self.loop.finished:
            self.get_logger().info(f'duration {self.run.duration:g} s reached: stepping stopped')
            self._stop_stepping('finished')
            return False
        return True

    def _publish_sample(self) -> None:
        messages = self.messages
        sample = self.sim.sensors()
        stamp = messages.write_sensors(sample)
        # the sample first: the controller answers it while the truth is made and sent
        self._sensors_pub.publish(messages.joint)
        messages.write_truth(self.sim.truth(), stamp)
        self._truth_pub.publish(messages.truth)
        if self._clock_pub is not None and self.loop.clock_due():
            self._clock_pub.publish(messages.clock)
            self.loop.figures.clocks += 1
        self.loop.sent(seconds_ns(sample.stamp), sample.stamp, steady_ns(),
                       awaiting=self.node_params.lockstep and self._state == 'running')

    # --- thrust commands ------------------------------------------------------------------------

    def on_thrust(self, msg: WrenchStamped) -> None:
        """Take one thrust command (the subscription's callback; the loop bench's profile calls it too)."""
        stamp = msg.header.stamp
        verdict, note, step_now = self.loop.take_command(msg.wrench.force.x, stamp_seconds(stamp), stamp_ns(stamp),
                                                         steady_ns())
        if verdict.warning is not None:
            self.throttled_log.warning('rejected' if verdict.applied is None else 'clamped', verdict.warning)
        if note:
            self.get_logger().info(note)
        self.diagnostics.publish_if_levels_changed()
        if step_now:
            self.step_once()  # the answer to the last sample (lockstep): take the next step now

    # --- diagnostics ----------------------------------------------------------------------------

    def _levels(self) -> tuple[int, int]:
        """The status levels, without building the statuses (cheap: called on every command)."""
        return self.loop.levels(self._state, steady_ns(), self.diagnostics.incompatible_qos)

    def _statuses(self) -> list[DiagnosticStatus]:
        return [status(level, name, message, SIM_HARDWARE_ID, values) for level, name, message, values
                in self.loop.statuses(self._state, steady_ns(), self.diagnostics.incompatible_qos)]

    def loop_metrics(self) -> dict:
        """The loop's figures: samples out and answered, latency sample -> command (steady clock)."""
        return self.loop.loop_metrics(self._state, steady_ns())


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
               "Parameters: ros2 param describe /plant NAME (the scene's also: tdrive sim --list-parameters)\n"
               'Bad parameters: a one-line reason on stderr and exit status 2.')


def main(args: list[str] | None = None) -> int:
    def make_node(stop):
        node = PlantNode()
        node.on_done = lambda state: stop.done() or stop.set_result(state)
        return node

    def on_stop(node) -> None:
        node.loop.write_metrics(node._state, steady_ns())
        wait_for_acks((node._sensors_pub, node._truth_pub))  # the last samples reach their readers

    return node_main(build_arg_parser(), args, make_node, on_stop=on_stop,
                     exit_code=lambda stop, node: 1 if stop.done() and stop.result() == 'failed' else 0)


if __name__ == '__main__':
    sys.exit(main())
