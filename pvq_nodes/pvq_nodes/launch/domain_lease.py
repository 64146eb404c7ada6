"""Leases on ROS domain ids, so that two pvq runs on one host never share a DDS domain (docs/launcher.md,
"Domain leases").

A lease is an abstract-namespace Unix socket named after the domain id. The kernel lets one socket per network
namespace hold a name, and a LOCALHOST discovery reaches no further than the namespace. It frees the name when
the last process holding the socket ends, a SIGKILLed launcher included, so no lock file is left to go stale.
A run's node processes inherit the socket (:meth:`DomainLease.fds`), so the lease lasts while any of them does.
Linux only, like the rest of the launcher.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path
from typing import Iterable, Iterator

from pvq_nodes.process.contract import physics_domain_id

__all__ = ["DomainBusy", "DomainLease", "LEASE_NAME_PREFIX", "claim", "claim_first", "first_free_run_domain",
           "holders", "is_free"]

#: The abstract socket name of domain ``d`` is this plus ``str(d)`` (``/proc/net/unix`` shows it after an ``@``).
LEASE_NAME_PREFIX = "pvq-dds-domain-"


class DomainBusy(Exception):
    """A domain id is leased by another process.

    :ivar domain_id: the id.
    :ivar pids: the holders' pids that this process can see (none when they live in another pid namespace).
    """

    def __init__(self, domain_id: int, pids: tuple[int, ...]) -> None:
        self.domain_id = domain_id
        self.pids = pids
        who = (f"process {', '.join(map(str, pids))}" if pids
               else "a process this one cannot see (another container or user)")
        super().__init__(f"ROS domain {domain_id} is in use by another pvq run on this host ({who})")


def _address(domain_id: int) -> bytes:
    return b"\0" + f"{LEASE_NAME_PREFIX}{int(domain_id)}".encode()


class DomainLease:
    """Held leases on some domain ids, released by :meth:`close` (or the end of the process and its children)."""

    def __init__(self, sockets: dict[int, socket.socket]) -> None:
        self._sockets = sockets

    @property
    def domain_ids(self) -> tuple[int, ...]:
        """The leased ids, in the order claimed."""
        return tuple(self._sockets)

    def fds(self) -> tuple[int, ...]:
        """The lease sockets' descriptors, for a child to inherit (``subprocess.Popen(pass_fds=...)``)."""
        return tuple(s.fileno() for s in self._sockets.values())

    def close(self) -> None:
        """Give the leases up (children that inherited them keep them until they end)."""
        for sock in self._sockets.values():
            sock.close()
        self._sockets = {}

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def claim(domain_ids: Iterable[int]) -> DomainLease:
    """Lease every id of ``domain_ids`` (duplicates once), or none of them.

    :raises DomainBusy: an id is leased already (by another process, or by this one under another lease).
    :raises OSError: the socket cannot be made or bound for another reason.
    """
    sockets: dict[int, socket.socket] = {}
    try:
        for domain in domain_ids:
            domain = int(domain)
            if domain in sockets:
                continue
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            try:
                sock.bind(_address(domain))
            except OSError as exc:
                sock.close()
                if exc.errno != errno.EADDRINUSE:
                    raise
                raise DomainBusy(domain, holders(domain)) from None
            sock.set_inheritable(False)     # inherited only where a spawner names it (pass_fds)
            sockets[domain] = sock
    except BaseException:
        for sock in sockets.values():
            sock.close()
        raise
    return DomainLease(sockets)


def is_free(domain_ids: Iterable[int]) -> bool:
    """Whether no process holds a lease on any of ``domain_ids`` right now (a probe: claim and release)."""
    try:
        claim(domain_ids).close()
    except DomainBusy:
        return False
    return True


def claim_first(candidates: Iterable[int]) -> DomainLease | None:
    """A lease on the first of ``candidates`` that no process holds (None: every one is held)."""
    for domain in candidates:
        try:
            return claim([domain])
        except DomainBusy:
            continue
    return None


def first_free_run_domain(candidates: Iterable[int]) -> int | None:
    """The first of ``candidates`` whose SCADA and physics domains no run leases (a probe; None: none is free)."""
    for domain in candidates:
        if is_free((domain, physics_domain_id(domain))):
            return domain
    return None


def _socket_inodes(domain_id: int) -> set[str]:
    name = f"@{LEASE_NAME_PREFIX}{int(domain_id)}"
    try:
        lines = Path("/proc/net/unix").read_text().splitlines()[1:]
    except OSError:
        return set()
    # Num RefCount Protocol Flags Type St Inode Path
    return {fields[6] for fields in (line.split() for line in lines) if len(fields) >= 8 and fields[7] == name}


def _fd_targets(pid: str) -> Iterator[str]:
    try:
        entries = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return
    for entry in entries:
        try:
            yield os.readlink(f"/proc/{pid}/fd/{entry}")
        except OSError:
            continue


def holders(domain_id: int) -> tuple[int, ...]:
    """The pids (visible to this process) that hold the lease on ``domain_id``, lowest first."""
    inodes = {f"socket:[{inode}]" for inode in _socket_inodes(domain_id)}
    if not inodes:
        return ()
    pids = [int(pid) for pid in os.listdir("/proc") if pid.isdigit()
            and any(target in inodes for target in _fd_targets(pid))]
    return tuple(sorted(pids))
