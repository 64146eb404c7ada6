"""pvq_nodes.core.security_events: the first event of a kind and source goes out at once, a flood is counted and
sent at most once a period, a run's events fold into totals; which refusals are security events."""

from __future__ import annotations

import pytest

from pvq_nodes.core.security_events import (KIND_EXTRA_WRITER, KIND_TELEMETRY_REFUSED, EventBook,
                                            command_refusal_is_security, tally, telemetry_refusal_is_security)


def test_the_first_event_is_sent_and_a_flood_only_counted():
    book = EventBook(repeat_period_s=1.0)
    first = book.note(KIND_TELEMETRY_REFUSED, "meter/bus4", "unauthenticated", now_s=0.3, wall_s=10.0)
    assert first is not None and (first.count, first.first_s, first.last_s) == (1, 0.3, 0.3)
    for k in range(999):                                   # a flood: nothing more is sent at once
        assert book.note(KIND_TELEMETRY_REFUSED, "meter/bus4", "unauthenticated", now_s=0.3 + k * 1e-3,
                         wall_s=10.0 + k * 1e-4) is None
    assert book.due(10.5) == []                            # not a period since the first went out
    [again] = book.due(11.0)
    assert (again.count, again.first_s, again.detail) == (1000, 0.3, "unauthenticated")
    assert again.last_s == pytest.approx(0.3 + 998e-3)
    assert book.due(12.5) == []                            # nothing new since
    other = book.note(KIND_EXTRA_WRITER, "/clock", "rogue", now_s=1.0, wall_s=12.6, count=2)
    assert other is not None and other.count == 2          # another source: at once
    assert book.counts() == {(KIND_TELEMETRY_REFUSED, "meter/bus4"): 1000, (KIND_EXTRA_WRITER, "/clock"): 2}
    book.note(KIND_EXTRA_WRITER, "/clock", "rogue", now_s=1.1, wall_s=12.7)
    assert [e.count for e in book.pending()] == [3] and book.pending() == []


def test_nothing_counted_is_nothing_sent_and_the_period_must_be_positive():
    book = EventBook()
    assert book.note(KIND_EXTRA_WRITER, "/clock", "x", now_s=0.0, wall_s=0.0, count=0) is None
    assert book.counts() == {}
    with pytest.raises(ValueError, match="repeat_period_s"):
        EventBook(repeat_period_s=0.0)


def test_a_runs_events_fold_into_totals_by_kind_and_source():
    events = [
        {"reporter": "opf_dispatcher", "kind": KIND_TELEMETRY_REFUSED, "source": "meter/bus4", "count": 1,
         "first_s": 0.2, "detail": "unauthenticated sample(s) refused"},
        {"reporter": "scenario_clock", "kind": KIND_EXTRA_WRITER, "source": "/clock", "count": 1, "first_s": 0.1,
         "detail": "/rogue, not scenario_clock"},
        {"reporter": "opf_dispatcher", "kind": KIND_TELEMETRY_REFUSED, "source": "meter/bus4", "count": 40,
         "first_s": 0.2, "detail": "unauthenticated sample(s) refused"},
        {"reporter": "opf_dispatcher", "kind": KIND_TELEMETRY_REFUSED, "source": "inverter/bus3", "count": 7,
         "first_s": 0.25, "detail": "forged sample(s) refused"},
    ]
    totals = tally(events)
    assert totals["total"] == 48
    assert totals["by_kind"] == {KIND_EXTRA_WRITER: 1, KIND_TELEMETRY_REFUSED: 47}
    assert totals["by_source"] == {"/clock": 1, "inverter/bus3": 7, "meter/bus4": 40}
    assert [(r["source"], r["count"]) for r in totals["events"]] == [("/clock", 1), ("meter/bus4", 40),
                                                                     ("inverter/bus3", 7)]
    assert tally([]) == {"total": 0, "by_kind": {}, "by_source": {}, "events": []}


@pytest.mark.parametrize("kind, security", [("unauthenticated", True), ("forged", True), ("future", True),
                                            ("replayed", True),
                                            ("out_of_order", False), ("invalid", False)])
def test_telemetry_refusals_of_an_intruder_are_security_events(kind, security):
    assert telemetry_refusal_is_security(kind) is security


@pytest.mark.parametrize("reason, security", [
    ("authentication failed: forged: HMAC mismatch", True),
    ("replay: (issue_time 1 s, sequence 4) is not newer than the last accepted", True),
    ("from the future: issued 999 s after this device's time", True),
    ("expired: issued at 1 s, valid for 1 s, now 2.5 s", False),
    ("out of order: (issue_time 1 s, sequence 3) is not newer", False),
])
def test_command_refusals_of_an_intruder_are_security_events(reason, security):
    assert command_refusal_is_security(reason) is security
