"""The loop bench's anchor: a bare rclpy ping/echo pair, what rclpy and DDS alone cost here.

    python -m tdrive_sim.nodes.loop_anchor ping|echo --rate HZ --duration S --mode realtime|lockstep
        --metrics FILE

The ping publishes a sensor-sized JointState at the rate on a steady-clock timer (the plant's
catch-up scheme), or in lockstep each one when the last one's answer came; the echo answers each with
a WrenchStamped of the same stamp. Both use the stack's QoS and executor (`node_main`). The ping
measures what the plant measures (sample out -> its answer in, steady clock), the echo the one-way
hop (the ping's send time rides in the message). Both write their figures to FILE at exit. How the
bench uses them: docs/loop.md.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from tdrive_control.interfaces import JOINT_NAMES, THRUST_FRAME_ID
from tdrive_control.nodes.qos import STREAM_QOS
from tdrive_control.nodes.ros_executor import node_main, steady_ns
from tdrive_control.nodes.stamps import stamp_ns, time_from_ns

PING_TOPIC, PONG_TOPIC = 'bench/ping', 'bench/pong'
GRACE_S = 0.5
"""The ping waits this long after its last sample for the answers still on their way."""
LOCKSTEP_TIMEOUT_S = 0.1
"""Lockstep: the next ping goes without the answer after this wall time (the plant's command_timeout)."""
MAX_CATCH_UP_S = 0.05
"""A backlog longer than this is dropped and the schedule re-anchored (the plant's lag event)."""
MIN_TIMER_PERIOD = 5e-4
POLL_PERIOD = 0.02


def quantile_ms(values_ns: list[int], q: float) -> float:
    """The plant's quantile (sorted, index min(int(q n), n - 1)), in ms; NaN without values."""
    if not values_ns:
        return math.nan
    ordered = sorted(values_ns)
    return ordered[min(int(q * len(ordered)), len(ordered) - 1)] * 1e-6


def _quantiles(values_ns: list[int]) -> dict:
    return {'p50': quantile_ms(values_ns, 0.5), 'p99': quantile_ms(values_ns, 0.99), 'max': quantile_ms(values_ns, 1.0)}


class EchoNode(Node):
    """Answers every ping with a pong of the same stamp; measures the one-way hop."""

    def __init__(self):
        super().__init__('bench_anchor_echo')
        self.hops: list[int] = []
        self.pong = WrenchStamped()
        self.pong.header.frame_id = THRUST_FRAME_ID
        self.pong.wrench.force.x = 1.0
        self.pub = self.create_publisher(WrenchStamped, PONG_TOPIC, STREAM_QOS)
        self.create_subscription(JointState, PING_TOPIC, self.on_ping, STREAM_QOS)

    def on_ping(self, msg: JointState) -> None:
        self.hops.append(steady_ns() - int(round(msg.effort[0] * 1e9)))
        self.pong.header.stamp = msg.header.stamp
        self.pub.publish(self.pong)

    def metrics(self) -> dict:
        return {'role': 'echo', 'received': len(self.hops), 'hop_ms': _quantiles(self.hops)}


class PingNode(Node):
    """Publishes the samples and measures each one's round trip; completes `stop` when done."""

    def __init__(self, rate: float, duration: float, lockstep: bool, stop, graph_timeout: float = 60.0):
        super().__init__('bench_anchor_ping')
        self.rate, self.lockstep, self.stop = rate, lockstep, stop
        self.total = max(int(round(rate * duration)), 1)
        self.period_ns = 1e9 / rate
        self.joint = JointState(name=list(JOINT_NAMES))
        self.sent: dict[int, int] = {}
        self.rtts: list[int] = []
        self.published = self.lag_events = self.timeouts = 0
        self.started = self.done = self.end = None
        self.awaiting, self.awaiting_since = None, 0
        self.anchor_ns, self.anchor_k = 0, 0
        self.step_timer = None
        self.graph_deadline = steady_ns() + graph_timeout * 1e9
        self.pub = self.create_publisher(JointState, PING_TOPIC, STREAM_QOS)
        self.pong_sub = self.create_subscription(WrenchStamped, PONG_TOPIC, self.on_pong, STREAM_QOS)
        self.create_timer(POLL_PERIOD, self.check_graph)
        self.create_timer(POLL_PERIOD, self.check_done)

    def publish_one(self) -> None:
        key = int(round(self.published * self.period_ns))
        joint = self.joint
        joint.header.stamp = time_from_ns(key)
        joint.position = [0.0, 0.0, 0.0, 0.0, math.nan]
        joint.velocity = [0.0, 0.0, math.nan, math.nan, math.nan]
        now = steady_ns()
        joint.effort = [now * 1e-9, math.nan, math.nan, math.nan, 0.0]
        self.pub.publish(joint)
        self.sent[key] = now
        self.started = self.started or now
        self.published += 1
        self.awaiting, self.awaiting_since = key, now
        if self.published >= self.total and self.done is None:
            self.done = now

    def on_pong(self, msg: WrenchStamped) -> None:
        key = stamp_ns(msg.header.stamp)
        at = self.sent.pop(key, None)
        if at is None:
            return
        self.rtts.append(steady_ns() - at)
        if self.lockstep and key == self.awaiting and self.published < self.total:
            self.publish_one()

    def realtime_tick(self) -> None:
        now = steady_ns()
        due = min(self.anchor_k + int((now - self.anchor_ns) * 1e-9 * self.rate), self.total)
        backlog = due - self.published
        limit = max(2, int(math.ceil(MAX_CATCH_UP_S * self.rate)))
        if backlog > limit:
            self.lag_events += 1
            backlog = limit
            self.anchor_ns, self.anchor_k = now, self.published + limit
        for _ in range(backlog):
            self.publish_one()

    def lockstep_watchdog(self) -> None:
        if (self.published < self.total and self.awaiting is not None
                and steady_ns() - self.awaiting_since > LOCKSTEP_TIMEOUT_S * 1e9):
            self.timeouts += 1
            self.publish_one()

    def check_graph(self) -> None:
        if self.step_timer is not None:
            return
        ready = self.pub.get_subscription_count() >= 1 and self.pong_sub.get_publisher_count() >= 1
        if not (ready or steady_ns() > self.graph_deadline):
            return
        self.anchor_ns, self.anchor_k = steady_ns(), 0
        if self.lockstep:
            self.publish_one()
            self.step_timer = self.create_timer(POLL_PERIOD, self.lockstep_watchdog)
        else:
            self.step_timer = self.create_timer(max(1.0 / self.rate, MIN_TIMER_PERIOD), self.realtime_tick)

    def check_done(self) -> None:
        if self.done is not None and (len(self.rtts) >= self.published or steady_ns() - self.done > GRACE_S * 1e9):
            self.end = steady_ns()
            if not self.stop.done():
                self.stop.set_result('done')

    def metrics(self) -> dict:
        end = self.end or steady_ns()
        wall = (end - self.started) * 1e-9 if self.started else 0.0
        return {'role': 'ping', 'published': self.published, 'answered': len(self.rtts),
                'rtt_ms': _quantiles(self.rtts), 'wall_time_s': wall,
                'sample_rate_hz': self.published / wall if wall > 0 else 0.0,
                'window_ns': [self.started, end] if self.started else None,  # CLOCK_MONOTONIC
                'lag_events': self.lag_events, 'lockstep_timeouts': self.timeouts}


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='loop_anchor', description='The loop bench\'s bare rclpy ping/echo pair.')
    parser.add_argument('role', choices=('ping', 'echo'))
    parser.add_argument('--rate', type=float, default=250.0)
    parser.add_argument('--duration', type=float, default=10.0)
    parser.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime')
    parser.add_argument('--metrics', required=True)
    return parser


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    options = build_arg_parser().parse_args(argv[1:])

    def make_node(stop):
        if options.role == 'echo':
            return EchoNode()
        return PingNode(options.rate, options.duration, options.mode == 'lockstep', stop)

    def on_stop(node) -> None:
        Path(options.metrics).write_text(json.dumps({'rate_hz': options.rate, 'mode': options.mode, **node.metrics()},
                                                    indent=2))

    return node_main(build_arg_parser(), argv, make_node, on_stop=on_stop)


if __name__ == '__main__':
    sys.exit(main())
