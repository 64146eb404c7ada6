"""pvq_nodes.process.shm: dead processes' Fast DDS shared-memory files go, live ones stay.

Real lock files in a folder of the test's own: one held with ``flock`` by a live child process (as a Fast DDS
participant holds its segment's), one whose holder has exited, one port without any lock file (old and new),
one dead but just made. The cleaner reads the kernel's lock table and never takes a lock itself.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import fcntl

from pvq_nodes.process import shm
from pvq_nodes.process.shm import MIN_AGE_S, ORPHAN_AGE_S, remove_dead_segments

HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
time.sleep(60)
"""


def test_only_files_whose_lock_nobody_holds_are_removed(tmp_path, monkeypatch):
    live, dead = "fastdds_00000000000000aa", "fastdds_00000000000000bb"
    for name in (live, dead, f"{live}_el", f"{dead}_el", "fastdds_port7411", "fastdds_port7411_el",
                 "sem.fastdds_port7411_mutex", "fastdds_port7413", "sem.fastdds_port7413_mutex",
                 "fastdds_port7415", "lttng-ust-wait-6", "unrelated_el"):
        (tmp_path / name).write_bytes(b"x")
    old_s = time.time() - ORPHAN_AGE_S - 5
    for name in ("fastdds_port7413", "sem.fastdds_port7413_mutex"):
        os.utime(tmp_path / name, (old_s, old_s))
    later_s = time.time() + MIN_AGE_S + 1        # every file is old enough to be judged
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / f"{live}_el")], stdout=subprocess.PIPE,
                              text=True)

    def no_locking(*args):
        raise AssertionError("the cleaner took a lock: a participant's own flock could fail at that instant")

    try:
        assert holder.stdout.readline().strip() == "held"
        with monkeypatch.context() as patch:
            patch.setattr(fcntl, "flock", no_locking)
            removed = remove_dead_segments(tmp_path, now_s=later_s)
    finally:
        holder.kill()
        holder.wait()
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([live, f"{live}_el", "fastdds_port7415", "lttng-ust-wait-6", "unrelated_el"])
    assert (removed.segments, removed.ports, removed.segments_in_use, removed.ports_in_use) == (1, 2, 1, 0)
    # once its holder is gone, the live segment is dead too
    assert remove_dead_segments(tmp_path, now_s=later_s).segments == 1
    assert not (tmp_path / live).exists()


def test_without_a_lock_table_a_probe_decides(tmp_path):
    live, dead = "fastdds_00000000000000cc", "fastdds_00000000000000dd"
    for name in (live, dead, f"{live}_el", f"{dead}_el"):
        (tmp_path / name).write_bytes(b"x")
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / f"{live}_el")], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        removed = remove_dead_segments(tmp_path, now_s=time.time() + MIN_AGE_S + 1,
                                       proc_locks=tmp_path / "no-such-table")
    finally:
        holder.kill()
        holder.wait()
    assert (removed.segments, removed.segments_in_use) == (1, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == [live, f"{live}_el"]


def test_a_dead_lock_file_just_made_is_left_alone(tmp_path):
    young = "fastdds_00000000000000ee"
    for name in (young, f"{young}_el"):
        (tmp_path / name).write_bytes(b"x")
    assert remove_dead_segments(tmp_path).segments == 0          # its participant may be about to lock it
    assert remove_dead_segments(tmp_path, now_s=time.time() + MIN_AGE_S + 1).segments == 1


def test_the_lock_table_names_held_files_by_device_and_inode(tmp_path):
    target = tmp_path / "fastdds_port7417_sl"
    target.write_bytes(b"x")
    before = shm.held_locks()
    assert before is not None                                   # Linux: /proc/locks is readable
    st = os.stat(target)
    key = (os.major(st.st_dev), os.minor(st.st_dev), st.st_ino)
    assert key not in before
    fd = os.open(target, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH)                          # shared, as readers of a port hold it
        assert key in shm.held_locks()
    finally:
        os.close(fd)


def test_a_missing_folder_removes_nothing(tmp_path):
    assert remove_dead_segments(tmp_path / "none") == remove_dead_segments(tmp_path / "none")
    assert remove_dead_segments(tmp_path / "none").segments == 0
