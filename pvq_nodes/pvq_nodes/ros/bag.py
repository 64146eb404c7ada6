"""rosbag2 bags without rosbag2: a typestore that knows pvq_msgs, a writer wrapper, a reader and ``bag info``.

Everything here goes through the pure-Python ``rosbags`` library; nothing needs the C++ rosbag2.

* Message definitions come from the ``.msg`` files that ``colcon`` installs into
  ``<ament prefix>/share/<pkg>/msg/`` (found through ``AMENT_PREFIX_PATH``); for ``pvq_msgs`` the source tree's
  ``msgs_schemas/pvq_msgs/msg/`` is the fall-back. They are registered into a ``Stores.ROS2_KILTED`` typestore,
  whose ``hash_rihs01`` then equals the type hash rclpy advertises.
* Bags are MCAP rosbag2 bags, metadata version 9, written by :class:`BagWriter`. The definitions are embedded
  in the bag, so readers need neither this typestore nor generated code. Each MCAP message carries the receive
  time as ``log_time`` (the bag's timestamp) and, when the writer is given it, the DDS source timestamp as
  ``publish_time``, as rosbag2 does (:func:`scan_mcap` returns both; rosbags' reader only the first).

What a crash leaves: the MCAP writer keeps the current chunk (up to 1 MiB) in memory and writes the summary,
the footer and ``metadata.yaml`` only in :meth:`BagWriter.close`. A clean end (return, Ctrl-C, SIGTERM) closes
the bag. After SIGKILL the folder holds an ``.mcap`` file without summary/footer and no ``metadata.yaml``:
the data since the last :meth:`BagWriter.flush` is lost, and ``rosbags`` refuses the folder. Such a bag is
*recovered* here: :func:`read_bag_info` (and so ``pvq bag info``) rebuilds the metadata from the MCAP itself by
scanning its records up to the first incomplete one (:func:`recover_bag`), and writes it to ``metadata.yaml``
(marked as recovered in ``custom_data``, with the last complete message and time) when the folder is
writable; :func:`read_messages` then reads every complete message up to that point. While a
:class:`BagWriter` has the file open it holds an advisory lock (``flock``) on it, which a crash releases: a bag
whose writer is still alive is read as far as it is flushed, and no ``metadata.yaml`` is written for it.
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Iterable, Iterator, Sequence

import yaml
from rosbags.interfaces import (Nodetype, Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

PVQ_MSGS_PACKAGE = "pvq_msgs"
SOURCE_MSGS_DIR = Path(__file__).resolve().parents[3] / "msgs_schemas" / PVQ_MSGS_PACKAGE / "msg"
METADATA_FILE = "metadata.yaml"
NS_PER_S = 1_000_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: ``custom_data`` keys of a ``metadata.yaml`` rebuilt by :func:`recover_bag`.
RECOVERED_KEY = "pvq_recovered"
RECOVERED_NOTE_KEY = "pvq_recovered_note"
RECOVERED_MESSAGES_KEY = "pvq_recovered_message_count"
RECOVERED_UNTIL_KEY = "pvq_recovered_until_ns"


class BagError(Exception):
    """Base class of the bag helpers' errors; the message names the bag or the type concerned."""


class UnknownMessageTypeError(BagError):
    """No definition could be found for a message type (not in the typestore, no installed .msg file)."""


class BagExistsError(BagError):
    """The output folder of a new bag exists already; bags are never overwritten."""


class BagNotFoundError(BagError):
    """The bag folder (or file) does not exist."""


class BagNotClosedError(BagError):
    """The bag folder has no ``metadata.yaml`` and its MCAP file holds nothing that can be recovered."""


class BagFormatError(BagError):
    """``metadata.yaml`` is not a rosbag2 metadata file."""


# ---- message definitions -------------------------------------------------------------------------------

def _ament_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    try:  # ament_index_python looks at the same variable; kept as a second opinion when it is installed
        from ament_index_python.packages import get_packages_with_prefixes
        prefixes += [Path(p) for p in get_packages_with_prefixes().values()]
    except Exception:  # noqa: BLE001 - not installed or broken index: the variable is enough
        pass
    unique: list[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


def split_type_name(msgtype: str) -> tuple[str, str, str]:
    """``'pkg/msg/Type'`` -> ``('pkg', 'msg', 'Type')``; raises :class:`UnknownMessageTypeError` otherwise."""
    parts = msgtype.split("/")
    if len(parts) == 2:  # 'pkg/Type' as ros2 accepts it
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise UnknownMessageTypeError(f"invalid message type {msgtype!r}: expected 'package/msg/Type'")
    return parts[0], parts[1], parts[2]


def find_msg_file(msgtype: str) -> Path | None:
    """The installed ``.msg`` file of ``msgtype`` (``<prefix>/share/<pkg>/msg/<Type>.msg``), else None.

    For ``pvq_msgs`` the source tree's ``msgs_schemas/pvq_msgs/msg`` is tried when no installed copy exists.
    """
    package, kind, name = split_type_name(msgtype)
    for prefix in _ament_prefixes():
        candidate = prefix / "share" / package / kind / f"{name}.{kind}"
        if candidate.is_file():
            return candidate
    if package == PVQ_MSGS_PACKAGE and kind == "msg":
        candidate = SOURCE_MSGS_DIR / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def pvq_msg_dir() -> Path:
    """The folder the pvq_msgs ``.msg`` files are read from (installed share dir, else the source tree)."""
    found = find_msg_file(f"{PVQ_MSGS_PACKAGE}/msg/FeederState")
    if found is None:
        raise UnknownMessageTypeError(
            f"no pvq_msgs .msg files: neither <AMENT_PREFIX_PATH>/share/pvq_msgs/msg nor {SOURCE_MSGS_DIR}")
    return found.parent


def _referenced_types(fields: Sequence[tuple[str, tuple]]) -> Iterator[str]:
    for _, (nodetype, args) in fields:
        if nodetype == Nodetype.NAME:
            yield args
        elif nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            sub_nodetype, sub_args = args[0]
            if sub_nodetype == Nodetype.NAME:
                yield sub_args


def ensure_msgtype(typestore: Typestore, msgtype: str, _visiting: frozenset[str] = frozenset()) -> None:
    """Register ``msgtype`` (and the types it uses) into ``typestore`` from installed ``.msg`` files.

    A type the store already knows is left alone. Raises :class:`UnknownMessageTypeError` naming the type
    (and the file, when it failed to parse) if no usable definition exists.
    """
    if msgtype in typestore.fielddefs:
        return
    if msgtype in _visiting:
        raise UnknownMessageTypeError(f"message type {msgtype} refers to itself")
    path = find_msg_file(msgtype)
    if path is None:
        raise UnknownMessageTypeError(
            f"unknown message type {msgtype}: not in the ROS 2 Kilted typestore and no "
            f"share/{split_type_name(msgtype)[0]}/msg/{split_type_name(msgtype)[2]}.msg on AMENT_PREFIX_PATH")
    try:
        types = get_types_from_msg(path.read_text(encoding="utf-8"), msgtype)
    except (TypesysError, OSError, UnicodeDecodeError) as exc:
        raise UnknownMessageTypeError(f"{path}: cannot parse the definition of {msgtype}: {exc}") from exc
    for _, (_, fields) in types.items():
        for dependency in _referenced_types(fields):
            ensure_msgtype(typestore, dependency, _visiting | {msgtype})
    typestore.register(types)


def make_typestore(extra_types: Iterable[str] = ()) -> Typestore:
    """A ROS 2 Kilted typestore with every pvq_msgs message (and ``extra_types``) registered from .msg text."""
    typestore = get_typestore(Stores.ROS2_KILTED)
    for path in sorted(pvq_msg_dir().glob("*.msg")):
        ensure_msgtype(typestore, f"{PVQ_MSGS_PACKAGE}/msg/{path.stem}")
    for msgtype in extra_types:
        ensure_msgtype(typestore, msgtype)
    return typestore


# ---- QoS conversion -----------------------------------------------------------------------------------

def _qos_time(duration_ns: int) -> QosTime:
    sec, nsec = divmod(int(duration_ns), NS_PER_S)
    return QosTime(sec, nsec)


def qos_to_bag(profile: object) -> Qos:
    """An rclpy ``QoSProfile`` (e.g. a publisher's, from ``get_publishers_info_by_topic``) as a rosbags ``Qos``.

    Infinite durations (2^63-1 ns) become ``sec: 9223372036, nsec: 854775807`` as rosbag2 writes them.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline.nanoseconds),
        lifespan=_qos_time(profile.lifespan.nanoseconds),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


# ---- writing --------------------------------------------------------------------------------------------

class BagWriter:
    """An MCAP rosbag2 bag (metadata version 9) being written; one connection per topic.

    Use as a context manager or call :meth:`open` and, in a ``finally``, :meth:`close` (idempotent). While
    open, the MCAP file is ``flock``-ed (exclusive, advisory), so readers can tell a live bag from a crashed one.
    """

    def __init__(self, path: str | Path, typestore: Typestore) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f"output bag {self.path} exists already; refusing to overwrite it")
        self._typestore = typestore
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._open = False
        self._closed = False
        self._lock_fd: int | None = None
        self._sets_publish_time = False

    def open(self) -> BagWriter:
        try:
            self._writer.open()
        except WriterError as exc:
            raise BagExistsError(f"cannot create bag {self.path}: {exc}") from exc
        self._open = True
        self._sets_publish_time = self._can_set_publish_time()
        mcap_path = getattr(self._writer.storage, "path", None)
        if mcap_path is not None:
            try:
                self._lock_fd = os.open(mcap_path, os.O_RDONLY)
                fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # no lock (odd file system): readers then take the bag for a crashed one
                self._release_lock()
        return self

    def _release_lock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            os.close(fd)  # closing the descriptor drops the flock

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._open and not self._closed

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> message type of every connection added so far."""
        return {topic: conn.msgtype for topic, conn in self._connections.items()}

    @property
    def message_counts(self) -> dict[str, int]:
        """Topic -> number of messages written so far."""
        return dict(self._counts)

    def message_count(self, topic: str) -> int:
        return self._counts.get(topic, 0)

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[object] = ()) -> None:
        """Add a connection for ``topic``; ``offered_qos`` are the publishers' rclpy QoS profiles.

        Raises :class:`UnknownMessageTypeError` when the type has no definition (the bag is unchanged).
        """
        if not self.is_open:
            raise BagError(f"bag {self.path} is not open")
        if topic in self._connections:
            raise BagError(f"bag {self.path}: topic {topic} was added already")
        ensure_msgtype(self._typestore, msgtype)
        try:
            connection = self._writer.add_connection(
                topic, msgtype, typestore=self._typestore, serialization_format="cdr",
                offered_qos_profiles=[qos_to_bag(q) for q in offered_qos])
        except (TypesysError, KeyError) as exc:
            raise UnknownMessageTypeError(f"cannot describe {msgtype} for topic {topic}: {exc}") from exc
        self._connections[topic] = connection
        self._counts[topic] = 0

    def type_hash(self, msgtype: str) -> str:
        """The RIHS01 hash of ``msgtype`` as this bag's typestore computes it."""
        ensure_msgtype(self._typestore, msgtype)
        return self._typestore.hash_rihs01(msgtype)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialised message (with its 4-byte encapsulation header) at ``timestamp_ns``.

        ``timestamp_ns`` (the receive time) is the MCAP ``log_time``; ``publish_time_ns`` (the DDS source
        timestamp; default: ``timestamp_ns``) its ``publish_time``.
        """
        if not self.is_open:
            raise BagError(f"bag {self.path} is not open")
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"bag {self.path}: topic {topic} was not added")
        if publish_time_ns is not None and int(publish_time_ns) != int(timestamp_ns) and self._sets_publish_time:
            self._write_mcap_message(connection, int(timestamp_ns), int(publish_time_ns), data)
        else:
            self._writer.write(connection, int(timestamp_ns), data)
        self._counts[topic] += 1

    def _can_set_publish_time(self) -> bool:
        """rosbags' MCAP writer writes ``publish_time = log_time``; its internals needed to do otherwise exist."""
        from rosbags.rosbag2.enums import CompressionMode
        from rosbags.rosbag2.storage_mcap import McapWriter

        storage = self._writer.storage
        return (isinstance(storage, McapWriter) and self._writer.compression_mode == CompressionMode.NONE
                and all(hasattr(storage, name) for name in ("chunk", "channel_stats", "close_chunk"))
                and all(hasattr(self._writer, name) for name in ("counts", "min_timestamp", "max_timestamp")))

    def _write_mcap_message(self, connection: Connection, log_time_ns: int, publish_time_ns: int,
                            data: bytes | memoryview) -> None:
        """What ``McapWriter.write`` and ``Writer.write`` do (rosbags 0.11), with a publish time of its own."""
        storage, writer = self._writer.storage, self._writer
        storage.message_start_time = min(log_time_ns, storage.message_start_time)
        storage.message_end_time = max(log_time_ns, storage.message_end_time)
        storage.channel_stats[connection.id] += 1
        chunk = storage.chunk
        chunk.message_start_time = min(log_time_ns, chunk.message_start_time)
        chunk.message_end_time = max(log_time_ns, chunk.message_end_time)
        chunk.msgs[connection.id].append((log_time_ns, chunk.bio.tell()))
        payload = bytes(data)
        chunk.bio.write(struct.pack("<BQHIQQ", 0x05, 22 + len(payload), connection.id, 0, log_time_ns,
                                    publish_time_ns))
        chunk.bio.write(payload)
        if chunk.bio.tell() > 2**20:
            storage.close_chunk()
        writer.counts[connection.id] += 1
        writer.min_timestamp = min(log_time_ns, writer.min_timestamp)
        writer.max_timestamp = max(log_time_ns, writer.max_timestamp)

    def flush(self) -> None:
        """Push the pending MCAP chunk and Python's file buffer to the OS (best effort).

        Limits what a SIGKILL loses to the data since the last flush; the file still lacks its summary and
        ``metadata.yaml`` (see the module docstring). Uses rosbags' MCAP storage internals when present.
        """
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if storage is None or chunk is None:
            return
        if hasattr(storage, "close_chunk") and chunk.bio.tell():
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None:
            bio.flush()

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml``; safe to call twice or on a bag never opened."""
        if self._closed or not self._open:
            self._closed = True
            return
        self._closed = True
        try:
            self._writer.close()
        finally:
            self._release_lock()


# ---- reading --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag as ``metadata.yaml`` lists it."""

    name: str
    msgtype: str
    message_count: int
    serialization_format: str
    offered_qos_profiles: list[dict] = field(default_factory=list)
    type_description_hash: str = ""


@dataclass(frozen=True)
class BagInfo:
    """What ``ros2 bag info`` shows, read from ``metadata.yaml`` and the folder.

    ``recovery`` is '' for a bag its writer closed; otherwise one sentence saying that the metadata was rebuilt
    from the MCAP file (:func:`recover_bag`) and up to which message and time.
    """

    path: Path
    files: list[str]
    size_bytes: int
    storage_id: str
    ros_distro: str
    duration_ns: int
    start_ns: int
    message_count: int
    topics: list[TopicSummary]
    recovery: str = ""

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.duration_ns

    @property
    def recovered(self) -> bool:
        return bool(self.recovery)

    def topic(self, name: str) -> TopicSummary:
        for summary in self.topics:
            if summary.name == name:
                return summary
        raise KeyError(name)


def bag_folder(path: str | Path) -> Path:
    """The bag folder for ``path`` (the folder itself, or the folder of a ``metadata.yaml``/``.mcap`` in it)."""
    path = Path(path)
    if not path.exists():
        raise BagNotFoundError(f"bag {path} does not exist")
    if path.is_file():
        path = path.parent
    return path


def read_bag_info(path: str | Path) -> BagInfo:
    """The bag's summary: its ``metadata.yaml`` (rosbag2 versions 1-9), else rebuilt by :func:`recover_bag`.

    :raises BagNotFoundError: no such path.
    :raises BagFormatError: unreadable ``metadata.yaml``, or neither it nor an ``.mcap`` file in the folder.
    :raises BagNotClosedError: no ``metadata.yaml`` and an MCAP file without a single complete record.
    """
    folder = bag_folder(path)
    metafile = folder / METADATA_FILE
    if not metafile.is_file():
        return recover_bag(folder).info
    try:
        document = yaml.safe_load(metafile.read_text(encoding="utf-8"))
        meta = document["rosbag2_bagfile_information"]
        topics = [
            TopicSummary(
                name=str(entry["topic_metadata"]["name"]),
                msgtype=str(entry["topic_metadata"]["type"]),
                message_count=int(entry["message_count"]),
                serialization_format=str(entry["topic_metadata"].get("serialization_format", "")),
                offered_qos_profiles=_parse_offered_qos(entry["topic_metadata"].get("offered_qos_profiles")),
                type_description_hash=str(entry["topic_metadata"].get("type_description_hash", "")),
            )
            for entry in (meta.get("topics_with_message_count") or [])
        ]
        files = [str(p) for p in (meta.get("relative_file_paths") or [])]
        custom = meta.get("custom_data") or {}
        info = BagInfo(
            path=folder,
            files=files,
            size_bytes=_folder_size(folder),
            storage_id=str(meta.get("storage_identifier", "")),
            ros_distro=str(meta.get("ros_distro") or "unknown"),
            duration_ns=int(meta["duration"]["nanoseconds"]),
            start_ns=int(meta["starting_time"]["nanoseconds_since_epoch"]),
            message_count=int(meta["message_count"]),
            topics=topics,
            recovery=str(custom.get(RECOVERED_NOTE_KEY, "")) if isinstance(custom, dict) else "",
        )
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagFormatError(f"{metafile}: not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from exc
    return info


def _folder_size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.iterdir() if p.is_file())


def _parse_offered_qos(value: object) -> list[dict]:
    if not value:
        return []
    if isinstance(value, str):  # metadata version <= 8 stores a YAML string
        value = yaml.safe_load(value) or []
    return list(value)


def _format_size(size_bytes: int) -> str:
    size = float(size_bytes)
    units = ("B", "KiB", "MiB", "GiB", "TiB")
    index = 0
    while size >= 1024 and index < len(units) - 1:
        size /= 1024
        index += 1
    return f"{size:.0f} {units[index]}" if index == 0 else f"{size:.1f} {units[index]}"


def _format_seconds(ns: int) -> str:
    ms = ns // 1_000_000
    return f"{ms // 1000}.{ms % 1000:03d}"


def _format_time_point(ns: int) -> str:
    seconds = (ns // 1_000_000) // 1000
    local = time.localtime(seconds)
    return (f"{time.strftime('%b %e %Y', local)} {time.strftime('%H:%M:%S', local)}."
            f"{(ns // 1_000_000) % 1000:03d} ({_format_seconds(ns)})")


def format_bag_info(info: BagInfo) -> str:
    """The text ``ros2 bag info`` prints (labels padded to 19 columns; milliseconds zero-padded).

    A recovered bag gets one more line, ``Recovered:``, after the topics (not in ros2's output).
    """
    pad = " " * 19
    lines = [""]
    files = info.files or [""]
    lines.append(f"Files:             {files[0]}")
    lines += [f"{pad}{name}" for name in files[1:]]
    lines.append(f"Bag size:          {_format_size(info.size_bytes)}")
    lines.append(f"Storage id:        {info.storage_id}")
    lines.append(f"ROS Distro:        {info.ros_distro}")
    lines.append(f"Duration:          {_format_seconds(info.duration_ns)}s")
    lines.append(f"Start:             {_format_time_point(info.start_ns)}")
    lines.append(f"End:               {_format_time_point(info.end_ns)}")
    lines.append(f"Messages:          {info.message_count}")
    topic_lines = [
        f"Topic: {t.name} | Type: {t.msgtype} | Count: {t.message_count} | "
        f"Serialization Format: {t.serialization_format}"
        for t in info.topics
    ] or [""]
    lines.append(f"Topic information: {topic_lines[0]}")
    lines += [f"{pad}{line}" for line in topic_lines[1:]]
    if info.recovery:
        lines.append(f"Recovered:         {info.recovery}")
    return "\n".join(lines) + "\n"


# ---- MCAP records (what a crashed writer leaves) ---------------------------------------------------------

@dataclass(frozen=True)
class McapChannel:
    """One MCAP channel with its schema: a topic of the bag."""

    id: int
    topic: str
    msgtype: str
    message_encoding: str
    schema_encoding: str  # 'ros2msg' | 'ros2idl' | '' (no definition embedded)
    schema_data: str
    offered_qos_profiles: list[dict] = field(default_factory=list)


@dataclass(frozen=True)
class McapMessage:
    """One message record: ``log_time_ns`` is the bag's timestamp (receive time), ``publish_time_ns`` the
    publisher's (DDS source timestamp when the writer stored it, else equal to ``log_time_ns``)."""

    channel_id: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class McapScan:
    """The records of one MCAP file read from its start up to its footer or its first incomplete record.

    :ivar closed: the data section ended with a DataEnd record (the writer closed the file).
    :ivar valid_bytes: offset after the last complete record read (the truncation point when not closed).
    :ivar stop_reason: why reading stopped before a DataEnd record ('' when closed).
    :ivar counts: messages per channel id; ``messages``: those kept (see :func:`scan_mcap`).
    """

    path: Path
    file_bytes: int
    library: str = ""
    closed: bool = False
    valid_bytes: int = 0
    stop_reason: str = ""
    channels: dict[int, McapChannel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    last_channel_id: int | None = None
    messages: list[McapMessage] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


class _Truncated(Exception):
    """A record runs past the end of the data (or is not a record at all): reading stops before it."""


_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END = (
    0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F)


class _Cursor:
    """Little-endian MCAP field reader over one record's bytes."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, size: int) -> bytes:
        if size < 0 or self.pos + size > len(self.data):
            raise _Truncated(f"field of {size} bytes past the end of its record")
        chunk = self.data[self.pos:self.pos + size]
        self.pos += size
        return chunk

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8", errors="replace")

    def rest(self) -> bytes:
        return self.take(len(self.data) - self.pos)


def _channel_metadata(raw: bytes) -> dict[str, str]:
    cursor, result = _Cursor(raw), {}
    while cursor.pos < len(raw):
        key = cursor.string()
        result[key] = cursor.string()
    return result


class _ScanState:
    """Schemas and channels seen so far, and what to do with each message."""

    def __init__(self, scan: McapScan, keep: set[str] | None, collect: bool) -> None:
        self.scan = scan
        self.keep = keep
        self.collect = collect
        self.schemas: dict[int, tuple[str, str, str]] = {}

    def record(self, op: int, body: bytes) -> None:
        cursor = _Cursor(body)
        if op == _OP_SCHEMA:
            schema_id = cursor.u16()
            name, encoding = cursor.string(), cursor.string()
            self.schemas[schema_id] = (name, encoding, cursor.take(cursor.u32()).decode("utf-8", errors="replace"))
        elif op == _OP_CHANNEL:
            channel_id, schema_id = cursor.u16(), cursor.u16()
            topic, encoding = cursor.string(), cursor.string()
            metadata = _channel_metadata(cursor.take(cursor.u32()))
            name, schema_encoding, schema_data = self.schemas.get(schema_id, ("", "", ""))
            self.scan.channels[channel_id] = McapChannel(
                channel_id, topic, name, encoding, schema_encoding, schema_data,
                _parse_offered_qos(metadata.get("offered_qos_profiles")))
            self.scan.counts.setdefault(channel_id, 0)
        elif op == _OP_MESSAGE:
            channel_id, _sequence, log_time, publish_time = _MESSAGE_HEAD.unpack(cursor.take(_MESSAGE_HEAD.size))
            channel = self.scan.channels.get(channel_id)
            if channel is None:
                raise _Truncated(f"message on channel {channel_id}, which no channel record defines")
            scan = self.scan
            scan.counts[channel_id] += 1
            scan.start_ns = log_time if scan.start_ns is None else min(scan.start_ns, log_time)
            scan.end_ns = log_time if scan.end_ns is None else max(scan.end_ns, log_time)
            scan.last_channel_id = channel_id
            if self.collect and (self.keep is None or channel.topic in self.keep):
                scan.messages.append(McapMessage(channel_id, log_time, publish_time, cursor.rest()))
        elif op == _OP_CHUNK:
            self.chunk(cursor)

    def chunk(self, cursor: _Cursor) -> None:
        from rosbags.rosbag2.storage_mcap import decompress

        _start, _end, size, crc = _CHUNK_HEAD.unpack(cursor.take(_CHUNK_HEAD.size))
        compression = cursor.string()
        compressed = cursor.take(cursor.u64())
        try:
            records = decompress(compressed, compression, size, crc)
        except Exception as exc:  # noqa: BLE001 - unknown compression, bad size or checksum: unusable chunk
            raise _Truncated(f"unreadable chunk ({exc})") from exc
        # a chunk is applied whole or not at all: parse it into a copy first
        inner: list[tuple[int, bytes]] = []
        pos = 0
        while pos < len(records):
            if pos + 9 > len(records):
                raise _Truncated("chunk ends inside a record header")
            op = records[pos]
            length = _U64.unpack_from(records, pos + 1)[0]
            if pos + 9 + length > len(records):
                raise _Truncated("chunk ends inside a record")
            inner.append((op, records[pos + 9:pos + 9 + length]))
            pos += 9 + length
        for op, body in inner:
            self.record(op, body)


def _read_record(bio: BinaryIO) -> tuple[int, bytes] | None:
    """``(op, body)`` of the next record; None at the end of the file; :class:`_Truncated` if incomplete."""
    head = bio.read(9)
    if not head:
        return None
    if len(head) < 9:
        raise _Truncated("the file ends inside a record header")
    op, length = head[0], _U64.unpack(head[1:])[0]
    if op == 0:
        raise _Truncated("op code 0 (zero-filled or overwritten data)")
    body = bio.read(length) if length < 2**40 else b""
    if len(body) != length:
        raise _Truncated(f"the file ends inside a record of {length} bytes")
    return op, body


def scan_mcap(path: str | Path, *, topics: Iterable[str] | None = None, collect: bool = False) -> McapScan:
    """Read an MCAP file record by record from its start, up to its DataEnd record or its first incomplete one.

    Works on closed files and on what a crashed writer leaves: every complete record before the truncation
    point counts (a chunk counts only when complete). With ``collect``, the messages (of ``topics``, when
    given) are kept in ``McapScan.messages`` in file order, with both their log and publish times.

    :raises BagFormatError: not an MCAP file (bad magic) or not even a complete header record.
    """
    path = Path(path)
    keep = set(topics) if topics is not None else None
    with path.open("rb") as bio:
        file_bytes = os.fstat(bio.fileno()).st_size
        scan = McapScan(path=path, file_bytes=file_bytes)
        magic = bio.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            raise BagFormatError(f"{path}: not an MCAP file (magic {magic!r})")
        try:
            first = _read_record(bio)
        except _Truncated:
            first = None
        if first is None or first[0] != _OP_HEADER:
            raise BagNotClosedError(f"{path.name} has no complete MCAP header record ({file_bytes} bytes): "
                                    f"nothing to recover (its writer was killed right after creating it)")
        header = _Cursor(first[1])
        try:
            header.string()
            scan.library = header.string()
        except _Truncated:
            pass
        scan.valid_bytes = bio.tell()
        state = _ScanState(scan, keep, collect)
        while True:
            offset = bio.tell()
            try:
                record = _read_record(bio)
                if record is None:
                    scan.stop_reason = f"the file ends at byte {offset} without a DataEnd record"
                    break
                op, body = record
                if op in (_OP_DATA_END, _OP_FOOTER):
                    scan.closed = True
                    scan.valid_bytes = bio.tell()
                    break
                state.record(op, body)
            except _Truncated as exc:
                scan.stop_reason = f"incomplete record at byte {offset}: {exc}"
                break
            except (struct.error, UnicodeDecodeError) as exc:
                scan.stop_reason = f"malformed record at byte {offset}: {exc}"
                break
            scan.valid_bytes = bio.tell()
    return scan


def mcap_is_closed(path: str | Path) -> bool:
    """True when the file ends with an MCAP footer (its writer closed it)."""
    path = Path(path)
    try:
        with path.open("rb") as bio:
            size = os.fstat(bio.fileno()).st_size
            if size < 2 * len(MCAP_MAGIC) + 29:
                return False
            bio.seek(size - 37)
            tail = bio.read(37)
    except OSError:
        return False
    return tail[0] == _OP_FOOTER and tail[-8:] == MCAP_MAGIC


def being_written(path: str | Path) -> bool:
    """True while a live :class:`BagWriter` holds the lock on this MCAP file (a crashed one holds none)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


# ---- recovery -------------------------------------------------------------------------------------------

def _types_of_channel(channel: McapChannel) -> dict:
    if channel.schema_encoding == "ros2msg" and channel.schema_data:
        return get_types_from_msg(channel.schema_data, channel.msgtype)
    if channel.schema_encoding in ("ros2idl", "omgidl") and channel.schema_data:
        separator = "=" * 80 + "\n"
        types: dict = {}
        if channel.schema_data.startswith(f"{separator}IDL: "):
            for part in channel.schema_data.split(separator)[1:]:
                types.update(get_types_from_idl(part.split("\n", 1)[1]))
        else:
            types.update(get_types_from_idl(channel.schema_data))
        return types
    return {}


def embedded_typestore(channels: Iterable[McapChannel]) -> Typestore:
    """A typestore of the definitions embedded in the channels' schemas (as rosbags' AnyReader builds it);
    a channel without an embedded definition falls back to :func:`make_typestore`'s.

    :raises BagFormatError: an embedded definition does not parse.
    """
    types: dict = {}
    missing: list[str] = []
    for channel in channels:
        try:
            found = _types_of_channel(channel)
        except (TypesysError, ValueError, IndexError) as exc:
            raise BagFormatError(f"the definition of {channel.msgtype} embedded for {channel.topic} does not "
                                 f"parse: {exc}") from exc
        if found:
            types.update(found)
        elif channel.msgtype:
            missing.append(channel.msgtype)
    if missing:
        fallback = make_typestore(missing)
        for msgtype in list(fallback.fielddefs):
            types.setdefault(msgtype, fallback.fielddefs[msgtype])
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(types)
    return typestore


@dataclass(frozen=True)
class RecoveredBag:
    """What :func:`recover_bag` found: the rebuilt info, the scans, whether ``metadata.yaml`` was written."""

    info: BagInfo
    scans: list[McapScan]
    metadata_written: bool
    live: bool  # a writer still holds the file: read as far as flushed, nothing written
    note: str


def _recovery_note(folder: Path, scans: list[McapScan], live: bool) -> str:
    count = sum(s.message_count for s in scans)
    ends = [(s.end_ns, s) for s in scans if s.end_ns is not None]
    if ends:
        end_ns, last_scan = max(ends, key=lambda item: item[0])
        channel = last_scan.channels.get(last_scan.last_channel_id)
        last = (f"up to {_format_time_point(end_ns)} ({end_ns} ns)"
                + (f", last complete message on {channel.topic}" if channel is not None else ""))
    else:
        last = "no complete message"
    lost = "; ".join(f"{s.path.name}: {s.valid_bytes} of {s.file_bytes} bytes readable" for s in scans)
    if live:
        return (f"still being written (its writer holds the file): read as far as flushed, {count} messages "
                f"{last}; {lost}")
    if all(s.closed for s in scans):
        return f"{METADATA_FILE} was missing: rebuilt by pvq from the complete MCAP data, {count} messages, {last}"
    return (f"metadata rebuilt by pvq from the MCAP data (the writer did not close the bag, e.g. it was "
            f"killed): {count} complete messages, {last}; {lost}")


def _recovered_metadata(folder: Path, info: BagInfo, scans: list[McapScan], typestore: Typestore) -> dict:
    by_topic: dict[str, dict] = {}
    for scan in scans:
        for channel_id, channel in scan.channels.items():
            entry = by_topic.get(channel.topic)
            if entry is None:
                try:
                    type_hash = typestore.hash_rihs01(channel.msgtype)
                except Exception:  # noqa: BLE001 - a hash is informative only
                    type_hash = ""
                entry = by_topic[channel.topic] = {
                    "topic_metadata": {
                        "name": channel.topic, "type": channel.msgtype,
                        "serialization_format": channel.message_encoding,
                        "offered_qos_profiles": channel.offered_qos_profiles,
                        "type_description_hash": type_hash,
                    },
                    "message_count": 0,
                }
            entry["message_count"] += scan.counts.get(channel_id, 0)
    files = [{"path": scan.path.name,
              "starting_time": {"nanoseconds_since_epoch": scan.start_ns or 0},
              "duration": {"nanoseconds": (scan.end_ns - scan.start_ns) if scan.start_ns is not None else 0},
              "message_count": scan.message_count} for scan in scans]
    return {"rosbag2_bagfile_information": {
        "version": 9,
        "storage_identifier": "mcap",
        "relative_file_paths": [scan.path.name for scan in scans],
        "duration": {"nanoseconds": info.duration_ns},
        "starting_time": {"nanoseconds_since_epoch": info.start_ns},
        "message_count": info.message_count,
        "topics_with_message_count": list(by_topic.values()),
        "compression_format": "",
        "compression_mode": "",
        "files": files,
        "custom_data": {
            RECOVERED_KEY: "true",
            RECOVERED_NOTE_KEY: info.recovery,
            RECOVERED_MESSAGES_KEY: str(info.message_count),
            RECOVERED_UNTIL_KEY: str(info.end_ns if info.message_count else 0),
        },
        "ros_distro": info.ros_distro,
    }}


def recover_bag(path: str | Path, *, write_metadata: bool = True) -> RecoveredBag:
    """Rebuild the metadata of a bag folder that has MCAP data but no ``metadata.yaml``.

    Every ``.mcap`` file of the folder is scanned (:func:`scan_mcap`) up to its first incomplete record: the
    topics (channels with their types, offered QoS and the type hash of the embedded definition), message
    counts and start/end come from the complete records. With ``write_metadata`` and no live writer, the result
    is written to ``metadata.yaml`` (``custom_data.pvq_recovered: 'true'`` and the note), if the folder is
    writable; otherwise the bag is only recovered in memory, every time it is read.

    :raises BagFormatError: no ``.mcap`` file in the folder, or one that is not MCAP.
    :raises BagNotClosedError: an MCAP file without even a complete header record.
    """
    folder = bag_folder(path)
    mcaps = sorted(p for p in folder.glob("*.mcap") if p.is_file())
    if not mcaps:
        raise BagFormatError(f"bag {folder}: no {METADATA_FILE} and no .mcap file: not a rosbag2 bag")
    try:
        scans = [scan_mcap(p) for p in mcaps]
    except BagNotClosedError as exc:
        raise BagNotClosedError(f"bag {folder}: no {METADATA_FILE}, and {exc}") from None
    live = any(being_written(p) for p in mcaps)
    typestore = embedded_typestore(c for s in scans for c in s.channels.values())
    starts = [s.start_ns for s in scans if s.start_ns is not None]
    ends = [s.end_ns for s in scans if s.end_ns is not None]
    start_ns = min(starts) if starts else 0
    note = _recovery_note(folder, scans, live)
    library = next((s.library for s in scans if s.library), "")
    info = BagInfo(
        path=folder, files=[p.name for p in mcaps], size_bytes=_folder_size(folder), storage_id="mcap",
        ros_distro="rosbags" if library.startswith("rosbags") else "unknown",
        duration_ns=(max(ends) - start_ns) if ends else 0, start_ns=start_ns,
        message_count=sum(s.message_count for s in scans), topics=[], recovery=note)
    metadata = _recovered_metadata(folder, info, scans, typestore)
    topics = [TopicSummary(name=e["topic_metadata"]["name"], msgtype=e["topic_metadata"]["type"],
                           message_count=e["message_count"],
                           serialization_format=e["topic_metadata"]["serialization_format"],
                           offered_qos_profiles=e["topic_metadata"]["offered_qos_profiles"],
                           type_description_hash=e["topic_metadata"]["type_description_hash"])
              for e in metadata["rosbag2_bagfile_information"]["topics_with_message_count"]]
    info = dataclasses.replace(info, topics=topics)
    written = False
    if write_metadata and not live:
        written = _write_metadata(folder, metadata, note)
        if written:
            info = dataclasses.replace(info, size_bytes=_folder_size(folder))
    return RecoveredBag(info=info, scans=scans, metadata_written=written, live=live, note=note)


def _write_metadata(folder: Path, metadata: dict, note: str) -> bool:
    """Write ``metadata.yaml`` atomically (temporary file + rename); False when the folder is not writable."""
    text = ("# Recovered by pvq (pvq_nodes.ros.bag.recover_bag): the writer of this bag did not close it.\n"
            f"# {note}\n" + yaml.safe_dump(metadata, sort_keys=False, default_flow_style=False))
    target = folder / METADATA_FILE
    temporary = folder / f".{METADATA_FILE}.{os.getpid()}.tmp"
    try:
        temporary.write_text(text, encoding="utf-8")
        os.replace(temporary, target)
    except OSError:
        try:
            temporary.unlink()
        except OSError:
            pass
        return False
    return True


# ---- messages -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: the raw CDR bytes, with the bag's typestore able to decode them.

    ``publish_time_ns`` is the MCAP publish time (the DDS source timestamp when the recorder stored it) when
    the bag was read record by record (a recovered bag), None through rosbags' reader (see :func:`scan_mcap`).
    """

    topic: str
    msgtype: str
    timestamp_ns: int
    rawdata: bytes
    publish_time_ns: int | None = None


class EmbeddedReader:
    """The part of ``rosbags.highlevel.AnyReader`` that :func:`read_messages` callers use, for recovered bags:
    ``deserialize(rawdata, msgtype)`` and ``typestore``, with the definitions embedded in the bag."""

    def __init__(self, typestore: Typestore) -> None:
        self.typestore = typestore

    def deserialize(self, rawdata: bytes, msgtype: str) -> object:
        try:
            return self.typestore.deserialize_cdr(rawdata, msgtype)
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for bad data
            raise BagFormatError(f"cannot decode a {msgtype} message: {type(exc).__name__}: {exc}") from exc


def read_messages(path: str | Path, topics: Sequence[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
    """Yield ``(message, reader)`` for every message of the bag (of ``topics`` when given), in time order.

    ``reader.deserialize(raw, msgtype)`` decodes with the definitions embedded in the bag (``reader`` is the
    open ``rosbags.highlevel.AnyReader``, or an :class:`EmbeddedReader` for a bag whose MCAP file was not
    closed: then every complete message up to the truncation point is read, see :func:`recover_bag`).
    Raises :class:`BagError` subclasses naming the bag.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    folder = bag_folder(path)
    info = read_bag_info(folder)  # clear errors for a missing / unreadable bag before rosbags' own
    known = {t.name for t in info.topics}
    if topics is not None:
        missing = [t for t in topics if t not in known]
        if missing:
            raise BagError(f"bag {folder} has no topic {', '.join(missing)} "
                           f"(topics: {', '.join(sorted(known)) or 'none'})")
    mcaps = [folder / name for name in info.files] if info.files else sorted(folder.glob("*.mcap"))
    unclosed = any(not mcap_is_closed(p) for p in mcaps if p.suffix == ".mcap")
    if info.storage_id == "mcap" and (unclosed or not (folder / METADATA_FILE).is_file()):
        yield from _read_unclosed(folder, mcaps, topics)  # rosbags needs both a footer and metadata.yaml
        return
    try:
        with AnyReader([folder], default_typestore=make_typestore()) as reader:
            connections = reader.connections
            if topics is not None:
                connections = [c for c in connections if c.topic in topics]
            for connection, timestamp, rawdata in reader.messages(connections=connections):
                yield BagMessage(connection.topic, connection.msgtype, int(timestamp), bytes(rawdata)), reader
    except AnyReaderError as exc:
        raise BagFormatError(f"bag {folder}: {exc}") from exc


def _read_unclosed(folder: Path, mcaps: Sequence[Path], topics: Sequence[str] | None
                   ) -> Iterator[tuple[BagMessage, EmbeddedReader]]:
    if not mcaps:
        raise BagFormatError(f"bag {folder}: no .mcap file")
    missing = [p.name for p in mcaps if not p.is_file()]
    if missing:
        raise BagFormatError(f"bag {folder}: {', '.join(missing)} listed in {METADATA_FILE} but missing")
    scans = [scan_mcap(p, topics=topics, collect=True) for p in mcaps]
    reader = EmbeddedReader(embedded_typestore(c for s in scans for c in s.channels.values()))
    rows: list[BagMessage] = []
    for scan in scans:
        for message in scan.messages:
            channel = scan.channels[message.channel_id]
            rows.append(BagMessage(channel.topic, channel.msgtype, message.log_time_ns, message.data,
                                   message.publish_time_ns))
    rows.sort(key=lambda m: m.timestamp_ns)  # stable: file order among equal stamps, as rosbags' reader
    for row in rows:
        yield row, reader
