"""``pvq pf`` and ``pvq opf``: one power flow or one OPF dispatch of a case, from the command line.

    pvq pf  CASE [--pv BUS=P_MW ...] [--q BUS=Q_MVAR ...] [--load BUS=P_MW,Q_MVAR ...] [--vs V_PU] [--json]
    pvq opf CASE [--pv BUS=P_MW ...] [--load BUS=P_MW,Q_MVAR ...] [--json]

CASE is a shipped case name (``thesis``, ``case33bw``) or a path. BUS is the case file's bus number. ``--pv`` is
the measured real power of the inverter at that bus (default 0), ``--q`` fixes an inverter's Q for ``pf``
(default 0; generator convention, positive = supplying vars), ``--load`` replaces a bus's load (load convention,
positive Q = inductive), ``--vs`` sets the substation voltage for ``pf`` (default: the case file's).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Mapping

from pvq_nodes.cli import CliError
from pvq_nodes.core.network import Network


def register(subparsers: argparse._SubParsersAction) -> None:
    pf = subparsers.add_parser("pf", help="AC power flow of a case with given injections",
                               description="AC power flow (Newton-Raphson) of a case with given injections.")
    _add_common(pf)
    pf.add_argument("--q", action="append", default=[], metavar="BUS=Q_MVAR",
                    help="reactive power of the inverter at BUS (generator convention; default 0)")
    pf.add_argument("--vs", type=float, default=None, metavar="V_PU",
                    help="substation (slack) voltage magnitude, per unit (default: the case file's)")
    pf.set_defaults(func=run_pf)

    opf = subparsers.add_parser("opf", help="loss-minimising reactive power dispatch (casadi/IPOPT)",
                                description="One OPF dispatch: inverter Q minimising feeder losses.")
    _add_common(opf)
    opf.set_defaults(func=run_opf)


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("case", metavar="CASE", help="shipped case name (thesis, case33bw) or a case file path")
    parser.add_argument("--pv", action="append", default=[], metavar="BUS=P_MW",
                        help="measured real power of the inverter at BUS, MW (default 0)")
    parser.add_argument("--load", action="append", default=[], metavar="BUS=P_MW,Q_MVAR",
                        help="replace the load at BUS (load convention: positive Q inductive)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


# ----- argument parsing ---------------------------------------------------------------------------------
def load_network(case: str) -> Network:
    """The network named or pointed to by CASE; a bad case is a :class:`CliError` (one line, exit 2)."""
    from pvq_nodes.core.casefile import CaseFileError, read_case
    try:
        return read_case(case)
    except CaseFileError as exc:
        raise CliError(str(exc)) from None


def _number(text: str, option: str, item: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CliError(f"{option} {item!r}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise CliError(f"{option} {item!r}: {text!r} is not a finite number")
    return value


def _bus(text: str, option: str, item: str, network: Network, allowed: list[int] | None = None,
         role: str = "bus") -> int:
    try:
        bus = int(text)
    except ValueError:
        raise CliError(f"{option} {item!r}: bus {text!r} is not a bus number") from None
    if not network.has_bus(bus):
        raise CliError(f"{option} {item!r}: case {network.name!r} has no bus {bus} "
                       f"(buses: {_ranges(network.bus_numbers)})")
    if allowed is not None and bus not in allowed:
        raise CliError(f"{option} {item!r}: bus {bus} has no {role} in case {network.name!r} "
                       f"({role} buses: {', '.join(map(str, allowed)) or 'none'})")
    return bus


def _split(item: str, option: str, shape: str) -> tuple[str, str]:
    bus, sep, value = item.partition("=")
    if not sep or not bus or not value:
        raise CliError(f"{option} {item!r}: expected {shape}")
    return bus.strip(), value.strip()


def parse_injections(items: list[str], option: str, network: Network) -> dict[int, float]:
    """``["3=0.4", ...]`` -> ``{3: 0.4}`` for inverter buses of ``network``."""
    out: dict[int, float] = {}
    for item in items:
        bus_text, value_text = _split(item, option, "BUS=VALUE, e.g. 3=0.4")
        bus = _bus(bus_text, option, item, network, network.inverter_buses, role="inverter")
        if bus in out:
            raise CliError(f"{option} {item!r}: bus {bus} given twice")
        out[bus] = _number(value_text, option, item)
    return out


def parse_loads(items: list[str], network: Network) -> dict[int, tuple[float, float]]:
    """``["4=3,1.7", ...]`` -> ``{4: (3.0, 1.7)}``."""
    out: dict[int, tuple[float, float]] = {}
    for item in items:
        bus_text, value_text = _split(item, "--load", "BUS=P_MW,Q_MVAR, e.g. 4=3,1.7")
        bus = _bus(bus_text, "--load", item, network)
        parts = value_text.split(",")
        if len(parts) != 2:
            raise CliError(f"--load {item!r}: expected BUS=P_MW,Q_MVAR, e.g. 4=3,1.7")
        if bus in out:
            raise CliError(f"--load {item!r}: bus {bus} given twice")
        out[bus] = (_number(parts[0], "--load", item), _number(parts[1], "--load", item))
    return out


def _ranges(numbers: list[int]) -> str:
    if len(numbers) <= 12:
        return ", ".join(map(str, numbers))
    return f"{', '.join(map(str, numbers[:6]))}, ..., {numbers[-1]}"


# ----- commands -------------------------------------------------------------------------------------------
def run_pf(args: argparse.Namespace) -> int:
    from pvq_nodes.core.powerflow import PowerFlowNotConverged, PowerFlowSolver

    network = load_network(args.case)
    p_inv = {bus: 0.0 for bus in network.inverter_buses} | parse_injections(args.pv, "--pv", network)
    q_inv = {bus: 0.0 for bus in network.inverter_buses} | parse_injections(args.q, "--q", network)
    loads = parse_loads(args.load, network)
    if args.vs is not None and not (0.5 <= args.vs <= 1.5):
        raise CliError(f"--vs {args.vs}: substation voltage must be within 0.5..1.5 pu")
    try:
        result = PowerFlowSolver(network).solve(p_inv_mw=p_inv, q_inv_mvar=q_inv, loads=loads,
                                                v_slack_pu=args.vs)
    except PowerFlowNotConverged as exc:
        return _failure(args, "not_converged", str(exc))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    report = {
        "command": "pf", "case": network.name, "status": "converged",
        "v_pu": _by_bus(result.v_pu), "angle_deg": _by_bus(result.angle_deg),
        "p_mw": _by_bus(p_inv), "q_mvar": _by_bus(q_inv),
        "v_substation_pu": float(abs(result.v[network.slack_index])),
        "losses_kw": result.losses_mw * 1e3,
        "p_substation_mw": result.p_substation_mw, "q_substation_mvar": result.q_substation_mvar,
        "iterations": result.iterations, "solve_ms": result.solve_ms,
    }
    _print(args, report, network, loads)
    return 0


def run_opf(args: argparse.Namespace) -> int:
    from pvq_nodes.core.dispatch import build_opf
    from pvq_nodes.core.opf import OpfFailed, OpfInputError

    network = load_network(args.case)
    p_inv = {bus: 0.0 for bus in network.inverter_buses} | parse_injections(args.pv, "--pv", network)
    loads = parse_loads(args.load, network)
    if network.island_error():       # no OPF can be feasible there; say why instead of IPOPT's "Infeasible"
        raise CliError(network.island_error())
    problem = build_opf(network)  # the dispatcher's OPF, with its options: pvq opf == one dispatch
    try:
        result = problem.solve(p_inv_mw=p_inv, loads=loads)
    except OpfInputError as exc:
        raise CliError(str(exc)) from None
    except OpfFailed as exc:
        return _failure(args, exc.status, str(exc))
    report = {
        "command": "opf", "case": network.name, "status": result.status,
        "v_pu": _by_bus(result.v_pu), "angle_deg": _by_bus(result.angle_deg),
        "p_mw": _by_bus(result.p_inv_mw), "q_mvar": _by_bus(result.q_inv_mvar),
        "v_substation_pu": result.v_substation_pu,
        "losses_kw": result.losses_mw * 1e3,
        "p_substation_mw": result.p_substation_mw, "q_substation_mvar": result.q_substation_mvar,
        "iterations": result.iterations, "solve_ms": result.solve_ms,
    }
    _print(args, report, network, loads)
    return 0


def _by_bus(values: Mapping[int, float]) -> dict[str, float]:
    return {str(bus): float(value) for bus, value in values.items()}


def _failure(args: argparse.Namespace, status: str, message: str) -> int:
    if args.json:
        print(json.dumps({"command": args.command, "status": status, "error": message}))
    print(f"pvq {args.command}: {message}", file=sys.stderr)
    return 1


def _print(args: argparse.Namespace, report: dict[str, Any], network: Network,
           loads: Mapping[int, tuple[float, float]]) -> None:
    if args.json:
        print(json.dumps(report))
        return
    print(format_table(report, network, loads))


def format_table(report: Mapping[str, Any], network: Network,
                 loads: Mapping[int, tuple[float, float]]) -> str:
    """The readable form of a ``pf``/``opf`` report: one row per bus, then the totals."""
    title = "Power flow" if report["command"] == "pf" else "Optimal power flow (minimum losses)"
    lines = [f"{title} of {report['case']}: {report['status']}, {report['iterations']} iterations, "
             f"{report['solve_ms']:.2f} ms", "",
             f"{'bus':>6} {'name':<10} {'V (pu)':>9} {'angle (deg)':>12} {'load P (MW)':>12} "
             f"{'load Q (Mvar)':>14} {'inv P (MW)':>11} {'inv Q (Mvar)':>13}"]
    for bus in network.buses:
        p_load, q_load = loads.get(bus.number, (bus.p_load_mw, bus.q_load_mvar))
        key = str(bus.number)
        inv_p = f"{report['p_mw'][key]:11.4f}" if key in report["p_mw"] else f"{'':11}"
        inv_q = f"{report['q_mvar'][key]:13.4f}" if key in report["q_mvar"] else f"{'':13}"
        lines.append(f"{bus.number:>6} {bus.name[:10]:<10} {report['v_pu'][key]:9.5f} "
                     f"{report['angle_deg'][key]:12.5f} {p_load:12.4f} {q_load:14.4f} {inv_p} {inv_q}")
    lines += ["",
              f"substation: V = {report['v_substation_pu']:.5f} pu, P = {report['p_substation_mw']:.4f} MW, "
              f"Q = {report['q_substation_mvar']:.4f} Mvar",
              f"losses: {report['losses_kw']:.4f} kW"]
    return "\n".join(lines)
