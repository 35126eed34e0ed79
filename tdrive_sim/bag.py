"""Reading a rosbag2 bag of the stack into per-topic numpy arrays (pure: rosbags and numpy, no rclpy).

Any rosbag2 bag, MCAP or sqlite3, this recorder's or ``ros2 bag record``'s, read with rosbags'
`AnyReader` (definitions from the bag, the Jazzy typestore where a bag has none)::

    bag = read_bag('runs/prototype-1')
    bag.sensors.axial_velocity      # m/s, one entry per sample; bag.sensors.stamp its stamps (s)
    bag.truth.field('preload')      # N
    bag.regime.regime               # indices into REGIMES (-1: an unknown name)
    bag.missing                     # the stack's topics the bag does not hold

``log_ns`` is each message's log time (int64 ns, the recorder's receive time), ``stamp`` its header
stamp (float64 s). Topics match without their leading slash and must have the expected type (others
are in ``bag.skipped``). A bag that was not closed is recovered, never modified (`read_bag`).
"""
from __future__ import annotations

import math
import shutil
import sqlite3
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdrive_control.interfaces import (CLOCK_TOPIC, DIAGNOSTICS_TOPIC, JOINT_NAMES, PLANT_COMMAND_STATUS,
                                       REGIME_TOPIC, SAMPLES_PUBLISHED_KEY, SENSORS_TOPIC, THRUST_TOPIC,
                                       TRUTH_FLOAT_KEYS, TRUTH_TOPIC)
from tdrive_control.model.regimes import REGIMES
from tdrive_control.nodes.stamps import stamp_seconds

SENSORS = SENSORS_TOPIC
REGIME = REGIME_TOPIC
THRUST = THRUST_TOPIC
TRUTH = TRUTH_TOPIC
CLOCK = CLOCK_TOPIC.lstrip('/')
DIAGNOSTICS = DIAGNOSTICS_TOPIC.lstrip('/')

TOPIC_TYPES = {
    SENSORS: 'sensor_msgs/msg/JointState',
    REGIME: 'diagnostic_msgs/msg/DiagnosticArray',
    THRUST: 'geometry_msgs/msg/WrenchStamped',
    TRUTH: 'diagnostic_msgs/msg/DiagnosticArray',
    CLOCK: 'rosgraph_msgs/msg/Clock',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}
JOINTS = JOINT_NAMES
TRUTH_FLOAT_FIELDS = TRUTH_FLOAT_KEYS
GAP_FACTOR = 1.5
"""An interval between stamps longer than this many sampling periods is a gap."""
REGIME_INDEX = {regime.value: regime.index for regime in REGIMES}


class BagError(ValueError):
    """Not a rosbag2 bag, or one that cannot be read (a one-line reason)."""


# --- the arrays ----------------------------------------------------------------------------------

@dataclass
class Joint:
    """One joint of the sensor samples: position, velocity and effort per sample (NaN where not given)."""

    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass
class Sensors:
    """tdrive/sensors: one entry per sample; NaN where a sample lacks a joint or a quantity."""

    log_ns: np.ndarray
    stamp: np.ndarray
    joints: dict[str, Joint]

    def __len__(self) -> int:
        return self.stamp.size

    def _get(self, joint: str, quantity: str) -> np.ndarray:
        found = self.joints.get(joint)
        return getattr(found, quantity) if found is not None else np.full(self.stamp.size, np.nan)

    axial_position = property(lambda self: self._get('axial', 'position'))
    axial_velocity = property(lambda self: self._get('axial', 'velocity'))
    wheel_position = property(lambda self: self._get('wheel', 'position'))
    wheel_velocity = property(lambda self: self._get('wheel', 'velocity'))
    arm_angle = property(lambda self: self._get('arm', 'position'))
    embedment = property(lambda self: self._get('embedment', 'position'))
    preload = property(lambda self: self._get('preload', 'effort'))


@dataclass
class Regimes:
    """tdrive/regime: the detector's classifications (status[0])."""

    log_ns: np.ndarray
    stamp: np.ndarray
    regime: np.ndarray       # int8 index into REGIMES, -1 for an unknown name
    stage: np.ndarray        # int, -1 where not given
    confidence: np.ndarray   # float, NaN where not given

    def __len__(self) -> int:
        return self.stamp.size


@dataclass
class Thrust:
    """tdrive/thrust_cmd: stamp = the stamp of the sensor sample each command answers."""

    log_ns: np.ndarray
    stamp: np.ndarray
    force: np.ndarray        # force.x, N

    def __len__(self) -> int:
        return self.stamp.size


@dataclass
class Truth:
    """tdrive/sim/truth: the plant's ground truth per sample."""

    log_ns: np.ndarray
    stamp: np.ndarray
    regime: np.ndarray                 # int8 index into REGIMES, -1 for an unknown name
    stage: np.ndarray                  # int, -1 where not given
    torque_saturated: np.ndarray       # bool
    fields: dict[str, np.ndarray]      # TRUTH_FLOAT_FIELDS (NaN where not given)

    def __len__(self) -> int:
        return self.stamp.size

    def field(self, name: str) -> np.ndarray:
        """The float values of the truth key `name` (one of TRUTH_FLOAT_FIELDS), per sample."""
        return self.fields[name]


@dataclass
class Clock:
    """/clock: the sim time t (s) of each message."""

    log_ns: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return self.t.size


@dataclass
class DiagnosticRecord:
    """One status of a /diagnostics message, with its values as strings."""

    log_ns: int
    stamp: float
    name: str
    level: int
    message: str
    values: dict[str, str]


@dataclass
class TopicInfo:
    """A topic as the bag's metadata has it: type, message count, offered QoS and type hash."""

    name: str                 # as in the bag
    msgtype: str
    count: int
    offered_qos: list         # rosbags Qos tuples
    type_hash: str


@dataclass
class Bag:
    """A bag as `read_bag` returns it: its topics, the stack's topics as arrays (None where absent),
    the diagnostics, what was skipped and why, and what recovery did (None for a closed bag)."""

    path: Path
    storage: str                                   # 'mcap' or 'sqlite3'
    topics: dict[str, TopicInfo]                   # by name as in the bag
    start_ns: int | None = None
    end_ns: int | None = None
    sensors: Sensors | None = None
    regime: Regimes | None = None
    thrust: Thrust | None = None
    truth: Truth | None = None
    clock: Clock | None = None
    diagnostics: list[DiagnosticRecord] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)   # topic -> why it was not read
    recovered: str | None = None

    @property
    def duration_s(self) -> float:
        """From the first to the last message's log time (s); 0 for an empty bag."""
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) * 1e-9

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic, by name as in the bag."""
        return {name: info.count for name, info in self.topics.items()}

    @property
    def missing(self) -> list[str]:
        """The stack's topics (TOPIC_TYPES) with no message in the bag."""
        skipped = {_key(name) for name in self.skipped}
        present = {_key(name) for name, info in self.topics.items() if info.count} - skipped
        return [topic for topic in TOPIC_TYPES if topic not in present]

    def last_diagnostics(self, name: str) -> DiagnosticRecord | None:
        """The last record of the status `name`, or None."""
        for record in reversed(self.diagnostics):
            if record.name == name:
                return record
        return None


def _key(topic: str) -> str:
    return topic.lstrip('/')


# --- locating and recovering -------------------------------------------------------------------------

_MCAP_MAGIC = b'\x89MCAP0\r\n'


def _storage_files(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.suffix in ('.mcap', '.db3') and p.is_file())


def _locate(path: Path) -> tuple[list[Path], str]:
    """What AnyReader should open, and the storage: a bag directory, or a single .mcap/.db3 file."""
    if not path.exists():
        raise BagError(f'{path} does not exist')
    if path.is_file():
        if path.suffix not in ('.mcap', '.db3'):
            raise BagError(f'{path} is not a rosbag2 bag (a directory with metadata.yaml, or a .mcap or .db3 file)')
        return [path], 'mcap' if path.suffix == '.mcap' else 'sqlite3'
    files = _storage_files(path)
    if not (path / 'metadata.yaml').exists() and not files:
        raise BagError(f'{path} is not a rosbag2 bag (no metadata.yaml and no .mcap or .db3 file in it)')
    storage = 'mcap' if any(p.suffix == '.mcap' for p in files) else 'sqlite3'
    if (path / 'metadata.yaml').exists():
        try:
            import yaml

            info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
            storage = str(info.get('storage_identifier') or storage)
        except Exception:  # noqa: BLE001 - an unreadable metadata.yaml: read the storage file instead
            return files, storage
        return [path], storage
    return files, storage


def _read_str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from('<I', buf, pos)
    return buf[pos + 4:pos + 4 + n].decode(), pos + 4 + n


def _scan_records(buf: bytes, pos: int, end: int, out: dict) -> None:
    """Schema, channel and message records of buf[pos:end] (a file's data section or a chunk's)."""
    while pos + 9 <= end:
        op = buf[pos]
        (length,) = struct.unpack_from('<Q', buf, pos + 1)
        body, nxt = pos + 9, pos + 9 + length
        if nxt > end:
            out['torn'] = True
            return
        if op == 0x03:
            (sid,) = struct.unpack_from('<H', buf, body)
            name, p = _read_str(buf, body + 2)
            encoding, p = _read_str(buf, p)
            (n,) = struct.unpack_from('<I', buf, p)
            out['schemas'][sid] = (name, encoding, buf[p + 4:p + 4 + n].decode())
        elif op == 0x04:
            cid, sid = struct.unpack_from('<HH', buf, body)
            topic, p = _read_str(buf, body + 4)
            encoding, p = _read_str(buf, p)
            (n,) = struct.unpack_from('<I', buf, p)
            meta, q, stop = {}, p + 4, p + 4 + n
            while q < stop:
                key, q = _read_str(buf, q)
                value, q = _read_str(buf, q)
                meta[key] = value
            out['channels'].setdefault(cid, (sid, topic, encoding, meta))
        elif op == 0x05:
            cid, _seq, log_time = struct.unpack_from('<HIQ', buf, body)
            out['messages'].append((cid, log_time, bytes(buf[body + 22:nxt])))
        elif op == 0x06:
            _start, _end, size, _crc = struct.unpack_from('<QQQI', buf, body)
            compression, p = _read_str(buf, body + 28)
            (n,) = struct.unpack_from('<Q', buf, p)
            data = buf[p + 8:p + 8 + n]
            try:
                if compression == 'zstd':
                    try:
                        from compression import zstd  # Python 3.14
                    except ImportError:
                        from backports import zstd
                    data = zstd.decompress(data)
                elif compression == 'lz4':
                    from lz4.frame import decompress
                    data = decompress(data)
                elif compression:
                    raise ValueError(compression)
            except Exception:  # noqa: BLE001 - an undecodable chunk is lost, not the bag
                out['bad_chunks'] += 1
            else:
                _scan_records(data, 0, len(data), out)
        elif op in (0x0F, 0x02):  # data end, footer: the data section is over
            return
        pos = nxt


def recover_mcap(source: Path, destination: Path) -> dict:
    """Copy every complete record of a possibly truncated MCAP file into a new bag directory.

    Top-level messages and complete chunks are scanned record by record, so a writer killed mid-write
    loses only the record it was writing.

    Parameters
    ----------
    source : Path
        The MCAP file, without a valid footer or summary.
    destination : Path
        A bag directory to create.

    Returns
    -------
    dict
        Counts: messages, channels, torn (1 if the file ended inside a record) and bad_chunks.

    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    buf = source.read_bytes()
    if not buf.startswith(_MCAP_MAGIC):
        raise BagError(f'{source} is not an MCAP file')
    out = {'schemas': {}, 'channels': {}, 'messages': [], 'torn': False, 'bad_chunks': 0}
    _scan_records(buf, len(_MCAP_MAGIC), len(buf), out)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(destination, version=9, storage_plugin=StoragePlugin.MCAP)
    connections = {}
    with writer:
        for cid, (sid, topic, _encoding, meta) in out['channels'].items():
            if sid not in out['schemas']:
                continue
            msgtype, encoding, definition = out['schemas'][sid]
            if msgtype not in typestore.fielddefs and encoding == 'ros2msg':
                try:
                    typestore.register(get_types_from_msg(definition, msgtype))
                except Exception:  # noqa: BLE001 - a definition rosbags cannot parse: skip the channel
                    continue
            if msgtype not in typestore.fielddefs:
                continue
            try:
                qos = parse_qos(meta.get('offered_qos_profiles', '') or [])
            except Exception:  # noqa: BLE001
                qos = []
            connections[cid] = writer.add_connection(topic, msgtype, typestore=typestore, offered_qos_profiles=qos)
        written = 0
        for cid, log_time, data in out['messages']:
            if cid in connections:
                writer.write(connections[cid], log_time, data)
                written += 1
    return {'messages': written, 'channels': len(connections), 'torn': out['torn'], 'bad_chunks': out['bad_chunks']}


def _rollback_sqlite(source: Path, destination_dir: Path) -> Path:
    """A copy of a .db3 with its hot journal (if any) rolled back, as sqlite does on opening."""
    target = destination_dir / source.name
    for suffix in ('', '-journal', '-wal'):
        extra = source.with_name(source.name + suffix)
        if extra.exists():
            shutil.copy2(extra, destination_dir / extra.name)
    with sqlite3.connect(target) as conn:
        conn.execute('PRAGMA integrity_check').fetchall()
    return target


# --- reading -----------------------------------------------------------------------------------------

def _open(paths: list[Path], storage: str, tmp: Path) -> tuple[object, str | None]:
    """An open AnyReader on the bag; recovering it into `tmp` if it was not closed."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    default = get_typestore(Stores.ROS2_JAZZY)

    def attempt(targets):
        reader = AnyReader(targets, default_typestore=default)
        reader.open()
        return reader

    note = None
    if paths[0].is_dir() or len(paths) == 1:
        try:
            return attempt(paths), None
        except Exception as error:  # noqa: BLE001 - fall through to the recovery
            first_error = error
    else:
        first_error = BagError(f'{len(paths)} storage files and no metadata.yaml')
    files = _storage_files(paths[0]) if paths[0].is_dir() else paths
    if not files:
        raise BagError(f'cannot read {paths[0]}: {first_error}')
    recovered_dir = tmp / 'recovered'
    if all(f.suffix == '.mcap' for f in files) and len(files) == 1:
        try:
            counts = recover_mcap(files[0], recovered_dir)
        except BagError:
            raise
        except Exception as error:  # noqa: BLE001
            raise BagError(f'cannot read {paths[0]} ({first_error}) nor recover it: {error}') from None
        note = (f'not closed ({_one_line(first_error)}): recovered {counts["messages"]} messages from the '
                f'complete records of {files[0].name}' + ('; the file ends inside a record' if counts['torn'] else ''))
        return attempt([recovered_dir]), note
    if all(f.suffix == '.db3' for f in files) and len(files) == 1:
        tmp_db = tmp / 'db'
        tmp_db.mkdir()
        try:
            copy = _rollback_sqlite(files[0], tmp_db)
            reader = attempt([copy])
        except Exception as error:  # noqa: BLE001
            raise BagError(f'cannot read {paths[0]}: {_one_line(first_error)}; nor the storage file: '
                           f'{_one_line(error)}') from None
        return reader, f'read from {files[0].name} alone ({_one_line(first_error)})'
    raise BagError(f'cannot read {paths[0]}: {_one_line(first_error)}')


def _one_line(error: BaseException) -> str:
    return (str(error) or type(error).__name__).splitlines()[0]


def read_bag(path: str | Path, topics: tuple[str, ...] | None = None) -> Bag:
    """Read the stack's topics from a bag into arrays.

    A bag that was not closed is recovered in a temporary copy: a directory without metadata.yaml is
    read from its storage file, an MCAP file without a valid summary through `recover_mcap`, a sqlite3
    file with a hot journal rolled back. The source is never modified.

    Parameters
    ----------
    path : str or Path
        A bag directory, or one .mcap or .db3 file.
    topics : tuple of str, optional
        The topics to read; all of TOPIC_TYPES by default.

    Returns
    -------
    Bag
        The arrays, with ``bag.recovered`` saying what recovery did (None for a closed bag).

    Raises
    ------
    BagError
        Not a rosbag2 bag, or one that cannot be read; the message is one line.

    """
    path = Path(path)
    paths, storage = _locate(path)
    wanted = {_key(t) for t in (topics or TOPIC_TYPES)}
    tmp = Path(tempfile.mkdtemp(prefix='tdrive-bag-'))
    try:
        reader, note = _open(paths, storage, tmp)
        try:
            return _read(reader, path, storage, wanted, note)
        finally:
            reader.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _read(reader, path: Path, storage: str, wanted: set[str], note: str | None) -> Bag:
    counts: dict[str, int] = {}
    for conn in reader.connections:
        counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
    topics = {}
    for conn in reader.connections:
        ext = getattr(conn, 'ext', None)
        topics.setdefault(conn.topic, TopicInfo(conn.topic, conn.msgtype, counts[conn.topic],
                                                list(getattr(ext, 'offered_qos_profiles', []) or []), conn.digest))
    bag = Bag(path=path, storage=storage, topics=topics, recovered=note)
    selected = []
    for conn in reader.connections:
        key = _key(conn.topic)
        if key not in wanted or key not in TOPIC_TYPES:
            continue
        if conn.msgtype != TOPIC_TYPES[key]:
            bag.skipped[conn.topic] = f'type {conn.msgtype}, expected {TOPIC_TYPES[key]}'
            continue
        selected.append(conn)
    rows: dict[str, list] = {key: [] for key in TOPIC_TYPES}
    seen = {key: 0 for key in TOPIC_TYPES}
    start = end = None
    for conn, t_ns, raw in reader.messages(connections=selected) if selected else ():
        key = _key(conn.topic)
        msg = reader.deserialize(raw, conn.msgtype)
        rows[key].append((t_ns, msg))
        seen[key] += 1
        start = t_ns if start is None else min(start, t_ns)
        end = t_ns if end is None else max(end, t_ns)
    # Counts from what was read (a bag's metadata may lag behind its storage after a crash).
    for name, info in topics.items():
        if _key(name) in seen and seen[_key(name)]:
            info.count = seen[_key(name)]
    if start is None and reader.message_count:  # nothing of ours in it: the bag's own extent
        start, end = reader.start_time, reader.end_time - 1
    bag.start_ns, bag.end_ns = start, end
    for key, builder in ((SENSORS, _sensors), (REGIME, _regimes), (THRUST, _thrust), (TRUTH, _truth),
                         (CLOCK, _clock)):
        if rows[key]:
            rows[key].sort(key=lambda row: row[0])
            setattr(bag, {SENSORS: 'sensors', REGIME: 'regime', THRUST: 'thrust', TRUTH: 'truth',
                          CLOCK: 'clock'}[key], builder(rows[key]))
    bag.diagnostics = [DiagnosticRecord(t_ns, stamp_seconds(msg.header.stamp), status.name, _level(status.level),
                                        status.message, {kv.key: kv.value for kv in status.values})
                       for t_ns, msg in sorted(rows[DIAGNOSTICS], key=lambda row: row[0]) for status in msg.status]
    return bag


def _level(level) -> int:
    return int.from_bytes(level, 'little') if isinstance(level, (bytes, bytearray)) else int(level)


def _log(rows) -> np.ndarray:
    return np.fromiter((t for t, _ in rows), dtype=np.int64, count=len(rows))


def _stamps(rows) -> np.ndarray:
    return np.fromiter((stamp_seconds(m.header.stamp) for _, m in rows), dtype=np.float64, count=len(rows))


def _sensors(rows) -> Sensors:
    n = len(rows)
    names: list[str] = []
    for _, msg in rows:
        for name in msg.name:
            if name not in names:
                names.append(name)
    joints = {name: Joint(np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)) for name in names}
    for k, (_, msg) in enumerate(rows):
        for quantity in ('position', 'velocity', 'effort'):
            values = getattr(msg, quantity)
            for j, name in enumerate(msg.name[:len(values)]):
                getattr(joints[name], quantity)[k] = values[j]
    return Sensors(_log(rows), _stamps(rows), joints)


def _status_values(msg) -> tuple[str, dict[str, str]]:
    if not msg.status:
        return '', {}
    status = msg.status[0]
    return status.message, {kv.key: kv.value for kv in status.values}


def _int(text: str | None, default: int = -1) -> int:
    try:
        return int(float(text)) if text not in (None, '') else default
    except ValueError:
        return default


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, '') else math.nan
    except ValueError:
        return math.nan


def _regimes(rows) -> Regimes:
    n = len(rows)
    regime = np.full(n, -1, dtype=np.int8)
    stage = np.full(n, -1, dtype=np.int64)
    confidence = np.full(n, np.nan)
    for k, (_, msg) in enumerate(rows):
        name, values = _status_values(msg)
        regime[k] = REGIME_INDEX.get(name, -1)
        stage[k] = _int(values.get('stage'))
        confidence[k] = _float(values.get('confidence'))
    return Regimes(_log(rows), _stamps(rows), regime, stage, confidence)


def _thrust(rows) -> Thrust:
    force = np.fromiter((m.wrench.force.x for _, m in rows), dtype=np.float64, count=len(rows))
    return Thrust(_log(rows), _stamps(rows), force)


def _truth(rows) -> Truth:
    n = len(rows)
    regime = np.full(n, -1, dtype=np.int8)
    stage = np.full(n, -1, dtype=np.int64)
    saturated = np.zeros(n, dtype=bool)
    fields = {name: np.full(n, np.nan) for name in TRUTH_FLOAT_FIELDS}
    for k, (_, msg) in enumerate(rows):
        name, values = _status_values(msg)
        regime[k] = REGIME_INDEX.get(name, -1)
        stage[k] = _int(values.get('stage'))
        saturated[k] = values.get('torque_saturated', '').strip().lower() in ('true', '1', 'yes')
        for key in TRUTH_FLOAT_FIELDS:
            fields[key][k] = _float(values.get(key))
    return Truth(_log(rows), _stamps(rows), regime, stage, saturated, fields)


def _clock(rows) -> Clock:
    return Clock(_log(rows), np.fromiter((stamp_seconds(m.clock) for _, m in rows), dtype=np.float64, count=len(rows)))


def sample_gaps(stamps_ns) -> dict:
    """Gaps in a constant-rate stamp sequence.

    Parameters
    ----------
    stamps_ns : array_like of int
        The stamps (ns), in arrival order.

    Returns
    -------
    dict
        ``gaps`` (intervals over GAP_FACTOR periods), ``missing`` (the samples they lack),
        ``out_of_order`` (intervals <= 0) and ``period_s`` (the 10th percentile of the positive
        intervals, s; None with fewer than three stamps).

    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size < 3:
        return {'gaps': 0, 'missing': 0, 'out_of_order': 0, 'period_s': None}
    diffs = np.diff(stamps)
    positive = diffs[diffs > 0]
    if positive.size == 0:
        return {'gaps': 0, 'missing': 0, 'out_of_order': int(np.sum(diffs <= 0)), 'period_s': None}
    # a low percentile, not the median: a systematic loss (every other sample) must not pass for the period
    period = float(np.percentile(positive, 10))
    long = positive[positive > GAP_FACTOR * period]
    return {'gaps': int(long.size), 'missing': int(np.sum(np.rint(long / period) - 1)),
            'out_of_order': int(np.sum(diffs <= 0)), 'period_s': period * 1e-9}


class StampGaps:
    """`sample_gaps` of a stream kept as it arrives, in bounded memory: the count of each interval
    between consecutive stamps (a constant-rate stream has a handful of distinct intervals), not the
    stamps themselves, which grow with the run."""

    def __init__(self) -> None:
        self.count = 0
        self.intervals: dict[int, int] = {}
        self._last: int | None = None

    def add(self, stamp_ns: int) -> None:
        """Count the interval from the previous stamp to `stamp_ns` (ns)."""
        if self._last is not None:
            interval = stamp_ns - self._last
            self.intervals[interval] = self.intervals.get(interval, 0) + 1
        self._last = stamp_ns
        self.count += 1

    def summary(self) -> dict:
        """The same figures as `sample_gaps` of every stamp added."""
        out_of_order = sum(n for d, n in self.intervals.items() if d <= 0)
        if self.count < 3:
            return {'gaps': 0, 'missing': 0, 'out_of_order': 0, 'period_s': None}
        positive = sorted((d, n) for d, n in self.intervals.items() if d > 0)
        if not positive:
            return {'gaps': 0, 'missing': 0, 'out_of_order': out_of_order, 'period_s': None}
        values = np.array([d for d, _ in positive], dtype=np.float64)
        counts = np.array([n for _, n in positive], dtype=np.int64)
        # numpy's default (linear) 10th percentile of the expanded intervals, from the counts
        cumulative = np.cumsum(counts)
        rank = 0.1 * (cumulative[-1] - 1)
        below, above = (values[np.searchsorted(cumulative, r, side='right')] for r in (math.floor(rank),
                                                                                       math.ceil(rank)))
        period = float(below + (above - below) * (rank - math.floor(rank)))
        long = values > GAP_FACTOR * period
        return {'gaps': int(counts[long].sum()),
                'missing': int(np.sum(counts[long] * (np.rint(values[long] / period) - 1))),
                'out_of_order': out_of_order, 'period_s': period * 1e-9}


PUBLISHED_PREFIX = 'published:'
PUBLISHED_ALIASES = {(PLANT_COMMAND_STATUS, SAMPLES_PUBLISHED_KEY): SENSORS}
"""Counts of published messages that nodes report under other names: the plant's sensor samples."""


def published_counts(status_name: str, values: dict[str, str]) -> dict[str, int]:
    """What a /diagnostics status says its node published, by topic.

    Parameters
    ----------
    status_name : str
        The status's name.
    values : dict of str to str
        Its KeyValues: ``published:<topic>`` = count, and the aliases of PUBLISHED_ALIASES.

    Returns
    -------
    dict of str to int
        Count by topic (without a leading slash); values that are not integers are left out.

    """
    out = {}
    for key, value in values.items():
        if key.startswith(PUBLISHED_PREFIX):
            topic = key[len(PUBLISHED_PREFIX):].strip()
        elif (status_name, key) in PUBLISHED_ALIASES:
            topic = PUBLISHED_ALIASES[status_name, key]
        else:
            continue
        try:
            out[_key(topic)] = int(value)
        except ValueError:
            pass
    return out


def match_stamps(reference: np.ndarray, stamps: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """For each reference stamp, the index of the entry of `stamps` with the same stamp.

    Parameters
    ----------
    reference : numpy.ndarray
        The stamps to look up (s).
    stamps : numpy.ndarray
        The stamps to find them in (s), in any order.
    tolerance : float
        Largest difference (s) that counts as the same stamp.

    Returns
    -------
    numpy.ndarray of int64
        An index into `stamps` per reference stamp, or -1; the last of duplicate stamps wins.

    """
    out = np.full(reference.size, -1, dtype=np.int64)
    if reference.size == 0 or stamps.size == 0:
        return out
    order = np.argsort(stamps, kind='stable')
    ordered = stamps[order]
    pos = np.searchsorted(ordered, reference, side='right') - 1
    valid = pos >= 0
    close = np.zeros(reference.size, dtype=bool)
    close[valid] = np.abs(ordered[pos[valid]] - reference[valid]) <= tolerance
    out[close] = order[pos[close]]
    return out


__all__ = ['Bag', 'BagError', 'Clock', 'DiagnosticRecord', 'JOINTS', 'Joint', 'Regimes', 'Sensors', 'TOPIC_TYPES',
           'Thrust', 'TopicInfo', 'Truth', 'match_stamps', 'published_counts', 'read_bag',
           'recover_mcap', 'sample_gaps']
