"""The one place pvq reaches past rosbags' public writer API (written against rosbags 0.11), for the bag writer.

rosbags' ``Writer`` has no flush and writes ``publish_time = log_time``; pvq needs both (a SIGKILLed recorder
keeps what it flushed, and bags carry the DDS source timestamp as rosbag2 does). Both need the MCAP storage
object's implementation: its open chunk, its statistics and its file. :func:`missing_internals` names what a
rosbags upgrade took away (tests/ros/test_recorder.py calls it); without them the writer still writes correct
bags, with ``publish_time = log_time`` and flushes only at close.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.interfaces import Connection
    from rosbags.rosbag2 import Writer

#: What :func:`write_with_publish_time` and :func:`flush` use, by owner.
STORAGE_NAMES = ("chunk", "channel_stats", "close_chunk", "message_start_time", "message_end_time", "bio", "path")
CHUNK_NAMES = ("message_start_time", "message_end_time", "msgs", "bio")
WRITER_NAMES = ("storage", "compression_mode", "counts", "min_timestamp", "max_timestamp")
#: rosbags closes a chunk past this size (McapWriter.write); so does :func:`write_with_publish_time`.
CHUNK_LIMIT_BYTES = 2**20
_MESSAGE_OPCODE = 0x05


def missing_internals(writer: Writer) -> list[str]:
    """The names :func:`write_with_publish_time` and :func:`flush` need that ``writer`` (open, MCAP, no
    compression) lacks, as ``Class.name``; empty when everything is there."""
    from rosbags.rosbag2.enums import CompressionMode
    from rosbags.rosbag2.storage_mcap import McapWriter

    missing = [f"Writer.{name}" for name in WRITER_NAMES if not hasattr(writer, name)]
    storage = getattr(writer, "storage", None)
    if not isinstance(storage, McapWriter):
        return missing + [f"Writer.storage is {type(storage).__name__}, not rosbags' McapWriter"]
    if getattr(writer, "compression_mode", None) != CompressionMode.NONE:
        missing.append("Writer.compression_mode is not NONE")
    missing += [f"McapWriter.{name}" for name in STORAGE_NAMES if not hasattr(storage, name)]
    chunk = getattr(storage, "chunk", None)
    if chunk is not None:
        missing += [f"McapWriter.chunk.{name}" for name in CHUNK_NAMES if not hasattr(chunk, name)]
    return missing


def mcap_file_path(writer: Writer) -> Any:
    """The path of the open writer's MCAP file (None when rosbags does not say)."""
    return getattr(getattr(writer, "storage", None), "path", None)


def write_with_publish_time(writer: Writer, connection: Connection, log_time_ns: int, publish_time_ns: int,
                            data: bytes | memoryview) -> None:
    """Append one message as ``McapWriter.write`` and ``Writer.write`` do, with a publish time of its own.

    Only for a writer whose :func:`missing_internals` is empty.
    """
    storage = writer.storage
    storage.message_start_time = min(log_time_ns, storage.message_start_time)
    storage.message_end_time = max(log_time_ns, storage.message_end_time)
    storage.channel_stats[connection.id] += 1
    chunk = storage.chunk
    chunk.message_start_time = min(log_time_ns, chunk.message_start_time)
    chunk.message_end_time = max(log_time_ns, chunk.message_end_time)
    chunk.msgs[connection.id].append((log_time_ns, chunk.bio.tell()))
    payload = bytes(data)
    chunk.bio.write(struct.pack("<BQHIQQ", _MESSAGE_OPCODE, 22 + len(payload), connection.id, 0, log_time_ns,
                                publish_time_ns))
    chunk.bio.write(payload)
    if chunk.bio.tell() > CHUNK_LIMIT_BYTES:
        storage.close_chunk()
    writer.counts[connection.id] += 1
    writer.min_timestamp = min(log_time_ns, writer.min_timestamp)
    writer.max_timestamp = max(log_time_ns, writer.max_timestamp)


def flush(writer: Writer) -> None:
    """Close the pending MCAP chunk and push the file buffer to the OS (nothing when the internals are gone)."""
    storage = getattr(writer, "storage", None)
    chunk = getattr(storage, "chunk", None)
    if storage is None or chunk is None:
        return
    if hasattr(storage, "close_chunk") and chunk.bio.tell():
        storage.close_chunk()
    bio = getattr(storage, "bio", None)
    if bio is not None:
        bio.flush()
