"""``pvq plant curve`` and ``pvq plant step``: the PV array's key points and a Q step on one detailed inverter.

    pvq plant curve [--irradiance W_M2] [--temperature C] [--json]
    pvq plant step  [--irradiance W_M2] [--temperature C] [--v-pcc V_PU] [--q-from MVAR] [--q-to MVAR]
                    [--duration S] [--json]

``curve`` prints the thesis array's maximum power point, open-circuit voltage and short-circuit current
(22 x 70 LG290N1C-G3 modules, pvlib single-diode model). ``step`` holds the detailed average model at
``--q-from`` (generator convention at the PCC: positive supplies vars), steps the command to ``--q-to`` and
reports the 2 % settling time, the overshoot and the peak apparent power over the rating.
"""

from __future__ import annotations

import argparse
import json
import math

from pvq_nodes.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    plant = subparsers.add_parser("plant", help="PV array and inverter models",
                                  description="PV array curve and inverter Q-step response (pure models).")
    sub = plant.add_subparsers(dest="plant_command", metavar="PLANT_COMMAND")
    sub.required = True

    curve = sub.add_parser("curve", help="the array's Pmp, Vmp, Imp, Voc, Isc",
                           description="Key points of the thesis array's I-V curve (pvlib single-diode model).")
    _add_conditions(curve)
    curve.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    curve.set_defaults(func=run_curve)

    step = sub.add_parser("step", help="a Q-command step on one detailed inverter",
                          description="Step the Q command of one detailed inverter model and measure the response.")
    _add_conditions(step)
    step.add_argument("--v-pcc", type=float, default=1.0, metavar="V_PU",
                      help="PCC voltage, per unit of 12.47 kV (default 1.0)")
    step.add_argument("--q-from", type=float, default=0.0, metavar="MVAR",
                      help="Q command before the step, Mvar (default 0)")
    step.add_argument("--q-to", type=float, default=0.2, metavar="MVAR",
                      help="Q command after the step, Mvar (default 0.2)")
    step.add_argument("--duration", type=float, default=0.1, metavar="S",
                      help="simulated time after the step, s (default 0.1)")
    step.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    step.set_defaults(func=run_step)


def _add_conditions(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--irradiance", type=float, default=1000.0, metavar="W_M2",
                        help="plane-of-array irradiance, W/m2 (default 1000)")
    parser.add_argument("--temperature", type=float, default=25.0, metavar="C",
                        help="cell temperature, degC (default 25)")


def _check_conditions(args: argparse.Namespace) -> None:
    from pvq_nodes.core.pv_array import PvArrayError, check_irradiance_temperature
    try:
        check_irradiance_temperature(args.irradiance, args.temperature)
    except PvArrayError as exc:
        text = str(exc).replace("irradiance_w_m2=", "--irradiance ").replace("temperature_c=", "--temperature ")
        raise CliError(text) from None


def _finite(value: float, option: str) -> float:
    if not math.isfinite(value):
        raise CliError(f"{option} {value!r} is not a finite number")
    return value


# ----- commands -------------------------------------------------------------------------------------------
def run_curve(args: argparse.Namespace) -> int:
    from pvq_nodes.core.pv_array import thesis_array

    _check_conditions(args)
    array = thesis_array()
    mpp = array.max_power_point(args.irradiance, args.temperature)
    result = {
        "module": array.module.name,
        "modules_in_series": array.modules_in_series,
        "strings_in_parallel": array.strings_in_parallel,
        "irradiance_w_m2": args.irradiance,
        "temperature_c": args.temperature,
        "Pmp_kw": mpp.p_mp_kw,
        "Vmp_v": mpp.v_mp_v,
        "Imp_a": mpp.i_mp_a,
        "Voc_v": mpp.v_oc_v,
        "Isc_a": mpp.i_sc_a,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"array    {array.modules_in_series} x {array.strings_in_parallel} {array.module.name}")
    print(f"at       {args.irradiance:g} W/m2, {args.temperature:g} degC cell temperature")
    print(f"Pmp      {mpp.p_mp_kw:10.2f} kW")
    print(f"Vmp      {mpp.v_mp_v:10.2f} V")
    print(f"Imp      {mpp.i_mp_a:10.2f} A")
    print(f"Voc      {mpp.v_oc_v:10.2f} V")
    print(f"Isc      {mpp.i_sc_a:10.2f} A")
    return 0


def run_step(args: argparse.Namespace) -> int:
    from pvq_nodes.core.inverter_model import DetailedPlant
    from pvq_nodes.core.plant import MAX_V_PCC_PU, MIN_V_PCC_PU, PlantInputError
    from pvq_nodes.core.q_step import simulate_q_step

    _check_conditions(args)
    q_from, q_to = _finite(args.q_from, "--q-from"), _finite(args.q_to, "--q-to")
    if q_from == q_to:
        raise CliError(f"--q-from and --q-to are both {q_from:g} Mvar: there is no step to measure")
    if not (MIN_V_PCC_PU <= args.v_pcc <= MAX_V_PCC_PU):
        raise CliError(f"--v-pcc {args.v_pcc!r} is outside [{MIN_V_PCC_PU:g}, {MAX_V_PCC_PU:g}] pu")
    if not (0.0 < args.duration <= 10.0):
        raise CliError(f"--duration {args.duration!r} must be in (0, 10] s")
    plant = DetailedPlant()
    try:
        resp = simulate_q_step(plant, q_from_mvar=q_from, q_to_mvar=q_to, irradiance_w_m2=args.irradiance,
                               temperature_c=args.temperature, v_pcc_pu=args.v_pcc, after_s=args.duration)
    except PlantInputError as exc:
        raise CliError(str(exc)) from None
    result = {
        "model": "detailed",
        "irradiance_w_m2": args.irradiance,
        "temperature_c": args.temperature,
        "v_pcc_pu": args.v_pcc,
        "q_from_mvar": q_from,
        "q_to_mvar": q_to,
        "q_before_mvar": resp.q_before_mvar,
        "q_final_mvar": resp.q_final_mvar,
        "q_limited": resp.q_limited,
        "p_mw": resp.p_mw[-1],
        "settling_s": resp.settling_s,
        "design_settling_s": plant.current_loop_settling_s,
        "overshoot_pct": resp.overshoot_pct,
        "peak_s_over_rating": resp.peak_s_over_rating,
        "s_rating_mva": plant.s_rating_mva,
        "duration_s": args.duration,
        "dt_s": plant.params.control_step_s,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"detailed inverter, {args.irradiance:g} W/m2, {args.temperature:g} degC, PCC at {args.v_pcc:g} pu")
    print(f"Q command          {q_from:+.4f} -> {q_to:+.4f} Mvar" + ("  (limited by S)" if resp.q_limited else ""))
    print(f"Q at PCC           {resp.q_before_mvar:+.4f} -> {resp.q_final_mvar:+.4f} Mvar   P {resp.p_mw[-1]:.4f} MW")
    print(f"settling (2 %)     {resp.settling_s * 1e3:8.2f} ms   "
          f"(current-loop design {plant.current_loop_settling_s * 1e3:.2f} ms)")
    print(f"overshoot          {resp.overshoot_pct:8.2f} %")
    print(f"peak S / rating    {resp.peak_s_over_rating:8.4f}   (rating {plant.s_rating_mva:g} MVA)")
    return 0
