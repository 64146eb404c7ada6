"""Reports of a run from its bag: the numbers (:mod:`.summary`, pure) and the figures (:mod:`.plots`, matplotlib).

:func:`load_series` reads a recorded bag into a :class:`~.summary.RunSeries`; :func:`write_summary` writes
``summary.json`` and ``summary.txt``. No ROS runtime is needed (the bag is read with ``rosbags``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from .summary import (RunSeries, SeriesError, format_summary, is_series_topic, objective_comparison,
                      series_from_messages, summarize)

__all__ = [
    "RunSeries",
    "SeriesError",
    "format_summary",
    "load_series",
    "objective_comparison",
    "series_from_messages",
    "summarize",
    "write_summary",
]


def load_series(bag_dir: str | Path) -> RunSeries:
    """Every message of the bag at ``bag_dir``, decoded and sorted into a :class:`RunSeries`.

    :raises pvq_nodes.ros.bag.BagError: missing, unclosed or unreadable bag (the message names it).
    :raises SeriesError: a message lacks a field its topic's type should have.
    """
    from pvq_nodes.ros.bag import read_messages

    def decoded():
        # record by record (a bag of a few hundred topics opens 3x faster than through rosbags' reader, which
        # parses every topic's QoS text); topics the series does not read are counted, not decoded
        for message, reader in read_messages(bag_dir, scan=True):
            wanted = is_series_topic(message.topic)
            yield message.topic, reader.deserialize(message.rawdata, message.msgtype) if wanted else None

    return series_from_messages(decoded())


def write_summary(summary: Mapping[str, Any], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``summary.json`` (indented) and ``summary.txt`` (:func:`format_summary`) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / "summary.json"
    text_path = out / "summary.txt"
    json_path.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    text_path.write_text(format_summary(summary), encoding="utf-8")
    return json_path, text_path
