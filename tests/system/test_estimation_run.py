"""State estimation over real DDS (issue 20): the estimator node between the devices and the dispatcher.

variable_load, lock-step, ``estimation.mode: wls``: the dispatcher meters buses 4 and 6; bus 2 (5 MW, never
metered) is a pseudo-measurement. Checked from the bag: an estimate at every dispatch tick, each used by that
dispatch; its voltages near the feeder's (``/grid/state``, the oracle) and its loads near the meters' and the
case file's; seeded noise, so a second run estimates exactly the same. Then a lost meter: its load becomes a
pseudo-measurement in the estimator, and the dispatcher still has every load.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from tests.system.helpers import domain_ids, injections, messages, read_summary, run_pvq

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 300
domain_id = domain_ids(201, 32, offset=5)


def _t(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def run(out: Path, *extra: str, result: str = "ok") -> dict:
    done = run_pvq("run", "variable_load", "--pace", "lockstep", "--set", "estimation.mode=wls", "--out", str(out),
                   "--domain-id", str(domain_id()), "--no-plots", *extra, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    summary = read_summary(out)
    assert summary["result"] == result, summary["degraded_reasons"]
    return summary


def test_every_dispatch_takes_its_loads_from_that_ticks_estimate(tmp_path: Path):
    summary = run(tmp_path / "a")
    estimates = messages(tmp_path / "a" / "bag", "/estimator/state")
    grid = messages(tmp_path / "a" / "bag", "/grid/state")
    dispatches = summary["dispatches"]
    assert len(dispatches) == 8 and len(estimates) == 8
    by_time = {round(_t(e.header.stamp), 6): e for e in estimates}
    for d in dispatches:
        estimate = by_time[round(d["t_s"], 6)]                  # made in the same step, before the dispatch
        assert estimate.success and estimate.status == "ok", estimate.status
        assert d["estimate_id"] == estimate.estimate_id
        loads = dict(zip(estimate.load_bus, zip(estimate.load_p_mw, estimate.load_q_mvar)))
        assert sorted(loads) == [2, 4, 6]
        assert {b: bool(p) for b, p in zip(estimate.load_bus, estimate.load_pseudo)} == {2: True, 4: False, 6: False}
        assert loads[2][0] == pytest.approx(5.0, abs=0.5)        # the substation's 2 % sees it, not a meter
        sigma = dict(zip(estimate.load_bus, estimate.load_p_sigma_mw))
        assert len(estimate.load_q_sigma_mvar) == 3 and sigma[2] > sigma[4] > 0 and sigma[2] > sigma[6] > 0
        for bus, (p, _q) in d["inputs"]["loads"].items():        # the monitored loads the status shows
            assert loads[int(bus)][0] == pytest.approx(p, abs=1e-9)
        # the voltages the estimate stands for: the grid state its measurements came from (the last before it)
        state = [g for g in grid if _t(g.header.stamp) < d["t_s"] - 1e-9][-1]
        truth = dict(zip(state.bus, state.v_pu))
        for bus, v, sigma in zip(estimate.bus, estimate.v_pu, estimate.v_sigma_pu):
            assert abs(v - truth[bus]) < 4 * sigma + 0.002, (d["t_s"], bus, v, truth[bus], sigma)

    again = run(tmp_path / "b")                                 # lock-step and seeded: the same estimates
    second = messages(tmp_path / "b" / "bag", "/estimator/state")
    assert [list(e.v_pu) for e in second] == [list(e.v_pu) for e in estimates]
    assert [d["q_cmd_mvar"] for d in again["dispatches"]] == [d["q_cmd_mvar"] for d in dispatches]


def test_a_lost_meter_becomes_a_pseudo_measurement(tmp_path: Path):
    preset = tmp_path / "meter6_cut.yaml"
    preset.write_text(yaml.safe_dump({"description": "meter/bus6 telemetry cut from 0.6 s", "faults": {
        "links": [{"link": "meter/bus6", "direction": "uplink", "outages": [{"from_s": 0.6, "to_s": 2.0}]}]}}))
    summary = run(tmp_path / "cut", "--faults", str(preset))
    estimates = messages(tmp_path / "cut" / "bag", "/estimator/state")
    # the outage ends at 2 s (the sample of 2 s gets through); the meter is lost once silent for the telemetry
    # deadline (0.1 s), long before its last sample is stale (1 s): every estimate from 0.75 s on replaces it
    late = [e for e in estimates if 0.6 + 0.1 < _t(e.header.stamp) < 2.0 - 1e-9]
    assert late and all(e.success for e in estimates)
    for e in late:
        assert bool(dict(zip(e.load_bus, e.load_pseudo))[6])
    for d in summary["dispatches"]:
        assert d["estimate_id"] > 0                             # the dispatcher never went without an estimate


def test_meters_and_plants_can_draw_their_own_measurement_error(tmp_path: Path):
    run(tmp_path / "noisy", "--set", "estimation.noise_at=devices")
    bag = tmp_path / "noisy" / "bag"
    for device, bus, load in (("/meter/bus4/telemetry", 4, True), ("/inverter/bus5/telemetry", 5, False)):
        exact = {m.sequence: m.p_mw for m in injections(bag, bus, load=load)}       # what the grid draws
        reported = {m.sequence: m.p_mw for m in messages(bag, device)}
        errors = [reported[k] - exact[k] for k in reported if k in exact]
        sigmas = [max(0.02 * abs(exact[k]), 1e-4) for k in reported if k in exact]
        assert len(errors) > 50 and all(e != 0.0 for e in errors)
        assert all(abs(e) < 6 * s for e, s in zip(errors, sigmas)), device       # the 2 % sigma


def test_the_observability_experiment_compares_what_the_dispatcher_knows(tmp_path: Path):
    out = tmp_path / "obs"
    done = run_pvq("experiment", "observability", "variable_load", "--metering", "0", "--out", str(out),
                   "--domain-id", str(domain_id()), timeout=3 * RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    doc = json.loads((out / "experiment.json").read_text())
    records = {r["knowledge"]: r for r in doc["records"]}
    assert list(records) == ["perfect", "telemetry_0", "se_0"] and not doc["failed"]
    assert records["perfect"]["loss_vs_perfect_pct"] == 0.0 and records["perfect"]["meters"] == 3
    assert records["se_0"]["meters"] == 0 and records["se_0"]["estimates"] == 8
    assert records["se_0"]["estimates_failed"] == 0
    assert records["se_0"]["v_error_max_pu"] < 0.02
    # from the substation alone: the three loads' sum is known, their split only as the pseudo-measurements say
    assert 0.0 < records["se_0"]["load_error_mean_mw"] < 2.0
    assert "v_error_mean_pu" not in records["telemetry_0"]
    for r in records.values():
        assert r["energy_loss_kwh"] > 0 and isinstance(r["loss_vs_perfect_pct"], float)
    assert (out / "experiment_observability.png").stat().st_size > 5000
    assert "se_0" in (out / "experiment.txt").read_text()


def test_a_spoofed_meter_that_authentication_did_not_stop_is_dropped_as_bad_data(tmp_path: Path):
    """Authentication off: an attacker's meter samples (bus 4: P 3 MW, Q -2.5 Mvar, live-stamped) reach the
    estimator among the genuine ones (3 MW, 1.7 Mvar until the 1.1 s fuse). With voltages measured to 1e-4 pu
    (micro-PMU grade), no estimate from the attack's start to the fuse is fooled unawares: where a fake was the
    newest bus-4 sample (a fake every 5 ms of wall time, a genuine one every 20 ms of sim time: most
    estimates), bad data is found. Most estimates locate it and estimate the load from the rest, and one at
    least does. Not every one: voltages at buses 1, 3 and 5 tell a Q error at bus 4 from one at bus 5 by a
    hair, and 3 of 27 estimates in 9 runs dropped inverter 5 and kept the fake (docs/estimation.md, "Bad
    data"; CI saw one at 0.525 s). The window holds the first estimate, which the import of scipy.stats once
    kept from searching at all. With 0.005 pu voltages a Q error on this feeder is detected, not located."""
    summary = run(tmp_path / "fdi", "--set", "security.authenticate=false", "--set", "estimation.v_sigma_pu=0.0001",
                  "--set", "attacks=[{kind: fdi_meter, bus: 4, from_s: 0.1}]", "--pace", "realtime",
                  result="degraded")
    estimates = messages(tmp_path / "fdi" / "bag", "/estimator/state")
    attacked = [e for e in estimates if 0.1 + 0.1 < _t(e.header.stamp) < 1.1]     # the first estimate on
    # at the pace of real time the ticks of a busy host merge: one clean-clone run had a single estimate (1.075 s)
    # in this window instead of three
    assert attacked and all(e.success for e in attacked)
    located = 0
    for e in attacked:
        q4 = dict(zip(e.load_bus, e.load_q_mvar))[4]
        if q4 != pytest.approx(1.7, abs=0.5):                     # the fake's -2.5 taken: never unawares
            assert q4 == pytest.approx(-2.5, abs=0.5) and list(e.dropped), (_t(e.header.stamp), q4, list(e.dropped))
        elif "q@meter/bus4" in list(e.dropped):
            located += 1
    assert located >= 1, [(_t(e.header.stamp), list(e.dropped)) for e in attacked]
    assert summary["attacks"] and summary["estimation"]["mode"] == "wls" and summary["security"]["mode"] == "off"


def test_branch_flow_meters_locate_the_loads_no_meter_reports(tmp_path: Path):
    """No load meter reaches SCADA: from the substation alone the estimator knows the loads' sum and splits it as
    their pseudo-measurements say. With flow meters on branches 2-3 and 4-5 (read from /grid/state, 2 % noise)
    every estimate carries their four measurements, and the loads it gives are several times closer to what the
    meters draw (/physics/injections, the oracle)."""
    def mean_load_error_mw(out: Path, *extra: str) -> float:
        run(out, "--set", "dispatch.monitored_loads=[]", *extra)
        bag = out / "bag"
        draws = {bus: [(_t(m.header.stamp), m.p_mw) for m in injections(bag, bus, load=True)] for bus in (2, 4, 6)}
        errors = []
        estimates = messages(bag, "/estimator/state")
        assert len(estimates) == 8 and all(e.success for e in estimates)
        for e in estimates:
            t_s = _t(e.header.stamp)
            for bus, p_mw, pseudo in zip(e.load_bus, e.load_p_mw, e.load_pseudo):
                assert pseudo
                truth = [p for stamp, p in draws[bus] if stamp <= t_s + 1e-9][-1]
                errors.append(abs(p_mw - truth))
        return sum(errors) / len(errors), estimates

    without, plain = mean_load_error_mw(tmp_path / "plain")
    with_flows, metered = mean_load_error_mw(tmp_path / "flows", "--set", "estimation.branch_meters=[[2, 3], [4, 5]]")
    assert [e.measurements for e in metered] == [e.measurements + 4 for e in plain]
    assert without > 0.3 and with_flows < without / 3, (without, with_flows)


def test_a_meter_reporting_slower_than_the_others_is_not_taken_for_lost(tmp_path: Path):
    """Bus 6's meter reports every 1.5 s (the others every 0.02 s): the bag has its two reports (at its first
    period and at 1.5 s) beside every period's physical draw; the capacitor switched in at 0.6 s reaches SCADA at
    1.5 s. The dispatcher uses the 0.02-s sample until then without calling it stale (1.23 s old at 1.25 s,
    against a 1 s staleness limit), and the estimator never replaces it by its pseudo-measurement."""
    base = yaml.safe_load((Path(__file__).resolve().parents[2] / "pvq_nodes" / "pvq_nodes" / "data" / "scenarios"
                           / "variable_load.yaml").read_text())
    for load in base["loads"]:
        if load["bus"] == 6:
            load["telemetry_period_s"] = 1.5
    scenario = tmp_path / "slow_meter6.yaml"
    scenario.write_text(yaml.safe_dump(base))
    plain = run_pvq("run", str(scenario), "--pace", "lockstep", "--out", str(tmp_path / "plain"), "--domain-id",
                    str(domain_id()), "--no-plots", timeout=RUN_TIMEOUT_S)
    assert plain.returncode == 0, plain.stdout[-2000:] + plain.stderr[-3000:]
    summary = read_summary(tmp_path / "plain")
    assert summary["result"] == "ok", summary["degraded_reasons"]
    bag = tmp_path / "plain" / "bag"
    assert [round(_t(m.header.stamp), 6) for m in messages(bag, "/meter/bus6/telemetry")] == [0.02, 1.5]
    assert len(injections(bag, 6, load=True)) == 100
    for d in summary["dispatches"]:
        assert "meter/bus6" not in d["status"] + d["alarm_text"], (d["t_s"], d["alarm_text"])
        assert d["inputs"]["loads"]["6"] == ([3.0, 1.7] if d["t_s"] < 1.5 else [3.0, -1.2]), d["t_s"]

    done = run_pvq("run", str(scenario), "--pace", "lockstep", "--set", "estimation.mode=wls", "--out",
                   str(tmp_path / "se"), "--domain-id", str(domain_id()), "--no-plots", timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    estimates = messages(tmp_path / "se" / "bag", "/estimator/state")
    assert len(estimates) == 8
    for e in estimates:
        assert not dict(zip(e.load_bus, e.load_pseudo))[6], _t(e.header.stamp)
