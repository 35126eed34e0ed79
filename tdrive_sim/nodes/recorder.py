"""The `recorder` node: writes the stack's topics to a standard rosbag2 directory with `rosbags`.

Run it beside the stack::

    ros2 run tdrive recorder --ros-args -p bag:=runs/prototype-1
    ros2 run tdrive recorder --ros-args -p bag:=runs/p1 -p topics:="[tdrive/sensors, tdrive/sim/truth]"

Parameters: `RecorderParams` (bag, topics, storage, flush_every, diagnostics_period), all read-only.
Each topic is subscribed raw (the CDR bytes DDS delivered, written unchanged) once its first
publisher is in the graph, with a QoS adapted to the publishers (`adapted_qos`); a message's log
time is its receive time on the node's clock. The bag (`tdrive_sim.bag_writer.BagSink`) is complete
at every checkpoint (every ``flush_every`` s when something new arrived). Losses are counted per
topic (`tdrive_sim.recording`) and reported on /diagnostics and in the ``recording summary`` at exit.
Log times, QoS, checkpoints and what a stop loses: docs/design.md, "The recorder".
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from tdrive_control.interfaces import DIAGNOSTICS_TOPIC, SIM_HARDWARE_ID
from tdrive_control.nodes.diagnostics import Diagnostics, status
from tdrive_control.nodes.qos import STREAM_DEPTH
from tdrive_control.nodes.ros_executor import node_main
from tdrive_control.nodes.ros_parameters import ParameterBinding
from tdrive_control.parameters import ParameterError
from tdrive_sim.bag import published_counts
from tdrive_sim.bag_writer import BagSink, RecorderError
from tdrive_sim.recording import (DEFAULT_TOPICS, STAMP_TOPICS, TopicState, build_recorder_params, format_summary,
                                  header_stamp_ns, loss, lost_total, message_class, parse_topics, recorder_declarations,
                                  recorder_health, rosbags_qos)

NODE_NAME = 'recorder'
DISCOVERY_PERIOD = 0.05
"""Steady seconds between looks at the graph for the first publisher of a topic not yet subscribed."""
QOS_WARNING = 'incompatible QoS with a publisher (policy {policy}): its messages are not recorded'


def adapted_qos(offered) -> QoSProfile:
    """The reader QoS for a topic's publishers, as ``ros2 bag record`` adapts it: reliable if every
    publisher is reliable, else best effort; transient-local if every publisher is, else volatile
    (a transient-local reader would not match a volatile writer); keep-last `STREAM_DEPTH`."""
    offered = list(offered)
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)  # no publisher: reliable
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Records topics to a rosbag2 bag (see the module's doc)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.started = time.monotonic()
        self._read_parameters()
        self.sink = BagSink(self.bag_path, self.storage)
        self.sink.open()
        if self.sink.warning:
            self.get_logger().warning(self.sink.warning)
        self.write_error: str | None = None
        self.topics: dict[str, TopicState] = {}
        self._subscriptions_by_topic = {}
        for name, msgtype in self.topic_types.items():
            resolved = self.resolve_topic_name(name)
            self.topics[resolved] = TopicState(name, resolved, msgtype, track_stamps=name.lstrip('/') in STAMP_TOPICS)
        self._diagnostics_state = self.topics.get(DIAGNOSTICS_TOPIC)
        self.diagnostics = Diagnostics(self, self._statuses, period=None, qos_warning=QOS_WARNING)
        self._events = self.diagnostics.subscription_events(message_lost=False)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD, self._subscribe_discovered, clock=self._steady)
        self._subscribe_discovered()
        self._flush_timer = self.create_timer(self.flush_every, self._on_flush, clock=self._steady)
        self._diag_timer = self.create_timer(self.diagnostics_period, self._on_diagnostics, clock=self._steady)
        self.get_logger().info(f'recording {len(self.topics)} topics to {self.bag_path} ({self.storage}, '
                               f'checkpoint every {self.flush_every:g} s)')

    @property
    def incompatible_qos(self) -> int:
        return self.diagnostics.incompatible_qos

    def _read_parameters(self) -> None:
        decls = recorder_declarations(datetime.datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
        self.parameters = ParameterBinding(self, decls, build_recorder_params, read_only=set(decls))
        params = self.parameters.objects
        self.bag_path, self.storage = params.bag.strip(), params.storage
        self.flush_every, self.diagnostics_period = params.flush_every, params.diagnostics_period
        self.topic_types = parse_topics(params.topics)
        self.message_classes = {name: message_class(msgtype) for name, msgtype in self.topic_types.items()}

    # subscribing: each topic once its first publisher is in the graph, with QoS adapted to it
    def _subscribe_discovered(self) -> None:
        pending = [state for state in self.topics.values() if state.resolved not in self._subscriptions_by_topic]
        for state in pending:
            infos = self.get_publishers_info_by_topic(state.resolved)
            if not infos and state.resolved != DIAGNOSTICS_TOPIC:
                continue
            qos = adapted_qos([info.qos_profile for info in infos])
            self._subscriptions_by_topic[state.resolved] = self.create_subscription(
                self.message_classes[state.name], state.resolved,
                lambda data, s=state: self._on_message(s, data), qos, raw=True, event_callbacks=self._events)
        if len(self._subscriptions_by_topic) == len(self.topics):
            self._discovery_timer.cancel()

    # recording
    def _add_connection(self, state: TopicState) -> None:
        infos = self.get_publishers_info_by_topic(state.resolved)
        qos = [rosbags_qos(info.qos_profile) for info in infos]
        ours = self.sink.type_hash(state.msgtype)
        theirs = {str(info.topic_type_hash) for info in infos} - {ours}
        theirs = {h for h in theirs if h.startswith('RIHS01_') and h != 'RIHS01_' + '0' * 64}
        if theirs:
            state.hash_mismatch = ', '.join(sorted(theirs))
            self.get_logger().warning(f'{state.resolved}: publishers report type hash {state.hash_mismatch}, '
                                      f'the bag records {ours} (rosbags Jazzy typestore)')
        state.connection = self.sink.add_connection(state.resolved, state.msgtype, qos)

    def _on_message(self, state: TopicState, data: bytes) -> None:
        t_ns = self.get_clock().now().nanoseconds
        if self.write_error is not None:
            return
        try:
            if state.connection is None:
                self._add_connection(state)
            self.sink.write(state.connection, t_ns, data)
        except Exception as error:  # noqa: BLE001 - disk full, closed bag: stop writing, report it
            self.write_error = f'{type(error).__name__}: {error}'
            self.get_logger().error(f'cannot write to {self.bag_path}: {self.write_error}; recording stopped')
            return
        state.received += 1
        state.bytes += len(data)
        if state.track_stamps:
            state.stamp_gaps.add(header_stamp_ns(data))
        if state is self._diagnostics_state:
            self._read_published(data)

    def _read_published(self, data: bytes) -> None:
        msg = deserialize_message(data, DiagnosticArray)
        for item in msg.status:
            if item.name.startswith(NODE_NAME):
                continue
            counts = published_counts(item.name, {kv.key: kv.value for kv in item.values})
            for topic, count in counts.items():
                state = self.topics.get('/' + topic) or self.topics.get(self.resolve_topic_name(topic))
                if state is not None:
                    state.published = max(state.published or 0, count)

    def _on_flush(self) -> None:
        self._add_discovered()
        try:
            self.sink.checkpoint()
        except Exception as error:  # noqa: BLE001
            if self.write_error is None:
                self.write_error = f'{type(error).__name__}: {error}'
                self.get_logger().error(f'checkpoint of {self.bag_path} failed: {self.write_error}')

    def _add_discovered(self) -> None:
        for state in self.topics.values():
            if state.connection is None and self.write_error is None and self.count_publishers(state.resolved):
                self._add_connection(state)

    # reporting
    def loss(self) -> dict:
        return loss(self.topics.values())

    def _on_diagnostics(self) -> None:
        self._add_discovered()
        self.diagnostics.publish()

    def _statuses(self) -> list[DiagnosticStatus]:
        losses = self.loss()
        lost = lost_total(losses)
        level, message = recorder_health(self.sink.messages, lost, self.incompatible_qos, self.write_error)
        values = [('bag', self.bag_path), ('storage', self.storage), ('messages', str(self.sink.messages)),
                  ('lost', str(lost)), ('checkpoints', str(self.sink.commits)),
                  ('checkpointed', str(self.sink.checkpointed)), ('incompatible_qos', str(self.incompatible_qos))]
        for topic, entry in losses.items():
            values.append((f'publishers:{topic}', str(self.count_publishers(topic))))
            values.extend((f'{key}:{topic}', str(value)) for key, value in entry.items())
        return [status(level, NODE_NAME, message, SIM_HARDWARE_ID, values)]

    def close(self) -> None:
        """Close the bag (idempotent). After a write error the bag stays as its last checkpoint left it
        unless closing succeeds."""
        try:
            self.sink.close()
        except Exception as error:  # noqa: BLE001 - e.g. the disk that failed a write fails the close too
            if self.write_error is None:
                self.write_error = f'{type(error).__name__}: {error}'
            self.get_logger().error(f'cannot close {self.bag_path}: {error}; it is as its last checkpoint left it')

    def summary_text(self) -> str:
        return format_summary(self.bag_path, self.storage, time.monotonic() - self.started, self.loss(),
                              self.write_error, self.incompatible_qos)


def build_arg_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog='recorder',
        usage='recorder [-h] [--ros-args -p bag:=DIR [-p topics:="[a, b]"] [-p storage:=mcap|sqlite3] '
              '[-p flush_every:=SECONDS]]',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The tdrive recorder node: writes the stack\'s topics to a new rosbag2 directory\n'
                    '(MCAP by default) with rosbags, complete after every checkpoint.',
        epilog='Examples:\n'
               '  ros2 run tdrive recorder --ros-args -p bag:=runs/prototype-1\n'
               '  ros2 run tdrive recorder --ros-args -p bag:=runs/p1 -p flush_every:=0.2 -p use_sim_time:=true\n'
               f"Default topics: {', '.join(DEFAULT_TOPICS)}.\n"
               'SIGINT/SIGTERM close the bag; after a SIGKILL it is readable up to the last checkpoint\n'
               '(at most flush_every seconds lost). Bad parameters: a one-line reason on stderr, exit 2.')


def main(args: list[str] | None = None) -> int:
    """Run the recorder; SIGINT and SIGTERM close the bag and print the recording summary."""
    def on_stop(node) -> None:
        try:
            node.close()
        finally:
            print(node.summary_text(), flush=True)

    return node_main(build_arg_parser(), args, lambda stop: RecorderNode(),
                     start_errors=(RecorderError, ParameterError, ParameterException), on_stop=on_stop,
                     exit_code=lambda stop, node: 1 if node is not None and node.write_error else 0,
                     drain=lambda node: node.sink.messages)


if __name__ == '__main__':
    sys.exit(main())
