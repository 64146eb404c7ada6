"""Lock-step pacing, the bookkeeping: who must answer a phase, when the graph is settled, the next step's time.

The scenario clock (its ROS adapter) grants each step in phases (:data:`PHASES`) and waits for every member
that works in that phase; :class:`StepBarrier` keeps the members, the answers outstanding and each member's
next due time, and chooses the next step's time. :func:`settle_problems` says what keeps a graph from being
complete before t = 0. Pure Python, no ROS; the protocol is in docs/lockstep.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Iterable, Mapping

#: The phases of a step, in order: plants and meters; the state estimator (when a run has one: a phase nobody
#: works in is not granted); then the feeder solver and the dispatcher.
PHASE_DEVICES = 0
PHASE_GRID = 1
PHASE_ESTIMATE = 2
PHASES = (PHASE_DEVICES, PHASE_ESTIMATE, PHASE_GRID)
PHASE_SETTLE = 255          # before t = 0: members report their DDS matches
NO_DUE = -1                 # a member with no work ahead
#: Longest wall time the clock waits before t = 0 for every member to be up and matched; after it the run fails
#: without a step (the clock's ``lockstep_settle_s``; docs/lockstep.md, "Before t = 0: settling"), s.
SETTLE_LIMIT_S = 120.0


class LockstepError(ValueError):
    """A member's report or answer that the barrier cannot take (the message names the member and field)."""


@dataclass
class Member:
    """One stepped process: the ROS nodes it covers, the phases it works in, its next due time."""

    name: str
    nodes: tuple[str, ...]
    phases: frozenset[int]
    next_due_ns: int = NO_DUE
    report: "SettleReport | None" = None


@dataclass(frozen=True)
class SettleReport:
    """What one process has matched: per topic, the reliable writers and readers it holds and how many peers
    each has matched (the smallest count over its endpoints on that topic), and whether it is ready (a
    recorder that has not yet subscribed to every topic it must record is not)."""

    writers: Mapping[str, tuple[int, int]] = field(default_factory=dict)   # topic -> (endpoints, min matched)
    readers: Mapping[str, tuple[int, int]] = field(default_factory=dict)
    ready: bool = True
    waiting_for: str = ""

    def to_json(self) -> str:
        return json.dumps({"writers": {t: list(v) for t, v in self.writers.items()},
                           "readers": {t: list(v) for t, v in self.readers.items()},
                           "ready": self.ready, "waiting_for": self.waiting_for}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, member: str = "?") -> "SettleReport":
        """:raises LockstepError: not the JSON :meth:`to_json` writes (the message names ``member``)."""
        try:
            data = json.loads(text)
            writers = {str(t): (int(v[0]), int(v[1])) for t, v in data.get("writers", {}).items()}
            readers = {str(t): (int(v[0]), int(v[1])) for t, v in data.get("readers", {}).items()}
            return cls(writers, readers, bool(data.get("ready", True)), str(data.get("waiting_for", "")))
        except (ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
            raise LockstepError(f"member {member}: settle report is not valid: {exc}: {text[:200]!r}") from None


def settle_problems(reports: Mapping[str, SettleReport]) -> list[str]:
    """Why the graph of these processes is not complete yet (empty = it is).

    Complete means: every process is ready; on every topic, each reliable writer has matched at least every
    reliable reader the processes hold, and each reliable reader every writer. A writer then waits for the
    acknowledgement of each reader that must see its samples, so nothing published from t = 0 on is missed."""
    readers: dict[str, int] = {}
    writers: dict[str, int] = {}
    for report in reports.values():
        for topic, (count, _) in report.readers.items():
            readers[topic] = readers.get(topic, 0) + count
        for topic, (count, _) in report.writers.items():
            writers[topic] = writers.get(topic, 0) + count
    problems = []
    for name, report in sorted(reports.items()):
        if not report.ready:
            problems.append(f"{name} is not ready ({report.waiting_for or 'no reason given'})")
        for topic, (_, matched) in sorted(report.writers.items()):
            if matched < readers.get(topic, 0):
                problems.append(f"{name}'s writer on {topic} matched {matched} of {readers[topic]} reader(s)")
        for topic, (_, matched) in sorted(report.readers.items()):
            if matched < writers.get(topic, 0):
                problems.append(f"{name}'s reader on {topic} matched {matched} of {writers[topic]} writer(s)")
    return problems


def next_step_ns(now_ns: int, dues_ns: Iterable[int], step_ns: int, duration_ns: int) -> int:
    """The time of the step after ``now_ns``: the earliest due time of any member, rounded up to the clock's
    grid of ``step_ns`` and at least one step on, at most ``duration_ns``; ``duration_ns`` when nobody has work.

    Steps in which nobody has work are skipped; a due time between two grid points is served at the next one,
    as the real-time clock would serve it."""
    if step_ns <= 0:
        raise ValueError(f"step_ns must be positive, got {step_ns}")
    due = [d for d in dues_ns if d >= 0]
    if not due:
        return duration_ns
    target = max(min(due), now_ns + 1)
    rounded = -(-target // step_ns) * step_ns
    return min(max(rounded, now_ns + step_ns), duration_ns)


class StepBarrier:
    """The members of a lock-step run and the answers one granted phase still waits for."""

    def __init__(self, expected_nodes: int, expected_observers: int = 0) -> None:
        if expected_nodes < 0 or expected_observers < 0:
            raise ValueError("expected member counts must not be negative")
        self.expected_nodes = expected_nodes
        self.expected_observers = expected_observers
        self.members: dict[str, Member] = {}
        self.step = -1
        self.phase = PHASE_SETTLE
        self.pending: set[str] = set()

    # ----- membership ---------------------------------------------------------------------------------
    def register(self, name: str, nodes: Iterable[str], phases: Iterable[int], report: SettleReport,
                 next_due_ns: int = NO_DUE) -> Member:
        """Add or update a member from its settle report (with its first due time).

        :raises LockstepError: a phase that is not one of :data:`PHASES`."""
        phase_set = frozenset(int(p) for p in phases)
        unknown = sorted(phase_set - set(PHASES))
        if unknown:
            raise LockstepError(f"member {name}: unknown phase(s) {unknown} (phases are {list(PHASES)})")
        member = self.members.get(name)
        if member is None:
            member = self.members[name] = Member(name, tuple(nodes), phase_set)
        else:
            member.nodes, member.phases = tuple(nodes), phase_set
        member.report = report
        member.next_due_ns = int(next_due_ns)
        return member

    @property
    def stepped_nodes(self) -> set[str]:
        return {node for m in self.members.values() if m.phases for node in m.nodes}

    @property
    def observers(self) -> list[str]:
        return sorted(m.name for m in self.members.values() if not m.phases)

    def start_problems(self) -> list[str]:
        """Why the run cannot start yet: members missing, or :func:`settle_problems` (empty = it can)."""
        problems = []
        nodes = len(self.stepped_nodes)
        if nodes < self.expected_nodes:
            problems.append(f"{nodes} of {self.expected_nodes} stepped node(s) have reported")
        if len(self.observers) < self.expected_observers:
            problems.append(f"{len(self.observers)} of {self.expected_observers} observer(s) have reported")
        reports = {m.name: m.report for m in self.members.values() if m.report is not None}
        return problems + settle_problems(reports)

    def remove(self, name: str) -> Member | None:
        """Drop a member that left the graph (it is no longer waited for)."""
        member = self.members.pop(name, None)
        self.pending.discard(name)
        return member

    # ----- steps --------------------------------------------------------------------------------------
    def grant(self, step: int, phase: int) -> set[str]:
        """Start waiting for the members of ``phase`` at ``step``; returns their names."""
        if phase not in PHASES:
            raise LockstepError(f"cannot grant phase {phase} (phases are {list(PHASES)})")
        self.step, self.phase = step, phase
        self.pending = {m.name for m in self.members.values() if phase in m.phases}
        return set(self.pending)

    def next_phase(self, after: int) -> int | None:
        """The phase of this step after ``after`` that some member works in (None: the step is done)."""
        for phase in PHASES[PHASES.index(after) + 1:]:
            if any(phase in m.phases for m in self.members.values()):
                return phase
        return None

    def answer(self, name: str, step: int, phase: int, next_due_ns: int) -> bool:
        """Book an acknowledgement; True when it was the last one the granted phase waited for.

        An answer to another step or phase (a late duplicate) or from a non-member changes nothing."""
        if step != self.step or phase != self.phase or name not in self.pending:
            return False
        self.pending.discard(name)
        self.members[name].next_due_ns = int(next_due_ns)
        return not self.pending

    @property
    def complete(self) -> bool:
        return not self.pending

    def dues_ns(self) -> list[int]:
        return [m.next_due_ns for m in self.members.values() if m.phases]
