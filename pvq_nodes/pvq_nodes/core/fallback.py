"""What an inverter does with its reactive power when the dispatcher's commands stop coming, without ROS.

INTERFACE (fixed by the lead; see docs/architecture.md "Fallbacks"): :class:`FallbackSpec` is the contract
between the scenario loader, the inverter node and the dispatcher (which needs to know what Q an unavailable
inverter holds). The behaviour is implemented by the inverter-side work in this module.

This module imports no ROS code; time is always an argument.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Callable, Mapping

__all__ = [
    "FALLBACK_MODES",
    "LINK_LOST",
    "LINK_OK",
    "LINK_STALE",
    "MODE_DISPATCHED",
    "MODE_FIXED_PF",
    "MODE_HOLD_LAST",
    "MODE_NO_COMMAND",
    "MODE_UNITY_PF",
    "MODE_VOLT_VAR",
    "Command",
    "CommandGate",
    "ControlDecision",
    "FUTURE_TOLERANCE_S",
    "FallbackSpec",
    "FallbackSpecError",
    "ReactivePowerController",
    "Setpoint",
    "SetpointGate",
    "Verifier",
    "VOLT_VAR_CATEGORY_B_Q_PCT",
    "VOLT_VAR_CATEGORY_B_V_PU",
    "clip_q_mvar",
    "fixed_pf_q_mvar",
    "future_tolerance_s",
    "implied_q_mvar",
    "q_capability_mvar",
    "volt_var_q_mvar",
]

#: ``hold`` the last command clipped to the present capability; ``unity`` power factor (Q = 0);
#: ``volt_var`` IEEE 1547-2018 Volt-VAR on the PCC voltage; ``fixed_pf`` a fixed power factor.
FALLBACK_MODES = ("hold", "unity", "volt_var", "fixed_pf")

#: IEEE 1547-2018 table 8, Category B default Volt-VAR curve (V_ref = 1.0 pu): voltages V1..V4 in pu and
#: reactive power Q1..Q4 in percent of the nameplate apparent power, positive = injection (capacitive).
VOLT_VAR_CATEGORY_B_V_PU = (0.92, 0.98, 1.02, 1.08)
VOLT_VAR_CATEGORY_B_Q_PCT = (44.0, 0.0, 0.0, -44.0)

# control modes and link states: the values of pvq_msgs/InverterTelemetry's MODE_* and LINK_* constants
MODE_DISPATCHED = 0     # following the dispatcher's command
MODE_HOLD_LAST = 1      # fallback "hold"
MODE_UNITY_PF = 2       # fallback "unity"
MODE_VOLT_VAR = 3       # fallback "volt_var"
MODE_FIXED_PF = 4       # fallback "fixed_pf"
MODE_NO_COMMAND = 5     # no command yet and no fallback from the start: Q = 0
LINK_OK = 0
LINK_STALE = 1          # the command in force is stale
LINK_LOST = 2           # the command writer is not alive, or the command deadline was missed

#: fallback mode -> the control mode reported while it is in force
FALLBACK_CONTROL_MODES = {"hold": MODE_HOLD_LAST, "unity": MODE_UNITY_PF, "volt_var": MODE_VOLT_VAR,
                          "fixed_pf": MODE_FIXED_PF}

#: open interval the Volt-VAR voltages must lie in, pu
VOLT_VAR_V_MIN_PU = 0.5
VOLT_VAR_V_MAX_PU = 1.5
#: Volt-VAR reactive power bound, percent of S
VOLT_VAR_Q_MAX_PCT = 100.0
VOLT_VAR_POINTS = 4


class FallbackSpecError(ValueError):
    """A fallback specification with a bad field; the message names the field and the value."""


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FallbackSpecError(f"{name}: must be a number, got {type(value).__name__} {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise FallbackSpecError(f"{name}: must be finite, got {value!r}")
    return number


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise FallbackSpecError(f"{name}: must be true or false, got {type(value).__name__} {value!r}")
    return value


def _points(name: str, value: Any) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise FallbackSpecError(f"{name}: must be a list of {VOLT_VAR_POINTS} numbers, got {value!r}")
    if len(value) != VOLT_VAR_POINTS:
        raise FallbackSpecError(f"{name}: must have {VOLT_VAR_POINTS} points, got {len(value)}: {list(value)!r}")
    return tuple(_number(f"{name}[{k}]", v) for k, v in enumerate(value))


@dataclass(frozen=True)
class FallbackSpec:
    """An inverter's reversion behaviour (SunSpec model 704's reversion timer, then a local mode).

    :ivar mode: one of :data:`FALLBACK_MODES`.
    :ivar reversion_timeout_s: a command older than this (sim time since its ``issue_time``), or past its
        ``valid_for_s``, is stale and the fallback takes over.
    :ivar ramp_time_s: transitions (into the fallback, between fallback targets, and back to dispatched
        commands) change Q by at most ``s_rating_mva`` per ``ramp_time_s``.
    :ivar power_factor: ``fixed_pf``: the power factor (0 < pf <= 1).
    :ivar pf_absorbing: ``fixed_pf``: True = the inverter absorbs vars (inductive), False = supplies them.
    :ivar volt_var_v_pu: ``volt_var``: V1..V4 (increasing).
    :ivar volt_var_q_pct: ``volt_var``: Q1..Q4 in percent of S, positive = injection.
    :ivar start_in_fallback: True = the fallback applies from the start, before any command (purely local
        control, no dispatcher); False = Q 0 until the first command (``MODE_NO_COMMAND``).
    :raises FallbackSpecError: a field out of its range (checked on construction).
    """

    mode: str = "hold"
    reversion_timeout_s: float = 0.75
    ramp_time_s: float = 0.1
    power_factor: float = 0.95
    pf_absorbing: bool = False
    volt_var_v_pu: tuple[float, ...] = VOLT_VAR_CATEGORY_B_V_PU
    volt_var_q_pct: tuple[float, ...] = VOLT_VAR_CATEGORY_B_Q_PCT
    start_in_fallback: bool = False

    def __post_init__(self) -> None:
        if self.mode not in FALLBACK_MODES:
            raise FallbackSpecError(f"mode: must be one of {list(FALLBACK_MODES)}, got {self.mode!r}")
        timeout_s = _number("reversion_timeout_s", self.reversion_timeout_s)
        if not timeout_s > 0.0:
            raise FallbackSpecError(f"reversion_timeout_s: must be > 0, got {self.reversion_timeout_s!r}")
        ramp_s = _number("ramp_time_s", self.ramp_time_s)
        if not ramp_s >= 0.0:
            raise FallbackSpecError(f"ramp_time_s: must be >= 0, got {self.ramp_time_s!r}")
        pf = _number("power_factor", self.power_factor)
        if not 0.0 < pf <= 1.0:
            raise FallbackSpecError(f"power_factor: must be in (0, 1], got {self.power_factor!r}")
        _flag("pf_absorbing", self.pf_absorbing)
        _flag("start_in_fallback", self.start_in_fallback)
        v_pu = _points("volt_var_v_pu", self.volt_var_v_pu)
        for k, v in enumerate(v_pu):
            if not VOLT_VAR_V_MIN_PU < v < VOLT_VAR_V_MAX_PU:
                raise FallbackSpecError(f"volt_var_v_pu[{k}]: must be in ({VOLT_VAR_V_MIN_PU:g}, "
                                        f"{VOLT_VAR_V_MAX_PU:g}) pu, got {v!r}")
        for k in range(1, len(v_pu)):
            if not v_pu[k] > v_pu[k - 1]:
                raise FallbackSpecError(f"volt_var_v_pu: must be increasing, got {list(v_pu)!r} "
                                        f"(element [{k}] {v_pu[k]!r} <= {v_pu[k - 1]!r})")
        q_pct = _points("volt_var_q_pct", self.volt_var_q_pct)
        for k, q in enumerate(q_pct):
            if not -VOLT_VAR_Q_MAX_PCT <= q <= VOLT_VAR_Q_MAX_PCT:
                raise FallbackSpecError(f"volt_var_q_pct[{k}]: must be in [-{VOLT_VAR_Q_MAX_PCT:g}, "
                                        f"{VOLT_VAR_Q_MAX_PCT:g}] percent, got {q!r}")
        # normalise (frozen dataclass: through object.__setattr__) so equal specs compare equal
        object.__setattr__(self, "reversion_timeout_s", timeout_s)
        object.__setattr__(self, "ramp_time_s", ramp_s)
        object.__setattr__(self, "power_factor", pf)
        object.__setattr__(self, "volt_var_v_pu", v_pu)
        object.__setattr__(self, "volt_var_q_pct", q_pct)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (lists for the curve), keys = the field names; ``from_dict`` reads it back."""
        data = asdict(self)
        data["volt_var_v_pu"] = list(self.volt_var_v_pu)
        data["volt_var_q_pct"] = list(self.volt_var_q_pct)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "FallbackSpec":
        """A spec from a mapping of field names (missing keys take the defaults).

        :raises FallbackSpecError: not a mapping, an unknown key, or a field out of its range.
        """
        if not isinstance(data, Mapping):
            raise FallbackSpecError(f"a fallback spec must be a mapping, got {type(data).__name__} {data!r}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(str(key) for key in data if key not in known)
        if unknown:
            raise FallbackSpecError(f"{unknown[0]}: unknown fallback key (known: {', '.join(known)})")
        return cls(**dict(data))


# ----- steady-state reactive power of each mode -----------------------------------------------------------
def q_capability_mvar(p_mw: float, s_rating_mva: float) -> float:
    """``sqrt(S^2 - P^2)``, 0 when P is at or beyond the rating (real power first)."""
    return math.sqrt(max(s_rating_mva * s_rating_mva - p_mw * p_mw, 0.0))


def clip_q_mvar(q_mvar: float, p_mw: float, s_rating_mva: float) -> float:
    """``q_mvar`` limited to +-``sqrt(S^2 - P^2)``."""
    q_max = q_capability_mvar(p_mw, s_rating_mva)
    return min(max(q_mvar, -q_max), q_max)


def volt_var_q_mvar(spec: FallbackSpec, v_pu: float, s_rating_mva: float) -> float:
    """The Volt-VAR curve at ``v_pu``, in Mvar (not clipped to the capability)::

        Q1 ----.                     piecewise linear between (V1, Q1) .. (V4, Q4),
                `.                   flat outside [V1, V4];
                  `--------.         Q_k in percent of S, positive = injection.
                  V2      V3 `.
                               `---- Q4
        V1                     V4

    :raises ValueError: ``v_pu`` not finite.
    """
    if not math.isfinite(v_pu):
        raise ValueError(f"v_pu must be finite, got {v_pu!r}")
    v_points = spec.volt_var_v_pu
    q_points = spec.volt_var_q_pct
    if v_pu <= v_points[0]:
        q_pct = q_points[0]
    elif v_pu >= v_points[-1]:
        q_pct = q_points[-1]
    else:
        q_pct = q_points[-1]
        for k in range(1, len(v_points)):
            if v_pu <= v_points[k]:
                share = (v_pu - v_points[k - 1]) / (v_points[k] - v_points[k - 1])
                q_pct = q_points[k - 1] + share * (q_points[k] - q_points[k - 1])
                break
    return q_pct / 100.0 * s_rating_mva


def fixed_pf_q_mvar(spec: FallbackSpec, p_mw: float) -> float:
    """``P * tan(acos(pf))``, negative when ``pf_absorbing`` (not clipped to the capability)."""
    q_mvar = abs(p_mw) * math.tan(math.acos(spec.power_factor))
    return -q_mvar if spec.pf_absorbing else q_mvar


def implied_q_mvar(spec: FallbackSpec, *, last_command_mvar: float | None, p_mw: float, s_rating_mva: float,
                   v_pu: float) -> float:
    """The reactive power an inverter in its fallback settles to, clipped to ``sqrt(S^2 - P^2)``.

    hold: the last command (None or NaN = none received: 0); unity: 0; fixed_pf: from ``p_mw``;
    volt_var: the curve at ``v_pu``. This is what the dispatcher fixes for an unavailable plant.

    :raises ValueError: a non-finite ``p_mw``, ``s_rating_mva`` or (volt_var) ``v_pu``, or ``s_rating_mva <= 0``.
    """
    if not (math.isfinite(p_mw) and math.isfinite(s_rating_mva)) or s_rating_mva <= 0.0:
        raise ValueError(f"p_mw and s_rating_mva must be finite and S > 0, got p_mw={p_mw!r}, "
                         f"s_rating_mva={s_rating_mva!r}")
    if spec.mode == "hold":
        if last_command_mvar is None or not math.isfinite(last_command_mvar):
            q_mvar = 0.0
        else:
            q_mvar = last_command_mvar
    elif spec.mode == "unity":
        q_mvar = 0.0
    elif spec.mode == "fixed_pf":
        q_mvar = fixed_pf_q_mvar(spec, p_mw)
    else:
        q_mvar = volt_var_q_mvar(spec, v_pu, s_rating_mva)
    return clip_q_mvar(q_mvar, p_mw, s_rating_mva)


# ----- command acceptance ----------------------------------------------------------------------------------
NS_PER_S = 1_000_000_000

#: How far ahead of the receiver's clock an authentic command or setpoint without expiry (``valid_for_s`` 0)
#: may be issued, s. Sim time restarts at 0 in every run, so an issue time far ahead is a command of another
#: run (or of a sender whose clock ran away); accepted, it would also block every genuine command as "out of
#: order" until the receiver's clock caught up with it. 1 s is the default validity (4 dispatch periods of
#: 0.25 s) and far above the skew of the emulation's clocks (one /clock step, 5 ms, plus delivery).
FUTURE_TOLERANCE_S = 1.0


def future_tolerance_s(valid_for_s: float) -> float:
    """How far ahead of the receiver's clock a command valid for ``valid_for_s`` may be issued, s: its own
    validity (a skew beyond it would expire the same commands if the clocks were the other way round, and an
    accepted one can then hold back genuine commands no longer than the sender let it be in force), or
    :data:`FUTURE_TOLERANCE_S` for a command without expiry."""
    return valid_for_s if valid_for_s > 0.0 else FUTURE_TOLERANCE_S


def _timing_refusal(issue_time_ns: int, valid_for_s: float, now_s: float) -> str | None:
    """``expired`` or ``from the future`` (issued ahead of ``now_s`` by more than :func:`future_tolerance_s`),
    else None."""
    issue_s = issue_time_ns / NS_PER_S
    if valid_for_s > 0.0 and now_s > issue_s + valid_for_s:
        return f"expired: issued at {issue_s:.6g} s, valid for {valid_for_s:g} s, now {now_s:.6g} s"
    ahead_s = issue_s - now_s
    tolerance_s = future_tolerance_s(valid_for_s)
    if ahead_s > tolerance_s:
        return (f"from the future: issued {ahead_s:.6g} s after this device's time (issue_time {issue_s:.6g} s, "
                f"now {now_s:.6g} s, tolerance {tolerance_s:g} s): from another run or a clock gone wrong")
    return None


def _gate_refusal(verifier: Callable[[Any], "str | None"] | None, message: Any, last_key: tuple[int, int] | None,
                  now_s: float, *, last: str) -> str | None:
    """The checks a :class:`CommandGate` and a :class:`SetpointGate` share, in order: the ``verifier`` (an
    unauthentic message is refused before anything it claims is believed), :func:`_timing_refusal`, then the
    ordering: ``(issue_time, sequence)`` must be newer than ``last_key`` (the ``last`` one, named so in the
    reason)."""
    if verifier is not None:
        reason = verifier(message)
        if reason is not None:
            return f"authentication failed: {reason}"
    timing = _timing_refusal(int(message.issue_time_ns), message.valid_for_s, now_s)
    if timing is not None:
        return timing
    key = (int(message.issue_time_ns), int(message.sequence))
    if last_key is not None and key <= last_key:
        kind = "replay" if key == last_key else "out of order"
        return (f"{kind}: (issue_time {key[0] / NS_PER_S:.6g} s, sequence {key[1]}) is not newer than the "
                f"{last} (issue_time {last_key[0] / NS_PER_S:.6g} s, sequence {last_key[1]})")
    return None


@dataclass(frozen=True)
class Command:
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

    @property
    def issue_time_s(self) -> float:
        return self.issue_time_ns / NS_PER_S

    def expired(self, now_s: float) -> bool:
        """True when ``valid_for_s > 0`` and ``now_s`` is past ``issue_time + valid_for_s``."""
        return self.valid_for_s > 0.0 and now_s > self.issue_time_s + self.valid_for_s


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
    the newest and holding back every genuine one.
    """

    def __init__(self, bus: int, verifier: Verifier | None = None) -> None:
        self._bus = int(bus)
        self.verifier = verifier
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
        return _gate_refusal(self.verifier, command, self._last_key, now_s, last="last accepted")

    def offer(self, command: Command, now_s: float) -> str | None:
        """Accept ``command`` (remembering it as the newest) or return why it is refused."""
        reason = self.refusal(command, now_s)
        if reason is None:
            self._last_key = (int(command.issue_time_ns), int(command.sequence))
        return reason


@dataclass(frozen=True)
class Setpoint:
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

    @property
    def issue_time_s(self) -> float:
        return self.issue_time_ns / NS_PER_S

    def expired(self, now_s: float) -> bool:
        """True when ``valid_for_s > 0`` and ``now_s`` is past ``issue_time + valid_for_s``."""
        return self.valid_for_s > 0.0 and now_s > self.issue_time_s + self.valid_for_s


class SetpointGate:
    """Decides whether the substation regulator takes a voltage setpoint: the :class:`CommandGate` of setpoints.

    Accepted when ``v_pu`` is a positive number, ``valid_for_s`` is finite and >= 0, the ``verifier`` (if any:
    :meth:`pvq_nodes.core.auth.CommandVerifier.check_setpoint`) has no objection, it has neither expired nor
    come from the future at ``now_s`` (as for commands), and ``(issue_time, sequence)`` is greater than the
    setpoint in force's. Refusals are counted (:attr:`rejected`, :attr:`last_rejection`), so the feeder solver
    can publish them.
    """

    def __init__(self, verifier: Callable[[Setpoint], "str | None"] | None = None) -> None:
        self.verifier = verifier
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
        return _gate_refusal(self.verifier, setpoint, self._last_key, now_s, last="setpoint in force")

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


# ----- the reactive-power controller ------------------------------------------------------------------------
@dataclass(frozen=True)
class ControlDecision:
    """What the controller decided at one step.

    :ivar q_setpoint_mvar: the reactive power to hand the plant model (ramp-limited, within the capability).
    :ivar q_target_mvar: where the setpoint is heading (the command or the fallback's value, clipped).
    :ivar control_mode: a ``MODE_*`` value.
    :ivar link_state: a ``LINK_*`` value.
    :ivar command_age_s: sim time since the last accepted command's issue time (-1 = none accepted).
    """

    q_setpoint_mvar: float
    q_target_mvar: float
    control_mode: int
    link_state: int
    command_age_s: float


class ReactivePowerController:
    """An inverter's reactive-power supervisor: dispatched commands while they are fresh, else its fallback.

    * Commands go through a :class:`CommandGate` (:meth:`offer`); refusals are counted.
    * At each :meth:`step`: the last accepted command is *fresh* while its age (since ``issue_time``) is at
      most ``reversion_timeout_s`` and it has not expired; a fresh command is followed (``MODE_DISPATCHED``),
      a stale one hands over to the fallback (``FallbackSpec.mode``). Before any command the inverter runs
      its fallback if ``start_in_fallback``, else Q = 0 (``MODE_NO_COMMAND``).
    * Transitions are ramp-limited at ``s_rating_mva / ramp_time_s`` Mvar/s (``ramp_time_s`` 0 = a step):
      every change of mode, every move of a fallback target, and the approach to a command after a change
      of mode; once the setpoint has reached a dispatched command, later commands are followed as steps.
    * ``link_state``: LINK_LOST when the caller says the link is lost, else LINK_STALE when a command was
      accepted and is stale, else LINK_OK.
    * An accepted command beyond ``sqrt(S^2 - P^2)`` at the step where it takes effect counts as clipped.
    """

    def __init__(self, spec: FallbackSpec, bus: int, verifier: Verifier | None = None) -> None:
        self.spec = spec
        self.gate = CommandGate(bus, verifier)
        self._command: Command | None = None
        self._clip_pending = False
        self._q_setpoint_mvar = 0.0
        self._mode: int | None = None
        self._tracking = False          # DISPATCHED and caught up with the command: no ramp
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.commands_clipped = 0
        self.last_rejection = ""

    @property
    def command(self) -> Command | None:
        """The last accepted command (None before the first)."""
        return self._command

    def offer(self, command: Command, now_s: float) -> str | None:
        """Offer a received command; returns None when accepted, else the refusal reason (also counted)."""
        reason = self.gate.offer(command, now_s)
        if reason is None:
            self._command = command
            self._clip_pending = True
            self.commands_accepted += 1
        else:
            self.commands_rejected += 1
            self.last_rejection = reason
        return reason

    def command_fresh(self, now_s: float) -> bool:
        """True when a command was accepted and is neither older than the reversion timeout nor expired."""
        command = self._command
        if command is None:
            return False
        return now_s - command.issue_time_s <= self.spec.reversion_timeout_s and not command.expired(now_s)

    def step(self, now_s: float, dt_s: float, p_mw: float, s_rating_mva: float, v_pcc_pu: float,
             link_lost: bool) -> ControlDecision:
        """Decide the Q setpoint for the next ``dt_s`` of sim time.

        :param p_mw: the plant's present real power (for the capability and ``fixed_pf``).
        :param v_pcc_pu: the PCC voltage (for ``volt_var``).
        :param link_lost: the command link is lost (writer not alive, or deadline missed).
        :raises ValueError: non-finite inputs, ``dt_s < 0`` or ``s_rating_mva <= 0``.
        """
        for name, value in (("now_s", now_s), ("dt_s", dt_s), ("p_mw", p_mw), ("s_rating_mva", s_rating_mva),
                            ("v_pcc_pu", v_pcc_pu)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if dt_s < 0.0 or s_rating_mva <= 0.0:
            raise ValueError(f"dt_s must be >= 0 and s_rating_mva > 0, got dt_s={dt_s!r}, "
                             f"s_rating_mva={s_rating_mva!r}")
        command = self._command
        q_max = q_capability_mvar(p_mw, s_rating_mva)
        if command is not None and self._clip_pending:
            self._clip_pending = False
            if abs(command.q_mvar) > q_max:
                self.commands_clipped += 1

        fresh = self.command_fresh(now_s)
        if fresh:
            mode = MODE_DISPATCHED
            target = clip_q_mvar(command.q_mvar, p_mw, s_rating_mva)
        elif command is not None or self.spec.start_in_fallback:
            mode = FALLBACK_CONTROL_MODES[self.spec.mode]
            target = implied_q_mvar(self.spec, last_command_mvar=None if command is None else command.q_mvar,
                                    p_mw=p_mw, s_rating_mva=s_rating_mva, v_pu=v_pcc_pu)
        else:
            mode = MODE_NO_COMMAND
            target = 0.0

        if mode != self._mode:
            self._tracking = False
            self._mode = mode
        if self._tracking or self.spec.ramp_time_s == 0.0:
            setpoint = target
        else:
            max_step = s_rating_mva / self.spec.ramp_time_s * dt_s
            gap = target - self._q_setpoint_mvar
            if abs(gap) <= max_step:
                setpoint = target
                self._tracking = mode == MODE_DISPATCHED
            else:
                setpoint = self._q_setpoint_mvar + math.copysign(max_step, gap)
        setpoint = min(max(setpoint, -q_max), q_max)
        self._q_setpoint_mvar = setpoint

        if link_lost:
            link_state = LINK_LOST
        elif command is not None and not fresh:
            link_state = LINK_STALE
        else:
            link_state = LINK_OK
        age_s = -1.0 if command is None else max(now_s - command.issue_time_s, 0.0)
        return ControlDecision(q_setpoint_mvar=setpoint, q_target_mvar=target, control_mode=mode,
                               link_state=link_state, command_age_s=age_s)
