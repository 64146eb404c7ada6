"""Writing bags: :class:`BagWriter`, an MCAP rosbag2 bag (metadata version 9) through rosbags' writer.

Each message carries the receive time as MCAP ``log_time`` and, when given, the DDS source timestamp as
``publish_time``, as rosbag2 does. While open, the MCAP file holds an advisory ``flock`` that a crash releases:
:func:`being_written` tells a live bag from a crashed one. The summary and ``metadata.yaml`` are written on close.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import TypesysError

from . import rosbags_mcap
from .errors import BagError, BagExistsError, UnknownMessageTypeError
from .typestore import ensure_msgtype

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

NS_PER_S = 1_000_000_000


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
        mcap_path = rosbags_mcap.mcap_file_path(self._writer)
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
        return not rosbags_mcap.missing_internals(self._writer)

    def _write_mcap_message(self, connection: Connection, log_time_ns: int, publish_time_ns: int,
                            data: bytes | memoryview) -> None:
        rosbags_mcap.write_with_publish_time(self._writer, connection, log_time_ns, publish_time_ns, data)

    def flush(self) -> None:
        """Push the pending MCAP chunk and Python's file buffer to the OS (best effort).

        Limits what a SIGKILL loses to the data since the last flush; the file still lacks its summary and
        ``metadata.yaml`` (see docs/bag.md).
        """
        rosbags_mcap.flush(self._writer)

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
