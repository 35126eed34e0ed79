"""The QoS profiles of the stack's topics: one definition for every node (docs/design.md, "QoS").

Streams (sensors, regime, thrust command, truth): reliable, keep-last `STREAM_DEPTH`; the sensors
volatile (`STREAM_QOS`), the others transient-local (`LATCHED_STREAM_QOS`). /clock: reliable,
keep-last `CLOCK_DEPTH`, transient-local. /diagnostics: the default profile (reliable, keep-last 10,
volatile). The topic names are in the rclpy-free `tdrive_control.interfaces`.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

STREAM_DEPTH = 1000
"""1 s at 1 kHz: a reader that falls behind for a moment loses nothing."""
CLOCK_DEPTH = 100
"""1 s of /clock at the default clock_period of 10 ms."""

STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
LATCHED_STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                                reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=CLOCK_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = 10  # the default profile: reliable, keep-last 10, volatile
