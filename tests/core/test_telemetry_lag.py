"""LagWatch (issue 16's delay attack): an input whose genuine samples fall behind the others is found, a
receiver held up with every input is not, and a link's own latency is allowed."""

from __future__ import annotations

from pvq_nodes.core.telemetry_lag import LAG_RUN, LagWatch

NAMES = ("inverter/bus3", "meter/bus4", "meter/bus6")
PERIOD_S = 0.02


def feed(watch: LagWatch, t_s: float, delays: dict[str, float]) -> dict[str, float]:
    """One telemetry period: every input's sample stamped ``t_s - delay``, in name order; the lags reported."""
    found = {}
    for name in NAMES:
        lag = watch.note(name, t_s - delays.get(name, 0.0))
        if lag is not None:
            found[name] = lag
    return found


def test_a_delayed_input_is_found_after_a_run_of_lagging_samples():
    watch = LagWatch(NAMES)
    reports = [feed(watch, k * PERIOD_S, {"meter/bus4": 0.5} if k >= 10 else {}) for k in range(30)]
    assert all(not r for r in reports[:10 + LAG_RUN - 1])
    assert reports[10 + LAG_RUN - 1] == {"meter/bus4": 0.5}              # the fifth lagging sample in a row
    assert all(set(r) == {"meter/bus4"} for r in reports[10 + LAG_RUN:])
    assert watch.max_lag_s["meter/bus4"] == 0.5 and watch.max_lag_s["meter/bus6"] == 0.0


def test_a_receiver_held_up_with_every_input_is_no_attack():
    watch = LagWatch(NAMES)
    for k in range(10):
        assert not feed(watch, k * PERIOD_S, {})
    # 0.4 s held up: the queued samples of all inputs arrive together, the newest first on none of them
    for k in range(10, 30):
        assert not feed(watch, k * PERIOD_S, {})


def test_a_link_with_its_own_latency_is_allowed_it_and_a_short_burst_is_forgiven():
    watch = LagWatch(NAMES, allowance_s={"meter/bus6": 0.3})
    assert not any(feed(watch, k * PERIOD_S, {"meter/bus6": 0.3}) for k in range(30))
    watch = LagWatch(NAMES)
    burst = [feed(watch, k * PERIOD_S, {"meter/bus4": 0.5} if 5 <= k < 5 + LAG_RUN - 1 else {}) for k in range(20)]
    assert not any(burst)                                                 # 4 late samples, then on time again
    assert watch.note("substation", 1e9) is None and watch.note("meter/bus4", float("nan")) is None


def test_the_tolerance_grows_with_the_wall_time_a_real_time_run_may_lag():
    from pvq_nodes.core.telemetry_lag import LAG_TOLERANCE_S, lag_tolerance_s
    assert lag_tolerance_s(None) == LAG_TOLERANCE_S                       # lock-step
    assert lag_tolerance_s(0.5) == LAG_TOLERANCE_S + 0.125 < 0.48         # the thesis' rtf: a 0.5 s delay is seen
    watch = LagWatch(NAMES, tolerance_s=lag_tolerance_s(8.0))             # rtf 8: a starved meter 0.15 s behind
    assert not any(feed(watch, k * PERIOD_S, {"meter/bus6": 0.15}) for k in range(30))
