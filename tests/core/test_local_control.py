"""Local control (pvq_nodes.core.local_control): the fallback spec and each mode's reactive power.

Expected values are computed here from the definitions (IEEE 1547-2018 Category B points, P*tan(acos(pf)),
sqrt(S^2 - P^2)), not taken from the module.
"""

from __future__ import annotations

import json
import math

import pytest

from pvq_nodes.core.local_control import FallbackSpec, FallbackSpecError, implied_q_mvar, volt_var_q_mvar

S_MVA = 0.5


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
