"""Crash recovery: the metadata of a bag folder whose writer did not close it, rebuilt from its MCAP data.

:func:`recover_bag` scans every ``.mcap`` file up to its first incomplete record and, unless a live writer
holds the file, writes the result to ``metadata.yaml`` (marked as recovered in ``custom_data``) when the
folder is writable.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from .errors import BagFormatError, BagNotClosedError
from .info import (METADATA_FILE, RECOVERED_KEY, RECOVERED_MESSAGES_KEY, RECOVERED_NOTE_KEY, RECOVERED_UNTIL_KEY,
                   BagInfo, TopicSummary, bag_folder, folder_size, format_time_point)
from .mcap_scan import McapScan, scan_mcap
from .typestore import embedded_typestore
from .writer import being_written

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.typesys.store import Typestore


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
        last = (f"up to {format_time_point(end_ns)} ({end_ns} ns)"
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
        path=folder, files=[p.name for p in mcaps], size_bytes=folder_size(folder), storage_id="mcap",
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
            info = dataclasses.replace(info, size_bytes=folder_size(folder))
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
