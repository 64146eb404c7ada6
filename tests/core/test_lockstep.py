"""The lock-step bookkeeping (pvq_nodes.core.lockstep): settling, phases, answers, the next step's time."""

import pytest

from pvq_nodes.core.lockstep import (NO_DUE, PHASE_DEVICES, PHASE_ESTIMATE, PHASE_GRID, PHASES, LockstepError,
                                     SettleReport, StepBarrier, next_step_ns, settle_problems)

MS = 1_000_000


def test_next_step_is_the_earliest_due_time_on_the_clock_grid():
    step = 5 * MS
    assert next_step_ns(0, [20 * MS, 25 * MS, NO_DUE], step, 2000 * MS) == 20 * MS
    assert next_step_ns(20 * MS, [21 * MS], step, 2000 * MS) == 25 * MS        # between grid points: the next one
    assert next_step_ns(20 * MS, [20 * MS], step, 2000 * MS) == 25 * MS        # at least one step on
    assert next_step_ns(1990 * MS, [2100 * MS], step, 2000 * MS) == 2000 * MS  # never past the duration
    assert next_step_ns(0, [NO_DUE, NO_DUE], step, 2000 * MS) == 2000 * MS     # nobody has work: the end
    with pytest.raises(ValueError):
        next_step_ns(0, [], 0, 1)


def report(writers=None, readers=None, ready=True, waiting=""):
    return SettleReport(writers or {}, readers or {}, ready, waiting)


def test_settled_only_when_every_writer_matched_every_reader():
    reports = {"inverter": report(writers={"t": (1, 1)}),
               "dispatcher": report(readers={"t": (1, 1)}),
               "recorder": report(readers={"t": (1, 1)})}
    problems = settle_problems(reports)
    assert problems == ["inverter's writer on t matched 1 of 2 reader(s)"]
    reports["inverter"] = report(writers={"t": (1, 2)})
    assert settle_problems(reports) == []
    reports["recorder"] = report(readers={"t": (1, 0)}, ready=False, waiting="recorder: 1 topic(s)")
    assert settle_problems(reports) == ["recorder is not ready (recorder: 1 topic(s))",
                                        "recorder's reader on t matched 0 of 1 writer(s)"]


def test_a_settle_report_survives_json_and_bad_json_names_the_member():
    r = report(writers={"physics:/grid/state": (1, 6)}, readers={"scada:/x": (2, 1)}, ready=False, waiting="w")
    assert SettleReport.from_json(r.to_json()) == r
    with pytest.raises(LockstepError, match="member feeder: settle report is not valid"):
        SettleReport.from_json("{not json", "feeder")


def test_the_barrier_waits_for_the_members_of_the_granted_phase_only():
    barrier = StepBarrier(expected_nodes=3, expected_observers=1)
    barrier.register("devices", ["inverter_bus3", "meter_bus4"], [PHASE_DEVICES], report(), 20 * MS)
    assert barrier.start_problems() == ["2 of 3 stepped node(s) have reported", "0 of 1 observer(s) have reported"]
    barrier.register("feeder", ["feeder_solver"], [PHASE_DEVICES, PHASE_GRID], report(), 20 * MS)
    barrier.register("recorder", [], [], report())
    assert barrier.start_problems() == [] and barrier.observers == ["recorder"]
    assert barrier.grant(0, PHASE_DEVICES) == {"devices", "feeder"}
    assert not barrier.answer("devices", 0, PHASE_DEVICES, 40 * MS)
    assert not barrier.answer("devices", 0, PHASE_DEVICES, 40 * MS)    # a duplicate changes nothing
    assert not barrier.answer("feeder", 1, PHASE_DEVICES, 40 * MS)     # another step's answer changes nothing
    assert barrier.answer("feeder", 0, PHASE_DEVICES, 40 * MS) and barrier.complete
    assert barrier.grant(0, PHASE_GRID) == {"feeder"}
    assert barrier.answer("feeder", 0, PHASE_GRID, 60 * MS)
    assert sorted(barrier.dues_ns()) == [40 * MS, 60 * MS]
    # nobody estimates: the estimate phase is skipped; with an estimator it comes between devices and grid
    assert barrier.next_phase(PHASE_DEVICES) == PHASE_GRID and barrier.next_phase(PHASE_GRID) is None
    barrier.register("estimator", ["state_estimator"], [PHASE_ESTIMATE], report(), 20 * MS)
    assert barrier.next_phase(PHASE_DEVICES) == PHASE_ESTIMATE and barrier.next_phase(PHASE_ESTIMATE) == PHASE_GRID
    assert PHASES == (PHASE_DEVICES, PHASE_ESTIMATE, PHASE_GRID)


def test_a_member_that_leaves_is_not_waited_for_and_bad_phases_are_refused():
    barrier = StepBarrier(expected_nodes=1)
    barrier.register("a", ["a"], [PHASE_DEVICES], report())
    barrier.register("b", ["b"], [PHASE_DEVICES], report())
    barrier.grant(3, PHASE_DEVICES)
    barrier.remove("b")
    assert barrier.answer("a", 3, PHASE_DEVICES, NO_DUE) and barrier.complete
    with pytest.raises(LockstepError, match=r"member c: unknown phase\(s\) \[7\]"):
        barrier.register("c", ["c"], [7], report())
    with pytest.raises(LockstepError, match="cannot grant phase 9"):
        barrier.grant(4, 9)
