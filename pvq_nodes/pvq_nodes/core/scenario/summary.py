"""The human-readable description of a validated scenario (``pvq run --dry-run``, ``pvq scenario check``):
network, timing, dispatch, fallback, plants, loads, estimation, faults, security and the nodes the run starts;
at most :data:`MAX_LISTED` plants, loads and nodes one by one, then how many more.
"""

from __future__ import annotations

from ..local_control import FallbackSpec
from ..profiles import Profile
from .model import DispatchMode, Scenario

__all__ = ["scenario_summary_text"]


def _profile_text(profile: Profile, unit: str) -> str:
    if len(profile.t_s) == 1:
        return f"{profile.values[0]:g} {unit}"
    if len(profile.t_s) > _LISTED_POINTS:    # a table's or a day's: its span and range, not every point
        return (f"{len(profile.t_s)} breakpoints over {profile.t_s[0]:g}..{profile.t_s[-1]:g} s, "
                f"{profile.minimum:g}..{profile.maximum:g} {unit} (linear, held outside)")
    points = ", ".join(f"{v:g}@{t:g}s" for t, v in zip(profile.t_s, profile.values))
    return f"{points} {unit} (linear, held outside)"


#: profiles with more breakpoints are summarised
_LISTED_POINTS = 6
#: plants, loads and nodes listed one by one at most (a generated 1,000-bus scenario would print them all)
MAX_LISTED = 10


def scenario_summary_text(scenario: Scenario) -> str:
    """A human-readable description of a validated scenario, for ``pvq run --dry-run``."""
    case = scenario.case
    lines = [f"scenario {scenario.name}" + (f" ({scenario.source})" if scenario.source else "")]
    if scenario.description:
        for text_line in scenario.description.strip().splitlines():
            lines.append(f"  {text_line.strip()}")
    lines.append(f"network   {scenario.network} -> {scenario.network_path}: {case.n_bus} buses, "
                 f"{len(case.branches)} branches, slack bus {case.slack_bus.number}, "
                 f"V setpoint {scenario.v_substation_pu:.4f} pu")
    lines.append(f"timing    {scenario.duration_s:g} s sim, {_pace_text(scenario)}; clock step "
                 f"{scenario.clock_step_s:g} s, telemetry {scenario.telemetry_period_s:g} s, power flow "
                 f"{scenario.solver_period_s:g} s")
    d = scenario.dispatch
    if d.mode is DispatchMode.OPF:
        lines.append(f"dispatch  OPF every {d.period_s:g} s from {d.first_at_s:g} s, monitored loads "
                     f"{list(d.monitored_loads) or 'none'}, commands valid {d.command_valid_for_s:g} s; inputs "
                     f"stale after {d.staleness_limit_s:g} s, telemetry deadline {d.telemetry_deadline_s:g} s, "
                     f"telemetry read {d.read_telemetry.replace('_', ' ')}; a plant whose writer is gone: "
                     f"{d.dead_plant.replace('_', ' ')}")
    elif d.mode is DispatchMode.PLUGIN:
        lines.append(f"dispatch  plug-in {d.controller} (options {d.options_json}) every {d.period_s:g} s from "
                     f"{d.first_at_s:g} s, monitored loads {list(d.monitored_loads) or 'none'}; inputs stale after "
                     f"{d.staleness_limit_s:g} s")
    elif d.mode is DispatchMode.EXTERNAL:
        lines.append(f"dispatch  external controller {d.controller!r} (no pvq dispatcher; the run waits up to "
                     f"{d.wait_for_controller_s:g} s for it to publish every Qcmd topic; docs/controllers.md)")
    elif d.mode is DispatchMode.DISTRIBUTED:
        lines.append(f"dispatch  distributed: an agent beside each plant (no dispatcher), options {d.options_json}, "
                     f"every {d.period_s:g} s from {d.first_at_s:g} s; each reads the monitored loads of its area "
                     f"{list(d.monitored_loads) or 'none'} (docs/controllers.md)")
    elif d.mode is DispatchMode.ZERO:
        lines.append("dispatch  disabled (no-support baseline: Qcmd 0 to every inverter)")
    elif d.mode is DispatchMode.ZERO_Q_OPF_VOLTAGE:
        lines.append(f"dispatch  no Q support at the OPF's voltage (the OPF with every Q fixed at 0 every "
                     f"{d.period_s:g} s from {d.first_at_s:g} s sets the substation voltage; Qcmd 0)")
    else:
        lines.append("dispatch  local (no dispatcher: every inverter runs its fallback from t = 0)")
    lines.append(f"fallback  {_fallback_text(scenario.fallback)}; liveliness lease {scenario.liveliness_lease_s:g} s")
    lines.append(f"plants    {len(scenario.plants)}"
                 + (f"; weather {scenario.weather} (plane-of-array irradiance, cell temperature)"
                    if scenario.weather else ""))
    for p in scenario.plants[:MAX_LISTED]:
        if p.p_mw is not None:
            lines.append(f"  bus {p.bus}: S {p.s_rating_mva:g} MVA, {p.model.value} model (tau {p.response_time_s:g} "
                         f"s); AC output P {_profile_text(p.p_mw, 'MW')}")
        else:
            lines.append(f"  bus {p.bus}: S {p.s_rating_mva:g} MVA, P rated {p.p_rated_mw:g} MW, {p.model.value} "
                         f"model (tau {p.response_time_s:g} s); irradiance "
                         f"{_profile_text(p.irradiance_w_m2, 'W/m2')}; "
                         f"temperature {_profile_text(p.temperature_c, 'C')}")
        if p.fallback != scenario.fallback or p.command_deadline_s != scenario.plants[0].command_deadline_s:
            lines.append(f"    fallback {_fallback_text(p.fallback)}; command deadline {p.command_deadline_s:g} s")
    lines.extend(_more(len(scenario.plants), "plants"))
    lines.append(f"loads     {len(scenario.loads)} metered")
    for ld in scenario.loads[:MAX_LISTED]:
        power = f"{ld.initial_p_mw:g} MW {ld.initial_q_mvar:+g} Mvar"
        if ld.p_profile is not None and ld.q_profile is not None:
            lines.append(f"  bus {ld.bus}: P {_profile_text(ld.p_profile, 'MW')}; "
                         f"Q {_profile_text(ld.q_profile, 'Mvar')}")
        else:
            lines.append(f"  bus {ld.bus}: {power} constant (case-file load, no breakers)" if ld.from_case
                         else f"  bus {ld.bus}: initially {power}")
        if ld.telemetry_period_s is not None:
            lines.append(f"    reports to SCADA every {ld.telemetry_period_s:g} s")
        for b in ld.branches:
            lines.append(f"    {b.breaker}: {b.p_mw:g} MW {b.q_mvar:+g} Mvar, {'closed' if b.closed else 'open'}")
        for op in sorted(ld.schedule, key=lambda o: o.at_s):
            lines.append(f"    at {op.at_s:g} s: {op.action.value} {op.breaker}")
    lines.extend(_more(len(scenario.loads), "loads"))
    meters = set(scenario.meter_buses)
    unmetered = [b for b in case.load_buses if b not in meters]
    if unmetered:
        lines.append(f"unmetered case-file loads at {_buses_text(unmetered)} (fixed in the feeder solver)")
    est = scenario.estimation
    if est.enabled:
        lines.append(f"estimation WLS at every dispatch from the substation, the plants and "
                     f"{len(d.monitored_loads)} meters; V sigma {est.v_sigma_pu:g} pu, P/Q {est.power_sigma_pct:g} %, "
                     f"pseudo {est.pseudo_sigma_pct:g} %; noise " + (f"seeded {est.seed}" if est.noise else "off")
                     + f"; lost meters: {est.lost_meter}"
                     + (f"; branch-flow meters {', '.join(f'{f}-{t}' for f, t in est.branch_meters)}"
                        if est.branch_meters else ""))
    lines.extend(_faults_text(scenario))
    sec = scenario.security
    if sec.enabled:
        mode = "untagged commands refused" if sec.require_auth else "transition mode: untagged commands accepted"
        keys = (f"per-run keystore {sec.keystore}" if sec.per_run and sec.keystore is not None else
                "a keystore made for each run in its output folder (no security.keystore)" if sec.per_run else
                f"keystore {sec.keystore}")
        session = f"session {sec.session}" if sec.session else "keys of a fresh session id per run"
        by = (f" by the external controller with key controller/{scenario.dispatch.external}"
              if scenario.dispatch.external else "")
        lines.append(f"security  commands and setpoint signed (HMAC-SHA256){by}, {keys}, {session}; {mode}")
    else:
        lines.append("security  OFF (security.authenticate: false): commands and setpoint not authenticated")
    nodes = scenario.node_names
    shown = ", ".join(nodes[:MAX_LISTED]) + (f", ... and {len(nodes) - MAX_LISTED} more" if len(nodes) > MAX_LISTED
                                               else "")
    lines.append(f"nodes     {len(nodes)}: {shown}")
    return "\n".join(lines)


def _more(count: int, what: str) -> list[str]:
    """The line after a list cut at :data:`MAX_LISTED` entries (none when it was not cut)."""
    return [f"  ... and {count - MAX_LISTED} more {what} (the scenario file lists them)"] if count > MAX_LISTED else []


def _buses_text(buses: list[int]) -> str:
    """``buses [2, 5, 7]``, or its first :data:`MAX_LISTED` and how many more."""
    if len(buses) <= MAX_LISTED:
        return f"buses {buses}"
    return f"{len(buses)} buses ({', '.join(map(str, buses[:MAX_LISTED]))}, ...)"


def _pace_text(scenario: Scenario) -> str:
    """``pace realtime at real-time factor 0.5 (about 4.0 s wall)`` or the lock-step equivalent."""
    if not scenario.lockstep:
        return (f"pace realtime at real-time factor {scenario.real_time_factor:g} "
                f"(about {scenario.wall_time_s:.1f} s wall)")
    cap = scenario.max_real_time_factor
    speed = "as fast as the CPUs allow" if cap <= 0 else f"at most real-time factor {cap:g}"
    return f"pace lockstep ({speed}: results do not depend on it)"


def _fallback_text(spec: FallbackSpec) -> str:
    what = {"hold": "hold the last command", "unity": "unity power factor",
            "volt_var": "Volt-VAR " + ", ".join(f"{q:g}%@{v:g}" for v, q in zip(spec.volt_var_v_pu,
                                                                                  spec.volt_var_q_pct)),
            "fixed_pf": f"fixed pf {spec.power_factor:g} {'absorbing' if spec.pf_absorbing else 'supplying'}"}
    text = f"{what.get(spec.mode, spec.mode)} after {spec.reversion_timeout_s:g} s, ramp {spec.ramp_time_s:g} s"
    return text + (", from t = 0" if spec.start_in_fallback else "")


def _faults_text(scenario: Scenario) -> list[str]:
    if not scenario.has_faults:
        return ["faults    none"]
    lines = [f"faults    seed {scenario.link_faults.seed}"]
    for imp in scenario.link_faults.links:
        parts = [f"out {o.from_s:g}-{o.to_s:g} s" for o in imp.outages]
        effects = ([f"loss {imp.loss_pct:g}%"] if imp.loss_pct else []) + \
            ([f"latency {imp.latency_s:g} s"] if imp.latency_s else []) + \
            ([f"jitter {imp.jitter_s:g} s"] if imp.jitter_s else [])
        if effects:
            window = f"{imp.from_s:g} s to {'the end' if imp.to_s is None else format(imp.to_s, 'g') + ' s'}"
            parts.append(f"{', '.join(effects)} from {window}")
        lines.append(f"  {imp.link} {imp.direction}: {'; '.join(parts) or 'no effect'}")
    for ev in scenario.events:
        restart = "stays down" if ev.restart_after_s is None else f"restart after {ev.restart_after_s:g} s"
        lines.append(f"  at {ev.at_s:g} s: {ev.signal} {ev.node}, {restart}")
    net = scenario.network_faults
    if net.enabled:
        lines.append(f"  network namespaces (root): {', '.join(net.hosts)}")
        for act in net.actions:
            what = [f"link {act.link}"] if act.link else []
            what += [f"loss {act.loss_pct:g}%"] if act.loss_pct is not None else []
            lines.append(f"    at {act.at_s:g} s: {act.host} {', '.join(what)}")
    return lines
