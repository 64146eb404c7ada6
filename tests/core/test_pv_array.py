"""PV array model (thesis eqs. 2.1-2.2, figure 2.1b) against the module's datasheet and an independent model.

Oracles:

* STC: the datasheet values of the LG290N1C-G3 as recorded in the CEC database (``STC``, ``V_mp_ref``,
  ``I_mp_ref``, ``V_oc_ref``, ``I_sc_ref``), scaled by 22 modules in series and 70 strings.
* 200 W/m2: the CEC entry has no low-irradiance figures, so the expected values come from the Sandia Array
  Performance Model (pvlib ``sapm``) with the Sandia database's parameters for the same module, fitted to
  independent outdoor measurements ("CFV Solar Test Lab, tested 2013"). SAPM is a different, empirical model
  (Isc linear in irradiance, Voc and Vmp logarithmic with a measured diode factor), so agreement is a real
  check of the single-diode scaling with irradiance.
"""

from __future__ import annotations

import math

import numpy as np
import pvlib
import pytest

from pvq_nodes.core.pv_array import (THESIS_MODULE_NAME, MppTable, PerturbObserveMppt, PvArray, PvArrayError,
                                     load_cec_module, thesis_array)

SANDIA_NAME = "LG_LG290N1C_G3__2013_"
NS, NP = 22, 70


@pytest.fixture(scope="module")
def array() -> PvArray:
    return thesis_array()


@pytest.fixture(scope="module")
def sandia_module():
    return pvlib.pvsystem.retrieve_sam("SandiaMod")[SANDIA_NAME]


def _rel(actual: float, expected: float) -> float:
    return abs(actual / expected - 1.0)


# ----- the thesis array ------------------------------------------------------------------------------------
def test_thesis_array_is_450_kw_at_700_v(array):
    plate = array.nameplate
    assert array.modules_in_series == NS and array.strings_in_parallel == NP
    assert plate.p_mp_w == pytest.approx(450e3, rel=0.01)
    assert plate.v_mp_v == pytest.approx(700.0, rel=0.01)
    assert plate.v_oc_v < 1000.0          # within a 1000 V system voltage


def test_stc_matches_datasheet_within_2_percent(array):
    datasheet = load_cec_module(THESIS_MODULE_NAME)
    mpp = array.max_power_point(1000.0, 25.0)
    assert _rel(mpp.p_mp_w, datasheet.p_mp_ref_w * NS * NP) < 0.02
    assert _rel(mpp.v_oc_v, datasheet.v_oc_ref_v * NS) < 0.02
    assert _rel(mpp.i_sc_a, datasheet.i_sc_ref_a * NP) < 0.02
    assert _rel(mpp.v_mp_v, datasheet.v_mp_ref_v * NS) < 0.02
    assert _rel(mpp.i_mp_a, datasheet.i_mp_ref_a * NP) < 0.02


@pytest.mark.parametrize("irradiance_w_m2", [1000.0, 200.0])
def test_against_sandia_measured_model_within_2_percent(array, sandia_module, irradiance_w_m2):
    expected = pvlib.pvsystem.sapm(irradiance_w_m2, 25.0, sandia_module)
    mpp = array.max_power_point(irradiance_w_m2, 25.0)
    assert _rel(mpp.p_mp_w, float(expected["p_mp"]) * NS * NP) < 0.02
    assert _rel(mpp.v_oc_v, float(expected["v_oc"]) * NS) < 0.02
    assert _rel(mpp.i_sc_a, float(expected["i_sc"]) * NP) < 0.02


def test_iv_and_pv_curves_consistent_with_key_points(array):
    for g in (1000.0, 200.0):
        mpp = array.max_power_point(g, 25.0)
        curve = array.iv_curve(g, 25.0, n_points=4001)
        assert curve.current_a[0] == pytest.approx(mpp.i_sc_a, rel=1e-6)
        assert abs(curve.current_a[-1]) < 1e-6 * mpp.i_sc_a               # I(V_oc) = 0
        assert np.all(np.diff(curve.current_a) < 0.0)                      # I-V strictly decreasing
        power = curve.power_w
        k = int(np.argmax(power))
        assert power[k] == pytest.approx(mpp.p_mp_w, rel=1e-4)             # P-V maximum = MPP
        assert curve.voltage_v[k] == pytest.approx(mpp.v_mp_v, abs=2 * (curve.voltage_v[1] - curve.voltage_v[0]))
        assert np.all(np.diff(power[:k]) > 0.0) and np.all(np.diff(power[k + 1:]) < 0.0)  # one maximum


def test_array_is_the_module_scaled_per_figure_2_1b(array):
    """I'_irr = N_P I_irr, I'_0 = N_P I_0, R'_S = N_S/N_P R_S, R'_P = N_S/N_P R_P, a' = N_S a: the array curve
    is the module curve with V x N_S and I x N_P (module solved directly with pvlib)."""
    m = array.module
    module_params = pvlib.pvsystem.calcparams_cec(700.0, 40.0, m.alpha_sc_a_per_c, m.a_ref_v, m.i_l_ref_a,
                                                  m.i_o_ref_a, m.r_sh_ref_ohm, m.r_s_ohm, m.adjust_pct)
    module = pvlib.pvsystem.singlediode(*module_params)
    mpp = array.max_power_point(700.0, 40.0)
    assert mpp.p_mp_w == pytest.approx(float(module["p_mp"]) * NS * NP, rel=1e-9)
    assert mpp.v_oc_v == pytest.approx(float(module["v_oc"]) * NS, rel=1e-9)
    assert mpp.i_sc_a == pytest.approx(float(module["i_sc"]) * NP, rel=1e-9)
    v_module = np.array([0.0, 10.0, 25.0, 30.0, 35.0])
    i_module = pvlib.pvsystem.i_from_v(v_module, *module_params)
    np.testing.assert_allclose(array.current_a(v_module * NS, 700.0, 40.0), i_module * NP, rtol=1e-9, atol=1e-9)


def test_temperature_coefficients_follow_datasheet(array):
    """The CEC fit reproduces the datasheet's P_mp coefficient; its V_oc coefficient is 11 % steeper than the
    datasheet's (-0.131 vs -0.118 V/K per module; Sandia's measurement says -0.1205), hence the looser bound."""
    m = array.module
    at25, at50 = array.max_power_point(1000.0, 25.0), array.max_power_point(1000.0, 50.0)
    gamma_pct_per_c = (at50.p_mp_w / at25.p_mp_w - 1.0) / 25.0 * 100.0
    assert gamma_pct_per_c == pytest.approx(m.gamma_pmp_pct_per_c, rel=0.03)
    beta_v_per_c = (at50.v_oc_v - at25.v_oc_v) / 25.0
    assert beta_v_per_c == pytest.approx(m.beta_oc_v_per_c * NS, rel=0.15)
    assert (at50.i_sc_a - at25.i_sc_a) > 0.0


# ----- fast evaluation -------------------------------------------------------------------------------------
def test_lookup_matches_pvlib(array):
    lookup = array.lookup(830.0, 41.0)
    voltage = np.linspace(0.0, 900.0, 37) + 0.37
    exact = array.current_a(voltage, 830.0, 41.0)
    approx = np.array([lookup.current_and_conductance(float(v))[0] for v in voltage])
    np.testing.assert_allclose(approx, exact, atol=1e-4 * exact[0])
    # conductance = slope of the curve
    v0 = 650.0
    slope = (array.current_a(v0 + 0.01, 830.0, 41.0) - array.current_a(v0 - 0.01, 830.0, 41.0)) / 0.02
    assert lookup.current_and_conductance(v0)[1] == pytest.approx(float(slope), rel=0.02)


def test_mpp_table_matches_singlediode(array):
    table = array.mpp_table()
    assert isinstance(table, MppTable)
    for g, t in [(1000.0, 25.0), (873.0, 51.3), (215.0, 12.2), (61.0, -3.7), (1333.0, 71.1)]:
        mpp = array.max_power_point(g, t)
        assert table.p_mp_w(g, t) == pytest.approx(mpp.p_mp_w, rel=2e-3)
        assert table.v_mp_v(g, t) == pytest.approx(mpp.v_mp_v, rel=2e-3)
    p, v = table.evaluate(np.array([1000.0, 873.0]), np.array([25.0, 51.3]))
    assert p[0] == pytest.approx(table.p_mp_w(1000.0, 25.0), rel=1e-12)
    assert v[1] == pytest.approx(table.v_mp_v(873.0, 51.3), rel=1e-12)
    assert table.p_mp_w(0.0, 25.0) == 0.0


# ----- MPPT ------------------------------------------------------------------------------------------------
def test_perturb_and_observe_settles_at_the_mpp_of_the_array(array):
    """Quasi-static P&O (DC voltage follows the reference exactly) on the true P-V curve."""
    mpp = array.max_power_point(1000.0, 25.0)
    curve = array.lookup(1000.0, 25.0)
    mppt = PerturbObserveMppt(820.0, step_v=2.0, period_s=0.05, v_min_v=500.0, v_max_v=950.0)
    powers = []
    for _ in range(200):
        v = mppt.v_ref_v
        p = v * curve.current_and_conductance(v)[0]
        powers.append(p)
        mppt.update(0.05, p)
    assert min(powers[-20:]) > 0.999 * mpp.p_mp_w
    assert abs(mppt.v_ref_v - mpp.v_mp_v) < 3 * 2.0 + 1e-9


def test_mppt_time_is_passed_in():
    mppt = PerturbObserveMppt(700.0, step_v=1.0, period_s=0.1)
    assert mppt.update(0.05, 1.0) == 700.0          # not yet a period
    assert mppt.update(0.05, 1.0) == 699.0          # first perturbation: downwards
    assert mppt.update(0.1, 2.0) == 698.0           # power rose: keep going
    assert mppt.update(0.1, 1.5) == 699.0           # power fell: reverse
    with pytest.raises(PvArrayError, match="skip a perturbation"):
        mppt.advance(0.2)


# ----- bad input -------------------------------------------------------------------------------------------
def test_unknown_module_names_close_matches():
    with pytest.raises(PvArrayError, match="closest: LG_Electronics_Inc__LG290N1C_G3") as info:
        load_cec_module("LG_Electronics_Inc__LG290N1C_G3x")
    assert "'LG_Electronics_Inc__LG290N1C_G3x' is not in pvlib's CEC module database" in str(info.value)


@pytest.mark.parametrize("kwargs, match", [
    (dict(irradiance_w_m2=-1.0, temperature_c=25.0), "irradiance_w_m2=-1.0"),
    (dict(irradiance_w_m2=math.nan, temperature_c=25.0), "irradiance_w_m2=nan"),
    (dict(irradiance_w_m2=1000.0, temperature_c=150.0), "temperature_c=150.0"),
])
def test_out_of_range_conditions_are_rejected(array, kwargs, match):
    with pytest.raises(PvArrayError, match=match):
        array.max_power_point(**kwargs)


def test_bad_array_counts_are_rejected():
    module = load_cec_module(THESIS_MODULE_NAME)
    with pytest.raises(PvArrayError, match="strings_in_parallel=0"):
        PvArray(module, 22, 0)
    with pytest.raises(PvArrayError, match="modules_in_series=2.5"):
        PvArray(module, 2.5, 70)  # type: ignore[arg-type]


def test_darkness_gives_no_power(array):
    lookup = array.lookup(0.0, 20.0)
    current, _ = lookup.current_and_conductance(700.0)
    assert -0.01 * array.nameplate.i_sc_a < current <= 0.0     # only diode and shunt leakage
    assert array.mpp_table().p_mp_w(0.0, 20.0) == 0.0
