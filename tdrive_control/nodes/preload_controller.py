"""The `preload_controller` node: a thin rclpy shell over `tdrive_control.controller.PreloadController`.

Run it the standard way::

    ros2 run tdrive preload_controller --ros-args -p use_sim_time:=true [--params-file FILE]

Every sensor sample is answered with exactly one thrust command on ``tdrive/thrust_cmd`` stamped
with it (header.frame_id ``tdrive_preload``, force.x = the thrust in N, never non-finite), also a
sample that cannot be used, which gets the held (last safe) thrust. The regime of a sample comes
from a `RegimeBuffer` (its own stamp's, else the latest before it); with ``regime_wait > 0`` a
sample waits at most that long for its own. The control law is the pure controller's; parameters
are the fields of `ControllerParams`, all changeable while running. Topics, QoS, pairing, time and
the parameter handling: docs/design.md.
"""
from __future__ import annotations

import argparse
import math
import sys
from collections import OrderedDict
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from tdrive_control.controller import Command, ControlInput, ControllerParams, ControlStatus, PreloadController
from tdrive_control.health import WARN, CommandHealth
from tdrive_control.interfaces import (ESTIMATE_KEYS, ESTIMATE_STATUS, ESTIMATE_TOPIC, HARDWARE_ID, REGIME_STATUS,
                                       REGIME_TOPIC, SENSORS_TOPIC, THRUST_FRAME_ID, THRUST_TOPIC, command_status)
from tdrive_control.model.regimes import Regime
from tdrive_control.nodes.control_node import ControlNode, fmt, read_joints, run_node
from tdrive_control.nodes.diagnostics import status as diagnostic_status
from tdrive_control.nodes.qos import LATCHED_STREAM_QOS, STREAM_QOS
from tdrive_control.nodes.ros_executor import steady_ns
from tdrive_control.nodes.stamps import stamp_ns, stamp_seconds
from tdrive_control.parameters import param
from tdrive_control.regime_buffer import DEFAULT_REGIME, RegimeBuffer

NODE_NAME = 'preload_controller'

CONTROLLER_NEEDS = (('axial', 'position'), ('axial', 'velocity'), ('arm', 'position'), ('embedment', 'position'),
                    ('preload', 'effort'), ('wheel', 'velocity'))
"""The (joint, field) pairs of a `ControlInput`, in its field order after stamp and regime."""

PENDING_LOOKS = 4
"""Looks per regime_wait for samples that waited that long for their regime (each a wake-up of the
executor): a sample waits between regime_wait and 1.25 regime_wait before the fallback."""
ESTIMATE_PERIOD = 0.1
"""Sample-time seconds between estimate messages at most; one goes out at once when the belief changes."""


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
        self._previous_key: int | None = None
        """The stamp (ns) of the sample received before the current one (regime_pairing previous)."""
        self.stale_timeout = self.controller.params.stale_timeout

        # regimes, for pairing
        self.regimes = RegimeBuffer()
        self.bad_regimes = 0
        self._regime_used = DEFAULT_REGIME
        self._pending: OrderedDict[int, tuple[JointState, int]] = OrderedDict()
        """Samples by the stamp of the regime they wait for (regime_wait > 0), with their arrival (ns)."""
        self._pending_timer = None
        self._make_pending_timer()

        # commands
        self.commands = 0
        self.last_command: Command | None = None
        self._last_thrust = 0.0
        self.health = CommandHealth()
        self.errors = 0
        self.nonfinite = 0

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
        self._estimate_sent: tuple | None = None
        self._estimate_sent_at = -math.inf
        self._regime_sub = self.create_subscription(DiagnosticArray, REGIME_TOPIC, self.on_regime, LATCHED_STREAM_QOS,
                                                    event_callbacks=events.subscription_events())
        self._sensors_sub = self.create_subscription(JointState, SENSORS_TOPIC, self.on_sensors, STREAM_QOS,
                                                     event_callbacks=events.subscription_events())
        self._start_watchdog()
        self.get_logger().info(f'answering {SENSORS_TOPIC} with {THRUST_TOPIC} (regimes from {REGIME_TOPIC}); '
                               f'stale after {self.stale_timeout:g} s')

    # --- parameters -------------------------------------------------------------------------------

    def _on_parameters(self, objects: dict, changed: set) -> None:
        new = objects[ControllerParams]
        if new != self.controller.params:
            self.controller.set_params(new)  # the pure controller's run-time change: keeps the loop's state
        if new.stale_timeout != self.stale_timeout:
            self.stale_timeout = new.stale_timeout
            self._start_watchdog()
        self.node_params = objects[ControllerNodeParams]
        self._make_pending_timer()

    def _make_pending_timer(self) -> None:
        """The look for samples that waited too long, only while samples may wait: an idle timer still
        costs the executor a wake-up per period."""
        wait = self.controller.params.regime_wait
        if self._pending_timer is not None:
            self.destroy_timer(self._pending_timer)
            self._pending_timer = None
        if wait > 0.0:
            self._pending_timer = self.create_timer(wait / PENDING_LOOKS, self._flush_pending, clock=self._steady)
        else:
            self._flush_pending()

    # --- regimes ----------------------------------------------------------------------------------

    def on_regime(self, msg: DiagnosticArray) -> None:
        """Keep one regime for pairing; answer the sample that waited for it."""
        status = next((s for s in msg.status if s.name == REGIME_STATUS), None)
        try:
            regime = Regime(status.message)
        except (AttributeError, ValueError):
            self.bad_regimes += 1
            self.throttled_log.warning('bad regime', f'regime message without a {REGIME_STATUS} status naming a '
                                                     'regime: ignored')
            return
        key = stamp_ns(msg.header.stamp)
        self.regimes.add(key, regime, _value(status, 'device_modulus'))
        waiting = self._pending.pop(key, None)
        if waiting is not None:
            self._answer(waiting[0], key)

    # --- sensor samples ---------------------------------------------------------------------------

    def on_sensors(self, msg: JointState) -> None:
        """Answer one sensor sample with a thrust command (`thrust_msg`, reused), or keep it for its regime."""
        self._note_arrival()
        key = stamp_ns(msg.header.stamp)
        if self.node_params.regime_pairing == 'previous':
            wanted, self._previous_key = self._previous_key, key
            if wanted is None:  # the first sample has no previous one: the default regime, deterministically
                self._answer(msg, None)
                return
        else:
            wanted = key
        if self.controller.params.regime_wait > 0.0 and wanted not in self.regimes:
            self._pending[wanted] = (msg, steady_ns())  # answered when its regime comes
            return
        self._answer(msg, wanted)

    def _flush_pending(self) -> None:
        """Answer the samples whose regime did not come within regime_wait, with the latest regime."""
        limit = steady_ns() - int(self.controller.params.regime_wait * 1e9)
        while self._pending:
            key, (msg, arrived) = next(iter(self._pending.items()))
            if arrived > limit and self.controller.params.regime_wait > 0.0:
                break
            del self._pending[key]
            self._answer(msg, key)

    def _answer(self, msg: JointState, regime_key: int | None) -> None:
        """The thrust command answering one sensor sample, with the regime for `regime_key` (None: the default)."""
        values, problem = read_joints(msg, CONTROLLER_NEEDS)
        stamp = msg.header.stamp
        t = stamp_seconds(stamp)
        regime = self.regimes.regime_for(regime_key)
        self._regime_used = regime
        now = self.get_clock().now().nanoseconds * 1e-9
        controller = self.controller
        try:
            modulus = self.regimes.payload if self.regimes.payload is not None else math.nan
            command = controller.update(ControlInput(t, regime, *values, modulus), now=now)
        except Exception as error:  # noqa: BLE001 - the pure code raised: hold, never crash the loop
            command = controller.hold(t, ControlStatus.HELD_ERROR, f'{type(error).__name__}: {error}')
            self.errors += 1
            self.health.window['errors'] += 1
            self.throttled_log.error('controller error',
                                     f'controller failed on the sample at {t:.6f} s: {error}; thrust held')
        thrust = command.thrust
        if not math.isfinite(thrust):  # never, by the controller's contract; never sent either
            self.nonfinite += 1
            self.health.window['errors'] += 1
            thrust = self._last_thrust
        self.thrust_msg.header.stamp = stamp
        self.thrust_msg.wrench.force.x = float(thrust)
        self._thrust_pub.publish(self.thrust_msg)
        self._last_thrust = thrust
        self._publish_estimate(command, stamp)
        self.commands += 1
        self.last_command = command
        self._account(command, problem)

    def _publish_estimate(self, command: Command, stamp) -> None:
        """What the controller believes of the device, on tdrive/estimate: at once when the ratios or
        their sources change, and every ESTIMATE_PERIOD of sample time otherwise."""
        estimate = command.estimate
        if estimate is None:
            return
        belief = (estimate.friction_ratio, estimate.friction_source, estimate.demand_ratio, estimate.demand_source,
                  command.contact_modulus)
        if belief == self._estimate_sent and command.stamp - self._estimate_sent_at < ESTIMATE_PERIOD:
            return
        self._estimate_sent, self._estimate_sent_at = belief, command.stamp
        texts = (fmt(estimate.friction_ratio), estimate.friction_source.value, fmt(estimate.demand_ratio),
                 estimate.demand_source.value, fmt(command.contact_modulus), fmt(estimate.traction),
                 fmt(estimate.utilisation), fmt(estimate.age))
        for item, text in zip(self._estimate_status.values, texts):
            item.value = text
        self._estimate_msg.header.stamp = stamp
        self._estimate_pub.publish(self._estimate_msg)

    def _account(self, command: Command, problem: str | None) -> None:
        """Counts for /diagnostics; publishes at once when this sample may change a status level."""
        if problem is not None:
            self.throttled_log.warning('bad sample', f'bad sensor sample: {problem}; thrust held')
        elif command.status.held:
            self.throttled_log.warning('held', f'thrust {command.text}')
        if self.health.count(command, problem, saturated=command.thrust >= self.controller.params.thrust_max,
                             old_regime=self.regimes.age > self.stale_timeout):
            self.diagnostics.publish_if_levels_changed()

    # --- diagnostics ------------------------------------------------------------------------------

    @property
    def bad_samples(self) -> int:
        return self.health.bad_samples

    def _reset_window(self) -> None:
        self.health.reset_window()

    def _command_level(self) -> tuple[int, str]:
        command = self.last_command
        mismatch = command is not None and command.status is ControlStatus.HELD_STALE and \
            self._clock_mismatch(command.stamp)
        return self.health.level(command, thrust_max=self.controller.params.thrust_max,
                                 regimes_received=self.regimes.received, default_regime=DEFAULT_REGIME.value,
                                 clock_mismatch=mismatch)

    def _clock_mismatch(self, stamp: float) -> bool:
        now = self.get_clock().now().nanoseconds * 1e-9
        return abs(now - stamp) > 1e6

    def _statuses(self) -> list[DiagnosticStatus]:
        problem = None
        health = self.health
        if health.window['bad']:
            problem = (WARN, f'{health.window["bad"]} bad sample(s) (last: {health.last_problem})')
        regimes = self.regimes
        inputs = self._input_status([
            ('bad_samples', str(self.bad_samples)),
            ('last_problem', health.last_problem),
            ('regimes_received', str(regimes.received)),
            (f'received:{REGIME_TOPIC}', str(regimes.received + self.bad_regimes)),  # against the detector's count
            ('bad_regimes', str(self.bad_regimes)),
        ], problem)
        level, message = self._command_level()
        command = self.last_command
        p = self.controller.params

        def value(name: str) -> str:
            return fmt(float(getattr(command, name))) if command is not None else ''

        ros_time = self.get_clock().now().nanoseconds * 1e-9
        commands = diagnostic_status(level, command_status(self.get_name()), message, HARDWARE_ID, [
            ('status', command.text if command else ''),
            ('thrust_N', fmt(float(self._last_thrust))),
            ('preload_target_N', value('preload_target')),
            ('mu', value('mu')),
            ('beta_rad', value('beta')),
            ('gamma_rad', value('gamma')),
            ('demand_N', value('demand')),
            ('last_stamp_s', f'{command.stamp:.9f}' if command else ''),
            ('node_time_s', f'{ros_time:.9f}'),
            ('commands', str(self.commands)),
            (f'published:{THRUST_TOPIC}', str(self.commands)),  # the recorder's and the report's loss count
            ('held', str(health.held)),
            ('last_held', health.last_held),
            ('errors', str(self.errors + self.nonfinite)),
            ('saturated_window', str(health.window['saturated'])),
            ('model_limited_window', str(health.window['limits'])),
            ('regime', self._regime_used.value),
            ('regime_matched', str(regimes.matched)),
            ('regime_latest', str(regimes.latest)),
            ('regime_none', str(regimes.none)),
            ('regime_age_s', fmt(float(regimes.age))),
            ('thrust_max_N', fmt(float(p.thrust_max))),
            ('integral_N', fmt(float(self.controller.integral))),
        ])
        return [inputs, commands]


def _value(status: DiagnosticStatus, key: str) -> float:
    """A float value of a status by key; NaN when it is absent or unreadable (the model then holds)."""
    for item in status.values:
        if item.key == key:
            try:
                return float(item.value)
            except ValueError:
                return math.nan
    return math.nan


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
