"""What every PV plant model shares: the Plant interface, its output, its errors and its input limits.

A plant is one PV array + inverter + transformer behind a PCC, stepped with time passed in; ``p_mw`` and
``q_mvar`` are in generator convention at the PCC (positive ``q_mvar`` supplies vars), as in
:mod:`pvq_nodes.core.network`. The models are :mod:`~pvq_nodes.core.inverter_model` (detailed) and
:mod:`~pvq_nodes.core.inverter_reduced`; :mod:`~pvq_nodes.core.plant_factory` makes one by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Protocol

from pvq_nodes.core.pv_array import PvArrayError, check_irradiance_temperature

MIN_V_PCC_PU = 0.1
MAX_V_PCC_PU = 1.5
MAX_DT_S = 3600.0


class PlantParameterError(ValueError):
    """A plant parameter that is unknown, out of range or inconsistent with the others."""


class PlantInputError(ValueError):
    """A bad input to ``step``: dt, irradiance, temperature, PCC voltage or Q command out of range."""


class PlantInitializationError(RuntimeError):
    """The steady-state operating point used to start the detailed model could not be found."""


@dataclass(frozen=True, slots=True)
class PlantOutput:
    """Plant state after a step, at the PCC (12.47 kV side) in generator convention.

    ``q_available_mvar`` is the reactive power the limits allow at the present real power,
    ``sqrt(S_lim^2 - p^2)``; ``q_cmd_limited_mvar`` the command after the real-power-first limiter;
    ``p_mpp_mw`` the array's maximum power at the present irradiance and temperature.
    """

    time_s: float
    p_mw: float
    q_mvar: float
    s_mva: float
    s_rating_mva: float
    q_available_mvar: float
    q_cmd_limited_mvar: float
    v_dc_v: float
    p_dc_mw: float
    p_mpp_mw: float
    v_pcc_pu: float
    limited: bool                 # the power limiter clipped P or Q during the step


class Plant(Protocol):
    """What both plant models offer: one PV array + inverter + transformer behind a PCC."""

    @property
    def s_rating_mva(self) -> float: ...

    @property
    def time_s(self) -> float: ...

    def step(self, dt_s: float, *, irradiance_w_m2: float, temperature_c: float, v_pcc_pu: float,
             q_cmd_mvar: float) -> PlantOutput: ...


def check_step_inputs(dt_s: float, irradiance_w_m2: float, temperature_c: float, v_pcc_pu: float,
                      q_cmd_mvar: float) -> None:
    """Raise :class:`PlantInputError` naming the first input out of range."""
    if not (0.0 < dt_s <= MAX_DT_S):
        raise PlantInputError(f"dt_s={dt_s!r} must be in (0, {MAX_DT_S:g}]")
    try:
        check_irradiance_temperature(irradiance_w_m2, temperature_c)
    except PvArrayError as exc:
        raise PlantInputError(str(exc)) from None
    if not (MIN_V_PCC_PU <= v_pcc_pu <= MAX_V_PCC_PU):
        raise PlantInputError(f"v_pcc_pu={v_pcc_pu!r} is outside [{MIN_V_PCC_PU:g}, {MAX_V_PCC_PU:g}]")
    if not math.isfinite(q_cmd_mvar):
        raise PlantInputError(f"q_cmd_mvar={q_cmd_mvar!r} is not finite")


def power_limit_mva(s_rating_mva: float, i_max_pu: float, v_pcc_pu: float) -> float:
    """Apparent-power limit: the rating, or less when the current limit binds at low voltage."""
    return s_rating_mva * min(1.0, v_pcc_pu * i_max_pu)


def check_params(params: Any) -> None:
    """Every numeric field finite and > 0 (>= 0 if named in ``_NON_NEGATIVE``; None allowed if in ``_OPTIONAL``)."""
    for f in fields(params):
        value = getattr(params, f.name)
        if f.name in getattr(params, "_OPTIONAL", ()) and value is None:
            continue
        if isinstance(value, bool):
            continue
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise PlantParameterError(f"{type(params).__name__}.{f.name}={value!r} must be a finite number")
        if value <= 0.0 and f.name not in getattr(params, "_NON_NEGATIVE", ()):
            raise PlantParameterError(f"{type(params).__name__}.{f.name}={value!r} must be > 0")
        if value < 0.0:
            raise PlantParameterError(f"{type(params).__name__}.{f.name}={value!r} must be >= 0")
