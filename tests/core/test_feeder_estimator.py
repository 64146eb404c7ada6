"""The estimator's inputs and outputs (pvq_nodes.core.estimation, issue 20): SCADA samples become WLS
measurements, the estimate gives every load; oracle: pvq's power flow on the thesis feeder."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.estimation import EstimationSpec, FeederEstimator, SubstationSample, measurement_set
from pvq_nodes.core.powerflow import solve_power_flow

P_INV = {3: 0.3, 5: 0.4}
Q_INV = {3: 0.2, 5: -0.1}
LOADS = {2: (4.0, 1.5), 4: (2.5, 1.2), 6: (1.0, 0.4)}


@pytest.fixture(scope="module")
def feeder():
    network = read_case("thesis")
    result = solve_power_flow(network, p_inv_mw=P_INV, q_inv_mvar=Q_INV, loads=LOADS)
    v = {b: abs(result.v[k]) for k, b in enumerate(network.bus_numbers)}
    return network, result, v


def booked(network, result, v, spec, metered=(2, 4, 6), stamp_s=1.0, **kwargs):
    est = FeederEstimator(network, [3, 5], list(metered), spec, staleness_limit_s=0.75, **kwargs)
    for bus in (3, 5):
        est.book.record_inverter(bus, P_INV[bus], stamp_s, q_mvar=Q_INV[bus], v_pu=v[bus], control_mode=0,
                                 s_rating_mva=0.5)
    for bus in metered:
        est.book.record_meter(bus, *LOADS[bus], stamp_s)
    est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]), stamp_s)
    return est


def test_every_load_metered_and_no_noise_gives_the_power_flow(feeder):
    network, result, v = feeder
    out = booked(network, result, v, EstimationSpec(mode="wls", noise=False)).estimate(1.0)
    assert out.success and out.status == "ok" and out.pseudo == () and out.estimate.dropped == ()
    for k, bus in enumerate(network.bus_numbers):
        assert out.estimate.v_pu[bus] == pytest.approx(abs(result.v[k]), abs=1e-8)
    for bus, (p, q) in LOADS.items():
        assert out.loads[bus] == pytest.approx((p, q), abs=1e-6)


def test_an_unmetered_load_is_found_from_the_substation(feeder):
    """Bus 6 unmetered: its pseudo-measurement is the case file's 3 MW (50 % sigma), the truth 1 MW; with exact
    substation and plant measurements the estimate puts the missing load where it is."""
    network, result, v = feeder
    out = booked(network, result, v, EstimationSpec(mode="wls", noise=False), metered=(2, 4)).estimate(1.0)
    assert out.success and out.pseudo == (6,)
    assert out.loads[6][0] == pytest.approx(1.0, abs=0.05)        # from 3 MW expected
    assert out.loads[4][0] == pytest.approx(2.5, abs=0.05)


def test_stale_meters_become_pseudo_or_are_held(feeder):
    network, result, v = feeder
    def meters_stale(spec):
        est = booked(network, result, v, spec)
        assert not est.book.record_meter(4, 2.5, 1.2, 0.1)          # older than the stored one: refused
        for bus in (3, 5):                                           # plants and substation fresh at 2 s
            est.book.record_inverter(bus, P_INV[bus], 2.0, q_mvar=Q_INV[bus], v_pu=v[bus])
        est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]), 2.0)
        return est.estimate(2.0)                                     # meters 1 s old, staleness 0.75 s

    later = meters_stale(EstimationSpec(mode="wls", noise=False))
    assert later.success and set(later.pseudo) == {2, 4, 6} and later.held == ()
    assert sum(p for p, _q in later.loads.values()) == pytest.approx(7.5, abs=0.01)    # the substation's total
    hold = meters_stale(EstimationSpec(mode="wls", noise=False, lost_meter="hold"))
    assert hold.held == (2, 4, 6) and hold.pseudo == ()
    assert hold.loads[6] == pytest.approx(LOADS[6], abs=1e-6)


def test_a_meter_lost_before_it_is_stale_is_replaced_at_once_or_held(feeder):
    """meter_outage's case: bus 6's meter silent 0.25 s, past the 0.1 s telemetry deadline (lost) but within
    the 0.75 s staleness limit; the others report on."""
    network, result, v = feeder

    def bus6_silent(spec, lost_after_s):
        est = FeederEstimator(network, [3, 5], [2, 4, 6], spec, staleness_limit_s=0.75, meter_lost_after_s=lost_after_s)
        est.book.record_meter(6, *LOADS[6], 1.0)
        for bus in (3, 5):
            est.book.record_inverter(bus, P_INV[bus], 1.25, q_mvar=Q_INV[bus], v_pu=v[bus], control_mode=0,
                                     s_rating_mva=0.5)
        for bus in (2, 4):
            est.book.record_meter(bus, *LOADS[bus], 1.25)
        est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]), 1.25)
        return est.estimate(1.25)

    lost = bus6_silent(EstimationSpec(mode="wls", noise=False), 0.1)
    assert lost.pseudo == (6,) and lost.held == ()
    held = bus6_silent(EstimationSpec(mode="wls", noise=False, lost_meter="hold"), 0.1)
    assert held.held == (6,) and held.pseudo == () and held.loads[6] == pytest.approx(LOADS[6], abs=1e-6)
    fresh = bus6_silent(EstimationSpec(mode="wls", noise=False), None)   # default: lost only once stale
    assert fresh.pseudo == () and fresh.held == ()


def test_noise_is_seeded_and_the_weights_follow_the_spec(feeder):
    network, result, v = feeder
    spec = EstimationSpec(mode="wls", seed=7)
    args = dict(substation=SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]),
                plants={b: (P_INV[b], Q_INV[b], v[b]) for b in (3, 5)}, meters={2: LOADS[2], 4: LOADS[4]},
                expected_loads={})
    first, pseudo = measurement_set(network, spec, estimate_id=1, **args)
    again, _ = measurement_set(network, spec, estimate_id=1, **args)
    other, _ = measurement_set(network, spec, estimate_id=2, **args)
    assert [m.value for m in first] == [m.value for m in again] != [m.value for m in other]
    by_label = {m.label: m for m in first}
    assert pseudo == [6] and by_label["p@pseudo/bus6"].value == -3.0            # the case file's load, exact
    assert by_label["p@pseudo/bus6"].sigma == pytest.approx(1.5)
    empty = replace(network, buses=tuple(replace(b, p_load_mw=0.0, q_load_mvar=0.0) if b.number == 2 else b
                                         for b in network.buses))
    zero = {m.label: m for m in measurement_set(empty, spec, estimate_id=1, **{**args, "meters": {4: LOADS[4]}})[0]}
    assert zero["p@zero"].sigma < 1e-5 and zero["p@zero"].value == 0.0 and zero["p@zero"].where == 2
    assert by_label["v@substation"].sigma == spec.v_sigma_pu
    assert by_label["p@inverter/bus3"].sigma == pytest.approx(spec.power_sigma(0.3))
    assert not math.isclose(by_label["p@inverter/bus3"].value, 0.3, abs_tol=1e-12)        # noise added


def test_devices_draw_their_own_error_reproducibly_and_the_estimator_then_adds_none(feeder):
    from pvq_nodes.core.estimation import device_measurement
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import node_parameters

    spec = EstimationSpec(mode="wls", noise_at="devices", seed=3)
    first = device_measurement(spec, "meter_bus4", 17, 2.5, 1.2, 0.98)
    assert first == device_measurement(spec, "meter_bus4", 17, 2.5, 1.2, 0.98)       # a repeat run repeats it
    assert first != device_measurement(spec, "meter_bus4", 18, 2.5, 1.2, 0.98)
    assert first != device_measurement(spec, "meter_bus6", 17, 2.5, 1.2, 0.98)
    draws = np.array([device_measurement(spec, "meter_bus4", k, 2.5, 1.2, 0.98) for k in range(4000)])
    assert draws.mean(axis=0) == pytest.approx([2.5, 1.2, 0.98], abs=3 * 0.05 / math.sqrt(4000) * 2)
    assert draws.std(axis=0) == pytest.approx([spec.power_sigma(2.5), spec.power_sigma(1.2), spec.v_sigma_pu],
                                              rel=0.05)
    network, result, v = feeder                 # the estimator adds nothing to device values, only the RTU's
    measured, _ = measurement_set(network, spec, estimate_id=1, substation=SubstationSample(7.0, 2.0, 1.0),
                                  plants={3: (0.3, 0.1, 1.01)}, meters={4: (2.5, 1.2)}, expected_loads={})
    by_label = {m.label: m for m in measured}
    assert by_label["v@inverter/bus3"].value == 1.01 and by_label["v@substation"].value != 1.0
    scenario = load_scenario("variable_load", overrides={"estimation": {"mode": "wls", "noise_at": "devices"}})
    params = node_parameters(scenario)
    for node in ("inverter_bus3", "meter_bus4"):
        assert EstimationSpec.from_dict(json.loads(params[node]["ros__parameters"]["measurement_noise"])) == \
            scenario.estimation
    assert "measurement_noise" not in node_parameters(load_scenario(
        "variable_load", overrides={"estimation.mode": "wls"}))["meter_bus4"]["ros__parameters"]
    with pytest.raises(ScenarioError, match="must be one of estimator, devices"):
        load_scenario("variable_load", overrides={"estimation": {"mode": "wls", "noise_at": "meters"}})


def test_a_spoofed_meter_is_dropped_as_bad_data(feeder):
    """The bus-4 meter reports 0.5 MW instead of 2.5: with the substation, plants and bus-6 meter it is the
    measurement with the largest normalised residual and is dropped."""
    network, result, v = feeder
    est = booked(network, result, v, EstimationSpec(mode="wls", noise=False, power_sigma_pct=1.0))
    est.book.record_meter(4, 0.5, 1.2, 1.1)
    out = est.estimate(1.1)
    assert out.success and out.estimate.dropped[0] == "p@meter/bus4"
    assert "q@meter/bus4" in out.estimate.dropped          # the sample's other value goes with it
    assert out.loads[4] == pytest.approx(LOADS[4], abs=0.05)      # from the substation and the other meters


def test_an_unobservable_set_is_an_outcome_not_an_exception(feeder):
    network, _result, _v = feeder
    est = FeederEstimator(network, [3, 5], [4, 6], EstimationSpec(mode="wls"), staleness_limit_s=0.75)
    out = est.estimate(1.0)                      # nothing received: no voltage at all
    assert not out.success and out.status.startswith("failed:") and out.loads == {}


def test_the_scenario_section_reaches_the_estimator_and_bad_values_are_named():
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import lockstep_members, node_parameters, recorded_topics

    plain = load_scenario("variable_load")
    assert not plain.estimation.enabled and "state_estimator" not in node_parameters(plain)
    s = load_scenario("variable_load", overrides={"estimation": {"mode": "wls", "seed": 4, "lost_meter": "hold",
                                                                 "power_sigma_pct": 1.5}})
    assert s.estimation == EstimationSpec(mode="wls", seed=4, lost_meter="hold", power_sigma_pct=1.5)
    assert s.node_names.index("state_estimator") < s.node_names.index("opf_dispatcher")
    params = node_parameters(s)
    est = params["state_estimator"]["ros__parameters"]
    assert est["metered_loads"] == [4, 6] and est["plant_buses"] == [3, 5] and est["period_s"] == 0.25
    assert EstimationSpec.from_dict(json.loads(est["estimation"])) == s.estimation
    assert params["opf_dispatcher"]["ros__parameters"]["use_estimate"] is True
    assert "/estimator/state" in recorded_topics(s) and lockstep_members(s) == lockstep_members(plain) + 1
    for overrides, field, words in (
            ({"estimation.mode": "kalman"}, "estimation.mode", "must be one of none, wls"),
            ({"estimation": {"mode": "wls", "v_sigma_pu": 0}}, "estimation.v_sigma_pu", "must be > 0"),
            ({"estimation": {"mode": "wls", "lost_meter": "drop"}}, "estimation.lost_meter", "pseudo, hold"),
            ({"estimation": {"mode": "wls", "seed": -1}}, "estimation.seed", "must be >= 0"),
            ({"estimation": {"mode": "wls", "sigma": 1}}, "estimation.sigma", "sigma")):
        with pytest.raises(ScenarioError, match=words) as info:
            load_scenario("variable_load", overrides=overrides)
        assert info.value.field == field, (overrides, info.value.field)


def test_a_loads_pseudo_profile_is_what_the_estimator_expects(feeder, tmp_path):
    from pvq_nodes.core.profiles import Profile
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import node_parameters

    network, result, v = feeder
    pseudo = {6: (Profile((0.0, 10.0), (1.2, 3.2)), Profile((0.0,), (0.3,)))}
    est = FeederEstimator(network, [3, 5], [2, 4], EstimationSpec(mode="wls", noise=False), staleness_limit_s=0.75,
                          pseudo=pseudo)
    for bus in (3, 5):
        est.book.record_inverter(bus, P_INV[bus], 1.0, q_mvar=Q_INV[bus], v_pu=v[bus])
    for bus in (2, 4):
        est.book.record_meter(bus, *LOADS[bus], 1.0)
    est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]), 1.0)
    out = est.estimate(1.0)
    assert out.pseudo == (6,) and out.loads[6][0] == pytest.approx(1.0, abs=0.05)
    # its measurement: the profile at 1 s (1.4 MW, 0.3 Mvar), not the case file's 3 MW
    measured, _ = measurement_set(network, est.spec, estimate_id=1, substation=None, plants={}, meters={},
                                  expected_loads={6: (1.4, 0.3)})
    assert {m.label: m.value for m in measured}["p@pseudo/bus6"] == -1.4

    s = load_scenario("variable_load", overrides={
        "estimation.mode": "wls", "loads": [{"bus": 2, "pseudo": {"t_s": [0, 1], "p_mw": [4.0, 4.5],
                                                                  "q_mvar": [1.5, 1.5]}}, {"bus": 4}, {"bus": 6}],
        "dispatch.monitored_loads": [4, 6]})
    assert s.loads[0].pseudo[0].value(0.5) == pytest.approx(4.25)
    entries = json.loads(node_parameters(s)["state_estimator"]["ros__parameters"]["pseudo_profiles"])
    assert entries == [{"bus": 2, "p_t_s": [0.0, 1.0], "p_mw": [4.0, 4.5], "q_t_s": [0.0, 1.0], "q_mvar": [1.5, 1.5]}]
    with pytest.raises(ScenarioError, match="loads.0..pseudo"):
        load_scenario("variable_load", overrides={"loads": [{"bus": 2, "pseudo": 5}]})


def test_without_uncertainty_the_state_is_the_same_and_the_sigmas_are_left_out(feeder):
    network, result, v = feeder
    full = booked(network, result, v, EstimationSpec(mode="wls", seed=3)).estimate(1.0)
    lean = booked(network, result, v, EstimationSpec(mode="wls", seed=3, uncertainty=False)).estimate(1.0)
    assert lean.estimate.v_pu == pytest.approx(full.estimate.v_pu, abs=1e-12)
    assert full.estimate.v_sigma_pu and not lean.estimate.v_sigma_pu and not lean.estimate.residuals


def test_branch_flow_meters_find_the_unmetered_loads(feeder):
    """No load meter at all: the substation alone puts the 7.5 MW of loads where their pseudo-measurements
    (the case file's 5, 2.5 and 3 MW against a true 4, 2.5 and 1) say; with the from-end flows of branches 2-3
    and 4-5 (pvq's power flow, exact, weighted with their 2 %) each load is where it is, but for the pull of its
    50 % pseudo-measurement."""
    from pvq_nodes.core.estimation import branch_meter_positions
    from pvq_nodes.core.one_line import branch_flows

    network, result, v = feeder
    pairs = ((2, 3), (4, 5))
    positions = branch_meter_positions(network, pairs)
    flows = branch_flows(network, np.abs(result.v), np.rad2deg(np.angle(result.v)))
    metered = {pos: (float(flows.p_from_mw[pos]), float(flows.q_from_mvar[pos])) for pos in positions}

    def loads_estimated(branch_meters):
        spec = EstimationSpec(mode="wls", noise=False, branch_meters=pairs if branch_meters else ())
        est = FeederEstimator(network, [3, 5], [], spec, staleness_limit_s=0.75)
        for bus in (3, 5):
            est.book.record_inverter(bus, P_INV[bus], 1.0, q_mvar=Q_INV[bus], v_pu=v[bus])
        est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1],
                                               metered if branch_meters else {}), 1.0)
        out = est.estimate(1.0)
        assert out.success and out.pseudo == (2, 4, 6)
        labels = {m for m in out.estimate.residuals}
        assert ("p_flow@branch2-3" in labels) == branch_meters
        return out

    without, with_flows = loads_estimated(False), loads_estimated(True)
    error = {name: max(abs(out.loads[b][0] - LOADS[b][0]) for b in LOADS)
             for name, out in (("without", without), ("with", with_flows))}
    assert error["without"] > 1.0 and error["with"] < 0.02, error
    for k, bus in enumerate(network.bus_numbers):
        assert with_flows.estimate.v_pu[bus] == pytest.approx(abs(result.v[k]), abs=1e-4)


def test_branch_meters_are_named_against_the_case():
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import node_parameters

    s = load_scenario("variable_load", overrides={"estimation": {"mode": "wls", "branch_meters": [[1, 2], [3, 4]]}})
    assert s.estimation.branch_meters == ((1, 2), (3, 4))
    from pvq_nodes.core.scenario.summary import scenario_summary_text
    assert "branch-flow meters 1-2, 3-4" in scenario_summary_text(s)
    est = node_parameters(s)["state_estimator"]["ros__parameters"]
    assert EstimationSpec.from_dict(json.loads(est["estimation"])).branch_meters == ((1, 2), (3, 4))
    for meters, field, words in (([[2, 1]], "estimation.branch_meters[0]", r"runs from bus 1 to bus 2.*write \[1, 2\]"),
                                 ([[1, 2], [2, 6]], "estimation.branch_meters[1]", r"\[2, 6\] is not a branch of"),
                                 ([[1, 2], [1, 2]], "estimation.branch_meters[1]", "metered twice"),
                                 ([[1]], "estimation.branch_meters[0]", "must be a \\[from_bus, to_bus\\] pair"),
                                 ("1-2", "estimation.branch_meters", "must be a list of"),
                                 ([[1, "2"]], "estimation.branch_meters[0][1]", "must be an integer")):
        with pytest.raises(ScenarioError, match=words) as info:
            load_scenario("variable_load", overrides={"estimation": {"mode": "wls", "branch_meters": meters}})
        assert info.value.field == field, (meters, info.value.field)


def test_a_slow_meter_is_lost_only_once_its_own_report_is_overdue(feeder):
    """Bus 6's meter reports every second: 0.5 s after its last sample it is not lost with that allowance, and
    is without it (the base 0.1 s); past its own period plus the deadline it is lost either way."""
    network, result, v = feeder

    def pseudo_at(now_s, allowance):
        est = FeederEstimator(network, [3, 5], [2, 4, 6], EstimationSpec(mode="wls", noise=False),
                              staleness_limit_s=2.0, meter_lost_after_s=0.1, meter_allowance_s=allowance)
        est.book.record_meter(6, *LOADS[6], 1.0)
        for bus in (3, 5):
            est.book.record_inverter(bus, P_INV[bus], now_s, q_mvar=Q_INV[bus], v_pu=v[bus])
        for bus in (2, 4):
            est.book.record_meter(bus, *LOADS[bus], now_s)
        est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]), now_s)
        return est.estimate(now_s).pseudo

    assert pseudo_at(1.5, {6: 0.98}) == () and pseudo_at(1.5, None) == (6,)
    assert pseudo_at(2.2, {6: 0.98}) == (6,)


def test_a_meter_may_report_at_its_own_period():
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import node_parameters

    def with_bus6(period, **extra):
        return load_scenario("variable_load", overrides={"loads": [
            {"bus": 2}, {"bus": 4}, {"bus": 6, "telemetry_period_s": period}], **extra})

    s = with_bus6(0.5, **{"estimation": {"mode": "wls"}})
    assert s.meter_period_s(6) == 0.5 and s.meter_period_s(4) == s.telemetry_period_s == 0.02
    assert s.meter_allowance_s([4, 6]) == {6: pytest.approx(0.48)}
    params = {name: p["ros__parameters"] for name, p in node_parameters(s).items()}
    assert params["meter_bus6"]["report_period_s"] == 0.5 and "report_period_s" not in params["meter_bus4"]
    for node in ("opf_dispatcher", "state_estimator"):
        assert params[node]["meter_allowance_bus"] == [6]
        assert params[node]["meter_allowance_s"] == [pytest.approx(0.48)]
    assert "meter_allowance_bus" not in node_parameters(load_scenario("variable_load"))["opf_dispatcher"][
        "ros__parameters"]
    from pvq_nodes.core.scenario.summary import scenario_summary_text
    assert "reports to SCADA every 0.5 s" in scenario_summary_text(s)
    for period, words in ((0.03, "whole multiple of the scenario's telemetry_period_s = 0.02"),
                          (0.01, "whole multiple"), (0, "must be > 0"), (1e6, "must be <= 86400")):
        with pytest.raises(ScenarioError, match=words) as info:
            with_bus6(period)
        assert info.value.field == "loads[2].telemetry_period_s"


def test_the_estimate_lead_is_a_scenario_choice_of_at_least_a_clock_step():
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import node_parameters

    def lead(**section):
        s = load_scenario("variable_load", overrides={"estimation": {"mode": "wls", **section}})
        return node_parameters(s)["state_estimator"]["ros__parameters"]["estimate_lead_s"]

    assert lead() == 0.02 and lead(lead_s=0.1) == 0.1
    assert lead(lead_s=0.0) == 0.005              # variable_load's clock step: the timer fires on its samples
    with pytest.raises(ScenarioError, match="must be < dispatch.period_s = 0.25") as info:
        lead(lead_s=0.25)
    assert info.value.field == "estimation.lead_s"


def test_each_load_estimate_carries_a_sigma_its_errors_bear_out(feeder):
    """Bus 6 unmetered: over 300 seeded noise draws the estimated loads' errors spread as their sigmas say
    (within 20 %), and the pseudo-measured load is the least certain; without uncertainty the sigmas are NaN."""
    network, result, v = feeder
    errors, sigmas = {2: [], 4: [], 6: []}, {}
    for seed in range(300):
        out = booked(network, result, v, EstimationSpec(mode="wls", seed=seed, bad_data=False),
                     metered=(2, 4)).estimate(1.0)
        for bus in errors:
            errors[bus].append(out.loads[bus][0] - LOADS[bus][0])
        sigmas = {bus: out.load_sigmas[bus][0] for bus in errors}     # the same weights every draw
    for bus in errors:
        assert np.std(errors[bus]) == pytest.approx(sigmas[bus], rel=0.2), bus
    assert sigmas[6] > 2 * max(sigmas[2], sigmas[4])
    lean = booked(network, result, v, EstimationSpec(mode="wls", uncertainty=False)).estimate(1.0)
    assert all(math.isnan(p) and math.isnan(q) for p, q in lean.load_sigmas.values())


def test_a_real_time_budget_bounds_the_search_for_bad_data(feeder):
    """The spoofed bus-4 meter again: with no wall time to spare the estimate is returned undropped, flagged
    and said so in its status; the lock-step default (no budget) drops it as before."""
    network, result, v = feeder
    spec = EstimationSpec(mode="wls", noise=False, power_sigma_pct=1.0)
    for budget_s in (None, 0.0):
        est = booked(network, result, v, spec, budget_s=budget_s)
        est.book.record_meter(4, 0.5, 1.2, 1.1)
        out = est.estimate(1.1)
        if budget_s is None:
            assert out.estimate.dropped[0] == "p@meter/bus4" and not out.estimate.search_cut
    assert out.success and out.estimate.search_cut and out.estimate.dropped == ()
    assert "bad-data search cut short" in out.status


FIRST_ESTIMATE_SCRIPT = """
import json, sys
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.estimation import EstimationSpec, FeederEstimator, SubstationSample
from pvq_nodes.core.powerflow import solve_power_flow
p_inv, q_inv, loads = {3: 0.3, 5: 0.4}, {3: 0.2, 5: -0.1}, {2: (4.0, 1.5), 4: (2.5, 1.2), 6: (1.0, 0.4)}
network = read_case("thesis")
result = solve_power_flow(network, p_inv_mw=p_inv, q_inv_mvar=q_inv, loads=loads)
v = {b: abs(result.v[k]) for k, b in enumerate(network.bus_numbers)}
est = FeederEstimator(network, [3, 5], [2, 4, 6], EstimationSpec(mode="wls", noise=False, power_sigma_pct=1.0),
                      staleness_limit_s=0.75, budget_s=float(sys.argv[1]))
for bus in (3, 5):
    est.book.record_inverter(bus, p_inv[bus], 1.0, q_mvar=q_inv[bus], v_pu=v[bus], control_mode=0, s_rating_mva=0.5)
for bus in (2, 6):
    est.book.record_meter(bus, *loads[bus], 1.0)
est.book.record_meter(4, 0.5, 1.2, 1.0)
est.record_substation(SubstationSample(result.p_substation_mw, result.q_substation_mvar, v[1]), 1.0)
out = est.estimate(1.0)
print(json.dumps({"cut": out.estimate.search_cut, "dropped": list(out.estimate.dropped),
                  "stats": "scipy.stats" in sys.modules}))
"""


def test_the_first_estimate_of_a_process_searches_for_bad_data_within_a_real_time_budget():
    """A fresh process (the estimator node's first estimate): the spoofed bus-4 meter is found within the
    budget of a real-time tick (0.25 s, thesis dispatch period at real-time factor 1). Before, the chi-square
    threshold imported scipy.stats there (0.59 s), the budget ran out before the search began, and the first
    estimate after an attack kept the fake in every one of 3 real-time runs (docs/estimation.md)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", FIRST_ESTIMATE_SCRIPT, "0.25"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert not out["cut"] and out["dropped"][0] == "p@meter/bus4", out
    assert not out["stats"]


def test_the_chi_square_threshold_is_scipy_stats_quantile():
    from scipy.stats import chi2

    from pvq_nodes.core.state_estimation import CHI2_CONFIDENCE, _chi2_quantile

    for dof in (1, 2, 7, 13, 250, 5000):
        assert _chi2_quantile(dof) == pytest.approx(float(chi2.ppf(CHI2_CONFIDENCE, dof)), rel=1e-12)
