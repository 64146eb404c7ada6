"""WLS state estimation (pvq_nodes.core.state_estimation, issue 20): exact on a noiseless full measurement set,
against pandapower's WLS estimator on the same noisy set, bad data found and dropped, bad input named."""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pytest
from pandapower.estimation import estimate as pp_estimate

from pvq_nodes.core.powerflow import solve_power_flow
from pvq_nodes.core.state_estimation import EstimationError, Measurement, StateEstimator
from tests.oracles.pandapower_net import run_pandapower_pf, to_pandapower
from tests.oracles.pypower_case import case33bw_network, thesis_network

THESIS_P = {3: 0.3, 5: 0.4}
THESIS_Q = {3: 0.2, 5: -0.1}


def injections(network, result) -> tuple[np.ndarray, np.ndarray]:
    """Net bus injections (MW, Mvar, generator convention) of a power-flow result."""
    s = result.v * np.conj(network.ybus() @ result.v) * network.s_base_mva
    return s.real, s.imag


def full_set(network, result, *, sigma_v=1e-4, sigma_pq=1e-4, rng=None, skip_slack_pq=False) -> list[Measurement]:
    """V, P and Q at every bus (noise of the given sigma when ``rng``)."""
    p, q = injections(network, result)
    out = []
    for k, bus in enumerate(network.bus_numbers):
        noise = (lambda s: rng.normal(0.0, s)) if rng is not None else (lambda s: 0.0)
        out.append(Measurement("v", bus, float(abs(result.v[k])) + noise(sigma_v), sigma_v))
        if skip_slack_pq and k == network.slack_index:
            continue
        out.append(Measurement("p", bus, float(p[k]) + noise(sigma_pq), sigma_pq))
        out.append(Measurement("q", bus, float(q[k]) + noise(sigma_pq), sigma_pq))
    return out


def test_a_noiseless_full_set_gives_the_power_flow_state():
    network = thesis_network()
    result = solve_power_flow(network, p_inv_mw=THESIS_P, q_inv_mvar=THESIS_Q)
    est = StateEstimator(network).estimate(full_set(network, result))
    for k, bus in enumerate(network.bus_numbers):
        assert est.v_pu[bus] == pytest.approx(abs(result.v[k]), abs=1e-8)
        assert est.angle_deg[bus] == pytest.approx(np.degrees(np.angle(result.v[k])), abs=1e-6)
    assert est.objective < 1e-8 and est.dropped == ()


def test_branch_flows_and_one_voltage_observe_a_radial_feeder():
    """On a radial feeder the from-end flows of every branch plus the slack voltage fix the whole state."""
    network = thesis_network()
    result = solve_power_flow(network, p_inv_mw=THESIS_P, q_inv_mvar=THESIS_Q)
    slack = network.slack_bus.number
    meas = [Measurement("v", slack, float(abs(result.v[network.slack_index])), 1e-4)]
    for k, s in enumerate(result.s_from_mva):
        meas += [Measurement("p_flow", k, float(s.real), 1e-4), Measurement("q_flow", k, float(s.imag), 1e-4)]
    est = StateEstimator(network).estimate(meas)
    assert max(abs(est.v_pu[b] - abs(result.v[k])) for k, b in enumerate(network.bus_numbers)) < 1e-8


def test_pandapower_s_wls_estimator_agrees_on_the_same_noisy_set():
    network = case33bw_network()
    result = solve_power_flow(network)
    meas = full_set(network, result, sigma_v=0.004, sigma_pq=0.005, rng=np.random.default_rng(7))
    ours = StateEstimator(network).estimate(meas, drop_bad=False)

    net = to_pandapower(network)
    run_pandapower_pf(net)
    for m in meas:                       # pandapower's bus measurements are in load convention
        value = m.value if m.kind == "v" else -m.value
        pp.create_measurement(net, m.kind, "bus", value, m.sigma, element=m.where)
    assert pp_estimate(net, algorithm="wls", init="flat", tolerance=1e-12, maximum_iterations=50)
    theirs = net.res_bus_est
    worst = max(abs(ours.v_pu[b] - float(theirs.vm_pu[b])) for b in network.bus_numbers)
    assert worst < 1e-7, worst
    worst_angle = max(abs(ours.angle_deg[b] - float(theirs.va_degree[b])) for b in network.bus_numbers)
    assert worst_angle < 1e-5, worst_angle
    # and the estimate is better than the raw voltages it was given
    truth = np.abs(result.v)
    raw = np.array([m.value for m in meas if m.kind == "v"])
    estimated = np.array([ours.v_pu[b] for b in network.bus_numbers])
    assert np.sqrt(np.mean((estimated - truth) ** 2)) < 0.5 * np.sqrt(np.mean((raw - truth) ** 2))
    # uncertainty: every voltage known better than its own meter; the normalised residuals of clean data ~ N(0, 1)
    assert all(0.0 < ours.v_sigma_pu[b] < 0.004 for b in network.bus_numbers)
    finite = [x for x in ours.residuals.values() if np.isfinite(x)]
    assert len(finite) > 0.9 * len(meas) and 0.5 < float(np.std(finite)) < 1.5 and max(map(abs, finite)) < 4.5
    lean = StateEstimator(network).estimate(meas, drop_bad=False, uncertainty=False)
    assert lean.v_pu == ours.v_pu and lean.residuals == {} and lean.v_sigma_pu == {}


def test_a_gross_error_is_found_and_dropped():
    """A spoofed injection (0.5 MW off) among injections, voltages and branch flows: the flows in and out of
    the bus localise it (with injections and voltages alone its neighbours' normalised residuals are as large:
    voltages of 0.002 pu cannot tell where 0.5 MW went)."""
    network = case33bw_network()
    result = solve_power_flow(network)
    rng = np.random.default_rng(3)
    meas = full_set(network, result, sigma_v=0.002, sigma_pq=0.002, rng=rng)
    meas += [Measurement(kind, k, float(getattr(s, part)) + rng.normal(0.0, 0.002), 0.002)
             for k, s in enumerate(result.s_from_mva) for kind, part in (("p_flow", "real"), ("q_flow", "imag"))]
    k = next(i for i, m in enumerate(meas) if m.kind == "p" and m.where == 18)
    spoofed = Measurement("p", 18, meas[k].value - 0.5, meas[k].sigma, name="spoofed p@18")
    meas[k] = spoofed
    est = StateEstimator(network).estimate(meas)
    assert est.dropped == ("spoofed p@18",)
    truth = dict(zip(network.bus_numbers, np.abs(result.v)))
    assert max(abs(est.v_pu[b] - truth[b]) for b in network.bus_numbers) < 0.003
    p, _q = injections(network, result)
    assert est.p_inj_mw[18] == pytest.approx(p[network.bus_index(18)], abs=0.01)
    kept = StateEstimator(network).estimate(meas, drop_bad=False)
    assert kept.dropped == () and abs(kept.p_inj_mw[18] - p[network.bus_index(18)]) > 0.05


@pytest.mark.parametrize("measurement, text", [
    (Measurement("v", 99, 1.0, 0.01), "bus 99 is not in the network"),
    (Measurement("p_flow", 40, 1.0, 0.01), "branch 40 is not one of"),
    (Measurement("x", 2, 1.0, 0.01), "kind must be one of"),
    (Measurement("p", 2, 1.0, 0.0), "sigma > 0"),
])
def test_bad_measurements_are_named(measurement, text):
    network = thesis_network()
    result = solve_power_flow(network)
    with pytest.raises(EstimationError, match=text):
        StateEstimator(network).estimate(full_set(network, result) + [measurement])


def test_too_few_measurements_are_refused():
    network = thesis_network()
    with pytest.raises(EstimationError, match="cannot observe"):
        StateEstimator(network).estimate([Measurement("v", 1, 1.0, 0.01)])
