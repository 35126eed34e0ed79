"""The shell both control nodes share: parameters, the sensor input, stale watchdog, diagnostics, exit.

`ControlNode` binds its parameter classes (`ParameterBinding`, with `OutputWaitParams`), keeps the
sensor-input counts and a steady-clock stale watchdog, and reports through one `Diagnostics`. A
subclass makes its output publishers (`outputs`), then calls `_take_sensors` (which subscribes to
the samples once the answering output has its readers), sets `stale_timeout` (s) before
`_start_watchdog`, and implements `_statuses()` (`_input_status` makes the shared one),
`_on_parameters` and, if it counts per window, `_reset_window`. At exit `run_node` gives the
outputs' readers a bounded wait to acknowledge what they were sent. `read_joints` reads a
JointState by joint name, `fmt` (`tdrive_control.key_values`) writes a KeyValue, and `run_node` is a
control node's main(). New parameters reach the pure objects through their own `set_params`, which
keeps their state.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Callable, Sequence

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from tdrive_control.health import input_health
from tdrive_control.interfaces import HARDWARE_ID, SENSORS_TOPIC, sensors_status
from tdrive_control.key_values import fmt
from tdrive_control.nodes.diagnostics import Diagnostics, status
from tdrive_control.nodes.qos import STREAM_QOS
from tdrive_control.nodes.ros_executor import GraphWait, node_main, steady_ns, wait_for_acks
from tdrive_control.nodes.ros_parameters import ParameterBinding
from tdrive_control.nodes.throttled_log import ThrottledLog
from tdrive_control.parameters import declarations, param

WATCHDOG_PERIOD_RANGE = (0.005, 0.5)
"""The stale-input watchdog checks every stale_timeout / 2 wall seconds, within these bounds."""


@dataclass(frozen=True)
class OutputWaitParams:
    """When a control node starts taking sensor samples (read-only: they act at start).

    Two nodes match each other on their own schedule, after each has seen the other in the graph
    (a recorder matched the controller's command writer 1.2 s after the plant saw the whole graph,
    docs/design.md, "QoS"). Only a writer knows when its readers have matched, so each control node
    waits for its own output's readers before it takes the first sample; the plant, which waits for
    its sensor readers, then starts a loop whose every hop has matched."""

    wait_for_subscribers: int = param(0, '1', 0, 100,
                                      "take sensor samples only once this many subscribers have matched the node's "
                                      'output (tdrive/regime, tdrive/thrust_cmd), so that none misses the first '
                                      'messages; 0 takes them at once')
    graph_timeout: float = param(30.0, 's', 0.0, 3600.0,
                                 'wall time to wait for them before taking samples anyway (with a warning)')


def read_joints(msg: JointState, needs: Sequence[tuple[str, str]]) -> tuple[list[float], str | None]:
    """The values of the (joint, field) pairs `needs` in `msg`, looked up by joint NAME.

    Parameters
    ----------
    msg
        A sensor sample.
    needs
        (joint name, field) pairs; field is position, velocity or effort.

    Returns
    -------
    tuple
        The values (NaN where one is missing) and None, or a one-line description of every problem:
        a joint missing or named twice, a field array too short, a non-finite value.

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
        value, problem = _read_one(msg, index, twice, joint, field)
        values.append(value)
        if problem is not None and problem not in problems:
            problems.append(problem)
    return values, ('; '.join(problems) if problems else None)


def _read_one(msg: JointState, index: dict[str, int], twice: set[str], joint: str, field: str
              ) -> tuple[float, str | None]:
    i = index.get(joint)
    if i is None:
        return math.nan, f"no joint '{joint}'"
    if joint in twice:
        return math.nan, f"joint '{joint}' named more than once"
    array = getattr(msg, field)
    if i >= len(array):
        return math.nan, f"no {field} for joint '{joint}' ({len(array)} {field} values, {len(msg.name)} names)"
    value = float(array[i])
    return value, (None if math.isfinite(value) else f'{joint} {field} is {value!r}')


class ControlNode(Node):
    """What both control nodes share (see the module's doc)."""

    def __init__(self, node_name: str, classes: Sequence[type], **kwargs):
        super().__init__(node_name, **kwargs)
        self.throttled_log = ThrottledLog(self.get_logger())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.parameters = ParameterBinding.for_classes(self, (*classes, OutputWaitParams), self._on_parameters,
                                                       read_only=set(declarations(OutputWaitParams)))
        self.output_wait: OutputWaitParams = self.parameters.objects[OutputWaitParams]
        self.outputs: tuple = ()
        """The node's stream publishers, whose readers get a bounded wait to acknowledge at exit."""
        self._sensors_sub = self._output_wait = None
        self.stale_timeout = 0.0
        self.received = 0
        self._last_arrival_ns: int | None = None
        self._stale = False
        self._stale_events = 0
        self._watchdog = None
        self._window_received = 0
        self.diagnostics = Diagnostics(self, self._statuses, on_window=self._new_window)

    # to be provided by the node
    def _on_parameters(self, objects: dict, changed: set) -> None:
        raise NotImplementedError

    def _statuses(self) -> list[DiagnosticStatus]:
        raise NotImplementedError

    def _reset_window(self) -> None:
        """Start a new reporting window (counts 'in the window' restart)."""

    def _new_window(self) -> None:
        self._window_received = 0
        self._reset_window()

    # sensor input
    def _take_sensors(self, output, on_sensors: Callable[[JointState], None]) -> None:
        """Subscribe `on_sensors` to the sensor samples once `output` (the publisher that answers
        them) has wait_for_subscribers matched readers, or graph_timeout later."""
        wait = self.output_wait
        if wait.wait_for_subscribers == 0:
            self._subscribe_sensors(on_sensors)
            return

        def matched() -> bool:
            return output.get_subscription_count() >= wait.wait_for_subscribers

        def take(ready: bool) -> None:
            if not ready:
                self.get_logger().warning(f'graph_timeout {wait.graph_timeout:g} s: '
                                          f'{output.get_subscription_count()} of {wait.wait_for_subscribers} '
                                          f'subscribers matched {output.topic_name}; taking samples anyway')
            self._subscribe_sensors(on_sensors)

        self._output_wait = GraphWait(self, matched, wait.graph_timeout, take)

    def _subscribe_sensors(self, on_sensors: Callable[[JointState], None]) -> None:
        self._sensors_sub = self.create_subscription(JointState, SENSORS_TOPIC, on_sensors, STREAM_QOS,
                                                     event_callbacks=self.diagnostics.subscription_events())

    def _note_arrival(self) -> None:
        self.received += 1
        self._window_received += 1
        self._last_arrival_ns = steady_ns()
        if self._stale:
            self._stale = False
            self.get_logger().info('sensor samples are back')
            self.diagnostics.publish_if_levels_changed()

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
            self.diagnostics.publish_if_levels_changed()

    def _input_status(self, extra_values: list[tuple[str, str]], problem: tuple[int, str] | None
                      ) -> DiagnosticStatus:
        """The sensor-input status; `problem` (level, message) from the node, if any."""
        rate = self._window_received / self.diagnostics.window_seconds()
        age = self._input_age()
        diagnostics = self.diagnostics
        level, message = input_health(stale=self._stale, age=age, stale_timeout=self.stale_timeout, rate=rate,
                                      problem=problem, incompatible_qos=diagnostics.incompatible_qos)
        return status(level, sensors_status(self.get_name()), message, HARDWARE_ID, [
            ('received', str(self.received)),
            ('input_rate_hz', f'{rate:.1f}'),
            ('input_age_s', f'{age:.6f}'),
            ('stale', fmt(self._stale)),
            ('stale_events', str(self._stale_events)),
            ('stale_timeout_s', f'{self.stale_timeout:g}'),
            ('lost', str(diagnostics.lost)),
            ('incompatible_qos', str(diagnostics.incompatible_qos)),
            *extra_values,
        ])


def run_node(node_class: Callable[[], Node | tuple[Node, ...]], parser: argparse.ArgumentParser,
             args: list[str] | None) -> int:
    """The main() of a control node (`node_main`).

    Parameters
    ----------
    node_class
        Makes the node, or a tuple of nodes that share one executor (`tdrive_control_stack`).
    parser
        The node's command line (its non-ROS arguments).
    args
        The command line; None for sys.argv.

    Returns
    -------
    int
        The exit status.

    """
    def acknowledged(node: Node | tuple[Node, ...]) -> None:  # nothing sent is lost by the exit
        for one in node if isinstance(node, tuple) else (node,):
            wait_for_acks(one.outputs)

    return node_main(parser, args, lambda stop: node_class(), on_stop=acknowledged)
