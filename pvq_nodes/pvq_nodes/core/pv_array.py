"""PV array: the single-diode cell of thesis eqs. (2.1)-(2.2) generalised to an array (figure 2.1b), via pvlib.

Module parameters come from pvlib's CEC database; :func:`thesis_array` is the thesis' 450 kW, 700 V array.
:class:`IvLookup` tabulates one I-V curve for the detailed inverter model's inner loop, :class:`MppTable` the
maximum power point for the reduced model, :class:`PerturbObserveMppt` is the MPPT. Equations and the choice
of module: docs/models.md. Imports no ROS code.
"""

from __future__ import annotations

import difflib
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# Below this irradiance pvlib's De Soto scaling divides by (almost) zero; inputs are raised to it before any
# pvlib call. At this level one array delivers well under a watt, which the models treat as darkness.
MIN_PVLIB_IRRADIANCE_W_M2 = 1e-3
# Ranges accepted as inputs.
MAX_IRRADIANCE_W_M2 = 2000.0
MIN_CELL_TEMPERATURE_C = -50.0
MAX_CELL_TEMPERATURE_C = 100.0

STC_IRRADIANCE_W_M2 = 1000.0
STC_TEMPERATURE_C = 25.0

THESIS_MODULE_NAME = "LG_Electronics_Inc__LG290N1C_G3"
THESIS_MODULES_IN_SERIES = 22
THESIS_STRINGS_IN_PARALLEL = 70


class PvArrayError(ValueError):
    """Bad PV module or array definition, or an irradiance / temperature / voltage outside its range."""


def check_irradiance_temperature(irradiance_w_m2: float, temperature_c: float) -> None:
    """Raise :class:`PvArrayError` unless ``0 <= irradiance_w_m2 <= 2000`` and ``-50 <= temperature_c <= 100``."""
    if not (0.0 <= irradiance_w_m2 <= MAX_IRRADIANCE_W_M2):  # also rejects NaN
        raise PvArrayError(f"irradiance_w_m2={irradiance_w_m2!r} is outside [0, {MAX_IRRADIANCE_W_M2:g}]")
    if not (MIN_CELL_TEMPERATURE_C <= temperature_c <= MAX_CELL_TEMPERATURE_C):
        raise PvArrayError(f"temperature_c={temperature_c!r} is outside "
                           f"[{MIN_CELL_TEMPERATURE_C:g}, {MAX_CELL_TEMPERATURE_C:g}]")


# ----- the module ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CecModule:
    """One module of the CEC database: datasheet values at STC and the fitted single-diode parameters.

    STC = 1000 W/m2, 25 degC cell temperature, AM1.5 spectrum. ``*_ref`` values are the datasheet's (the CEC
    list records them as submitted by the manufacturer); ``a_ref_v``, ``i_l_ref_a``, ``i_o_ref_a``, ``r_s_ohm``,
    ``r_sh_ref_ohm`` and ``adjust_pct`` are the fitted De Soto / CEC parameters of eq. (2.2) for the module.
    """

    name: str
    technology: str
    cells_in_series: int
    p_mp_ref_w: float
    v_mp_ref_v: float
    i_mp_ref_a: float
    v_oc_ref_v: float
    i_sc_ref_a: float
    alpha_sc_a_per_c: float          # temperature coefficient of I_sc
    beta_oc_v_per_c: float           # temperature coefficient of V_oc
    gamma_pmp_pct_per_c: float       # temperature coefficient of P_mp
    a_ref_v: float                   # n N_cells k T_ref / q
    i_l_ref_a: float                 # photocurrent I_irr at STC
    i_o_ref_a: float                 # diode saturation current I_0 at STC
    r_s_ohm: float                   # series resistance R_S
    r_sh_ref_ohm: float              # shunt resistance R_P at STC
    adjust_pct: float                # CEC adjustment of the temperature coefficient of I_sc


@functools.lru_cache(maxsize=1)
def _cec_database() -> Any:
    import pvlib  # imported here: loading pvlib (and pandas) takes about a second
    return pvlib.pvsystem.retrieve_sam("CECMod")


def load_cec_module(name: str) -> CecModule:
    """The module called ``name`` in pvlib's CEC module database.

    :raises PvArrayError: no such module (the message lists the closest names).
    """
    database = _cec_database()
    if name not in database.columns:
        close = difflib.get_close_matches(name, list(database.columns), n=3, cutoff=0.6)
        hint = f"; closest: {', '.join(close)}" if close else ""
        raise PvArrayError(f"module {name!r} is not in pvlib's CEC module database{hint}")
    row = database[name]
    return CecModule(
        name=name, technology=str(row["Technology"]), cells_in_series=int(row["N_s"]),
        p_mp_ref_w=float(row["STC"]), v_mp_ref_v=float(row["V_mp_ref"]), i_mp_ref_a=float(row["I_mp_ref"]),
        v_oc_ref_v=float(row["V_oc_ref"]), i_sc_ref_a=float(row["I_sc_ref"]),
        alpha_sc_a_per_c=float(row["alpha_sc"]), beta_oc_v_per_c=float(row["beta_oc"]),
        gamma_pmp_pct_per_c=float(row["gamma_r"]), a_ref_v=float(row["a_ref"]),
        i_l_ref_a=float(row["I_L_ref"]), i_o_ref_a=float(row["I_o_ref"]), r_s_ohm=float(row["R_s"]),
        r_sh_ref_ohm=float(row["R_sh_ref"]), adjust_pct=float(row["Adjust"]))


# ----- results ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DiodeParameters:
    """The five parameters of eq. (2.2) for the whole array (primed quantities of figure 2.1b)."""

    photocurrent_a: float            # I'_irr
    saturation_current_a: float      # I'_0
    series_resistance_ohm: float     # R'_S
    shunt_resistance_ohm: float      # R'_P
    n_ns_vth_v: float                # a' = n N_S N_cells k T / q

    def as_pvlib_args(self) -> tuple[float, float, float, float, float]:
        """The positional arguments of pvlib's ``singlediode`` / ``i_from_v`` (after ``voltage``)."""
        return (self.photocurrent_a, self.saturation_current_a, self.series_resistance_ohm,
                self.shunt_resistance_ohm, self.n_ns_vth_v)


@dataclass(frozen=True)
class MaxPowerPoint:
    """Key points of an I-V curve: maximum power point, open-circuit voltage, short-circuit current."""

    p_mp_w: float
    v_mp_v: float
    i_mp_a: float
    v_oc_v: float
    i_sc_a: float

    @property
    def p_mp_kw(self) -> float:
        return self.p_mp_w / 1e3


@dataclass(frozen=True)
class IvCurve:
    """Sampled I-V curve; ``power_w`` is the P-V curve on the same voltages."""

    voltage_v: np.ndarray
    current_a: np.ndarray

    @property
    def power_w(self) -> np.ndarray:
        return self.voltage_v * self.current_a


# ----- the array -------------------------------------------------------------------------------------------
class PvArray:
    """``modules_in_series`` x ``strings_in_parallel`` identical modules (figure 2.1b).

    :param module: the module, e.g. ``load_cec_module(THESIS_MODULE_NAME)``.
    :param modules_in_series: modules per string, N_S >= 1.
    :param strings_in_parallel: strings, N_P >= 1.
    :raises PvArrayError: a count below 1.
    """

    def __init__(self, module: CecModule, modules_in_series: int, strings_in_parallel: int) -> None:
        for field_name, value in (("modules_in_series", modules_in_series),
                                  ("strings_in_parallel", strings_in_parallel)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise PvArrayError(f"{field_name}={value!r} must be an integer >= 1")
        self.module = module
        self.modules_in_series = modules_in_series
        self.strings_in_parallel = strings_in_parallel

    def __repr__(self) -> str:
        return (f"PvArray({self.module.name}, {self.modules_in_series} in series x "
                f"{self.strings_in_parallel} strings)")

    # datasheet values scaled to the array
    @property
    def module_count(self) -> int:
        return self.modules_in_series * self.strings_in_parallel

    @property
    def nameplate(self) -> MaxPowerPoint:
        """The datasheet STC values of the module scaled to the array (V x N_S, I x N_P)."""
        m, ns, npar = self.module, self.modules_in_series, self.strings_in_parallel
        return MaxPowerPoint(p_mp_w=m.p_mp_ref_w * ns * npar, v_mp_v=m.v_mp_ref_v * ns,
                             i_mp_a=m.i_mp_ref_a * npar, v_oc_v=m.v_oc_ref_v * ns, i_sc_a=m.i_sc_ref_a * npar)

    # single-diode model
    def diode_parameters(self, irradiance_w_m2: float, temperature_c: float) -> DiodeParameters:
        """Array parameters of eq. (2.2) at an irradiance and cell temperature (pvlib ``calcparams_cec``).

        :raises PvArrayError: irradiance or temperature outside its range.
        """
        check_irradiance_temperature(irradiance_w_m2, temperature_c)
        import pvlib
        m = self.module
        g = max(float(irradiance_w_m2), MIN_PVLIB_IRRADIANCE_W_M2)
        i_l, i_0, r_s, r_sh, a = pvlib.pvsystem.calcparams_cec(
            g, float(temperature_c), m.alpha_sc_a_per_c, m.a_ref_v, m.i_l_ref_a, m.i_o_ref_a,
            m.r_sh_ref_ohm, m.r_s_ohm, m.adjust_pct)
        ns, npar = self.modules_in_series, self.strings_in_parallel
        return DiodeParameters(photocurrent_a=float(i_l) * npar, saturation_current_a=float(i_0) * npar,
                               series_resistance_ohm=float(r_s) * ns / npar,
                               shunt_resistance_ohm=float(r_sh) * ns / npar, n_ns_vth_v=float(a) * ns)

    def max_power_point(self, irradiance_w_m2: float, temperature_c: float) -> MaxPowerPoint:
        """MPP, V_oc and I_sc of the array (pvlib ``singlediode``, Lambert-W method)."""
        import pvlib
        params = self.diode_parameters(irradiance_w_m2, temperature_c)
        out = pvlib.pvsystem.singlediode(*params.as_pvlib_args())
        return MaxPowerPoint(p_mp_w=float(out["p_mp"]), v_mp_v=float(out["v_mp"]), i_mp_a=float(out["i_mp"]),
                             v_oc_v=float(out["v_oc"]), i_sc_a=float(out["i_sc"]))

    def current_a(self, voltage_v: float | np.ndarray, irradiance_w_m2: float,
                  temperature_c: float) -> np.ndarray:
        """Array current at the given terminal voltage(s) (pvlib ``i_from_v``); negative beyond V_oc."""
        import pvlib
        params = self.diode_parameters(irradiance_w_m2, temperature_c)
        voltage = np.asarray(voltage_v, dtype=float)
        if not np.all(np.isfinite(voltage)):
            raise PvArrayError("voltage_v contains a non-finite value")
        return np.asarray(pvlib.pvsystem.i_from_v(voltage, *params.as_pvlib_args()), dtype=float)

    def iv_curve(self, irradiance_w_m2: float, temperature_c: float, n_points: int = 201) -> IvCurve:
        """The I-V curve from 0 V to V_oc on ``n_points`` equally spaced voltages."""
        if n_points < 2:
            raise PvArrayError(f"n_points={n_points!r} must be >= 2")
        v_oc = self.max_power_point(irradiance_w_m2, temperature_c).v_oc_v
        voltage = np.linspace(0.0, v_oc, n_points)
        return IvCurve(voltage_v=voltage, current_a=self.current_a(voltage, irradiance_w_m2, temperature_c))

    def lookup(self, irradiance_w_m2: float, temperature_c: float, v_max_v: float | None = None,
               n_points: int = 1025) -> IvLookup:
        """The I-V curve tabulated for fast evaluation, from 0 V to ``v_max_v`` (default 1.25 x nameplate V_oc)."""
        if v_max_v is None:
            v_max_v = 1.25 * self.nameplate.v_oc_v
        if not (v_max_v > 0.0) or n_points < 3:
            raise PvArrayError(f"lookup needs v_max_v > 0 and n_points >= 3 (got {v_max_v!r}, {n_points!r})")
        voltage = np.linspace(0.0, float(v_max_v), n_points)
        return IvLookup(float(v_max_v), self.current_a(voltage, irradiance_w_m2, temperature_c).tolist())

    def mpp_table(self) -> MppTable:
        """The array's MPP on an irradiance x temperature grid (built once per module and arrangement, ~0.05 s)."""
        return _mpp_table(self.module, self.modules_in_series, self.strings_in_parallel)


def thesis_array() -> PvArray:
    """The thesis' 450 kW / 700 V array: 22 x 70 LG290N1C-G3 modules (450.05 kW, 699.6 V at STC)."""
    return PvArray(load_cec_module(THESIS_MODULE_NAME), THESIS_MODULES_IN_SERIES, THESIS_STRINGS_IN_PARALLEL)


@functools.lru_cache(maxsize=16)
def _mpp_table(module: CecModule, modules_in_series: int, strings_in_parallel: int) -> MppTable:
    return MppTable(PvArray(module, modules_in_series, strings_in_parallel))


# ----- fast evaluation -------------------------------------------------------------------------------------
class IvLookup:
    """The array current on equally spaced voltages in ``[0, v_max_v]``, interpolated linearly.

    Outside the range the end segments are extrapolated. ``current_and_conductance(v)`` returns
    ``(i_a, di/dv in A/V)``; plain Python floats, about a microsecond per call. The table is public and read-only
    by contract, so that a model's inner loop can inline the same interpolation: ``current_a[k]`` is the current
    at ``k * step_v``, ``inv_step_per_v = 1 / step_v``, and segment ``k`` is clamped to ``[0, last_segment]``.
    """

    __slots__ = ("v_max_v", "current_a", "step_v", "inv_step_per_v", "last_segment")

    def __init__(self, v_max_v: float, current_a: list[float]) -> None:
        self.v_max_v = v_max_v
        self.current_a = current_a
        self.step_v = v_max_v / (len(current_a) - 1)
        self.inv_step_per_v = 1.0 / self.step_v
        self.last_segment = len(current_a) - 2

    def current_and_conductance(self, voltage_v: float) -> tuple[float, float]:
        x = voltage_v * self.inv_step_per_v
        k = int(x)
        if k < 0:
            k = 0
        elif k > self.last_segment:
            k = self.last_segment
        i0 = self.current_a[k]
        slope = (self.current_a[k + 1] - i0) * self.inv_step_per_v
        return i0 + slope * (voltage_v - k * self.step_v), slope


class MppTable:
    """MPP power and voltage of an array on a grid of irradiance (0-1500 W/m2, 10 W/m2 steps) and cell
    temperature (-50-100 degC, 2.5 degC steps), bilinear interpolation; within about 0.1 % of pvlib's
    ``singlediode`` above 50 W/m2. Inputs beyond the grid are clamped to it."""

    G_STEP_W_M2 = 10.0
    G_MAX_W_M2 = 1500.0
    T_STEP_C = 2.5
    T_MIN_C = MIN_CELL_TEMPERATURE_C
    T_MAX_C = MAX_CELL_TEMPERATURE_C

    def __init__(self, array: PvArray) -> None:
        import pvlib
        self._g = np.arange(0.0, self.G_MAX_W_M2 + 0.5 * self.G_STEP_W_M2, self.G_STEP_W_M2)
        self._t = np.arange(self.T_MIN_C, self.T_MAX_C + 0.5 * self.T_STEP_C, self.T_STEP_C)
        gg, tt = np.meshgrid(np.maximum(self._g, MIN_PVLIB_IRRADIANCE_W_M2), self._t, indexing="ij")
        m = array.module
        i_l, i_0, r_s, r_sh, a = pvlib.pvsystem.calcparams_cec(
            gg.ravel(), tt.ravel(), m.alpha_sc_a_per_c, m.a_ref_v, m.i_l_ref_a, m.i_o_ref_a,
            m.r_sh_ref_ohm, m.r_s_ohm, m.adjust_pct)
        out = pvlib.pvsystem.singlediode(i_l, i_0, r_s, r_sh, a)
        scale_p = array.module_count
        self._p_w = np.asarray(out["p_mp"], dtype=float).reshape(gg.shape) * scale_p
        self._v_v = np.asarray(out["v_mp"], dtype=float).reshape(gg.shape) * array.modules_in_series
        self._p_w[0, :] = 0.0                      # darkness
        self._v_v[0, :] = self._v_v[1, :]          # keep a usable voltage for the MPP tracker
        self._p_rows = self._p_w.tolist()
        self._v_rows = self._v_v.tolist()
        self._n_g = len(self._g)
        self._n_t = len(self._t)

    def _cell(self, irradiance_w_m2: float, temperature_c: float) -> tuple[int, int, float, float]:
        x = min(max(irradiance_w_m2, 0.0), self.G_MAX_W_M2) / self.G_STEP_W_M2
        y = (min(max(temperature_c, self.T_MIN_C), self.T_MAX_C) - self.T_MIN_C) / self.T_STEP_C
        i = min(int(x), self._n_g - 2)
        j = min(int(y), self._n_t - 2)
        return i, j, x - i, y - j

    @staticmethod
    def _bilinear(rows: list[list[float]], i: int, j: int, fx: float, fy: float) -> float:
        r0, r1 = rows[i], rows[i + 1]
        return ((r0[j] * (1.0 - fy) + r0[j + 1] * fy) * (1.0 - fx)
                + (r1[j] * (1.0 - fy) + r1[j + 1] * fy) * fx)

    def point(self, irradiance_w_m2: float, temperature_c: float) -> tuple[float, float]:
        """``(p_mp_w, v_mp_v)`` of the array (scalar, plain floats)."""
        i, j, fx, fy = self._cell(irradiance_w_m2, temperature_c)
        return self._bilinear(self._p_rows, i, j, fx, fy), self._bilinear(self._v_rows, i, j, fx, fy)

    def p_mp_w(self, irradiance_w_m2: float, temperature_c: float) -> float:
        """Array MPP power, W (scalar, plain floats)."""
        i, j, fx, fy = self._cell(irradiance_w_m2, temperature_c)
        return self._bilinear(self._p_rows, i, j, fx, fy)

    def v_mp_v(self, irradiance_w_m2: float, temperature_c: float) -> float:
        """Array MPP voltage, V (scalar, plain floats)."""
        i, j, fx, fy = self._cell(irradiance_w_m2, temperature_c)
        return self._bilinear(self._v_rows, i, j, fx, fy)

    def evaluate(self, irradiance_w_m2: np.ndarray, temperature_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised ``(p_mp_w, v_mp_v)`` for arrays of irradiance and temperature."""
        x = np.clip(np.asarray(irradiance_w_m2, dtype=float), 0.0, self.G_MAX_W_M2) / self.G_STEP_W_M2
        y = (np.clip(np.asarray(temperature_c, dtype=float), self.T_MIN_C, self.T_MAX_C)
             - self.T_MIN_C) / self.T_STEP_C
        i = np.minimum(x.astype(int), self._n_g - 2)
        j = np.minimum(y.astype(int), self._n_t - 2)
        fx, fy = x - i, y - j
        results = []
        for table in (self._p_w, self._v_v):
            results.append((table[i, j] * (1.0 - fy) + table[i, j + 1] * fy) * (1.0 - fx)
                           + (table[i + 1, j] * (1.0 - fy) + table[i + 1, j + 1] * fy) * fx)
        return results[0], results[1]


# ----- maximum power point tracking ------------------------------------------------------------------------
class PerturbObserveMppt:
    """Perturb-and-observe MPPT acting on the DC-link voltage reference.

    Every ``period_s`` the array power is compared with the previous sample: if it rose, the reference keeps
    moving the same way by ``step_v``; otherwise the direction reverses. At the MPP the reference dithers over
    about three steps. The reference stays in ``[v_min_v, v_max_v]``. Time is passed in (``dt_s``); the class
    reads no clock.
    """

    def __init__(self, v_ref_init_v: float, step_v: float = 2.0, period_s: float = 0.05,
                 v_min_v: float = 0.0, v_max_v: float = math.inf) -> None:
        if not (step_v > 0.0 and period_s > 0.0 and v_min_v < v_max_v):
            raise PvArrayError(f"MPPT needs step_v > 0, period_s > 0 and v_min_v < v_max_v "
                               f"(got {step_v!r}, {period_s!r}, {v_min_v!r}, {v_max_v!r})")
        self.step_v = step_v
        self.period_s = period_s
        self.v_min_v = v_min_v
        self.v_max_v = v_max_v
        self.v_ref_v = min(max(v_ref_init_v, v_min_v), v_max_v)
        self._direction = -1.0          # start towards lower voltage (arrays start near V_oc)
        self._last_p_w: float | None = None
        self._elapsed_s = 0.0

    @property
    def time_to_next_s(self) -> float:
        """Time until the next perturbation, s."""
        return self.period_s - self._elapsed_s

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` pass without sampling (only valid while ``dt_s < time_to_next_s``)."""
        if dt_s >= self.time_to_next_s + 1e-12:
            raise PvArrayError(f"advance(dt_s={dt_s!r}) would skip a perturbation; use update()")
        self._elapsed_s += dt_s

    def update(self, dt_s: float, p_dc_w: float) -> float:
        """Advance by ``dt_s`` with the present array power; returns the voltage reference, V."""
        self._elapsed_s += dt_s
        if self._elapsed_s + 1e-12 < self.period_s:
            return self.v_ref_v
        self._elapsed_s = 0.0
        if self._last_p_w is not None and p_dc_w < self._last_p_w:
            self._direction = -self._direction
        self._last_p_w = p_dc_w
        v = self.v_ref_v + self._direction * self.step_v
        if v <= self.v_min_v or v >= self.v_max_v:
            v = min(max(v, self.v_min_v), self.v_max_v)
            self._direction = -self._direction
        self.v_ref_v = v
        return v
