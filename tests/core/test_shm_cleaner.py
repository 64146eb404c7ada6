"""pvq_nodes.process.shm: dead processes' Fast DDS shared-memory files go, live ones stay.

Real lock files in a folder of the test's own: one held with ``flock`` by a live child process (as a Fast DDS
participant holds its segment's), one whose holder has exited, one port without any lock file (old and new).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from pvq_nodes.process.shm import ORPHAN_AGE_S, remove_dead_segments

HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
time.sleep(60)
"""


def test_only_files_whose_lock_nobody_holds_are_removed(tmp_path):
    live, dead = "fastdds_00000000000000aa", "fastdds_00000000000000bb"
    for name in (live, dead, f"{live}_el", f"{dead}_el", "fastdds_port7411", "fastdds_port7411_el",
                 "sem.fastdds_port7411_mutex", "fastdds_port7413", "sem.fastdds_port7413_mutex",
                 "fastdds_port7415", "lttng-ust-wait-6", "unrelated_el"):
        (tmp_path / name).write_bytes(b"x")
    old_s = time.time() - ORPHAN_AGE_S - 5
    for name in ("fastdds_port7413", "sem.fastdds_port7413_mutex"):
        os.utime(tmp_path / name, (old_s, old_s))
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / f"{live}_el")], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        removed = remove_dead_segments(tmp_path)
    finally:
        holder.kill()
        holder.wait()
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([live, f"{live}_el", "fastdds_port7415", "lttng-ust-wait-6", "unrelated_el"])
    assert (removed.segments, removed.ports, removed.segments_in_use, removed.ports_in_use) == (1, 2, 1, 0)
    # once its holder is gone, the live segment is dead too
    assert remove_dead_segments(tmp_path).segments == 1
    assert not (tmp_path / live).exists()


def test_a_missing_folder_removes_nothing(tmp_path):
    assert remove_dead_segments(tmp_path / "none") == remove_dead_segments(tmp_path / "none")
    assert remove_dead_segments(tmp_path / "none").segments == 0
