"""What the recorder records and how it accounts for it, without rclpy.

`RecorderParams` are the recorder node's parameters (``param()`` fields; `recorder_declarations`
gives them to `ParameterBinding`, with the start-up bag name as the default and ``topics`` as a
string list). `parse_topics` reads the ``topics`` entries and `message_class` imports their types;
`rosbags_qos` turns a publisher's QoS into the bag's; `TopicState` keeps one topic's counts,
bytes and header-stamp gaps; `loss` and `lost_total` sum them up, `recorder_health` is the level of
the recorder's status, and `format_summary` is the ``recording summary`` printed at exit.
"""
from __future__ import annotations

import dataclasses
import importlib
import re
import struct
from dataclasses import dataclass, field
from typing import Any

from tdrive_control.health import ERROR, OK, WARN
from tdrive_control.interfaces import SENSORS_TOPIC, TOPIC_TYPES
from tdrive_control.nodes.stamps import NS_PER_S, time_from_ns
from tdrive_control.parameters import Declaration, ParameterError, declarations, param
from tdrive_sim.bag import StampGaps
from tdrive_sim.bag_writer import STORAGES, RecorderError

DEFAULT_TOPICS = dict(TOPIC_TYPES)
"""What the recorder records by default: every topic of the stack, with its type."""
STAMP_TOPICS = (SENSORS_TOPIC,)
"""Topics whose header stamps are checked for gaps (constant-rate samples)."""


@dataclass(frozen=True)
class RecorderParams:
    """The recorder node's parameters (all read-only: they are read once at start-up)."""

    bag: str = param('', doc='output bag directory (must not exist)')
    topics: tuple = param(tuple(DEFAULT_TOPICS), doc='topics to record: known names, or NAME=pkg/msg/Type')
    storage: str = param('mcap', doc='mcap or sqlite3', choices=STORAGES)
    flush_every: float = param(0.5, 's', 1e-3, 3600.0, 'seconds between checkpoints (bounds what a SIGKILL loses)')
    diagnostics_period: float = param(1.0, 's', 1e-3, 3600.0, 'seconds between /diagnostics reports')

    def check(self) -> None:
        """The fields together: a bag path is given."""
        if not self.bag.strip():
            raise ParameterError('bag: must be a directory path')


@dataclass(frozen=True)
class NamesDeclaration(Declaration):
    """The declaration of a list of names: a ROS string[] (its `kind` is list)."""

    @property
    def kind(self) -> type:
        """A list: ROS declares it as string[]."""
        return list

    def describe_range(self) -> str:
        """The allowed values in words."""
        return 'a list of names'

    def validate(self, value: Any) -> tuple[str, ...]:
        """The names as a tuple of strings, or ParameterError naming the parameter."""
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__') \
                or not all(isinstance(item, str) for item in value):
            raise ParameterError(f'{self.name}: must be {self.describe_range()}, got {value!r}')
        return tuple(value)


def recorder_declarations(default_bag: str) -> dict[str, Declaration]:
    """The declarations of `RecorderParams`, with `default_bag` as the bag's default.

    Parameters
    ----------
    default_bag : str
        The bag directory when none is given (``ros2 bag record`` names it by the start time).

    Returns
    -------
    dict of str to Declaration
        By parameter name; ``topics`` a `NamesDeclaration`.

    """
    decls = declarations(RecorderParams)
    decls['bag'] = dataclasses.replace(decls['bag'], default=default_bag)
    topics = decls['topics']
    decls['topics'] = NamesDeclaration(**{f.name: getattr(topics, f.name) for f in dataclasses.fields(topics)})
    return decls


def build_recorder_params(values: dict[str, Any]) -> RecorderParams:
    """`RecorderParams` from values its declarations validated; ParameterError from its `check`."""
    params = RecorderParams(**values)
    params.check()
    return params


def parse_topics(entries) -> dict[str, str]:
    """The topic -> type map from the `topics` parameter (known names, or NAME=pkg/msg/Type).

    Parameters
    ----------
    entries : iterable of str
        The parameter's strings.

    Returns
    -------
    dict of str to str
        Topic name (as given) -> message type.

    Raises
    ------
    RecorderError
        An empty or unknown name, or no topic at all.

    """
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


def message_class(msgtype: str):
    """The message class of a type from its Python package.

    Parameters
    ----------
    msgtype : str
        'pkg/msg/Type'.

    Returns
    -------
    type
        The rclpy message class.

    Raises
    ------
    RecorderError
        `msgtype` is not of that form, or its package is not installed.

    """
    match = re.fullmatch(r'([A-Za-z_]\w*)/msg/([A-Za-z_]\w*)', msgtype)
    if not match:
        raise RecorderError(f"topics: {msgtype!r} is not a message type (pkg/msg/Type)")
    try:
        return getattr(importlib.import_module(f'{match[1]}.msg'), match[2])
    except (ImportError, AttributeError):
        raise RecorderError(f'topics: message type {msgtype} is not installed') from None


def rosbags_qos(profile):
    """A publisher's QoS as rclpy reports it, as the bag's metadata records it.

    Parameters
    ----------
    profile : rclpy.qos.QoSProfile
        The profile (the enums have the same values in rclpy and rosbags; an unknown one is UNKNOWN).

    Returns
    -------
    rosbags.interfaces.Qos
        The same policies and durations.

    """
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def duration(value) -> QosTime:
        stamp = time_from_ns(int(value.nanoseconds))
        return QosTime(stamp.sec, stamp.nanosec)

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


_STAMP_LE, _STAMP_BE = struct.Struct('<iI'), struct.Struct('>iI')


def header_stamp_ns(cdr: bytes) -> int:
    """The header stamp (first field) of a serialized stamped message.

    Parameters
    ----------
    cdr : bytes
        The message in CDR, either byte order (its encapsulation header says which).

    Returns
    -------
    int
        The stamp (ns).

    """
    unpack = _STAMP_LE.unpack_from if cdr[1] & 1 else _STAMP_BE.unpack_from
    sec, nanosec = unpack(cdr, 4)
    return sec * NS_PER_S + nanosec


@dataclass
class TopicState:
    """One recorded topic: its names, type, bag connection and counts."""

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
        """`sample_gaps` figures of the stamps received, or None where stamps are not tracked."""
        return self.stamp_gaps.summary() if self.track_stamps else None

    def lost(self) -> int | None:
        """Published minus received (never below 0), or None while the publishers have not said."""
        return None if self.published is None else max(self.published - self.received, 0)


def loss(topics) -> dict:
    """The loss accounting of the recorded topics.

    Parameters
    ----------
    topics : iterable of TopicState
        The recorder's topics.

    Returns
    -------
    dict of str to dict
        Per topic (resolved name): ``received``, ``bytes``, and where known ``published``, ``lost``
        and the stamp gaps (``stamp_gaps``, ``stamp_missing``, ``stamp_out_of_order``, ``stamp_period_s``).

    """
    out = {}
    for state in topics:
        entry = {'received': state.received, 'bytes': state.bytes}
        if state.published is not None:
            entry['published'] = state.published
            entry['lost'] = state.lost()
        gaps = state.gaps()
        if gaps is not None:
            entry.update({'stamp_' + k: v for k, v in gaps.items()})
        out[state.resolved] = entry
    return out


def lost_total(loss: dict) -> int:
    """Messages known lost: publisher-reported minus received, plus samples missing from the stamps.

    Parameters
    ----------
    loss : dict
        As `loss` returns it.

    Returns
    -------
    int
        The sum over the topics.

    """
    return sum((entry.get('lost') or 0) + (entry.get('stamp_missing') or 0) for entry in loss.values())


def recorder_health(messages: int, lost: int, incompatible_qos: int, write_error: str | None) -> tuple[int, str]:
    """The level and message of the recorder's status.

    Parameters
    ----------
    messages : int
        Messages recorded.
    lost : int
        Messages known lost (`lost_total`).
    incompatible_qos : int
        Publishers the recorder could not match.
    write_error : str or None
        Why writing stopped, if it did.

    Returns
    -------
    tuple of (int, str)
        ERROR when not recording, WARN when anything is lost or unmatched, OK otherwise; and the message.

    """
    if write_error:
        return ERROR, f'not recording: {write_error}'
    message = f'recording: {messages} messages, {lost} lost'
    if incompatible_qos:
        message += f'; incompatible QoS with {incompatible_qos} publisher(s)'
    return (WARN if lost or incompatible_qos else OK), message


def format_summary(bag: str, storage: str, wall_s: float, loss: dict, error: str | None = None,
                   incompatible_qos: int = 0) -> str:
    """The ``recording summary`` printed at exit.

    Parameters
    ----------
    bag : str
        The bag's path.
    storage : str
        'mcap' or 'sqlite3'.
    wall_s : float
        How long the recorder ran (s).
    loss : dict
        As `loss` returns it.
    error : str, optional
        Why recording stopped, if an error stopped it.
    incompatible_qos : int
        Publishers the recorder could not match.

    Returns
    -------
    str
        The bag, its size, and each topic's counts and gaps, one line each.

    """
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
