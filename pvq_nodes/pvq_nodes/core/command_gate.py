"""The command path into a device: a command or setpoint as plain values, and the gate that accepts it.

:class:`Command` (reactive power to an inverter) and :class:`Setpoint` (voltage to the substation) are what
the dispatcher builds and signs and what a device verifies and gates (:mod:`pvq_nodes.core.auth` covers their
fields; :mod:`pvq_nodes.ros.command_wire` puts them on the wire). :class:`CommandGate` / :class:`SetpointGate`
accept one when it is authentic (the ``verifier`` hook), valid, unexpired, not from the future and newer by
``(issue_time, sequence)`` than the last accepted. No ROS; time is always an argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

__all__ = [
    "CLOCK_WALL_SKEW_S",
    "FUTURE_TOLERANCE_S",
    "NS_PER_S",
    "Command",
    "CommandGate",
    "Setpoint",
    "SetpointGate",
    "Verifier",
    "clock_skew_s",
    "future_tolerance_s",
]

NS_PER_S = 1_000_000_000

#: How far ahead of the receiver's clock an authentic command or setpoint without expiry (``valid_for_s`` 0)
#: may be issued, s. Sim time restarts at 0 in every run, so an issue time far ahead is a command of another
#: run (or of a sender whose clock ran away); accepted, it would also block every genuine command as "out of
#: order" until the receiver's clock caught up with it. 1 s is the default validity (4 dispatch periods of
#: 0.25 s) and far above the skew of the emulation's clocks (one /clock step, 5 ms, plus delivery).
FUTURE_TOLERANCE_S = 1.0
#: in real-time pace, how far in wall time a receiver's clock may trail the sender's (s; times the real-time
#: factor in sim time) on top of the tolerance: a process the host starves reads its time beacons late (an
#: overloaded run at rtf 8 had an inverter over 1 s of sim time, 125 ms of wall time, behind the dispatcher)
CLOCK_WALL_SKEW_S = 0.25


def clock_skew_s(real_time_factor: float | None) -> float:
    """The clock skew a gate allows beyond :func:`future_tolerance_s` in a run, sim s: none in lock-step
    (``real_time_factor`` None: every clock holds at each step), else :data:`CLOCK_WALL_SKEW_S` of wall time."""
    return 0.0 if real_time_factor is None else float(real_time_factor) * CLOCK_WALL_SKEW_S


def future_tolerance_s(valid_for_s: float) -> float:
    """How far ahead of the receiver's clock a command valid for ``valid_for_s`` may be issued, s: its own
    validity (a skew beyond it would expire the same commands if the clocks were the other way round, and an
    accepted one can then hold back genuine commands no longer than the sender let it be in force), or
    :data:`FUTURE_TOLERANCE_S` for a command without expiry."""
    return valid_for_s if valid_for_s > 0.0 else FUTURE_TOLERANCE_S


def _timing_refusal(issue_time_ns: int, valid_for_s: float, now_s: float, skew_s: float) -> str | None:
    """``expired`` or ``from the future`` (issued ahead of ``now_s`` by more than :func:`future_tolerance_s`
    plus ``skew_s``), else None."""
    issue_s = issue_time_ns / NS_PER_S
    if valid_for_s > 0.0 and now_s > issue_s + valid_for_s:
        return f"expired: issued at {issue_s:.6g} s, valid for {valid_for_s:g} s, now {now_s:.6g} s"
    ahead_s = issue_s - now_s
    tolerance_s = future_tolerance_s(valid_for_s) + skew_s
    if ahead_s > tolerance_s:
        return (f"from the future: issued {ahead_s:.6g} s after this device's time (issue_time {issue_s:.6g} s, "
                f"now {now_s:.6g} s, tolerance {tolerance_s:g} s): from another run or a clock gone wrong")
    return None


def _gate_refusal(verifier: Callable[[Any], "str | None"] | None, message: Any, last_key: tuple[int, int] | None,
                  now_s: float, *, last: str, skew_s: float) -> str | None:
    """The checks a :class:`CommandGate` and a :class:`SetpointGate` share, in order: the ``verifier`` (an
    unauthentic message is refused before anything it claims is believed), :func:`_timing_refusal`, then the
    ordering: ``(issue_time, sequence)`` must be newer than ``last_key`` (the ``last`` one, named so in the
    reason)."""
    if verifier is not None:
        reason = verifier(message)
        if reason is not None:
            return f"authentication failed: {reason}"
    timing = _timing_refusal(int(message.issue_time_ns), message.valid_for_s, now_s, skew_s)
    if timing is not None:
        return timing
    key = (int(message.issue_time_ns), int(message.sequence))
    if last_key is not None and key <= last_key:
        kind = "replay" if key == last_key else "out of order"
        return (f"{kind}: (issue_time {key[0] / NS_PER_S:.6g} s, sequence {key[1]}) is not newer than the "
                f"{last} (issue_time {last_key[0] / NS_PER_S:.6g} s, sequence {last_key[1]})")
    return None


class _Validity:
    """Issue time and validity, shared by commands and setpoints (``issue_time_ns``, ``valid_for_s``)."""

    issue_time_ns: int
    valid_for_s: float

    @property
    def issue_time_s(self) -> float:
        return self.issue_time_ns / NS_PER_S

    def expired(self, now_s: float) -> bool:
        """True when ``valid_for_s > 0`` and ``now_s`` is past ``issue_time + valid_for_s``."""
        return self.valid_for_s > 0.0 and now_s > self.issue_time_s + self.valid_for_s


@dataclass(frozen=True)
class Command(_Validity):
    """The fields of one ``ReactivePowerCommand`` as plain values (what the gate and a verifier look at).

    :ivar target_bus: the bus the command is for.
    :ivar q_mvar: commanded reactive power, generator convention.
    :ivar sequence: the dispatcher's counter (restarts at 1 when the dispatcher restarts).
    :ivar issue_time_ns: ROS time of issue, integer nanoseconds (exact comparisons).
    :ivar valid_for_s: the command expires ``issue_time + valid_for_s``; 0 = no expiry.
    :ivar dispatch_id: the dispatch that produced it.
    :ivar stamp_ns: the header stamp, integer nanoseconds.
    :ivar frame_id: the header frame id.
    :ivar auth_tag: the authentication tag (empty = unauthenticated).
    """

    target_bus: int
    q_mvar: float
    sequence: int
    issue_time_ns: int
    valid_for_s: float = 0.0
    dispatch_id: int = 0
    stamp_ns: int = 0
    frame_id: str = ""
    auth_tag: bytes = b""

    def with_auth_tag(self, auth_tag: bytes) -> "Command":
        """This command carrying ``auth_tag`` (as ``dataclasses.replace``, which costs 5x more per command)."""
        return Command(self.target_bus, self.q_mvar, self.sequence, self.issue_time_ns, self.valid_for_s,
                       self.dispatch_id, self.stamp_ns, self.frame_id, auth_tag)


#: an authentication hook: the command -> a refusal reason, or None when it verifies
Verifier = Callable[[Command], "str | None"]


class CommandGate:
    """Decides whether an inverter accepts a command; remembers the newest accepted one.

    A command is accepted when it is for ``bus``, ``q_mvar`` is finite, ``valid_for_s`` is finite and >= 0,
    the ``verifier`` (if any) has no objection, it has not expired at ``now_s``, it was not issued ahead of
    ``now_s`` by more than :func:`future_tolerance_s` (``from the future``), and ``(issue_time, sequence)`` is
    greater than the last accepted command's. Ordering by issue time first means a restarted dispatcher
    (sequence back at 1, later issue time) is accepted while a replay or an older command that arrives late is
    not; the future check keeps an authentic command of another run (sim time restarts at 0) from being taken as
    the newest and holding back every genuine one. ``skew_s`` widens the future check by the clock skew the
    run allows (:func:`clock_skew_s`).
    """

    def __init__(self, bus: int, verifier: Verifier | None = None, skew_s: float = 0.0) -> None:
        self._bus = int(bus)
        self.verifier = verifier
        self.skew_s = float(skew_s)
        self._last_key: tuple[int, int] | None = None

    @property
    def last_key(self) -> tuple[int, int] | None:
        """``(issue_time_ns, sequence)`` of the last accepted command, None before the first."""
        return self._last_key

    def refusal(self, command: Command, now_s: float) -> str | None:
        """Why ``command`` would be refused at ``now_s`` (None = it would be accepted); changes nothing."""
        if int(command.target_bus) != self._bus:
            return f"target_bus {command.target_bus} is not this inverter's bus {self._bus}"
        if not math.isfinite(command.q_mvar):
            return f"q_mvar {command.q_mvar} is not finite"
        if not (math.isfinite(command.valid_for_s) and command.valid_for_s >= 0.0):
            return f"valid_for_s {command.valid_for_s} is not a finite number >= 0"
        return _gate_refusal(self.verifier, command, self._last_key, now_s, last="last accepted",
                             skew_s=self.skew_s)

    def offer(self, command: Command, now_s: float) -> str | None:
        """Accept ``command`` (remembering it as the newest) or return why it is refused."""
        reason = self.refusal(command, now_s)
        if reason is None:
            self._last_key = (int(command.issue_time_ns), int(command.sequence))
        return reason


@dataclass(frozen=True)
class Setpoint(_Validity):
    """The fields of one ``VoltageSetpoint`` as plain values (what the :class:`SetpointGate` looks at).

    :ivar v_pu: the substation voltage setpoint.
    :ivar sequence: / :ivar issue_time_ns: / :ivar valid_for_s: / :ivar dispatch_id: / :ivar auth_tag: as in
        :class:`Command`.
    """

    v_pu: float
    sequence: int
    issue_time_ns: int
    valid_for_s: float = 0.0
    dispatch_id: int = 0
    auth_tag: bytes = b""

    def with_auth_tag(self, auth_tag: bytes) -> "Setpoint":
        """This setpoint carrying ``auth_tag``."""
        return Setpoint(self.v_pu, self.sequence, self.issue_time_ns, self.valid_for_s, self.dispatch_id, auth_tag)


class SetpointGate:
    """Decides whether the substation regulator takes a voltage setpoint: the :class:`CommandGate` of setpoints.

    Accepted when ``v_pu`` is a positive number, ``valid_for_s`` is finite and >= 0, the ``verifier`` (if any:
    :meth:`pvq_nodes.core.auth.CommandVerifier.check_setpoint`) has no objection, it has neither expired nor
    come from the future at ``now_s`` (as for commands), and ``(issue_time, sequence)`` is greater than the
    setpoint in force's. Refusals are counted (:attr:`rejected`, :attr:`last_rejection`), so the feeder solver
    can publish them. ``skew_s``: as for :class:`CommandGate`.
    """

    def __init__(self, verifier: Callable[[Setpoint], "str | None"] | None = None, skew_s: float = 0.0) -> None:
        self.verifier = verifier
        self.skew_s = float(skew_s)
        self._last_key: tuple[int, int] | None = None
        self.accepted = 0
        self.rejected = 0
        self.last_rejection = ""

    @property
    def last_key(self) -> tuple[int, int] | None:
        """``(issue_time_ns, sequence)`` of the setpoint in force, None before the first."""
        return self._last_key

    def refusal(self, setpoint: Setpoint, now_s: float) -> str | None:
        """Why ``setpoint`` would be refused at ``now_s`` (None = it would be applied); changes nothing."""
        if not (math.isfinite(setpoint.v_pu) and setpoint.v_pu > 0.0):
            return f"invalid: v_pu {setpoint.v_pu} is not a positive number"
        if not (math.isfinite(setpoint.valid_for_s) and setpoint.valid_for_s >= 0.0):
            return f"invalid: valid_for_s {setpoint.valid_for_s} is not a finite number >= 0"
        return _gate_refusal(self.verifier, setpoint, self._last_key, now_s, last="setpoint in force",
                             skew_s=self.skew_s)

    def offer(self, setpoint: Setpoint, now_s: float) -> str | None:
        """Accept ``setpoint`` (it is then the one in force) or count and return why it is refused."""
        reason = self.refusal(setpoint, now_s)
        if reason is None:
            self._last_key = (int(setpoint.issue_time_ns), int(setpoint.sequence))
            self.accepted += 1
        else:
            self.rejected += 1
            self.last_rejection = reason
        return reason
