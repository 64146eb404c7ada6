"""Inverter command path and fallbacks (core.local_control, core.command_gate, core.reactive_power_controller).

Expected values are computed here from the definitions (IEEE 1547-2018 Category B points, P*tan(acos(pf)),
sqrt(S^2 - P^2)), not taken from the module.
"""

from __future__ import annotations

import json
import math

import pytest

from pvq_nodes.core.command_gate import Command, CommandGate
from pvq_nodes.core.local_control import (FALLBACK_MODES, LINK_LOST, LINK_OK, LINK_STALE, MODE_DISPATCHED,
                                          MODE_FIXED_PF, MODE_HOLD_LAST, MODE_NO_COMMAND, MODE_UNITY_PF,
                                          MODE_VOLT_VAR, FallbackSpec, FallbackSpecError, implied_q_mvar,
                                          volt_var_q_mvar)
from pvq_nodes.core.reactive_power_controller import ReactivePowerController

S_MVA = 0.5
NS = 1_000_000_000


def _cmd(q_mvar: float = 0.1, sequence: int = 1, issue_s: float = 0.25, bus: int = 3,
         valid_for_s: float = 1.0) -> Command:
    return Command(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_time_ns=int(round(issue_s * NS)),
                   valid_for_s=valid_for_s)


# ----- the spec --------------------------------------------------------------------------------------------
def test_spec_round_trips_through_json():
    spec = FallbackSpec(mode="fixed_pf", reversion_timeout_s=0.5, ramp_time_s=0.0, power_factor=0.9,
                        pf_absorbing=True, volt_var_v_pu=(0.9, 0.97, 1.03, 1.1),
                        volt_var_q_pct=(30, 0, 0, -30), start_in_fallback=True)
    data = json.loads(json.dumps(spec.to_dict()))
    assert set(data) == {"mode", "reversion_timeout_s", "ramp_time_s", "power_factor", "pf_absorbing",
                         "volt_var_v_pu", "volt_var_q_pct", "start_in_fallback"}
    assert FallbackSpec.from_dict(data) == spec
    assert FallbackSpec.from_dict({}) == FallbackSpec()
    assert FallbackSpec.from_dict({"mode": "unity"}).reversion_timeout_s == FallbackSpec().reversion_timeout_s


@pytest.mark.parametrize("data, field, value", [
    ({"mode": "droop"}, "mode", "'droop'"),
    ({"reversion_timeout_s": 0}, "reversion_timeout_s", "0"),
    ({"reversion_timeout_s": "1"}, "reversion_timeout_s", "'1'"),
    ({"ramp_time_s": -0.1}, "ramp_time_s", "-0.1"),
    ({"power_factor": 0.0}, "power_factor", "0.0"),
    ({"power_factor": 1.01}, "power_factor", "1.01"),
    ({"pf_absorbing": 1}, "pf_absorbing", "1"),
    ({"volt_var_v_pu": [0.92, 0.98, 1.02]}, "volt_var_v_pu", "3"),
    ({"volt_var_v_pu": [0.92, 0.98, 0.98, 1.08]}, "volt_var_v_pu", "0.98"),
    ({"volt_var_v_pu": [0.4, 0.98, 1.02, 1.08]}, "volt_var_v_pu[0]", "0.4"),
    ({"volt_var_v_pu": [0.92, 0.98, 1.02, 1.5]}, "volt_var_v_pu[3]", "1.5"),
    ({"volt_var_q_pct": [44, 0, 0, -101]}, "volt_var_q_pct[3]", "-101"),
    ({"volt_var_q_pct": [44, 0, math.nan, -44]}, "volt_var_q_pct[2]", "nan"),
    ({"reversion": 1.0}, "reversion", "unknown"),
])
def test_spec_refuses_bad_fields_naming_field_and_value(data, field, value):
    with pytest.raises(FallbackSpecError) as err:
        FallbackSpec.from_dict(data)
    text = str(err.value)
    assert text.startswith(field + ":") and value in text
    assert isinstance(err.value, ValueError)


def test_spec_from_dict_needs_a_mapping():
    with pytest.raises(FallbackSpecError, match="mapping"):
        FallbackSpec.from_dict(["hold"])


# ----- the fallback's reactive power -------------------------------------------------------------------------
@pytest.mark.parametrize("v_pu, q_pct", [
    (0.85, 44.0), (0.92, 44.0), (0.95, 22.0), (0.98, 0.0), (1.0, 0.0), (1.02, 0.0), (1.05, -22.0),
    (1.08, -44.0), (1.2, -44.0), (0.9275, 38.5),
])
def test_volt_var_category_b(v_pu, q_pct):
    spec = FallbackSpec(mode="volt_var")
    assert volt_var_q_mvar(spec, v_pu, S_MVA) == pytest.approx(q_pct / 100 * S_MVA, abs=1e-12)
    # at P = 0.3 of 0.5 MVA the capability is 0.4 Mvar, more than 44 % of S: no clipping
    assert implied_q_mvar(spec, last_command_mvar=None, p_mw=0.3, s_rating_mva=S_MVA,
                          v_pu=v_pu) == pytest.approx(q_pct / 100 * S_MVA, abs=1e-12)


def test_volt_var_clipped_to_capability():
    spec = FallbackSpec(mode="volt_var")
    q = implied_q_mvar(spec, last_command_mvar=None, p_mw=0.48, s_rating_mva=S_MVA, v_pu=0.9)
    assert q == pytest.approx(math.sqrt(0.5 ** 2 - 0.48 ** 2))       # 0.14 < 0.22


def test_fixed_pf_sign_and_magnitude():
    p_mw = 0.4
    q_expected = p_mw * math.tan(math.acos(0.95))                     # 0.1315 Mvar
    supply = FallbackSpec(mode="fixed_pf", power_factor=0.95)
    absorb = FallbackSpec(mode="fixed_pf", power_factor=0.95, pf_absorbing=True)
    kwargs = dict(last_command_mvar=0.2, p_mw=p_mw, s_rating_mva=S_MVA, v_pu=1.0)
    assert implied_q_mvar(supply, **kwargs) == pytest.approx(q_expected)
    assert implied_q_mvar(absorb, **kwargs) == pytest.approx(-q_expected)
    assert implied_q_mvar(FallbackSpec(mode="fixed_pf", power_factor=1.0), **kwargs) == pytest.approx(0.0)
    # pf 0.8 at P 0.45: P tan = 0.3375 > sqrt(0.25 - 0.2025) = 0.218: clipped
    low = FallbackSpec(mode="fixed_pf", power_factor=0.8, pf_absorbing=True)
    assert implied_q_mvar(low, last_command_mvar=None, p_mw=0.45, s_rating_mva=S_MVA,
                          v_pu=1.0) == pytest.approx(-math.sqrt(0.25 - 0.45 ** 2))


def test_hold_clips_when_p_rises_and_unity_is_zero():
    hold = FallbackSpec(mode="hold")
    assert implied_q_mvar(hold, last_command_mvar=-0.3, p_mw=0.2, s_rating_mva=S_MVA, v_pu=1.0) == -0.3
    assert implied_q_mvar(hold, last_command_mvar=-0.3, p_mw=0.45, s_rating_mva=S_MVA,
                          v_pu=1.0) == pytest.approx(-math.sqrt(0.25 - 0.45 ** 2))
    assert implied_q_mvar(hold, last_command_mvar=None, p_mw=0.2, s_rating_mva=S_MVA, v_pu=1.0) == 0.0
    assert implied_q_mvar(hold, last_command_mvar=0.3, p_mw=0.6, s_rating_mva=S_MVA, v_pu=1.0) == 0.0
    assert implied_q_mvar(FallbackSpec(mode="unity"), last_command_mvar=0.3, p_mw=0.1, s_rating_mva=S_MVA,
                          v_pu=0.9) == 0.0
    with pytest.raises(ValueError, match="s_rating_mva"):
        implied_q_mvar(hold, last_command_mvar=0.1, p_mw=0.1, s_rating_mva=0.0, v_pu=1.0)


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


# ----- the controller ---------------------------------------------------------------------------------------
def _run(ctrl: ReactivePowerController, t0_s: float, t1_s: float, dt_s: float = 0.01, p_mw: float = 0.3,
         v_pu: float = 1.0, link_lost: bool = False):
    out = []
    t = t0_s
    while t < t1_s - 1e-9:
        t = round(t + dt_s, 9)
        out.append((t, ctrl.step(t, dt_s, p_mw, S_MVA, v_pu, link_lost)))
    return out


def test_controller_no_command_then_dispatched_ramped():
    ctrl = ReactivePowerController(FallbackSpec(ramp_time_s=0.1), bus=3)
    first = ctrl.step(0.01, 0.01, 0.3, S_MVA, 1.0, False)
    assert (first.control_mode, first.link_state, first.q_setpoint_mvar, first.command_age_s) == \
        (MODE_NO_COMMAND, LINK_OK, 0.0, -1.0)
    assert ctrl.offer(_cmd(q_mvar=0.2, issue_s=0.25), now_s=0.25) is None
    trace = _run(ctrl, 0.25, 0.35)
    rate = S_MVA / 0.1                                                      # 5 Mvar/s
    for (_, before), (_, after) in zip(trace, trace[1:]):
        assert after.q_setpoint_mvar - before.q_setpoint_mvar <= rate * 0.01 + 1e-12
    assert [d.control_mode for _, d in trace] == [MODE_DISPATCHED] * len(trace)
    assert trace[0][1].q_setpoint_mvar == pytest.approx(0.05)
    assert trace[3][1].q_setpoint_mvar == pytest.approx(0.2)               # reached after 0.04 s
    # caught up: the next command is followed as a step
    assert ctrl.offer(_cmd(q_mvar=-0.1, sequence=2, issue_s=0.5), now_s=0.5) is None
    assert ctrl.step(0.51, 0.01, 0.3, S_MVA, 1.0, False).q_setpoint_mvar == pytest.approx(-0.1)


@pytest.mark.parametrize("mode, control_mode, q_final", [
    ("hold", MODE_HOLD_LAST, 0.2),
    ("unity", MODE_UNITY_PF, 0.0),
    ("volt_var", MODE_VOLT_VAR, -0.11),                                      # 1.05 pu: -22 % of 0.5 MVA
    ("fixed_pf", MODE_FIXED_PF, 0.3 * math.tan(math.acos(0.95))),
])
def test_controller_reverts_after_timeout(mode, control_mode, q_final):
    ctrl = ReactivePowerController(FallbackSpec(mode=mode, reversion_timeout_s=0.75, ramp_time_s=0.2), bus=3)
    ctrl.offer(_cmd(q_mvar=0.2, issue_s=0.25, valid_for_s=0.0), now_s=0.25)
    trace = _run(ctrl, 0.25, 1.5, v_pu=1.05)
    modes = {round(t, 2): d.control_mode for t, d in trace}
    assert modes[1.0] == MODE_DISPATCHED and modes[1.01] == control_mode    # age 0.75: fresh; 0.76: stale
    states = {round(t, 2): d.link_state for t, d in trace}
    assert states[1.0] == LINK_OK and states[1.01] == LINK_STALE
    rate = S_MVA / 0.2
    for (_, before), (_, after) in zip(trace, trace[1:]):
        assert abs(after.q_setpoint_mvar - before.q_setpoint_mvar) <= rate * 0.01 + 1e-12
    assert trace[-1][1].q_setpoint_mvar == pytest.approx(q_final)
    assert trace[-1][1].command_age_s == pytest.approx(1.25)


def test_controller_expiry_reverts_before_timeout_and_fresh_command_returns():
    ctrl = ReactivePowerController(FallbackSpec(mode="unity", reversion_timeout_s=0.75, ramp_time_s=0.0), bus=3)
    ctrl.offer(_cmd(q_mvar=0.2, issue_s=0.25, valid_for_s=0.3), now_s=0.25)
    trace = dict((round(t, 2), d) for t, d in _run(ctrl, 0.25, 0.7))
    assert trace[0.55].control_mode == MODE_DISPATCHED and trace[0.55].q_setpoint_mvar == pytest.approx(0.2)
    assert trace[0.56].control_mode == MODE_UNITY_PF and trace[0.56].q_setpoint_mvar == 0.0   # ramp 0: a step
    ctrl.offer(_cmd(q_mvar=-0.15, sequence=2, issue_s=0.7), now_s=0.7)
    back = ctrl.step(0.71, 0.01, 0.3, S_MVA, 1.0, False)
    assert (back.control_mode, back.link_state, back.q_setpoint_mvar) == (MODE_DISPATCHED, LINK_OK, -0.15)


def test_controller_hold_follows_capability_and_link_lost():
    ctrl = ReactivePowerController(FallbackSpec(mode="hold", reversion_timeout_s=0.5), bus=3)
    ctrl.offer(_cmd(q_mvar=0.35, issue_s=0.0, valid_for_s=0.0), now_s=0.0)
    _run(ctrl, 0.0, 1.0, p_mw=0.3)
    held = ctrl.step(1.01, 0.01, 0.3, S_MVA, 1.0, True)
    assert (held.control_mode, held.link_state, held.q_setpoint_mvar) == (MODE_HOLD_LAST, LINK_LOST, 0.35)
    risen = ctrl.step(1.02, 0.01, 0.45, S_MVA, 1.0, True)                  # P rises: immediately clipped
    assert risen.q_setpoint_mvar == pytest.approx(math.sqrt(0.25 - 0.45 ** 2))


def test_controller_start_in_fallback_and_clipped_count():
    spec = FallbackSpec(mode="volt_var", start_in_fallback=True, ramp_time_s=0.1)
    ctrl = ReactivePowerController(spec, bus=3)
    trace = _run(ctrl, 0.0, 0.2, v_pu=0.95)
    assert {d.control_mode for _, d in trace} == {MODE_VOLT_VAR}
    assert {d.link_state for _, d in trace} == {LINK_OK}
    assert trace[0][1].q_setpoint_mvar == pytest.approx(0.05)             # ramped from 0
    assert trace[-1][1].q_setpoint_mvar == pytest.approx(0.11)
    assert ctrl.offer(_cmd(q_mvar=0.45, issue_s=0.2), now_s=0.2) is None   # beyond sqrt(0.25-0.09) = 0.4
    decision = ctrl.step(0.21, 0.01, 0.3, S_MVA, 0.95, False)
    assert decision.control_mode == MODE_DISPATCHED and decision.q_target_mvar == pytest.approx(0.4)
    assert ctrl.commands_clipped == 1 and ctrl.commands_accepted == 1
    ctrl.step(0.22, 0.01, 0.3, S_MVA, 0.95, False)
    assert ctrl.commands_clipped == 1                                      # counted once per command
    assert ctrl.offer(_cmd(q_mvar=0.45, issue_s=0.2), now_s=0.22) is not None
    assert ctrl.commands_rejected == 1 and "replay" in ctrl.last_rejection


def test_controller_refuses_bad_inputs():
    ctrl = ReactivePowerController(FallbackSpec(), bus=3)
    with pytest.raises(ValueError, match="v_pcc_pu"):
        ctrl.step(0.0, 0.01, 0.3, S_MVA, math.nan, False)
    with pytest.raises(ValueError, match="dt_s"):
        ctrl.step(0.0, -0.01, 0.3, S_MVA, 1.0, False)


def test_all_modes_have_a_control_mode():
    seen = set()
    for mode in FALLBACK_MODES:
        ctrl = ReactivePowerController(FallbackSpec(mode=mode, start_in_fallback=True), bus=1)
        seen.add(ctrl.step(0.0, 0.0, 0.1, S_MVA, 1.0, False).control_mode)
    assert seen == {MODE_HOLD_LAST, MODE_UNITY_PF, MODE_VOLT_VAR, MODE_FIXED_PF}
