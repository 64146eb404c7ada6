"""Reading an MCAP file record by record, as far as it is complete: what a killed writer leaves is read too.

:func:`scan_mcap` reads from the start up to the DataEnd record or the first incomplete one (a chunk counts
whole or not at all) and returns the channels, counts, times and, if asked, the messages with both their log
and publish times; :func:`mcap_is_closed` tells whether the file has its footer.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Iterable

from .errors import BagFormatError, BagNotClosedError
from .info import parse_offered_qos

MCAP_MAGIC = b"\x89MCAP0\r\n"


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
                parse_offered_qos(metadata.get("offered_qos_profiles")))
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
