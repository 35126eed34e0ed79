"""The `preload_controller` node: a thin rclpy shell over `tdrive_control.controller.PreloadController`.

Run it the standard way::

    ros2 run tdrive preload_controller --ros-args -p use_sim_time:=true [--params-file FILE]

Every sensor sample is answered with exactly one thrust command on ``tdrive/thrust_cmd`` stamped
with it (header.frame_id ``tdrive_preload``, force.x = the thrust in N, never non-finite), also a
sample that cannot be used, which gets the held (last safe) thrust. The regime of a sample comes
from a `RegimeBuffer` (its own stamp's, else the latest before it); with ``regime_wait > 0`` a
sample waits at most that long for its own. The pairing, the answer, the estimate and the
diagnostic values are the pure `tdrive_control.controller_loop`'s; the control law is the pure
controller's; parameters are the fields of `ControllerParams` and `ControllerNodeParams`, all
changeable while running, and `OutputWaitParams` (when to take the first sample, read-only).
Topics, QoS, pairing, time and the parameter handling: docs/design.md.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from tdrive_control.controller import Command, ControllerParams, PreloadController
from tdrive_control.controller_loop import CONTROLLER_NEEDS, ControllerLoop, EstimateGate, SamplePairing, regime_reading
from tdrive_control.interfaces import (ESTIMATE_KEYS, ESTIMATE_STATUS, ESTIMATE_TOPIC, HARDWARE_ID, REGIME_STATUS,
                                       REGIME_TOPIC, SENSORS_TOPIC, THRUST_FRAME_ID, THRUST_TOPIC, command_status)
from tdrive_control.nodes.control_node import ControlNode, read_joints, run_node
from tdrive_control.nodes.diagnostics import status as diagnostic_status
from tdrive_control.nodes.qos import LATCHED_STREAM_QOS
from tdrive_control.nodes.ros_executor import steady_ns
from tdrive_control.nodes.stamps import stamp_ns, stamp_seconds
from tdrive_control.parameters import param

NODE_NAME = 'preload_controller'


@dataclass(frozen=True)
class ControllerNodeParams:
    """The node's own parameters (the controller's are `ControllerParams`)."""

    regime_pairing: str = param('own', '', doc='the regime a sample is answered with: own (the regime of its own '
                                               'stamp, else the latest before it) or previous (the regime of the '
                                               'sample before it: with regime_wait the controller then never waits '
                                               "for the detector's hop on this sample, and a lockstep run is still "
                                               'deterministic; docs/loop.md)',
                                choices=('own', 'previous'))


class PreloadControllerNode(ControlNode):
    """Answers every sensor sample with a thrust command; publishes tdrive/thrust_cmd and /diagnostics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, (ControllerParams, ControllerNodeParams), **kwargs)
        self.controller = PreloadController(self.parameters.objects[ControllerParams])
        self.node_params: ControllerNodeParams = self.parameters.objects[ControllerNodeParams]
        self.stale_timeout = self.controller.params.stale_timeout
        self.loop = ControllerLoop(self.controller)
        self.regimes = self.loop.regimes
        self.pairing = SamplePairing(self.node_params.regime_pairing, self.controller.params.regime_wait)
        self._pending_timer = None
        self._make_pending_timer()
        self.estimates = EstimateGate()

        self.thrust_msg = WrenchStamped()
        self.thrust_msg.header.frame_id = THRUST_FRAME_ID
        events = self.diagnostics
        self._thrust_pub = self.create_publisher(WrenchStamped, THRUST_TOPIC, LATCHED_STREAM_QOS,
                                                 event_callbacks=events.publisher_events())
        self._estimate_pub = self.create_publisher(DiagnosticArray, ESTIMATE_TOPIC, LATCHED_STREAM_QOS,
                                                   event_callbacks=events.publisher_events())
        self._estimate_status = DiagnosticStatus(name=ESTIMATE_STATUS, hardware_id=HARDWARE_ID)
        self._estimate_status.values = [KeyValue(key=key) for key in ESTIMATE_KEYS]
        self._estimate_msg = DiagnosticArray(status=[self._estimate_status])
        self._regime_sub = self.create_subscription(DiagnosticArray, REGIME_TOPIC, self.on_regime, LATCHED_STREAM_QOS,
                                                    event_callbacks=events.subscription_events())
        self.outputs = (self._thrust_pub, self._estimate_pub)
        self._take_sensors(self._thrust_pub, self.on_sensors)
        self._start_watchdog()
        self.get_logger().info(f'answering {SENSORS_TOPIC} with {THRUST_TOPIC} (regimes from {REGIME_TOPIC}); '
                               f'stale after {self.stale_timeout:g} s')

    # the loop's counts, read through the node
    @property
    def last_command(self) -> Command | None:
        return self.loop.last_command

    @property
    def bad_samples(self) -> int:
        return self.loop.health.bad_samples

    @property
    def errors(self) -> int:
        return self.loop.errors

    @property
    def nonfinite(self) -> int:
        return self.loop.nonfinite

    # --- parameters -------------------------------------------------------------------------------

    def _on_parameters(self, objects: dict, changed: set) -> None:
        new = objects[ControllerParams]
        if new != self.controller.params:
            self.controller.set_params(new)  # the pure controller's run-time change: keeps the loop's state
        if new.stale_timeout != self.stale_timeout:
            self.stale_timeout = new.stale_timeout
            self._start_watchdog()
        self.node_params = objects[ControllerNodeParams]
        self.pairing.pairing, self.pairing.wait = self.node_params.regime_pairing, new.regime_wait
        self._make_pending_timer()

    def _make_pending_timer(self) -> None:
        """The look for samples that waited too long, only while samples may wait: an idle timer still
        costs the executor a wake-up per period."""
        if self._pending_timer is not None:
            self.destroy_timer(self._pending_timer)
            self._pending_timer = None
        period = self.pairing.look_period()
        if period is not None:
            self._pending_timer = self.create_timer(period, self._answer_overdue, clock=self._steady)
        else:
            self._answer_overdue()

    def _answer_overdue(self) -> None:
        """Answer the samples whose regime did not come within regime_wait, with the latest regime."""
        for msg, key in self.pairing.overdue(steady_ns()):
            self._answer(msg, key)

    # --- regimes and sensor samples ---------------------------------------------------------------

    def on_regime(self, msg: DiagnosticArray) -> None:
        """Keep one regime for pairing; answer the sample that waited for it."""
        reading = regime_reading(msg.status)
        if reading is None:
            self.loop.bad_regimes += 1
            self.throttled_log.warning('bad regime', f'regime message without a {REGIME_STATUS} status naming a '
                                                     'regime: ignored')
            return
        key = stamp_ns(msg.header.stamp)
        self.regimes.add(key, *reading)
        waiting = self.pairing.arrived(key)
        if waiting is not None:
            self._answer(waiting, key)

    def on_sensors(self, msg: JointState) -> None:
        """Answer one sensor sample with a thrust command (`thrust_msg`, reused), or keep it for its regime."""
        self._note_arrival()
        ready = self.pairing.offer(msg, stamp_ns(msg.header.stamp), self.regimes, steady_ns())
        if ready is not None:
            self._answer(*ready)

    def _answer(self, msg: JointState, regime_key: int | None) -> None:
        """The thrust command answering one sensor sample, with the regime for `regime_key` (None: the default)."""
        values, problem = read_joints(msg, CONTROLLER_NEEDS)
        stamp = msg.header.stamp
        command, error, notable = self.loop.answer(stamp_seconds(stamp), regime_key, values, problem, self._now())
        if error is not None:
            self.throttled_log.error('controller error', error)
        self.thrust_msg.header.stamp = stamp
        self.thrust_msg.wrench.force.x = float(self.loop.thrust)
        self._thrust_pub.publish(self.thrust_msg)
        estimate = self.estimates.values(command)
        if estimate is not None:  # what the controller believes of the device, on tdrive/estimate
            for item, text in zip(self._estimate_status.values, estimate):
                item.value = text
            self._estimate_msg.header.stamp = stamp
            self._estimate_pub.publish(self._estimate_msg)
        if problem is not None:
            self.throttled_log.warning('bad sample', f'bad sensor sample: {problem}; thrust held')
        elif command.status.held:
            self.throttled_log.warning('held', f'thrust {command.text}')
        if notable:
            self.diagnostics.publish_if_levels_changed()

    # --- diagnostics ------------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reset_window(self) -> None:
        self.loop.health.reset_window()

    def _statuses(self) -> list[DiagnosticStatus]:
        problem, values = self.loop.input_report()
        inputs = self._input_status(values, problem)
        ros_time = self._now()
        level, message = self.loop.command_level(ros_time)
        return [inputs, diagnostic_status(level, command_status(self.get_name()), message, HARDWARE_ID,
                                          self.loop.command_values(ros_time))]


def build_arg_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME,
        usage=f'{NODE_NAME} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...]]',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The tdrive preload controller: answers every tdrive/sensors sample with a preload-motor\n'
                    'thrust on tdrive/thrust_cmd, using the regime from tdrive/regime and the model.',
        epilog='Examples:\n'
               f'  ros2 run tdrive {NODE_NAME} --ros-args -p use_sim_time:=true\n'
               f'  ros2 run tdrive {NODE_NAME} --ros-args -p feedback_gain:=1.0 -p thrust_max:=100.0\n'
               f'Parameters, units and ranges: ros2 param describe /{NODE_NAME} NAME.\n'
               'Bad parameters: a one-line reason on stderr and exit status 2.')


def main(args: list[str] | None = None) -> int:
    return run_node(PreloadControllerNode, build_arg_parser(), args)


if __name__ == '__main__':
    sys.exit(main())
