"""Tests of the dispatcher's pure logic (pvq_nodes.core.dispatch) on the thesis feeder, without ROS.

The oracle for the commands is a separate, freshly built OpfProblem solved cold on the inputs the dispatch
reports; the thesis' own result (section 5.3: both inverters at their full +0.5 Mvar under the heavy initial
loading) anchors the numbers.
"""

from __future__ import annotations

import math

import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.dispatch import (DISPATCH_OPF_OPTIONS, NO_INPUT_AGE_S, DispatchAlarm, DispatchConfigError,
                                     DispatchInputError, Dispatcher, InputBook, build_opf)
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
    assert outcome.q_cmd_mvar == {3: 0.0, 5: 0.0}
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
