"""rosbag2 bags without rosbag2: a typestore that knows pvq_msgs, a writer wrapper, a reader and ``bag info``.

Everything here goes through the pure-Python ``rosbags`` library; nothing needs the C++ rosbag2.

* Message definitions come from the ``.msg`` files that ``colcon`` installs into
  ``<ament prefix>/share/<pkg>/msg/`` (found through ``AMENT_PREFIX_PATH``); for ``pvq_msgs`` the source tree's
  ``msgs_schemas/pvq_msgs/msg/`` is the fall-back. They are registered into a ``Stores.ROS2_KILTED`` typestore,
  whose ``hash_rihs01`` then equals the type hash rclpy advertises.
* Bags are MCAP rosbag2 bags, metadata version 9, written by :class:`BagWriter`. The definitions are embedded
  in the bag, so readers need neither this typestore nor generated code.

What a crash leaves: the MCAP writer keeps the current chunk (up to 1 MiB) in memory and writes the summary,
the footer and ``metadata.yaml`` only in :meth:`BagWriter.close`. A clean end (return, Ctrl-C, SIGTERM) closes
the bag. After SIGKILL the folder holds an ``.mcap`` file without summary/footer and no ``metadata.yaml``:
the data since the last :meth:`BagWriter.flush` is lost, and ``rosbags`` refuses the folder
(:func:`read_bag_info` raises :class:`BagNotClosedError`). Recovering such a file is left to a later issue.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Iterator, Sequence

import yaml
from rosbags.interfaces import (Nodetype, Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, TypesysError, get_typestore, get_types_from_msg

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

PVQ_MSGS_PACKAGE = "pvq_msgs"
SOURCE_MSGS_DIR = Path(__file__).resolve().parents[3] / "msgs_schemas" / PVQ_MSGS_PACKAGE / "msg"
METADATA_FILE = "metadata.yaml"
NS_PER_S = 1_000_000_000


class BagError(Exception):
    """Base class of the bag helpers' errors; the message names the bag or the type concerned."""


class UnknownMessageTypeError(BagError):
    """No definition could be found for a message type (not in the typestore, no installed .msg file)."""


class BagExistsError(BagError):
    """The output folder of a new bag exists already; bags are never overwritten."""


class BagNotFoundError(BagError):
    """The bag folder (or file) does not exist."""


class BagNotClosedError(BagError):
    """The bag folder has no ``metadata.yaml``: its writer was killed before closing it."""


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

    Use as a context manager or call :meth:`open` and, in a ``finally``, :meth:`close` (idempotent).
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

    def open(self) -> BagWriter:
        try:
            self._writer.open()
        except WriterError as exc:
            raise BagExistsError(f"cannot create bag {self.path}: {exc}") from exc
        self._open = True
        return self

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

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one CDR-serialised message (with its 4-byte encapsulation header) at ``timestamp_ns``."""
        if not self.is_open:
            raise BagError(f"bag {self.path} is not open")
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"bag {self.path}: topic {topic} was not added")
        self._writer.write(connection, int(timestamp_ns), data)
        self._counts[topic] += 1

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
        self._writer.close()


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
    """What ``ros2 bag info`` shows, read from ``metadata.yaml`` and the folder."""

    path: Path
    files: list[str]
    size_bytes: int
    storage_id: str
    ros_distro: str
    duration_ns: int
    start_ns: int
    message_count: int
    topics: list[TopicSummary]

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.duration_ns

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
    """Parse a bag folder's ``metadata.yaml`` (rosbag2 versions 1-9)."""
    folder = bag_folder(path)
    metafile = folder / METADATA_FILE
    if not metafile.is_file():
        mcaps = sorted(p.name for p in folder.glob("*.mcap"))
        hint = f" ({', '.join(mcaps)} present: the writer was killed before closing the bag)" if mcaps else ""
        raise BagNotClosedError(f"bag {folder}: no {METADATA_FILE}{hint}")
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
        info = BagInfo(
            path=folder,
            files=files,
            size_bytes=sum(p.stat().st_size for p in folder.iterdir() if p.is_file()),
            storage_id=str(meta.get("storage_identifier", "")),
            ros_distro=str(meta.get("ros_distro") or "unknown"),
            duration_ns=int(meta["duration"]["nanoseconds"]),
            start_ns=int(meta["starting_time"]["nanoseconds_since_epoch"]),
            message_count=int(meta["message_count"]),
            topics=topics,
        )
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagFormatError(f"{metafile}: not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from exc
    return info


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
    """The text ``ros2 bag info`` prints (labels padded to 19 columns; milliseconds zero-padded)."""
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
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: the raw CDR bytes, with the bag's typestore able to decode them."""

    topic: str
    msgtype: str
    timestamp_ns: int
    rawdata: bytes


def read_messages(path: str | Path, topics: Sequence[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
    """Yield ``(message, reader)`` for every message of the bag (of ``topics`` when given), in time order.

    ``reader`` is the open ``rosbags.highlevel.AnyReader``; ``reader.deserialize(raw, msgtype)`` decodes with
    the definitions embedded in the bag. Raises :class:`BagError` subclasses naming the bag.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    folder = bag_folder(path)
    read_bag_info(folder)  # clear errors for a missing / unclosed bag before rosbags' own
    try:
        with AnyReader([folder], default_typestore=make_typestore()) as reader:
            connections = reader.connections
            if topics is not None:
                known = {c.topic for c in connections}
                missing = [t for t in topics if t not in known]
                if missing:
                    raise BagError(f"bag {folder} has no topic {', '.join(missing)} "
                                   f"(topics: {', '.join(sorted(known)) or 'none'})")
                connections = [c for c in connections if c.topic in topics]
            for connection, timestamp, rawdata in reader.messages(connections=connections):
                yield BagMessage(connection.topic, connection.msgtype, int(timestamp), bytes(rawdata)), reader
    except AnyReaderError as exc:
        raise BagFormatError(f"bag {folder}: {exc}") from exc
