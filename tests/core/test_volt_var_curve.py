"""Optimised Volt-VAR (issue 18): curves through the OPF's operating point, their tags and gate, the inverter's
fallback on them, and the plug-in that sets them from the exact OPF."""

from __future__ import annotations

from pathlib import Path

import pytest

from pvq_nodes.core.auth import CommandSigner, CommandVerifier, create_keystore, inverter_device
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.controller import ControllerCommands, ControllerError, load_controller
from pvq_nodes.core.dispatch import DispatchAlarm, Dispatcher
from pvq_nodes.core.local_control import FallbackSpec, FallbackSpecError, implied_q_mvar, volt_var_q_mvar
from pvq_nodes.core.reactive_power_controller import ReactivePowerController
from pvq_nodes.core.command_gate import Command
from pvq_nodes.core.volt_var_curve import DEFAULT_SLOPE_PCT_PER_PU, CurveGate, CurveUpdate, curve_through

NS = 1_000_000_000
SPEC = "pvq_nodes.core.controllers.volt_var_opt:OptimisedVoltVar"
HEAVY = {4: (3.0, 1.7), 6: (3.0, 1.7)}


# ----- the curve ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("v_pu, q_pct", [(0.98, 60.0), (1.01, -20.0), (0.97, 100.0), (1.03, -100.0), (1.0, 0.0)])
def test_the_curve_passes_through_the_operating_point_and_droops(v_pu, q_pct):
    volts, vars_ = curve_through(v_pu, q_pct)
    spec = FallbackSpec(mode="volt_var", volt_var_v_pu=volts, volt_var_q_pct=vars_)
    s_mva = 0.5
    assert volt_var_q_mvar(spec, v_pu, s_mva) == pytest.approx(q_pct / 100 * s_mva, abs=1e-12)
    assert list(vars_) == sorted(vars_, reverse=True)                    # more support as the voltage sags
    below = volt_var_q_mvar(spec, v_pu - 0.01, s_mva)
    expected = min(100.0, q_pct + DEFAULT_SLOPE_PCT_PER_PU * 0.01) / 100 * s_mva
    assert below == pytest.approx(expected, abs=1e-9)


def test_an_operating_point_no_curve_can_have_is_refused():
    with pytest.raises(FallbackSpecError):
        curve_through(1.46, 0.0)                                          # V4 beyond the curves' range
    with pytest.raises(FallbackSpecError):
        curve_through(1.0, 120.0)
    with pytest.raises(FallbackSpecError):
        curve_through(1.0, 0.0, -5.0)


# ----- its tag and gate --------------------------------------------------------------------------------------
def _curve(seq=1, issue_s=0.25, bus=3, q=(40.0, 20.0, 10.0, -20.0)) -> CurveUpdate:
    return CurveUpdate(target_bus=bus, sequence=seq, issue_time_ns=int(issue_s * NS), dispatch_id=seq,
                       v_pu=(0.92, 0.98, 1.0, 1.04), q_pct=q)


def test_curves_are_signed_with_the_inverter_s_key_and_gated(tmp_path: Path):
    store = create_keystore(tmp_path / "k.json", [inverter_device(3), inverter_device(5)])
    signed = CommandSigner(store).sign_curve(_curve())
    mine = CommandVerifier.for_device(store, inverter_device(3))
    gate = CurveGate(3, mine.check_curve)
    assert gate.offer(signed, 0.3) is None
    assert gate.offer(signed, 0.3).startswith("replay")
    tampered = CurveUpdate(3, 2, int(0.5 * NS), 2, signed.v_pu, (40.0, 20.0, 15.0, -20.0), signed.auth_tag)
    assert gate.offer(tampered, 0.6).startswith("authentication failed: forged")
    other = CommandVerifier.for_device(store, inverter_device(5))
    assert CurveGate(5, other.check_curve).offer(CommandSigner(store).sign_curve(_curve(bus=5)), 0.3) is None
    assert CurveGate(5, other.check_curve).offer(signed, 0.3).startswith("target_bus 3")
    assert CurveGate(3).offer(_curve(q=(40.0, 20.0, 30.0, -20.0)), 0.3) is None      # any curve the spec takes
    assert CurveGate(3).offer(CurveUpdate(3, 1, 0, 1, (0.98, 0.92, 1.0, 1.04), (0, 0, 0, 0)), 0.3) \
        .startswith("invalid: volt_var_v_pu: must be increasing")
    assert CurveGate(3).offer(_curve(issue_s=50.0), 0.3).startswith("from the future")
    with pytest.raises(TypeError):
        CommandVerifier.for_device(store, inverter_device(3), kind="setpoint").check_curve(signed)


def test_the_inverter_s_volt_var_fallback_follows_the_last_curve():
    controller = ReactivePowerController(FallbackSpec(mode="volt_var", reversion_timeout_s=0.5, ramp_time_s=0.0),
                                         bus=3)
    assert controller.offer(Command(target_bus=3, q_mvar=0.3, sequence=1, issue_time_ns=0, valid_for_s=1.0), 0.0) \
        is None
    volts, vars_ = curve_through(0.99, 60.0)
    controller.set_volt_var_curve(volts, vars_)
    decision = controller.step(2.0, 0.02, 0.0, 0.5, 0.99, False)          # the command is stale at 2 s
    assert decision.q_target_mvar == pytest.approx(0.3)                   # 60 % of 0.5 MVA at the curve's V*
    default = ReactivePowerController(FallbackSpec(mode="volt_var", reversion_timeout_s=0.5, ramp_time_s=0.0), 3)
    default.offer(Command(target_bus=3, q_mvar=0.3, sequence=1, issue_time_ns=0, valid_for_s=1.0), 0.0)
    assert default.step(2.0, 0.02, 0.0, 0.5, 0.99, False).q_target_mvar == pytest.approx(0.0)   # IEEE dead band
    assert controller.curves_accepted == 1


# ----- the plug-in -------------------------------------------------------------------------------------------
def test_the_plugin_commands_the_opf_and_sends_curves_through_its_point():
    network = read_case("thesis").with_inverters({3: 0.5, 5: 0.5})
    d = Dispatcher(network, (3, 5), (4, 6), controller=load_controller(SPEC, network, {}), controller_name=SPEC,
                   staleness_limit_s=1.0, fallbacks={5: FallbackSpec(mode="volt_var")})
    for bus, p in ((3, 0.3), (5, 0.4)):
        assert d.book.record_inverter(bus, p, 0.2, v_pu=1.0)
    for bus, (p, q) in HEAVY.items():
        assert d.book.record_meter(bus, p, q, 0.2)
    outcome = d.dispatch(0.25)
    assert outcome.success and outcome.alarm == DispatchAlarm.NONE, outcome.alarm_text
    assert set(outcome.volt_var) == {3, 5}
    opf = d._controller.opf.problem.solve(p_inv_mw={3: 0.3, 5: 0.4}, loads=HEAVY)
    for bus in (3, 5):
        volts, vars_ = outcome.volt_var[bus]
        spec = FallbackSpec(mode="volt_var", volt_var_v_pu=volts, volt_var_q_pct=vars_)
        assert volt_var_q_mvar(spec, opf.v_pu[bus], 0.5) == pytest.approx(outcome.q_cmd_mvar[bus], abs=1e-6)
    # bus 5 stale later: the dispatcher assumes it runs its last curve, not IEEE 1547's
    assert d.book.record_inverter(3, 0.3, 1.9, v_pu=1.0)
    for bus, (p, q) in HEAVY.items():
        assert d.book.record_meter(bus, p, q, 1.9)
    later = d.dispatch(2.0)
    assert later.inputs.available == {3: True, 5: False} and set(later.volt_var) == {3}
    curve = FallbackSpec(mode="volt_var", volt_var_v_pu=outcome.volt_var[5][0], volt_var_q_pct=outcome.volt_var[5][1])
    assumed = implied_q_mvar(curve, last_command_mvar=None, p_mw=0.4, s_rating_mva=0.5, v_pu=1.0)
    ieee = implied_q_mvar(FallbackSpec(mode="volt_var"), last_command_mvar=None, p_mw=0.4, s_rating_mva=0.5, v_pu=1.0)
    assert later.inputs.q_fixed_mvar[5] == pytest.approx(assumed, abs=1e-9) and assumed != pytest.approx(ieee)


def test_bad_curves_from_a_plugin_hold_the_last_commands():
    network = read_case("thesis").with_inverters({3: 0.5, 5: 0.5})

    class Broken:
        def dispatch(self, inputs, t_s):
            return ControllerCommands(q_mvar={3: 0.1, 5: 0.1}, volt_var={3: ((1.0, 0.9, 1.1, 1.2), (0, 0, 0, 0))})

    d = Dispatcher(network, (3, 5), (4, 6), controller=Broken(), controller_name="broken")
    outcome = d.dispatch(0.25)
    assert outcome.alarm == DispatchAlarm.OPF_FAILED and "Volt-VAR curve for bus 3" in outcome.alarm_text
    with pytest.raises(ControllerError, match="slope_pct_per_pu"):
        load_controller(SPEC, network, {"slope_pct_per_pu": -1})
