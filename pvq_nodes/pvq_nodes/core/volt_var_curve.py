"""Volt-VAR curves set centrally and applied locally: the curve a dispatcher sends an inverter, and its gate.

:func:`curve_through` builds the curve of an operating point the OPF chose: Q falls with the PCC voltage at a
droop slope and passes exactly through ``(v*, q*)``, so that an inverter on it gives the OPF's Q at the OPF's
voltage and moves towards more support as the voltage sags. :class:`CurveUpdate` is one curve as plain values
(what is signed and sent, ``pvq_msgs/VoltVarCurve``); :class:`CurveGate` accepts one when it is authentic, for
this inverter, a valid curve (:class:`~pvq_nodes.core.local_control.FallbackSpec`'s rules), not from the future
and newer by ``(issue_time, sequence)`` than the last. No ROS; time is an argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

from .command_gate import NS_PER_S, _gate_refusal
from .local_control import VOLT_VAR_Q_MAX_PCT, FallbackSpec, FallbackSpecError

__all__ = ["DEFAULT_SLOPE_PCT_PER_PU", "MIN_SPAN_PU", "SPAN_PU", "CurveGate", "CurveUpdate", "curve_receivers",
           "curve_through"]

#: the droop of IEEE 1547-2018 category B's default curve: 44 % of S over 0.06 pu (V1 0.92 -> V2 0.98)
DEFAULT_SLOPE_PCT_PER_PU = 44.0 / 0.06
#: how far the curve's end points sit from the operating voltage at most (pu), and at least (a Q at its limit)
SPAN_PU = 0.06
MIN_SPAN_PU = 0.001


def curve_receivers(fallbacks: Iterable[tuple[int, FallbackSpec]]) -> list[int]:
    """The plants a plug-in controller may send curves to: those whose fallback is ``volt_var`` (``(bus, spec)``
    pairs in, buses out, in order). Their curve writers exist from the start, so a recorder has them from t = 0."""
    return [int(bus) for bus, spec in fallbacks if spec.mode == "volt_var"]


def curve_through(v_pu: float, q_pct: float, slope_pct_per_pu: float = DEFAULT_SLOPE_PCT_PER_PU
                  ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(V1..V4, Q1..Q4)`` of the droop curve through ``(v_pu, q_pct)`` (Q in percent of S, positive =
    injection): ``Q(V) = q - slope (V - v)`` between V1 and V4, flat beyond (the curve's ends). V2 is ``v_pu``
    itself; V1 and V4 sit :data:`SPAN_PU` away or where the line reaches +-100 %, whichever is nearer (at least
    :data:`MIN_SPAN_PU`), so the curve is the droop line itself wherever it is not at a limit.

    :raises FallbackSpecError: an operating point the curve cannot be built around (``v_pu`` too close to the
        range Volt-VAR curves may span, ``q_pct`` beyond +-100, a negative slope).
    """
    if not slope_pct_per_pu >= 0.0:
        raise FallbackSpecError(f"slope must be >= 0 %/pu, got {slope_pct_per_pu!r}")
    if not abs(q_pct) <= VOLT_VAR_Q_MAX_PCT:
        raise FallbackSpecError(f"q_pct must be within +-{VOLT_VAR_Q_MAX_PCT:g}, got {q_pct!r}")
    q, k = float(q_pct), float(slope_pct_per_pu)

    def span(room_pct: float) -> float:
        return SPAN_PU if k == 0.0 else max(MIN_SPAN_PU, min(SPAN_PU, room_pct / k))

    below, above = span(VOLT_VAR_Q_MAX_PCT - q), span(VOLT_VAR_Q_MAX_PCT + q)
    offsets = (-below, 0.0, above / 2.0, above)
    volts = tuple(float(v_pu) + d for d in offsets)
    vars_ = tuple(max(-VOLT_VAR_Q_MAX_PCT, min(VOLT_VAR_Q_MAX_PCT, q - k * d)) for d in offsets)
    spec = FallbackSpec(mode="volt_var", volt_var_v_pu=volts, volt_var_q_pct=vars_)   # checks the ranges
    return spec.volt_var_v_pu, spec.volt_var_q_pct


@dataclass(frozen=True)
class CurveUpdate:
    """One ``VoltVarCurve`` as plain values.

    :ivar target_bus: the inverter's bus. :ivar sequence: the sender's counter. :ivar issue_time_ns: ROS time
    of issue. :ivar dispatch_id: the dispatch that produced it. :ivar v_pu: / :ivar q_pct: the curve (V1..V4,
    Q1..Q4 in percent of S). :ivar auth_tag: the tag (empty = unauthenticated).
    """

    target_bus: int
    sequence: int
    issue_time_ns: int
    dispatch_id: int
    v_pu: tuple[float, ...]
    q_pct: tuple[float, ...]
    auth_tag: bytes = b""
    valid_for_s: float = 0.0        # a curve does not expire: it is what the inverter falls back to

    @property
    def issue_time_s(self) -> float:
        return self.issue_time_ns / NS_PER_S

    def with_auth_tag(self, auth_tag: bytes) -> "CurveUpdate":
        return CurveUpdate(self.target_bus, self.sequence, self.issue_time_ns, self.dispatch_id, self.v_pu,
                           self.q_pct, auth_tag)


class CurveGate:
    """Decides whether an inverter takes a curve; remembers the newest accepted one's key.

    A curve is accepted when it is for ``bus``, a valid Volt-VAR curve, the ``verifier`` has no objection, it
    is not issued further ahead of ``now_s`` than the fixed tolerance plus ``skew_s``, and ``(issue_time,
    sequence)`` is above the last accepted curve's.
    """

    def __init__(self, bus: int, verifier: Callable[[CurveUpdate], "str | None"] | None = None,
                 skew_s: float = 0.0) -> None:
        self._bus = int(bus)
        self.verifier = verifier
        self.skew_s = float(skew_s)
        self._last_key: tuple[int, int] | None = None

    def offer(self, curve: CurveUpdate, now_s: float) -> str | None:
        """Accept ``curve`` or return why it is refused."""
        if int(curve.target_bus) != self._bus:
            return f"target_bus {curve.target_bus} is not this inverter's bus {self._bus}"
        try:
            FallbackSpec(mode="volt_var", volt_var_v_pu=tuple(curve.v_pu), volt_var_q_pct=tuple(curve.q_pct))
        except FallbackSpecError as exc:
            return f"invalid: {exc}"
        reason = _gate_refusal(self.verifier, curve, self._last_key, now_s, last="curve in force",
                               skew_s=self.skew_s)
        if reason is None:
            self._last_key = (int(curve.issue_time_ns), int(curve.sequence))
        return reason
