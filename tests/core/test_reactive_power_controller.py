"""The inverter's reactive-power controller (pvq_nodes.core.reactive_power_controller): dispatched commands,
reversion to the fallback, ramps, clipping and link states.
"""

from __future__ import annotations

import math

import pytest

from pvq_nodes.core.command_gate import Command
from pvq_nodes.core.local_control import (FALLBACK_MODES, LINK_LOST, LINK_OK, LINK_STALE, MODE_DISPATCHED,
                                          MODE_FIXED_PF, MODE_HOLD_LAST, MODE_NO_COMMAND, MODE_UNITY_PF,
                                          MODE_VOLT_VAR, FallbackSpec)
from pvq_nodes.core.reactive_power_controller import ReactivePowerController

S_MVA = 0.5
NS = 1_000_000_000


def _cmd(q_mvar: float = 0.1, sequence: int = 1, issue_s: float = 0.25, bus: int = 3,
         valid_for_s: float = 1.0) -> Command:
    return Command(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_time_ns=int(round(issue_s * NS)),
                   valid_for_s=valid_for_s)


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
