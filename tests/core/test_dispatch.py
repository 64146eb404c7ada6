"""Tests of the dispatcher's pure logic (pvq_nodes.core.dispatch) on the thesis feeder, without ROS.

The oracle for the commands is a separate, freshly built OpfProblem solved cold on the inputs the dispatch
reports; the thesis' own result (section 5.3: both inverters at their full +0.5 Mvar under the heavy initial
loading) anchors the numbers.
"""

from __future__ import annotations

import math

import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.dispatch import (COMMAND_GRACE_S, DISPATCH_OPF_OPTIONS, NO_INPUT_AGE_S, DispatchAlarm,
                                     DispatchConfigError, Dispatcher, build_opf)
from pvq_nodes.core.dispatch_inputs import DispatchInputError, InputBook, InputLinkState
from pvq_nodes.core.local_control import (MODE_DISPATCHED, MODE_HOLD_LAST, MODE_NO_COMMAND, MODE_VOLT_VAR,
                                          FallbackSpec)
from pvq_nodes.core.network import radial_feeder
from pvq_nodes.core.opf import OpfProblem

PLANTS = (3, 5)
MONITORED = (4, 6)
HEAVY = {4: (3.0, 1.7), 6: (3.0, 1.7)}   # thesis 5.3, initial loads


@pytest.fixture(scope="module")
def network():
    return read_case("thesis").with_inverters({3: 0.5, 5: 0.5})


@pytest.fixture()
def dispatcher(network):
    return Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network))


def feed(d: Dispatcher, stamp_s: float, p_mw=(0.0, 0.0), loads=HEAVY) -> None:
    for bus, p in zip(PLANTS, p_mw):
        assert d.book.record_inverter(bus, p, stamp_s)
    for bus, (p, q) in loads.items():
        assert d.book.record_meter(bus, p, q, stamp_s)


def oracle_q(network, outcome) -> dict[int, float]:
    """A fresh OPF, cold start, on exactly the inputs the outcome says it used."""
    problem = OpfProblem(network, options=DISPATCH_OPF_OPTIONS)
    result = problem.solve(p_inv_mw=dict(outcome.inputs.p_inv_mw), loads=dict(outcome.inputs.loads))
    return dict(result.q_inv_mvar)


# ----- InputBook -------------------------------------------------------------------------------------
def test_book_refuses_non_finite_and_reports_it_once():
    book = InputBook([3], [4])
    assert not book.record_inverter(3, math.nan, 1.0)
    assert not book.record_meter(4, 1.0, math.inf, 1.0)
    assert book.latest_inverter(3) is None and book.latest_meter(4) is None
    rejected = book.take_rejections()
    assert len(rejected) == 2
    assert any("inverter/bus3" in r and "p_mw" in r for r in rejected)
    assert any("meter/bus4" in r and "q_mvar" in r for r in rejected)
    assert book.take_rejections() == ()


def test_book_keeps_newest_sample_and_ignores_older():
    book = InputBook([3], [4])
    assert book.record_inverter(3, 0.2, 1.0)
    assert not book.record_inverter(3, 0.4, 0.5)          # delivered late: older than the stored one
    assert book.latest_inverter(3).p_mw == 0.2
    assert book.record_inverter(3, 0.3, 1.5)
    assert book.latest_inverter(3).p_mw == 0.3 and book.latest_inverter(3).stamp_s == 1.5


def test_book_unknown_bus_is_an_error():
    book = InputBook([3], [4])
    with pytest.raises(DispatchInputError, match="bus 5"):
        book.record_inverter(5, 0.1, 0.0)
    with pytest.raises(DispatchInputError, match="bus 6"):
        book.record_meter(6, 0.1, 0.0, 0.0)


# ----- inputs -----------------------------------------------------------------------------------------
def test_inputs_missing_use_case_file_with_age_minus_one(dispatcher, network):
    dispatcher.book.record_inverter(3, 0.1, 0.2)
    inputs = dispatcher.build_inputs(0.25)
    assert inputs.missing == ("inverter/bus5", "meter/bus4", "meter/bus6")
    assert inputs.p_inv_mw[3] == 0.1
    assert inputs.inverter_age_s[3] == pytest.approx(0.05)
    assert inputs.inverter_age_s[5] == NO_INPUT_AGE_S
    assert inputs.p_inv_mw[5] == 0.0                       # the case file's scheduled P (with_inverters: 0)
    case = {b.number: (b.p_load_mw, b.q_load_mvar) for b in network.buses}
    assert inputs.loads == {4: case[4], 6: case[6]}
    assert inputs.load_age_s == {4: NO_INPUT_AGE_S, 6: NO_INPUT_AGE_S}


def test_inputs_ages_from_stamps_never_negative(dispatcher):
    feed(dispatcher, stamp_s=1.0)
    dispatcher.book.record_meter(6, 3.0, 1.7, 1.01)        # stamped just after the dispatch tick
    inputs = dispatcher.build_inputs(1.0)
    assert inputs.missing == ()
    assert inputs.load_age_s[4] == 0.0 and inputs.load_age_s[6] == 0.0


def test_measured_p_above_rating_is_clipped_with_a_note(dispatcher, network):
    feed(dispatcher, stamp_s=0.2, p_mw=(0.55, 0.1))
    outcome = dispatcher.dispatch(0.25)
    assert outcome.inputs.p_inv_mw[3] == 0.5
    assert "inverter/bus3" in outcome.alarm_text and "clipped" in outcome.alarm_text
    assert outcome.success and outcome.alarm == DispatchAlarm.NONE
    # P at the full rating leaves no reactive capability at bus 3.
    assert abs(outcome.q_cmd_mvar[3]) < 1e-3             # q^2 <= S^2 - P^2 = 0, to the constraint tolerance
    assert outcome.q_cmd_mvar == pytest.approx(oracle_q(network, outcome), abs=1e-6)


# ----- dispatch ---------------------------------------------------------------------------------------
def test_heavy_load_gives_full_support_as_in_the_thesis(dispatcher, network):
    feed(dispatcher, stamp_s=0.24)
    outcome = dispatcher.dispatch(0.25)
    assert outcome.dispatch_id == 1 and outcome.enabled and outcome.success
    assert outcome.alarm == DispatchAlarm.NONE and outcome.alarm_text == ""
    assert outcome.solver_status == "Solve_Succeeded"
    assert outcome.q_cmd_mvar[3] == pytest.approx(0.5, abs=1e-5)
    assert outcome.q_cmd_mvar[5] == pytest.approx(0.5, abs=1e-5)
    assert outcome.q_cmd_mvar == pytest.approx(oracle_q(network, outcome), abs=1e-6)
    oracle = OpfProblem(network).solve(p_inv_mw={3: 0.0, 5: 0.0}, loads=HEAVY)
    assert outcome.objective_losses_kw == pytest.approx(oracle.losses_mw * 1e3, abs=1e-4)
    assert outcome.v_substation_pu == pytest.approx(oracle.v_substation_pu, abs=1e-6)
    assert sorted(outcome.opf_v_pu) == [b.number for b in network.buses]
    assert outcome.opf_v_pu == pytest.approx(dict(oracle.v_pu), abs=1e-6)
    assert outcome.iterations > 0 and outcome.solve_ms > 0
    assert outcome.inputs.inverter_age_s == {3: pytest.approx(0.01), 5: pytest.approx(0.01)}


def test_dispatch_follows_load_changes_and_counts_ids(dispatcher, network):
    feed(dispatcher, stamp_s=0.25)
    first = dispatcher.dispatch(0.25)
    # Thesis 5.3 at 1.25 s: Bus4 down to 1 MW, Bus6 with a capacitor (3 MW, -1.2 Mvar).
    feed(dispatcher, stamp_s=1.2, loads={4: (1.0, 0.0), 6: (3.0, -1.2)})
    second = dispatcher.dispatch(1.25)
    assert second.dispatch_id == first.dispatch_id + 1
    assert second.q_cmd_mvar == pytest.approx(oracle_q(network, second), abs=1e-6)
    # Less support needed than under the heavy load; the end-of-feeder inverter absorbs vars (thesis).
    assert second.q_cmd_mvar[5] < 0.0
    assert second.q_cmd_mvar[3] < first.q_cmd_mvar[3] - 0.1


def test_missing_inputs_raise_alarm_and_use_case_file(dispatcher, network):
    outcome = dispatcher.dispatch(0.25)
    assert outcome.alarm == DispatchAlarm.INPUTS_MISSING
    for name in ("inverter/bus3", "inverter/bus5", "meter/bus4", "meter/bus6"):
        assert name in outcome.alarm_text
    assert outcome.success
    # The case file's loads and scheduled P are what a fresh OPF with no inputs uses.
    default = OpfProblem(network, options=DISPATCH_OPF_OPTIONS).solve()
    assert outcome.q_cmd_mvar == pytest.approx(dict(default.q_inv_mvar), abs=1e-6)


def test_opf_failure_holds_last_commands(dispatcher):
    feed(dispatcher, stamp_s=0.25)
    good = dispatcher.dispatch(0.25)
    feed(dispatcher, stamp_s=0.5, loads={4: (3.0, 1.7), 6: (100.0, 10.0)})   # cannot be served in 0.95..1.05 pu
    bad = dispatcher.dispatch(0.5)
    assert bad.alarm == DispatchAlarm.OPF_FAILED and not bad.success
    assert bad.solver_status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "")
    assert bad.solver_status in bad.alarm_text
    assert bad.q_cmd_mvar == good.q_cmd_mvar
    assert bad.v_substation_pu == good.v_substation_pu
    assert math.isnan(bad.objective_losses_kw)
    assert bad.dispatch_id == good.dispatch_id + 1
    # Once the load is servable again the OPF takes over.
    feed(dispatcher, stamp_s=0.75)
    again = dispatcher.dispatch(0.75)
    assert again.success and again.alarm == DispatchAlarm.NONE


def test_opf_failure_before_any_success_holds_zero_and_case_voltage(network):
    d = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network))
    d.book.record_meter(6, 100.0, 10.0, 0.1)
    outcome = d.dispatch(0.25)
    assert outcome.q_cmd_mvar == {3: 0.0, 5: 0.0} and outcome.opf_v_pu == {}
    assert outcome.v_substation_pu == network.slack_bus.v_pu
    # The most severe alarm wins; the text still names the missing inputs.
    assert outcome.alarm == DispatchAlarm.OPF_FAILED
    assert "inverter/bus3" in outcome.alarm_text and "meter/bus4" in outcome.alarm_text


def test_bad_input_alarm_reported_on_next_dispatch_only(dispatcher):
    feed(dispatcher, stamp_s=0.2)
    dispatcher.book.record_inverter(5, math.nan, 0.21)
    first = dispatcher.dispatch(0.25)
    assert first.alarm == DispatchAlarm.BAD_INPUT
    assert "inverter/bus5" in first.alarm_text
    assert first.inputs.p_inv_mw[5] == 0.0                 # the stored (good) sample was used
    feed(dispatcher, stamp_s=0.45)
    assert dispatcher.dispatch(0.5).alarm == DispatchAlarm.NONE


def test_disabled_is_the_no_support_baseline(network):
    d = Dispatcher(network, PLANTS, MONITORED, enabled=False)
    feed(d, stamp_s=0.2)
    outcome = d.dispatch(0.25)
    assert not outcome.enabled and outcome.success
    assert outcome.q_cmd_mvar == {3: 0.0, 5: 0.0}
    assert outcome.v_substation_pu == network.slack_bus.v_pu
    assert outcome.solver_status == "disabled" and outcome.iterations == 0
    assert outcome.alarm == DispatchAlarm.NONE


# ----- configuration ----------------------------------------------------------------------------------
def test_config_errors_name_the_problem(network):
    problem = build_opf(network)
    with pytest.raises(DispatchConfigError, match="plant bus 4 is not an inverter"):
        Dispatcher(network, (3, 4), MONITORED, problem=problem)
    with pytest.raises(DispatchConfigError, match="repeat"):
        Dispatcher(network, (3, 3), MONITORED, problem=problem)
    with pytest.raises(DispatchConfigError, match="monitored load bus 9"):
        Dispatcher(network, PLANTS, (4, 9), problem=problem)
    with pytest.raises(DispatchConfigError, match="needs an OpfProblem"):
        Dispatcher(network, PLANTS, MONITORED)
    with pytest.raises(DispatchConfigError, match="another network"):
        Dispatcher(network, PLANTS, MONITORED, problem=OpfProblem(network.with_name("other")))


def test_warmed_up_opf_starts_its_first_dispatch_warm_and_agrees_with_a_cold_one(network):
    loads = {4: (3.0, 1.7), 6: (3.0, -1.2)}
    warmed = build_opf(network, warm_up=True)
    first = warmed.solve(p_inv_mw={3: 0.0, 5: 0.0}, loads=loads)
    cold = build_opf(network).solve(p_inv_mw={3: 0.0, 5: 0.0}, loads=loads)
    assert first.warm_started and not cold.warm_started
    for bus in PLANTS:
        assert first.q_inv_mvar[bus] == pytest.approx(cold.q_inv_mvar[bus], abs=1e-6)


def test_warm_up_that_fails_leaves_a_cold_first_dispatch(network):
    # a case whose own loads the feeder cannot serve within the voltage band: the warm-up solve fails
    heavy = network.with_loads({bus: (60.0, 30.0) for bus in (2, 4, 6)})
    problem = build_opf(heavy, warm_up=True)
    result = problem.solve(loads={2: (5.0, 1.7), 4: (3.0, 1.7), 6: (3.0, 1.7)})
    assert not result.warm_started


def test_prepare_warms_the_next_dispatch_and_changes_nothing_it_reports(network):
    """A preparing solve with the first telemetry: the first dispatch then needs fewer iterations than without
    it, issues the same commands (the oracle's), keeps dispatch id 1 and still reports the refusal booked
    before the preparation."""
    loads = {4: (3.0, 1.7), 6: (3.0, -1.2)}                     # far from the case file's loads
    plain = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network, warm_up=True))
    prepared = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network, warm_up=True))
    for d in (plain, prepared):
        feed(d, stamp_s=0.2, p_mw=(0.3, 0.2), loads=loads)
        d.book.record_inverter(5, math.nan, 0.21)
    done = prepared.prepare(0.2)
    assert done.success and done.iterations > 0 and done.missing == ()
    without, first = plain.dispatch(0.25), prepared.dispatch(0.25)
    assert first.dispatch_id == 1 and first.success
    assert first.iterations < without.iterations, (first.iterations, without.iterations)
    assert first.alarm == DispatchAlarm.BAD_INPUT and "inverter/bus5" in first.alarm_text
    for bus, q in oracle_q(network, first).items():
        assert first.q_cmd_mvar[bus] == pytest.approx(q, abs=1e-6)
        assert without.q_cmd_mvar[bus] == pytest.approx(q, abs=1e-6)


def test_prepare_solves_again_until_a_solve_takes_one_iteration():
    """The first preparing solve from the case file's state also changes the OPF's objective scale (1,000 buses:
    the same inputs then take 2-3 iterations more): prepare solves again, at most max_solves times in all."""
    feeder = radial_feeder(1000)
    plants = tuple(g.bus for g in feeder.inverters)
    rating = {g.bus: g.s_rating_mva for g in feeder.inverters}
    loads = {b.number: (1.3 * b.p_load_mw, 1.3 * b.q_load_mvar) for b in feeder.buses if b.p_load_mw}
    meters = tuple(loads)[::25]
    outcomes = []
    for max_solves in (1, 3):
        d = Dispatcher(feeder, plants, meters, problem=build_opf(feeder, warm_up=True))
        for bus in plants:
            d.book.record_inverter(bus, 0.8 * rating[bus], 0.2)
        for bus in meters:
            d.book.record_meter(bus, *loads[bus], 0.2)
        outcomes.append((d.prepare(0.2, max_solves=max_solves), d))
    (once, _), (settled, d) = outcomes
    assert once.success and once.solves == 1 and once.iterations > 10
    assert settled.success and 2 <= settled.solves <= 3 and settled.iterations > once.iterations
    assert d.dispatch(0.25).dispatch_id == 1                    # preparing used no dispatch id


def test_prepare_that_fails_or_has_no_opf_changes_nothing(network):
    assert Dispatcher(network, PLANTS, MONITORED, enabled=False).prepare(0.2) is None
    d = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network, warm_up=True))
    feed(d, stamp_s=0.2, loads={4: (60.0, 30.0), 6: (60.0, 30.0)})   # not servable within the voltage band
    done = d.prepare(0.2)
    assert not done.success and done.missing == ()
    feed(d, stamp_s=0.3)
    outcome = d.dispatch(0.35)
    assert outcome.dispatch_id == 1 and outcome.success
    for bus, q in oracle_q(network, outcome).items():
        assert outcome.q_cmd_mvar[bus] == pytest.approx(q, abs=1e-6)


# ----- staleness, availability and link states (issue 5) ----------------------------------------------
LIMIT_S = 1.0


def stale_dispatcher(network, **fallbacks) -> Dispatcher:
    """A dispatcher with a 1 s staleness limit; ``fallbacks`` by keyword ``bus5=FallbackSpec(...)``."""
    specs = {int(key[3:]): spec for key, spec in fallbacks.items()}
    return Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network), staleness_limit_s=LIMIT_S,
                      fallbacks=specs)


def oracle_fixed(network, outcome) -> dict[int, float]:
    """A fresh OPF, cold start, on the outcome's inputs with its unavailable plants fixed as it says."""
    problem = OpfProblem(network, options=DISPATCH_OPF_OPTIONS)
    result = problem.solve(p_inv_mw=dict(outcome.inputs.p_inv_mw), loads=dict(outcome.inputs.loads),
                           available=dict(outcome.inputs.available), q_fixed_mvar=dict(outcome.inputs.q_fixed_mvar))
    return dict(result.q_inv_mvar)


def test_book_keeps_inverter_q_v_and_mode_and_old_calls_still_work():
    book = InputBook([3], [4])
    assert book.record_inverter(3, 0.2, 1.0)                       # the old three-argument form
    old = book.latest_inverter(3)
    assert old.p_mw == 0.2 and math.isnan(old.q_mvar) and math.isnan(old.v_pu) and old.control_mode is None
    assert book.record_inverter(3, 0.25, 1.1, q_mvar=-0.1, v_pu=1.03, control_mode=MODE_HOLD_LAST)
    new = book.latest_inverter(3)
    assert (new.p_mw, new.q_mvar, new.v_pu, new.control_mode) == (0.25, -0.1, 1.03, MODE_HOLD_LAST)


@pytest.mark.parametrize("kwargs, field", [({"v_pu": math.nan}, "v_pu"), ({"q_mvar": math.inf}, "q_mvar"),
                                           ({"control_mode": -1}, "control_mode"),
                                           ({"control_mode": 1.5}, "control_mode")])
def test_book_refuses_bad_inverter_fields(kwargs, field):
    book = InputBook([3], [4])
    assert not book.record_inverter(3, 0.2, 1.0, **kwargs)
    assert book.latest_inverter(3) is None
    (line,) = book.take_rejections()
    assert "inverter/bus3" in line and field in line


def test_link_lost_mark_cleared_by_the_next_sample():
    book = InputBook([3], [4])
    assert book.set_link_lost("meter/bus4") and not book.set_link_lost("meter/bus4")   # changed once
    assert book.link_lost("meter/bus4") and not book.link_lost("inverter/bus3")
    assert not book.record_meter(4, math.nan, 0.0, 1.0)            # a refused sample still proves the link
    assert not book.link_lost("meter/bus4")
    with pytest.raises(DispatchInputError, match="meter/bus9"):
        book.set_link_lost("meter/bus9")


def test_fresh_inputs_are_available_and_ok(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.2)
    outcome = d.dispatch(0.25)
    inputs = outcome.inputs
    assert inputs.available == {3: True, 5: True} and inputs.q_fixed_mvar == {}
    assert inputs.unavailable == () and outcome.alarm == DispatchAlarm.NONE
    assert set(inputs.inverter_link_state.values()) == {InputLinkState.OK}
    assert set(inputs.load_link_state.values()) == {InputLinkState.OK}


def test_never_received_input_is_stale_link_but_still_dispatched(network):
    d = stale_dispatcher(network)
    d.book.record_inverter(3, 0.1, 0.2)
    inputs = d.build_inputs(0.25)
    assert inputs.inverter_link_state == {3: InputLinkState.OK, 5: InputLinkState.STALE}
    assert inputs.available == {3: True, 5: True} and inputs.unavailable == ()
    assert "inverter/bus5" in inputs.missing


def test_a_slow_meter_stays_fresh_for_its_own_period(network):
    """Meter 6 reports every 2 s where the others report every 0.02 s: given that allowance (2 - 0.02 s) its
    1.5-s-old sample is still used; without it the sample is stale and the case-file load stands in."""
    def loads_at_1_5(allowance):
        d = Dispatcher(network, PLANTS, MONITORED, enabled=False, staleness_limit_s=LIMIT_S,
                       meter_allowance_s=allowance)
        d.book.record_meter(6, 2.0, -0.5, 0.0)
        d.book.record_meter(4, 1.0, 0.2, 1.5)
        return d.build_inputs(1.5)

    slow = loads_at_1_5({6: 1.98})
    assert slow.loads[6] == (2.0, -0.5) and slow.unavailable == ()
    assert slow.load_link_state[6] == InputLinkState.OK
    plain = loads_at_1_5(None)
    assert plain.loads[6] == (3.0, 1.7) and plain.unavailable == ("meter/bus6",)
    assert plain.load_link_state[6] == InputLinkState.STALE
    with pytest.raises(DispatchConfigError, match="bus 3"):
        Dispatcher(network, PLANTS, MONITORED, enabled=False, meter_allowance_s={3: 1.0})


def test_stale_plant_holds_its_last_command_clipped_to_its_capability(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.25, p_mw=(0.0, 0.0))
    first = d.dispatch(0.25)
    assert first.q_cmd_mvar[5] == pytest.approx(0.5, abs=1e-5)     # heavy load: full support
    # bus 5's last sample says 0.4 MW: the 0.5 Mvar it holds is clipped to sqrt(0.5^2 - 0.4^2) = 0.3 Mvar.
    d.book.record_inverter(5, 0.4, 0.3, q_mvar=0.3, v_pu=1.0, control_mode=MODE_DISPATCHED)
    for t_s in (0.5, 1.0, 1.5):                                     # bus 3 and the meters keep reporting
        d.book.record_inverter(3, 0.0, t_s)
        for bus, (p, q) in HEAVY.items():
            d.book.record_meter(bus, p, q, t_s)
    outcome = d.dispatch(1.5)                                       # bus 5's sample is 1.2 s old
    inputs = outcome.inputs
    assert inputs.available == {3: True, 5: False}
    assert inputs.q_fixed_mvar == {5: pytest.approx(0.3, abs=1e-12)}
    assert inputs.p_inv_mw[5] == 0.4 and inputs.inverter_age_s[5] == pytest.approx(1.2)
    assert inputs.unavailable == ("inverter/bus5",)
    assert inputs.inverter_link_state == {3: InputLinkState.OK, 5: InputLinkState.STALE}
    assert outcome.success and outcome.alarm == DispatchAlarm.INPUTS_MISSING
    assert "inverter/bus5" in outcome.alarm_text and "hold" in outcome.alarm_text
    assert outcome.q_cmd_mvar[5] == pytest.approx(0.3, abs=1e-9)  # the command matches what it holds
    assert outcome.q_cmd_mvar == pytest.approx(oracle_fixed(network, outcome), abs=1e-6)


def test_resumed_telemetry_makes_the_plant_available_again(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.25)
    d.dispatch(0.25)
    d.book.record_inverter(3, 0.0, 1.5)
    for bus, (p, q) in HEAVY.items():
        d.book.record_meter(bus, p, q, 1.5)
    assert d.dispatch(1.5).inputs.available[5] is False
    feed(d, stamp_s=1.74)
    again = d.dispatch(1.75)
    assert again.inputs.available == {3: True, 5: True} and again.inputs.unavailable == ()
    assert again.alarm == DispatchAlarm.NONE
    assert again.q_cmd_mvar == pytest.approx(oracle_q(network, again), abs=1e-6)


def volt_var_category_b_q_mvar(v_pu: float, s_mva: float) -> float:
    """IEEE 1547-2018 Category B, written out: +44 % below 0.92, 0 in 0.98..1.02, -44 % above 1.08."""
    if v_pu <= 0.92:
        return 0.44 * s_mva
    if v_pu < 0.98:
        return 0.44 * s_mva * (0.98 - v_pu) / 0.06
    if v_pu <= 1.02:
        return 0.0
    if v_pu < 1.08:
        return -0.44 * s_mva * (v_pu - 1.02) / 0.06
    return -0.44 * s_mva


@pytest.mark.parametrize("spec, expected_mvar", [
    (FallbackSpec(mode="unity"), 0.0),
    (FallbackSpec(mode="fixed_pf", power_factor=0.9), 0.2 * math.tan(math.acos(0.9))),
    (FallbackSpec(mode="fixed_pf", power_factor=0.9, pf_absorbing=True), -0.2 * math.tan(math.acos(0.9))),
    (FallbackSpec(mode="volt_var"), volt_var_category_b_q_mvar(1.05, 0.5)),
])
def test_stale_plant_q_is_what_its_fallback_implies(network, spec, expected_mvar):
    d = stale_dispatcher(network, bus5=spec)
    feed(d, stamp_s=0.25)
    d.dispatch(0.25)
    d.book.record_inverter(5, 0.2, 0.3, q_mvar=0.4, v_pu=1.05, control_mode=MODE_DISPATCHED)
    d.book.record_inverter(3, 0.0, 1.5)
    for bus, (p, q) in HEAVY.items():
        d.book.record_meter(bus, p, q, 1.5)
    outcome = d.dispatch(1.5)
    assert outcome.inputs.available[5] is False
    assert outcome.inputs.q_fixed_mvar[5] == pytest.approx(expected_mvar, abs=1e-12)
    assert outcome.q_cmd_mvar[5] == pytest.approx(expected_mvar, abs=1e-9)
    assert spec.mode in outcome.alarm_text


def test_volt_var_without_reported_voltage_assumes_nominal(network):
    d = stale_dispatcher(network, bus5=FallbackSpec(mode="volt_var"))
    feed(d, stamp_s=0.25)                                          # old-style samples: no v_pu
    d.book.record_inverter(3, 0.0, 1.5)
    inputs = d.build_inputs(1.5)
    assert inputs.q_fixed_mvar[5] == 0.0                            # 1.0 pu is inside the dead band
    assert "1 pu assumed" in "; ".join(inputs.unavailable_details)


def test_stale_meter_uses_the_case_file_load(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.25)
    for t_s in (1.0, 1.5):
        for bus in PLANTS:
            d.book.record_inverter(bus, 0.0, t_s)
        d.book.record_meter(6, 3.0, 1.7, t_s)
    outcome = d.dispatch(1.5)
    case = network.buses[network.bus_index(4)]
    assert outcome.inputs.loads[4] == (case.p_load_mw, case.q_load_mvar) != HEAVY[4]
    assert outcome.inputs.loads[6] == HEAVY[6]
    assert outcome.inputs.unavailable == ("meter/bus4",)
    assert outcome.inputs.load_link_state == {4: InputLinkState.STALE, 6: InputLinkState.OK}
    assert outcome.inputs.available == {3: True, 5: True}
    assert outcome.alarm == DispatchAlarm.INPUTS_MISSING and "meter/bus4" in outcome.alarm_text
    assert outcome.q_cmd_mvar == pytest.approx(oracle_q(network, outcome), abs=1e-6)


@pytest.mark.parametrize("mode, available", [(MODE_DISPATCHED, True), (MODE_NO_COMMAND, True),
                                             (MODE_HOLD_LAST, False), (MODE_VOLT_VAR, False)])
def test_plant_reporting_a_fallback_mode_is_fixed_at_its_reported_q(network, mode, available):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.0)
    first = d.dispatch(0.05)                                       # commands both plants as available
    assert first.inputs.available == {3: True, 5: True}
    feed(d, stamp_s=0.2)
    d.book.record_inverter(5, 0.1, 0.24, q_mvar=0.123, v_pu=1.01, control_mode=mode)   # 0.19 s after it
    outcome = d.dispatch(0.25)
    assert outcome.inputs.available[5] is available
    assert outcome.inputs.unavailable == ()                        # fresh: not a stale input
    assert outcome.inputs.inverter_link_state[5] == InputLinkState.OK
    if available:
        assert outcome.inputs.q_fixed_mvar == {} and outcome.alarm_text == ""
    else:
        assert outcome.inputs.q_fixed_mvar == {5: 0.123}
        assert outcome.q_cmd_mvar[5] == pytest.approx(0.123, abs=1e-9)
        assert f"control mode {mode}" in outcome.alarm_text and outcome.alarm == DispatchAlarm.NONE
    assert outcome.q_cmd_mvar == pytest.approx(oracle_fixed(network, outcome), abs=1e-6)


def test_lost_link_is_reported_until_the_next_sample(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.2)
    d.book.set_link_lost("inverter/bus5")
    d.book.set_link_lost("meter/bus6")
    inputs = d.build_inputs(0.25)
    assert inputs.inverter_link_state == {3: InputLinkState.OK, 5: InputLinkState.LOST}
    assert inputs.load_link_state == {4: InputLinkState.OK, 6: InputLinkState.LOST}
    assert inputs.available == {3: True, 5: True}                 # lost but not yet stale: still used
    inputs = d.build_inputs(1.5)                                   # now stale too: LOST wins
    assert inputs.inverter_link_state[5] == InputLinkState.LOST and inputs.available[5] is False
    feed(d, stamp_s=1.5)
    inputs = d.build_inputs(1.5)
    assert set(inputs.inverter_link_state.values()) == {InputLinkState.OK}
    assert set(inputs.load_link_state.values()) == {InputLinkState.OK}


def test_plant_whose_writer_is_gone_ceased_to_energise_until_heard_again(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.2, p_mw=(0.3, 0.4))
    assert d.book.set_writer_gone("inverter/bus5") and not d.book.set_writer_gone("inverter/bus5")
    assert d.book.link_lost("inverter/bus5")
    outcome = d.dispatch(0.25)                                     # gone: unavailable at once, fresh or not
    inputs = outcome.inputs
    assert inputs.available == {3: True, 5: False} and inputs.unavailable == ("inverter/bus5",)
    assert inputs.p_inv_mw[5] == 0.0 and inputs.q_fixed_mvar == {5: 0.0}
    assert inputs.inverter_link_state[5] == InputLinkState.LOST
    assert outcome.success and outcome.q_cmd_mvar[5] == pytest.approx(0.0, abs=1e-9)
    assert "writer is gone, so it ceased to energise" in outcome.alarm_text
    assert outcome.q_cmd_mvar == pytest.approx(oracle_fixed(network, outcome), abs=1e-6)
    d.book.set_writer_gone("inverter/bus5", False)                 # a writer is back: lost until its sample
    assert not d.book.writer_gone("inverter/bus5") and d.book.link_lost("inverter/bus5")
    d.book.set_writer_gone("inverter/bus5")
    feed(d, stamp_s=0.5)                                           # its sample clears both marks
    assert not d.book.writer_gone("inverter/bus5") and not d.book.link_lost("inverter/bus5")
    assert d.build_inputs(0.5).available == {3: True, 5: True}


def test_gone_plant_runs_its_fallback_when_told_so(network):
    held = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network), staleness_limit_s=1.0,
                      gone_ceases=False)
    feed(held, stamp_s=0.2, p_mw=(0.3, 0.4))
    held.book.set_writer_gone("inverter/bus5")
    inputs = held.build_inputs(0.25)
    assert inputs.available[5] is True and inputs.p_inv_mw[5] == 0.4    # fresh: still used, as a lost link
    inputs = held.build_inputs(1.5)
    assert inputs.available[5] is False and inputs.p_inv_mw[5] == 0.4    # stale: its last P, fallback Q


def test_infeasible_opf_with_a_stale_plant_holds_the_last_feasible_commands(network):
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.25)
    good = d.dispatch(0.25)
    d.book.record_inverter(3, 0.0, 1.5)
    d.book.record_meter(4, 3.0, 1.7, 1.5)
    d.book.record_meter(6, 20.0, 8.0, 1.5)                         # far beyond what 0.95..1.05 pu allows
    bad = d.dispatch(1.5)
    assert not bad.success and bad.alarm == DispatchAlarm.OPF_FAILED
    assert bad.q_cmd_mvar == good.q_cmd_mvar and bad.v_substation_pu == good.v_substation_pu
    assert bad.inputs.unavailable == ("inverter/bus5",) and "inverter/bus5" in bad.alarm_text
    assert "OPF failed" in bad.alarm_text and math.isnan(bad.objective_losses_kw)
    assert d.last_issued_mvar == good.q_cmd_mvar


def test_disabled_dispatcher_still_reports_availability(network):
    d = Dispatcher(network, PLANTS, MONITORED, enabled=False, staleness_limit_s=LIMIT_S)
    feed(d, stamp_s=0.2)
    outcome = d.dispatch(1.5)
    assert outcome.q_cmd_mvar == {3: 0.0, 5: 0.0}
    assert outcome.inputs.available == {3: False, 5: False}
    assert outcome.inputs.unavailable == ("inverter/bus3", "inverter/bus5", "meter/bus4", "meter/bus6")


@pytest.mark.parametrize("limit", [0.0, -1.0, math.nan, "soon"])
def test_bad_staleness_limit_is_a_config_error(network, limit):
    with pytest.raises(DispatchConfigError, match="staleness_limit_s"):
        Dispatcher(network, PLANTS, MONITORED, enabled=False, staleness_limit_s=limit)


def test_fallback_for_a_non_plant_bus_is_a_config_error(network):
    with pytest.raises(DispatchConfigError, match="bus 4"):
        Dispatcher(network, PLANTS, MONITORED, enabled=False, fallbacks={4: FallbackSpec()})
    with pytest.raises(DispatchConfigError, match="FallbackSpec"):
        Dispatcher(network, PLANTS, MONITORED, enabled=False, fallbacks={3: {"mode": "hold"}})


# ----- the plant's reported rating (issue 6) ---------------------------------------------------------------
@pytest.mark.parametrize("rating", [-0.5, 0.0, math.nan, math.inf, -math.inf])
def test_book_refuses_a_bad_reported_rating_and_names_it(rating):
    book = InputBook([3], [4])
    assert book.record_inverter(3, 0.2, 1.0, q_mvar=0.1, v_pu=1.0, s_rating_mva=0.5)
    assert not book.record_inverter(3, 0.3, 1.1, q_mvar=0.1, v_pu=1.0, s_rating_mva=rating)
    assert book.latest_inverter(3).p_mw == 0.2                    # the good sample stands
    (line,) = book.take_rejections()
    assert "inverter/bus3" in line and "s_rating_mva" in line and repr(rating) in line


@pytest.mark.parametrize("field", ["p_mw", "q_mvar", "v_pu"])
def test_book_refuses_non_finite_fields_with_a_good_rating(field):
    values = {"p_mw": 0.2, "q_mvar": 0.1, "v_pu": 1.0} | {field: math.nan}
    book = InputBook([3], [4])
    assert not book.record_inverter(3, values["p_mw"], 1.0, q_mvar=values["q_mvar"], v_pu=values["v_pu"],
                                    s_rating_mva=0.5)
    (line,) = book.take_rejections()
    assert f"inverter/bus3 {field} = nan" in line


def test_bad_rating_raises_bad_input_and_the_previous_sample_is_dispatched(dispatcher, network):
    feed(dispatcher, stamp_s=0.2, p_mw=(0.1, 0.2))
    assert not dispatcher.book.record_inverter(5, 0.45, 0.22, q_mvar=0.0, v_pu=1.0, s_rating_mva=-1.0)
    outcome = dispatcher.dispatch(0.25)
    assert outcome.alarm == DispatchAlarm.BAD_INPUT and outcome.success
    assert "inverter/bus5 s_rating_mva = -1.0 refused" in outcome.alarm_text
    assert outcome.inputs.p_inv_mw == {3: 0.1, 5: 0.2}             # not the 0.45 of the refused sample
    assert outcome.q_cmd_mvar == pytest.approx(oracle_q(network, outcome), abs=1e-6)
    feed(dispatcher, stamp_s=0.45, p_mw=(0.1, 0.2))
    assert dispatcher.dispatch(0.5).alarm == DispatchAlarm.NONE


def test_plant_in_fallback_not_commanded_since_is_commanded_again(network):
    """A returning link (or a restarted dispatcher): the plant still reports its fallback, but it has not been
    sent an OPF command since; it is commanded as available, so it recovers at this dispatch."""
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.0)
    d.book.record_inverter(5, 0.1, 0.0, q_mvar=0.1, v_pu=1.0, control_mode=MODE_HOLD_LAST)
    assert d.dispatch(0.05).inputs.available[5] is True              # nothing commanded yet: optimistic
    # ... and a sample in the grace window after the command still shows the old mode: not yet "ignored"
    d.book.record_inverter(5, 0.1, 0.05 + COMMAND_GRACE_S / 2, q_mvar=0.1, v_pu=1.0, control_mode=MODE_HOLD_LAST)
    assert d.dispatch(0.1).inputs.available[5] is True
    # stale while the uplink is down: not commanded; back with a fresh sample in hold: commanded again
    later = d.dispatch(5.0)
    assert later.inputs.available[5] is False and "inverter/bus5" in later.inputs.unavailable
    feed(d, stamp_s=5.2)
    d.book.record_inverter(5, 0.1, 5.2, q_mvar=0.1, v_pu=1.0, control_mode=MODE_HOLD_LAST)
    back = d.dispatch(5.25)
    assert back.inputs.available[5] is True and "has not been commanded since" in back.alarm_text


# ----- no Q support at the OPF's substation voltage (dispatch.mode zero_q_opf_voltage) ---------------------------
REVERSE = {4: (-6.0, 0.0), 6: (-6.0, 0.0)}   # generation downstream: the far end runs above the substation


def scan_best_v_substation(network, outcome, step_pu: float = 1e-4) -> tuple[float, float]:
    """Independent oracle: the power flow with every plant at Q = 0 over a scan of the substation voltage;
    the feasible setpoint (every bus within its limits) of least losses, and those losses (MW)."""
    from pvq_nodes.core.powerflow import PowerFlowSolver

    solver = PowerFlowSolver(network)
    slack = network.slack_bus
    v_min = [b.v_min_pu for b in network.buses]
    v_max = [b.v_max_pu for b in network.buses]
    best = (math.nan, math.inf)
    n = int(round((slack.v_max_pu - slack.v_min_pu) / step_pu))
    for k in range(n + 1):
        v_slack = slack.v_min_pu + k * step_pu
        flow = solver.solve(p_inv_mw=dict(outcome.inputs.p_inv_mw), q_inv_mvar={b: 0.0 for b in PLANTS},
                            loads=dict(outcome.inputs.loads), v_slack_pu=v_slack)
        vm = flow.v_mag_pu
        if all(lo - 1e-9 <= v <= hi + 1e-9 for v, lo, hi in zip(vm, v_min, v_max)) and flow.losses_mw < best[1]:
            best = (v_slack, float(flow.losses_mw))
    return best


@pytest.mark.parametrize("loads", [HEAVY, REVERSE], ids=["heavy", "reverse_flow"])
def test_no_q_support_at_opf_voltage_commands_zero_and_the_best_zero_q_voltage(network, loads):
    d = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network), q_support=False)
    assert d.enabled and not d.q_support
    feed(d, stamp_s=0.2, p_mw=(0.3, 0.4), loads=loads)
    outcome = d.dispatch(0.25)
    assert outcome.success and outcome.alarm == DispatchAlarm.NONE
    assert outcome.q_cmd_mvar == {3: 0.0, 5: 0.0}
    v_best, losses_best_mw = scan_best_v_substation(network, outcome)
    assert outcome.v_substation_pu == pytest.approx(v_best, abs=2e-4)
    assert outcome.objective_losses_kw == pytest.approx(losses_best_mw * 1e3, rel=1e-3)
    # the full OPF on the same inputs does better with the inverters' Q, so the two baselines differ
    full = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network))
    feed(full, stamp_s=0.2, p_mw=(0.3, 0.4), loads=loads)
    assert full.dispatch(0.25).objective_losses_kw < outcome.objective_losses_kw


# ----- recovery when a link returns (issue 15) ---------------------------------------------------------------
def test_returning_link_is_re_optimised_at_its_first_fresh_sample(network):
    """Bus5's link is lost (both directions, shorter than the staleness limit), so it reverts to its fallback
    unheard; its first sample after the link returns reports that fallback. The dispatch with that sample
    re-optimises it with the others (heavy load: full support), rather than fixing it at its fallback Q."""
    d = stale_dispatcher(network)
    feed(d, stamp_s=0.2)
    assert d.dispatch(0.25).q_cmd_mvar[5] == pytest.approx(0.5, abs=1e-5)
    d.book.set_link_lost("inverter/bus5")
    for t_s in (0.5, 0.75, 1.0):                                    # bus 3 and the meters keep reporting
        d.book.record_inverter(3, 0.0, t_s - 0.01)
        for bus, (p, q) in HEAVY.items():
            d.book.record_meter(bus, p, q, t_s - 0.01)
        during = d.dispatch(t_s)
        assert during.inputs.inverter_link_state[5] is InputLinkState.LOST and during.inputs.available[5]
    feed(d, stamp_s=1.2)
    d.book.record_inverter(5, 0.0, 1.2, q_mvar=0.123, v_pu=1.0, control_mode=MODE_HOLD_LAST)
    back = d.dispatch(1.25)
    assert back.inputs.inverter_link_state[5] is InputLinkState.OK
    assert back.inputs.available == {3: True, 5: True} and back.inputs.q_fixed_mvar == {}
    assert back.q_cmd_mvar[5] == pytest.approx(0.5, abs=1e-5)      # optimised, not held at 0.123 Mvar
    assert back.q_cmd_mvar == pytest.approx(oracle_q(network, back), abs=1e-6)
    # a plant whose link stayed OK and that reports a fallback after being commanded ignores commands: fixed
    d.book.record_inverter(3, 0.0, 1.5, q_mvar=0.2, v_pu=1.0, control_mode=MODE_HOLD_LAST)
    d.book.record_inverter(5, 0.0, 1.5, q_mvar=0.5, v_pu=1.0, control_mode=MODE_DISPATCHED)
    assert d.dispatch(1.5).inputs.q_fixed_mvar == {3: 0.2}


# ----- loads from the state estimate (issue 20) ----------------------------------------------------------
def test_with_estimates_every_load_comes_from_the_fresh_estimate(network):
    d = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network), staleness_limit_s=1.0,
                   use_estimates=True)
    feed(d, stamp_s=0.2)
    first = d.dispatch(0.25)
    assert first.inputs.estimate_id == 0 and "no fresh state estimate" in first.alarm_text
    assert first.inputs.loads == HEAVY                           # the meters, as without estimates
    estimated = {2: (4.2, 1.5), 4: (2.9, 1.6), 6: (3.1, 1.8)}
    assert d.record_estimate(7, 0.45, estimated)
    assert not d.record_estimate(6, 0.40, {2: (0.0, 0.0)})       # older: ignored
    assert not d.record_estimate(8, 0.46, {2: (math.nan, 0.0)})  # not finite: ignored
    outcome = d.dispatch(0.5)
    assert outcome.inputs.estimate_id == 7 and outcome.inputs.loads == estimated      # bus 2 too
    assert outcome.q_cmd_mvar == pytest.approx(oracle_q(network, outcome), abs=1e-6)
    late = d.dispatch(1.5)                                       # the estimate is 1.05 s old, the limit 1 s
    assert late.inputs.estimate_id == 0 and "the last is 1.05 s old" in late.alarm_text
    assert "meter/bus4 (1.3 s old): case-file load 3 MW" in late.alarm_text
