"""Switched load branches behind breakers, and the timed breaker logic of thesis section 4.3.

A :class:`BreakerPanel` holds the :class:`LoadBranch` es of one bus (the bus load is the sum over the closed
ones, load convention), a time-ordered schedule that :meth:`BreakerPanel.advance` applies once each, and
manual operations (:meth:`BreakerPanel.operate`, behind the ``operate_breaker`` service). Time is always an
argument (``now_s``), never read from a clock. Imports no ROS code.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Sequence

__all__ = ["BreakerAction", "BreakerError", "LoadBranch", "ScheduledOperation", "OperationResult",
           "BreakerPanel"]


class BreakerError(ValueError):
    """A panel that cannot be built: duplicate breaker names, a schedule naming an unknown breaker, ..."""


class BreakerAction(enum.Enum):
    """What an operation does to a breaker."""

    OPEN = "open"
    CLOSE = "close"

    @classmethod
    def parse(cls, text: str) -> "BreakerAction":
        """``"open"`` or ``"close"`` (case and surrounding blanks ignored) to the action.

        :raises ValueError: anything else; the message lists the allowed words.
        """
        if isinstance(text, BreakerAction):
            return text
        if isinstance(text, str):
            word = text.strip().lower()
            for action in cls:
                if action.value == word:
                    return action
        raise ValueError(f"breaker action must be one of {', '.join(a.value for a in cls)}, got {text!r}")

    @property
    def closes(self) -> bool:
        """True for :attr:`CLOSE` (the breaker's state after the operation)."""
        return self is BreakerAction.CLOSE


@dataclass(frozen=True)
class LoadBranch:
    """A load behind the breaker ``breaker``: ``p_mw + j q_mvar`` drawn when ``closed`` (load convention)."""

    breaker: str
    p_mw: float
    q_mvar: float
    closed: bool

    def __post_init__(self) -> None:
        if not isinstance(self.breaker, str) or not self.breaker:
            raise BreakerError(f"a breaker name must be a non-empty string, got {self.breaker!r}")
        for name in ("p_mw", "q_mvar"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise BreakerError(f"branch {self.breaker}: {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not isinstance(self.closed, bool):
            raise BreakerError(f"branch {self.breaker}: closed must be true or false, got {self.closed!r}")


@dataclass(frozen=True)
class ScheduledOperation:
    """Operate ``breaker`` with ``action`` at scenario time ``at_s``."""

    at_s: float
    breaker: str
    action: BreakerAction

    def __post_init__(self) -> None:
        if isinstance(self.at_s, bool) or not isinstance(self.at_s, (int, float)) or not math.isfinite(self.at_s):
            raise BreakerError(f"scheduled operation of {self.breaker}: at_s must be a finite number, "
                               f"got {self.at_s!r}")
        object.__setattr__(self, "at_s", float(self.at_s))
        if not isinstance(self.action, BreakerAction):
            object.__setattr__(self, "action", BreakerAction.parse(self.action))


@dataclass(frozen=True)
class OperationResult:
    """Outcome of one manual operation: ``success``, a human-readable ``reason``, and the breaker state
    ``closed`` afterwards (False when the breaker is unknown)."""

    success: bool
    reason: str
    closed: bool


class BreakerPanel:
    """The breakers of one load bus with their timed schedule.

    :param branches: the load branches; breaker names must be unique.
    :param schedule: operations in any order; each must name a breaker of ``branches``. Operations with the
        same ``at_s`` are applied in the order given.
    :param interlocks: groups of breakers of which at most one may be closed at any time (as the thesis' BRK4a
        and BRK4b, which switch one load between two branches): the initial state and the schedule must keep
        them, and :meth:`operate` refuses to close a breaker while another of its group is closed.
    :raises BreakerError: duplicate names, a schedule or interlock naming an unknown breaker, or an initial
        state or schedule that breaks an interlock.

    The inputs are copied, never mutated; the panel's own state changes through :meth:`advance` and
    :meth:`operate` only.
    """

    def __init__(self, branches: Sequence[LoadBranch], schedule: Sequence[ScheduledOperation] = (),
                 interlocks: Sequence[Sequence[str]] = ()) -> None:
        self._branches: tuple[LoadBranch, ...] = tuple(branches)
        names = [b.breaker for b in self._branches]
        seen: set[str] = set()
        for name in names:
            if name in seen:
                raise BreakerError(f"duplicate breaker name {name!r}")
            seen.add(name)
        self._position = {name: i for i, name in enumerate(names)}
        self._closed = [b.closed for b in self._branches]
        for k, op in enumerate(schedule):
            if op.breaker not in self._position:
                raise BreakerError(f"schedule[{k}] names unknown breaker {op.breaker!r}; "
                                   f"breakers: {self._known()}")
        # stable sort: equal times keep the given order
        self._schedule: tuple[ScheduledOperation, ...] = tuple(sorted(schedule, key=lambda op: op.at_s))
        self._next = 0
        self._interlocks: tuple[tuple[str, ...], ...] = tuple(tuple(group) for group in interlocks)
        for k, group in enumerate(self._interlocks):
            unknown = [name for name in group if name not in self._position]
            if unknown or len(group) < 2 or len(set(group)) != len(group):
                raise BreakerError(f"interlocks[{k}] = {list(group)}: a group of two or more distinct breakers of "
                                   f"this bus ({self._known()})" + (f"; unknown: {unknown}" if unknown else ""))
        broken = self._broken(self._closed)
        if broken:
            raise BreakerError(f"the initial state breaks an interlock: {broken}")
        closed = list(self._closed)
        for op in self._schedule:
            closed[self._position[op.breaker]] = op.action.closes
            broken = self._broken(closed)
            if broken:
                raise BreakerError(f"the schedule breaks an interlock at {op.at_s:g} s ({op.action.value} "
                                   f"{op.breaker}): {broken}; open the other breaker first")

    def _broken(self, closed: Sequence[bool]) -> str:
        """The first interlock group with more than one closed breaker in ``closed``, in words ("" = none)."""
        for group in self._interlocks:
            on = [name for name in group if closed[self._position[name]]]
            if len(on) > 1:
                return f"{' and '.join(on)} closed together (interlock {', '.join(group)})"
        return ""

    @property
    def interlocks(self) -> tuple[tuple[str, ...], ...]:
        """The interlock groups (at most one closed breaker in each)."""
        return self._interlocks

    # ----- time-driven logic -----------------------------------------------------------------------
    def advance(self, now_s: float) -> list[ScheduledOperation]:
        """Apply every scheduled operation with ``at_s <= now_s`` not applied yet, in time order.

        Each operation is applied exactly once, however often ``advance`` is called; a clock that goes
        backwards does not undo anything. Returns the operations applied by this call.
        """
        applied: list[ScheduledOperation] = []
        while self._next < len(self._schedule) and self._schedule[self._next].at_s <= now_s:
            op = self._schedule[self._next]
            self._closed[self._position[op.breaker]] = op.action.closes
            applied.append(op)
            self._next += 1
        return applied

    @property
    def pending(self) -> tuple[ScheduledOperation, ...]:
        """Scheduled operations not applied yet, in time order."""
        return self._schedule[self._next:]

    @property
    def schedule(self) -> tuple[ScheduledOperation, ...]:
        """The whole schedule, in time order."""
        return self._schedule

    # ----- manual operation (the breaker service) --------------------------------------------------
    def operate(self, breaker: str, action: BreakerAction | str) -> OperationResult:
        """Open or close ``breaker`` now.

        An unknown breaker or action gives ``success=False`` with a reason naming the valid choices; a
        breaker already in the requested state gives ``success=True`` with a reason saying so.
        """
        position = self._position.get(breaker) if isinstance(breaker, str) else None
        if position is None:
            return OperationResult(False, f"unknown breaker {breaker!r}; breakers: {self._known()}", False)
        try:
            parsed = BreakerAction.parse(action)
        except ValueError as exc:
            return OperationResult(False, str(exc), self._closed[position])
        state = "closed" if parsed.closes else "open"
        if self._closed[position] == parsed.closes:
            return OperationResult(True, f"{breaker} already {state}", self._closed[position])
        if parsed.closes:
            trial = list(self._closed)
            trial[position] = True
            broken = self._broken(trial)
            if broken:
                return OperationResult(False, f"interlock: closing {breaker} would leave {broken}; open the other "
                                              f"breaker first", False)
        self._closed[position] = parsed.closes
        return OperationResult(True, f"{breaker} {state}", self._closed[position])

    # ----- state -----------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Breaker names in branch order."""
        return tuple(b.breaker for b in self._branches)

    @property
    def branches(self) -> tuple[LoadBranch, ...]:
        """The branches as given at construction (their ``closed`` is the *initial* state)."""
        return self._branches

    @property
    def closed(self) -> tuple[bool, ...]:
        """Current state of each breaker, in branch order."""
        return tuple(self._closed)

    def is_closed(self, breaker: str) -> bool:
        """Current state of ``breaker``; :class:`KeyError` naming the breakers if it is unknown."""
        try:
            return self._closed[self._position[breaker]]
        except KeyError:
            raise KeyError(f"unknown breaker {breaker!r}; breakers: {self._known()}") from None

    @property
    def p_mw(self) -> float:
        """Real power drawn by the bus: the sum over closed branches (load convention)."""
        return float(sum(b.p_mw for b, c in zip(self._branches, self._closed) if c))

    @property
    def q_mvar(self) -> float:
        """Reactive power drawn by the bus, positive inductive: the sum over closed branches."""
        return float(sum(b.q_mvar for b, c in zip(self._branches, self._closed) if c))

    def _known(self) -> str:
        return ", ".join(self.names) if self._branches else "(none)"

    def __repr__(self) -> str:
        states = ", ".join(f"{n}={'closed' if c else 'open'}" for n, c in zip(self.names, self._closed))
        return f"BreakerPanel({states}; {len(self.pending)} pending)"
