"""``pvq run``: one scenario run over real DDS, every node in its own process, then the report.

    pvq run SCENARIO [--pace lockstep|realtime] [--faults PRESET] [--set KEY=VALUE]... [--rtf X] [--out DIR]
                     [--domain-id N] [--keys FILE] [--no-plots] [--dry-run]

SCENARIO is a shipped scenario name or a YAML path, validated before anything starts; ``--faults`` replaces its
``faults`` with a shipped preset's, ``--set`` sets any dotted scenario key (applied last). In lockstep ``--rtf``
only caps the speed (docs/scenario.md, "Pace"). Exit codes: 0 success;
1 a node died or the run failed (the message names the node and quotes its log); 2 bad usage or scenario;
130/143 interrupted by SIGINT/SIGTERM (the nodes are stopped, the bag is closed). A run that ended well
prints ``result: ok`` or ``result: degraded`` (it fell behind real time; the reasons follow, one a line) on
stdout and exits 0 either way (docs/realtime-health.md). The run folder and the authentication of a run:
README.md and docs/launcher.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from pvq_nodes.cli import CliError
from pvq_nodes.cli.hmi_cmd import listen_address
from pvq_nodes.process.contract import DOMAIN_ID_MAX


def register(subparsers: argparse._SubParsersAction) -> None:
    run = subparsers.add_parser(
        "run", help="run a scenario: every node in its own process, recorded to a bag, summarised",
        description="Run a scenario over real DDS (every node in its own process), record every topic to an "
                    "MCAP bag and write summary.json, summary.txt and figures like thesis 5.1-5.12.")
    run.add_argument("scenario", metavar="SCENARIO",
                     help="shipped scenario name (constant_q, irradiance_ramp, variable_load, objective) or a path")
    run.add_argument("--pace", default=None, metavar="PACE",
                     help="lockstep (the clock steps when every node has finished the step, as fast as the CPUs "
                          "allow: results independent of host load and rtf) or realtime (paced by the wall clock); "
                          "default: the scenario's")
    run.add_argument("--faults", default=None, metavar="PRESET",
                     help="replace the scenario's faults with a fault preset (`pvq experiment faults` lists them)")
    run.add_argument("--weather", default=None, metavar="tmy:FILE[:MM-DD[:HOUR]]",
                     help="every plant's irradiance and temperature from a day of a TMY3 file (pvlib ships "
                          "723170TYA.CSV, Greensboro NC), from HOUR local time (default 06-21, hour 0)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set_values",
                     help="set a dotted scenario key, e.g. dispatch.mode=zero or plants[0].model=detailed "
                          "(VALUE is YAML; repeatable; applied last)")
    run.add_argument("--rtf", type=float, default=None, metavar="X",
                     help="real-time factor: sim seconds per wall second (default: the scenario's); in lockstep "
                          "a speed cap only")
    run.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="output folder (default runs/<scenario>-<YYYYmmdd-HHMMSS>)")
    run.add_argument("--domain-id", type=int, default=None, metavar="N",
                     help="ROS_DOMAIN_ID of the run (default: derived from the pid, within 100..200, one no "
                          "other run on this host leases)")
    run.add_argument("--keys", default=None, metavar="FILE",
                     help="keystore of authenticated commands (overrides the scenario's security.keystore; "
                          "make one with `pvq keys create SCENARIO --out FILE`; default: the scenario's, else one "
                          "made for the run in its output folder)")
    run.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    run.add_argument("--hmi", type=listen_address, default=None, metavar="[HOST:]PORT",
                     help="serve the web HMI of this run there while it runs (e.g. 8080: http://127.0.0.1:8080/)")
    run.add_argument("--foxglove", type=listen_address, default=None, metavar="[HOST:]PORT",
                     help="serve the run's topics to Foxglove there while it runs (e.g. 8765)")
    run.add_argument("--dry-run", action="store_true",
                     help="validate the scenario and show the processes that would run; start nothing")
    run.set_defaults(func=run_command)


def weather_override(value: str) -> dict[str, object]:
    """The ``weather`` section of ``--weather tmy:FILE[:MM-DD[:HOUR]]``.

    :raises CliError: another source than ``tmy:``, or a bad hour."""
    kind, _, rest = value.partition(":")
    if kind != "tmy" or not rest:
        raise CliError(f"--weather {value!r}: must be tmy:FILE[:MM-DD[:HOUR]], e.g. tmy:723170TYA.CSV:06-21:10")
    parts = rest.split(":")
    section: dict[str, object] = {"tmy": parts[0]}
    if len(parts) > 1 and parts[1]:
        section["day"] = parts[1]
    if len(parts) > 2:
        try:
            section["from_hour"] = float(parts[2])
        except ValueError:
            raise CliError(f"--weather {value!r}: HOUR {parts[2]!r} is not a number") from None
    if len(parts) > 3:
        raise CliError(f"--weather {value!r}: must be tmy:FILE[:MM-DD[:HOUR]]")
    return section


def pace_override(value: str | None, option: str = "--pace") -> dict[str, str]:
    """``{"pace": value}`` for a ``--pace`` option (``{}`` when not given).

    :raises CliError: a value that is not a pace, listing the two."""
    from pvq_nodes.core.scenario import PACES

    if value is None:
        return {}
    if value not in PACES:
        raise CliError(f"{option} {value!r}: must be one of {', '.join(PACES)}")
    return {"pace": value}


def set_overrides(items: list[str]) -> dict[str, object]:
    """``--set KEY=VALUE`` options as overrides, VALUE read as YAML in the scenario dialect (``1e-3`` a number).

    :raises CliError: an item without ``=`` or with an empty key, or a VALUE that is not YAML."""
    import yaml

    from pvq_nodes.core.scenario.yaml_dialect import ScenarioLoader

    overrides: dict[str, object] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise CliError(f"--set {item!r}: must be KEY=VALUE, e.g. --set dispatch.mode=zero")
        try:
            value = yaml.load(text, Loader=ScenarioLoader)  # noqa: S506 - ScenarioLoader is a SafeLoader
        except yaml.YAMLError as exc:
            raise CliError(f"--set {item!r}: VALUE is not YAML: {' '.join(str(exc).split())}") from None
        overrides[key.strip()] = value
    return overrides


def _load(args: argparse.Namespace):
    from pvq_nodes.core.scenario import (ScenarioError, fault_preset_min_duration_s, load_fault_preset,
                                         load_scenario)

    # (getattr: callers such as the tests build the namespace with only the options they use)
    faults, pace, set_values = (getattr(args, "faults", None), getattr(args, "pace", None),
                                getattr(args, "set_values", None) or [])
    overrides: dict[str, object] = {}
    if faults is not None:
        try:
            overrides["faults"] = load_fault_preset(faults)
            min_duration_s = fault_preset_min_duration_s(faults)
        except ScenarioError as exc:
            raise CliError(f"--faults {faults}: {exc}") from None
        try:
            if min_duration_s is not None and min_duration_s > load_scenario(args.scenario).duration_s:
                overrides["duration_s"] = min_duration_s   # as the experiments do: the faults' recovery fits
        except ScenarioError as exc:
            raise CliError(str(exc)) from None
    overrides.update(pace_override(pace))
    weather = getattr(args, "weather", None)
    if weather is not None:
        overrides["weather"] = weather_override(weather)
    if args.rtf is not None:
        if not math.isfinite(args.rtf) or args.rtf <= 0:
            raise CliError(f"--rtf {args.rtf:g}: must be a positive number of sim seconds per wall second")
        overrides["real_time_factor"] = float(args.rtf)
    if args.domain_id is not None and not 0 <= args.domain_id <= DOMAIN_ID_MAX:
        raise CliError(f"--domain-id {args.domain_id}: must be within 0..{DOMAIN_ID_MAX}")
    if args.keys is not None:
        if not args.keys.strip():
            raise CliError("--keys: give the keystore file (made by `pvq keys create SCENARIO --out FILE`)")
        overrides["security.keystore"] = str(Path(args.keys).expanduser().resolve())
        overrides["security.authenticate"] = True
    overrides.update(set_overrides(set_values))
    try:
        return load_scenario(args.scenario, overrides=overrides or None)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None


def run_command(args: argparse.Namespace) -> int:
    from pvq_nodes.launch.capacity import plan_capacity
    from pvq_nodes.launch.execution import OBJECTIVE_SCENARIO, run_objective, run_scenario
    from pvq_nodes.launch.plan import RunError, check_pace, default_out_dir, plan_run
    from pvq_nodes.launch.supervisor import default_domain_id
    from pvq_nodes.launch.viewers import viewer_commands, viewers

    scenario = _load(args)
    try:
        check_pace(scenario)            # before the dry run's text: a refused run shows no plan
    except RunError as exc:
        raise CliError(str(exc)) from None
    out_dir = args.out if args.out is not None else default_out_dir(scenario.name)
    domain_id = default_domain_id() if args.domain_id is None else args.domain_id
    comparison = scenario.name == OBJECTIVE_SCENARIO

    if args.dry_run:
        from pvq_nodes.core.scenario import scenario_summary_text
        print(scenario_summary_text(scenario))
        print()
        runs = ("with_support", "without_support") if comparison else ("",)
        for sub in runs:
            try:
                plan = plan_run(scenario, Path(out_dir) / sub, domain_id=domain_id)
            except RunError as exc:
                raise CliError(str(exc)) from None
            print(f"output    {plan.out_dir}" + (f"  ({sub.replace('_', ' ')})" if sub else ""))
            security = plan.scenario.security
            if security.enabled and security.per_run:
                print(f"keys      {security.keystore} (made for this run at its start, mode 600)")
        print(f"domain    ROS_DOMAIN_ID={plan.domain_id}, "
              f"ROS_AUTOMATIC_DISCOVERY_RANGE={plan.env['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
        print(f"clock     waits for {plan.expected_subscribers} /clock subscriptions")
        print(f"pace      {_pace_line(plan)}")
        if plan.test_hosts is not None:
            from pvq_nodes.launch.netns import netns_unavailable_reason
            reason = netns_unavailable_reason()
            print(f"hosts     {', '.join(plan.hosts)}: a network namespace each (pvq-<tag>-<k>, FASTDDS_BUILTIN_"
                  f"TRANSPORTS=UDPv4); " + ("available here" if reason is None else f"NOT available: {reason}"))
        if scenario.processes.cpu_latency_us is not None:
            print(f"cpu       latency limit {scenario.processes.cpu_latency_us} us held for the run "
                  f"(processes.cpu_latency_us, /dev/cpu_dma_latency)")
        print("processes (start order):")
        for line in plan.command_lines():
            print(f"  {line}")
        load, warnings = plan_capacity(plan)
        print(f"load      {load}")
        for warning in warnings:
            print(f"warning   the run may fall behind real time: {warning}")
        return 0

    try:
        _, warnings = plan_capacity(plan_run(scenario, Path(out_dir), domain_id=domain_id))
        for warning in warnings:
            print(f"pvq run: warning: the run may fall behind real time: {warning}", file=sys.stderr)
        shown = viewer_commands(scenario, hmi=getattr(args, "hmi", None), foxglove=getattr(args, "foxglove", None))
        with viewers(shown, domain_id):
            if comparison:
                result = run_objective(scenario, out_dir, domain_id=domain_id, plots=not args.no_plots)
            else:
                result = run_scenario(scenario, out_dir, domain_id=domain_id, plots=not args.no_plots)
    except RunError as exc:
        raise CliError(str(exc)) from None
    if result.ok:
        summary = result.summary or {}
        lines = [f"pvq run: {scenario.name} done in {result.wall_time_s:.1f} s wall -> {result.out_dir}"]
        if comparison:
            lines.append(f"  utility Q (second half): {_fmt(summary.get('utility_q_mvar_without_support'))} Mvar "
                         f"without support, {_fmt(summary.get('utility_q_mvar_with_support'))} Mvar with "
                         f"support, difference {_fmt(summary.get('utility_q_mvar_difference'))} Mvar")
        else:
            q = summary.get("utility_q_mvar") or {}
            lines.append(f"  losses {_fmt(summary.get('energy_losses_kwh'), '.6f')} kWh, utility Q mean "
                         f"{_fmt(q.get('mean'))} Mvar, V {_fmt(summary.get('v_min_pu'))}.."
                         f"{_fmt(summary.get('v_max_pu'))} pu, "
                         + (f"{summary['agents']['dispatches']} dispatches by the agents" if summary.get("agents")
                            else f"{len(summary.get('dispatches') or [])} dispatches"))
        lines.append(f"  {result.out_dir / 'summary.txt'}")
        if getattr(args, "hmi", None) is not None and not comparison:
            lines.append(f"  replay it in the HMI: pvq hmi --bag {result.out_dir}")
        print("\n".join(lines), file=sys.stderr)
        # the verdict on stdout, for scripts: the first line is "result: ok" or "result: degraded"
        print(f"result: {summary.get('result') or 'ok'}")
        for reason in result.degraded_reasons:
            print(f"  degraded: {reason}")
    return result.exit_code


def _pace_line(plan) -> str:
    """The dry run's ``pace`` line: the pace, and in lockstep what the clock waits for and its speed cap."""
    from pvq_nodes.launch.node_params import LOCKSTEP_OBSERVERS, lockstep_members

    scenario = plan.scenario
    if not scenario.lockstep:
        return f"realtime: /clock paced by the wall clock at rtf {scenario.real_time_factor:g}"
    cap = scenario.max_real_time_factor
    return (f"lockstep: each step waits for {lockstep_members(scenario)} stepped nodes and "
            f"{LOCKSTEP_OBSERVERS} observer (the recorder); "
            + ("as fast as the CPUs allow" if cap <= 0 else f"at most rtf {cap:g}"))


def _fmt(value, spec: str = ".4f") -> str:
    return "-" if value is None else format(value, spec)
