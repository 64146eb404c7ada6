"""The parameter contract between the launcher and the node processes: the parameters of every node of a
scenario's run, and the ROS 2 params file they are written to and read back from.

The file is one ``{node: {ros__parameters: ...}}`` YAML document in the scenario dialect; string values are
written double-quoted (so that rcl never reads ``"1e3"`` as a number), floats keep a decimal point, and the
JSON parameters (:data:`JSON_PARAMETERS`) are written single-quoted. Every node gets the run's ``pace`` and
``physics_domain_id``; in lockstep no wall-time supervision (docs/scenario.md, "The params file"). ROS-free, like
the core it reads.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from pvq_nodes.core.auth import controller_device
from pvq_nodes.core.faults import LinkFaultTable, LinkImpairment
from pvq_nodes.core.names import (NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK,
                                  NODE_STATE_ESTIMATOR, NODE_AGENT_SUBSTATION, agent_node_name, inverter_node_name,
                                  meter_node_name)
from pvq_nodes.core.profiles import profile_points
from pvq_nodes.core.scenario import DispatchMode, Scenario
from pvq_nodes.core.scenario.yaml_dialect import EXP_FLOAT_RE, ScenarioLoader
from pvq_nodes.core.volt_var_curve import curve_receivers
from pvq_nodes.process.contract import physics_domain_id
from pvq_nodes.ros import topics

__all__ = ["JSON_PARAMETERS", "LOCKSTEP_OBSERVERS", "SAME_DOMAIN", "WALL_TIME_PARAMETERS", "lockstep_members",
           "node_parameters", "read_params_file", "write_params_file"]

#: ``physics_domain_id`` of a node not started by the launcher: the physics plane on the SCADA domain itself.
SAME_DOMAIN = -1
#: The lock-step observers: the recorder, which the clock waits for without granting it steps.
LOCKSTEP_OBSERVERS = 1
#: Wall-time supervision parameters (QoS deadlines and liveliness leases), by node kind: 0 (= none) in
#: lockstep, where wall time says nothing about a link.
WALL_TIME_PARAMETERS = {"inverter": ("command_deadline_s", "liveliness_lease_s"),
                        "meter": ("liveliness_lease_s",),
                        "dispatcher": ("telemetry_deadline_s", "liveliness_lease_s")}


class _Quoted(str):
    """A string value written double-quoted, so that rcl never reads ``"1e3"`` or ``"nan"`` as a number."""


class _JsonText(str):
    """A JSON string parameter, written single-quoted (its double quotes need no escaping)."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes :class:`_Quoted` values and knows the same floats as :class:`ScenarioLoader`."""


_Dumper.add_implicit_resolver("tag:yaml.org,2002:float", EXP_FLOAT_RE, list("-+0123456789"))
_Dumper.add_representer(_Quoted, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", str(s), style='"'))
_Dumper.add_representer(_JsonText, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", str(s), style="'"))
_Dumper.add_representer(tuple, lambda d, t: d.represent_list(list(t)))


def lockstep_members(scenario: Scenario) -> int:
    """The stepped ROS nodes of a lock-step run, whose acknowledgement the clock waits for at every step: every
    inverter and meter (one per ROS node, grouped in processes or not), the feeder solver, the state estimator
    when there is one, the dispatcher when the dispatch mode runs one, and in mode distributed every agent (the
    plants' and the substation's)."""
    return (len(scenario.plants) + len(scenario.loads) + 1 + (1 if scenario.dispatch.runs_dispatcher else 0)
            + (1 if scenario.estimation.enabled else 0)
            + (len(scenario.plants) + 1 if scenario.dispatch.distributed else 0))


def node_parameters(scenario: Scenario, *, output_dir: str | os.PathLike[str] | None = None,
                    domain_id: int | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """The parameters of every node of a run: ``{node_name: {"ros__parameters": {...}}}``, in the order of
    :attr:`Scenario.node_names` (docs/architecture.md "Node parameters"; the rules are in docs/scenario.md).

    Doubles are floats, integers ints, lists have one element type; an empty list is left out (rcl cannot type
    ``[]``), and so are ``link_faults`` of a node without impairments and the authentication parameters of a
    run without a keystore. QoS deadlines are given in wall time (the scenario's sim time / real-time factor);
    in lockstep every wall-time supervision parameter (:data:`WALL_TIME_PARAMETERS`) is 0 and the clock gets
    ``lockstep_members``, ``lockstep_observers`` and ``max_real_time_factor``.

    :param output_dir: the bag folder the recorder creates (made absolute); left out when None.
    :param domain_id: the run's (SCADA) ROS_DOMAIN_ID: every node's ``physics_domain_id`` is its physics plane's
        (:func:`~pvq_nodes.process.contract.physics_domain_id`); None = :data:`SAME_DOMAIN`.
    """
    lockstep = scenario.lockstep
    common = {"use_sim_time": True, "pace": scenario.pace.value,
              "physics_domain_id": SAME_DOMAIN if domain_id is None else physics_domain_id(domain_id)}
    rtf = float(scenario.real_time_factor)
    network = str(scenario.network_path)
    plant_buses = [int(p.bus) for p in scenario.plants]
    plant_ratings = [float(p.s_rating_mva) for p in scenario.plants]
    meter_buses = [int(ld.bus) for ld in scenario.loads]
    security = scenario.security
    auth: dict[str, Any] = {}
    if security.authenticate and security.keystore is not None:
        auth = {"keystore": str(security.keystore), "require_auth": bool(security.require_auth)}
        if security.session:
            auth["auth_session"] = str(security.session)

    # dispatch.mode external: the devices take commands from the user's node, signed with its key
    external = scenario.dispatch.external
    commander: dict[str, Any] = {"command_writer": external} if external else {}
    if external and auth:
        commander["command_key"] = controller_device(external)
    params: dict[str, dict[str, Any]] = {}
    params[NODE_SCENARIO_CLOCK] = {**common, "duration_s": float(scenario.duration_s),
                                   "real_time_factor": float(scenario.real_time_factor),
                                   "clock_step_s": float(scenario.clock_step_s), **auth}
    if lockstep:
        params[NODE_SCENARIO_CLOCK].update({"lockstep_members": lockstep_members(scenario),
                                            "lockstep_observers": LOCKSTEP_OBSERVERS,
                                            "max_real_time_factor": scenario.max_real_time_factor})
    if scenario.dispatch.distributed:  # the substation's agent sends the setpoint, with the substation's key
        commander = {"command_writer": NODE_AGENT_SUBSTATION}
    solver = {**common, "network": network, "solve_period_s": float(scenario.solver_period_s),
              "plant_buses": plant_buses, "meter_buses": meter_buses, "plant_s_rating_mva": plant_ratings,
              "v_substation_pu": float(scenario.v_substation_pu), "real_time_factor": rtf, **auth, **commander}
    _add_link_faults(solver, scenario.link_faults_for(NODE_FEEDER_SOLVER))
    params[NODE_FEEDER_SOLVER] = solver
    dispatch = scenario.dispatch
    # estimation.noise_at: devices: each plant and meter draws its own measurement error (docs/estimation.md)
    noise = ({"measurement_noise": _json(scenario.estimation.to_dict())}
             if scenario.estimation.devices_add_noise else {})
    for plant in scenario.plants:
        irr_t, irr_v = profile_points(plant.irradiance_w_m2)
        tmp_t, tmp_v = profile_points(plant.temperature_c)
        fallback = plant.fallback
        inverter = {**common, "bus": int(plant.bus), "s_rating_mva": float(plant.s_rating_mva),
                    "p_rated_mw": float(plant.p_rated_mw), "model": plant.model.value,
                    "response_time_s": float(plant.response_time_s),
                    "telemetry_period_s": float(scenario.telemetry_period_s),
                    "irradiance_t_s": irr_t, "irradiance_w_m2": irr_v,
                    "temperature_t_s": tmp_t, "temperature_c": tmp_v,
                    **_p_available(plant),
                    "fallback_mode": str(fallback.mode),
                    "reversion_timeout_s": float(fallback.reversion_timeout_s),
                    "ramp_time_s": float(fallback.ramp_time_s),
                    "fallback_power_factor": float(fallback.power_factor),
                    "fallback_pf_absorbing": bool(fallback.pf_absorbing),
                    "volt_var_v_pu": [float(v) for v in fallback.volt_var_v_pu],
                    "volt_var_q_pct": [float(q) for q in fallback.volt_var_q_pct],
                    "start_in_fallback": bool(fallback.start_in_fallback),
                    "command_deadline_s": float(plant.command_deadline_s) / rtf,
                    "liveliness_lease_s": float(plant.liveliness_lease_s),
                    "real_time_factor": rtf, **auth, **commander, **noise}
        if dispatch.distributed:       # commanded by its agent, with its own key
            inverter["command_writer"] = agent_node_name(plant.bus)
        _add_link_faults(inverter, scenario.link_faults_for(plant.node_name))
        _zero_wall_time(inverter, "inverter", lockstep)
        params[plant.node_name] = inverter
    for load in scenario.loads:
        meter: dict[str, Any] = {**common, "bus": int(load.bus),
                                 "telemetry_period_s": float(scenario.telemetry_period_s),
                                 "liveliness_lease_s": float(scenario.liveliness_lease_s),
                                 "real_time_factor": rtf, **auth, **noise}
        if load.telemetry_period_s is not None:     # it reports to SCADA less often than the base period
            meter["report_period_s"] = float(load.telemetry_period_s)
        if load.p_profile is not None and load.q_profile is not None:
            # no breakers, a profile (docs/architecture.md "loads"): the meter follows it
            p_t, p_v = profile_points(load.p_profile)
            q_t, q_v = profile_points(load.q_profile)
            meter.update({"p_mw": p_v[0], "q_mvar": q_v[0], "profile_p_t_s": p_t, "profile_p_mw": p_v,
                          "profile_q_t_s": q_t, "profile_q_mvar": q_v})
        elif load.from_case:
            # no breakers: the meter's constant-load mode, given the case-file load directly
            meter.update({"p_mw": float(load.constant_p_mw), "q_mvar": float(load.constant_q_mvar)})
        else:
            meter.update({"breaker_names": [b.breaker for b in load.branches],
                          "breaker_p_mw": [float(b.p_mw) for b in load.branches],
                          "breaker_q_mvar": [float(b.q_mvar) for b in load.branches],
                          "breaker_closed": [bool(b.closed) for b in load.branches],
                          "schedule_at_s": [float(op.at_s) for op in load.schedule],
                          "schedule_breaker": [op.breaker for op in load.schedule],
                          "schedule_action": [op.action.value for op in load.schedule],
                          "breaker_interlocks": [",".join(group) for group in load.interlocks]})
        allowed = security.operators_of(load.bus) if auth else None
        if allowed is not None:         # security.operators: only these may operate this meter's breakers
            meter.update({"restrict_operators": True, "breaker_operators": allowed})
        _zero_wall_time(meter, "meter", lockstep)
        params[load.node_name] = meter
    estimation = scenario.estimation
    slow_meters = _meter_allowance(scenario, dispatch.monitored_loads)    # the dispatcher's and the estimator's
    if estimation.enabled:            # docs/estimation.md: the meters reaching SCADA are the monitored loads
        estimator = {**common, "network": network, "plant_buses": list(plant_buses),
                     "plant_s_rating_mva": list(plant_ratings),
                     "metered_loads": [int(b) for b in dispatch.monitored_loads],
                     "period_s": float(dispatch.period_s), "first_at_s": float(dispatch.first_at_s),
                     "staleness_limit_s": float(dispatch.staleness_limit_s), "estimation": _json(estimation.to_dict()),
                     "meter_lost_after_s": float(dispatch.telemetry_deadline_s),   # sim s: LINK_LOST's criterion
                     # real time: ahead of the tick by a clock step at least (its timer fires on clock samples)
                     "estimate_lead_s": max(float(estimation.lead_s), float(scenario.clock_step_s)),
                     # real time: an estimate's search for bad data stops after a dispatch period (wall s)
                     "bad_data_budget_s": 0.0 if lockstep else float(dispatch.period_s) / rtf,
                     **slow_meters, **auth}
        pseudo = [_pseudo_entry(ld) for ld in scenario.loads if ld.pseudo is not None]
        if pseudo:
            estimator["pseudo_profiles"] = _json(pseudo)
        _add_link_faults(estimator, scenario.link_faults_for(NODE_STATE_ESTIMATOR))
        params[NODE_STATE_ESTIMATOR] = estimator
    if dispatch.runs_dispatcher:
        dispatcher = {**common, "network": network, "enabled": bool(dispatch.enabled),
                      "q_support": bool(dispatch.q_support),
                      "period_s": float(dispatch.period_s), "first_at_s": float(dispatch.first_at_s),
                      "plant_buses": list(plant_buses), "plant_s_rating_mva": list(plant_ratings),
                      "monitored_loads": [int(b) for b in dispatch.monitored_loads],
                      "command_valid_for_s": float(dispatch.command_valid_for_s),
                      "staleness_limit_s": float(dispatch.staleness_limit_s),
                      "telemetry_deadline_s": float(dispatch.telemetry_deadline_s) / rtf,
                      "read_telemetry_at_tick": dispatch.read_telemetry == "at_tick",
                      "dead_plant_ceases": dispatch.dead_plant == "cease_to_energise",
                      "liveliness_lease_s": float(scenario.liveliness_lease_s),
                      "real_time_factor": rtf,
                      "plant_fallbacks": _json([p.fallback.to_dict() for p in scenario.plants]),
                      **slow_meters,
                      **({"use_estimate": True} if estimation.enabled else {}), **auth}
        if dispatch.controller:        # mode plugin (docs/controllers.md)
            dispatcher.update({"controller": dispatch.controller, "controller_options": dispatch.options_json,
                               "controller_path": dispatch.controller_path})
        _add_link_faults(dispatcher, scenario.link_faults_for(NODE_OPF_DISPATCHER))
        covert = [LinkImpairment.from_dict(d) for d in (a.covert_delay() for a in scenario.attacks) if d]
        if covert:                     # a delay attack's man in the middle (docs/security.md, "Attacks")
            dispatcher["covert_link_faults"] = _json(LinkFaultTable(links=tuple(covert)).to_dict())
        _zero_wall_time(dispatcher, "dispatcher", lockstep)
        params[NODE_OPF_DISPATCHER] = dispatcher
    if dispatch.distributed:           # docs/controllers.md, "The distributed controller"
        for plant in scenario.plants:
            agent = {**common, "network": network, "bus": int(plant.bus), "plant_buses": list(plant_buses),
                     "plant_s_rating_mva": list(plant_ratings),
                     "monitored_loads": [int(b) for b in dispatch.monitored_loads],
                     "period_s": float(dispatch.period_s), "first_at_s": float(dispatch.first_at_s),
                     "command_valid_for_s": float(dispatch.command_valid_for_s),
                     "staleness_limit_s": float(dispatch.staleness_limit_s), "options": dispatch.options_json,
                     "liveliness_lease_s": float(scenario.liveliness_lease_s), "real_time_factor": rtf, **auth}
            _add_link_faults(agent, scenario.link_faults_for(agent_node_name(plant.bus)))
            params[agent_node_name(plant.bus)] = agent
        substation = {key: value for key, value in agent.items()
                      if key not in ("bus", "monitored_loads", "staleness_limit_s", "link_faults")}
        _add_link_faults(substation, scenario.link_faults_for(NODE_AGENT_SUBSTATION))
        params[NODE_AGENT_SUBSTATION] = substation
    recorder: dict[str, Any] = {**common, "expect_topics": recorded_topics(scenario),
                                "expect_injection_writers": injection_writers(scenario)}
    if scenario.bag_log_time != "receive":          # report.bag_log_time (the recorder's default: receive)
        recorder["log_time"] = scenario.bag_log_time
    if output_dir is not None:
        recorder["output_dir"] = str(Path(os.fspath(output_dir)).expanduser().resolve())
    params[NODE_RECORDER] = recorder

    for node in params.values():
        for key in [k for k, v in node.items() if isinstance(v, list) and not v]:
            del node[key]
    return {name: {"ros__parameters": values} for name, values in params.items()}


#: String parameters that hold JSON (written single-quoted: no escapes, and never folded, as they hold no spaces).
JSON_PARAMETERS = ("link_faults", "plant_fallbacks")


def device_processes(scenario: Scenario, devices: Sequence[str]) -> tuple[list[list[str]], list[str]]:
    """The device nodes ``devices`` (in the order the launcher starts them) by process: the groups
    (``processes.mode: grouped``, :meth:`~pvq_nodes.core.scenario.model.ProcessLayout.groups`) and the devices that
    keep a process of their own (every device when not grouped; a device on a test host of its own,
    ``faults.network.hosts``, always). The one rule the launcher's plan and :func:`injection_writers` share."""
    if not scenario.processes.grouped:
        return [], list(devices)
    hosts = set(scenario.network_faults.hosts)
    return (scenario.processes.groups([d for d in devices if d not in hosts]),
            [d for d in devices if d in hosts])


def injection_writers(scenario: Scenario) -> int:
    """How many processes write ``/physics/injections``: one per device process (:func:`device_processes`)."""
    devices = [inverter_node_name(p.bus) for p in scenario.plants] + [meter_node_name(m.bus) for m in scenario.loads]
    groups, alone = device_processes(scenario, devices)
    return len(groups) + len(alone)


def recorded_topics(scenario: Scenario) -> list[str]:
    """The topics whose publishers start before the clock, which the recorder must record from t = 0: the grid
    state, the security events, the devices' physical injections, each device's telemetry, the commands,
    setpoint and status (in mode local nobody publishes the dispatcher's; in mode external the controller
    publishes the commands, and a setpoint only if it sends one: the recorder takes that when it appears), and
    in mode plugin the Volt-VAR curves of the plants whose fallback is ``volt_var``."""
    local = not scenario.dispatch.commanded
    recorded = [topics.GRID_STATE, topics.SECURITY_EVENTS]
    recorded += [topics.SUBSTATION_SETPOINT, topics.DISPATCHER_STATUS] if scenario.dispatch.runs_dispatcher else []
    recorded += [topics.SUBSTATION_SETPOINT] if scenario.dispatch.distributed else []
    recorded += [topics.PHYSICS_INJECTIONS] if scenario.plants or scenario.loads else []
    for plant in scenario.plants:
        recorded += [topics.inverter_telemetry(plant.bus)]
        recorded += [] if local else [topics.inverter_command(plant.bus)]
    for load in scenario.loads:
        recorded += [topics.meter_telemetry(load.bus)]
    if scenario.estimation.enabled:
        recorded.append(topics.ESTIMATOR_STATE)
    if scenario.dispatch.distributed:
        recorded += [topics.agent_exchange(p.bus) for p in scenario.plants]
    if scenario.dispatch.mode is DispatchMode.PLUGIN and scenario.dispatch.enabled:
        recorded += [topics.inverter_volt_var_curve(bus)
                     for bus in curve_receivers((p.bus, p.fallback) for p in scenario.plants)]
    return recorded


def _json(value: Any) -> str:
    """Compact JSON (no spaces), the form of the JSON string parameters."""
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def _pseudo_entry(load: Any) -> dict[str, Any]:
    """One element of the estimator's ``pseudo_profiles``: a load's expected P and Q breakpoints."""
    p_t, p_v = profile_points(load.pseudo[0])
    q_t, q_v = profile_points(load.pseudo[1])
    return {"bus": int(load.bus), "p_t_s": p_t, "p_mw": p_v, "q_t_s": q_t, "q_mvar": q_v}


def _p_available(plant: Any) -> dict[str, Any]:
    """The inverter's ``p_available_*`` parameters: its AC output profile when the scenario gives ``p_mw``."""
    if plant.p_mw is None:
        return {}
    t_s, p_mw = profile_points(plant.p_mw)
    return {"p_available_t_s": t_s, "p_available_mw": p_mw}


def _meter_allowance(scenario: Scenario, buses: Any) -> dict[str, Any]:
    """The SCADA side's parameters for meters reporting slower than the base period (none: no parameters)."""
    allowance = scenario.meter_allowance_s(list(buses))
    if not allowance:
        return {}
    return {"meter_allowance_bus": sorted(allowance), "meter_allowance_s": [allowance[b] for b in sorted(allowance)]}


def _zero_wall_time(params: dict[str, Any], kind: str, lockstep: bool) -> None:
    """In lockstep, set the wall-time supervision parameters of a node of ``kind`` to 0 (none)."""
    if lockstep:
        params.update({key: 0.0 for key in WALL_TIME_PARAMETERS[kind]})


def _add_link_faults(params: dict[str, Any], table: LinkFaultTable) -> None:
    """Set ``link_faults`` when ``table`` has an impairment; leave it out otherwise."""
    if table.links:
        params["link_faults"] = _json(table.to_dict())


def write_params_file(scenario: Scenario, path: str | os.PathLike[str], **kw: Any) -> Path:
    """Write :func:`node_parameters` (``kw`` passed on) as a ROS 2 params YAML file; returns the path.

    String values are written double-quoted, so that rcl never mistakes a name such as ``"1e3"`` for a
    number; floats keep a decimal point (``2.0``) so that rcl reads them as doubles.
    """
    params = node_parameters(scenario, **kw)
    out = Path(os.fspath(path))
    header = (f"# ROS 2 parameters of scenario {scenario.name!r}, generated by pvq_nodes.launch.node_params\n"
              f"# from {scenario.source or '(no file)'}; edit the scenario, not this file.\n")
    text = yaml.dump(_quote_strings(params), Dumper=_Dumper, default_flow_style=None, sort_keys=False,
                     width=110, allow_unicode=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(header + text, encoding="utf-8")
    return out


def _quote_strings(value: Any) -> Any:
    """Mark every string *value* (not mapping keys) for double-quoting; JSON parameters for single-quoting."""
    if isinstance(value, Mapping):
        return {k: _JsonText(v) if k in JSON_PARAMETERS and isinstance(v, str) else _quote_strings(v)
                for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_quote_strings(v) for v in value]
    if isinstance(value, str):
        return _Quoted(value)
    return value


def read_params_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a params file written by :func:`write_params_file` back (with the same YAML dialect)."""
    with open(os.fspath(path), encoding="utf-8") as stream:
        return yaml.load(stream, Loader=ScenarioLoader)  # noqa: S506 - ScenarioLoader is a SafeLoader


# ================================================================================================
