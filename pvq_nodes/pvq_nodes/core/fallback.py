"""What an inverter does with its reactive power when the dispatcher's commands stop coming, without ROS.

INTERFACE (fixed by the lead; see docs/architecture.md "Fallbacks"): :class:`FallbackSpec` is the contract
between the scenario loader, the inverter node and the dispatcher (which needs to know what Q an unavailable
inverter holds). The behaviour is implemented by the inverter-side work in this module.

This module imports no ROS code; time is always an argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

__all__ = [
    "FALLBACK_MODES",
    "FallbackSpec",
    "VOLT_VAR_CATEGORY_B_Q_PCT",
    "VOLT_VAR_CATEGORY_B_V_PU",
]

#: ``hold`` the last command clipped to the present capability; ``unity`` power factor (Q = 0);
#: ``volt_var`` IEEE 1547-2018 Volt-VAR on the PCC voltage; ``fixed_pf`` a fixed power factor.
FALLBACK_MODES = ("hold", "unity", "volt_var", "fixed_pf")

#: IEEE 1547-2018 table 8, Category B default Volt-VAR curve (V_ref = 1.0 pu): voltages V1..V4 in pu and
#: reactive power Q1..Q4 in percent of the nameplate apparent power, positive = injection (capacitive).
VOLT_VAR_CATEGORY_B_V_PU = (0.92, 0.98, 1.02, 1.08)
VOLT_VAR_CATEGORY_B_Q_PCT = (44.0, 0.0, 0.0, -44.0)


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
    """

    mode: str = "hold"
    reversion_timeout_s: float = 0.75
    ramp_time_s: float = 0.1
    power_factor: float = 0.95
    pf_absorbing: bool = False
    volt_var_v_pu: tuple[float, ...] = VOLT_VAR_CATEGORY_B_V_PU
    volt_var_q_pct: tuple[float, ...] = VOLT_VAR_CATEGORY_B_Q_PCT
    start_in_fallback: bool = False

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError  # implemented by the inverter-side work

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "FallbackSpec":
        raise NotImplementedError  # implemented by the inverter-side work
