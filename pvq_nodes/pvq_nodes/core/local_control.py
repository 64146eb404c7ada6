"""Local reactive-power control of an inverter: the fallback modes, Volt-VAR and fixed power factor.

:class:`FallbackSpec` is the contract between the scenario loader, the inverter node and the dispatcher
(which needs the Q an unavailable inverter holds, :func:`implied_q_mvar`). The control modes and link states
are the values of ``pvq_msgs/InverterTelemetry``'s ``MODE_*`` and ``LINK_*``. Pure functions; no ROS.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

__all__ = [
    "FALLBACK_CONTROL_MODES",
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
    "FallbackSpec",
    "FallbackSpecError",
    "VOLT_VAR_CATEGORY_B_Q_PCT",
    "VOLT_VAR_CATEGORY_B_V_PU",
    "VOLT_VAR_POINTS",
    "VOLT_VAR_Q_MAX_PCT",
    "VOLT_VAR_V_MAX_PU",
    "VOLT_VAR_V_MIN_PU",
    "clip_q_mvar",
    "fixed_pf_q_mvar",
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
