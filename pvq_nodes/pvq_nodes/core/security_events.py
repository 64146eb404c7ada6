"""Security events: what a pvq node refused or found wrong, counted per kind and source, sent without flooding.

An :class:`EventBook` counts the events of one node by ``(kind, source)``: :meth:`EventBook.note` returns the
first of each to send at once; later ones only grow its count, and :meth:`EventBook.due` returns those whose
count grew, at most once per :data:`REPEAT_PERIOD_S` each. :func:`tally` folds the events of a run (the
``/security/events`` messages of its bag) into the totals of ``summary.json``. Which refusals are security
events and which are the link's quality: :func:`telemetry_refusal_is_security`,
:func:`command_refusal_is_security`. No ROS; times are arguments (docs/security.md, "Security events").
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping

__all__ = [
    "KIND_BREAKER_REFUSED",
    "KIND_CLOCK_REFUSED",
    "KIND_COMMAND_REFUSED",
    "KIND_EXTRA_WRITER",
    "KIND_INCOMPATIBLE_WRITER",
    "KIND_SETPOINT_REFUSED",
    "KIND_TELEMETRY_DELAYED",
    "KIND_TELEMETRY_REFUSED",
    "KINDS",
    "REPEAT_PERIOD_S",
    "EventBook",
    "SecurityEvent",
    "command_refusal_is_security",
    "tally",
    "telemetry_refusal_is_security",
]

KIND_TELEMETRY_REFUSED = "telemetry_refused"        # a sample the dispatcher would not book (untagged, forged, ...)
KIND_COMMAND_REFUSED = "command_refused"            # a Qcmd an inverter would not take (tag, replay, future)
KIND_SETPOINT_REFUSED = "setpoint_refused"          # a voltage setpoint the feeder would not take
KIND_BREAKER_REFUSED = "breaker_refused"            # a breaker request a meter would not take (tag, operator)
KIND_EXTRA_WRITER = "extra_writer"                  # a writer on a guarded topic that is not its owner's
KIND_INCOMPATIBLE_WRITER = "incompatible_writer"    # a writer whose QoS a supervised reader cannot take
KIND_CLOCK_REFUSED = "clock_refused"                # a time beacon a node would not take (tag, replay, backwards)
KIND_TELEMETRY_DELAYED = "telemetry_delayed"        # genuine samples of an input lagging behind the others'
KINDS = (KIND_TELEMETRY_REFUSED, KIND_COMMAND_REFUSED, KIND_SETPOINT_REFUSED, KIND_BREAKER_REFUSED,
         KIND_EXTRA_WRITER, KIND_INCOMPATIBLE_WRITER, KIND_CLOCK_REFUSED, KIND_TELEMETRY_DELAYED)

#: Later events of one kind and source are sent at most this often (wall s), with their running count.
REPEAT_PERIOD_S = 1.0

#: Telemetry refusal kinds (:class:`pvq_nodes.core.dispatch_inputs.InputBook`) that only an intruder causes;
#: ``out_of_order`` (a jittered link reorders) and ``invalid`` (a device's own bad value) are the link's and the
#: device's, and stay in ``telemetry_refused`` only.
_TELEMETRY_SECURITY = ("unauthenticated", "forged", "future", "replayed")
#: Beginnings of the command and setpoint refusals (:mod:`pvq_nodes.core.command_gate`) that only an intruder
#: causes; ``expired`` and ``out of order`` are what a slow or jittered link does.
_COMMAND_SECURITY = ("authentication failed", "replay", "from the future")


def telemetry_refusal_is_security(kind: str) -> bool:
    """Whether a telemetry refusal of ``kind`` (``unauthenticated``, ``forged``, ``future``, ...) is a security
    event."""
    return kind in _TELEMETRY_SECURITY


def command_refusal_is_security(reason: str) -> bool:
    """Whether a command or setpoint refused for ``reason`` (the gate's words) is a security event."""
    return reason.startswith(_COMMAND_SECURITY)


@dataclass(frozen=True)
class SecurityEvent:
    """One ``(kind, source)`` of a node's events as sent: the first ``detail``, the count so far, and the
    node's times (s) of the first and the latest."""

    kind: str
    source: str
    detail: str
    count: int
    first_s: float
    last_s: float


@dataclass
class _Entry:
    event: SecurityEvent
    sent_count: int
    sent_wall_s: float


class EventBook:
    """The security events of one node (see the module docstring)."""

    def __init__(self, repeat_period_s: float = REPEAT_PERIOD_S) -> None:
        if not repeat_period_s > 0.0:
            raise ValueError(f"repeat_period_s must be > 0, got {repeat_period_s!r}")
        self._period_s = float(repeat_period_s)
        self._entries: dict[tuple[str, str], _Entry] = {}

    def note(self, kind: str, source: str, detail: str, *, now_s: float, wall_s: float,
             count: int = 1) -> SecurityEvent | None:
        """Count ``count`` events of ``kind`` about ``source`` at the node's time ``now_s`` (wall time
        ``wall_s``); the event to send now (the first of its kind and source), else None."""
        if count <= 0:
            return None
        key = (kind, source)
        entry = self._entries.get(key)
        if entry is None:
            event = SecurityEvent(kind, source, detail, count, now_s, now_s)
            self._entries[key] = _Entry(event, count, wall_s)
            return event
        entry.event = replace(entry.event, count=entry.event.count + count, last_s=now_s)
        return None

    def due(self, wall_s: float) -> list[SecurityEvent]:
        """The events whose count grew since they were last sent, at least the repeat period ago; marked sent."""
        out = []
        for entry in self._entries.values():
            if entry.event.count > entry.sent_count and wall_s - entry.sent_wall_s >= self._period_s:
                entry.sent_count, entry.sent_wall_s = entry.event.count, wall_s
                out.append(entry.event)
        return out

    def pending(self) -> list[SecurityEvent]:
        """Every event whose count grew since it was last sent, regardless of the period; marked sent (at a
        node's end)."""
        out = []
        for entry in self._entries.values():
            if entry.event.count > entry.sent_count:
                entry.sent_count = entry.event.count
                out.append(entry.event)
        return out

    def counts(self) -> dict[tuple[str, str], int]:
        """``{(kind, source): count}`` so far."""
        return {key: entry.event.count for key, entry in self._entries.items()}


def tally(events: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The totals of a run's events (each a mapping with ``reporter``, ``kind``, ``source``, ``count``,
    ``first_s``, ``detail`` and the receive order): the latest count of each ``(reporter, kind, source)``
    summed by kind and by source, and one row per triple, earliest first."""
    latest: dict[tuple[str, str, str], Mapping[str, Any]] = {}
    for event in events:
        key = (str(event["reporter"]), str(event["kind"]), str(event["source"]))
        if key not in latest or int(event["count"]) >= int(latest[key]["count"]):
            latest[key] = event
    by_kind: dict[str, int] = {}
    by_source: dict[str, int] = {}
    rows = []
    for (reporter, kind, source), event in latest.items():
        count = int(event["count"])
        by_kind[kind] = by_kind.get(kind, 0) + count
        by_source[source] = by_source.get(source, 0) + count
        rows.append({"reporter": reporter, "kind": kind, "source": source, "count": count,
                     "first_s": float(event["first_s"]), "detail": str(event["detail"])})
    rows.sort(key=lambda r: (r["first_s"], r["reporter"], r["kind"], r["source"]))
    return {"total": sum(by_kind.values()), "by_kind": dict(sorted(by_kind.items())),
            "by_source": dict(sorted(by_source.items())), "events": rows}
