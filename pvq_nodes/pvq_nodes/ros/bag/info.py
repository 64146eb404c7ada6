"""What a bag holds, as ``ros2 bag info`` shows it: :class:`BagInfo`, read from ``metadata.yaml``, and its text."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import BagFormatError, BagNotFoundError

#: PyYAML's safe loader, in C when libyaml is there (a SimBench run's metadata of ~470 topics: 10x faster)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

METADATA_FILE = "metadata.yaml"
#: ``custom_data`` keys of a ``metadata.yaml`` rebuilt by :func:`pvq_nodes.ros.bag.recover.recover_bag`.
RECOVERED_KEY = "pvq_recovered"
RECOVERED_NOTE_KEY = "pvq_recovered_note"
RECOVERED_MESSAGES_KEY = "pvq_recovered_message_count"
RECOVERED_UNTIL_KEY = "pvq_recovered_until_ns"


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


def read_metadata(folder: Path) -> BagInfo:
    """The :class:`BagInfo` of ``folder``'s ``metadata.yaml`` (rosbag2 metadata versions 1-9).

    :raises BagFormatError: unreadable or not a rosbag2 metadata file.
    """
    metafile = folder / METADATA_FILE
    try:
        document = yaml.load(metafile.read_text(encoding="utf-8"), Loader=_SAFE_LOADER)
        meta = document["rosbag2_bagfile_information"]
        topics = [
            TopicSummary(
                name=str(entry["topic_metadata"]["name"]),
                msgtype=str(entry["topic_metadata"]["type"]),
                message_count=int(entry["message_count"]),
                serialization_format=str(entry["topic_metadata"].get("serialization_format", "")),
                offered_qos_profiles=parse_offered_qos(entry["topic_metadata"].get("offered_qos_profiles")),
                type_description_hash=str(entry["topic_metadata"].get("type_description_hash", "")),
            )
            for entry in (meta.get("topics_with_message_count") or [])
        ]
        files = [str(p) for p in (meta.get("relative_file_paths") or [])]
        custom = meta.get("custom_data") or {}
        info = BagInfo(
            path=folder,
            files=files,
            size_bytes=folder_size(folder),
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


def folder_size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.iterdir() if p.is_file())


def parse_offered_qos(value: object) -> list[dict]:
    if not value:
        return []
    if isinstance(value, str):  # metadata version <= 8 stores a YAML string
        value = yaml.load(value, Loader=_SAFE_LOADER) or []
    return list(value)


def format_size(size_bytes: int) -> str:
    size = float(size_bytes)
    units = ("B", "KiB", "MiB", "GiB", "TiB")
    index = 0
    while size >= 1024 and index < len(units) - 1:
        size /= 1024
        index += 1
    return f"{size:.0f} {units[index]}" if index == 0 else f"{size:.1f} {units[index]}"


def format_seconds(ns: int) -> str:
    ms = ns // 1_000_000
    return f"{ms // 1000}.{ms % 1000:03d}"


def format_time_point(ns: int) -> str:
    seconds = (ns // 1_000_000) // 1000
    local = time.localtime(seconds)
    return (f"{time.strftime('%b %e %Y', local)} {time.strftime('%H:%M:%S', local)}."
            f"{(ns // 1_000_000) % 1000:03d} ({format_seconds(ns)})")


def format_bag_info(info: BagInfo) -> str:
    """The text ``ros2 bag info`` prints (labels padded to 19 columns; milliseconds zero-padded).

    A recovered bag gets one more line, ``Recovered:``, after the topics (not in ros2's output).
    """
    pad = " " * 19
    lines = [""]
    files = info.files or [""]
    lines.append(f"Files:             {files[0]}")
    lines += [f"{pad}{name}" for name in files[1:]]
    lines.append(f"Bag size:          {format_size(info.size_bytes)}")
    lines.append(f"Storage id:        {info.storage_id}")
    lines.append(f"ROS Distro:        {info.ros_distro}")
    lines.append(f"Duration:          {format_seconds(info.duration_ns)}s")
    lines.append(f"Start:             {format_time_point(info.start_ns)}")
    lines.append(f"End:               {format_time_point(info.end_ns)}")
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
