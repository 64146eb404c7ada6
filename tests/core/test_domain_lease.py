"""Domain leases (pvq_nodes/launch/domain_lease.py, docs/launcher.md "Domain leases"): one holder per domain
id on the host, freed when the holder and every child it handed the lease to have ended, a SIGKILL included;
the default domain id of a run steps past leased ones; a run whose explicit id is leased is refused before
anything starts. No DDS: the leases are Unix sockets."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pvq_nodes.launch.domain_lease import DomainBusy, claim, claim_first, holders, is_free
from pvq_nodes.launch.supervisor import DEFAULT_DOMAIN_RANGE, default_domain_id
from pvq_nodes.process.contract import physics_domain_id
from tests.system.helpers import run_pvq

#: ids no pvq run takes by default, picked apart by pid so that parallel pytest runs rarely meet
BASE = 3000 + (os.getpid() % 500) * 8


def test_a_second_claim_is_refused_naming_the_holder_until_the_first_is_released():
    lease = claim([BASE, BASE + 1])
    assert lease.domain_ids == (BASE, BASE + 1) and not is_free([BASE + 1])
    with pytest.raises(DomainBusy) as busy:
        claim([BASE + 2, BASE + 1])
    assert busy.value.domain_id == BASE + 1 and busy.value.pids == (os.getpid(),)
    assert f"ROS domain {BASE + 1} is in use by another pvq run on this host (process {os.getpid()})" \
        in str(busy.value)
    assert is_free([BASE + 2])                   # all or none: the refused claim kept nothing
    lease.close()
    assert is_free([BASE, BASE + 1]) and holders(BASE) == ()
    with claim([BASE, BASE]) as again:           # a duplicate id is leased once
        assert again.domain_ids == (BASE,)
    assert is_free([BASE])


def _holder(fds: tuple[int, ...]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], pass_fds=fds)


def _wait_free(domain: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not is_free([domain]):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_a_child_that_inherited_the_lease_holds_it_until_it_is_killed():
    lease = claim([BASE + 3])
    child = _holder(lease.fds())
    try:
        lease.close()                            # the launcher is gone; its node lives on
        assert not is_free([BASE + 3])
        assert child.pid in holders(BASE + 3)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        assert _wait_free(BASE + 3)
    finally:
        child.kill()
        child.wait()


def test_a_lease_is_not_inherited_unless_handed_over():
    with claim([BASE + 4]):
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], close_fds=False)
    try:
        assert is_free([BASE + 4]), holders(BASE + 4)
    finally:
        child.kill()
        child.wait()


def test_claim_first_leases_the_first_free_candidate_and_none_when_all_are_held():
    with claim([BASE + 4]):
        lease = claim_first([BASE + 4, BASE + 5, BASE + 6])
        assert lease is not None and lease.domain_ids == (BASE + 5,)
        with lease:
            assert claim_first([BASE + 4, BASE + 5]) is None
    assert is_free([BASE + 4, BASE + 5])


def test_the_default_domain_steps_past_a_leased_one_and_its_physics_plane():
    low, high = DEFAULT_DOMAIN_RANGE
    pid = 4242
    first = default_domain_id(pid)
    assert low <= first <= high
    if not is_free([first, physics_domain_id(first)]):
        pytest.skip(f"domain {first} is leased by another run on this host")
    with claim([first]):
        second = default_domain_id(pid)
        assert second != first and low <= second <= high
        with claim([physics_domain_id(second)]):     # the physics plane counts as well
            third = default_domain_id(pid)
            assert third not in (first, second) and is_free([third, physics_domain_id(third)])
    assert default_domain_id(pid) == first


def test_a_run_on_a_leased_domain_is_refused_before_anything_starts(tmp_path: Path):
    domain = 11 + os.getpid() % 60
    if not is_free([domain, physics_domain_id(domain)]):
        pytest.skip(f"domain {domain} is leased by another run on this host")
    out = tmp_path / "run"
    with claim([physics_domain_id(domain)]):
        done = run_pvq("run", "variable_load", "--domain-id", str(domain), "--out", str(out), "--no-plots",
                       timeout=120)
    assert done.returncode != 0
    assert (f"ROS domain {physics_domain_id(domain)} is in use by another pvq run on this host (process "
            f"{os.getpid()}): it is this run's physics domain (ROS_DOMAIN_ID={domain}") in done.stderr, done.stderr
    assert "--domain-id" in done.stderr and not out.exists()
