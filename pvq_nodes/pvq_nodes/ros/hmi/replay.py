"""Replays a run's bag into an :class:`~pvq_nodes.ros.hmi.view.HmiView`, in sim time.

Every message the HMI shows is decoded with the definitions the bag embeds and ordered by its sim time (its
header stamp; ``/clock``'s clock; ``/scenario/progress``'s value), whatever the bag's log time was; then handed
to the view when ``(t - t_first) / speed`` of wall time has passed (``speed`` 0: all at once). The run's folder
(the bag's parent) gives the case and duration from its params.yaml (:func:`run_network`).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import yaml

from pvq_nodes.core.casefile.cases import read_case
from pvq_nodes.core.casefile.errors import CaseFileError
from pvq_nodes.core.network import Network

from .. import topics
from ..bag import BagError, read_bag_info, read_messages
from .view import HmiView, shown

__all__ = ["message_time_s", "replay_bag", "replay_rows", "run_network", "shown_messages"]


def message_time_s(topic: str, msg: Any) -> float:
    """The sim time a shown message is for."""
    if topic == topics.CLOCK:
        stamp = msg.clock
    elif topic == topics.SCENARIO_PROGRESS:
        return float(msg.data)
    else:
        stamp = msg.header.stamp
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def run_network(run_dir: Path) -> tuple[Network, float | None, str]:
    """The case, duration and scenario name of the run in ``run_dir`` (its params.yaml and summary.json).

    :raises BagError: the folder has no params.yaml naming the feeder solver's network."""
    params_path = run_dir / "params.yaml"
    try:
        params = yaml.safe_load(params_path.read_text(encoding="utf-8")) or {}
        network = params["feeder_solver"]["ros__parameters"]["network"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{params_path}: no feeder_solver network to draw ({type(exc).__name__}: {exc}); "
                       f"give the case with --network") from None
    duration = params.get("scenario_clock", {}).get("ros__parameters", {}).get("duration_s")
    try:
        case = read_case(network)
    except (CaseFileError, OSError) as exc:
        raise BagError(f"{params_path}: the run's network {network} cannot be read ({exc}); give the case with "
                       f"--network") from None
    return case, (float(duration) if duration else None), run_dir.name


def _shown_messages(bag: Path) -> list[tuple[float, str, Any]]:
    info = read_bag_info(bag)
    wanted = [t.name for t in info.topics if shown(t.name)]
    if not wanted:
        raise BagError(f"bag {bag} has none of the topics the HMI shows (topics: "
                       f"{', '.join(sorted(t.name for t in info.topics)) or 'none'})")
    rows = []
    for meta, reader in read_messages(bag, wanted):
        msg = reader.deserialize(meta.rawdata, meta.msgtype)
        rows.append((message_time_s(meta.topic, msg), meta.topic, msg))
    rows.sort(key=lambda row: row[0])              # stable: bag order among equal times
    return rows


def shown_messages(bag: Path, until_s: float | None = None) -> list[tuple[float, str, Any]]:
    """``(sim time, topic, message)`` of every message of ``bag`` the HMI shows (up to ``until_s`` when given),
    decoded, in sim-time order.

    :raises BagError: the bag cannot be read (named), or has nothing to show."""
    rows = [row for row in _shown_messages(bag) if until_s is None or row[0] <= until_s]
    if not rows:
        raise BagError(f"bag {bag} has nothing to show up to {until_s:g} s")
    return rows


def replay_rows(rows: list[tuple[float, str, Any]], view: HmiView, lock: threading.Lock, *, speed: float = 1.0,
                stop: threading.Event | None = None) -> int:
    """Hand ``rows`` (from :func:`shown_messages`) to ``view`` at ``speed`` times sim time (0: all at once);
    returns how many before ``stop`` was set."""
    stop = stop or threading.Event()
    t_first = rows[0][0] if rows else 0.0
    wall_start = time.monotonic()
    for count, (t_s, topic, msg) in enumerate(rows, start=1):
        if speed > 0:
            wait_s = wall_start + (t_s - t_first) / speed - time.monotonic()
            if wait_s > 0 and stop.wait(wait_s):
                return count - 1
        elif stop.is_set():
            return count - 1
        with lock:
            view.take(topic, msg)
    return len(rows)


def replay_bag(bag: Path, view: HmiView, lock: threading.Lock, *, speed: float = 1.0, until_s: float | None = None,
               stop: threading.Event | None = None) -> int:
    """:func:`shown_messages` then :func:`replay_rows`; returns how many messages were handed over.

    :raises BagError: the bag cannot be read (named), or has nothing to show."""
    return replay_rows(shown_messages(bag, until_s), view, lock, speed=speed, stop=stop)
