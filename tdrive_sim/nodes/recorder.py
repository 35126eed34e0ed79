"""The `recorder` node: writes the stack's topics to a standard rosbag2 directory with `rosbags`.

Run it beside the stack::

    ros2 run tdrive recorder --ros-args -p bag:=runs/prototype-1
    ros2 run tdrive recorder --ros-args -p bag:=runs/p1 -p topics:="[tdrive/sensors, tdrive/sim/truth]"

Parameters (all read-only: they are read once at start-up)
----------------------------------------------------------
* ``bag`` (string): the output directory; it must not exist yet (the recorder never overwrites a
  bag: an existing path is refused with a one-line message and exit status 2). Default
  ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the working directory, as ``ros2 bag record`` names its bags.
* ``topics`` (string[]): what to record; default every topic of the stack (`DEFAULT_TOPICS`). A
  topic outside that table is written ``NAME=pkg/msg/Type`` (the type is imported from its Python
  package).
* ``storage`` (string): ``mcap`` (default, as in Jazzy) or ``sqlite3``.
* ``flush_every`` (double, s, > 0, default 0.5): the steady-clock period of the checkpoints (below);
  it bounds what a SIGKILL loses.
* ``diagnostics_period`` (double, s, > 0, default 1.0): period of the recorder's /diagnostics report.
* ``use_sim_time`` (the standard one): the clock of the log times (below).

Bag contents
------------
Everything ``rosbags`` writes (rosbag2 format version 9): metadata.yaml with each topic's type,
``offered_qos_profiles`` and ``type_description_hash`` (RIHS01, computed by rosbags' Jazzy typestore,
the same hash rclpy reports for the publishers; a mismatch is logged), and the message definitions
in the storage file. The messages are taken as the CDR bytes DDS delivered (``raw=True``
subscriptions) and written unchanged, as ``ros2 bag record`` does: nothing is deserialized and
serialized again, so the bag holds exactly what was published.

A topic's connection is added to the bag when its first message arrives or when a publisher of it is
discovered, whichever comes first; its ``offered_qos_profiles`` are the publishers' QoS as the ROS
graph reports them at that moment (DDS discovery does not carry the history depth: like ``ros2 bag
record``, the bag shows ``history: unknown, depth: 0`` for discovered publishers). A topic that never
had a publisher is not in the bag.

Log times: each message's log time is its receive time on the node's ROS clock, taken in the
subscription callback, as ``ros2 bag record`` does: system time by default, sim time (the /clock the
plant publishes) with ``-p use_sim_time:=true`` (before the first /clock message that clock reads 0).
The stamps inside the messages are untouched. The report computes the loop latency from these log
times: with sim-time log times against the sensor stamps, otherwise between the receive times of a
sensor sample and of the thrust command answering it (see `tdrive_sim.report`).

Subscription QoS, adapted to the publishers as ``ros2 bag record`` adapts it (`adapted_qos`): a topic
is subscribed once its first publisher is in the graph (looked for every `DISCOVERY_PERIOD`), reliable
if every publisher is reliable (else best effort), transient-local if every publisher is (else
volatile), keep-last `STREAM_DEPTH` (1000). The stack's regime and command writers are
transient-local, so a recorder that matches them late still records their first messages; a
publisher that turns up later with a QoS the reader cannot match is reported as an incompatible-QoS
event in the log and on /diagnostics. /diagnostics is subscribed at once (volatile, reliable).
Depth is not part of QoS matching; a reader queue of one second at 1 kHz lets the recorder stall
briefly (a checkpoint, a busy core) without DDS overwriting samples it has not taken. /clock is adapted like the rest (the plant offers it reliable):
a best-effort reader, as time sources use, lost 16 of 1000 clock messages at 1 kHz on a busy machine.

Crash safety: checkpoints, and what a SIGKILL loses
---------------------------------------------------
rosbags' MCAP writer keeps the current chunk in memory until it reaches 1 MiB, and writes the
summary, the footer and metadata.yaml only when the bag is closed: a killed process would leave an
MCAP file without its footer (rosbags' reader refuses it: "File end magic is invalid") and no
metadata.yaml (rosbags and ``ros2 bag`` both need it to open the directory). So the recorder makes
the bag complete at every checkpoint - every ``flush_every`` seconds when something new arrived, and
whenever rosbags closes a full 1 MiB chunk:

* MCAP: the pending chunk is closed, and the chunk, its message indexes and a full summary section
  (schemas, channels, chunk indexes, statistics, the rosbag2 metadata record) and the footer are
  written with one ``write`` at the end of the data; the next checkpoint writes over that trailer
  from where the data ends. Between checkpoints the file on disk is the complete, indexed MCAP file of
  the last checkpoint.
* sqlite3: the open transaction is committed (rosbags itself commits only at close).
* Both: metadata.yaml is rewritten atomically (temporary file and rename) with the current topics
  and counts - the dict rosbags' `Writer.close` builds, dumped with libyaml (`checkpoint_metadata`:
  rosbags' own ruamel dump takes about 60 ms, long enough to stall the subscriptions). At a clean
  stop the final metadata.yaml and trailer are rosbags' own (`Writer.close`).

A checkpoint takes about 15-30 ms here with MCAP (about 40 ms with sqlite3, whose commit syncs to
disk); the 1000-deep reader queues absorb that without loss at 1 kHz.

What a stop loses (measured by test/test_recorder.py on this 2-core machine):

* SIGINT, SIGTERM: nothing that was received. The recorder's own handlers complete a future, the
  spin returns between callbacks (never inside a write), the writer is closed by rosbags, and the
  ``recording summary`` is printed. Messages still queued in DDS at that moment are not received.
* SIGKILL: the messages received since the last checkpoint - at most ``flush_every`` seconds of
  them (and never more than one 1 MiB chunk) - plus whatever DDS had not yet delivered to the
  recorder. Measured at 1 kHz with ``flush_every`` 0.25 s, killed right after the last publish: 7,
  100 and 225 of 2200 samples lost in three runs (524 once under heavy load, the recorder then
  lagging about 0.3 s behind). What remains is a gap-free prefix, readable by rosbags' standard
  reader (no repair). No fsync is done: a power failure (not a process kill) may lose what the OS
  had not yet written. The /diagnostics report's ``checkpointed`` says how many messages the bag
  holds as of its last checkpoint: what a SIGKILL now would keep.

The torn-write window is the single ``write`` of a checkpoint (well under a millisecond). A bag torn
there - or a bag of a killed ``ros2 bag record``, which has no footer and no metadata.yaml - is read
by `tdrive_sim.bag.read_bag`, which recovers every complete record into a temporary copy.

The trade-off against the sqlite3 storage: sqlite3's commit is atomic through its journal, but
rosbags' reader opens the file ``immutable`` and so ignores a hot journal left by a kill during a
commit (`tdrive_sim.bag` rolls it back in a copy); its commit syncs to disk (slower checkpoints) and
it is not Jazzy's default. MCAP with checkpoints is the default here: it stays the standard format,
is readable after a SIGKILL without any repair, and is cheaper to write. The checkpoints rely on
rosbags' `McapWriter`/`Writer` internals as of rosbags 0.11.9 (pinned in requirements.txt: the file
``bio``, the pending ``chunk``, ``close_chunk``, ``close``, the writer's counts); if they change, the
recorder warns and falls back to writing the bag only at close.

Executor: `rclpy.experimental.EventsExecutor` (SingleThreadedExecutor if it cannot be made), spun in
slices with a timeout: rclpy 7.1.6's EventsExecutor spun without one stalls its timers.

Loss accounting
---------------
Per topic: messages received and bytes; for tdrive/sensors the gaps in the header stamps (a gap is
an interval longer than 1.5 sampling periods; ``missing`` counts the samples that fit in it) and
stamps out of order. Publishers may report what they published in their /diagnostics as a KeyValue
``published:<topic>`` (an integer count since start; the plant's ``samples_published`` of its
``plant: thrust command`` status counts for tdrive/sensors, `tdrive_sim.bag.published_counts`);
the recorder then reports
``lost = published - received`` (from the last report; messages in flight make it approximate).
All of it goes to /diagnostics (status ``recorder``, WARN when anything is lost) every
``diagnostics_period`` and to the ``recording summary`` printed at exit.
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import io
import math
import re
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from tdrive_sim.bag import StampGaps, published_counts
from tdrive_control.nodes.qos import STREAM_DEPTH
from tdrive_control.nodes.ros_executor import node_main

NODE_NAME = 'recorder'

DEFAULT_TOPICS = {
    'tdrive/sensors': 'sensor_msgs/msg/JointState',
    'tdrive/regime': 'diagnostic_msgs/msg/DiagnosticArray',
    'tdrive/thrust_cmd': 'geometry_msgs/msg/WrenchStamped',
    'tdrive/sim/truth': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
STAMP_TOPICS = ('tdrive/sensors',)
DISCOVERY_PERIOD = 0.05
"""Steady seconds between looks at the graph for the first publisher of a topic not yet subscribed."""
"""Topics whose header stamps are checked for gaps (constant-rate samples)."""
STORAGES = ('mcap', 'sqlite3')
ROSBAG2_VERSION = 9


class RecorderError(Exception):
    """A bad parameter or an unusable bag path: one line, exit status 2."""


# --- the bag writer with checkpoints (no rclpy) ----------------------------------------------------

class _Spool(io.BytesIO):
    """Collects a checkpoint's records in memory; tell() reports the offset they will have in the file."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:  # noqa: D102
        return self.base + super().tell()

    def close(self) -> None:  # McapWriter.close closes its file at the end: keep the spool
        pass


class _McapCheckpoints:
    """Wraps rosbags' McapWriter: `commit` makes the file a complete, indexed MCAP file as it stands."""

    def __init__(self, real) -> None:
        from rosbags.rosbag2.storage_mcap import McapWriter

        for name in ('bio', 'chunk', 'chunks', 'close_chunk', 'close', 'write', 'add_connection', 'add_msgtype'):
            if not hasattr(real, name):
                raise AttributeError(f'McapWriter.{name}')
        self._cls = McapWriter
        self.real = real
        self.path = real.path
        self.version = ROSBAG2_VERSION
        self.metadata = ''
        real.bio.flush()
        self.data_end = real.bio.tell()   # where the data ends and the trailer of the last commit starts
        real.close_chunk = self._chunk_full  # rosbags closes a chunk itself when it exceeds 1 MiB
        self.commits = 0

    def add_msgtype(self, connection) -> None:
        self.real.add_msgtype(connection)

    def add_connection(self, connection, offered_qos_profiles: str) -> None:
        self.real.add_connection(connection, offered_qos_profiles)

    def write(self, connection, timestamp: int, data) -> None:
        self.real.write(connection, timestamp, data)

    def _chunk_full(self) -> None:
        self.commit(self.version, self.metadata)

    def commit(self, version: int, metadata: str) -> None:
        """Write the pending chunk, then summary and footer, in one write over the previous trailer."""
        self.version, self.metadata = version, metadata
        real, file = self.real, self.real.bio
        spool = _Spool(self.data_end)
        real.bio = spool
        try:
            if any(real.chunk.msgs.values()):
                self._cls.close_chunk(real)
            data_end = spool.tell()
            # A pending chunk without messages holds only schema/channel records, which the summary
            # carries too: leave it pending (close() would otherwise close it by calling us again).
            real.close_chunk = lambda: None
            self._cls.close(real, version, metadata)  # the trailer, into the spool (its close() is a no-op)
        finally:
            real.bio = file
            real.close_chunk = self._chunk_full
        file.seek(self.data_end)
        file.write(spool.getbuffer())
        file.truncate()
        file.flush()
        self.data_end = data_end
        self.commits += 1

    def close(self, version: int, metadata: str) -> None:
        """rosbags' Writer.close calls this last: the final commit, and the file is closed."""
        self.commit(version, metadata)
        self.real.bio.close()

    def abort(self) -> None:
        self.real.abort()


class _Sqlite3Checkpoints:
    """Wraps rosbags' Sqlite3Writer: `commit` commits the open transaction."""

    def __init__(self, real) -> None:
        for name in ('conn', 'close', 'write'):
            if not hasattr(real, name):
                raise AttributeError(f'Sqlite3Writer.{name}')
        self.real = real
        self.path = real.path
        self.commits = 0

    def add_msgtype(self, connection) -> None:
        self.real.add_msgtype(connection)

    def add_connection(self, connection, offered_qos_profiles: str) -> None:
        self.real.add_connection(connection, offered_qos_profiles)

    def write(self, connection, timestamp: int, data) -> None:
        self.real.write(connection, timestamp, data)

    def commit(self, version: int, metadata: str) -> None:  # noqa: ARG002 - the metadata row is written at close
        self.real.conn.commit()
        self.commits += 1

    def close(self, version: int, metadata: str) -> None:
        self.real.close(version, metadata)
        self.commits += 1

    def abort(self) -> None:
        self.real.abort()


def checkpoint_metadata(writer) -> dict:
    """metadata.yaml's content for the bag as it stands: rosbags' `Writer.close` dict (rosbags 0.11.9),
    built here because rosbags' own YAML dump (ruamel, pure Python) takes about 60 ms a time, which
    would stall the subscriptions; this one is dumped with libyaml. The final metadata.yaml is
    rosbags' own."""
    from rosbags.interfaces import ConnectionExtRosbag2
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9

    dump_qos = dump_qos_v9 if writer.version >= 9 else dump_qos_v8
    name = writer.storage.path.name
    duration = max(0, writer.max_timestamp - writer.min_timestamp)
    start = writer.min_timestamp
    count = sum(writer.counts.values())
    return {'rosbag2_bagfile_information': {
        'version': writer.version,
        'storage_identifier': writer.storage_plugin.name.lower(),
        'relative_file_paths': [name],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': x.topic, 'type': x.msgtype,
                                'serialization_format': x.ext.serialization_format,
                                'offered_qos_profiles': dump_qos(x.ext.offered_qos_profiles),
                                'type_description_hash': x.digest},
             'message_count': writer.counts[x.id]}
            for x in writer.connections if isinstance(x.ext, ConnectionExtRosbag2)],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': writer.custom_data or None,
        'ros_distro': 'rosbags',
    }}


def _yaml(data) -> str:
    import yaml

    return yaml.dump(data, Dumper=getattr(yaml, 'CSafeDumper', yaml.SafeDumper), default_flow_style=False)


class BagSink:
    """A rosbags `Writer` whose bag directory is complete and readable after every `checkpoint()`.

    A checkpoint commits the storage (MCAP: chunk, summary and footer; sqlite3: the transaction)
    and rewrites metadata.yaml atomically. `close()` is rosbags' own `Writer.close`.
    """

    def __init__(self, path: str | Path, storage: str = 'mcap') -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if self.path.exists():
            raise RecorderError(f'bag: {self.path} exists already; the recorder writes a new bag directory '
                                'and never overwrites one')
        if storage not in STORAGES:
            raise RecorderError(f"storage: must be one of {', '.join(STORAGES)}, got {storage!r}")
        self.storage = storage
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self.checkpoints_enabled = True
        self.warning: str | None = None
        self.dirty = False
        self.checkpoints = 0
        self.closed = False
        self.messages = 0
        self.checkpointed = 0
        """Messages in the bag as of the last checkpoint: what a SIGKILL now would keep."""
        self._wrapper = None

    def open(self) -> None:
        from rosbags.rosbag2 import WriterError

        try:
            self.writer.open()
        except (WriterError, OSError) as error:
            raise RecorderError(f'bag: cannot create {self.path}: {error}') from None
        try:
            for name in ('storage', 'version', 'storage_plugin', 'connections', 'counts', 'min_timestamp',
                         'max_timestamp', 'custom_data'):
                if not hasattr(self.writer, name):
                    raise AttributeError(f'Writer.{name}')
            cls = _McapCheckpoints if self.storage == 'mcap' else _Sqlite3Checkpoints
            self._wrapper = cls(self.writer.storage)
            self.writer.storage = self._wrapper
        except AttributeError as missing:  # rosbags changed its internals: write the bag at close only
            self.checkpoints_enabled = False
            self.warning = (f'rosbags lacks {missing}: no checkpoints, the bag is complete only after a '
                            'clean stop')
        self.checkpoint(force=True)

    def add_connection(self, topic: str, msgtype: str, offered_qos_profiles=()):
        conn = self.writer.add_connection(topic, msgtype, typestore=self.typestore,
                                          offered_qos_profiles=list(offered_qos_profiles))
        self.dirty = True
        return conn

    def type_hash(self, msgtype: str) -> str:
        return self.typestore.hash_rihs01(msgtype)

    def write(self, connection, t_ns: int, data: bytes) -> None:
        self.writer.write(connection, t_ns, data)
        self.messages += 1
        self.dirty = True

    def checkpoint(self, force: bool = False) -> bool:
        """Make the bag directory complete as it stands (storage file and metadata.yaml)."""
        if self.closed or not self.checkpoints_enabled or not (self.dirty or force):
            return False
        metadata = checkpoint_metadata(self.writer)
        self._wrapper.commit(self.writer.version, _yaml(metadata['rosbag2_bagfile_information']).strip())
        target = self.path / 'metadata.yaml'
        tmp = target.with_suffix('.yaml.tmp')
        tmp.write_text(_yaml(metadata), 'utf8')
        tmp.replace(target)
        self.dirty = False
        self.checkpoints += 1
        self.checkpointed = self.messages
        return True

    @property
    def commits(self) -> int:
        """Checkpoints plus the chunks rosbags closed by itself (each one also completes the MCAP file)."""
        return self._wrapper.commits if self._wrapper is not None else 0

    def close(self) -> None:
        """Close the bag: rosbags' own Writer.close (final trailer or commit, metadata.yaml)."""
        if self.closed:
            return
        self.closed = True
        self.writer.close()


# --- helpers on raw CDR and on the topic table ------------------------------------------------------

_STAMP_LE, _STAMP_BE = struct.Struct('<iI'), struct.Struct('>iI')


def header_stamp_ns(cdr: bytes) -> int:
    """The header stamp (first field) of a serialized stamped message, in ns."""
    unpack = _STAMP_LE.unpack_from if cdr[1] & 1 else _STAMP_BE.unpack_from
    sec, nanosec = unpack(cdr, 4)
    return sec * 1_000_000_000 + nanosec


def message_class(msgtype: str):
    """The rclpy message class of 'pkg/msg/Type'."""
    match = re.fullmatch(r'([A-Za-z_]\w*)/msg/([A-Za-z_]\w*)', msgtype)
    if not match:
        raise RecorderError(f"topics: {msgtype!r} is not a message type (pkg/msg/Type)")
    try:
        return getattr(importlib.import_module(f'{match[1]}.msg'), match[2])
    except (ImportError, AttributeError):
        raise RecorderError(f'topics: message type {msgtype} is not installed') from None


def parse_topics(entries) -> dict[str, str]:
    """topic -> type from the `topics` parameter (known names, or NAME=pkg/msg/Type)."""
    topics: dict[str, str] = {}
    for entry in entries:
        name, sep, msgtype = str(entry).strip().partition('=')
        name = name.strip()
        if not name:
            raise RecorderError(f'topics: empty topic name in {entry!r}')
        if not sep:
            msgtype = DEFAULT_TOPICS.get(name) or DEFAULT_TOPICS.get(name.lstrip('/'))
            if msgtype is None:
                raise RecorderError(f"topics: unknown topic {name!r}; give its type as {name}=pkg/msg/Type "
                                    f"(known: {', '.join(DEFAULT_TOPICS)})")
        topics[name] = msgtype.strip()
    if not topics:
        raise RecorderError('topics: must name at least one topic')
    return topics


@dataclass
class TopicState:
    name: str            # as given
    resolved: str        # fully qualified, as written in the bag
    msgtype: str
    connection: object = None
    received: int = 0
    bytes: int = 0
    published: int | None = None
    track_stamps: bool = False
    stamp_gaps: StampGaps = field(default_factory=StampGaps)
    hash_mismatch: str | None = None

    def gaps(self) -> dict | None:
        return self.stamp_gaps.summary() if self.track_stamps else None

    def lost(self) -> int | None:
        return None if self.published is None else max(self.published - self.received, 0)


# --- the node ----------------------------------------------------------------------------------------

def _rosbags_qos(profile):
    """rclpy QoSProfile -> rosbags Qos (the enums have the same values in both)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def duration(value) -> QosTime:
        ns = int(value.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    def enum(cls, policy):
        try:
            return cls(int(policy))
        except ValueError:
            return cls.UNKNOWN

    return Qos(history=enum(QosHistory, profile.history), depth=int(profile.depth),
               reliability=enum(QosReliability, profile.reliability),
               durability=enum(QosDurability, profile.durability),
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=enum(QosLiveliness, profile.liveliness),
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def adapted_qos(offered) -> QoSProfile:
    """The reader QoS for a topic's publishers, as ``ros2 bag record`` adapts it: reliable if every
    publisher is reliable, else best effort; transient-local if every publisher is, else volatile
    (a transient-local reader would not match a volatile writer); keep-last `STREAM_DEPTH`. With
    transient-local writers (the detector's and the controller's) a recorder that matches late
    still gets what they published before, up to their history depth."""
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
        self.incompatible_qos = 0
        self.write_error: str | None = None
        self.topics: dict[str, TopicState] = {}
        self._events = SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos)
        self._subscriptions_by_topic = {}
        for name, msgtype in self.topic_types.items():
            resolved = self.resolve_topic_name(name)
            state = TopicState(name, resolved, msgtype, track_stamps=name.lstrip('/') in STAMP_TOPICS)
            self.topics[resolved] = state
        self._diagnostics_state = self.topics.get('/diagnostics')
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD, self._subscribe_discovered, clock=self._steady)
        self._subscribe_discovered()
        self._flush_timer = self.create_timer(self.flush_every, self._on_flush, clock=self._steady)
        self._diag_timer = self.create_timer(self.diagnostics_period, self._on_diagnostics, clock=self._steady)
        self.get_logger().info(f'recording {len(self.topics)} topics to {self.bag_path} ({self.storage}, '
                               f'checkpoint every {self.flush_every:g} s)')

    # parameters
    def _read_parameters(self) -> None:
        default_bag = datetime.datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        read_only = {'read_only': True}
        self.declare_parameter('bag', default_bag, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING, description='output bag directory (must not exist)', **read_only))
        self.declare_parameter('topics', list(DEFAULT_TOPICS), ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY,
            description='topics to record: known names, or NAME=pkg/msg/Type', **read_only))
        self.declare_parameter('storage', 'mcap', ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING, description='mcap or sqlite3',
            additional_constraints='one of: mcap, sqlite3', **read_only))
        for name, default, doc in (
                ('flush_every', 0.5, 'seconds between checkpoints (bounds what a SIGKILL loses)'),
                ('diagnostics_period', 1.0, 'seconds between /diagnostics reports')):
            # Dynamically typed so that an integer (flush_every:=1) is accepted as seconds too.
            self.declare_parameter(name, default, ParameterDescriptor(
                dynamic_typing=True, description=f'{doc} [s]', additional_constraints='seconds in [0.001, 3600]',
                **read_only))
        self.bag_path = str(self.get_parameter('bag').value or '').strip()
        if not self.bag_path:
            raise RecorderError('bag: must be a directory path')
        self.topic_types = parse_topics(self.get_parameter('topics').value)
        self.message_classes = {name: message_class(msgtype) for name, msgtype in self.topic_types.items()}
        self.storage = str(self.get_parameter('storage').value)
        if self.storage not in STORAGES:
            raise RecorderError(f"storage: must be one of {', '.join(STORAGES)}, got {self.storage!r}")
        for name in ('flush_every', 'diagnostics_period'):
            value = self.get_parameter(name).value
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not 1e-3 <= value <= 3600.0:
                raise RecorderError(f'{name}: must be a number of seconds in [0.001, 3600], got {value!r}')
            setattr(self, name, float(value))

    # subscribing: each topic once its first publisher is in the graph, with QoS adapted to it
    def _subscribe_discovered(self) -> None:
        pending = [state for state in self.topics.values() if state.resolved not in self._subscriptions_by_topic]
        for state in pending:
            infos = self.get_publishers_info_by_topic(state.resolved)
            if not infos and state.resolved != '/diagnostics':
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
        qos = [_rosbags_qos(info.qos_profile) for info in infos]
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
        for status in msg.status:
            if status.name.startswith(NODE_NAME):
                continue
            counts = published_counts(status.name, {item.key: item.value for item in status.values})
            for topic, count in counts.items():
                state = self.topics.get('/' + topic) or self.topics.get(self.resolve_topic_name(topic))
                if state is not None:
                    state.published = max(state.published or 0, count)

    def _on_incompatible_qos(self, event) -> None:
        self.incompatible_qos += 1
        self.get_logger().warning(f'incompatible QoS with a publisher (policy {event.last_policy_kind}): '
                                  'its messages are not recorded')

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
        out = {}
        for state in self.topics.values():
            entry = {'received': state.received, 'bytes': state.bytes}
            if state.published is not None:
                entry['published'] = state.published
                entry['lost'] = state.lost()
            gaps = state.gaps()
            if gaps is not None:
                entry.update({'stamp_' + k: v for k, v in gaps.items()})
            out[state.resolved] = entry
        return out

    @staticmethod
    def lost_total(loss: dict) -> int:
        """Messages known lost: publisher-reported minus received, plus samples missing from the stamps."""
        return sum((entry.get('lost') or 0) + (entry.get('stamp_missing') or 0) for entry in loss.values())

    def _on_diagnostics(self) -> None:
        self._add_discovered()
        if not self.context.ok():
            return
        loss = self.loss()
        lost = self.lost_total(loss)
        level = DiagnosticStatus.OK
        message = f'recording: {self.sink.messages} messages, {lost} lost'
        if lost or self.incompatible_qos:
            level = DiagnosticStatus.WARN
            if self.incompatible_qos:
                message += f'; incompatible QoS with {self.incompatible_qos} publisher(s)'
        if self.write_error:
            level, message = DiagnosticStatus.ERROR, f'not recording: {self.write_error}'
        values = [KeyValue(key='bag', value=self.bag_path), KeyValue(key='storage', value=self.storage),
                  KeyValue(key='messages', value=str(self.sink.messages)), KeyValue(key='lost', value=str(lost)),
                  KeyValue(key='checkpoints', value=str(self.sink.commits)),
                  KeyValue(key='checkpointed', value=str(self.sink.checkpointed)),
                  KeyValue(key='incompatible_qos', value=str(self.incompatible_qos))]
        for topic, entry in loss.items():
            values.append(KeyValue(key=f'publishers:{topic}', value=str(self.count_publishers(topic))))
            values.extend(KeyValue(key=f'{key}:{topic}', value=str(value)) for key, value in entry.items())
        msg = DiagnosticArray(status=[DiagnosticStatus(level=level, name=NODE_NAME, message=message,
                                                       hardware_id='tdrive_sim', values=values)])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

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



def format_summary(bag: str, storage: str, wall_s: float, loss: dict, error: str | None = None,
                   incompatible_qos: int = 0) -> str:
    total = sum(entry['received'] for entry in loss.values())
    size = sum(entry['bytes'] for entry in loss.values())
    lines = [f'recording summary: {bag} ({storage}), {wall_s:.1f} s, {total} messages, {size / 1e6:.2f} MB']
    for topic, entry in loss.items():
        text = f"  {topic:22} {entry['received']:8d} received"
        if 'published' in entry:
            text += f", {entry['published']} published, {entry['lost']} lost"
        if entry.get('stamp_period_s'):
            text += (f", stamp gaps {entry['stamp_gaps']} ({entry['stamp_missing']} samples missing, "
                     f"{entry['stamp_out_of_order']} out of order)")
        lines.append(text)
    if incompatible_qos:
        lines.append(f'  incompatible QoS with {incompatible_qos} publisher(s): their messages were not recorded')
    if error:
        lines.append(f'  recording stopped by an error: {error}')
    return '\n'.join(lines)


# --- the executable ----------------------------------------------------------------------------------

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
                     start_errors=(RecorderError, ParameterException), on_stop=on_stop,
                     exit_code=lambda stop, node: 1 if node is not None and node.write_error else 0)


if __name__ == '__main__':
    sys.exit(main())
