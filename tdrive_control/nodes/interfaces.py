"""The stack's topics and their QoS (DESIGN.md, "Topics"): one definition for every node.

Streams (tdrive/sensors, tdrive/regime, tdrive/thrust_cmd, and the plant's tdrive/sim/truth):
reliable, keep-last `STREAM_DEPTH` (1000 = 1 s at 1 kHz: a reader that falls behind for a moment
loses nothing; a reliable writer drops only what falls out of its own history), volatile.
Default-QoS publishers and subscribers (reliable, depth 10) match them. /diagnostics: the default
profile (reliable, keep-last 10, volatile), as diagnostic_aggregator expects.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

SENSORS_TOPIC = 'tdrive/sensors'
REGIME_TOPIC = 'tdrive/regime'
THRUST_TOPIC = 'tdrive/thrust_cmd'
DIAGNOSTICS_TOPIC = '/diagnostics'

STREAM_DEPTH = 1000
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = 10  # the default profile: reliable, keep-last 10, volatile
