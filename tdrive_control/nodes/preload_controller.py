"""The `preload_controller` node: a thin rclpy shell over `tdrive_control.controller.PreloadController`.

Run it the standard way::

    ros2 run tdrive preload_controller --ros-args -p use_sim_time:=true [--params-file FILE]

Every sensor sample is answered with exactly one thrust command stamped with it - also a sample
that cannot be used, which gets the held (last safe) thrust. The control law is the pure
controller's; this node pairs messages, keeps time and reports.

Topics (QoS chosen on purpose)
------------------------------
* ``tdrive/sensors`` (sensor_msgs/JointState), subscribed: reliable, keep-last 1000, volatile (the
  plant's `STREAM_QOS`). ``tdrive/regime`` (diagnostic_msgs/DiagnosticArray), subscribed, and
  ``tdrive/thrust_cmd`` (geometry_msgs/WrenchStamped), published: the same but transient-local
  (`LATCHED_STREAM_QOS`): the regimes of the first samples arrive however late this node matched the
  detector, and a recorder that matches late still gets the first commands (see
  `tdrive_control.nodes.interfaces`). A regime source must therefore publish transient-local; the
  plant's command reader is volatile (a restarted controller's history is never applied).
  Incompatible peers are logged and shown on /diagnostics; middleware losses are counted where the
  RMW reports them.
* ``/diagnostics``: default QoS (reliable, depth 10), every second of wall time and at once when a
  status level changes.

The thrust command: header.stamp = the stamp of the sensor sample it answers (copied),
header.frame_id ``tdrive_preload``, force.x = the thrust in N, every other field 0. It is finite and
within [0, thrust_max] by the pure controller's contract; the node still never publishes a
non-finite value (it would send the last one instead and report it).

Sensor sample: joints by NAME - ``axial`` position (m) and velocity (m/s), ``arm`` position (rad),
``embedment`` position (m), ``preload`` effort (N) (the wheel's spin is the detector's business). A
missing joint or field, or a non-finite value, is passed on as NaN, so the controller holds the last
safe thrust (status ``held: non-finite reading``); the node publishes that thrust and reports the
precise problem (which joint, which field) on /diagnostics, WARN.

Pairing a sample with its regime
--------------------------------
Regimes are kept in a stamp-keyed buffer (`REGIME_BUFFER` entries, by exact integer-nanosecond
stamp). A sample is processed the moment it arrives, with the regime of its own stamp when that
has arrived, else with the latest regime at or before its stamp (else the newest one), and the
fallback is counted (``regime_matched`` / ``regime_latest`` / ``regime_none`` on /diagnostics).
With ``regime_wait > 0`` a sample whose regime has not arrived waits for it (at most regime_wait of
wall time, then the fallback): each command then depends only on its own sample and regime, which
makes a lockstep run deterministic (`tdrive run --lockstep` sets it).
Before any regime has arrived the controller runs with ``unloaded`` (the detector's own initial
state: the controller then engages at ``engage_preload``) and says so (WARN).

The node does NOT wait for the regime of a sample. The detector answers a sample after it arrives,
so waiting would add its hop (~0.1-0.3 ms here) to every command's latency; at the plant's 1 kHz
that pushes commands past the plant's next step. The regime that is used instead is at most a
sample or two older, and the detector's own dwell (3 ms) and filter (4 ms) make it no worse a
judgement of the same instant. When the controller lags the detector (a replay, a stall), the
exact pairing happens by itself. A regime more than ``stale_timeout`` older than the sample it
serves is reported (WARN: the detector is silent or far behind).

Time and stale input
--------------------
``now`` for the pure controller's stale check is the node's clock, ROS time: with
``use_sim_time`` and the plant's /clock that is sim time, so a reading older than ``stale_timeout``
of sim time is held (``held: stale reading``, ERROR). A watchdog timer on the STEADY clock also
reports stale input (ERROR) when no sensor sample has arrived for ``stale_timeout`` of wall time:
sim time stops with the plant, so only a wall-clock watchdog can see a plant (or link) that died.
The watchdog only reports: with no sample there is nothing to answer, and the plant holds its last
command and stops its drive on its own command timeout.

Parameters
----------
Every field of `ControllerParams` is a ROS parameter with a descriptor (doc, unit, range as
``floating_point_range`` / ``integer_range``), validated by `tdrive_control.parameters` exactly as
in the detector node (`tdrive_control.nodes.ros_parameters.ParameterBinding`: on-set callback registered before declaring,
ints accepted for doubles, `build` with the cross-field `check()`, a rejection returns the one-line
reason and keeps the old value, bad start-up values exit with status 2). Every parameter can change
while running: the new `ControllerParams` goes to `PreloadController.set_params`, which rebuilds what
the controller derives from its parameters (Hertz contact, rubber model, preload_max, pivot height,
its cache of preload roots) and keeps the loop's state - thrust, integral, last stamp, stage count,
slip factor, transition. A gain change is therefore not bumpless (the command moves by the new
gain's share of the same error), but it is rate-limited like any other change.

Executor: `rclpy.experimental.EventsExecutor`, SingleThreadedExecutor if it cannot be made.
"""
from __future__ import annotations

import argparse
import math
import sys
from collections import OrderedDict

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.event_handler import PublisherEventCallbacks
from sensor_msgs.msg import JointState

from tdrive_control.controller import Command, ControlInput, ControllerParams, PreloadController
from tdrive_control.model.regimes import Regime
from tdrive_control.nodes.interfaces import LATCHED_STREAM_QOS, REGIME_TOPIC, SENSORS_TOPIC, STREAM_QOS, THRUST_TOPIC
from tdrive_control.nodes.stage_detector import (ERROR, HARDWARE_ID, OK, REGIME_STATUS, WARN, ControlNode, fmt,
                                                 read_joints, run_node, stamp_ns, stamp_seconds,
                                                 subscription_events)
from tdrive_control.nodes.ros_executor import steady_ns

NODE_NAME = 'preload_controller'
FRAME_ID = 'tdrive_preload'

CONTROLLER_NEEDS = (('axial', 'position'), ('axial', 'velocity'), ('arm', 'position'), ('embedment', 'position'),
                    ('preload', 'effort'))
"""The (joint, field) pairs of a `ControlInput`, in its field order after stamp and regime."""

REGIME_BUFFER = 64
"""Regimes kept for pairing (64 ms at 1 kHz)."""
DEFAULT_REGIME = Regime.UNLOADED
"""The regime before any has arrived: the detector's initial state."""
MODEL_LIMITS = ('limited: traction margin', 'limited: drive torque')
"""Command notes that mean the model cannot give what the regime asks for (WARN)."""
SEVERE_HOLDS = ('held: stale', 'held: controller error')
"""Holds that make the command status ERROR while they last (the others are WARN)."""


class PreloadControllerNode(ControlNode):
    """Answers every sensor sample with a thrust command; publishes tdrive/thrust_cmd and /diagnostics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, (ControllerParams,), **kwargs)
        self.controller = PreloadController(self.parameters.objects[ControllerParams])
        self.stale_timeout = self.controller.params.stale_timeout

        # regimes, for pairing
        self._regimes: OrderedDict[int, Regime] = OrderedDict()
        self.regimes_received = 0
        self.bad_regimes = 0
        self.regime_matched = self.regime_latest = self.regime_none = 0
        self._regime_used = DEFAULT_REGIME
        self._pending: OrderedDict[int, tuple[JointState, int]] = OrderedDict()
        """Samples waiting for the regime of their own stamp (regime_wait > 0), with their arrival (ns)."""
        self._pending_timer = self.create_timer(0.005, self._flush_pending, clock=self._steady)
        self._regime_age = math.nan  # sample stamp - stamp of the regime used (s)

        # commands
        self.commands = 0
        self.last_command: Command | None = None
        self._last_thrust = 0.0
        self.bad_samples = 0
        self.held = 0
        self.errors = 0
        self.nonfinite = 0
        self._last_problem = ''
        self._last_held = ''
        self._window = {'bad': 0, 'held': 0, 'limits': 0, 'saturated': 0, 'errors': 0, 'old_regime': 0}
        self._last_limit = ''
        self._severe = False

        self._thrust_msg = WrenchStamped()
        self._thrust_msg.header.frame_id = FRAME_ID
        self._thrust_pub = self.create_publisher(
            WrenchStamped, THRUST_TOPIC, LATCHED_STREAM_QOS,
            event_callbacks=PublisherEventCallbacks(incompatible_qos=self._on_incompatible_qos))
        self._regime_sub = self.create_subscription(DiagnosticArray, REGIME_TOPIC, self._on_regime, LATCHED_STREAM_QOS,
                                                    event_callbacks=subscription_events(self))
        self._sensors_sub = self.create_subscription(JointState, SENSORS_TOPIC, self._on_sensors, STREAM_QOS,
                                                     event_callbacks=subscription_events(self))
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

    # --- regimes ----------------------------------------------------------------------------------

    def _on_regime(self, msg: DiagnosticArray) -> None:
        status = next((s for s in msg.status if s.name == REGIME_STATUS), None)
        try:
            regime = Regime(status.message)
        except (AttributeError, ValueError):
            self.bad_regimes += 1
            self.throttled_log.warning('bad regime', f'regime message without a {REGIME_STATUS} status naming a '
                                                     'regime: ignored')
            return
        key = stamp_ns(msg.header.stamp)
        regimes = self._regimes
        regimes[key] = regime
        regimes.move_to_end(key)
        if len(regimes) > REGIME_BUFFER:
            regimes.popitem(last=False)
        self.regimes_received += 1
        waiting = self._pending.pop(key, None)
        if waiting is not None:
            self._answer(waiting[0])

    def _regime_for(self, key: int) -> Regime:
        """The regime of stamp `key`, else the latest at or before it, else the newest, else the default."""
        regimes = self._regimes
        regime = regimes.get(key)
        if regime is not None:
            self.regime_matched += 1
            self._regime_age = 0.0
            return regime
        if not regimes:
            self.regime_none += 1
            self._regime_age = math.nan
            return DEFAULT_REGIME
        self.regime_latest += 1
        for stamp in reversed(regimes):
            if stamp <= key:
                self._regime_age = (key - stamp) * 1e-9
                return regimes[stamp]
        stamp = next(reversed(regimes))
        self._regime_age = (key - stamp) * 1e-9
        return regimes[stamp]

    # --- sensor samples ---------------------------------------------------------------------------

    def _on_sensors(self, msg: JointState) -> None:
        self._note_arrival()
        key = stamp_ns(msg.header.stamp)
        if self.controller.params.regime_wait > 0.0 and key not in self._regimes:
            self._pending[key] = (msg, steady_ns())  # answered when its regime comes
            return
        self._answer(msg)

    def _flush_pending(self) -> None:
        """Answer the samples whose regime did not come within regime_wait, with the latest regime."""
        limit = steady_ns() - int(self.controller.params.regime_wait * 1e9)
        while self._pending:
            key, (msg, arrived) = next(iter(self._pending.items()))
            if arrived > limit and self.controller.params.regime_wait > 0.0:
                break
            del self._pending[key]
            self._answer(msg)

    def _answer(self, msg: JointState) -> None:
        """The thrust command answering one sensor sample."""
        values, problem = read_joints(msg, CONTROLLER_NEEDS)
        stamp = msg.header.stamp
        t = stamp_seconds(stamp)
        regime = self._regime_for(stamp_ns(stamp))
        self._regime_used = regime
        now = self.get_clock().now().nanoseconds * 1e-9
        controller = self.controller
        try:
            command = controller.update(ControlInput(t, regime, *values), now=now)
        except Exception as error:  # noqa: BLE001 - the pure code raised: hold, never crash the loop
            command = controller.hold(t, f'controller error: {type(error).__name__}: {error}')
            self.errors += 1
            self._window['errors'] += 1
            self.throttled_log.error('controller error',
                                     f'controller failed on the sample at {t:.6f} s: {error}; thrust held')
        thrust = command.thrust
        if not math.isfinite(thrust):  # never, by the controller's contract; never sent either
            self.nonfinite += 1
            self._window['errors'] += 1
            thrust = self._last_thrust
        self._thrust_msg.header.stamp = stamp
        self._thrust_msg.wrench.force.x = float(thrust)
        self._thrust_pub.publish(self._thrust_msg)
        self._last_thrust = thrust
        self.commands += 1
        self.last_command = command
        self._account(command, problem)

    def _account(self, command: Command, problem: str | None) -> None:
        """Counts for /diagnostics; publishes at once when this sample may change a status level
        (the first of a kind in the reporting window, entering or leaving an ERROR hold)."""
        window = self._window
        notable = False
        if problem is not None:
            self.bad_samples += 1
            window['bad'] += 1
            notable |= window['bad'] == 1
            self._last_problem = problem
            self.throttled_log.warning('bad sample', f'bad sensor sample: {problem}; thrust held')
        status = command.status
        if status.startswith('held'):
            self.held += 1
            window['held'] += 1
            notable |= window['held'] == 1
            self._last_held = f'{status} ({problem})' if problem else status
            if not problem:
                self.throttled_log.warning('held', f'thrust {status}')
        elif status.startswith(MODEL_LIMITS):
            window['limits'] += 1
            notable |= window['limits'] == 1
            self._last_limit = status
        if command.thrust >= self.controller.params.thrust_max:
            window['saturated'] += 1
            notable |= window['saturated'] == 1
        if self._regime_age > self.stale_timeout:
            window['old_regime'] += 1
            notable |= window['old_regime'] == 1
        severe = status.startswith(SEVERE_HOLDS)
        if severe != self._severe:
            self._severe = severe
            notable = True
        if notable or window['errors'] == 1:
            self._publish_if_levels_changed()

    # --- diagnostics ------------------------------------------------------------------------------

    def _reset_window(self) -> None:
        for key in self._window:
            self._window[key] = 0

    def _command_level(self) -> tuple[bytes, str]:
        """The thrust-command status level and message: ERROR while holding on a stale reading or a
        controller error, WARN for holds, model limits, saturation or regime trouble in the window."""
        window, command = self._window, self.last_command
        if command is None:
            return WARN, 'no sensor sample answered yet'
        level, notes = OK, []
        status = command.status
        if status.startswith(SEVERE_HOLDS):
            level = ERROR
            notes.append(status)
            if status.startswith('held: stale') and self._clock_mismatch(command.stamp):
                notes.append('sample stamps and the node clock differ by years: is use_sim_time set?')
        if window['errors']:
            level = ERROR
            notes.append(f'{window["errors"]} controller error(s) in the window')
        if window['held']:
            level = max(level, WARN)
            notes.append(f'{window["held"]} command(s) held (last: {self._last_held})')
        if window['limits']:
            level = max(level, WARN)
            notes.append(f'{window["limits"]} command(s) at a model limit (last: {self._last_limit})')
        if window['saturated']:
            level = max(level, WARN)
            notes.append(f'{window["saturated"]} command(s) saturated at thrust_max '
                         f'{self.controller.params.thrust_max:g} N')
        if self.regimes_received == 0:
            level = max(level, WARN)
            notes.append(f'no regime received yet: controlling as {DEFAULT_REGIME.value}')
        elif window['old_regime']:
            level = max(level, WARN)
            notes.append(f'{window["old_regime"]} sample(s) served with a regime older than stale_timeout '
                         f'(detector silent or behind?)')
        message = '; '.join(notes) if notes else f'{status}: {command.thrust:.3f} N'
        return level, message

    def _clock_mismatch(self, stamp: float) -> bool:
        now = self.get_clock().now().nanoseconds * 1e-9
        return abs(now - stamp) > 1e6

    def _statuses(self) -> list[DiagnosticStatus]:
        problem = None
        if self._window['bad']:
            problem = (WARN, f'{self._window["bad"]} bad sample(s) (last: {self._last_problem})')
        inputs = self._input_status([
            KeyValue(key='bad_samples', value=str(self.bad_samples)),
            KeyValue(key='last_problem', value=self._last_problem),
            KeyValue(key='regimes_received', value=str(self.regimes_received)),
            KeyValue(key='bad_regimes', value=str(self.bad_regimes)),
        ], problem)
        level, message = self._command_level()
        command = self.last_command
        p = self.controller.params

        def value(name: str) -> str:
            return fmt(float(getattr(command, name))) if command is not None else ''

        ros_time = self.get_clock().now().nanoseconds * 1e-9
        commands = DiagnosticStatus(level=level, name=f'{self.get_name()}: thrust command', message=message,
                                    hardware_id=HARDWARE_ID, values=[
            KeyValue(key='status', value=command.status if command else ''),
            KeyValue(key='thrust_N', value=fmt(float(self._last_thrust))),
            KeyValue(key='preload_target_N', value=value('preload_target')),
            KeyValue(key='mu', value=value('mu')),
            KeyValue(key='beta_rad', value=value('beta')),
            KeyValue(key='gamma_rad', value=value('gamma')),
            KeyValue(key='demand_N', value=value('demand')),
            KeyValue(key='last_stamp_s', value=f'{command.stamp:.9f}' if command else ''),
            KeyValue(key='node_time_s', value=f'{ros_time:.9f}'),
            KeyValue(key='commands', value=str(self.commands)),
            KeyValue(key='held', value=str(self.held)),
            KeyValue(key='last_held', value=self._last_held),
            KeyValue(key='errors', value=str(self.errors + self.nonfinite)),
            KeyValue(key='saturated_window', value=str(self._window['saturated'])),
            KeyValue(key='model_limited_window', value=str(self._window['limits'])),
            KeyValue(key='regime', value=self._regime_used.value),
            KeyValue(key='regime_matched', value=str(self.regime_matched)),
            KeyValue(key='regime_latest', value=str(self.regime_latest)),
            KeyValue(key='regime_none', value=str(self.regime_none)),
            KeyValue(key='regime_age_s', value=fmt(float(self._regime_age))),
            KeyValue(key='thrust_max_N', value=fmt(float(p.thrust_max))),
            KeyValue(key='integral_N', value=fmt(float(self.controller.integral))),
        ])
        return [inputs, commands]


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
