"""/diagnostics for every tdrive node: periodic reports, reports on a level change, QoS events.

`Diagnostics` owns a node's /diagnostics publisher (`DIAGNOSTICS_QOS`) and a steady-clock timer that
publishes the node's statuses every `period` wall seconds and then starts a new reporting window
(`on_window`: counts "in the window" restart). A node calls `publish_if_levels_changed` wherever a
level may change; that publishes at once when the levels differ from the last report. The levels
and messages come from the pure health functions (`tdrive_control.health`); `status` turns one into
a DiagnosticStatus. Incompatible-QoS and message-lost events are counted and logged here.
"""
from __future__ import annotations

from typing import Callable, Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

from tdrive_control.interfaces import DIAGNOSTICS_TOPIC
from tdrive_control.nodes.qos import DIAGNOSTICS_QOS
from tdrive_control.nodes.ros_executor import steady_ns
from tdrive_control.nodes.throttled_log import ThrottledLog

DIAGNOSTICS_PERIOD = 1.0
"""Wall seconds between periodic /diagnostics reports."""
QOS_WARNING = 'incompatible QoS with a peer (policy {policy}): no messages flow on that pairing'


def level_of(status: DiagnosticStatus) -> int:
    """A status's level as an int (rclpy gives a byte)."""
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def status(level: int, name: str, message: str, hardware_id: str,
           values: Iterable[tuple[str, str]]) -> DiagnosticStatus:
    """A DiagnosticStatus from a health level (0 OK, 1 WARN, 2 ERROR) and (key, value) pairs."""
    return DiagnosticStatus(level=bytes([int(level)]), name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=key, value=value) for key, value in values])


class Diagnostics:
    """The /diagnostics of one node.

    Parameters
    ----------
    node
        The node that publishes (its clock stamps the reports).
    statuses
        Makes the node's statuses as they stand.
    levels
        The levels (ints) of `statuses()` without building them (default: built and read).
    on_window
        Called after each periodic report: the node starts its window counts anew.
    period
        Wall seconds between periodic reports; None for no timer (the node calls `publish`).
    qos_warning
        The log line of an incompatible-QoS event, with ``{policy}`` for the policy kind.

    """

    def __init__(self, node: Node, statuses: Callable[[], list[DiagnosticStatus]], *,
                 levels: Callable[[], tuple] | None = None, on_window: Callable[[], None] | None = None,
                 period: float | None = DIAGNOSTICS_PERIOD, qos_warning: str = QOS_WARNING) -> None:
        self._node = node
        self._qos_warning = qos_warning
        self._statuses = statuses
        self._levels = levels if levels is not None else (lambda: tuple(level_of(s) for s in statuses()))
        self._on_window = on_window
        self._log = ThrottledLog(node.get_logger())
        self.window_start_ns = steady_ns()
        self.last_levels: tuple | None = None
        self.incompatible_qos = 0
        self.lost = 0
        self.publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self._timer = (None if period is None else
                       node.create_timer(period, self.publish_window, clock=Clock(clock_type=ClockType.STEADY_TIME)))

    def window_seconds(self) -> float:
        """Wall seconds since the reporting window started (at least 1 ns)."""
        return max((steady_ns() - self.window_start_ns) * 1e-9, 1e-9)

    def baseline(self) -> None:
        """Take the current levels as reported: only a change from them publishes at once."""
        self.last_levels = tuple(self._levels())

    def publish(self) -> None:
        """Publish the statuses now, stamped with the node's clock (nothing once its context is down)."""
        if not self._node.context.ok():
            return
        statuses = self._statuses()
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self.publisher.publish(msg)
        self.last_levels = tuple(level_of(s) for s in statuses)

    def publish_window(self) -> None:
        """The periodic report; a new window starts after it."""
        self.publish()
        self.window_start_ns = steady_ns()
        if self._on_window is not None:
            self._on_window()

    def publish_if_levels_changed(self) -> None:
        """Publish at once when a level differs from the last report."""
        if tuple(self._levels()) != self.last_levels:
            self.publish()

    # QoS events
    def on_incompatible_qos(self, event) -> None:
        self.incompatible_qos += 1
        self._node.get_logger().warning(self._qos_warning.format(policy=event.last_policy_kind))
        self.publish_if_levels_changed()

    def on_message_lost(self, event) -> None:
        self.lost = event.total_count
        self._log.warning('message lost', f'{event.total_count_change} message(s) lost in the middleware '
                                          f'({event.total_count} in all)')

    def publisher_events(self) -> PublisherEventCallbacks:
        return PublisherEventCallbacks(incompatible_qos=self.on_incompatible_qos)

    def subscription_events(self, message_lost: bool = True) -> SubscriptionEventCallbacks:
        if message_lost:
            return SubscriptionEventCallbacks(incompatible_qos=self.on_incompatible_qos,
                                              message_lost=self.on_message_lost)
        return SubscriptionEventCallbacks(incompatible_qos=self.on_incompatible_qos)
