"""``pvq scenario``: generate scenarios from any case, and check a scenario file before running it.

    pvq scenario generate simbench:CODE --start ISO-TIME --out FILE.yaml [--duration S] [--dispatch-period S]
    pvq scenario generate CASE --out FILE.yaml [--plants RULE] [--meters RULE] [--s-inverter-mva S]
                          [--irradiance W_M2] [--duration S] [--rtf X] [--pace lockstep|realtime]
                          [--telemetry-period S] [--solver-period S] [--dispatch-period S]
    pvq scenario check SCENARIO

CASE is a shipped case (``thesis``, ``case33bw``), a case file, or ``synthetic:N[:seed=S]`` (an N-bus radial
feeder, written as a MATPOWER file beside the scenario). Placement rules: see
:mod:`pvq_nodes.core.scenario.generate` (``all``, ``none``, ``loads``, ``inverters``, ``every:K``, ``share:F``,
``count:N``, ``list:B1,B2``).
"""

from __future__ import annotations

import argparse

from pvq_nodes.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    scenario = subparsers.add_parser("scenario", help="generate or check scenario files",
                                     description="Generate scenario files from cases, or check one.")
    verbs = scenario.add_subparsers(dest="verb", metavar="VERB", parser_class=type(scenario))
    verbs.required = True

    gen = verbs.add_parser("generate", help="a scenario from any case, plants and meters placed by rule",
                           description="Write a scenario for CASE with plants and meters placed by rule.")
    gen.add_argument("case", metavar="CASE",
                     help="shipped case, case file path, synthetic:N[:seed=S], or simbench:CODE (a SimBench grid "
                          "with its profiles from --start)")
    gen.add_argument("--start", default=None, metavar="ISO-TIME",
                     help="simbench: start of the window in the profile year (e.g. 2016-06-21T00:00)")
    gen.add_argument("--devices-per-process", type=int, default=None, metavar="N",
                     help="field devices grouped into each process when there are more (default 25; simbench: "
                          "100, in groups of balanced size)")
    gen.add_argument("--out", required=True, metavar="FILE.yaml", help="scenario file to write")
    gen.add_argument("--plants", default="inverters", metavar="RULE",
                     help="where the PV plants go (default: the case's inverter buses; simbench: which PV buses "
                          "get an inverter plant, the others' PV is a fixed injection)")
    gen.add_argument("--meters", default="loads", metavar="RULE",
                     help="which buses get a load meter (default: every bus with a load)")
    gen.add_argument("--s-inverter-mva", type=float, default=None, metavar="S",
                     help="rating of every plant, MVA (default: the case's, else 0.5)")
    gen.add_argument("--irradiance", type=float, default=800.0, metavar="W_M2", help="constant irradiance")
    gen.add_argument("--duration", type=float, default=None, metavar="S",
                     help="sim seconds (default 10; simbench: 86400, a day)")
    gen.add_argument("--rtf", type=float, default=None, metavar="X",
                     help="real-time factor: written only when given (realtime: default 1; lockstep: a speed cap, "
                          "default none)")
    gen.add_argument("--pace", default="lockstep", metavar="PACE",
                     help="pace written into the scenario: lockstep (the default) or realtime")
    gen.add_argument("--telemetry-period", type=float, default=None, metavar="S",
                     help="telemetry period of every device (default 0.1 s: 10 Hz; simbench: the dispatch period)")
    gen.add_argument("--solver-period", type=float, default=None, metavar="S",
                     help="feeder power-flow period (default 0.1 s; simbench: the dispatch period)")
    gen.add_argument("--dispatch-period", type=float, default=None, metavar="S",
                     help="OPF period (default 0.25 s; simbench: 60 s)")
    gen.add_argument("--force", action="store_true", help="overwrite FILE.yaml if it exists")
    gen.set_defaults(func=run_generate)

    check = verbs.add_parser("check", help="validate a scenario and print what a run would start",
                             description="Validate a scenario file (or shipped name) and summarise it.")
    check.add_argument("scenario", metavar="SCENARIO")
    check.set_defaults(func=run_check)


def run_generate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pvq_nodes.core.scenario.generate import GenerateError, GenerateSpec, write_generated

    out = Path(args.out)
    if out.exists() and not args.force:
        raise CliError(f"{out} exists; pass --force to overwrite it")
    if args.case.startswith("simbench:"):
        return _run_generate_simbench(args, out)
    if args.start is not None:
        raise CliError("--start: only for simbench:CODE networks (their profiles have a calendar)")
    spec = GenerateSpec(network=args.case, plants=args.plants, meters=args.meters,
                        s_inverter_mva=args.s_inverter_mva, irradiance_w_m2=args.irradiance,
                        duration_s=_given(args.duration, 10.0), real_time_factor=args.rtf,
                        telemetry_period_s=_given(args.telemetry_period, 0.1),
                        solver_period_s=_given(args.solver_period, 0.1),
                        dispatch_period_s=_given(args.dispatch_period, 0.25), pace=args.pace,
                        devices_per_process=_given(args.devices_per_process, 25))
    try:
        path = write_generated(spec, out)
    except GenerateError as exc:
        raise CliError(str(exc)) from None
    return run_check(argparse.Namespace(scenario=str(path)))


def _given(value: float | None, default: float) -> float:
    return default if value is None else value


def _run_generate_simbench(args: argparse.Namespace, out) -> int:
    from pvq_nodes.core.scenario.from_simbench import (SIMBENCH_DEVICES_PER_PROCESS, SimbenchError, SimbenchSpec,
                                                       write_simbench_scenario)

    if args.start is None:
        raise CliError("--start: simbench:CODE needs the window's start in the profile year, e.g. "
                       "--start 2016-06-21T00:00")
    if args.meters != "loads":
        raise CliError("--meters: not for simbench:CODE (every bus with loads or generators gets a meter: only a "
                       "metered load follows its profile)")
    for option, value, default in (("--s-inverter-mva", args.s_inverter_mva, None), ("--rtf", args.rtf, None),
                                   ("--irradiance", args.irradiance, 800.0), ("--pace", args.pace, "lockstep")):
        if value != default:
            raise CliError(f"{option}: not for simbench:CODE (its ratings and profiles come from SimBench; pace is "
                           f"lock-step)")
    spec = SimbenchSpec(code=args.case[len("simbench:"):], start=args.start,
                        duration_s=_given(args.duration, 86400.0), dispatch_period_s=_given(args.dispatch_period, 60.0),
                        telemetry_period_s=args.telemetry_period, solver_period_s=args.solver_period,
                        devices_per_process=_given(args.devices_per_process, SIMBENCH_DEVICES_PER_PROCESS),
                        plants=args.plants)
    try:
        path = write_simbench_scenario(spec, out)
    except SimbenchError as exc:
        raise CliError(str(exc)) from None
    return run_check(argparse.Namespace(scenario=str(path)))


def run_check(args: argparse.Namespace) -> int:
    from pvq_nodes.core.scenario import ScenarioError, load_scenario, scenario_summary_text

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    print(scenario_summary_text(scenario))
    return 0
