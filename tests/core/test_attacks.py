"""The ``attacks:`` section, the attack experiment's plan and its records (pvq_nodes.core.attacks,
core.scenario.attacks_reader, launch.attack_experiment, report.attacks): kinds and targets are checked with
the field named, every attack gets a run with and one without authentication on a default target, and a
record says whether the attack was seen and what it changed against the unattacked run."""

from __future__ import annotations

import pytest

from pvq_nodes.core.attacks import ATTACK_KINDS
from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.attack_experiment import plan_attacks
from pvq_nodes.launch.experiment import ExperimentError
from pvq_nodes.report.attacks import attack_record, format_attack_table, qcmd_change_mvar


def test_attacks_are_read_with_their_targets_and_bad_ones_named():
    s = load_scenario("variable_load", overrides={"attacks": [
        {"kind": "fdi_meter", "bus": 4, "from_s": 0.2},
        {"kind": "rogue_breaker", "bus": 6, "breaker": "BRK6a", "from_s": 0.3, "to_s": 1.0},
        {"kind": "rogue_clock"}]})
    assert [a.record() for a in s.attacks] == [
        {"kind": "fdi_meter", "from_s": 0.2, "to_s": 2.0, "target": "meter/bus4"},
        {"kind": "rogue_breaker", "from_s": 0.3, "to_s": 1.0, "target": "meter/bus6:BRK6a"},
        {"kind": "rogue_clock", "from_s": 0.0, "to_s": 2.0, "target": ""}]
    for bad, needle in (([{"kind": "smurf"}], "attacks[0].kind: unknown attack 'smurf'"),
                        ([{"kind": "fdi_meter"}], "attacks[0]: fdi_meter needs a bus"),
                        ([{"kind": "fdi_inverter", "bus": 4}], "attacks[0].bus: bus 4 is none of the plants (3, 5)"),
                        ([{"kind": "rogue_clock", "bus": 3}], "attacks[0].bus: rogue_clock takes no bus"),
                        ([{"kind": "rogue_breaker", "bus": 4, "breaker": "BRK6a"}], "not a breaker of meter bus 4"),
                        ([{"kind": "flood", "bus": 3, "from_s": 1.0, "to_s": 0.5}], "attacks[0].to_s: must be after")):
        with pytest.raises(ScenarioError, match=needle.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                           .replace("]", r"\]")):
            load_scenario("variable_load", overrides={"attacks": bad})


def test_the_experiment_runs_each_attack_with_and_without_authentication():
    variants = plan_attacks("variable_load")
    assert [v.key for v in variants[:3]] == ["baseline", "fdi_meter__auth_on", "fdi_meter__auth_off"]
    assert len(variants) == 1 + 2 * len(ATTACK_KINDS)
    by_key = {v.key: v for v in variants}
    assert by_key["baseline"].scenario.attacks == () and by_key["baseline"].scenario.security.enabled
    off = by_key["flood__auth_off"]
    assert not off.scenario.security.enabled and off.attack["target"] == "inverter/bus5"
    assert by_key["rogue_breaker__auth_on"].attack["target"] == "meter/bus4:BRK4a"
    assert by_key["replay__auth_on"].attack == {"kind": "replay", "from_s": 0.2, "to_s": 2.0, "target": "meter/bus4"}
    assert by_key["rogue_time__auth_on"].attack["target"] == ""


def test_only_rogue_time_attacks_from_the_physics_domain(tmp_path):
    from pvq_nodes.launch.plan import plan_run
    from pvq_nodes.process.contract import physics_domain_id
    s = load_scenario("variable_load", overrides={"attacks": [{"kind": "rogue_time"}, {"kind": "rogue_clock"}]})
    timed, scada = plan_run(s, tmp_path / "run", domain_id=42).attackers
    assert timed.extra_env == {"ROS_DOMAIN_ID": str(physics_domain_id(42))} and scada.extra_env is None
    assert "attack:=rogue_time" in timed.argv


def test_unknown_attacks_of_the_experiment_are_named():
    with pytest.raises(ExperimentError, match="--attacks: 'smurf' is not an attack"):
        plan_attacks("variable_load", "fdi_meter,smurf")
    with pytest.raises(ExperimentError, match="variant fdi_meter__auth_on: .*from_s"):
        plan_attacks("variable_load", "fdi_meter", from_s=5.0)


def summary(losses, q_cmd, events=None):
    return {"energy_losses_kwh": losses, "v_min_pu": 0.97, "v_max_pu": 1.05, "utility_q_mvar": {"mean": 2.0},
            "dispatches": [{"t_s": 0.25 * k, "q_cmd_mvar": {"3": q, "5": 0.5}} for k, q in enumerate(q_cmd, 1)],
            "security_events": events or {"total": 0, "by_kind": {}, "events": []}, "result": "ok"}


def test_a_record_says_what_was_seen_and_what_changed():
    base = summary(0.0652, [0.5, 0.5, 0.5])
    seen = {"total": 40, "by_kind": {"telemetry_refused": 39, "extra_writer": 1},
            "events": [{"first_s": 0.45}, {"first_s": 0.31}]}
    attacked = summary(0.0700, [0.5, 0.218, 0.3], seen)
    attack = {"kind": "fdi_inverter", "from_s": 0.2, "target": "inverter/bus3"}
    record = attack_record(attacked, base, attack=attack, authenticated=False)
    assert record["detected"] and record["detect_s"] == pytest.approx(0.11) and record["events"] == 40
    assert record["losses_vs_baseline_pct"] == pytest.approx((0.0700 - 0.0652) / 0.0652 * 100)
    assert record["max_qcmd_change_mvar"] == pytest.approx(0.282)
    quiet = attack_record(base, base, attack=attack, authenticated=True)
    assert not quiet["detected"] and quiet["detect_s"] is None and quiet["max_qcmd_change_mvar"] == 0.0
    assert qcmd_change_mvar([], base["dispatches"]) is None
    table = format_attack_table([record, quiet], base)
    assert "fdi_inverter      inverter/bus3      off  yes" in table and "security events 0" in table


def test_a_delay_is_the_dispatchers_covert_fault_and_needs_a_clean_monitored_meter(tmp_path):
    from pvq_nodes.core.faults import LinkFaultTable
    from pvq_nodes.launch.node_params import node_parameters
    from pvq_nodes.launch.plan import plan_run
    s = load_scenario("variable_load", overrides={"attacks": [{"kind": "delay", "bus": 4, "from_s": 0.2}]})
    params = node_parameters(s)["opf_dispatcher"]["ros__parameters"]
    [held] = LinkFaultTable.from_json(params["covert_link_faults"]).links
    assert (held.link, held.direction, held.latency_s, held.from_s, held.to_s) == ("meter/bus4", "uplink", 0.5,
                                                                                    0.2, 2.0)
    assert "link_faults" not in params                              # the declared faults stay what they were
    assert plan_run(s, tmp_path / "run", domain_id=42).attackers == ()   # no process
    for bad, needle in (([{"kind": "delay", "bus": 2}], "does not monitor meter bus 2"),
                        ([{"kind": "delay", "bus": 4}, {"kind": "delay", "bus": 4}], "a second delay of meter bus 4")):
        with pytest.raises(ScenarioError, match=needle):
            load_scenario("variable_load", overrides={"attacks": bad})
    with pytest.raises(ScenarioError, match="uplink has a faults.links entry"):
        load_scenario("variable_load", overrides={"attacks": [{"kind": "delay", "bus": 4}], "faults": {
            "links": [{"link": "meter/bus4", "direction": "uplink", "loss_pct": 10}]}})
