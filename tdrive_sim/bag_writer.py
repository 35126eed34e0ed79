"""A rosbag2 bag writer whose bag is complete and readable after every checkpoint (rosbags, no rclpy).

`BagSink` wraps rosbags' `Writer` (MCAP or sqlite3 storage, rosbag2 format version 9). A checkpoint
commits the storage (MCAP: the pending chunk, its indexes, a full summary and the footer, written
with one ``write`` over the previous trailer; sqlite3: the open transaction) and rewrites
metadata.yaml atomically, so a killed process leaves a bag that rosbags reads without repair.
`close()` is rosbags' own `Writer.close`. The checkpoints rely on rosbags' writer internals as of
0.11.9 (pinned); if they are missing, `BagSink.warning` says so and the bag is complete only after
a clean close. docs/design.md, "The recorder", has the reasons and the measured costs.
"""
from __future__ import annotations

import io
from pathlib import Path

STORAGES = ('mcap', 'sqlite3')
ROSBAG2_VERSION = 9


class RecorderError(Exception):
    """A bad parameter or an unusable bag path: one line, exit status 2."""


class _Spool(io.BytesIO):
    """Collects a checkpoint's records in memory; tell() reports the offset they will have in the file."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:  # noqa: D102
        return self.base + super().tell()

    def close(self) -> None:  # McapWriter.close closes its file at the end: keep the spool
        pass


class _Checkpoints:
    """What both storages' checkpointing writers pass straight to the rosbags writer they wrap."""

    real: object

    def add_msgtype(self, connection) -> None:
        self.real.add_msgtype(connection)

    def add_connection(self, connection, offered_qos_profiles: str) -> None:
        self.real.add_connection(connection, offered_qos_profiles)

    def write(self, connection, timestamp: int, data) -> None:
        self.real.write(connection, timestamp, data)


class _McapCheckpoints(_Checkpoints):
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
        """Called last by rosbags' `Writer.close`: the final commit, and the file is closed."""
        self.commit(version, metadata)
        self.real.bio.close()

    def abort(self) -> None:
        self.real.abort()


class _Sqlite3Checkpoints(_Checkpoints):
    """Wraps rosbags' Sqlite3Writer: `commit` commits the open transaction."""

    def __init__(self, real) -> None:
        for name in ('conn', 'close', 'write'):
            if not hasattr(real, name):
                raise AttributeError(f'Sqlite3Writer.{name}')
        self.real = real
        self.path = real.path
        self.commits = 0

    def commit(self, version: int, metadata: str) -> None:  # noqa: ARG002 - the metadata row is written at close
        self.real.conn.commit()
        self.commits += 1

    def close(self, version: int, metadata: str) -> None:
        self.real.close(version, metadata)
        self.commits += 1

    def abort(self) -> None:
        self.real.abort()


def checkpoint_metadata(writer) -> dict:
    """metadata.yaml's content for the bag as it stands: the dict of rosbags' `Writer.close` (0.11.9).

    Built here to be dumped with libyaml: rosbags' own dump (ruamel, pure Python) is slow enough to
    stall the subscriptions at every checkpoint (docs/design.md, "Checkpoints"). The final
    metadata.yaml is rosbags' own.

    Parameters
    ----------
    writer : rosbags.rosbag2.Writer
        An open writer.

    Returns
    -------
    dict
        The metadata, under ``rosbag2_bagfile_information``.

    """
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

    Parameters
    ----------
    path : str or Path
        The bag directory; it must not exist yet (RecorderError otherwise).
    storage : str
        ``mcap`` or ``sqlite3``.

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
        """Create the bag directory and make the first checkpoint (RecorderError if it cannot)."""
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
        """Add a topic to the bag.

        Parameters
        ----------
        topic : str
            The topic's name as the bag records it.
        msgtype : str
            'pkg/msg/Type', in rosbags' Jazzy typestore.
        offered_qos_profiles : iterable of rosbags.interfaces.Qos
            Its publishers' QoS (`recording.rosbags_qos`).

        Returns
        -------
        rosbags.interfaces.Connection
            The connection to `write` its messages to.

        """
        conn = self.writer.add_connection(topic, msgtype, typestore=self.typestore,
                                          offered_qos_profiles=list(offered_qos_profiles))
        self.dirty = True
        return conn

    def type_hash(self, msgtype: str) -> str:
        """The RIHS01 type hash of 'pkg/msg/Type' in rosbags' Jazzy typestore."""
        return self.typestore.hash_rihs01(msgtype)

    def write(self, connection, t_ns: int, data: bytes) -> None:
        """One message of `connection`, serialized (CDR), at log time `t_ns`."""
        self.writer.write(connection, t_ns, data)
        self.messages += 1
        self.dirty = True

    def checkpoint(self, force: bool = False) -> bool:
        """Make the bag directory complete as it stands (storage file and metadata.yaml).

        Parameters
        ----------
        force : bool
            Checkpoint even if nothing was written since the last one.

        Returns
        -------
        bool
            Whether a checkpoint was made (never after `close`, nor without checkpoints).

        """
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
        """Close the bag: rosbags' own `Writer.close` (final trailer or commit, metadata.yaml)."""
        if self.closed:
            return
        self.closed = True
        self.writer.close()
