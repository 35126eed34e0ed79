"""The stack's topics and their QoS (DESIGN.md, "Topics"): one definition for every node.

Streams (tdrive/sensors, tdrive/regime, tdrive/thrust_cmd, and the plant's tdrive/sim/truth):
reliable, keep-last `STREAM_DEPTH` (1000 = 1 s at 1 kHz: a reader that falls behind for a moment
loses nothing; a reliable writer drops only what falls out of its own history). /diagnostics: the
default profile (reliable, keep-last 10, volatile), as diagnostic_aggregator expects.

Durability: the plant's sensors are volatile (`STREAM_QOS`): it waits for their readers before it
steps, so none of them is late. The plant's truth, the detector's regimes and the controller's
commands are transient-local (`LATCHED_STREAM_QOS`), because their readers match them on their own
schedule: measured here, a recorder matched the controller's command writer 1.2 s after the plant
had seen the whole graph, and lost those commands, and on another run the plant's truth writer
200 ms after its sensor writer (a recorder subscribes each topic as it discovers its publisher); the
controller's regime reader is transient-local too, so
that the regime of the first samples reaches it however late it matched the detector (a lockstep
run otherwise answers them without one, and two runs differ). A transient-local writer serves
volatile readers as well (without the history); a transient-local reader needs a transient-local
writer, so whoever feeds the controller regimes publishes them with `LATCHED_STREAM_QOS`.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

SENSORS_TOPIC = 'tdrive/sensors'
REGIME_TOPIC = 'tdrive/regime'
THRUST_TOPIC = 'tdrive/thrust_cmd'
DIAGNOSTICS_TOPIC = '/diagnostics'

STREAM_DEPTH = 1000
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = 10  # the default profile: reliable, keep-last 10, volatile
LATCHED_STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                                reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def publish_diagnostics(node, publisher, statuses: list) -> tuple | None:
    """`statuses` on /diagnostics, stamped with the node's clock; their levels, or None (nothing
    sent) once the node's context is shut down."""
    if not node.context.ok():
        return None
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(msg)
    return tuple(s.level for s in statuses)
