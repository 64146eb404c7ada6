"""The HMI's view of a run (issue 19): what the page is sent, from messages as a subscriber or a bag hands them
over. A breaker that opens, a link that goes down, a plant that falls back and a dispatcher alarm each become
an event at its sim time; values are passed on as received; the drawing has every bus and branch."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace as Msg

import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.ros.hmi.view import HISTORY_POINTS, HmiView, shown


def stamp(t_s: float) -> Msg:
    return Msg(sec=int(t_s), nanosec=round((t_s - int(t_s)) * 1e9))


def header(t_s: float) -> Msg:
    return Msg(stamp=stamp(t_s), frame_id="")


def grid(t_s: float, v: list[float]) -> Msg:
    return Msg(header=header(t_s), converged=True, bus=[1, 2, 3, 4, 5, 6], v_pu=v, angle_deg=[0.0, -1, -2, -3, -4, -5],
               v_substation_pu=v[0], p_substation_mw=6.1, q_substation_mvar=2.2, losses_kw=150.0, losses_kvar=300.0,
               setpoints_rejected=0)


def meter(t_s: float, closed: list[bool]) -> Msg:
    return Msg(header=header(t_s), p_mw=3.0, q_mvar=1.7, v_pu=0.98, breaker_names=["BRK6a", "BRK6b"],
               breaker_closed=closed)


def plant(t_s: float, mode: int, q_mvar: float = 0.3) -> Msg:
    return Msg(header=header(t_s), p_mw=0.4, q_mvar=q_mvar, q_cmd_mvar=0.3, s_rating_mva=0.5, q_available_mvar=0.3,
               v_pu=1.01, irradiance_w_m2=900.0, control_mode=mode, link_state=0 if mode == 0 else 1,
               command_age_s=0.1, commands_rejected=0)


def link(t_s: float, state: int) -> Msg:
    return Msg(header=header(t_s), link="inverter/bus5", direction="downlink", state=state, loss_pct=0.0,
               latency_s=0.0, delivered=10, dropped=3 if state else 0)


def status(t_s: float, alarm: int, text: str = "") -> Msg:
    return Msg(header=header(t_s), dispatch_id=4, enabled=True, solver_status="Solve_Succeeded", success=True,
               solve_ms=2.0, objective_losses_kw=148.4, v_substation_pu=1.05, alarm=alarm, alarm_text=text,
               missing_inputs=[], unavailable_inputs=["inverter/bus5"] if alarm else [])


def test_changes_an_operator_must_see_become_events_at_their_sim_time():
    view = HmiView(read_case("thesis"), duration_s=2.0)
    v = [1.05, 1.0, 0.99, 0.98, 0.985, 0.97]
    view.take("/grid/state", grid(0.02, v))
    view.take("/meter/bus6/telemetry", meter(0.02, [True, True]))
    view.take("/meter/bus6/telemetry", meter(0.52, [True, False]))
    view.take("/inverter/bus5/telemetry", plant(0.5, 0))
    view.take("/inverter/bus5/telemetry", plant(1.0, 1))
    view.take("/faults/link_state", link(0.6, 1))
    view.take("/dispatcher/status", status(0.75, 2, "inputs stale: inverter/bus5"))
    view.take("/inverter/bus5/q_cmd", Msg(header=header(0.75), q_mvar=0.25, dispatch_id=4))
    events = [(round(e["t_s"], 9), e["kind"], e["text"]) for e in view.snapshot()["events"]]
    assert (0.52, "breaker", "BRK6b at bus 6 opened") in events
    assert (0.6, "link", "inverter/bus5 downlink: up -> down") in events
    assert (1.0, "mode", "plant at bus 5: dispatched -> hold_last") in events
    assert (0.75, "alarm", "dispatcher alarm none -> inputs_missing: inputs stale: inverter/bus5") in events
    snap = json.loads(json.dumps(view.snapshot(), allow_nan=False))   # what goes over the socket: no NaN
    assert snap["t_s"] == 1.0 and snap["progress"] == 0.5
    assert snap["grid"]["v_pu"] == v and snap["grid"]["t_s"] == 0.02
    assert snap["meters"][0]["breakers"] == {"BRK6a": True, "BRK6b": False}
    bus5 = snap["inverters"][0]
    assert (bus5["bus"], bus5["mode"], bus5["link"], bus5["q_cmd_sent_mvar"]) == (5, "hold_last", "stale", 0.25)
    assert snap["links"][0]["state"] == "down" and snap["dispatcher"]["alarm"] == "inputs_missing"
    assert len(snap["flows"]["p_from_mw"]) == len(view.network.branches)


def test_the_drawing_has_every_bus_and_branch_and_the_history_stays_bounded():
    view = HmiView(read_case("thesis"))
    drawing = view.feeder()
    assert [b["bus"] for b in drawing["buses"]] == [1, 2, 3, 4, 5, 6] and len(drawing["branches"]) == 5
    assert {b["bus"] for b in drawing["buses"] if b["plant"]} == {3, 5} and drawing["substation_bus"] == 1
    for k in range(HISTORY_POINTS + 10):
        view.take("/grid/state", grid(0.02 * (k + 1), [1.0] * 6))
    history = view.history_json()
    assert len(history["t_s"]) <= HISTORY_POINTS and history["t_s"][0] == pytest.approx(0.02)
    assert history["t_s"][-1] > 0.02 * HISTORY_POINTS * 0.9 and len(set(map(len, history.values()))) == 1


def test_a_power_flow_that_fails_is_an_event_and_unknown_topics_are_ignored():
    view = HmiView(read_case("thesis"))
    view.take("/grid/state", grid(0.02, [1.0] * 6))
    failed = grid(0.04, [1.0] * 6)
    failed.converged = False
    view.take("/grid/state", failed)
    view.take("/some/other", Msg())
    assert [e["kind"] for e in view.snapshot()["events"]] == ["grid"]
    assert shown("/inverter/bus12/q_cmd") and shown("/clock") and not shown("/physics/step")
    assert not math.isnan(view.snapshot()["t_s"])
