"""Test hosts in Linux network namespaces, so that transport faults between pvq nodes are real.

Each host of a :class:`TestHosts` is a namespace joined to a bridge in the root namespace by a veth pair;
:meth:`TestHosts.set_link` and :meth:`TestHosts.set_loss` make the faults (on the SCADA domain's DDS ports
only: the physics plane is not the communication link), :meth:`TestHosts.environment` is what every process
of such a run must get, and :func:`remove_stale` removes what a crashed run left (docs/multi-host.md, "Test
hosts"). Runs ``ip`` and ``nft`` (root), imports no ROS code, and raises :class:`NetnsError` naming the failed
command; :func:`netns_unavailable_reason` says why it cannot work here.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import ipaddress
import itertools
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Callable, Iterator, Mapping, Sequence

from pvq_nodes.process.contract import DOMAIN_ID_MAX

__all__ = [
    "NAME_PREFIX",
    "NetnsError",
    "STATE_DIR",
    "TestHosts",
    "dds_port_range",
    "default_tag",
    "netns_unavailable_reason",
    "remove_stale",
]

#: Every namespace, link and state file made here starts with this.
NAME_PREFIX = "pvq-"
#: State files of live runs (a tmpfs: gone at reboot, like the namespaces themselves).
STATE_DIR = Path("/run/pvq-netns")
#: Linux IFNAMSIZ minus the terminating NUL.
IFNAME_MAX = 15
#: A tag is 1..7 of [a-z0-9]: "pvq-" + tag + "-99b" fits IFNAME_MAX.
TAG_PATTERN = re.compile(r"[a-z0-9]{1,7}")
MAX_HOSTS = 100
#: Second octet range of the 10.A.B.0/24 subnets tried (kept off the low 10.0-10.99 that sites tend to use).
SUBNET_OCTET_A = range(100, 250)
COMMAND_TIMEOUT_S = 20.0
#: The nftables table set_loss installs in a host's namespace.
LOSS_TABLE = "pvq_loss"
#: The nftables table set_link(host, False) installs in a host's namespace (removed by set_link(host, True)).
CUT_TABLE = "pvq_cut"
#: RTPS well-known ports (DDSI-RTPS 2.x, 9.6.1.1): port base PB, domain gain DG; a domain's block is DG ports.
RTPS_PORT_BASE = 7400
RTPS_DOMAIN_GAIN = 250
#: Where ip/nft live on Debian; added to PATH when looking for them (non-root PATHs often lack sbin).
_SBIN = ("/usr/sbin", "/sbin")
_NAME_RE = re.compile(r"pvq-([a-z0-9]{1,7})(?:-|$)")
_counter = itertools.count()


class NetnsError(RuntimeError):
    """An ``ip``/``nft`` command failed, or the test hosts cannot be made (message names the command)."""


# ---- commands ---------------------------------------------------------------------------------------------

def _tool(name: str) -> str | None:
    path = os.pathsep.join([os.environ.get("PATH", ""), *_SBIN])
    return shutil.which(name, path=path)


def _run(argv: Sequence[str], stdin: str | None = None) -> str:
    """Run one command; its stdout, or :class:`NetnsError` naming the command, exit status and stderr."""
    tool = _tool(argv[0]) or argv[0]
    try:
        done = subprocess.run([tool, *argv[1:]], input=stdin, capture_output=True, text=True,
                              timeout=COMMAND_TIMEOUT_S, stdin=None if stdin is not None else subprocess.DEVNULL)
    except FileNotFoundError as exc:
        raise NetnsError(f"`{' '.join(argv)}`: {argv[0]} not found ({exc})") from None
    except subprocess.TimeoutExpired:
        raise NetnsError(f"`{' '.join(argv)}` did not finish within {COMMAND_TIMEOUT_S:g} s") from None
    if done.returncode != 0:
        detail = done.stderr.strip() or done.stdout.strip() or "no output"
        where = f" (input: {stdin.strip()!r})" if stdin else ""
        raise NetnsError(f"`{' '.join(argv)}` failed with exit status {done.returncode}: {detail}{where}")
    return done.stdout


def _namespaces() -> list[str]:
    """Names of the named network namespaces (``ip netns list`` prints 'name (id: N)')."""
    return [line.split()[0] for line in _run(["ip", "netns", "list"]).splitlines() if line.strip()]


def _links(netns: str | None = None) -> list[str]:
    """Interface names in the root namespace (or in ``netns``), without the '@peer' suffix."""
    argv = ["ip", "-o", "link", "show"] if netns is None else ["ip", "-n", netns, "-o", "link", "show"]
    names = []
    for line in _run(argv).splitlines():
        parts = line.split(":", 2)
        if len(parts) >= 2:
            names.append(parts[1].strip().split("@")[0])
    return names


def _delete_link(name: str) -> None:
    if name in _links():
        _run(["ip", "link", "del", name])


def _delete_namespace(name: str) -> None:
    if name in _namespaces():
        _run(["ip", "netns", "del", name])


def _root_networks() -> list[ipaddress.IPv4Network]:
    """Every IPv4 network configured in the root namespace (interface addresses and routes)."""
    networks = []
    for line in _run(["ip", "-4", "-o", "addr", "show"]).splitlines():
        match = re.search(r"\binet (\S+)", line)
        if match:
            networks.append(ipaddress.ip_interface(match.group(1)).network)
    for line in _run(["ip", "-4", "route", "show", "table", "all"]).splitlines():
        first = line.split()[0] if line.split() else ""
        if first in ("broadcast", "local", "unicast", "multicast"):
            first = line.split()[1]
        with contextlib.suppress(ValueError):
            if first != "default":
                networks.append(ipaddress.ip_network(first, strict=False))
    return [n for n in networks if not n.is_multicast]


# ---- owners of state files -------------------------------------------------------------------------------

def _process_start_time(pid: int) -> str | None:
    """Start time of process ``pid`` (field 22 of /proc/<pid>/stat), None if there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def _state_path(tag: str) -> Path:
    return STATE_DIR / f"{NAME_PREFIX}{tag}.json"


def _read_state(tag: str) -> dict | None:
    try:
        return json.loads(_state_path(tag).read_text())
    except (OSError, ValueError):
        return None


def _owner_alive(state: dict | None) -> bool:
    if not state:
        return False
    try:
        pid = int(state["pid"])
    except (KeyError, TypeError, ValueError):
        return False
    return _process_start_time(pid) == state.get("start_time")


@contextlib.contextmanager
def _state_lock() -> Iterator[None]:
    """Serialises subnet choice and state files between runs on this machine."""
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    with open(STATE_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _live_subnets() -> list[ipaddress.IPv4Network]:
    subnets = []
    for path in STATE_DIR.glob(f"{NAME_PREFIX}*.json"):
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            state = json.loads(path.read_text())
            if _owner_alive(state) and state.get("subnet"):
                subnets.append(ipaddress.ip_network(state["subnet"]))
    return subnets


def default_tag(pid: int | None = None) -> str:
    """A tag unique on this machine: the pid in base 36 (5 characters) and a per-process counter (2)."""
    def base36(value: int, width: int) -> str:
        digits = "0123456789abcdefghijklmnopqrstuvwxyz"
        out = ""
        for _ in range(width):
            value, rest = divmod(value, 36)
            out = digits[rest] + out
        return out
    return base36(os.getpid() if pid is None else pid, 5) + base36(next(_counter), 2)


# ---- public functions -------------------------------------------------------------------------------------

def dds_port_range(domain_id: int) -> tuple[int, int]:
    """First and last UDP port of DDS domain ``domain_id``'s well-known port block (``7400 + 250 d`` + 0..249).

    :raises ValueError: ``domain_id`` not an integer in 0..232.
    """
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= DOMAIN_ID_MAX:
        raise ValueError(f"DDS domain id must be an integer in 0..{DOMAIN_ID_MAX}, got {domain_id!r}")
    first = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id
    return first, min(first + RTPS_DOMAIN_GAIN - 1, 65535)    # domain 232's block ends past the last port


def netns_unavailable_reason() -> str | None:
    """Why test hosts cannot be made here (not root, no ``ip``, no ``nft``, namespaces refused), or None.

    Tries it: creates a namespace and an nftables table in it, and removes them again.
    """
    if os.geteuid() != 0:
        return f"network namespaces need root (running as uid {os.geteuid()})"
    if _tool("ip") is None:
        return "`ip` not found: install iproute2 (launch_scripts/setup.sh does, as root)"
    if _tool("nft") is None:
        return "`nft` not found: install nftables (launch_scripts/setup.sh does, as root)"
    try:
        with _Probe() as probe:
            probe.check()
    except (NetnsError, OSError) as exc:
        return f"cannot make network namespaces here: {exc}"
    return None


def remove_stale(prefix: str = NAME_PREFIX) -> list[str]:
    """Remove namespaces, links and state files of runs whose owning process is gone; returns what it removed.

    Only names that start with ``prefix`` and follow this module's scheme (``pvq-<tag>...``) are touched; a
    name whose tag has no state file of a live process is stale (state files are written before anything is
    created, so a live run's objects always have one).
    """
    removed: list[str] = []
    errors: list[str] = []

    def stale(name: str) -> bool:
        match = _NAME_RE.match(name)
        return bool(match) and name.startswith(prefix) and not _owner_alive(_read_state(match.group(1)))

    with _state_lock():
        for link in _links():
            if stale(link):
                try:
                    _delete_link(link)
                    removed.append(link)
                except NetnsError as exc:
                    errors.append(str(exc))
        for name in _namespaces():
            if stale(name):
                try:
                    _delete_namespace(name)
                    removed.append(name)
                except NetnsError as exc:
                    errors.append(str(exc))
        for path in STATE_DIR.glob(f"{NAME_PREFIX}*.json"):
            if path.name.startswith(prefix) and stale(path.name[:-len(".json")]):
                path.unlink(missing_ok=True)
                removed.append(str(path))
    if errors:
        raise NetnsError("remove_stale could not remove everything: " + "; ".join(errors))
    return removed


# ---- the test hosts ---------------------------------------------------------------------------------------

class _Undoable:
    """Runs steps and remembers how to undo each, so that :meth:`close` undoes whatever was done."""

    def __init__(self, tag: str) -> None:
        if not isinstance(tag, str) or not TAG_PATTERN.fullmatch(tag):
            raise ValueError(f"netns run tag must be 1..7 characters of [a-z0-9], got {tag!r}")
        self.tag = tag
        self._undo: list[tuple[str, Callable[[], None]]] = []
        self._closed = False

    def _register(self, what: str, undo: Callable[[], None]) -> None:
        self._undo.append((what, undo))

    def _write_state(self, **fields: object) -> None:
        """Write (or update) the state file that marks this run's objects as owned by this process."""
        state = {"pid": os.getpid(), "start_time": _process_start_time(os.getpid()), "tag": self.tag, **fields}
        path = _state_path(self.tag)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(path)

    def _claim(self, **fields: object) -> None:
        """Create the state file (refusing a tag that a live run holds); its removal is the last undo."""
        with _state_lock():
            if _owner_alive(_read_state(self.tag)):
                raise NetnsError(f"netns tag {self.tag!r} is in use by a live run ({_state_path(self.tag)})")
            self._write_state(**fields)
        self._register(f"state file {_state_path(self.tag)}", lambda: _state_path(self.tag).unlink(missing_ok=True))

    def close(self) -> None:
        """Undo every step done, newest first, even after a failure half-way; idempotent.

        :raises NetnsError: some step could not be undone (all others were still tried).
        """
        errors = []
        while self._undo:
            what, undo = self._undo.pop()
            try:
                undo()
            except (NetnsError, OSError) as exc:
                errors.append(f"{what}: {exc}")
        self._closed = True
        if errors:
            raise NetnsError(f"netns {self.tag}: could not remove everything: " + "; ".join(errors))


class _Probe(_Undoable):
    """One namespace with an nftables table in it, made and removed again by :func:`netns_unavailable_reason`."""

    def __init__(self) -> None:
        super().__init__("z" + default_tag()[1:])

    def __enter__(self) -> "_Probe":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def check(self) -> None:
        self._claim(probe=True)
        name = f"{NAME_PREFIX}{self.tag}"
        _run(["ip", "netns", "add", name])
        self._register(f"namespace {name}", lambda: _delete_namespace(name))
        _run(["ip", "netns", "exec", name, _tool("nft") or "nft", "-f", "-"], stdin=f"table inet {LOSS_TABLE} {{ }}\n")


class TestHosts(_Undoable):
    """Hosts in network namespaces on one bridge, for a run whose nodes should talk over a real network.

    ``TestHosts(run_tag, hosts, scada_domain_id=d)``: ``run_tag`` (1..7 of [a-z0-9], None = :func:`default_tag`)
    names everything made (``pvq-<tag>-br``, ``pvq-<tag>-<k>``, ...); ``hosts`` are labels (e.g. node names),
    host ``k`` being ``hosts[k]``; ``scada_domain_id`` is the run's ROS_DOMAIN_ID, the DDS domain whose traffic
    :meth:`set_link` and :meth:`set_loss` act on (None: hosts without faults). Use it as a context manager
    (``__enter__`` creates, ``__exit__`` = :meth:`close` removes everything, also after a failure in
    ``__enter__``), or call :meth:`open` and :meth:`close`.

    :raises ValueError: bad tag, hosts (empty, duplicate, more than 100) or domain id.
    """

    __test__ = False  # not a pytest test class despite its name

    def __init__(self, run_tag: str | None, hosts: Sequence[str], *, scada_domain_id: int | None = None) -> None:
        super().__init__(default_tag() if run_tag is None else run_tag)
        self.scada_ports = None if scada_domain_id is None else dds_port_range(scada_domain_id)
        self.scada_domain_id = scada_domain_id
        hosts = list(hosts)
        if not hosts:
            raise ValueError("TestHosts needs at least one host")
        if len(hosts) > MAX_HOSTS:
            raise ValueError(f"TestHosts supports at most {MAX_HOSTS} hosts, got {len(hosts)}")
        for host in hosts:
            if not isinstance(host, str) or not host:
                raise ValueError(f"TestHosts host names must be non-empty strings, got {host!r}")
        duplicates = sorted({h for h in hosts if hosts.count(h) > 1})
        if duplicates:
            raise ValueError(f"TestHosts host names must be unique, repeated: {duplicates}")
        self.hosts = hosts
        self.bridge = f"{NAME_PREFIX}{self.tag}-br"
        self.subnet: ipaddress.IPv4Network | None = None
        self._opened = False

    # -- names and addresses
    def _index(self, host: str) -> int:
        try:
            return self.hosts.index(host)
        except ValueError:
            raise KeyError(f"{host!r} is not a test host of run {self.tag} (hosts: {self.hosts})") from None

    def namespace(self, host: str) -> str:
        """The network namespace of ``host`` (``pvq-<tag>-<k>``)."""
        return f"{NAME_PREFIX}{self.tag}-{self._index(host)}"

    def host_link(self, host: str) -> str:
        """The veth end inside ``host``'s namespace."""
        return f"{NAME_PREFIX}{self.tag}-{self._index(host)}h"

    def bridge_link(self, host: str) -> str:
        """The veth end on the bridge (root namespace)."""
        return f"{NAME_PREFIX}{self.tag}-{self._index(host)}b"

    def address(self, host: str | None = None) -> str:
        """IPv4 address of ``host``, or of the bridge (the root namespace's side) when ``host`` is None."""
        if self.subnet is None:
            raise NetnsError(f"netns {self.tag}: not open")
        offset = 1 if host is None else self._index(host) + 2
        return str(self.subnet.network_address + offset)

    def names(self) -> list[str]:
        """Every namespace and root-namespace link name this run makes (open or not)."""
        out = [self.bridge]
        for host in self.hosts:
            out += [self.namespace(host), self.bridge_link(host)]
        return out

    # -- what the runner uses
    def argv_prefix(self, host: str) -> list[str]:
        """Prefix of a command that runs it in ``host``'s namespace (``ip netns exec NAME``; same pid, exec)."""
        return [_tool("ip") or "ip", "netns", "exec", self.namespace(host)]

    def environment(self, base: Mapping[str, str] | None = None) -> dict[str, str]:
        """Settings every process of the run needs, in a namespace or not, so DDS crosses the bridge.

        UDPv4 only (Fast DDS' shared memory and data sharing would bypass the namespaces) and subnet-wide
        discovery (multicast; the default LOCALHOST range does not leave a namespace). With ``base``: a copy of
        ``base`` with these applied and ``ROS_LOCALHOST_ONLY``/``ROS_STATIC_PEERS`` removed; else only the settings.
        """
        settings = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
        if base is None:
            return settings
        env = {k: v for k, v in base.items() if k not in ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS")}
        env.update(settings)
        return env

    # -- faults (the SCADA domain's DDS traffic only: docs/multi-host.md, "Test hosts")
    def set_link(self, host: str, up: bool) -> None:
        """Cut ``host``'s SCADA link (``up=False``: no datagram of the SCADA domain passes) or restore it.

        The cut is the nftables table :data:`CUT_TABLE` in the host's namespace: every UDP datagram received or
        sent on its veth whose destination port is in the SCADA domain's block is dropped; the physics
        domain, other domains, ARP and everything else pass. ``up=True`` removes the table.
        """
        self._require_open()
        self._install(host, CUT_TABLE, "" if up else "drop")

    def set_loss(self, host: str, pct: float) -> None:
        """Drop ``pct`` % (0..100, steps of 0.01) of the SCADA domain's datagrams into and out of ``host``.

        The nftables table :data:`LOSS_TABLE`, with :meth:`set_link`'s match; 0 removes it.
        """
        self._require_open()
        try:
            value = float(pct)
        except (TypeError, ValueError):
            raise ValueError(f"loss_pct of host {host!r} must be a number in 0..100, got {pct!r}") from None
        if not 0.0 <= value <= 100.0:
            raise ValueError(f"loss_pct of host {host!r} must be within 0..100, got {pct!r}")
        per_10k = round(value * 100)
        if per_10k >= 10000:  # nft refuses `numgen random mod 10000 < 10000` (out of the range 0..9999)
            verdict = "drop"
        else:
            verdict = f"numgen random mod 10000 < {per_10k} drop" if per_10k > 0 else ""
        self._install(host, LOSS_TABLE, verdict)

    def _install(self, host: str, table: str, verdict: str) -> None:
        """Replace ``table`` in ``host``'s namespace by input and output rules ``<match> <verdict>`` ('': none)."""
        link = self.host_link(host)  # KeyError for a host that is not one of these
        if self.scada_ports is None:
            raise NetnsError(f"netns {self.tag}: link faults need the SCADA domain id "
                             f"(TestHosts(..., scada_domain_id=ROS_DOMAIN_ID)), none was given")
        first, last = self.scada_ports
        script = f"add table inet {table}\ndelete table inet {table}\n"
        if verdict:
            script += (
                f"table inet {table} {{\n"
                f"  chain input {{ type filter hook input priority 0; policy accept;\n"
                f"    iifname \"{link}\" udp dport {first}-{last} {verdict}\n  }}\n"
                f"  chain output {{ type filter hook output priority 0; policy accept;\n"
                f"    oifname \"{link}\" udp dport {first}-{last} {verdict}\n  }}\n"
                f"}}\n")
        _run(["ip", "netns", "exec", self.namespace(host), _tool("nft") or "nft", "-f", "-"], stdin=script)

    def _require_open(self) -> None:
        if not self._opened or self._closed:
            raise NetnsError(f"netns {self.tag}: the test hosts are not open")

    # -- life cycle
    def __enter__(self) -> "TestHosts":
        try:
            return self.open()
        except BaseException as exc:  # Python calls no __exit__ when __enter__ raised: undo here
            try:
                self.close()
            except NetnsError as undo_error:
                exc.add_note(str(undo_error))
            raise

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def open(self) -> "TestHosts":
        """Create the bridge and every host; on failure the steps done so far stay registered for :meth:`close`.

        :raises NetnsError: a command failed (its message names it), or no free subnet.
        """
        if self._opened:
            return self
        for name in self.names():
            if len(name) > IFNAME_MAX:  # cannot happen with a valid tag and <= 100 hosts; kept as a guard
                raise NetnsError(f"interface name {name!r} is longer than {IFNAME_MAX} characters")
        self._opened = True
        if _state_path(self.tag).exists() and not _owner_alive(_read_state(self.tag)):
            remove_stale(f"{NAME_PREFIX}{self.tag}")  # a crashed run of a reused pid left this tag's names
        with _state_lock():
            if _owner_alive(_read_state(self.tag)):
                raise NetnsError(f"netns tag {self.tag!r} is in use by a live run ({_state_path(self.tag)})")
            self.subnet = self._choose_subnet()
            self._write_state(subnet=str(self.subnet), hosts=self.hosts, names=self.names())
        self._register(f"state file {_state_path(self.tag)}", lambda: _state_path(self.tag).unlink(missing_ok=True))
        prefix_len = self.subnet.prefixlen

        _run(["ip", "link", "add", "name", self.bridge, "type", "bridge", "mcast_snooping", "0"])
        self._register(f"bridge {self.bridge}", lambda: _delete_link(self.bridge))
        _run(["ip", "addr", "add", f"{self.address()}/{prefix_len}", "dev", self.bridge])
        _run(["ip", "link", "set", self.bridge, "up"])

        for host in self.hosts:
            netns, inner, outer = self.namespace(host), self.host_link(host), self.bridge_link(host)
            _run(["ip", "netns", "add", netns])
            self._register(f"namespace {netns}", lambda n=netns: _delete_namespace(n))
            _run(["ip", "link", "add", "name", outer, "type", "veth", "peer", "name", inner])
            self._register(f"veth {outer}", lambda o=outer: _delete_link(o))
            _run(["ip", "link", "set", inner, "netns", netns])
            _run(["ip", "link", "set", outer, "master", self.bridge])
            _run(["ip", "link", "set", outer, "up"])
            _run(["ip", "-n", netns, "link", "set", "lo", "up"])
            _run(["ip", "-n", netns, "addr", "add", f"{self.address(host)}/{prefix_len}", "dev", inner])
            _run(["ip", "-n", netns, "link", "set", inner, "up"])
            _run(["ip", "-n", netns, "route", "add", "224.0.0.0/4", "dev", inner])
            # No default route: the root namespace also announces its other addresses (eth0 ...) as DDS locators;
            # were they reachable, Fast DDS would send every sample once per address, and set_loss would drop
            # only the share that loses all copies (0.3 ** 2 = 9 % measured instead of 30 %).
        return self

    def _choose_subnet(self) -> ipaddress.IPv4Network:
        """A 10.A.B.0/24 derived from the tag that overlaps no network here nor of another live run."""
        taken = _root_networks() + _live_subnets()
        seed = int.from_bytes(hashlib.sha256(self.tag.encode()).digest()[:4], "big")
        count = len(SUBNET_OCTET_A) * 256
        for step in range(count):
            index = (seed + step) % count
            a, b = SUBNET_OCTET_A[index // 256], index % 256
            candidate = ipaddress.ip_network(f"10.{a}.{b}.0/24")
            if not any(candidate.overlaps(other) for other in taken):
                return candidate
        raise NetnsError("no free 10.A.B.0/24 subnet for the test hosts (all overlap configured networks)")

    def remaining(self) -> list[str]:
        """Names of this run that still exist (namespaces and root-namespace links); [] after a clean close."""
        present = set(_namespaces()) | set(_links())
        return [name for name in self.names() if name in present]
