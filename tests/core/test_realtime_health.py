"""The real-time health of a run from synthetic series and log text, without ROS: expected sample counts, the
dispatcher's late and superseded ticks, the clock's lag, and the ok / degraded verdict with its reasons."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace as NS

import pytest

from pvq_nodes.report.realtime_health import (DEFAULT_THRESHOLDS, HealthThresholds, TopicExpectation,
                                              clock_lag_from_log, dispatcher_ticks_from_log, expected_samples,
                                              realtime_health)
from pvq_nodes.report.summary import format_summary, series_from_messages, summarize

TOPICS = [TopicExpectation("/grid/state", 0.02), TopicExpectation("/inverter/bus3/telemetry", 0.02),
          TopicExpectation("/meter/bus4/telemetry", 0.02)]
CALM_CLOCK = {"max_lag_s": 0.002, "dilations": 0, "dilated_s": 0.0}
CALM_TICKS = {"superseded": 0, "late": 0, "max_late_ms": None}


def health(counts, *, dispatcher=CALM_TICKS, clock=CALM_CLOCK, topics=TOPICS, **kw):
    return realtime_health(counts, topics, duration_s=2.0, clock_step_s=0.005, dispatch_period_s=0.25,
                           dispatcher=dispatcher, clock=clock, **kw)


def header(t_s):
    sec = math.floor(t_s)
    return NS(stamp=NS(sec=int(sec), nanosec=int(round((t_s - sec) * 1e9))))


def grid_msg(t_s):
    return NS(header=header(t_s), converged=True, bus=[1, 2], v_pu=[1.0, 0.99], v_substation_pu=1.0,
              p_substation_mw=5.0, q_substation_mvar=2.0, losses_kw=100.0)


def meter_msg(t_s):
    return NS(header=header(t_s), bus=4, p_mw=3.0, q_mvar=1.7, v_pu=0.99)


def synthetic_series(keep_grid):
    """A 2 s run sampled every 0.02 s (t = 0.02 .. 2.0): every meter sample, the grid samples ``keep_grid``
    says to keep."""
    messages = []
    for k in range(1, 101):
        t = round(0.02 * k, 6)
        messages.append(("/meter/bus4/telemetry", meter_msg(t)))
        if keep_grid(k):
            messages.append(("/grid/state", grid_msg(t)))
    return series_from_messages(messages)


# ----- expected counts --------------------------------------------------------------------------------------
def test_expected_samples_from_period_and_duration():
    assert expected_samples(0.02, 2.0) == 100                  # t = 0.02 .. 2.00
    assert expected_samples(0.1, 20.0) == 200
    assert expected_samples(0.25, 2.0, first_at_s=0.25) == 8   # the dispatch ticks 0.25 .. 2.0
    assert expected_samples(0.3, 1.0) == 3                     # 0.3, 0.6, 0.9
    assert expected_samples(0.5, 0.2) == 0                     # no sample within the run
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="period_s"):
            expected_samples(bad, 2.0)
    with pytest.raises(ValueError, match="duration_s"):
        expected_samples(0.1, 0.0)


# ----- verdict ----------------------------------------------------------------------------------------------
def test_a_run_that_kept_up_is_ok_with_its_counts():
    series = synthetic_series(lambda k: True)
    counts = dict(series.message_counts, **{"/inverter/bus3/telemetry": 99})     # the last one raced the end
    record, reasons = health(counts)
    assert reasons == [] and record["result"] == "ok"
    assert record["topics"]["/grid/state"] == {"expected": 100, "recorded": 100, "lost": 0}
    assert record["topics"]["/inverter/bus3/telemetry"]["lost"] == 1
    assert record["lost_samples"] == 1
    assert record["clock"]["max_lag_s"] == 0.002 and record["clock"]["lag_limit_s"] == pytest.approx(0.025)
    json.dumps(record, allow_nan=False)


def test_lost_grid_samples_degrade_the_run_and_name_the_topic():
    # the rtf 4 run: 12 of 100 /grid/state samples in the bag
    series = synthetic_series(lambda k: k % 8 == 0)
    assert series.message_counts["/grid/state"] == 12
    record, reasons = health(dict(series.message_counts, **{"/inverter/bus3/telemetry": 100}))
    assert reasons == ["/grid/state: 12 of 100 samples recorded"]
    assert record["result"] == "degraded" and record["topics"]["/grid/state"]["lost"] == 88
    assert record["topics"]["/meter/bus4/telemetry"]["lost"] == 0


def test_the_sample_threshold_sits_at_95_percent_of_expected_less_the_edge():
    needed = DEFAULT_THRESHOLDS.samples_needed(100)
    assert needed == pytest.approx(0.95 * 99)
    full = {t.topic: 100 for t in TOPICS}
    assert health(dict(full, **{"/grid/state": math.ceil(needed)}))[1] == []
    assert health(dict(full, **{"/grid/state": math.ceil(needed) - 1}))[1] != []
    # a stricter set of thresholds judges the same counts differently
    strict = HealthThresholds(min_sample_fraction=1.0, edge_samples=0)
    assert health(dict(full, **{"/grid/state": 99}), thresholds=strict)[1] == ["/grid/state: 99 of 100 samples "
                                                                                "recorded"]


def test_more_samples_than_the_periods_allow_degrade_the_run():
    # a second run on the same ROS_DOMAIN_ID: its grid states are recorded too (seen: 157 of 100)
    full = {t.topic: 100 for t in TOPICS}
    assert DEFAULT_THRESHOLDS.samples_allowed(100) == pytest.approx(106.0)
    assert health(dict(full, **{"/grid/state": 106}))[1] == []
    assert health(dict(full, **{"/grid/state": 157}))[1] == [
        "/grid/state: 157 samples recorded, 100 expected (another publisher on the run's ROS_DOMAIN_ID?)"]


def test_an_exempt_topic_is_counted_but_not_judged():
    topics = TOPICS[:2] + [TopicExpectation("/meter/bus4/telemetry", 0.02, exempt="faults.events: SIGKILL at 1 s")]
    record, reasons = health({"/grid/state": 100, "/inverter/bus3/telemetry": 100}, topics=topics)
    assert reasons == []
    assert record["topics"]["/meter/bus4/telemetry"]["lost"] == 100
    assert record["topics"]["/meter/bus4/telemetry"]["exempt"].startswith("faults.events")
    assert record["lost_samples"] == 0


def test_superseded_and_late_ticks_degrade_the_run():
    log = ("[WARN] [1.0] [opf_dispatcher]: 2 dispatch tick(s) before 1.25 s superseded: the node did not run in "
           "time (host overloaded?)\n"
           "[WARN] [1.1] [opf_dispatcher]: dispatch due at 1.25 s runs 40 ms of sim time late\n"
           "[INFO] [1.2] [opf_dispatcher]: dispatch 3 at 1.25 s: Qcmd [bus3 +0.5000] Mvar\n"
           "[WARN] [1.3] [opf_dispatcher]: 1 dispatch tick(s) before 1.75 s superseded: the node did not run\n"
           "[WARN] [1.4] [opf_dispatcher]: dispatch due at 1.75 s runs 120 ms of sim time late\n")
    ticks = dispatcher_ticks_from_log(log)
    assert ticks == {"superseded": 3, "late": 2, "max_late_ms": 120}
    record, reasons = health({t.topic: 100 for t in TOPICS}, dispatcher=ticks)
    assert reasons == ["dispatcher: 3 dispatch tick(s) superseded",
                       "dispatcher: 2 dispatch tick(s) late (up to 120 ms of sim time)"]
    assert record["dispatch_ticks"]["superseded"] == 3
    assert dispatcher_ticks_from_log("") == CALM_TICKS
    # a restarted dispatcher (faults.events) is not judged; a run without one has no tick record
    assert health({t.topic: 100 for t in TOPICS}, dispatcher=ticks, dispatcher_exempt="faults.events")[1] == []
    assert health({t.topic: 100 for t in TOPICS}, dispatcher=None)[0]["dispatch_ticks"] is None


def test_clock_lag_from_the_clock_log_and_its_limit():
    log = ("[WARN] [1.0] [scenario_clock]: the clock was held up 0.612 s (wall) at t = 1 s: advancing 0.05 s\n"
           "[INFO] [4.0] [scenario_clock]: reached duration 3 s; ending; the clock was held up 1 time(s), 0.561 s "
           "of sim time dilated; max clock lag 0.612345 s of sim time (before t = 1.005 s)\n")
    clock = clock_lag_from_log(log)
    assert clock == {"max_lag_s": pytest.approx(0.612345), "dilations": 1, "dilated_s": pytest.approx(0.561)}
    record, reasons = health({t.topic: 100 for t in TOPICS}, clock=clock)
    assert reasons == ["clock: lagged its real-time factor by up to 0.612 s of sim time (limit 0.025 s)"]
    assert record["clock"]["dilations"] == 1
    # no such line (the clock did not reach its end): unknown, not judged
    assert clock_lag_from_log("reached duration 3 s; ending")["max_lag_s"] is None
    assert health({t.topic: 100 for t in TOPICS}, clock=clock_lag_from_log(""))[1] == []
    # the limit: a tenth of the dispatch period, at least two clock steps
    assert DEFAULT_THRESHOLDS.clock_lag_limit_s(0.005, 0.25) == pytest.approx(0.025)
    assert DEFAULT_THRESHOLDS.clock_lag_limit_s(0.05, 0.25) == pytest.approx(0.1)


def test_summary_text_says_degraded_with_its_reasons():
    series = synthetic_series(lambda k: k % 8 == 0)
    record, reasons = health(dict(series.message_counts, **{"/inverter/bus3/telemetry": 100}))
    summary = summarize(series, scenario="variable_load", network="thesis", duration_s=2.0, rtf=4.0,
                        extra={"result": "degraded", "degraded_reasons": reasons, "pace": "realtime",
                               "realtime_health": record})
    text = format_summary(summary)
    assert "result: degraded\n  degraded: /grid/state: 12 of 100 samples recorded\n" in text
    assert "real-time health (pace realtime): degraded, 88 samples lost" in text
    assert "/grid/state                  12 of 100 samples" in text
    assert "clock lag                    max 0.0020 s of sim time (limit 0.0250 s), 0 dilation(s)" in text


# ----- a run's record, from its plan, bag counts and logs ----------------------------------------------------
def test_a_runs_health_reads_its_logs_and_excuses_the_nodes_its_faults_cut(tmp_path):
    import dataclasses

    from pvq_nodes.core.fault_events import ProcessEvent
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.execution import RunResult, _realtime_health
    from pvq_nodes.launch.plan import plan_run

    scenario = load_scenario("variable_load")
    scenario = dataclasses.replace(scenario, events=(ProcessEvent(at_s=1.0, node="inverter_bus3"),))
    plan = plan_run(scenario, tmp_path / "run", domain_id=150)
    plan.logs_dir.mkdir(parents=True)
    (plan.logs_dir / "opf_dispatcher.log").write_text(
        "[WARN] [1.0] [opf_dispatcher]: 1 dispatch tick(s) before 1.5 s superseded: the node did not run in time\n")
    (plan.logs_dir / "scenario_clock.log").write_text(
        "[INFO] [2.0] [scenario_clock]: reached duration 2 s; ending; max clock lag 0.001000 s of sim time "
        "(before t = 0.5 s)\n")
    counts = {"/grid/state": 100, "/inverter/bus3/telemetry": 50, "/inverter/bus5/telemetry": 100,
              "/meter/bus2/telemetry": 100, "/meter/bus4/telemetry": 100, "/meter/bus6/telemetry": 60}
    record, reasons = _realtime_health(plan, RunResult(out_dir=plan.out_dir, exit_code=0), counts)
    assert reasons == ["/meter/bus6/telemetry: 60 of 100 samples recorded",
                       "dispatcher: 1 dispatch tick(s) superseded"]
    assert record["topics"]["/inverter/bus3/telemetry"]["exempt"] == "faults.events: SIGKILL at 1 s"
    assert record["clock"]["max_lag_s"] == pytest.approx(0.001)
    assert sorted(record["topics"]) == sorted(counts)
