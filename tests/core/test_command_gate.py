"""The inverter's command gate (pvq_nodes.core.command_gate): ordering, replay, bus, expiry, the verifier hook.
"""

from __future__ import annotations

import math

from pvq_nodes.core.command_gate import (CLOCK_WALL_SKEW_S, Command, CommandGate, Setpoint, SetpointGate,
                                         clock_skew_s)

NS = 1_000_000_000


def _cmd(q_mvar: float = 0.1, sequence: int = 1, issue_s: float = 0.25, bus: int = 3,
         valid_for_s: float = 1.0) -> Command:
    return Command(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_time_ns=int(round(issue_s * NS)),
                   valid_for_s=valid_for_s)


# ----- the gate ---------------------------------------------------------------------------------------------
def test_gate_accepts_newer_and_refuses_replay_and_out_of_order():
    gate = CommandGate(bus=3)
    assert gate.offer(_cmd(sequence=1, issue_s=0.25), now_s=0.26) is None
    assert gate.offer(_cmd(sequence=2, issue_s=0.5), now_s=0.51) is None
    assert "replay" in gate.offer(_cmd(sequence=2, issue_s=0.5), now_s=0.52)
    assert "out of order" in gate.offer(_cmd(sequence=1, issue_s=0.25), now_s=0.52)
    # a later sequence with an earlier issue time is older too
    assert "out of order" in gate.offer(_cmd(sequence=7, issue_s=0.3), now_s=0.52)
    assert gate.last_key == (int(0.5 * NS), 2)


def test_gate_accepts_a_restarted_dispatcher():
    gate = CommandGate(bus=3)
    for k in range(1, 6):
        assert gate.offer(_cmd(sequence=k, issue_s=0.25 * k), now_s=0.25 * k) is None
    assert gate.offer(_cmd(sequence=1, issue_s=2.0), now_s=2.0) is None      # sequence back at 1, later issue


def test_gate_refuses_wrong_bus_non_finite_and_expired():
    gate = CommandGate(bus=3)
    assert "target_bus 5" in gate.offer(_cmd(bus=5), now_s=0.3)
    assert "not finite" in gate.offer(_cmd(q_mvar=math.inf), now_s=0.3)
    assert "valid_for_s" in gate.offer(_cmd(valid_for_s=-1.0), now_s=0.3)
    assert "expired" in gate.offer(_cmd(issue_s=0.25, valid_for_s=1.0), now_s=1.2501)
    assert gate.last_key is None                                            # nothing accepted
    assert gate.offer(_cmd(issue_s=0.25, valid_for_s=1.0), now_s=1.25) is None   # at the limit: still valid
    assert gate.offer(_cmd(sequence=2, issue_s=0.5, valid_for_s=0.0), now_s=100.0) is None   # 0 = no expiry


def test_gate_verifier_hook():
    seen = []

    def verifier(command: Command) -> str | None:
        seen.append(command)
        return None if command.auth_tag == b"ok" else "bad tag"

    gate = CommandGate(bus=3, verifier=verifier)
    refused = Command(target_bus=3, q_mvar=0.1, sequence=1, issue_time_ns=NS, auth_tag=b"no")
    assert "authentication failed: bad tag" in gate.offer(refused, now_s=1.0)
    accepted = Command(target_bus=3, q_mvar=0.1, sequence=1, issue_time_ns=NS, auth_tag=b"ok")
    assert gate.offer(accepted, now_s=1.0) is None
    assert seen == [refused, accepted]


# ----- clock skew in real-time pace ---------------------------------------------------------------------------
def test_clock_skew_is_none_in_lockstep_and_wall_time_scaled_in_realtime():
    assert clock_skew_s(None) == 0.0
    assert clock_skew_s(8.0) == 8.0 * CLOCK_WALL_SKEW_S and clock_skew_s(1.0) == CLOCK_WALL_SKEW_S


def test_skew_widens_only_the_future_check():
    """A starved receiver at rtf 8 trails the dispatcher by more than the validity: accepted with the run's skew,
    while a command of another run (far ahead) and an expired one are still refused."""
    now_s = 10.0
    ahead = _cmd(issue_s=now_s + 2.5, valid_for_s=1.0)
    assert CommandGate(bus=3).refusal(ahead, now_s).startswith("from the future")
    skewed = CommandGate(bus=3, skew_s=clock_skew_s(8.0))
    assert skewed.refusal(ahead, now_s) is None
    reason = skewed.refusal(_cmd(issue_s=now_s + 3.5, valid_for_s=1.0), now_s)
    assert reason.startswith("from the future") and "tolerance 3 s" in reason, reason
    assert skewed.refusal(_cmd(issue_s=now_s - 1.5, valid_for_s=1.0), now_s).startswith("expired")


def test_setpoint_gate_takes_the_same_skew():
    setpoint = Setpoint(v_pu=1.02, sequence=1, issue_time_ns=int(12.5 * NS), valid_for_s=1.0)
    assert SetpointGate().refusal(setpoint, 10.0).startswith("from the future")
    assert SetpointGate(skew_s=clock_skew_s(8.0)).refusal(setpoint, 10.0) is None
