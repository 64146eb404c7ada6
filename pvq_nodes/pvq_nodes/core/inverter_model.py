"""Detailed PV plant: the dq average (switching-free) model of thesis chapter 2 (figures 2.2-2.4).

One PV array + 500 kVA inverter + LC filter + transformer with PLL, MPPT, DC-voltage and current control,
stepped with a fixed internal step of at most ``control_step_s``; :class:`DetailedPlant` implements
:class:`~pvq_nodes.core.plant.Plant` (generator convention at the PCC). The equations, the control and the
derivation of the default component values are in docs/models.md. Imports no ROS code.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from pvq_nodes.core.plant import (PlantInitializationError, PlantOutput, PlantParameterError, check_params,
                                  check_step_inputs, power_limit_mva)
from pvq_nodes.core.pv_array import IvLookup, PerturbObserveMppt, PvArray, thesis_array

SQRT_2_3 = math.sqrt(2.0 / 3.0)
LN_50 = math.log(50.0)          # 2 % settling of a first-order response, in time constants


# ----- parameters of the detailed model --------------------------------------------------------------------
@dataclass(frozen=True)
class DetailedPlantParams:
    """Physical and control parameters of :class:`DetailedPlant` (derivations in docs/models.md)."""

    # ratings
    s_rating_mva: float = 0.5               # inverter apparent-power limit
    v_ac_ll_v: float = 270.0                # inverter AC voltage, line-line rms
    v_mv_ll_kv: float = 12.47               # PCC voltage base (transformer HV side)
    f_grid_hz: float = 60.0
    i_max_pu: float = 1.1                   # converter current limit, per unit of rated current
    # power stage
    c_dc_f: float = 10e-3                   # DC-link capacitor C
    l_filter_h: float = 80e-6               # converter-side inductor L
    r_filter_ohm: float = 2e-3              # its series resistance R (winding + conduction)
    c_filter_f: float = 900e-6              # filter capacitor C_f, per phase, star equivalent
    r_damp_ohm: float = 0.045               # damping resistor R_f in series with C_f
    transformer_s_mva: float = 0.6
    transformer_z_pct: float = 6.0
    transformer_x_over_r: float = 5.0
    # control
    control_step_s: float = 100e-6          # controller sampling period = largest integration step
    current_loop_tau_s: float = 1e-3        # closed-loop time constant of the current control
    dc_loop_bandwidth_hz: float = 15.0
    dc_loop_damping: float = 0.8
    pll_bandwidth_hz: float = 20.0
    pll_damping: float = 0.707
    mppt_step_v: float = 2.0
    mppt_period_s: float = 0.05
    mppt_ramp_v_per_s: float = 100.0        # slew rate of the applied DC-voltage reference
    v_dc_min_v: float = 520.0               # MPPT reference range (lower bound keeps PWM linear)
    v_dc_max_v: float = 950.0
    v_dc_nominal_v: float = 700.0           # operating point for the DC-loop gain design
    p_absorb_max_pu: float = 0.02           # P the converter may draw from the grid to hold the DC link
    q_compensation: bool = True             # add the filter's and transformer's vars to Q_ref
    initial_v_dc_v: float | None = None     # DC-link voltage at start (None: the array's MPP voltage)

    _OPTIONAL = ("initial_v_dc_v",)
    _NON_NEGATIVE = ("r_filter_ohm", "r_damp_ohm", "p_absorb_max_pu")

    def __post_init__(self) -> None:
        check_params(self)
        if self.v_dc_min_v >= self.v_dc_max_v:
            raise PlantParameterError(f"v_dc_min_v={self.v_dc_min_v!r} must be below v_dc_max_v={self.v_dc_max_v!r}")
        if self.control_step_s > 0.2 * self.current_loop_tau_s:
            raise PlantParameterError(
                f"control_step_s={self.control_step_s!r} must be <= current_loop_tau_s / 5 "
                f"= {0.2 * self.current_loop_tau_s!r} for the sampled current loop to follow its design")
        if self.i_max_pu < 1.0:
            raise PlantParameterError(f"i_max_pu={self.i_max_pu!r} must be >= 1 (the rating must be reachable)")
        if self.initial_v_dc_v is not None and not (0.0 < self.initial_v_dc_v <= 2.0 * self.v_dc_max_v):
            raise PlantParameterError(f"initial_v_dc_v={self.initial_v_dc_v!r} must be in (0, 2 v_dc_max_v]")

    # derived quantities
    @property
    def omega_rad_s(self) -> float:
        return 2.0 * math.pi * self.f_grid_hz

    @property
    def v_phase_peak_v(self) -> float:
        """``V_m``: phase peak voltage at 1.0 pu, the dq magnitude of the nominal voltage."""
        return self.v_ac_ll_v * SQRT_2_3

    @property
    def i_rated_peak_a(self) -> float:
        """``I_m = 2/3 S / V_m``: the dq magnitude of rated current."""
        return 2.0 / 3.0 * self.s_rating_mva * 1e6 / self.v_phase_peak_v

    @property
    def z_base_ohm(self) -> float:
        return self.v_ac_ll_v ** 2 / (self.s_rating_mva * 1e6)

    @property
    def transformer_r_ohm(self) -> float:
        z = self.transformer_z_pct / 100.0 * self.v_ac_ll_v ** 2 / (self.transformer_s_mva * 1e6)
        return z / math.sqrt(1.0 + self.transformer_x_over_r ** 2)

    @property
    def transformer_l_h(self) -> float:
        return self.transformer_r_ohm * self.transformer_x_over_r / self.omega_rad_s

    @property
    def series_loss_resistance_pu(self) -> float:
        """``(R + R_g) / Z_base``: copper / conduction loss of the series path, per unit on the rating."""
        return (self.r_filter_ohm + self.transformer_r_ohm) / self.z_base_ohm

    @property
    def lc_resonance_hz(self) -> float:
        l, lg, cf = self.l_filter_h, self.transformer_l_h, self.c_filter_f
        return math.sqrt((l + lg) / (l * lg * cf)) / (2.0 * math.pi)


@dataclass(frozen=True)
class DetailedState:
    """Snapshot of the power-stage state (complex values are dq vectors in the grid frame)."""

    time_s: float
    v_dc_v: float
    i_conv_a: complex          # i, converter current
    v_cap_v: complex           # v_f, filter capacitor voltage
    i_grid_a: complex          # i_g, current into the transformer
    v_grid_v: complex          # v_g, PCC voltage referred to the 270 V side
    v_out_v: complex           # v = v_f + R_f (i - i_g), filter output / transformer LV terminal
    i_pv_a: float              # array current at v_dc_v
    pll_angle_rad: float       # PLL frame angle relative to the grid frame


# ----- the detailed model ----------------------------------------------------------------------------------
class DetailedPlant:
    """Average model of one PV array + 500 kVA inverter + LC filter + transformer (figures 2.2-2.4).

    :param params: physical and control parameters (defaults: the thesis plant).
    :param array: the PV array (default :func:`~pvq_nodes.core.pv_array.thesis_array`).

    The first :meth:`step` (or an explicit :meth:`initialize`) puts the plant in the steady state for its
    inputs, with the DC link at ``params.initial_v_dc_v`` or the array's MPP voltage.
    """

    def __init__(self, params: DetailedPlantParams | None = None, array: PvArray | None = None) -> None:
        self.params = params if params is not None else DetailedPlantParams()
        self.array = array if array is not None else thesis_array()
        p = self.params
        self._mpp_table = self.array.mpp_table()
        # plant constants
        self._w0 = p.omega_rad_s
        self._vm = p.v_phase_peak_v
        self._l, self._r = p.l_filter_h, p.r_filter_ohm
        self._cf, self._rf = p.c_filter_f, p.r_damp_ohm
        self._lg, self._rg = p.transformer_l_h, p.transformer_r_ohm
        self._c_dc = p.c_dc_f
        # controller gains
        tau = p.current_loop_tau_s
        self._kp_i, self._ki_i = self._l / tau, self._r / tau
        wn_dc = 2.0 * math.pi * p.dc_loop_bandwidth_hz
        cv = self._c_dc * p.v_dc_nominal_v
        self._kp_dc, self._ki_dc = 2.0 * p.dc_loop_damping * wn_dc * cv, wn_dc ** 2 * cv
        wn_pll = 2.0 * math.pi * p.pll_bandwidth_hz
        self._kp_pll, self._ki_pll = 2.0 * p.pll_damping * wn_pll / self._vm, wn_pll ** 2 / self._vm
        self._i_max_a = p.i_max_pu * p.i_rated_peak_a
        self._zoh_cache: dict[float, tuple[complex, ...]] = {}
        self._lookup_key: tuple[float, float] | None = None
        self._lookup: IvLookup | None = None
        self._initialized = False
        self._time_s = 0.0

    # ----- public properties ----------------------------------------------------------------------------
    @property
    def s_rating_mva(self) -> float:
        return self.params.s_rating_mva

    @property
    def time_s(self) -> float:
        return self._time_s

    @property
    def current_loop_settling_s(self) -> float:
        """Design 2 % settling time of the current loop (and so of a Q step): ``tau_i ln 50``."""
        return self.params.current_loop_tau_s * LN_50

    @property
    def state(self) -> DetailedState:
        self._require_initialized()
        ipv, _ = self._lookup.current_and_conductance(self._vdc)
        return DetailedState(time_s=self._time_s, v_dc_v=self._vdc, i_conv_a=self._i, v_cap_v=self._vf,
                             i_grid_a=self._ig, v_grid_v=complex(self._vg, 0.0),
                             v_out_v=self._vf + self._rf * (self._i - self._ig), i_pv_a=ipv,
                             pll_angle_rad=self._delta)

    # ----- discretisation -------------------------------------------------------------------------------
    def _zoh(self, h: float) -> tuple[complex, ...]:
        """Exact discretisation of (2.4)-(2.6) over ``h`` with ``u`` and ``v_g`` held: x' = Ad x + Bu u + Bg v_g."""
        key = round(h, 15)
        cached = self._zoh_cache.get(key)
        if cached is not None:
            return cached
        w, l, r, cf, rf, lg, rg = self._w0, self._l, self._r, self._cf, self._rf, self._lg, self._rg
        m = np.zeros((5, 5), dtype=complex)
        m[0, :3] = [-(r + rf) / l - 1j * w, -1.0 / l, rf / l]
        m[1, :3] = [1.0 / cf, -1j * w, -1.0 / cf]
        m[2, :3] = [rf / lg, 1.0 / lg, -(rg + rf) / lg - 1j * w]
        m[0, 3] = 1.0 / l          # u
        m[2, 4] = -1.0 / lg        # v_g
        e = scipy.linalg.expm(m * h)
        coeffs = tuple(complex(e[row, col]) for row in range(3) for col in range(5))
        if len(self._zoh_cache) > 16:
            self._zoh_cache.clear()
        self._zoh_cache[key] = coeffs
        return coeffs

    def _array_lookup(self, irradiance_w_m2: float, temperature_c: float) -> IvLookup:
        key = (irradiance_w_m2, temperature_c)
        if key != self._lookup_key:
            v_max = max(1.25 * self.array.nameplate.v_oc_v, 1.1 * self.params.v_dc_max_v)
            self._lookup = self.array.lookup(irradiance_w_m2, temperature_c, v_max_v=v_max, n_points=1025)
            self._lookup_key = key
        return self._lookup

    # ----- initialisation -------------------------------------------------------------------------------
    def initialize(self, *, irradiance_w_m2: float, temperature_c: float, v_pcc_pu: float,
                   q_cmd_mvar: float) -> None:
        """Set every state to the steady state for these inputs (DC link at the start voltage, Q tracked).

        :raises PlantInputError: an input out of range.
        :raises PlantInitializationError: the fixed-point iteration for the AC operating point diverged.
        """
        check_step_inputs(1.0, irradiance_w_m2, temperature_c, v_pcc_pu, q_cmd_mvar)
        p = self.params
        lookup = self._array_lookup(irradiance_w_m2, temperature_c)
        if p.initial_v_dc_v is not None:
            vdc = p.initial_v_dc_v
        else:
            vdc = min(max(self._mpp_table.v_mp_v(irradiance_w_m2, temperature_c), p.v_dc_min_v), p.v_dc_max_v)
        ipv, _ = lookup.current_and_conductance(vdc)
        p_pv = vdc * ipv
        w, vg = self._w0, v_pcc_pu * self._vm
        zc = self._rf + 1.0 / (1j * w * self._cf)
        zg = self._rg + 1j * w * self._lg
        s_lim = power_limit_mva(p.s_rating_mva, p.i_max_pu, v_pcc_pu) * 1e6
        p_min = -p.p_absorb_max_pu * p.s_rating_mva * 1e6
        q_cmd = q_cmd_mvar * 1e6
        i = complex(p_pv, -q_cmd) / (1.5 * vg)
        for _ in range(100):
            ig = (i * zc - vg) / (zc + zg)
            vf = (i - ig) / (1j * w * self._cf)
            v = zc * (i - ig)
            p_pcc = 1.5 * vg * ig.real
            q_av = math.sqrt(max(s_lim ** 2 - p_pcc ** 2, 0.0))
            q_lim = min(max(q_cmd, -q_av), q_av)
            q_ref = q_lim + (1.5 * w * (self._lg * abs(ig) ** 2 - self._cf * abs(vf) ** 2)
                             if p.q_compensation else 0.0)
            p_ref = min(max(p_pv - 1.5 * self._r * abs(i) ** 2, p_min), s_lim)
            vd, delta = abs(v), cmath.phase(v)
            i_d, i_q = self._limit_current(p_ref / (1.5 * vd), -q_ref / (1.5 * vd))
            i_new = complex(i_d, i_q) * cmath.exp(1j * delta)
            if abs(i_new - i) < 1e-9 * self._i_max_a:
                i = i_new
                break
            i = i_new
        else:
            raise PlantInitializationError(
                f"no steady state found for irradiance_w_m2={irradiance_w_m2}, v_pcc_pu={v_pcc_pu}, "
                f"q_cmd_mvar={q_cmd_mvar} (AC operating point iteration did not converge)")
        ig = (i * zc - vg) / (zc + zg)
        vf = (i - ig) / (1j * w * self._cf)
        v = zc * (i - ig)
        delta = cmath.phase(v)
        rot = cmath.exp(-1j * delta)
        u = v + (self._r + 1j * w * self._l) * i
        self._i, self._vf, self._ig, self._vg, self._vdc = i, vf, ig, vg, vdc
        self._delta, self._pll_int = delta, 0.0
        self._dc_int = min(max(p_pv - 1.5 * self._r * abs(i) ** 2, p_min), s_lim)
        self._cur_int = u * rot - v * rot - 1j * w * self._l * (i * rot)
        self._mppt = PerturbObserveMppt(vdc, step_v=p.mppt_step_v, period_s=p.mppt_period_s,
                                        v_min_v=p.v_dc_min_v, v_max_v=p.v_dc_max_v)
        self._q_lim, self._v_ref = q_lim, vdc
        self._initialized = True

    def _limit_current(self, i_d: float, i_q: float) -> tuple[float, float]:
        i_max = self._i_max_a
        i_d = min(max(i_d, -i_max), i_max)
        i_q_max = math.sqrt(i_max * i_max - i_d * i_d)
        return i_d, min(max(i_q, -i_q_max), i_q_max)

    def _require_initialized(self) -> None:
        if not self._initialized:
            raise PlantInitializationError("the plant has not been stepped or initialised yet")

    # ----- simulation -----------------------------------------------------------------------------------
    def step(self, dt_s: float, *, irradiance_w_m2: float, temperature_c: float, v_pcc_pu: float,
             q_cmd_mvar: float) -> PlantOutput:
        """Advance by ``dt_s`` seconds with inputs held over the step; returns the state at its end.

        :param dt_s: time to advance, s (split into substeps of at most ``control_step_s``).
        :param irradiance_w_m2: plane-of-array irradiance.
        :param temperature_c: cell temperature.
        :param v_pcc_pu: PCC voltage magnitude, per unit of 12.47 kV.
        :param q_cmd_mvar: reactive power command at the PCC (generator convention).
        :raises PlantInputError: an input out of range.
        """
        check_step_inputs(dt_s, irradiance_w_m2, temperature_c, v_pcc_pu, q_cmd_mvar)
        if not self._initialized:
            self.initialize(irradiance_w_m2=irradiance_w_m2, temperature_c=temperature_c,
                            v_pcc_pu=v_pcc_pu, q_cmd_mvar=q_cmd_mvar)
        p = self.params
        n = max(1, math.ceil(dt_s / p.control_step_s - 1e-9))
        h = dt_s / n
        (a00, a01, a02, b0, g0, a10, a11, a12, b1, g1, a20, a21, a22, b2, g2) = self._zoh(h)
        lookup = self._array_lookup(irradiance_w_m2, temperature_c)
        table, inv_dv, dv, last = lookup.current_a, lookup.inv_step_per_v, lookup.step_v, lookup.last_segment
        mppt = self._mppt
        mppt_elapsed, mppt_next = 0.0, mppt.time_to_next_s
        v_mppt, v_ref = mppt.v_ref_v, self._v_ref
        ramp_h = p.mppt_ramp_v_per_s * h

        # constants as locals (attribute access is the slow part of plain-Python loops)
        w0, l, cf, rf, lg, rg, c_dc = self._w0, self._l, self._cf, self._rf, self._lg, self._rg, self._c_dc
        kp_i, ki_h = self._kp_i, self._ki_i * h
        kp_dc, ki_dc_h = self._kp_dc, self._ki_dc * h
        kp_pll, ki_pll_h = self._kp_pll, self._ki_pll * h
        i_max = self._i_max_a
        i_max2 = i_max * i_max
        vg = v_pcc_pu * self._vm
        vd_floor2 = (0.2 * self._vm) ** 2
        s_lim = power_limit_mva(p.s_rating_mva, p.i_max_pu, v_pcc_pu) * 1e6
        s_lim2 = s_lim * s_lim
        p_max, p_min = s_lim, -p.p_absorb_max_pu * p.s_rating_mva * 1e6
        q_cmd = q_cmd_mvar * 1e6
        comp = 1.5 * float(p.q_compensation)
        inv_sqrt3 = 1.0 / math.sqrt(3.0)
        cos, sin, sqrt = math.cos, math.sin, math.sqrt

        i, vf, ig, vdc = self._i, self._vf, self._ig, self._vdc
        delta, pll_int, dc_int, cur_int = self._delta, self._pll_int, self._dc_int, self._cur_int
        limited = False
        q_lim = self._q_lim
        for _ in range(n):
            # measurements: filter output voltage, rotated into the PLL frame
            v = vf + rf * (i - ig)
            rot = complex(cos(delta), -sin(delta))
            vc = v * rot
            vd, vq = vc.real, vc.imag
            # PLL
            w_dev = kp_pll * vq + pll_int
            pll_int += ki_pll_h * vq
            delta += w_dev * h
            w = w0 + w_dev
            # PV array current and incremental conductance (IvLookup inlined)
            k = int(vdc * inv_dv)
            if k < 0:
                k = 0
            elif k > last:
                k = last
            i_k = table[k]
            g_pv = (table[k + 1] - i_k) * inv_dv
            ipv = i_k + g_pv * (vdc - k * dv)
            # MPPT (perturb and observe) on the DC-link voltage reference
            mppt_elapsed += h
            if mppt_elapsed + 1e-12 >= mppt_next:
                v_mppt = mppt.update(mppt_elapsed, vdc * ipv)
                mppt_elapsed, mppt_next = 0.0, mppt.time_to_next_s
            if v_ref != v_mppt:          # ramp the reference: no power step at a perturbation
                if v_ref < v_mppt - ramp_h:
                    v_ref += ramp_h
                elif v_ref > v_mppt + ramp_h:
                    v_ref -= ramp_h
                else:
                    v_ref = v_mppt
            # DC-voltage loop -> P reference (conditional integration as anti-windup)
            e_dc = vdc - v_ref
            p_ref = kp_dc * e_dc + dc_int
            if p_ref > p_max:
                p_ref = p_max
                limited = True
                if e_dc < 0.0:
                    dc_int += ki_dc_h * e_dc
            elif p_ref < p_min:
                p_ref = p_min
                if e_dc > 0.0:
                    dc_int += ki_dc_h * e_dc
            else:
                dc_int += ki_dc_h * e_dc
            # Q reference: command limited by the real power (real first), plus filter and transformer vars
            # P at the PCC expected from P_ref: minus the transformer's and damping resistor's losses
            ic = i - ig
            p_est = p_ref - 1.5 * (rg * (ig.real * ig.real + ig.imag * ig.imag)
                                   + rf * (ic.real * ic.real + ic.imag * ic.imag))
            q_av2 = s_lim2 - p_est * p_est
            q_av = sqrt(q_av2) if q_av2 > 0.0 else 0.0
            if q_cmd > q_av:
                q_lim = q_av
                limited = True
            elif q_cmd < -q_av:
                q_lim = -q_av
                limited = True
            else:
                q_lim = q_cmd
            q_ref = q_lim + comp * w * (lg * (ig.real * ig.real + ig.imag * ig.imag)
                                        - cf * (vf.real * vf.real + vf.imag * vf.imag))
            # power-to-current, i_ref = (P - jQ) / (3/2 v*), and I-limiter (d axis first)
            v_mag2 = vd * vd + vq * vq
            if v_mag2 < vd_floor2:
                v_mag2 = vd_floor2
            k_pq = 1.0 / (1.5 * v_mag2)
            id_ref = (p_ref * vd + q_ref * vq) * k_pq
            iq_ref = (p_ref * vq - q_ref * vd) * k_pq
            if id_ref > i_max:
                id_ref = i_max
            elif id_ref < -i_max:
                id_ref = -i_max
            iq_max = sqrt(i_max2 - id_ref * id_ref)
            if iq_ref > iq_max:
                iq_ref = iq_max
            elif iq_ref < -iq_max:
                iq_ref = -iq_max
            # current control: PI + decoupling + voltage feed-forward, V-limiter with anti-windup
            ic = i * rot
            err = complex(id_ref, iq_ref) - ic
            uc = vc + 1j * w * l * ic + kp_i * err + cur_int
            u_max = vdc * inv_sqrt3
            mag2 = uc.real * uc.real + uc.imag * uc.imag
            if mag2 > u_max * u_max:
                uc *= u_max / sqrt(mag2)
            else:
                cur_int += ki_h * err
            u = uc * rot.conjugate()
            # power stage: exact step of the AC network, semi-implicit Euler for the DC link
            i_n = a00 * i + a01 * vf + a02 * ig + b0 * u + g0 * vg
            vf_n = a10 * i + a11 * vf + a12 * ig + b1 * u + g1 * vg
            ig_n = a20 * i + a21 * vf + a22 * ig + b2 * u + g2 * vg
            p_conv = 0.75 * (u * (i + i_n).conjugate()).real
            vdc += h * (ipv - p_conv / vdc) / (c_dc - h * g_pv)
            i, vf, ig = i_n, vf_n, ig_n

        mppt.advance(mppt_elapsed)       # time already spent in the MPPT's current period
        self._i, self._vf, self._ig, self._vg, self._vdc = i, vf, ig, vg, vdc
        self._delta, self._pll_int, self._dc_int, self._cur_int = delta, pll_int, dc_int, cur_int
        self._q_lim, self._v_ref = q_lim, v_ref
        self._time_s += dt_s
        s_pcc = 1.5 * vg * ig.conjugate()
        p_mw, q_mvar = s_pcc.real * 1e-6, s_pcc.imag * 1e-6
        s_lim_mva = s_lim * 1e-6
        ipv, _ = lookup.current_and_conductance(vdc)
        return PlantOutput(
            time_s=self._time_s, p_mw=p_mw, q_mvar=q_mvar, s_mva=math.hypot(p_mw, q_mvar),
            s_rating_mva=p.s_rating_mva,
            q_available_mvar=math.sqrt(max(s_lim_mva ** 2 - p_mw ** 2, 0.0)),
            q_cmd_limited_mvar=q_lim * 1e-6, v_dc_v=vdc, p_dc_mw=vdc * ipv * 1e-6,
            p_mpp_mw=self._mpp_table.p_mp_w(irradiance_w_m2, temperature_c) * 1e-6,
            v_pcc_pu=v_pcc_pu, limited=limited)

    def design_summary(self) -> dict[str, float]:
        """The derived component values and loop gains (for reports and the CLI)."""
        p = self.params
        return {"l_filter_h": self._l, "r_filter_ohm": self._r, "c_filter_f": self._cf, "r_damp_ohm": self._rf,
                "transformer_l_h": self._lg, "transformer_r_ohm": self._rg, "c_dc_f": self._c_dc,
                "lc_resonance_hz": p.lc_resonance_hz, "kp_current_ohm": self._kp_i,
                "ki_current_ohm_per_s": self._ki_i, "kp_dc_w_per_v": self._kp_dc,
                "ki_dc_w_per_v_s": self._ki_dc, "current_loop_settling_s": self.current_loop_settling_s,
                "control_step_s": p.control_step_s}
