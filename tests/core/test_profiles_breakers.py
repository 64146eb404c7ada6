"""Profiles (piecewise-linear inputs) and the breaker panel (timed breaker logic, thesis 4.3 / 5.3)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvq_nodes.core.breakers import (BreakerAction, BreakerError, BreakerPanel, LoadBranch, OperationResult,
                                     ScheduledOperation)
from pvq_nodes.core.profiles import Profile, ProfileError


# ================================================================================================
# Profile
# ================================================================================================
def test_constant_profile_is_the_same_everywhere():
    profile = Profile.constant(20.0)
    assert profile.t_s == (0.0,) and profile.values == (20.0,)
    for t in (-5.0, 0.0, 0.3, 1e6):
        assert profile.value(t) == 20.0


def test_ramp_interpolates_and_holds_outside():
    ramp = Profile((0.0, 2.0), (50.0, 1000.0))
    assert ramp.value(0.0) == 50.0
    assert ramp.value(1.0) == pytest.approx(525.0)
    assert ramp.value(0.5) == pytest.approx(50.0 + 950.0 / 4)
    assert ramp.value(2.0) == 1000.0
    assert ramp.value(-1.0) == 50.0      # held before the first point
    assert ramp.value(7.0) == 1000.0     # held after the last point


def test_profile_breakpoints_are_hit_exactly():
    profile = Profile((0.0, 0.5, 1.0, 3.0), (1.0, 4.0, -2.0, 0.0))
    for t, v in zip(profile.t_s, profile.values):
        assert profile.value(t) == v


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-10**6, 10**6), min_size=1, max_size=12, unique=True), st.data())
def test_profile_matches_numpy_interp(times_ms, data):
    """Oracle: numpy.interp (linear, holds the end values outside the span). Times on a 1 ms grid, as
    numpy.interp itself overflows for subnormal breakpoint spacings."""
    times = [t / 1000.0 for t in sorted(times_ms)]
    values = data.draw(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=len(times), max_size=len(times)))
    profile = Profile(tuple(times), tuple(values))
    probes = data.draw(st.lists(st.floats(-2e3, 2e3, allow_nan=False), min_size=1, max_size=20))
    for t in probes + times:
        assert profile.value(t) == pytest.approx(float(np.interp(t, times, values)), rel=1e-9, abs=1e-6)


@pytest.mark.parametrize("t_s, values, fragment", [
    ((), (), "at least one point"),
    ((0.0, 1.0), (1.0,), "same length"),
    ((0.0, 0.0), (1.0, 2.0), "strictly increasing"),
    ((1.0, 0.5), (1.0, 2.0), "strictly increasing"),
    ((0.0, math.nan), (1.0, 2.0), "t_s[1]"),
    ((0.0,), (math.inf,), "value[0]"),
    ((0.0,), (True,), "value[0]"),
    ((0.0,), ("1",), "value[0]"),
])
def test_profile_rejects_bad_points(t_s, values, fragment):
    with pytest.raises(ValueError, match=None) as info:
        Profile(t_s, values)
    assert fragment in str(info.value)


def test_profile_is_frozen_and_converts_to_float():
    profile = Profile((0, 2), (50, 1000))
    assert all(isinstance(x, float) for x in profile.t_s + profile.values)
    with pytest.raises(dataclasses.FrozenInstanceError):
        profile.t_s = (1.0,)  # type: ignore[misc]


def test_from_spec_number_and_mapping():
    assert Profile.from_spec(1000, "irr") == Profile.constant(1000.0)
    assert Profile.from_spec(2.5, "irr").value(9.0) == 2.5
    spec = {"t_s": [0, 2], "value": [1000, 50]}
    profile = Profile.from_spec(spec, "irr")
    assert profile == Profile((0.0, 2.0), (1000.0, 50.0))
    assert profile.to_spec() == {"t_s": [0.0, 2.0], "value": [1000.0, 50.0]}
    assert spec == {"t_s": [0, 2], "value": [1000, 50]}      # input not mutated


@pytest.mark.parametrize("spec, field", [
    ("1000", "plants[0].irradiance_w_m2"),
    (None, "plants[0].irradiance_w_m2"),
    (True, "plants[0].irradiance_w_m2"),
    (math.nan, "plants[0].irradiance_w_m2"),
    ([0, 1], "plants[0].irradiance_w_m2"),
    ({"t_s": [0, 1]}, "plants[0].irradiance_w_m2"),
    ({"t_s": [0, 1], "value": [1, 2], "extra": 1}, "plants[0].irradiance_w_m2"),
    ({"t_s": 0, "value": [1]}, "plants[0].irradiance_w_m2.t_s"),
    ({"t_s": [0, "a"], "value": [1, 2]}, "plants[0].irradiance_w_m2.t_s[1]"),
    ({"t_s": [0, 1], "value": [1, math.inf]}, "plants[0].irradiance_w_m2.value[1]"),
    ({"t_s": [1, 0], "value": [1, 2]}, "plants[0].irradiance_w_m2"),
    ({"t_s": [0, 1], "value": [1]}, "plants[0].irradiance_w_m2"),
    ({"t_s": [], "value": []}, "plants[0].irradiance_w_m2"),
])
def test_from_spec_errors_name_the_field(spec, field):
    with pytest.raises(ValueError) as info:
        Profile.from_spec(spec, "plants[0].irradiance_w_m2")
    assert isinstance(info.value, ProfileError)
    assert info.value.field == field
    assert str(info.value).startswith(field + ": ")


# ================================================================================================
# BreakerAction, LoadBranch, ScheduledOperation
# ================================================================================================
@pytest.mark.parametrize("text, action", [("open", BreakerAction.OPEN), ("close", BreakerAction.CLOSE),
                                          ("OPEN", BreakerAction.OPEN), (" Close ", BreakerAction.CLOSE)])
def test_action_parse(text, action):
    assert BreakerAction.parse(text) is action


@pytest.mark.parametrize("text", ["opened", "", "shut", None, 1, True])
def test_action_parse_rejects(text):
    with pytest.raises(ValueError, match="open, close"):
        BreakerAction.parse(text)


def test_branch_and_operation_validation():
    with pytest.raises(BreakerError):
        LoadBranch("", 1.0, 0.0, True)
    with pytest.raises(BreakerError, match="p_mw"):
        LoadBranch("B", math.nan, 0.0, True)
    with pytest.raises(BreakerError, match="closed"):
        LoadBranch("B", 1.0, 0.0, 1)  # type: ignore[arg-type]
    op = ScheduledOperation(1, "B", "open")  # type: ignore[arg-type]
    assert op.at_s == 1.0 and op.action is BreakerAction.OPEN


# ================================================================================================
# BreakerPanel
# ================================================================================================
def _bus4_panel() -> BreakerPanel:
    branches = [LoadBranch("BRK4a", 3.0, 1.7, True), LoadBranch("BRK4b", 1.0, 0.0, False)]
    schedule = [ScheduledOperation(1.1, "BRK4a", BreakerAction.OPEN),
                ScheduledOperation(1.1, "BRK4b", BreakerAction.CLOSE)]
    return BreakerPanel(branches, schedule)


def test_panel_rejects_duplicates_and_unknown_schedule_names():
    with pytest.raises(BreakerError, match="duplicate breaker name 'A'"):
        BreakerPanel([LoadBranch("A", 1, 0, True), LoadBranch("A", 2, 0, False)], [])
    with pytest.raises(BreakerError, match=r"schedule\[1\].*'C'.*A, B"):
        BreakerPanel([LoadBranch("A", 1, 0, True), LoadBranch("B", 2, 0, False)],
                     [ScheduledOperation(0.1, "A", BreakerAction.OPEN),
                      ScheduledOperation(0.2, "C", BreakerAction.OPEN)])


def test_panel_sums_closed_branches():
    panel = BreakerPanel([LoadBranch("A", 3.0, 1.7, True), LoadBranch("B", 1.0, -1.2, True),
                          LoadBranch("C", 10.0, 5.0, False)])
    assert panel.names == ("A", "B", "C")
    assert panel.closed == (True, True, False)
    assert panel.p_mw == pytest.approx(4.0)
    assert panel.q_mvar == pytest.approx(0.5)
    assert BreakerPanel([LoadBranch("C", 10.0, 5.0, False)]).p_mw == 0.0


def test_advance_applies_each_operation_once_in_time_order():
    branches = [LoadBranch("A", 1.0, 0.5, False)]
    # given out of order: close at 0.2, open at 0.5, close at 0.9
    schedule = [ScheduledOperation(0.5, "A", BreakerAction.OPEN), ScheduledOperation(0.9, "A", BreakerAction.CLOSE),
                ScheduledOperation(0.2, "A", BreakerAction.CLOSE)]
    panel = BreakerPanel(branches, schedule)
    assert panel.advance(0.1) == [] and panel.closed == (False,)
    assert [op.at_s for op in panel.advance(0.2)] == [0.2] and panel.closed == (True,)
    assert panel.advance(0.2) == []                       # not applied twice
    assert panel.operate("A", "open").success and panel.closed == (False,)
    assert panel.advance(0.3) == [] and panel.closed == (False,)   # a manual change is not undone
    applied = panel.advance(10.0)                          # two at once, in time order
    assert [op.at_s for op in applied] == [0.5, 0.9]
    assert panel.closed == (True,)
    assert panel.advance(0.0) == [] and panel.closed == (True,)    # clock going backwards undoes nothing
    assert panel.pending == ()


def test_advance_keeps_given_order_at_equal_times():
    panel = BreakerPanel([LoadBranch("A", 1.0, 0.0, True)],
                         [ScheduledOperation(0.5, "A", BreakerAction.OPEN),
                          ScheduledOperation(0.5, "A", BreakerAction.CLOSE)])
    assert [op.action for op in panel.advance(0.5)] == [BreakerAction.OPEN, BreakerAction.CLOSE]
    assert panel.closed == (True,)


def test_panel_does_not_mutate_inputs():
    branches = [LoadBranch("BRK4a", 3.0, 1.7, True), LoadBranch("BRK4b", 1.0, 0.0, False)]
    schedule = [ScheduledOperation(1.1, "BRK4b", BreakerAction.CLOSE),
                ScheduledOperation(1.1, "BRK4a", BreakerAction.OPEN)]
    before = (list(branches), list(schedule))
    panel = BreakerPanel(branches, schedule)
    panel.advance(5.0)
    panel.operate("BRK4b", BreakerAction.OPEN)
    assert (branches, schedule) == before
    assert branches[0].closed is True and branches[1].closed is False
    assert panel.branches[0].closed is True               # the initial state is kept as given


def test_operate_results_and_reasons():
    panel = _bus4_panel()
    unknown = panel.operate("BRK9", BreakerAction.OPEN)
    assert unknown == OperationResult(False, unknown.reason, False)
    assert "BRK9" in unknown.reason and "BRK4a" in unknown.reason and "BRK4b" in unknown.reason

    already = panel.operate("BRK4a", BreakerAction.CLOSE)
    assert already.success and already.closed and "already closed" in already.reason
    already_open = panel.operate("BRK4b", "open")
    assert already_open.success and not already_open.closed and "already open" in already_open.reason

    opened = panel.operate("BRK4a", "open")
    assert opened.success and not opened.closed and "already" not in opened.reason
    assert panel.closed == (False, False) and panel.p_mw == 0.0

    bad_action = panel.operate("BRK4a", "toggle")
    assert not bad_action.success and "open, close" in bad_action.reason and panel.closed == (False, False)
    assert panel.is_closed("BRK4b") is False
    with pytest.raises(KeyError, match="BRK4a"):
        panel.is_closed("nope")


def _thesis_bus6_panel() -> BreakerPanel:
    return BreakerPanel([LoadBranch("BRK6a", 3.0, 1.7, True), LoadBranch("BRK6b", 3.0, -1.2, False)],
                        [ScheduledOperation(0.6, "BRK6a", BreakerAction.OPEN),
                         ScheduledOperation(0.6, "BRK6b", BreakerAction.CLOSE)])


def _timeline(panel: BreakerPanel, step_s: float = 0.005, end_s: float = 2.0) -> list[tuple[float, float, float]]:
    out = []
    for k in range(int(round(end_s / step_s)) + 1):
        t = k * step_s
        panel.advance(t)
        out.append((t, panel.p_mw, panel.q_mvar))
    return out


def test_thesis_variable_load_timeline_bus4_and_bus6():
    """Thesis 5.3 / figures 5.7-5.8: Bus4 3+j1.7 then 1+j0 from 1.1 s; Bus6 3+j1.7 then 3-j1.2 from 0.6 s."""
    for t, p, q in _timeline(_bus4_panel()):
        expected = (3.0, 1.7) if t < 1.1 - 1e-9 else (1.0, 0.0)
        assert (p, q) == pytest.approx(expected), t
    for t, p, q in _timeline(_thesis_bus6_panel()):
        expected = (3.0, 1.7) if t < 0.6 - 1e-9 else (3.0, -1.2)
        assert (p, q) == pytest.approx(expected), t


def test_thesis_loads_seen_by_each_dispatch():
    """What the 0.25 s dispatcher sees (thesis 5.3 bullets): Bus6 changed for 0.75 s, Bus4 for 1.25 s."""
    bus4, bus6 = _bus4_panel(), _thesis_bus6_panel()
    seen = {}
    for k in range(1, 9):
        t = 0.25 * k
        bus4.advance(t)
        bus6.advance(t)
        seen[t] = ((bus4.p_mw, bus4.q_mvar), (bus6.p_mw, bus6.q_mvar))
    assert seen[0.25] == seen[0.5] == ((3.0, 1.7), (3.0, 1.7))
    assert seen[0.75] == seen[1.0] == ((3.0, 1.7), (3.0, -1.2))
    assert seen[1.25] == seen[2.0] == ((1.0, 0.0), (3.0, -1.2))


_names = st.sampled_from(["A", "B", "C", "D"])


@settings(max_examples=200, deadline=None)
@given(initial=st.lists(st.booleans(), min_size=4, max_size=4),
       ops=st.lists(st.tuples(st.floats(0, 2, allow_nan=False), _names, st.sampled_from(list(BreakerAction))),
                    max_size=12),
       probes=st.lists(st.floats(-0.5, 2.5, allow_nan=False), max_size=10))
def test_panel_state_matches_replay_oracle(initial, ops, probes):
    """Oracle: the state at time t is the last operation at or before t (stable time order), else initial."""
    branches = [LoadBranch(n, float(i + 1), float(i) - 1.5, c) for i, (n, c) in enumerate(zip("ABCD", initial))]
    schedule = [ScheduledOperation(t, n, a) for t, n, a in ops]
    panel = BreakerPanel(branches, schedule)
    ordered = sorted(enumerate(schedule), key=lambda item: (item[1].at_s, item[0]))
    horizon = -math.inf
    n_applied = 0
    for t in probes:
        n_applied += len(panel.advance(t))
        horizon = max(horizon, t)
        state = dict(zip("ABCD", initial))
        for _, op in ordered:
            if op.at_s <= horizon:
                state[op.breaker] = op.action is BreakerAction.CLOSE
        assert panel.closed == tuple(state[n] for n in "ABCD")
        assert panel.p_mw == pytest.approx(sum(b.p_mw for b in branches if state[b.breaker]))
        assert panel.q_mvar == pytest.approx(sum(b.q_mvar for b in branches if state[b.breaker]))
    assert n_applied == sum(1 for op in schedule if op.at_s <= horizon)
