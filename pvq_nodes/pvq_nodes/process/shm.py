"""Removing the shared-memory files of Fast DDS participants whose process has ended (stdlib only).

pvq processes leave without DDS teardown (:mod:`pvq_nodes.process.leave`), as crashed ones do, and the
shared-memory transport that rmw_fastrtps gives every participant of a run (``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``) keeps its files in ``/dev/shm``: a segment ``fastdds_<16 hex>`` and, per port, ``fastdds_port<N>``
and ``sem.fastdds_port<N>_mutex``, each with a lock file ``..._el`` (or ``..._sl``) that its process holds with
``flock`` while it lives. A lock file nobody holds marks files of a dead process; :func:`remove_dead_segments`
removes those (the rule of Fast DDS's own ``fastdds shm clean``), and port files left without any lock file
once they are :data:`ORPHAN_AGE_S` old. It is safe beside runs that are still going: who holds a lock is read
from ``/proc/locks`` (a probing ``flock`` would make a participant's own lock attempt fail at that instant), and
nothing younger than :data:`MIN_AGE_S` is touched. The launcher calls it before and after every run
(docs/launcher.md).
"""

from __future__ import annotations

import fcntl
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["SHM_DIR", "Removed", "remove_dead_segments"]

#: Where Fast DDS keeps its shared-memory files on Linux.
SHM_DIR = Path("/dev/shm")
#: A port file (or its mutex) without a lock file is removed once it is this old (s): a process that opens a
#: port makes its lock file at once, so an older one without it belongs to nobody (448 such ports were found
#: here beside 673 dead ones with their lock files).
ORPHAN_AGE_S = 60.0
#: Files younger than this (s) are never removed: a participant makes its lock file, then takes the lock.
MIN_AGE_S = 10.0
#: The kernel's table of the file locks held on this host (``N: FLOCK ADVISORY WRITE pid maj:min:inode ...``).
PROC_LOCKS = Path("/proc/locks")
_SEGMENT_LOCK = re.compile(r"^fastdds_[0-9a-z]{16}_(el|sl)$")
_PORT_LOCK = re.compile(r"^fastdds_port\d{1,5}_(el|sl)$")
_PORT = re.compile(r"^(?:sem\.)?(fastdds_port\d{1,5})(?:_mutex)?$")


@dataclass(frozen=True)
class Removed:
    """What :func:`remove_dead_segments` removed: dead segments and ports (each counted once), and the
    segments and ports still in use."""

    segments: int = 0
    ports: int = 0
    segments_in_use: int = 0
    ports_in_use: int = 0


def held_locks(proc_locks: Path = PROC_LOCKS) -> set[tuple[int, int, int]] | None:
    """``(major, minor, inode)`` of every file some process holds a lock on (blocked waiters included), read
    from ``proc_locks``; None when it cannot be read."""
    try:
        text = proc_locks.read_text()
    except OSError:
        return None
    held = set()
    for line in text.splitlines():
        for field in line.split():
            parts = field.split(":")
            if len(parts) == 3 and all(parts):
                try:
                    held.add((int(parts[0], 16), int(parts[1], 16), int(parts[2])))
                except ValueError:
                    continue
                break
    return held


def _held(lock_file: Path, held: set[tuple[int, int, int]] | None) -> bool:
    """Whether some process holds ``lock_file``; without a lock table (``held`` None) an ``flock`` probe
    decides. A file that cannot be looked at counts as held, so that it is left alone."""
    try:
        st = os.stat(lock_file)
    except OSError:
        return True
    if held is not None:
        return (os.major(st.st_dev), os.minor(st.st_dev), st.st_ino) in held
    try:
        fd = os.open(lock_file, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)                   # (closing also releases the probe's own lock)
    return False


def _age_s(path: Path, now_s: float) -> float:
    try:
        return now_s - path.stat().st_mtime
    except OSError:
        return 0.0


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:                    # gone meanwhile, or not ours to remove: leave it
        pass


def remove_dead_segments(shm_dir: Path = SHM_DIR, *, now_s: float | None = None,
                         proc_locks: Path = PROC_LOCKS) -> Removed:
    """Remove the files of every Fast DDS segment and port in ``shm_dir`` whose lock file nobody holds (and is
    :data:`MIN_AGE_S` old), and the port files without a lock file older than :data:`ORPHAN_AGE_S` (``now_s``:
    the time to judge ages by, default the current time; ``proc_locks``: the lock table to read)."""
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return Removed()
    present = set(names)
    now_s = time.time() if now_s is None else now_s
    oldest_s = now_s - ORPHAN_AGE_S
    held = held_locks(proc_locks)
    segments = ports = segments_in_use = ports_in_use = 0
    for name in names:
        is_segment, is_port = bool(_SEGMENT_LOCK.match(name)), bool(_PORT_LOCK.match(name))
        if not (is_segment or is_port):
            continue
        lock = shm_dir / name
        if _held(lock, held) or _age_s(lock, now_s) < MIN_AGE_S:
            segments_in_use += is_segment
            ports_in_use += is_port
            continue
        base = name[:-3]
        _unlink(shm_dir / base)
        _unlink(lock)
        if is_port:
            _unlink(shm_dir / f"sem.{base}_mutex")
            ports += 1
        else:
            segments += 1
    for name in names:
        match = _PORT.match(name)
        if match is None or f"{match.group(1)}_el" in present or f"{match.group(1)}_sl" in present:
            continue
        try:
            if (shm_dir / name).stat().st_mtime < oldest_s:
                _unlink(shm_dir / name)
                ports += name.startswith("fastdds_")
        except OSError:
            pass
    return Removed(segments=segments, ports=ports, segments_in_use=segments_in_use, ports_in_use=ports_in_use)
