"""The `stage_detector` node: a thin rclpy shell over `tdrive_control.detector.StageDetector`.

Run it the standard way::

    ros2 run tdrive stage_detector --ros-args -p use_sim_time:=true [--params-file FILE]

Each sensor sample is turned into a `Reading`, classified, and answered with one regime message of
the same stamp. No physics and no classification logic here: that is the pure detector's.

This module also holds the shell that both control nodes share (`ControlNode`, `read_joints`,
`run_node`); `preload_controller` imports them from here. Their parameters are bound by
`tdrive_control.nodes.ros_parameters.ParameterBinding`, their topics and QoS are in
`tdrive_control.nodes.interfaces`.

Topics (QoS chosen on purpose)
------------------------------
* ``tdrive/sensors`` (sensor_msgs/JointState, subscribed): reliable, keep-last `STREAM_DEPTH`
  (1000), volatile - the plant's stream profile; ``tdrive/regime`` (diagnostic_msgs/DiagnosticArray,
  published): the same, transient-local (`LATCHED_STREAM_QOS`, see `tdrive_control.nodes.interfaces`:
  the controller and a recorder may match it after the first samples). Reliable, because every
  sample must be classified and every regime recorded (the report scores the detector per sample and
  counts drops); depth 1000 is 1 s at 1 kHz, so a subscriber (this node, the controller, a recorder)
  that stalls for a moment - a GC pause, a bag flush - catches up instead of losing samples.
  Default-QoS peers (reliable, depth 10) match; a best-effort publisher of sensors
  does not match this reliable subscription: that is reported as incompatible QoS (log and
  /diagnostics) instead of failing silently. Samples lost in the middleware are counted
  (``message_lost`` event) where the RMW reports them.
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): default QoS (reliable, depth 10), as
  diagnostic_aggregator expects; every `DIAGNOSTICS_PERIOD` s of wall time and at once whenever a
  status level changes (first skipped sample, stale input, input back).

The sensor sample: joints are looked up by NAME (`read_joints`), never by index: ``axial``
velocity (m/s), ``wheel`` velocity (rad/s), ``arm`` position (rad), ``embedment`` position (m),
``preload`` effort (N). A sample that lacks one of these joints or fields, names a joint twice, or
has a non-finite value in one of them is skipped (no regime is published for it, the detector's
state is untouched - its filters would stay NaN for good), counted, and reported on /diagnostics
(WARN for the reporting window, with the reason).

The regime (``tdrive/regime``): header.stamp = the classified sample's stamp (copied, not
re-computed); one DiagnosticStatus named ``tdrive/regime``, hardware_id ``tdrive``, message = the
regime's name, level OK, or WARN when the confidence is below `LOW_CONFIDENCE` (0.6); values:
``stage`` (the paper's stage number), ``confidence``, then the features the regime was decided on
(`DECISION_FEATURES`: preload, creep_used, rolling_speed, axial_speed, step_share, embedment_ratio),
or with ``features: all`` every feature of the detection in the detector's order; each float written
with repr, so it reads back exactly. The decision set is the default because every reader pays for
each value: all 20 features made the message 22 KeyValues, which at 1 kHz cost the detector (to
write) and the controller and recorder (to take) more than the detection itself.

Stale input
-----------
``stale_timeout`` (a node parameter, s) is measured on the STEADY (wall) clock since the last
sensor sample arrived, checked by a steady-clock watchdog timer. Not ROS time: with sim time the
node's clock follows the plant's /clock, which stops with the plant - a ROS-time watchdog would
never see the one failure it is for. It reports ERROR on /diagnostics until samples arrive again.
Before the first sample the input is WARN ("waiting for the first sensor sample"), not stale.

Parameters
----------
Every field of `DetectorParams` and of `DetectorNodeParams` (``stale_timeout``) is a ROS parameter
with a descriptor: description = doc, unit and range; ``floating_point_range`` / ``integer_range``
from the declaration. Validation is `tdrive_control.parameters` (each value with
`Declaration.validate`, then `build`, so the cross-field `check()` - e.g. an off-threshold above its
on-threshold - applies too), at start-up and at run time alike (`ParameterBinding`):

* the on-set callback is registered before declaring, so a start-up override is checked by it;
* an integer for a double (``-p filter_time:=0``, ``filter_time: 0`` in YAML) is accepted and stored
  as a double: parameters are declared dynamically typed, checked, then given their final static
  type and range (`Node.set_descriptor`); at run time a pre-set callback converts;
* a rejected value returns ``SetParametersResult(successful=False, reason=...)`` with the one-line
  `ParameterError` message naming the parameter and its range, and the old value stays. (rclpy
  checks a descriptor's type and range before any on-set callback, in its own words; the pre-set
  callback validates first and, for a bad value, passes the current value on and keeps the reason
  for the on-set callback to return);
* every parameter may change while running: an accepted set builds a new `DetectorParams` and the
  detector continues with its state (filters, learned embedment ratio, step state machine, regime
  and dwell) - only what the detector derives from its parameters (its Hertz contact and rubber
  model) is rebuilt (`with_params`);
* bad parameters at start-up: one line on stderr, exit status 2.

Executor: `rclpy.experimental.EventsExecutor` (measured here: about 12x the throughput of the
SingleThreadedExecutor and a third of its CPU at 1 kHz), SingleThreadedExecutor if it cannot be made;
spun in slices with a timeout (`spin_in_slices`), because rclpy 7.1.6's EventsExecutor spun without
one does not fire timers (the diagnostics and the stale watchdog are timers).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import JointState

from tdrive_control.detector import DECISION_FEATURES, Detection, DetectorParams, Reading, StageDetector
from tdrive_control.parameters import param
from tdrive_control.nodes.ros_executor import node_main, steady_ns
from tdrive_control.nodes.interfaces import (DIAGNOSTICS_QOS, DIAGNOSTICS_TOPIC, LATCHED_STREAM_QOS, REGIME_TOPIC,
                                             SENSORS_TOPIC, STREAM_QOS, publish_diagnostics)
from tdrive_control.nodes.ros_parameters import ParameterBinding
from tdrive_control.nodes.throttled_log import ThrottledLog

NODE_NAME = 'stage_detector'

REGIME_STATUS = 'tdrive/regime'
HARDWARE_ID = 'tdrive'
LOW_CONFIDENCE = 0.6
"""Below this confidence a regime message has level WARN."""


DIAGNOSTICS_PERIOD = 1.0
"""Wall seconds between periodic /diagnostics reports."""
WATCHDOG_PERIOD_RANGE = (0.005, 0.5)
"""The stale-input watchdog checks every stale_timeout / 2 wall seconds, within these bounds."""

DETECTOR_NEEDS = (('axial', 'velocity'), ('wheel', 'velocity'), ('arm', 'position'), ('embedment', 'position'),
                  ('preload', 'effort'))
"""The (joint, field) pairs a `Reading` is made of, in its field order after the stamp."""

DETECTOR_DERIVED = frozenset({'params', 'contact', 'rubber'})
"""What `StageDetector.__init__` derives from its parameters; everything else is state (`reset`)."""

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


@dataclass(frozen=True)
class DetectorNodeParams:
    """The node's own parameters (the detector's are `DetectorParams`)."""

    stale_timeout: float = param(0.1, 's', 1e-3, 60.0,
                                 'sensor input is stale after this long without a sample (steady wall-clock '
                                 'time, which runs on when sim time stops with the plant)')
    features: str = param('decision', '', doc='the features tdrive/regime carries: decision (those the regime is '
                                              'decided on) or all (every feature the detector computes)',
                          choices=('decision', 'all'))


# --- shared by both control nodes: messages -------------------------------------------------------

def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (exact: the key that pairs messages)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def stamp_seconds(stamp) -> float:
    """A builtin_interfaces/Time as float seconds (what the pure code takes)."""
    return stamp.sec + stamp.nanosec * 1e-9


def read_joints(msg: JointState, needs: Sequence[tuple[str, str]]) -> tuple[list[float], str | None]:
    """The values of the (joint, field) pairs `needs` in `msg`, looked up by joint NAME.

    Returns the values (NaN where one is missing) and None, or a one-line description of every
    problem: a joint missing or named twice, a field array too short, a non-finite value.
    """
    index: dict[str, int] = {}
    twice: set[str] = set()
    for i, name in enumerate(msg.name):
        if name in index:
            twice.add(name)
        else:
            index[name] = i
    values: list[float] = []
    problems: list[str] = []
    for joint, field in needs:
        i = index.get(joint)
        if i is None:
            values.append(math.nan)
            problem = f"no joint '{joint}'"
            if problem not in problems:
                problems.append(problem)
            continue
        if joint in twice:
            values.append(math.nan)
            problem = f"joint '{joint}' named more than once"
            if problem not in problems:
                problems.append(problem)
            continue
        array = getattr(msg, field)
        if i >= len(array):
            values.append(math.nan)
            problems.append(f"no {field} for joint '{joint}' ({len(array)} {field} values, {len(msg.name)} names)")
            continue
        value = float(array[i])
        values.append(value)
        if not math.isfinite(value):
            problems.append(f'{joint} {field} is {value!r}')
    return values, ('; '.join(problems) if problems else None)


def fmt(value: Any) -> str:
    """A value for a KeyValue: floats with repr (they read back exactly), the rest with str."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    try:
        return repr(float(value))  # numpy scalars
    except (TypeError, ValueError):
        return str(value)


def with_params(old, params, derived: Iterable[str]):
    """A new pure object (detector or controller) built for `params` that carries on with `old`'s
    state: every attribute of `old` except the ones its constructor derives from its parameters."""
    derived = frozenset(derived)
    fresh = type(old)(params)
    for name, value in vars(old).items():
        if name not in derived:
            setattr(fresh, name, value)
    return fresh


# --- shared: parameters ---------------------------------------------------------------------------

# --- shared: the node shell -----------------------------------------------------------------------

def subscription_events(node: 'ControlNode') -> SubscriptionEventCallbacks:
    return SubscriptionEventCallbacks(incompatible_qos=node._on_incompatible_qos, message_lost=node._on_message_lost)


class ControlNode(Node):
    """What both control nodes share: parameters (`ParameterBinding`), /diagnostics (periodic and on
    level changes), the sensor-input bookkeeping and its steady-clock stale watchdog, QoS events.

    A subclass sets `stale_timeout` (s) before calling `_start_watchdog`, implements `_statuses()`
    (its DiagnosticStatus list; `_input_status` makes the shared one) and `_on_parameters`.
    """

    def __init__(self, node_name: str, classes: Sequence[type], **kwargs):
        super().__init__(node_name, **kwargs)
        self.throttled_log = ThrottledLog(self.get_logger())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.parameters = ParameterBinding.for_classes(self, classes, self._on_parameters)
        self.stale_timeout = 0.0
        self.received = 0
        self.lost = 0
        self._qos_incompatible = 0
        self._last_arrival_ns: int | None = None
        self._stale = False
        self._stale_events = 0
        self._watchdog = None
        self._window_start_ns = steady_ns()
        self._window_received = 0
        self._last_levels: tuple | None = None
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self._diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=self._steady)

    # to be provided by the node
    def _on_parameters(self, objects: dict, changed: set) -> None:
        raise NotImplementedError

    def _statuses(self) -> list[DiagnosticStatus]:
        raise NotImplementedError

    def _levels(self) -> tuple:
        return tuple(status.level for status in self._statuses())

    def _reset_window(self) -> None:
        """Start a new reporting window (counts 'in the window' restart)."""

    # sensor input
    def _note_arrival(self) -> None:
        self.received += 1
        self._window_received += 1
        self._last_arrival_ns = steady_ns()
        if self._stale:
            self._stale = False
            self.get_logger().info('sensor samples are back')
            self._publish_if_levels_changed()

    def _start_watchdog(self) -> None:
        if self._watchdog is not None:
            self.destroy_timer(self._watchdog)
        low, high = WATCHDOG_PERIOD_RANGE
        period = min(max(self.stale_timeout / 2.0, low), high)
        self._watchdog = self.create_timer(period, self._check_stale, clock=self._steady)

    def _input_age(self) -> float:
        """Wall seconds since the last sensor sample arrived (NaN before the first)."""
        if self._last_arrival_ns is None:
            return math.nan
        return (steady_ns() - self._last_arrival_ns) * 1e-9

    def _check_stale(self) -> None:
        age = self._input_age()
        stale = age > self.stale_timeout  # False before the first sample (NaN)
        if stale and not self._stale:
            self._stale = True
            self._stale_events += 1
            self.get_logger().error(f'no sensor sample for {age:.3f} s (stale_timeout {self.stale_timeout:g} s, '
                                    f'wall clock)')
            self._publish_if_levels_changed()

    def _input_status(self, extra_values: list[KeyValue], problem: tuple[int, str] | None) -> DiagnosticStatus:
        """The sensor-input status; `problem` (level, message) from the node, if any."""
        wall = max((steady_ns() - self._window_start_ns) * 1e-9, 1e-9)
        rate = self._window_received / wall
        age = self._input_age()
        if self._stale:
            level, message = ERROR, (f'stale: no sensor sample for {age:.3f} s '
                                     f'(stale_timeout {self.stale_timeout:g} s, wall clock)')
        elif self._last_arrival_ns is None:
            level, message = WARN, 'waiting for the first sensor sample'
        else:
            level, message = OK, f'{rate:.0f} samples/s'
        if problem is not None:
            level = max(level, problem[0])
            message = f'{message}; {problem[1]}'
        if self._qos_incompatible:
            level = max(level, WARN)
            message += f'; incompatible QoS with {self._qos_incompatible} peer(s)'
        return DiagnosticStatus(level=level, name=f'{self.get_name()}: sensors', message=message,
                                hardware_id=HARDWARE_ID, values=[
            KeyValue(key='received', value=str(self.received)),
            KeyValue(key='input_rate_hz', value=f'{rate:.1f}'),
            KeyValue(key='input_age_s', value=f'{age:.6f}'),
            KeyValue(key='stale', value='true' if self._stale else 'false'),
            KeyValue(key='stale_events', value=str(self._stale_events)),
            KeyValue(key='stale_timeout_s', value=f'{self.stale_timeout:g}'),
            KeyValue(key='lost', value=str(self.lost)),
            KeyValue(key='incompatible_qos', value=str(self._qos_incompatible)),
            *extra_values,
        ])

    # QoS events
    def _on_incompatible_qos(self, event) -> None:
        self._qos_incompatible += 1
        self.get_logger().warning(f'incompatible QoS with a peer (policy {event.last_policy_kind}): '
                                  f'no messages flow on that pairing')
        self._publish_if_levels_changed()

    def _on_message_lost(self, event) -> None:
        self.lost = event.total_count
        self.throttled_log.warning('message lost', f'{event.total_count_change} message(s) lost in the middleware '
                                                   f'({event.total_count} in all)')

    # diagnostics
    def _publish_if_levels_changed(self) -> None:
        if self._levels() != self._last_levels:
            self._send_diagnostics(self._statuses())

    def _publish_diagnostics(self, periodic: bool = True) -> None:
        self._send_diagnostics(self._statuses())
        if periodic:
            self._window_start_ns = steady_ns()
            self._window_received = 0
            self._reset_window()

    def _send_diagnostics(self, statuses: list[DiagnosticStatus]) -> None:
        levels = publish_diagnostics(self, self._diagnostics_pub, statuses)
        if levels is not None:
            self._last_levels = levels


# --- shared: the executable -----------------------------------------------------------------------

def run_node(node_class: Callable[[], Node], parser: argparse.ArgumentParser, args: list[str] | None) -> int:
    """The main() of a control node (`node_main`)."""
    return node_main(parser, args, lambda stop: node_class())


# --- the stage detector ---------------------------------------------------------------------------

class StageDetectorNode(ControlNode):
    """Classifies every sensor sample; publishes tdrive/regime and /diagnostics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, (DetectorParams, DetectorNodeParams), **kwargs)
        objects = self.parameters.objects
        self.detector = StageDetector(objects[DetectorParams])
        self.node_params: DetectorNodeParams = objects[DetectorNodeParams]
        self.stale_timeout = self.node_params.stale_timeout
        self.classified = 0
        self.skipped = 0
        self._window_skipped = 0
        self._last_skip = ''
        self.last_detection: Detection | None = None

        self._values: list[KeyValue] = []
        self._keys: tuple[str, ...] = ()
        self._status = DiagnosticStatus(name=REGIME_STATUS, hardware_id=HARDWARE_ID)
        self._regime_msg = DiagnosticArray(status=[self._status])

        self._regime_pub = self.create_publisher(
            DiagnosticArray, REGIME_TOPIC, LATCHED_STREAM_QOS,
            event_callbacks=PublisherEventCallbacks(incompatible_qos=self._on_incompatible_qos))
        self._sensors_sub = self.create_subscription(JointState, SENSORS_TOPIC, self._on_sensors, STREAM_QOS,
                                                     event_callbacks=subscription_events(self))
        self._start_watchdog()
        self.get_logger().info(f'classifying {SENSORS_TOPIC} into {REGIME_TOPIC}; stale after '
                               f'{self.stale_timeout:g} s without a sample (wall clock)')

    def _on_parameters(self, objects: dict, changed: set) -> None:
        new = objects[DetectorParams]
        if new != self.detector.params:
            self.detector = with_params(self.detector, new, DETECTOR_DERIVED)
        self.node_params = objects[DetectorNodeParams]
        if self.node_params.stale_timeout != self.stale_timeout:
            self.stale_timeout = self.node_params.stale_timeout
            self._start_watchdog()

    def _on_sensors(self, msg: JointState) -> None:
        self._note_arrival()
        values, problem = read_joints(msg, DETECTOR_NEEDS)
        if problem is not None:
            self._skip(problem)
            return
        stamp = msg.header.stamp
        detection = self.detector.update(Reading(stamp_seconds(stamp), *values))
        self.classified += 1
        self.last_detection = detection
        self._publish_regime(stamp, detection)

    def _skip(self, reason: str) -> None:
        self.skipped += 1
        self._window_skipped += 1
        self._last_skip = reason
        self.throttled_log.warning('sample skipped', f'sensor sample skipped: {reason}')
        if self._window_skipped == 1:
            self._publish_if_levels_changed()

    def _publish_regime(self, stamp, detection: Detection) -> None:
        status = self._status
        confidence = float(detection.confidence)
        status.level = WARN if confidence < LOW_CONFIDENCE else OK
        status.message = detection.regime.value
        features = detection.features
        names = DECISION_FEATURES if self.node_params.features == 'decision' else tuple(features)
        keys = ('stage', 'confidence', *names)
        if keys != self._keys:  # the same keys every sample: the KeyValues are reused
            self._keys = keys
            self._values = [KeyValue(key=key) for key in keys]
            status.values = self._values
        values = self._values
        values[0].value = str(int(detection.stage))
        values[1].value = repr(confidence)
        for item, name in zip(values[2:], names):
            item.value = fmt(features[name])
        self._regime_msg.header.stamp = stamp
        self._regime_pub.publish(self._regime_msg)

    def _reset_window(self) -> None:
        self._window_skipped = 0

    def _statuses(self) -> list[DiagnosticStatus]:
        problem = None
        if self._window_skipped:
            problem = (WARN, f'{self._window_skipped} sample(s) skipped (last: {self._last_skip})')
        detection = self.last_detection
        values = [
            KeyValue(key='classified', value=str(self.classified)),
            KeyValue(key='skipped', value=str(self.skipped)),
            KeyValue(key='skipped_window', value=str(self._window_skipped)),
            KeyValue(key='last_skip', value=self._last_skip),
            KeyValue(key='regime', value=detection.regime.value if detection else ''),
            KeyValue(key='stage', value=str(detection.stage) if detection else ''),
            KeyValue(key='confidence', value=fmt(float(detection.confidence)) if detection else ''),
            KeyValue(key='last_stamp_s', value=f'{detection.stamp:.9f}' if detection else ''),
            KeyValue(key='steps_crossed', value=str(self.detector.steps_crossed)),
        ]
        return [self._input_status(values, problem)]


def build_arg_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME,
        usage=f'{NODE_NAME} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...]]',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The tdrive stage detector: classifies every tdrive/sensors sample into a friction\n'
                    'regime (MODEL.md section 2) and publishes it on tdrive/regime, with /diagnostics.',
        epilog='Examples:\n'
               f'  ros2 run tdrive {NODE_NAME} --ros-args -p use_sim_time:=true\n'
               f'  ros2 run tdrive {NODE_NAME} --ros-args -p dwell_time:=0.005 -p stale_timeout:=0.5\n'
               f'Parameters, units and ranges: ros2 param describe /{NODE_NAME} NAME.\n'
               'Bad parameters: a one-line reason on stderr and exit status 2.')


def main(args: list[str] | None = None) -> int:
    return run_node(StageDetectorNode, build_arg_parser(), args)


if __name__ == '__main__':
    sys.exit(main())
