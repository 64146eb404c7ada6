"""Inverter plant models (thesis figures 2.2-2.4, eqs. 2.3-2.6): detailed average model and reduced model.

Independent checks used here: the array's MPP from pvlib's ``singlediode`` (not the model's lookup table); a
power balance of the DC link and the AC network written in this file from circuit laws; settling, overshoot
and apparent power computed in this file from the PCC trace.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvq_nodes.core.inverter_model import DetailedPlant, DetailedPlantParams
from pvq_nodes.core.plant import PlantInputError, PlantOutput, PlantParameterError
from pvq_nodes.core.plant_factory import make_plant
from pvq_nodes.core.q_step import simulate_q_step
from pvq_nodes.core.inverter_reduced import ReducedPlant, ReducedPlantBank, ReducedPlantParams
from pvq_nodes.core.pv_array import thesis_array

S_RATING_MVA = 0.5


def _run(plant, seconds: float, dt_s: float = 0.01, **inputs) -> list[PlantOutput]:
    return [plant.step(dt_s, **inputs) for _ in range(int(round(seconds / dt_s)))]


def _inputs(g: float = 1000.0, q: float = 0.0, v: float = 1.0, t: float = 25.0) -> dict[str, float]:
    return dict(irradiance_w_m2=g, temperature_c=t, v_pcc_pu=v, q_cmd_mvar=q)


def _settling_s(times, values, final, band):
    outside = [k for k, q in enumerate(values) if abs(q - final) > band]
    return 0.0 if not outside else times[outside[-1] + 1]


# ----- design values ---------------------------------------------------------------------------------------
def test_component_values_make_physical_sense():
    p = DetailedPlantParams()
    assert p.v_phase_peak_v == pytest.approx(270.0 * math.sqrt(2.0 / 3.0))
    assert p.transformer_r_ohm ** 2 + (p.omega_rad_s * p.transformer_l_h) ** 2 == pytest.approx(
        (0.06 * 270.0 ** 2 / 600e3) ** 2)
    f_res = p.lc_resonance_hz
    assert 10 * p.f_grid_hz < f_res < 5000.0 / 2          # between 10 f_grid and half the switching frequency
    q_cap = 1.5 * p.omega_rad_s * p.c_filter_f * p.v_phase_peak_v ** 2
    assert q_cap < 0.05 * S_RATING_MVA * 1e6 * 1.001       # filter vars at most 5 % of rating
    # the array MPP voltage leaves modulation headroom: |u| <= v_dc / sqrt(3)
    assert p.v_dc_min_v / math.sqrt(3.0) > 1.1 * p.v_phase_peak_v


# ----- PV side: MPPT and proportionality -------------------------------------------------------------------
@pytest.mark.parametrize("g, v_start", [(1000.0, 780.0), (1000.0, 620.0), (200.0, 760.0)])
def test_mppt_settles_at_the_mpp_within_1_percent(g, v_start):
    plant = DetailedPlant(DetailedPlantParams(initial_v_dc_v=v_start))
    mpp = plant.array.max_power_point(g, 25.0)               # pvlib singlediode, independent of the lookup
    trace = _run(plant, 3.5, **_inputs(g))
    assert trace[0].p_dc_mw < 0.95 * mpp.p_mp_w * 1e-6        # really started away from the MPP
    for out in trace[-50:]:                                    # the last 0.5 s
        assert out.p_dc_mw * 1e6 > 0.99 * mpp.p_mp_w
        assert abs(out.v_dc_v - mpp.v_mp_v) < 0.01 * mpp.v_mp_v


def test_p_proportional_to_irradiance():
    array = thesis_array()
    levels = (1000.0, 800.0, 600.0, 400.0, 200.0)
    p_pcc = {}
    for g in levels:
        plant = DetailedPlant(array=array)
        p_pcc[g] = np.mean([o.p_mw for o in _run(plant, 0.3, **_inputs(g))[-10:]])
        mpp_w = array.max_power_point(g, 25.0).p_mp_w
        assert 0.97 * mpp_w < p_pcc[g] * 1e6 < mpp_w         # array MPP minus 0-3 % conversion losses
    for g in levels:
        assert p_pcc[g] / p_pcc[1000.0] == pytest.approx(g / 1000.0, rel=0.03)


def test_irradiance_step_is_followed_by_the_dc_loop():
    plant = DetailedPlant()
    _run(plant, 0.2, **_inputs(1000.0))
    trace = _run(plant, 2.0, **_inputs(600.0))
    mpp_w = plant.array.max_power_point(600.0, 25.0).p_mp_w
    assert trace[-1].p_dc_mw * 1e6 > 0.99 * mpp_w
    assert all(o.v_dc_v > 500.0 for o in trace)


# ----- DC-link energy balance ------------------------------------------------------------------------------
def test_energy_balance_of_dc_link_and_filter():
    """int P_pv dt = int (P_pcc + losses) dt + change of stored energy, with a Q step and an irradiance step.

    Circuit laws, written here: P_pv = v_pv i_pv; P_pcc = 3/2 Re(v_g i_g*); losses 3/2 (R |i|^2 + R_f |i-i_g|^2
    + R_g |i_g|^2); stored 1/2 C v_pv^2 + 3/4 (L |i|^2 + C_f |v_f|^2 + L_g |i_g|^2) (amplitude-invariant dq).
    """
    prm = DetailedPlantParams(initial_v_dc_v=740.0)
    plant = DetailedPlant(prm)
    h = prm.control_step_s
    r, rf, rg = prm.r_filter_ohm, prm.r_damp_ohm, prm.transformer_r_ohm
    l, cf, lg, c = prm.l_filter_h, prm.c_filter_f, prm.transformer_l_h, prm.c_dc_f

    def energy(s):
        return 0.5 * c * s.v_dc_v ** 2 + 0.75 * (l * abs(s.i_conv_a) ** 2 + cf * abs(s.v_cap_v) ** 2
                                                 + lg * abs(s.i_grid_a) ** 2)

    def powers(s):
        p_pv = s.v_dc_v * s.i_pv_a
        p_pcc = 1.5 * (s.v_grid_v * s.i_grid_a.conjugate()).real
        loss = 1.5 * (r * abs(s.i_conv_a) ** 2 + rf * abs(s.i_conv_a - s.i_grid_a) ** 2
                      + rg * abs(s.i_grid_a) ** 2)
        return p_pv, p_pcc + loss

    plant.initialize(**_inputs(1000.0))
    s0 = plant.state
    e0, (pin_prev, pout_prev) = energy(s0), powers(s0)
    e_in = e_out = 0.0
    schedule = [(0.05, _inputs(1000.0)), (0.05, _inputs(1000.0, q=0.2)), (0.1, _inputs(600.0, q=-0.15))]
    for seconds, inputs in schedule:
        for _ in range(int(round(seconds / h))):
            plant.step(h, **inputs)
            pin, pout = powers(plant.state)
            e_in += 0.5 * h * (pin + pin_prev)
            e_out += 0.5 * h * (pout + pout_prev)
            pin_prev, pout_prev = pin, pout
    stored = energy(plant.state) - e0
    assert abs(stored) > 50.0                 # the stored energy really changed (DC link, filter currents)
    # the residual is the first-order error of the DC-link step (measured: 7.1 J at h = 100 us, 3.5 J at 50 us)
    assert abs(e_in - e_out - stored) < 1.5e-4 * e_in


# ----- Q control -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("g, q_from, q_to", [(1000.0, 0.0, 0.2), (1000.0, 0.2, -0.2), (200.0, 0.0, 0.4),
                                             (600.0, -0.1, 0.1)])
def test_q_step_settles_within_the_current_loop_design_time(g, q_from, q_to):
    plant = DetailedPlant()
    resp = simulate_q_step(plant, q_from_mvar=q_from, q_to_mvar=q_to, irradiance_w_m2=g, after_s=0.1)
    step = q_to - q_from
    assert resp.q_final_mvar == pytest.approx(q_to, abs=0.002 * S_RATING_MVA)
    settling = _settling_s(resp.time_s, resp.q_mvar, resp.q_final_mvar, 0.02 * abs(step))
    assert settling == pytest.approx(resp.settling_s, abs=1e-12)
    assert settling <= plant.current_loop_settling_s          # tau_i ln 50 = 3.9 ms
    overshoot = max(0.0, max((q - resp.q_final_mvar) * math.copysign(1, step) for q in resp.q_mvar))
    assert overshoot < 0.02 * abs(step)
    s_peak = max(math.hypot(p, q) for p, q in zip(resp.p_mw, resp.q_mvar))
    assert s_peak <= S_RATING_MVA
    assert not resp.q_limited


@pytest.mark.parametrize("q_from, q_to", [(0.0, 0.4), (0.2, -0.4), (-0.4, 0.4)])
def test_q_beyond_the_rating_is_limited_real_power_first(q_from, q_to):
    plant = DetailedPlant()
    resp = simulate_q_step(plant, q_from_mvar=q_from, q_to_mvar=q_to, after_s=0.1)
    p_final = resp.p_mw[-1]
    assert p_final > 0.43                                      # P not curtailed for Q
    assert abs(resp.q_final_mvar) == pytest.approx(math.sqrt(S_RATING_MVA ** 2 - p_final ** 2), rel=0.005)
    assert resp.q_limited
    assert resp.peak_s_over_rating <= 1.001                   # transient within 0.1 % of the rating


@pytest.mark.parametrize("g", [1000.0, 200.0])
def test_qcmd_zero_gives_unity_power_factor_at_the_pcc(g):
    plant = DetailedPlant(DetailedPlantParams(initial_v_dc_v=720.0))
    _run(plant, 0.3, **_inputs(g, q=0.15))
    trace = _run(plant, 1.0, **_inputs(g, q=0.0))
    assert max(abs(o.q_mvar) for o in trace[-50:]) < 0.01 * S_RATING_MVA


def test_without_var_compensation_qcmd_zero_is_not_unity_power_factor():
    """The check above can fail: without Q_ref's compensation the filter capacitor's vars reach the PCC."""
    plant = DetailedPlant(DetailedPlantParams(q_compensation=False))
    trace = _run(plant, 0.3, **_inputs(200.0))
    assert trace[-1].q_mvar > 0.03 * S_RATING_MVA


def test_pcc_voltage_changes_and_low_voltage_reduce_the_limit():
    plant = DetailedPlant()
    _run(plant, 0.1, **_inputs(q=0.1))
    trace = _run(plant, 0.2, **_inputs(q=0.1, v=0.95))
    assert trace[-1].q_mvar == pytest.approx(0.1, abs=0.002)
    trace = _run(plant, 0.2, **_inputs(q=0.4, v=0.85))
    s_lim = S_RATING_MVA * 0.85 * 1.1
    assert trace[-1].s_mva == pytest.approx(s_lim, rel=0.005)
    assert trace[-1].q_available_mvar == pytest.approx(math.sqrt(s_lim ** 2 - trace[-1].p_mw ** 2), rel=1e-9)


def test_night_operation_supplies_q_from_the_grid_held_dc_link():
    plant = DetailedPlant()
    trace = _run(plant, 1.0, **_inputs(0.0, q=-0.3))
    last = trace[-1]
    assert last.q_mvar == pytest.approx(-0.3, abs=0.003)
    assert -0.02 * S_RATING_MVA < last.p_mw < 0.0              # only its losses drawn from the grid
    assert last.v_dc_v > 0.95 * plant.params.v_dc_min_v
    assert all(math.isfinite(o.p_mw) for o in trace)


def test_step_split_does_not_change_the_result():
    a, b = DetailedPlant(), DetailedPlant()
    for _ in range(10):
        out_a = a.step(0.01, **_inputs(q=0.1))
    for _ in range(100):
        out_b = b.step(0.001, **_inputs(q=0.1))
    assert out_a.time_s == pytest.approx(out_b.time_s)
    assert out_a.q_mvar == pytest.approx(out_b.q_mvar, abs=1e-6)
    assert out_a.p_mw == pytest.approx(out_b.p_mw, abs=1e-6)


# ----- reduced model ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("g, q", [(1000.0, 0.0), (1000.0, 0.2), (200.0, -0.3), (600.0, 0.4)])
def test_reduced_model_steady_state_matches_detailed(g, q):
    det, red = DetailedPlant(), ReducedPlant()
    out_d = _run(det, 0.3, **_inputs(g, q=q))[-1]
    out_r = _run(red, 0.3, **_inputs(g, q=q))[-1]
    assert out_r.p_mw == pytest.approx(out_d.p_mw, abs=0.003 * S_RATING_MVA)
    assert out_r.q_mvar == pytest.approx(out_d.q_mvar, abs=0.003 * S_RATING_MVA)
    assert out_r.q_available_mvar == pytest.approx(out_d.q_available_mvar, abs=0.005 * S_RATING_MVA)


def test_reduced_q_is_first_order():
    params = ReducedPlantParams(q_time_constant_s=0.01)
    plant = ReducedPlant(params)
    plant.step(0.1, **_inputs(q=0.0))
    out = plant.step(0.01, **_inputs(q=0.2))
    assert out.q_mvar == pytest.approx(0.2 * (1.0 - math.exp(-1.0)), rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1300.0), st.floats(-10.0, 70.0), st.floats(0.8, 1.1),
                          st.floats(-1.0, 1.0), st.floats(0.001, 2.0)), min_size=1, max_size=12))
def test_reduced_model_respects_limits_and_bank_matches_scalar(steps):
    scalar, bank = ReducedPlant(), ReducedPlantBank(3)
    p_prev = math.inf
    for g, t, v, q, dt in steps:
        out = scalar.step(dt, irradiance_w_m2=g, temperature_c=t, v_pcc_pu=v, q_cmd_mvar=q)
        s_lim = S_RATING_MVA * min(1.0, v * 1.1)
        assert out.s_mva <= s_lim * (1 + 1e-9)
        assert out.p_mw <= max(p_prev, out.p_mpp_mw) + 1e-12       # P moves towards what the array gives
        p_prev = out.p_mw
        assert abs(out.q_mvar) <= out.q_available_mvar * (1 + 1e-9) + 1e-12
        outs = bank.step(dt, irradiance_w_m2=np.full(3, g), temperature_c=t, v_pcc_pu=v, q_cmd_mvar=q)
        np.testing.assert_allclose(outs.p_mw, out.p_mw, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(outs.q_mvar, out.q_mvar, rtol=1e-9, atol=1e-12)


def test_reduced_real_power_first():
    plant = ReducedPlant()
    out = _run(plant, 0.5, **_inputs(q=0.5))[-1]
    alone = _run(ReducedPlant(), 0.5, **_inputs(q=0.0))[-1]
    assert out.p_mw == pytest.approx(alone.p_mw, rel=0.01)      # only the extra losses
    assert out.s_mva == pytest.approx(S_RATING_MVA, rel=1e-9)


# ----- interface and bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["detailed", "reduced"])
def test_factory_builds_both_models_with_the_same_interface(model):
    plant = make_plant(model, s_rating_mva=0.5)
    out = plant.step(0.02, **_inputs())
    assert isinstance(out, PlantOutput)
    assert plant.s_rating_mva == 0.5 and plant.time_s == pytest.approx(0.02)
    assert 0.4 < out.p_mw < 0.46 and abs(out.q_mvar) < 0.005


def test_factory_rejects_unknown_model_and_parameter():
    with pytest.raises(PlantParameterError, match="model='fast' is not one of detailed, reduced"):
        make_plant("fast")
    with pytest.raises(PlantParameterError, match="unknown parameter.*l_filter_h.*'reduced'"):
        make_plant("reduced", l_filter_h=1e-4)


@pytest.mark.parametrize("field, value, match", [
    ("l_filter_h", -1e-6, "l_filter_h=-1e-06 must be > 0"),
    ("control_step_s", 1e-3, "control_step_s=0.001 must be <= current_loop_tau_s / 5"),
    ("c_dc_f", math.nan, "c_dc_f=nan must be a finite number"),
    ("v_dc_min_v", 990.0, "v_dc_min_v=990.0 must be below v_dc_max_v"),
])
def test_bad_parameters_are_rejected(field, value, match):
    with pytest.raises(PlantParameterError, match=match):
        DetailedPlantParams(**{field: value})


@pytest.mark.parametrize("model", ["detailed", "reduced"])
@pytest.mark.parametrize("dt, inputs, match", [
    (0.0, _inputs(), "dt_s=0.0"),
    (0.01, _inputs(g=-5.0), "irradiance_w_m2=-5.0"),
    (0.01, _inputs(v=0.0), "v_pcc_pu=0.0"),
    (0.01, _inputs(q=math.inf), "q_cmd_mvar=inf"),
    (0.01, _inputs(t=math.nan), "temperature_c=nan"),
])
def test_bad_step_inputs_are_rejected(model, dt, inputs, match):
    with pytest.raises(PlantInputError, match=match):
        make_plant(model).step(dt, **inputs)


def test_bank_names_the_bad_index():
    bank = ReducedPlantBank(4)
    with pytest.raises(PlantInputError, match=r"v_pcc_pu\[2\]=0.0"):
        bank.step(0.1, irradiance_w_m2=800.0, temperature_c=25.0, v_pcc_pu=np.array([1.0, 1.0, 0.0, 1.0]),
                  q_cmd_mvar=0.0)
    with pytest.raises(PlantInputError, match=r"shape \(3,\)"):
        bank.step(0.1, irradiance_w_m2=np.ones(3), temperature_c=25.0, v_pcc_pu=1.0, q_cmd_mvar=0.0)


def test_q_step_needs_a_step():
    with pytest.raises(PlantInputError, match="must be finite and differ"):
        simulate_q_step(DetailedPlant(), q_from_mvar=0.1, q_to_mvar=0.1)


# ----- command line ----------------------------------------------------------------------------------------
def test_cli_plant_curve_and_step_json(capsys):
    import json

    from pvq_nodes.cli import main
    assert main(["plant", "curve", "--irradiance", "200", "--json"]) == 0
    curve = json.loads(capsys.readouterr().out)
    mpp = thesis_array().max_power_point(200.0, 25.0)
    assert curve["module"] == "LG_Electronics_Inc__LG290N1C_G3"
    assert curve["Pmp_kw"] == pytest.approx(mpp.p_mp_kw) and curve["Voc_v"] == pytest.approx(mpp.v_oc_v)
    assert {"Vmp_v", "Imp_a", "Isc_a"} <= set(curve)
    assert main(["plant", "step", "--q-from", "0", "--q-to", "0.15", "--duration", "0.05", "--json"]) == 0
    step = json.loads(capsys.readouterr().out)
    assert 0.0 < step["settling_s"] <= step["design_settling_s"]
    assert step["overshoot_pct"] < 2.0 and step["peak_s_over_rating"] <= 1.0
    assert step["q_final_mvar"] == pytest.approx(0.15, abs=0.001)


@pytest.mark.parametrize("argv, match", [
    (["plant", "step", "--q-from", "0.1", "--q-to", "0.1"], "no step to measure"),
    (["plant", "curve", "--temperature", "120"], "--temperature 120.0 is outside"),
    (["plant", "step", "--v-pcc", "3"], "--v-pcc 3.0 is outside"),
])
def test_cli_plant_bad_arguments_are_one_line_errors(capsys, argv, match):
    from pvq_nodes.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1
