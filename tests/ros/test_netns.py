"""Test hosts in network namespaces (pvq_nodes.launch.netns): clean-up, and real DDS faults across them.

Needs root, ``ip`` and ``nft`` (skipped with the reason otherwise). The DDS tests run a small rclpy process
(tests/ros/netns_peer.py) in a host's namespace (``ip netns exec``) that publishes a counter on ``/netns/up``
and echoes what it receives on ``/netns/down`` to ``/netns/echo``, on two DDS domains at once: the SCADA
domain A (the hosts' ``scada_domain_id``) and B = ``physics_domain_id(A)``, as a pvq node does. The other end
is a second such process in the root namespace. Both use :meth:`TestHosts.environment` (UDPv4 only, subnet
discovery) and pvq's DDS profile, so every sample crosses the veth and the bridge. A cut or a loss must act on
domain A only.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pvq_nodes.launch import netns
from pvq_nodes.launch.netns import NetnsError, TestHosts
from pvq_nodes.process.contract import physics_domain_id

UNAVAILABLE = netns.netns_unavailable_reason()
pytestmark = [pytest.mark.netns,
              pytest.mark.skipif(UNAVAILABLE is not None, reason=f"netns test hosts unavailable: {UNAVAILABLE}")]

REPO = Path(__file__).resolve().parents[2]
PEER = Path(__file__).resolve().parent / "netns_peer.py"
DISCOVERY_TIMEOUT_S = 20.0
PERIOD_S = 0.01  # 100 Hz: enough samples for a loss estimate within a few seconds
#: Share of BEST_EFFORT samples a link without loss may still lose: up to 5 % measured on both domains alike
#: (the physics domain too, which no rule touches) when the 2-core machine is busy with parallel sessions.
NOISE_LOSS = 0.10


def _state_files(tag: str) -> list[Path]:
    return sorted(netns.STATE_DIR.glob(f"pvq-{tag}*"))


# ---- clean-up ---------------------------------------------------------------------------------------------

def test_close_removes_everything_also_when_the_body_raised() -> None:
    hosts = TestHosts(None, ["inverter_bus5", "meter_bus3"])
    with pytest.raises(RuntimeError, match="body failed"):
        with hosts:
            assert sorted(hosts.remaining()) == sorted(hosts.names())
            assert _state_files(hosts.tag)
            out = subprocess.run(hosts.argv_prefix("meter_bus3") + ["ip", "-4", "-o", "addr", "show"],
                                 capture_output=True, text=True, check=True).stdout
            assert hosts.address("meter_bus3") in out and hosts.address("inverter_bus5") not in out
            raise RuntimeError("body failed")
    assert hosts.remaining() == []
    assert _state_files(hosts.tag) == []


def test_failure_inside_open_names_the_command_and_leaves_nothing() -> None:
    hosts = TestHosts(None, ["a", "b"])
    blocker = hosts.bridge_link("b")  # occupy host b's veth name: its `ip link add` fails after a's was made
    subprocess.run(["ip", "link", "add", blocker, "type", "bridge"], check=True)
    try:
        with pytest.raises(NetnsError, match=rf"ip link add name {blocker} type veth.*exists"):
            with hosts:
                pass
        assert hosts.remaining() == [blocker]  # only what the test itself made
        assert _state_files(hosts.tag) == []
    finally:
        subprocess.run(["ip", "link", "del", blocker], check=False)


def test_bad_arguments_are_rejected_with_the_value() -> None:
    with pytest.raises(ValueError, match="'Bad-Tag'"):
        TestHosts("Bad-Tag", ["a"])
    with pytest.raises(ValueError, match=r"repeated: \['a'\]"):
        TestHosts(None, ["a", "a"])
    with pytest.raises(ValueError, match="0..232, got 233"):
        TestHosts(None, ["a"], scada_domain_id=233)
    with TestHosts(None, ["a"], scada_domain_id=42) as hosts:
        with pytest.raises(ValueError, match="within 0..100, got 130"):
            hosts.set_loss("a", 130)
        with pytest.raises(KeyError, match="'b' is not a test host"):
            hosts.set_link("b", False)
    with TestHosts(None, ["a"]) as hosts:
        with pytest.raises(NetnsError, match="need the SCADA domain id"):
            hosts.set_link("a", False)


def test_cut_and_loss_rules_match_the_scada_domains_port_block() -> None:
    assert netns.dds_port_range(0) == (7400, 7649) and netns.dds_port_range(42) == (17900, 18149)
    with TestHosts(None, ["a"], scada_domain_id=42) as hosts:
        def ruleset() -> str:
            return subprocess.run(hosts.argv_prefix("a") + ["nft", "list", "ruleset"], capture_output=True,
                                  text=True, check=True).stdout
        link = hosts.host_link("a")
        hosts.set_link("a", False)
        hosts.set_loss("a", 12.5)
        rules = ruleset()
        assert f'iifname "{link}" udp dport 17900-18149 drop' in rules
        assert f'oifname "{link}" udp dport 17900-18149 drop' in rules
        assert f'iifname "{link}" udp dport 17900-18149 numgen random mod 10000 < 1250 drop' in rules
        assert f'oifname "{link}" udp dport 17900-18149 numgen random mod 10000 < 1250 drop' in rules
        hosts.set_link("a", False)  # again: replaced, not doubled
        assert ruleset().count("udp dport 17900-18149 drop") == 2
        hosts.set_link("a", True)
        hosts.set_link("a", True)
        hosts.set_loss("a", 0)
        assert ruleset().strip() == ""


def test_remove_stale_removes_a_dead_runs_leftovers_only() -> None:
    script = ("import os, sys, json; from pvq_nodes.launch.netns import TestHosts\n"
              "h = TestHosts(None, ['x', 'y']).open(); print(json.dumps([h.tag, h.names()]), flush=True)\n"
              "os._exit(0)  # dies without close(), like a crashed launcher\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    dead_tag, dead_names = json.loads(done.stdout.strip().splitlines()[-1])
    with TestHosts(None, ["live"]) as live:
        present = set(subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout.split())
        assert any(name.startswith(dead_names[0]) for name in present)
        removed = netns.remove_stale()
        assert set(dead_names) <= set(removed)
        assert sorted(live.remaining()) == sorted(live.names())  # a live run is kept
        assert _state_files(live.tag)
    assert _state_files(dead_tag) == []
    leftovers = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert f"pvq-{dead_tag}" not in leftovers


# ---- DDS across the namespaces, on the SCADA domain and the physics domain ------------------------------------

class RootEnd:
    """Reads what the root-namespace peer received: (monotonic_s, value) per stream ``(topic, domain)``.

    A process of its own, not an in-process node: Fast DDS takes the network interfaces of a process once, at
    its first participant, so a node made in the pytest process would not see the bridges of later tests.
    """

    def __init__(self, stdout_path: Path) -> None:
        self.path = stdout_path
        self._offset = 0
        self._samples: dict[tuple[str, int], list[tuple[float, int]]] = {}

    def _read(self) -> None:
        with self.path.open("rb") as stream:
            stream.seek(self._offset)
            chunk = stream.read()
        complete = chunk[:chunk.rfind(b"\n") + 1]
        self._offset += len(complete)
        for line in complete.decode(errors="replace").splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[0] in ("up", "echo"):
                self._samples.setdefault((parts[0], int(parts[1])), []).append((float(parts[2]), int(parts[3])))

    def samples(self, topic: str, domain: int) -> list[tuple[float, int]]:
        self._read()
        return list(self._samples.get((topic, domain), []))

    def count(self, topic: str, domain: int) -> int:
        return len(self.samples(topic, domain))

    def values_after(self, topic: str, domain: int, start_s: float) -> list[int]:
        return [value for stamp, value in self.samples(topic, domain) if stamp >= start_s]


def _start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with log.open("wb") as out:
        return subprocess.Popen(argv, env=env, cwd=str(REPO), stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def _stop(process: subprocess.Popen) -> None:
    """SIGINT, SIGKILL after 10 s; reaped."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)


@pytest.fixture
def network(ros_domain: dict[str, str], tmp_path: Path, wait_until):
    """A test host 'h' and the root end, both on domains A (SCADA) and B (physics); yields (hosts, root_end,
    host_process, A, B) once samples flow both ways on both domains."""
    scada = int(ros_domain["ROS_DOMAIN_ID"])
    physics = physics_domain_id(scada)
    with TestHosts(None, ["h"], scada_domain_id=scada) as hosts:
        env = hosts.environment(ros_domain)
        domains = f"{scada},{physics}"
        host = _start(hosts.argv_prefix("h") + [sys.executable, str(PEER), "host", str(PERIOD_S), domains], env,
                      tmp_path / "host.log")
        root = _start([sys.executable, str(PEER), "root", str(PERIOD_S), domains], env, tmp_path / "root.log")
        root_end = RootEnd(tmp_path / "root.log")
        try:
            wait_until(lambda: all(root_end.count(topic, d) > 10 for topic in ("up", "echo") for d in (scada, physics)),
                       DISCOVERY_TIMEOUT_S, "samples both ways between the namespace and the root, on both domains")
            yield hosts, root_end, host, scada, physics
        finally:
            _stop(root)
            _stop(host)
    assert hosts.remaining() == [] and _state_files(hosts.tag) == []


def _nft_tables(hosts: TestHosts, host: str) -> str:
    return subprocess.run(hosts.argv_prefix(host) + ["nft", "list", "tables"], capture_output=True, text=True,
                          check=True).stdout


@pytest.mark.ros
def test_link_cut_stops_the_scada_domain_only_and_up_resumes_it(network, wait_until, record_property) -> None:
    hosts, root_end, host, scada, physics = network
    # the process in the namespace is the one started (ip netns exec execs, keeping the pid)
    assert Path(f"/proc/{host.pid}/cmdline").read_bytes().split(b"\0")[0] == sys.executable.encode()
    hosts.set_link("h", False)
    down_s = time.monotonic()
    assert f"table inet {netns.CUT_TABLE}" in _nft_tables(hosts, "h")
    veth = Path(f"/sys/class/net/{hosts.bridge_link('h')}/operstate").read_text().strip()
    assert veth == "up"  # the cable stays in: only the SCADA domain's ports are cut
    # watch a window of 100 periods: nothing of domain A may arrive in either direction (after in-flight
    # samples), while domain B goes on both ways
    physics_before = {topic: root_end.count(topic, physics) for topic in ("up", "echo")}
    wait_until(lambda: time.monotonic() > down_s + 100 * PERIOD_S + 0.2, 5.0, "the outage window")
    assert root_end.values_after("up", scada, down_s + 0.2) == []
    assert root_end.values_after("echo", scada, down_s + 0.2) == []
    for topic in ("up", "echo"):
        got = len(root_end.values_after(topic, physics, down_s + 0.2))
        assert got > 50, f"physics domain {topic}: {got} samples in 100 periods of the cut"
        assert root_end.count(topic, physics) > physics_before[topic]
    before_up = root_end.count("up", scada)
    hosts.set_link("h", True)
    up_s = time.monotonic()
    assert f"table inet {netns.CUT_TABLE}" not in _nft_tables(hosts, "h")
    wait_until(lambda: root_end.count("up", scada) > before_up and root_end.values_after("echo", scada, up_s),
               DISCOVERY_TIMEOUT_S, "delivery on the SCADA domain to resume after link up")
    resumed_s = max(root_end.samples("up", scada)[before_up][0],
                    next(t for t, _ in root_end.samples("echo", scada) if t >= up_s)) - up_s
    record_property("resumed_after_link_up_s", round(resumed_s, 3))
    print(f"SCADA domain delivery resumed {resumed_s:.3f} s after link up")
    assert host.poll() is None


@pytest.mark.ros
def test_loss_drops_that_share_of_the_scada_domain_only(network, wait_until, record_property) -> None:
    hosts, root_end, _, scada, physics = network

    def loss_over(samples: int) -> dict[int, tuple[float, float]]:
        """Per domain: share of /netns/up counter values missed, and of /netns/echo, over ``samples`` periods."""
        start_s = time.monotonic()
        first = {d: wait_until(lambda d=d: root_end.values_after("up", d, start_s), 5.0, f"a sample on {d}")[0]
                 for d in (scada, physics)}
        out = {}
        for d in (scada, physics):
            wait_until(lambda d=d: any(v >= first[d] + samples for v in root_end.values_after("up", d, start_s)),
                       10.0 + samples * PERIOD_S * 3, f"{samples} periods of samples on domain {d}")
            got = {v for v in root_end.values_after("up", d, start_s) if first[d] <= v < first[d] + samples}
            echo = root_end.values_after("echo", d, start_s + 0.1)
            echo_span = max(echo) - min(echo) + 1 if echo else 1
            out[d] = (1 - len(got) / samples, 1 - len(set(echo)) / echo_span)
        return out

    clean = loss_over(200)
    assert all(up < NOISE_LOSS and echo < NOISE_LOSS for up, echo in clean.values()), clean
    hosts.set_loss("h", 30)
    lossy = loss_over(400)
    (lossy_up, lossy_echo), (physics_up, physics_echo) = lossy[scada], lossy[physics]
    record_property("loss_up", round(lossy_up, 3))
    record_property("loss_echo", round(lossy_echo, 3))
    record_property("physics_loss_up", round(physics_up, 3))
    print(f"loss at 30 %: SCADA uplink {lossy_up:.3f}, round trip {lossy_echo:.3f} (expected 0.30 and 0.51); "
          f"physics uplink {physics_up:.3f}, round trip {physics_echo:.3f} (expected 0)")
    assert 0.18 <= lossy_up <= 0.42  # binomial sd 2.3 % at 400 samples; the margin covers CPU noise
    assert 0.36 <= lossy_echo <= 0.66  # in and out each: 1 - 0.7 ** 2 = 0.51
    assert physics_up < NOISE_LOSS and physics_echo < NOISE_LOSS

    # 100 %: the SCADA domain stops as under a cut, the physics domain goes on
    hosts.set_loss("h", 100)
    full_s = time.monotonic()
    wait_until(lambda: time.monotonic() > full_s + 100 * PERIOD_S + 0.2, 5.0, "the 100 % loss window")
    assert root_end.values_after("up", scada, full_s + 0.2) == []
    assert root_end.values_after("echo", scada, full_s + 0.2) == []
    assert len(root_end.values_after("up", physics, full_s + 0.2)) > 50
    assert len(root_end.values_after("echo", physics, full_s + 0.2)) > 50

    hosts.set_loss("h", 0)
    assert f"table inet {netns.LOSS_TABLE}" not in _nft_tables(hosts, "h")
    restored = loss_over(200)
    assert restored[scada][0] < NOISE_LOSS and restored[physics][0] < NOISE_LOSS, restored
