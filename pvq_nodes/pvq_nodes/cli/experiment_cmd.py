"""``pvq experiment comm-loss|controllers|observability|attacks|faults``: what the grid pays when the SCADA links
fail, how controllers compare, and what less than perfect knowledge of the loads costs.

    pvq experiment comm-loss SCENARIO [--faults F1,F2] [--fallbacks M1,M2] [--local M1,M2 | --no-local]
                             [--out DIR] [--pace lockstep|realtime] [--rtf X] [--repeats N] [--domain-id N]
                             [--no-plots] [--dry-run]
    pvq experiment controllers SCENARIO [--controllers C1,C2] [--faults F1,F2] [--pace lockstep|realtime]
                               [--rtf X] [--out DIR] [--domain-id N] [--no-plots] [--dry-run]
    pvq experiment observability SCENARIO [--metering L1,L2] [--faults F1,F2] [--pace lockstep|realtime]
                                 [--rtf X] [--out DIR] [--domain-id N] [--no-plots] [--dry-run]
    pvq experiment faults      # the shipped fault presets

Each variant is a full run (:mod:`pvq_nodes.launch.experiment`, docs/comm-loss.md). Exit codes: 0 all runs
succeeded; 1 some run failed (it is still recorded); 2 bad usage, unknown preset or a variant that does not load
(nothing is started then).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable

from pvq_nodes.cli import CliError
from pvq_nodes.cli.run_cmd import pace_override

DEFAULT_FAULTS = "bus5_outage,loss30,dispatcher_restart,meter_outage"
DEFAULT_FALLBACKS = "hold,unity,volt_var"


def register(subparsers: argparse._SubParsersAction) -> None:
    exp = subparsers.add_parser("experiment", help="communication-loss and attack experiments",
                                description="Communication-loss and attack experiments over real DDS.")
    verbs = exp.add_subparsers(dest="verb", metavar="VERB", parser_class=type(exp))
    verbs.required = True
    comm = verbs.add_parser("comm-loss", help="a scenario under each fault and fallback, against the baselines",
                            description="Run SCENARIO for each (fault, fallback) combination and compare "
                                        "with the full-communication OPF, no support and local strategies.")
    comm.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or a YAML path")
    comm.add_argument("--faults", default=DEFAULT_FAULTS, metavar="F1,F2",
                      help=f"fault presets (default {DEFAULT_FAULTS})")
    comm.add_argument("--fallbacks", default=DEFAULT_FALLBACKS, metavar="M1,M2",
                      help=f"inverter fallbacks: hold, unity, volt_var, fixed_pf (default {DEFAULT_FALLBACKS})")
    comm.add_argument("--local", default="unity,volt_var", metavar="M1,M2",
                      help="local strategies run without a dispatcher (default unity,volt_var)")
    comm.add_argument("--no-local", action="store_true", help="skip the local strategies")
    comm.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="output folder (default runs/comm-loss-<scenario>-<YYYYmmdd-HHMMSS>)")
    comm.add_argument("--pace", default=None, metavar="PACE",
                      help="pace of every run: lockstep or realtime (default: the scenario's)")
    comm.add_argument("--rtf", type=float, default=None, metavar="X",
                      help="real-time factor of every run (in lockstep a speed cap only)")
    comm.add_argument("--repeats", type=int, default=1, metavar="N",
                      help="run every variant N times (fault seeds seed, seed+1, ...): means and 95%% "
                           "confidence intervals (default 1)")
    comm.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS_DOMAIN_ID of the runs")
    comm.add_argument("--no-plots", action="store_true", help="no PNG figures")
    comm.add_argument("--dry-run", action="store_true", help="validate every variant and list them; run nothing")
    comm.set_defaults(func=run_comm_loss)

    ctl = verbs.add_parser("controllers", help="a scenario dispatched by each controller, with and without faults",
                           description="Run SCENARIO once per controller (and per fault preset), in lock-step by "
                                       "default, and compare losses, voltage violation, utility Q, compute time "
                                       "per dispatch and commands sent (docs/controllers.md).")
    ctl.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or a YAML path")
    ctl.add_argument("--controllers", default="opf,lindistflow,unity,zero", metavar="C1,C2",
                     help="opf, lindistflow, unity, zero, volt_var (local), or package.module:Class plug-ins "
                          "(default opf,lindistflow,unity,zero)")
    ctl.add_argument("--faults", default="", metavar="F1,F2", help="fault presets, each run besides no fault")
    ctl.add_argument("--pace", default="lockstep", metavar="PACE", help="lockstep (default) or realtime")
    ctl.add_argument("--rtf", type=float, default=None, metavar="X", help="real-time factor (lockstep: a cap)")
    ctl.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="output folder (default runs/controllers-<scenario>-<YYYYmmdd-HHMMSS>)")
    ctl.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS_DOMAIN_ID of the runs")
    ctl.add_argument("--no-plots", action="store_true", help="no PNG figures")
    ctl.add_argument("--dry-run", action="store_true", help="validate every variant and list them; run nothing")
    ctl.set_defaults(func=run_controllers)

    obs = verbs.add_parser("observability", help="the dispatch with perfect knowledge, with the state estimator "
                                                 "at several metering levels, and with raw telemetry",
                           description="Run SCENARIO with every meter reaching SCADA (perfect), then at each "
                                       "metering level with the raw telemetry and with the state estimator (and "
                                       "under each fault preset also the estimator holding lost meters); compare "
                                       "losses against perfect, voltage violation and estimation error "
                                       "(docs/estimation.md).")
    obs.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or a YAML path")
    obs.add_argument("--metering", default="0,50", metavar="L1,L2",
                     help="shares of the meters that reach SCADA, percent, evenly spread; 0 or substation = the "
                          "substation's measurements only (default 0,50)")
    obs.add_argument("--faults", default="", metavar="F1,F2", help="fault presets, each run besides no fault")
    obs.add_argument("--pace", default="lockstep", metavar="PACE", help="lockstep (default) or realtime")
    obs.add_argument("--rtf", type=float, default=None, metavar="X", help="real-time factor (lockstep: a cap)")
    obs.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="output folder (default runs/observability-<scenario>-<YYYYmmdd-HHMMSS>)")
    obs.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS_DOMAIN_ID of the runs")
    obs.add_argument("--no-plots", action="store_true", help="no PNG figures")
    obs.add_argument("--dry-run", action="store_true", help="validate every variant and list them; run nothing")
    obs.set_defaults(func=run_observability)

    faults = verbs.add_parser("faults", help="list the shipped fault presets")
    faults.set_defaults(func=run_list_faults)

    from pvq_nodes.core.attacks import ATTACK_KINDS
    attacks = verbs.add_parser("attacks", help="a scenario under each attack, authenticated and not",
                               description="Run SCENARIO unattacked, then under each attack (one attacker "
                                           "process with no keys) with authentication on and off; report "
                                           "detection and effect. Attacks: " + ", ".join(ATTACK_KINDS) + ".")
    attacks.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or a YAML path")
    attacks.add_argument("--attacks", default=None, metavar="A1,A2", help="attacks to run (default: all)")
    attacks.add_argument("--from", dest="from_s", type=float, default=0.2, metavar="S",
                         help="run time at which each attack starts, s (default 0.2)")
    attacks.add_argument("--out", type=Path, default=None, metavar="DIR",
                         help="output folder (default runs/attacks-<scenario>-<YYYYmmdd-HHMMSS>)")
    attacks.add_argument("--rtf", type=float, default=None, metavar="X", help="real-time factor of every run")
    attacks.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS_DOMAIN_ID of the runs")
    attacks.add_argument("--no-plots", action="store_true", help="no PNG figure")
    attacks.add_argument("--dry-run", action="store_true", help="validate every variant and list them")
    attacks.set_defaults(func=run_attacks)


def run_list_faults(_args: argparse.Namespace) -> int:
    from pvq_nodes.core.scenario import fault_preset_description, shipped_fault_presets

    for name in sorted(shipped_fault_presets()):
        print(f"{name:20s} {fault_preset_description(name).strip()}")
    return 0


def run_comm_loss(args: argparse.Namespace) -> int:
    from pvq_nodes.launch.experiment import ExperimentError, plan_experiment, run_experiment
    from pvq_nodes.launch.plan import default_out_dir

    _check_run_options(args)
    if args.repeats < 1:
        raise CliError(f"--repeats {args.repeats}: must be at least 1")
    pace = pace_override(args.pace).get("pace")
    local = () if args.no_local else [p.strip() for p in args.local.split(",") if p.strip()]
    try:
        variants = plan_experiment(args.scenario, args.faults, args.fallbacks, local=local, rtf=args.rtf,
                                   repeats=args.repeats, pace=pace)
    except ExperimentError as exc:
        raise CliError(str(exc)) from None
    name = variants[0].scenario.name
    if args.dry_run:
        for v in variants:
            seed = "" if v.seed is None else f", seed {v.seed}"
            speed = (f"at rtf {v.scenario.real_time_factor:g}" if not v.scenario.lockstep else
                     f"lockstep, at most rtf {v.scenario.max_real_time_factor:g}" if v.scenario.max_real_time_factor
                     else "lockstep")
            print(f"{v.key:40s} {v.kind:9s} {v.scenario.duration_s:g} s {speed}{seed}")
        return 0
    out = args.out or default_out_dir(f"comm-loss-{name}")
    try:
        result = run_experiment(variants, out, scenario_name=name, domain_id=args.domain_id,
                                plots=not args.no_plots, stream=sys.stderr)
    except ExperimentError as exc:
        raise CliError(str(exc)) from None
    print(f"pvq experiment: wrote {result.out_dir / 'experiment.json'}", file=sys.stderr)
    if result.failed:
        print(f"pvq experiment: failed runs: {', '.join(result.failed)}", file=sys.stderr)
    return result.exit_code


def _check_run_options(args: argparse.Namespace) -> None:
    """``--rtf`` and ``--domain-id``, as every experiment takes them."""
    import math

    if args.rtf is not None and (not math.isfinite(args.rtf) or args.rtf <= 0):
        raise CliError(f"--rtf {args.rtf:g}: must be a positive number")
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise CliError(f"--domain-id {args.domain_id}: must be within 0..232")


def _plan_and_run(args: argparse.Namespace, plan: Callable[[], list], run_all: Callable[..., tuple],
                  line: Callable[[Any], str], prefix: str) -> int:
    """Plan the variants (``plan()``), list them (``--dry-run``: ``line(variant)`` each) or run them all
    (``run_all`` returns ``(exit code, folder, records)``) into ``--out`` or ``runs/<prefix>-<scenario>-...``."""
    from pvq_nodes.launch.experiment import ExperimentError
    from pvq_nodes.launch.plan import default_out_dir

    _check_run_options(args)
    try:
        variants = plan()
    except ExperimentError as exc:
        raise CliError(str(exc)) from None
    name = variants[0].scenario.name
    if args.dry_run:
        for v in variants:
            print(line(v))
        return 0
    out = args.out or default_out_dir(f"{prefix}-{name}")
    try:
        code, folder, _records = run_all(variants, out, scenario_name=name, domain_id=args.domain_id,
                                         plots=not args.no_plots, stream=sys.stderr)
    except ExperimentError as exc:
        raise CliError(str(exc)) from None
    print(f"pvq experiment: wrote {folder / 'experiment.json'}", file=sys.stderr)
    return code


def run_controllers(args: argparse.Namespace) -> int:
    from pvq_nodes.launch.controller_experiment import plan_controllers, run_controllers as run_all

    pace = pace_override(args.pace).get("pace")
    return _plan_and_run(
        args, lambda: plan_controllers(args.scenario, args.controllers, args.faults, pace=pace, rtf=args.rtf),
        run_all, lambda v: f"{v.key:48s} {v.scenario.dispatch.mode.value:9s} {v.scenario.duration_s:g} s "
                           f"{v.scenario.pace.value}", "controllers")


def run_observability(args: argparse.Namespace) -> int:
    from pvq_nodes.launch.observability_experiment import plan_observability, run_observability as run_all

    def line(v: Any) -> str:
        est = v.scenario.estimation
        return (f"{v.key:32s} meters {len(v.scenario.dispatch.monitored_loads):4d}  estimation {est.mode:4s} "
                f"{est.lost_meter if est.enabled else ''}")

    pace = pace_override(args.pace).get("pace")
    return _plan_and_run(
        args, lambda: plan_observability(args.scenario, args.metering, args.faults, pace=pace, rtf=args.rtf),
        run_all, line, "observability")


def run_attacks(args: argparse.Namespace) -> int:
    from pvq_nodes.launch.attack_experiment import plan_attacks, run_attack_experiment
    from pvq_nodes.launch.experiment import ExperimentError
    from pvq_nodes.launch.plan import default_out_dir

    _check_run_options(args)
    try:
        variants = plan_attacks(args.scenario, args.attacks, from_s=args.from_s, rtf=args.rtf)
    except ExperimentError as exc:
        raise CliError(str(exc)) from None
    name = variants[0].scenario.name
    if args.dry_run:
        for v in variants:
            what = "no attack" if v.attack is None else f"{v.attack['kind']} on {v.attack['target'] or '-'} from " \
                                                        f"{v.attack['from_s']:g} s"
            print(f"{v.key:32s} authentication {'on ' if v.authenticated else 'off'}  {what}")
        return 0
    out = args.out or default_out_dir(f"attacks-{name}")
    try:
        code, _doc = run_attack_experiment(variants, out, scenario_name=name, domain_id=args.domain_id,
                                           plots=not args.no_plots, stream=sys.stderr)
    except ExperimentError as exc:
        raise CliError(str(exc)) from None
    print(f"pvq experiment: wrote {Path(out).resolve() / 'experiment.json'}", file=sys.stderr)
    return code
