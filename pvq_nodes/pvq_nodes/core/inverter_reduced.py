"""Reduced PV plant: first-order P and Q responses within the detailed model's limits, for large runs.

:class:`ReducedPlant` is one plant in plain floats, :class:`ReducedPlantBank` steps many at once over numpy
arrays (same equations). Stepped exactly, so any ``dt_s`` is stable; with the default parameters both models
agree in steady state. Generator convention at the PCC. Equations: docs/models.md. Imports no ROS code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pvq_nodes.core.inverter_model import DetailedPlantParams
from pvq_nodes.core.plant import (MAX_DT_S, MAX_V_PCC_PU, MIN_V_PCC_PU, PlantInputError, PlantOutput,
                                  PlantParameterError, check_params, check_step_inputs, power_limit_mva)
from pvq_nodes.core.pv_array import (MAX_CELL_TEMPERATURE_C, MAX_IRRADIANCE_W_M2, MIN_CELL_TEMPERATURE_C,
                                     PvArray, thesis_array)

_DETAILED_DEFAULTS = DetailedPlantParams()


@dataclass(frozen=True)
class ReducedPlantParams:
    """Parameters of the reduced model; the defaults match :class:`DetailedPlantParams`' defaults."""

    s_rating_mva: float = _DETAILED_DEFAULTS.s_rating_mva
    i_max_pu: float = _DETAILED_DEFAULTS.i_max_pu
    p_time_constant_s: float = 0.05          # MPPT + DC-voltage loop, about the detailed model's
    q_time_constant_s: float = _DETAILED_DEFAULTS.current_loop_tau_s
    r_loss_pu: float = _DETAILED_DEFAULTS.series_loss_resistance_pu

    _NON_NEGATIVE = ("r_loss_pu",)

    def __post_init__(self) -> None:
        check_params(self)
        if self.i_max_pu < 1.0:
            raise PlantParameterError(f"i_max_pu={self.i_max_pu!r} must be >= 1 (the rating must be reachable)")


def _no_loss(p_w: float, q_var: float, v_pcc_pu: float) -> float:
    """A plant given its AC output has no further losses to subtract."""
    return 0.0


class ReducedPlant:
    """One reduced plant (same interface as :class:`~pvq_nodes.core.inverter_model.DetailedPlant`).

    :param params: model parameters (defaults: the thesis plant).
    :param array: the PV array (default :func:`~pvq_nodes.core.pv_array.thesis_array`).
    :param ac_only: no array at all (``array`` is then None): every :meth:`step` gives ``p_available_mw``, and
        building the plant needs neither pvlib nor the array's MPP table (a second per plant).
    """

    def __init__(self, params: ReducedPlantParams | None = None, array: PvArray | None = None, *,
                 ac_only: bool = False) -> None:
        self.params = params if params is not None else ReducedPlantParams()
        if ac_only and array is not None:
            raise PlantParameterError("ac_only: a plant without an array model takes no array")
        self.array = None if ac_only else array if array is not None else thesis_array()
        self._table = None if self.array is None else self.array.mpp_table()
        self._s_base_w = self.params.s_rating_mva * 1e6
        self._p_w = 0.0
        self._q_var = 0.0
        self._initialized = False
        self._time_s = 0.0

    @property
    def s_rating_mva(self) -> float:
        return self.params.s_rating_mva

    @property
    def time_s(self) -> float:
        return self._time_s

    def _loss_w(self, p_w: float, q_var: float, v_pcc_pu: float) -> float:
        return self.params.r_loss_pu * (p_w * p_w + q_var * q_var) / (self._s_base_w * v_pcc_pu * v_pcc_pu)

    def step(self, dt_s: float, *, irradiance_w_m2: float, temperature_c: float, v_pcc_pu: float,
             q_cmd_mvar: float, p_available_mw: float | None = None) -> PlantOutput:
        """Advance by ``dt_s`` with inputs held (equations in docs/models.md).

        With ``p_available_mw`` (a measured AC output, e.g. a SimBench profile) the array is not used: the plant
        delivers that real power at the PCC, within its limits, and ``irradiance_w_m2``/``temperature_c`` are
        ignored (``v_dc_v`` is NaN).

        :raises PlantInputError: an input out of range.
        """
        prm = self.params
        if p_available_mw is None:
            if self._table is None:
                raise PlantInputError("this plant has no array model (ac_only): give p_available_mw")
            check_step_inputs(dt_s, irradiance_w_m2, temperature_c, v_pcc_pu, q_cmd_mvar)
            p_mpp, v_mpp = self._table.point(irradiance_w_m2, temperature_c)
            loss = self._loss_w
        else:
            check_step_inputs(dt_s, 0.0, 25.0, v_pcc_pu, q_cmd_mvar)
            if not (math.isfinite(p_available_mw) and p_available_mw >= 0.0):
                raise PlantInputError(f"p_available_mw={p_available_mw!r} must be a finite number >= 0")
            p_mpp, v_mpp = p_available_mw * 1e6, math.nan
            loss = _no_loss
        s_lim = power_limit_mva(prm.s_rating_mva, prm.i_max_pu, v_pcc_pu) * 1e6
        q_cmd = q_cmd_mvar * 1e6
        p, q = self._p_w, self._q_var
        if not self._initialized:           # steady state for the first inputs
            p, q = p_mpp, 0.0
            for _ in range(20):
                p = min(p_mpp - loss(p, q, v_pcc_pu), s_lim)
                q_av = math.sqrt(max(s_lim * s_lim - p * p, 0.0))
                q = min(max(q_cmd, -q_av), q_av)
            self._initialized = True
        p_target = min(p_mpp - loss(p, q, v_pcc_pu), s_lim)
        p += (p_target - p) * -math.expm1(-dt_s / prm.p_time_constant_s)
        p = min(p, s_lim)                   # the limit acts at once (a PCC voltage dip)
        q_av = math.sqrt(max(s_lim * s_lim - p * p, 0.0))
        q_target = min(max(q_cmd, -q_av), q_av)
        q += (q_target - q) * -math.expm1(-dt_s / prm.q_time_constant_s)
        q = min(max(q, -q_av), q_av)
        self._p_w, self._q_var = p, q
        self._time_s += dt_s
        return PlantOutput(
            time_s=self._time_s, p_mw=p * 1e-6, q_mvar=q * 1e-6, s_mva=math.hypot(p, q) * 1e-6,
            s_rating_mva=prm.s_rating_mva, q_available_mvar=q_av * 1e-6, q_cmd_limited_mvar=q_target * 1e-6,
            v_dc_v=v_mpp, p_dc_mw=p_mpp * 1e-6,
            p_mpp_mw=p_mpp * 1e-6, v_pcc_pu=v_pcc_pu,
            limited=(q_target != q_cmd) or (p_target >= s_lim))


@dataclass(frozen=True)
class PlantBankOutput:
    """:class:`~pvq_nodes.core.plant.PlantOutput` for a bank: one numpy array per field."""

    time_s: float
    p_mw: np.ndarray
    q_mvar: np.ndarray
    s_mva: np.ndarray
    s_rating_mva: np.ndarray
    q_available_mvar: np.ndarray
    q_cmd_limited_mvar: np.ndarray
    v_dc_v: np.ndarray
    p_dc_mw: np.ndarray
    p_mpp_mw: np.ndarray
    v_pcc_pu: np.ndarray
    limited: np.ndarray


class ReducedPlantBank:
    """``n`` reduced plants with the same array and parameters, stepped together over numpy arrays.

    Inputs of :meth:`step` are scalars (shared by all plants) or arrays of length ``n``.
    """

    def __init__(self, n: int, params: ReducedPlantParams | None = None, array: PvArray | None = None) -> None:
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise PlantParameterError(f"n={n!r} must be an integer >= 1")
        self.n = n
        self.params = params if params is not None else ReducedPlantParams()
        self.array = array if array is not None else thesis_array()
        self._table = self.array.mpp_table()
        self._s_base_w = self.params.s_rating_mva * 1e6
        self._p_w = np.zeros(n)
        self._q_var = np.zeros(n)
        self._initialized = False
        self._time_s = 0.0

    @property
    def time_s(self) -> float:
        return self._time_s

    def _vector(self, name: str, value: float | np.ndarray, low: float, high: float) -> np.ndarray:
        x = np.broadcast_to(np.asarray(value, dtype=float), (self.n,)) if np.ndim(value) == 0 else \
            np.asarray(value, dtype=float)
        if x.shape != (self.n,):
            raise PlantInputError(f"{name} has shape {x.shape}; expected a scalar or ({self.n},)")
        bad = ~((x >= low) & (x <= high))              # also catches NaN
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise PlantInputError(f"{name}[{k}]={float(x[k])!r} is outside [{low:g}, {high:g}]")
        return x

    def _loss_w(self, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.params.r_loss_pu * (p * p + q * q) / (self._s_base_w * v * v)

    def step(self, dt_s: float, *, irradiance_w_m2: float | np.ndarray, temperature_c: float | np.ndarray,
             v_pcc_pu: float | np.ndarray, q_cmd_mvar: float | np.ndarray) -> PlantBankOutput:
        """Advance all plants by ``dt_s``.

        :raises PlantInputError: an input out of range or of the wrong shape (the message names the index).
        """
        if not (0.0 < dt_s <= MAX_DT_S):
            raise PlantInputError(f"dt_s={dt_s!r} must be in (0, {MAX_DT_S:g}]")
        g = self._vector("irradiance_w_m2", irradiance_w_m2, 0.0, MAX_IRRADIANCE_W_M2)
        t = self._vector("temperature_c", temperature_c, MIN_CELL_TEMPERATURE_C, MAX_CELL_TEMPERATURE_C)
        v = self._vector("v_pcc_pu", v_pcc_pu, MIN_V_PCC_PU, MAX_V_PCC_PU)
        q_cmd = self._vector("q_cmd_mvar", q_cmd_mvar, -math.inf, math.inf) * 1e6
        prm = self.params
        p_mpp, v_mp = self._table.evaluate(g, t)
        s_lim = prm.s_rating_mva * np.minimum(1.0, v * prm.i_max_pu) * 1e6
        p, q = self._p_w, self._q_var
        if not self._initialized:
            p, q = p_mpp.copy(), np.zeros(self.n)
            for _ in range(20):
                p = np.minimum(p_mpp - self._loss_w(p, q, v), s_lim)
                q_av = np.sqrt(np.maximum(s_lim * s_lim - p * p, 0.0))
                q = np.clip(q_cmd, -q_av, q_av)
            self._initialized = True
        p_target = np.minimum(p_mpp - self._loss_w(p, q, v), s_lim)
        p = np.minimum(p + (p_target - p) * -math.expm1(-dt_s / prm.p_time_constant_s), s_lim)
        q_av = np.sqrt(np.maximum(s_lim * s_lim - p * p, 0.0))
        q_target = np.clip(q_cmd, -q_av, q_av)
        q = q + (q_target - q) * -math.expm1(-dt_s / prm.q_time_constant_s)
        q = np.clip(q, -q_av, q_av)
        self._p_w, self._q_var = p, q
        self._time_s += dt_s
        return PlantBankOutput(
            time_s=self._time_s, p_mw=p * 1e-6, q_mvar=q * 1e-6, s_mva=np.hypot(p, q) * 1e-6,
            s_rating_mva=np.full(self.n, prm.s_rating_mva), q_available_mvar=q_av * 1e-6,
            q_cmd_limited_mvar=q_target * 1e-6, v_dc_v=v_mp, p_dc_mw=p_mpp * 1e-6, p_mpp_mw=p_mpp * 1e-6,
            v_pcc_pu=v, limited=(q_target != q_cmd) | (p_target >= s_lim))
