"""Authenticated commands over real DDS: a rogue node on the real command topics is refused (issue 6).

* An ``inverter_node`` process with ``require_auth`` and a keystore made by ``pvq keys create``. This test
  plays the clock and the dispatcher (it signs every command with the keystore); a separate **rogue** process
  listens on the real ``/inverter/bus<N>/q_cmd`` topics (so it holds genuine commands, captured from the wire)
  and publishes on bus 3's: an untagged command, one tagged with a key of its own, a captured one with its
  Q changed, one signed with the device's key for another run's session (a command recorded in an earlier
  run), one signed for this session but issued 100 s ahead of the inverter's clock (from the future), a
  captured one re-sent at once (replay), an older captured one (out of order), the oldest one after its
  validity (expired) and a genuine command of bus 5 (another bus). The inverter and the bench's dispatcher
  share this run's ``auth_session``. It sends one at a time and waits
  for the inverter's telemetry to count the refusal before the next. Every one must be refused with its
  reason, the plant must keep following the legitimate commands only, and when those stop it must revert to
  its fallback as usual.
* A ``feeder_solver_node`` process with a keystore and a session: forged, untagged, other-session, expired and
  future setpoints are refused and counted in ``FeederState``, signed ones applied, ordering by
  ``(issue_time, sequence)``.
* In-process: the dispatcher signs what it publishes; nodes refuse keystores without their key.
* A whole ``pvq run variable_load --keys FILE`` (slow): every command in the bag verifies with the run's session
  keys (and not with the long-term keys), none refused.

Every wait has a timeout; nothing is synchronised by a fixed sleep; each test has its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Time as TimeMsg
from pvq_msgs.msg import FeederState, InverterTelemetry, ReactivePowerCommand, VoltageSetpoint
from rclpy.executors import SingleThreadedExecutor

from pvq_nodes.core.auth import CommandSigner, CommandVerifier, create_keystore, device_names, load_keystore
from pvq_nodes.core.command_gate import Command, Setpoint
from pvq_nodes.ros import topics
from pvq_nodes.ros.command_wire import command_from_msg, command_msg, setpoint_from_msg, setpoint_msg
from pvq_nodes.ros.node_main import NodeConfigError
from pvq_nodes.ros.qos import COMMAND_QOS, STATE_QOS, TELEMETRY_QOS, with_deadline
from tests.ros.bench_node import BenchNode, TimeWriter

pytestmark = pytest.mark.ros

BUS, OTHER_BUS = 3, 5
S_MVA = 0.5
NODE = topics.inverter_node_name(BUS)
PERIOD_S = 0.25
VALID_FOR_S = 1.0
REVERSION_S = 0.5
CLOCK_STEP_S = 0.005
LEASE_S = 1.0
WRITER_QOS = with_deadline(COMMAND_QOS, PERIOD_S, LEASE_S)      # what a dispatcher offers
STARTUP_TIMEOUT_S = 45.0
ROGUE_Q_MVAR = -0.4
NS = 1_000_000_000
T = InverterTelemetry
SESSION = "5e" * 16               # this run's session id (pvq run draws one per run)
EARLIER_SESSION = "ea" * 16       # an earlier run's
FUTURE_AHEAD_S = 100.0


def future_ahead_s(reason: str) -> float:
    """How far ahead of the receiver's clock a 'from the future' refusal says the message was issued: the
    sender's time plus FUTURE_AHEAD_S, against the receiver's, which may be a clock step apart (99.995 s seen)."""
    match = re.match(r"from the future: issued (\S+) s after", reason)
    assert match, reason
    return float(match.group(1))

#: the rogue's attacks, in order, and what the inverter's last_rejection must start with
ATTACKS = [
    ("untagged", "authentication failed: unauthenticated"),
    ("wrong_key", "authentication failed: forged"),
    ("tampered", "authentication failed: forged"),
    ("other_session", "authentication failed: forged: HMAC mismatch (or signed for another run/session)"),
    ("future", "from the future: issued "),      # how far ahead: future_ahead_s(), checked separately
    ("replay", "replay"),
    ("out_of_order", "out of order"),
    ("expired", "expired"),
    ("other_bus", f"target_bus {OTHER_BUS} is not this inverter's bus {BUS}"),
]


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec / NS


def time_msg(t_s: float) -> TimeMsg:
    t_ns = int(round(t_s * NS))
    return TimeMsg(sec=t_ns // NS, nanosec=t_ns % NS)


def legit_q_mvar(bus: int, sequence: int) -> float:
    """The legitimate command of each dispatch: bus 3 rises slowly (so an older one is recognisable), bus 5 is
    negative (so it is never mistaken for one of bus 3's)."""
    return 0.05 + 0.005 * sequence if bus == BUS else -0.2 - 0.001 * sequence


class Bench(BenchNode):
    """This test's node: the sim clock at wall pace, a signing dispatcher for buses 3 and 5, telemetry log."""

    def __init__(self, domain_id: int, keystore_path: Path) -> None:
        super().__init__("auth_bench", domain_id, start_parameter_services=False)
        session_keys = load_keystore(keystore_path).for_session(SESSION)
        self.signer = CommandSigner(session_keys)
        self.telemetry: list[InverterTelemetry] = []
        self.node.create_subscription(InverterTelemetry, topics.inverter_telemetry(BUS), self.telemetry.append,
                                      TELEMETRY_QOS)
        self.time = TimeWriter(self.node, session_keys)
        self.command_pubs = {bus: self.node.create_publisher(ReactivePowerCommand, topics.inverter_command(bus),
                                                             WRITER_QOS) for bus in (BUS, OTHER_BUS)}
        self._t0_wall: float | None = None
        self.sim_s = 0.0
        self.streaming = False
        self.sequence = 0
        self.sent: list[ReactivePowerCommand] = []          # bus 3's legitimate commands
        self._next_dispatch_s = PERIOD_S
        self.node.create_timer(CLOCK_STEP_S, self._tick)

    def start(self) -> None:
        self._t0_wall = time.monotonic()
        self.streaming = True

    def _tick(self) -> None:
        if self._t0_wall is None:
            return
        self.sim_s = int((time.monotonic() - self._t0_wall) / CLOCK_STEP_S) * CLOCK_STEP_S
        self.time.publish(self.sim_s)
        if self.streaming and self.sim_s >= self._next_dispatch_s:
            self._next_dispatch_s += PERIOD_S
            self.sequence += 1
            for bus, pub in self.command_pubs.items():
                now_ns = int(round(self.sim_s * NS))
                msg = command_msg(self.signer.sign_command(Command(
                    target_bus=bus, q_mvar=legit_q_mvar(bus, self.sequence), sequence=self.sequence,
                    issue_time_ns=now_ns, valid_for_s=VALID_FOR_S, dispatch_id=self.sequence, stamp_ns=now_ns,
                    frame_id="auth_bench")))
                pub.publish(msg)
                if bus == BUS:
                    self.sent.append(msg)

    def state(self) -> str:
        last = self.telemetry[-1] if self.telemetry else None
        return f" (sim {self.sim_s:.3f} s; last telemetry: {last})"


ROGUE = r'''
"""A rogue node: captures commands from the real topics and publishes attacks on bus BUS's, one at a time.

argv[1] is JSON: bus, other_bus, q_mvar (of its own commands), deadline_s, lease_s, attack_timeout_s, attacks
(names, in order), keystore, session (this run's), earlier_session, future_ahead_s. After each attack it waits until the inverter's telemetry counts one more refusal and
prints REFUSED <json> (or NOT_REFUSED <json> after attack_timeout_s), then DONE."""
import json, secrets, sys, time
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from pvq_msgs.msg import InverterTelemetry, ReactivePowerCommand
from pvq_nodes.core.auth import command_tag, inverter_device, load_keystore
from pvq_nodes.ros import topics
from pvq_nodes.ros.qos import COMMAND_QOS, TELEMETRY_QOS, with_deadline

spec = json.loads(sys.argv[1])
BUS, OTHER = spec["bus"], spec["other_bus"]
NS = 1_000_000_000
rclpy.init()
node = Node("rogue", parameter_overrides=[Parameter("use_sim_time", value=True)])
executor = SingleThreadedExecutor()
executor.add_node(node)
pub = node.create_publisher(ReactivePowerCommand, topics.inverter_command(BUS),
                            with_deadline(COMMAND_QOS, spec["deadline_s"], spec["lease_s"]))
captured = {BUS: [], OTHER: []}
seen = set()
telemetry = {"rejected": None, "last_rejection": "", "mode": None}

def key(msg):
    return (msg.target_bus, msg.issue_time.sec * NS + msg.issue_time.nanosec, msg.sequence)

def on_command(bus, msg):
    if msg.header.frame_id == "rogue" or key(msg) in seen:      # our own publications, our own replays
        return
    seen.add(key(msg))
    captured[bus].append(msg)

def on_telemetry(msg):
    telemetry.update(rejected=msg.commands_rejected, last_rejection=msg.last_rejection, mode=msg.control_mode)

for bus in (BUS, OTHER):
    node.create_subscription(ReactivePowerCommand, topics.inverter_command(bus),
                             lambda msg, bus=bus: on_command(bus, msg), COMMAND_QOS)
node.create_subscription(InverterTelemetry, topics.inverter_telemetry(BUS), on_telemetry, TELEMETRY_QOS)

def now_s():
    return node.get_clock().now().nanoseconds / NS

def issue_s(msg):
    return msg.issue_time.sec + msg.issue_time.nanosec / NS

def spin_until(condition, timeout_s):
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=0.005)
    return True

def session_key(session):
    return load_keystore(spec["keystore"]).for_session(session).key(inverter_device(BUS))

def fresh(tag_key, ahead_s=0.0):
    """A well-formed command of our own: newest sequence, issued now (+ ahead_s), valid; tagged with tag_key or
    not."""
    latest = captured[BUS][-1]
    issue_ns = node.get_clock().now().nanoseconds + int(ahead_s * NS)
    msg = ReactivePowerCommand(target_bus=BUS, q_mvar=spec["q_mvar"], sequence=latest.sequence + 1000,
                               valid_for_s=latest.valid_for_s, dispatch_id=latest.dispatch_id + 1000)
    msg.issue_time.sec, msg.issue_time.nanosec = divmod(issue_ns, NS)
    msg.header.stamp = msg.issue_time
    msg.header.frame_id = "rogue"
    if tag_key is not None:
        msg.auth_tag = command_tag(tag_key, target_bus=msg.target_bus, q_mvar=msg.q_mvar, sequence=msg.sequence,
                                   issue_sec=msg.issue_time.sec, issue_nanosec=msg.issue_time.nanosec,
                                   valid_for_s=msg.valid_for_s, dispatch_id=msg.dispatch_id)
    return msg

def next_capture():
    """The next genuine command of BUS, at once on its arrival (for the replay and the reordering)."""
    count = len(captured[BUS])
    if not spin_until(lambda: len(captured[BUS]) > count, 5.0):
        raise SystemExit("ROGUE: no further genuine command captured")

def attack(name):
    if name == "untagged":
        return fresh(None)
    if name == "wrong_key":
        return fresh(secrets.token_bytes(32))
    if name == "tampered":
        genuine = captured[BUS][-1]
        msg = ReactivePowerCommand(target_bus=genuine.target_bus, q_mvar=spec["q_mvar"], sequence=genuine.sequence,
                                   issue_time=genuine.issue_time, valid_for_s=genuine.valid_for_s,
                                   dispatch_id=genuine.dispatch_id, auth_tag=genuine.auth_tag)
        msg.header.stamp = genuine.header.stamp
        msg.header.frame_id = "rogue"
        return msg
    if name == "other_session":     # recorded in an earlier run: the device's key, that run's session
        return fresh(session_key(spec["earlier_session"]))
    if name == "future":            # authentic in this session, issued far ahead of the inverter's clock
        return fresh(session_key(spec["session"]), ahead_s=spec["future_ahead_s"])
    if name == "replay":
        next_capture()
        return captured[BUS][-1]
    if name == "out_of_order":
        # two behind the newest the rogue heard: the inverter may not have taken that newest one yet (seen in
        # CI: the one behind it was then the inverter's latest, refused as a replay, not as out of order)
        next_capture()
        return captured[BUS][-3]
    if name == "expired":
        oldest = captured[BUS][0]
        assert now_s() > issue_s(oldest) + oldest.valid_for_s, "not expired yet"
        return oldest
    if name == "other_bus":
        return captured[OTHER][-1]
    raise ValueError(name)

try:
    # enough genuine commands: the oldest expired, one of the other bus; the inverter dispatched
    ready = spin_until(lambda: len(captured[BUS]) >= 3 and captured[OTHER] and telemetry["rejected"] is not None
                       and telemetry["mode"] == InverterTelemetry.MODE_DISPATCHED
                       and now_s() > issue_s(captured[BUS][0]) + captured[BUS][0].valid_for_s + 0.1, 60.0)
    print(f"READY {ready} captured {len(captured[BUS])}", flush=True)
    if not ready:
        raise SystemExit("ROGUE: no genuine commands to work with")
    for name in spec["attacks"]:
        before = telemetry["rejected"]
        msg = attack(name)
        sent_at_s = now_s()
        pub.publish(msg)
        refused = spin_until(lambda: telemetry["rejected"] > before, spec["attack_timeout_s"])
        record = {"attack": name, "rejected": telemetry["rejected"], "last_rejection": telemetry["last_rejection"],
                  "q_mvar": msg.q_mvar, "sequence": msg.sequence, "issue_s": issue_s(msg),
                  "valid_for_s": msg.valid_for_s, "sent_at_s": sent_at_s,
                  "latest_genuine_sequence": captured[BUS][-1].sequence}
        print(("REFUSED " if refused else "NOT_REFUSED ") + json.dumps(record), flush=True)
    print("DONE", flush=True)
    executor.spin()
except (KeyboardInterrupt, ExternalShutdownException):
    pass
'''


def start_rogue(processes, keystore: Path):
    spec = {"bus": BUS, "other_bus": OTHER_BUS, "q_mvar": ROGUE_Q_MVAR, "deadline_s": PERIOD_S, "lease_s": LEASE_S,
            "attack_timeout_s": 5.0, "attacks": [name for name, _ in ATTACKS], "keystore": str(keystore),
            "session": SESSION, "earlier_session": EARLIER_SESSION, "future_ahead_s": FUTURE_AHEAD_S}
    return processes.python("-c", ROGUE, json.dumps(spec), name="rogue")


def start_inverter(processes, tmp_path: Path, keystore: Path):
    params = {"use_sim_time": True, "bus": BUS, "s_rating_mva": S_MVA, "p_rated_mw": 0.45, "model": "reduced",
              "response_time_s": 0.02, "telemetry_period_s": 0.02, "irradiance_w_m2": [200.0],
              "command_deadline_s": 1.0, "liveliness_lease_s": LEASE_S, "fallback_mode": "unity",
              "reversion_timeout_s": REVERSION_S, "ramp_time_s": 0.1, "keystore": str(keystore),
              "require_auth": True, "auth_session": SESSION}
    params_file = tmp_path / "inverter.yaml"
    params_file.write_text(yaml.safe_dump({NODE: {"ros__parameters": params}}))
    return processes.python("-m", "pvq_nodes.nodes.inverter_node", "--ros-args", "--params-file", str(params_file),
                            "-r", f"__node:={NODE}", name="inverter")


def rogue_records(rogue) -> list[tuple[str, dict]]:
    out = []
    for line in rogue.stdout.splitlines():
        word, _, rest = line.partition(" ")
        if word in ("REFUSED", "NOT_REFUSED"):
            out.append((word, json.loads(rest)))
    return out


def test_rogue_commands_are_all_refused_and_the_inverter_falls_back_as_usual(processes, tmp_path, ros_domain):
    keystore = tmp_path / "variable_load.keys.json"
    made = processes.run_pvq("keys", "create", "variable_load", "--out", str(keystore))
    assert made.returncode == 0, made.stderr
    inverter = start_inverter(processes, tmp_path, keystore)
    rogue = start_rogue(processes, keystore)
    bench = Bench(int(ros_domain["ROS_DOMAIN_ID"]), keystore)
    try:
        def matched() -> bool:
            writers = [i.node_name for i in bench.node.get_publishers_info_by_topic(topics.inverter_command(BUS))]
            # the rogue reads /clock, the keyed inverter the time beacons
            return (bench.time.clock_pub.get_subscription_count() >= 1
                    and bench.time.beacon_pub.get_subscription_count() >= 1 and "rogue" in writers
                    and bench.command_pubs[BUS].get_subscription_count() >= 2
                    and bench.node.count_publishers(topics.inverter_telemetry(BUS)) >= 1)
        bench.spin_until(matched, STARTUP_TIMEOUT_S, "the inverter and the rogue to match", [inverter, rogue])
        bench.start()
        bench.spin_until(lambda: bench.telemetry and bench.telemetry[-1].control_mode == T.MODE_DISPATCHED, 15.0,
                         "the signed commands to be followed", [inverter, rogue])
        assert bench.telemetry[-1].commands_rejected == 0

        bench.spin_until(lambda: "DONE" in rogue.stdout, 60.0, "the rogue's attacks", [inverter, rogue])
        records = rogue_records(rogue)
        assert [(word, r["attack"]) for word, r in records] == [("REFUSED", name) for name, _ in ATTACKS], \
            rogue.stdout
        for k, ((name, expected), (_, record)) in enumerate(zip(ATTACKS, records), start=1):
            assert record["rejected"] == k, (name, record)
            assert record["last_rejection"].startswith(expected), (name, record)
            if name == "future":
                assert future_ahead_s(record["last_rejection"]) == pytest.approx(FUTURE_AHEAD_S, abs=0.5), record
        # what the rogue sent: its reordered command was older than its replay but still valid, its expired one
        # was past its validity, its own commands were the newest of all
        by_name = {r["attack"]: r for _, r in records}
        assert by_name["replay"]["sequence"] == by_name["replay"]["latest_genuine_sequence"]
        assert by_name["out_of_order"]["sequence"] < by_name["out_of_order"]["latest_genuine_sequence"]
        assert by_name["out_of_order"]["sent_at_s"] < by_name["out_of_order"]["issue_s"] + VALID_FOR_S
        assert by_name["expired"]["sent_at_s"] > by_name["expired"]["issue_s"] + VALID_FOR_S
        assert by_name["untagged"]["sequence"] > 1000 and by_name["untagged"]["q_mvar"] == ROGUE_Q_MVAR
        # the other run's command was issued now (so only its session refused it), the future one 100 s ahead
        assert abs(by_name["other_session"]["issue_s"] - by_name["other_session"]["sent_at_s"]) < 0.5
        assert by_name["future"]["issue_s"] - by_name["future"]["sent_at_s"] == pytest.approx(FUTURE_AHEAD_S,
                                                                                               abs=0.5)

        # the legitimate stream goes on being followed after the attacks
        done_at_s = bench.sim_s
        bench.spin_until(lambda: stamp_s(bench.telemetry[-1]) > done_at_s + PERIOD_S + 0.05, 10.0,
                         "telemetry after the attacks", [inverter])
        after = bench.telemetry[-1]
        assert after.control_mode == T.MODE_DISPATCHED
        assert after.q_cmd_received_mvar == pytest.approx(bench.sent[-1].q_mvar, abs=1e-12) or \
            after.q_cmd_received_mvar == pytest.approx(bench.sent[-2].q_mvar, abs=1e-12)

        # the legitimate commands stop: the inverter reverts to its fallback (unity) as usual
        bench.streaming = False
        last_issue_s = stamp_s(bench.sent[-1])
        bench.spin_until(lambda: bench.telemetry[-1].control_mode == T.MODE_UNITY_PF, 10.0, "the unity fallback",
                         [inverter])
        bench.spin_until(lambda: bench.telemetry[-1].q_cmd_mvar == 0.0, 10.0, "Q ramped to 0", [inverter])
        unity = [m for m in bench.telemetry if m.control_mode == T.MODE_UNITY_PF]
        assert stamp_s(unity[0]) > last_issue_s + REVERSION_S - 1e-6
    finally:
        bench.close()

    samples = bench.telemetry
    final = samples[-1]
    assert final.commands_rejected == len(ATTACKS)
    assert final.last_rejection.startswith(ATTACKS[-1][1])
    # the plant never followed the rogue: every command it took is a legitimate one of bus 3, never an older
    # one than the last it took, and its Q never went negative (the rogue's and bus 5's commands are)
    legit = {round(m.q_mvar, 12) for m in bench.sent}
    received = [m.q_cmd_received_mvar for m in samples if not math.isnan(m.q_cmd_received_mvar)]
    assert received and all(round(q, 12) in legit for q in received)
    assert all(b >= a for a, b in zip(received, received[1:]))
    assert min(m.q_cmd_mvar for m in samples) >= 0.0 and min(m.q_mvar for m in samples) > -1e-6
    # what telemetry showed for each count of refusals is the reason of that attack
    for count, (_, expected) in enumerate(ATTACKS, start=1):
        reasons = {m.last_rejection for m in samples if m.commands_rejected == count}
        assert all(reason.startswith(expected) for reason in reasons), (count, reasons)
    # logged once per kind of refusal
    log = inverter.stderr
    assert log.count("command rejected: authentication failed: forged") == 1, log
    assert log.count("command rejected: authentication failed: unauthenticated") == 1, log
    assert "commands must carry a valid HMAC-SHA256 tag" in log and f"keys of session {SESSION}" in log
    assert log.count("command rejected: from the future") == 1, log


# ----- the feeder solver's substation setpoint ----------------------------------------------------------------
class SetpointBench(BenchNode):
    """The clock, a setpoint writer and a /grid/state reader."""

    def __init__(self, domain_id: int, session_keys: Any) -> None:
        super().__init__("setpoint_bench", domain_id, start_parameter_services=False)
        self.states: list[FeederState] = []
        self.node.create_subscription(FeederState, topics.GRID_STATE, self.states.append, STATE_QOS)
        self.time = TimeWriter(self.node, session_keys)
        self.setpoint_pub = self.node.create_publisher(VoltageSetpoint, topics.SUBSTATION_SETPOINT, WRITER_QOS)
        self.sim_s = 0.0
        self._t0_wall = time.monotonic()
        self.node.create_timer(CLOCK_STEP_S, self._tick)

    def _tick(self) -> None:
        self.sim_s = int((time.monotonic() - self._t0_wall) / CLOCK_STEP_S) * CLOCK_STEP_S
        self.time.publish(self.sim_s)


def setpoint(v_pu: float, sequence: int, issue_s: float, signer: CommandSigner | None) -> VoltageSetpoint:
    issue_ns = int(round(issue_s * NS))
    point = Setpoint(v_pu=v_pu, sequence=sequence, issue_time_ns=issue_ns, valid_for_s=VALID_FOR_S,
                     dispatch_id=sequence)
    return setpoint_msg(point if signer is None else signer.sign_setpoint(point))


def test_feeder_solver_applies_signed_setpoints_only(processes, tmp_path, ros_domain):
    keystore = tmp_path / "keys.json"
    create_keystore(keystore, device_names([3, 5], [4, 6]))
    params = {"use_sim_time": True, "network": "thesis", "solve_period_s": 0.02, "plant_buses": [3, 5],
              "plant_s_rating_mva": [0.5, 0.5], "keystore": str(keystore), "require_auth": True,
              "auth_session": SESSION}
    params_file = tmp_path / "feeder.yaml"
    params_file.write_text(yaml.safe_dump({"feeder_solver": {"ros__parameters": params}}))
    solver = processes.python("-m", "pvq_nodes.nodes.feeder_solver_node", "--ros-args", "--params-file",
                              str(params_file), "-r", "__node:=feeder_solver", name="feeder_solver")
    bench = SetpointBench(int(ros_domain["ROS_DOMAIN_ID"]), load_keystore(keystore).for_session(SESSION))
    signer = CommandSigner(load_keystore(keystore).for_session(SESSION))
    earlier_run = CommandSigner(load_keystore(keystore).for_session(EARLIER_SESSION))
    rogue_signer = CommandSigner(load_keystore(_other_keystore(tmp_path)))
    try:
        bench.spin_until(lambda: bench.setpoint_pub.get_subscription_count() >= 1 and bench.states, STARTUP_TIMEOUT_S,
                         "the feeder solver's setpoint subscription and first state", [solver])
        initial = bench.states[-1].v_substation_pu
        assert bench.states[-1].setpoints_rejected == 0 and bench.states[-1].last_rejection == ""

        def applied(v_pu: float) -> FeederState:
            return bench.spin_until(lambda: next((s for s in reversed(bench.states[-3:])
                                                  if s.v_substation_pu == v_pu), None),
                                    10.0, f"v_substation {v_pu} pu", [solver])

        def refused(count: int) -> FeederState:
            return bench.spin_until(lambda: next((s for s in reversed(bench.states[-3:])
                                                  if s.setpoints_rejected >= count), None),
                                    10.0, f"{count} setpoints refused in FeederState", [solver])

        t = bench.sim_s
        bench.setpoint_pub.publish(setpoint(1.05, 1, t, rogue_signer))               # forged: another key
        bench.setpoint_pub.publish(setpoint(1.04, 2, t, None))                       # untagged
        tampered = setpoint(1.03, 3, t, signer)
        tampered.v_pu = 1.06
        bench.setpoint_pub.publish(tampered)                                         # tampered
        bench.setpoint_pub.publish(setpoint(1.02, 4, t, signer))                     # genuine
        applied(1.02)
        replay = setpoint(1.01, 5, t + 0.1, signer)
        bench.setpoint_pub.publish(replay)
        applied(1.01)
        bench.setpoint_pub.publish(replay)                                           # replay of the one in force
        bench.setpoint_pub.publish(setpoint(1.035, 6, t + 0.05, signer))            # older issue time
        restarted = setpoint(0.99, 1, t + 0.2, signer)                              # a restarted dispatcher
        bench.setpoint_pub.publish(restarted)
        state = applied(0.99)
        assert state.setpoints_rejected == 5 and state.last_rejection.startswith("out of order"), state

        # newer than the one in force but past its validity (1 s): expired
        bench.spin_until(lambda: bench.sim_s > t + 0.4 + VALID_FOR_S + 0.3, 10.0, "sim time to pass", [solver])
        bench.setpoint_pub.publish(setpoint(1.045, 2, t + 0.4, signer))
        assert refused(6).last_rejection.startswith("expired: issued at"), bench.states[-1]
        # signed for this session but issued 100 s ahead of the feeder's clock: from the future
        now = bench.sim_s
        bench.setpoint_pub.publish(setpoint(1.047, 3, now + FUTURE_AHEAD_S, signer))
        assert future_ahead_s(refused(7).last_rejection) == pytest.approx(FUTURE_AHEAD_S, abs=0.5), bench.states[-1]
        # a genuine setpoint of an earlier run (the substation's key, that run's session), issued now: forged
        bench.setpoint_pub.publish(setpoint(1.048, 4, bench.sim_s, earlier_run))
        assert refused(8).last_rejection == ("authentication failed: forged: HMAC mismatch (or signed for another "
                                             "run/session)"), bench.states[-1]
        # and this run's setpoints go on being applied
        bench.setpoint_pub.publish(setpoint(1.015, 5, bench.sim_s, signer))
        final = applied(1.015)
        assert final.setpoints_rejected == 8

        seen = [s.v_substation_pu for s in bench.states]
        assert initial == 1.0 and seen[0] == 1.0
        assert not {1.05, 1.04, 1.06, 1.03, 1.035, 1.045, 1.047, 1.048} & set(seen), sorted(set(seen))
        # in order: initial, then the genuine ones
        changes = [v for k, v in enumerate(seen) if k == 0 or v != seen[k - 1]]
        assert changes == [1.0, 1.02, 1.01, 0.99, 1.015]
    finally:
        bench.close()
    solver.stop()
    log = solver.stderr
    assert log.count("substation setpoint refused: authentication failed: forged") == 1, log
    assert log.count("substation setpoint refused: authentication failed: unauthenticated") == 1, log
    assert "substation setpoint refused: replay" in log and "substation setpoint refused: out of order" in log
    assert "substation setpoint refused: expired" in log and "substation setpoint refused: from the future" in log
    assert f"keys of session {SESSION}" in log


def _other_keystore(tmp_path: Path) -> Path:
    path = tmp_path / "rogue.keys.json"
    create_keystore(path, device_names([3, 5], [4, 6]))
    return path


# ----- in-process: the dispatcher signs; keystores without the node's key --------------------------------------
def dispatcher_overrides(keystore: Path | str, require_auth: bool = True) -> list:
    from rclpy.parameter import Parameter

    values = {"use_sim_time": True, "network": "thesis", "period_s": PERIOD_S, "plant_buses": [3, 5],
              "plant_s_rating_mva": [0.5, 0.5], "monitored_loads": [4, 6], "keystore": str(keystore),
              "require_auth": require_auth}
    return [Parameter(key, value=value) for key, value in values.items()]


@pytest.fixture
def context(ros_domain):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_dispatcher_signs_every_command_and_the_setpoint(context, tmp_path):
    from pvq_nodes.nodes.opf_dispatcher_node import OpfDispatcherNode

    keystore = tmp_path / "keys.json"
    store = create_keystore(keystore, device_names([3, 5], [4, 6]))
    # use_sim_time without a /clock: the tick timer never fires, the test dispatches
    dispatcher = OpfDispatcherNode(context=context, parameter_overrides=dispatcher_overrides(keystore))
    listener = rclpy.create_node("command_listener", context=context)
    commands: dict[int, list[ReactivePowerCommand]] = {3: [], 5: []}
    setpoints: list[VoltageSetpoint] = []
    for bus in commands:
        listener.create_subscription(ReactivePowerCommand, topics.inverter_command(bus), commands[bus].append,
                                     COMMAND_QOS)
    listener.create_subscription(VoltageSetpoint, topics.SUBSTATION_SETPOINT, setpoints.append, COMMAND_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(dispatcher)
    executor.add_node(listener)
    try:
        for k in (1, 2):
            dispatcher.dispatch(int(k * PERIOD_S * NS), int(k * PERIOD_S * NS) + 1000, time.perf_counter())
        deadline = time.monotonic() + 10.0
        while (len(setpoints) < 2 or min(map(len, commands.values())) < 2) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert len(setpoints) == 2 and all(len(c) == 2 for c in commands.values())
        for bus, received in commands.items():
            verifier = CommandVerifier.for_device(store, f"inverter/bus{bus}")
            for msg in received:
                assert len(msg.auth_tag) == 32 and verifier.check_command(command_from_msg(msg)) is None
            # and with another device's key they do not verify
            other = CommandVerifier.for_device(store, f"inverter/bus{8 - bus}")
            assert other.check_command(command_from_msg(received[0])) == "forged: HMAC mismatch"
        substation = CommandVerifier.for_device(store, "substation", kind="setpoint")
        assert all(substation.check_setpoint(setpoint_from_msg(msg)) is None for msg in setpoints)
    finally:
        executor.shutdown(timeout_sec=1.0)
        listener.destroy_node()
        dispatcher.destroy_node()


def test_nodes_refuse_a_keystore_without_their_key_or_require_auth_without_one(context, tmp_path):
    from rclpy.parameter import Parameter

    from pvq_nodes.nodes.feeder_solver_node import FeederSolverNode
    from pvq_nodes.nodes.inverter_node import InverterNode
    from pvq_nodes.nodes.opf_dispatcher_node import OpfDispatcherNode

    partial = tmp_path / "partial.json"
    create_keystore(partial, ["inverter/bus5"])
    create_keystore(tmp_path / "all.json", device_names([3, 5], [4, 6]))
    cases = [
        (InverterNode, [Parameter("bus", value=3), Parameter("keystore", value=str(partial))],
         "keystore", "no key for device 'inverter/bus3'"),
        (FeederSolverNode, [Parameter("network", value="thesis"), Parameter("keystore", value=str(partial))],
         "keystore", "no key for device 'substation'"),
        (OpfDispatcherNode, dispatcher_overrides(partial), "keystore", "no key for inverter/bus3, meter/bus4, meter/bus6, substation"),
        (OpfDispatcherNode, dispatcher_overrides(""), "require_auth", "no keystore"),
        (InverterNode, [Parameter("bus", value=3), Parameter("require_auth", value=True)], "require_auth",
         "no keystore"),
        (InverterNode, [Parameter("bus", value=3), Parameter("keystore", value=str(tmp_path / "none.json"))],
         "keystore", "no such file"),
        (InverterNode, [Parameter("bus", value=3), Parameter("keystore", value=str(partial.with_name("all.json"))),
                        Parameter("auth_session", value="abc")], "auth_session", "32 hex digits"),
        (FeederSolverNode, [Parameter("network", value="thesis"), Parameter("auth_session", value=SESSION)],
         "auth_session", "no keystore"),
    ]
    for cls, overrides, parameter, fragment in cases:
        with pytest.raises(NodeConfigError) as info:
            cls(context=context, parameter_overrides=overrides)
        assert f"parameter '{parameter}'" in str(info.value) and fragment in str(info.value), str(info.value)


# ----- a whole authenticated run ----------------------------------------------------------------------------
@pytest.mark.slow
def test_an_authenticated_run_has_every_command_accepted(tmp_path, ros_domain):
    """``pvq run variable_load --keys FILE``: every Qcmd and setpoint in the bag carries a tag that verifies, no
    inverter ever refused a command, and the dispatch is the thesis' (authentication changes no behaviour).
    15 s on an idle 2-core host, 21 s on a loaded one (a 2 s scenario at real-time factor 0.5 plus start-up):
    slow."""
    from pvq_nodes.launch.node_params import read_params_file
    from pvq_nodes.ros.bag import read_messages

    env = dict(ros_domain)
    keystore = tmp_path / "variable_load.keys.json"
    pvq = [sys.executable, "-m", "pvq_nodes"]
    made = subprocess.run([*pvq, "keys", "create", "variable_load", "--out", str(keystore)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    out = tmp_path / "run"
    # no --domain-id: the fixture's lease holds ROS_DOMAIN_ID, and the launcher picks a free one
    done = subprocess.run([*pvq, "run", "variable_load", "--keys", str(keystore), "--rtf", "0.5", "--out", str(out),
                           "--no-plots"], env=env, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr

    params = read_params_file(out / "params.yaml")
    session = params["opf_dispatcher"]["ros__parameters"]["auth_session"]
    assert len(session) == 32
    for node in ("inverter_bus3", "inverter_bus5", "feeder_solver", "opf_dispatcher"):
        values = params[node]["ros__parameters"]
        assert values["keystore"] == str(keystore.resolve()) and values["require_auth"] is True
        assert values["auth_session"] == session                      # one session for the run
    for node in ("inverter_bus3", "inverter_bus5"):
        assert "commands must carry a valid HMAC-SHA256 tag" in (out / "logs" / f"{node}.log").read_text()
    assert "commands signed" in (out / "logs" / "opf_dispatcher.log").read_text()
    assert not (out / "run.keys.json").exists()                         # --keys: no keystore of the run's own

    # the tags are the run's: they verify with its session's keys, not with the long-term keys
    long_term = CommandVerifier.for_device(load_keystore(keystore), "substation", kind="setpoint")
    store = load_keystore(keystore).for_session(session)
    verifiers = {bus: CommandVerifier.for_device(store, f"inverter/bus{bus}") for bus in (3, 5)}
    substation = CommandVerifier.for_device(store, "substation", kind="setpoint")
    counts = {"q_cmd": 0, "setpoint": 0, "telemetry": 0, "dispatched": 0}
    for message, reader in read_messages(out / "bag"):
        topic = message.topic
        if not (topic.startswith("/inverter/") or topic == topics.SUBSTATION_SETPOINT):
            continue
        msg = reader.deserialize(message.rawdata, message.msgtype)
        if topic == topics.SUBSTATION_SETPOINT:
            assert substation.check_setpoint(setpoint_from_msg(msg)) is None
            assert long_term.check_setpoint(setpoint_from_msg(msg)) == "forged: HMAC mismatch"
            counts["setpoint"] += 1
        elif topic.endswith("/q_cmd"):
            assert verifiers[int(msg.target_bus)].check_command(command_from_msg(msg)) is None
            counts["q_cmd"] += 1
        elif topic.endswith("/telemetry"):
            assert msg.commands_rejected == 0 and msg.last_rejection == "", (topic, msg.last_rejection)
            counts["telemetry"] += 1
            counts["dispatched"] += msg.control_mode == T.MODE_DISPATCHED
    assert counts["q_cmd"] >= 14 and counts["setpoint"] >= 7 and counts["telemetry"] > 100
    assert counts["dispatched"] > counts["telemetry"] / 2

    summary = json.loads((out / "summary.json").read_text())
    assert summary["security"] == {"mode": "keystore", "keystore": str(keystore.resolve()), "require_auth": True,
                                   "session": session}
    assert summary["setpoints_rejected"] == 0
    first = [d for d in summary["dispatches"] if abs(d["t_s"] - 0.5) < 0.03]
    assert len(first) == 1 and first[0]["success"]
    assert first[0]["q_cmd_mvar"]["3"] == pytest.approx(0.5, abs=0.02)      # thesis 5.3: both at full support
    assert first[0]["q_cmd_mvar"]["5"] == pytest.approx(0.5, abs=0.02)
