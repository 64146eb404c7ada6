"""Whether a real-time run kept up: samples per topic against the count its periods imply, dispatch ticks
late or superseded, the clock's lag behind its real-time factor; and the verdict ``ok`` or ``degraded``. A
lock-step run has no real-time target: its clock lag is not judged, and it may lose no sample at all.

Pure: counts and log text in, a JSON-ready record out. The thresholds are :class:`HealthThresholds` (one
place); what "expected" means and why: docs/realtime-health.md.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from typing import Any, Iterable, Mapping

__all__ = [
    "DEFAULT_THRESHOLDS",
    "LOCKSTEP_LOST_REASON",
    "HealthThresholds",
    "RESULT_DEGRADED",
    "RESULT_OK",
    "TopicExpectation",
    "clock_lag_from_log",
    "dispatcher_ticks_from_log",
    "expected_samples",
    "realtime_health",
    "realtime_health_lines",
]

RESULT_OK = "ok"
RESULT_DEGRADED = "degraded"
#: The start of the degraded reason of a lock-step run that lost samples (its topics follow).
LOCKSTEP_LOST_REASON = "lock-step run lost samples"

#: The dispatcher's warnings (nodes/opf_dispatcher_node.py ``on_tick_timer``).
SUPERSEDED_LOG = re.compile(r"(\d+) dispatch tick\(s\) before (\S+) s superseded")
LATE_LOG = re.compile(r"dispatch due at (\S+) s runs (\d+) ms of sim time late")
#: The clock's last line (nodes/scenario_clock_node.py ``on_pace_timer``).
CLOCK_LAG_LOG = re.compile(r"max clock lag ([0-9.eE+-]+) s of sim time")
CLOCK_DILATION_LOG = re.compile(r"held up (\d+) time\(s\), ([0-9.eE+-]+) s of sim time dilated")


@dataclass(frozen=True)
class HealthThresholds:
    """When a real-time run is ``degraded`` (docs/realtime-health.md, "Thresholds").

    :ivar min_sample_fraction: a topic is short when it recorded fewer than this fraction of its expected
        samples, less ``edge_samples``; and over-full when it recorded more than its expected samples plus
        ``edge_samples`` plus the same fraction's complement (another publisher of the topic: a second run
        on the same ROS_DOMAIN_ID).
    :ivar edge_samples: samples of the first and last period that may fall outside the run without counting
        as lost (the clock's last step and the bag's close race the last sample).
    :ivar max_superseded_ticks: dispatch ticks the dispatcher may skip (it did not run within the period).
    :ivar max_late_ticks: dispatch ticks that may run more than a tenth of a period of sim time late (the
        dispatcher's own criterion for its warning).
    :ivar clock_lag_period_fraction: the clock may trail its real-time factor by at most this fraction of
        the dispatch period, and at least by ``clock_lag_min_steps`` clock steps.
    :ivar clock_lag_min_steps: see ``clock_lag_period_fraction``.
    :ivar lockstep_lost_samples: samples a topic of a lock-step run may lose (every node acknowledges every
        step, so none is lost unless something is broken); the sample fraction and clock lag are not judged.
    """

    min_sample_fraction: float = 0.95
    edge_samples: int = 1
    max_superseded_ticks: int = 0
    max_late_ticks: int = 0
    clock_lag_period_fraction: float = 0.1
    clock_lag_min_steps: float = 2.0
    lockstep_lost_samples: int = 0

    def clock_lag_limit_s(self, clock_step_s: float, dispatch_period_s: float) -> float:
        """The largest clock lag (sim s) that is still ``ok``."""
        return max(self.clock_lag_min_steps * clock_step_s, self.clock_lag_period_fraction * dispatch_period_s)

    def samples_needed(self, expected: int) -> float:
        """The fewest samples a topic with ``expected`` samples may record and be ``ok``."""
        return self.min_sample_fraction * max(expected - self.edge_samples, 0)

    def samples_allowed(self, expected: int) -> float:
        """The most samples a topic with ``expected`` samples may record and be ``ok``."""
        return expected + self.edge_samples + (1.0 - self.min_sample_fraction) * expected


DEFAULT_THRESHOLDS = HealthThresholds()


@dataclass(frozen=True)
class TopicExpectation:
    """A periodic topic of the run: its publisher samples every ``period_s`` of sim time.

    :ivar exempt: why its count does not count towards the verdict ('' = it counts): its node was killed,
        restarted or cut off by the run's own faults, so missing samples are the experiment, not the host.
    """

    topic: str
    period_s: float
    exempt: str = ""


def expected_samples(period_s: float, duration_s: float, *, first_at_s: float | None = None) -> int:
    """Samples of a publisher at ``first_at_s + k * period_s`` (k = 0, 1, ...) up to ``duration_s`` inclusive.

    ``first_at_s`` defaults to ``period_s``: a sim-time timer first fires one period after t = 0.

    :raises ValueError: a period or duration that is not positive and finite.
    """
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"expected_samples: period_s {period_s!r} must be positive and finite")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"expected_samples: duration_s {duration_s!r} must be positive and finite")
    first = period_s if first_at_s is None else first_at_s
    if first > duration_s + 1e-9:
        return 0
    return int(math.floor((duration_s - first) / period_s + 1e-9)) + 1


def dispatcher_ticks_from_log(text: str) -> dict[str, Any]:
    """The dispatcher's own account of its ticks from its log: ``superseded`` (ticks skipped, summed over its
    warnings), ``late`` (ticks run more than a tenth of a period late), ``max_late_ms`` (sim ms, ``None``
    without a late tick)."""
    superseded = sum(int(m.group(1)) for m in SUPERSEDED_LOG.finditer(text))
    late = [int(m.group(2)) for m in LATE_LOG.finditer(text)]
    return {"superseded": superseded, "late": len(late), "max_late_ms": max(late) if late else None}


def clock_lag_from_log(text: str) -> dict[str, Any]:
    """The clock's own account from its log: ``max_lag_s`` (sim s; ``None`` when the log has no such line, e.g.
    the clock did not reach its end), ``dilations`` and ``dilated_s`` (0 when not held up)."""
    lag = CLOCK_LAG_LOG.findall(text)
    dilation = CLOCK_DILATION_LOG.findall(text)
    return {"max_lag_s": float(lag[-1]) if lag else None,
            "dilations": int(dilation[-1][0]) if dilation else 0,
            "dilated_s": float(dilation[-1][1]) if dilation else 0.0}


def realtime_health(counts: Mapping[str, int], topics: Iterable[TopicExpectation], *, duration_s: float,
                    clock_step_s: float, dispatch_period_s: float, dispatcher: Mapping[str, Any] | None,
                    clock: Mapping[str, Any], dispatcher_exempt: str = "", lockstep: bool = False,
                    thresholds: HealthThresholds = DEFAULT_THRESHOLDS) -> tuple[dict[str, Any], list[str]]:
    """The ``realtime_health`` record of a run and the reasons it is degraded (empty: ``ok``).

    :param counts: messages recorded per topic (the bag's).
    :param dispatcher: :func:`dispatcher_ticks_from_log`'s record, ``None`` for a run without a dispatcher.
    :param clock: :func:`clock_lag_from_log`'s record.
    :param dispatcher_exempt: why the dispatcher's ticks do not count ('' = they do).
    :param lockstep: a lock-step run: a judged topic that lost more than ``lockstep_lost_samples`` degrades it
        (one reason, :data:`LOCKSTEP_LOST_REASON`, naming the topics); the clock lag is recorded, not judged.
    """
    reasons: list[str] = []
    lockstep_losses: list[str] = []
    per_topic: dict[str, Any] = {}
    for spec in topics:
        expected = expected_samples(spec.period_s, duration_s)
        recorded = int(counts.get(spec.topic, 0))
        record: dict[str, Any] = {"expected": expected, "recorded": recorded, "lost": max(expected - recorded, 0)}
        if spec.exempt:
            record["exempt"] = spec.exempt
        elif lockstep and record["lost"] > thresholds.lockstep_lost_samples:
            lockstep_losses.append(f"{spec.topic} {recorded} of {expected}")
        elif not lockstep and recorded < thresholds.samples_needed(expected):
            reasons.append(f"{spec.topic}: {recorded} of {expected} samples recorded")
        elif recorded > thresholds.samples_allowed(expected):
            reasons.append(f"{spec.topic}: {recorded} samples recorded, {expected} expected (another publisher "
                           f"on the run's ROS_DOMAIN_ID?)")
        per_topic[spec.topic] = record
    if lockstep_losses:
        reasons.append(f"{LOCKSTEP_LOST_REASON}: {', '.join(lockstep_losses)}")
    ticks: dict[str, Any] | None = None
    if dispatcher is not None:
        ticks = {"superseded": int(dispatcher.get("superseded", 0)), "late": int(dispatcher.get("late", 0)),
                 "max_late_ms": dispatcher.get("max_late_ms")}
        if dispatcher_exempt:
            ticks["exempt"] = dispatcher_exempt
        else:
            if ticks["superseded"] > thresholds.max_superseded_ticks:
                reasons.append(f"dispatcher: {ticks['superseded']} dispatch tick(s) superseded")
            if ticks["late"] > thresholds.max_late_ticks:
                reasons.append(f"dispatcher: {ticks['late']} dispatch tick(s) late (up to "
                               f"{ticks['max_late_ms']} ms of sim time)")
    # a lock-step clock has no real-time target to lag behind: no limit
    lag_limit_s = None if lockstep else thresholds.clock_lag_limit_s(clock_step_s, dispatch_period_s)
    lag_s = clock.get("max_lag_s")
    if lag_s is not None and lag_limit_s is not None and lag_s > lag_limit_s:
        reasons.append(f"clock: lagged its real-time factor by up to {lag_s:.3f} s of sim time "
                       f"(limit {lag_limit_s:.3f} s)")
    record = {
        "topics": per_topic,
        "lost_samples": sum(r["lost"] for r in per_topic.values() if "exempt" not in r),
        "dispatch_ticks": ticks,
        "clock": {"max_lag_s": lag_s, "lag_limit_s": lag_limit_s, "dilations": int(clock.get("dilations", 0)),
                  "dilated_s": float(clock.get("dilated_s", 0.0))},
        "thresholds": asdict(thresholds),
        "result": RESULT_DEGRADED if reasons else RESULT_OK,
        "reasons": list(reasons),
    }
    return record, reasons


def realtime_health_lines(health: Mapping[str, Any], pace: str | None = None) -> list[str]:
    """``summary.txt``'s block for a ``realtime_health`` record (one line per topic)."""
    lines = [f"real-time health{'' if pace is None else f' (pace {pace})'}: {health.get('result', '-')}, "
             f"{health.get('lost_samples', 0)} samples lost"]
    for topic, record in (health.get("topics") or {}).items():
        exempt = f"  (not judged: {record['exempt']})" if record.get("exempt") else ""
        lines.append(f"  {topic:<28} {record.get('recorded')} of {record.get('expected')} samples{exempt}")
    ticks = health.get("dispatch_ticks")
    if ticks:
        late_ms = "" if ticks.get("max_late_ms") is None else f" (up to {ticks['max_late_ms']} ms of sim time)"
        exempt = f"  (not judged: {ticks['exempt']})" if ticks.get("exempt") else ""
        lines.append(f"  dispatch ticks               {ticks.get('superseded', 0)} superseded, "
                     f"{ticks.get('late', 0)} late{late_ms}{exempt}")
    clock = health.get("clock") or {}
    lag = clock.get("max_lag_s")
    lag_text = "-" if lag is None else f"{lag:.4f}"
    limit = clock.get("lag_limit_s")
    limit_text = "not judged: no real-time target" if limit is None else f"limit {limit:.4f} s"
    lines.append(f"  clock lag                    max {lag_text} s of sim time ({limit_text}), "
                 f"{clock.get('dilations', 0)} dilation(s)")
    return lines
