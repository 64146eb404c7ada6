"""Authenticated commands wired into the inverter's gate, the scenario's ``security`` section and ``pvq run --keys``.

The gate tests use the real :class:`CommandGate` / :class:`ReactivePowerController` with a real
:class:`CommandVerifier` (no stand-ins): authentication runs before the ordering check, so a forged command
never advances the last accepted ``(issue_time, sequence)``; replays, reordering and expiry of *authentic*
commands are the gate's refusals.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from pvq_nodes.cli import CliError
from pvq_nodes.cli.run_cmd import _load as load_for_run
from pvq_nodes.core.auth import (CommandSigner, CommandVerifier, Keystore, command_fields, create_keystore,
                                 device_names, open_keystore)
from pvq_nodes.core.command_gate import (FUTURE_TOLERANCE_S, Command, CommandGate, Setpoint, SetpointGate,
                                         future_tolerance_s)
from pvq_nodes.core.local_control import MODE_DISPATCHED, MODE_UNITY_PF, FallbackSpec
from pvq_nodes.core.names import NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_SCENARIO_CLOCK
from pvq_nodes.core.reactive_power_controller import ReactivePowerController
from pvq_nodes.core.scenario import ScenarioError, load_scenario, scenario_summary_text
from pvq_nodes.launch.node_params import node_parameters

NS = 1_000_000_000
KEY = bytes(range(32))
WRONG_KEY = bytes(range(100, 132))
BUS = 3


def signed(bus: int = BUS, q_mvar: float = 0.2, sequence: int = 1, issue_s: float = 1.0, valid_for_s: float = 1.0,
           key: bytes = KEY, tag: bytes | None = None) -> Command:
    """A core Command whose tag is made over its fields with ``key`` (or given as ``tag``)."""
    issue_ns = int(round(issue_s * NS))
    command = Command(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_time_ns=issue_ns,
                      valid_for_s=valid_for_s, dispatch_id=sequence)
    if tag is not None:
        return replace(command, auth_tag=tag)
    return CommandSigner(Keystore(path=Path("mem"), created="", keys={f"inverter/bus{bus}": key})).sign_command(command)


def strict_gate() -> CommandGate:
    return CommandGate(BUS, CommandVerifier(KEY).check_command)


# ----- the gate with a verifier -----------------------------------------------------------------------------
def test_command_fields_split_the_issue_time_exactly():
    command = signed(issue_s=12.000000007)
    fields = command_fields(command)
    assert (fields["issue_sec"], fields["issue_nanosec"]) == (12, 7)
    assert CommandVerifier(KEY).check_command(command) is None


def test_with_auth_tag_changes_the_tag_only():
    command = Command(target_bus=3, q_mvar=0.2, sequence=4, issue_time_ns=5, valid_for_s=6.0, dispatch_id=7,
                      stamp_ns=8, frame_id="f", auth_tag=b"old")
    assert command.with_auth_tag(b"new") == replace(command, auth_tag=b"new")
    setpoint = Setpoint(v_pu=1.01, sequence=2, issue_time_ns=3, valid_for_s=4.0, dispatch_id=5, auth_tag=b"old")
    assert setpoint.with_auth_tag(b"new") == replace(setpoint, auth_tag=b"new")


def test_authentic_commands_pass_and_each_attack_is_refused_with_its_reason():
    gate = strict_gate()
    assert gate.offer(signed(sequence=1, issue_s=1.0), now_s=1.0) is None
    assert gate.offer(signed(sequence=2, issue_s=1.25), now_s=1.25) is None
    cases = {
        "authentication failed: unauthenticated: no auth_tag": signed(sequence=3, issue_s=1.5, tag=b""),
        "authentication failed: forged: HMAC mismatch": signed(sequence=3, issue_s=1.5, key=WRONG_KEY),
        "authentication failed: forged: auth_tag is 5 bytes": signed(sequence=3, issue_s=1.5, tag=b"12345"),
        "replay": signed(sequence=2, issue_s=1.25),
        "out of order": signed(sequence=1, issue_s=1.0),
        "expired": signed(sequence=9, issue_s=0.2, valid_for_s=1.0),
        "target_bus 5 is not this inverter's bus 3": signed(bus=5, sequence=3, issue_s=1.5),
    }
    for expected, command in cases.items():
        reason = gate.offer(command, now_s=1.5)
        assert reason is not None and reason.startswith(expected), (expected, reason)
    assert gate.last_key == (int(1.25 * NS), 2)


def test_a_tampered_field_fails_authentication():
    gate = strict_gate()
    good = signed(q_mvar=0.2, sequence=4, issue_s=2.0)
    tampered = Command(**{**good.__dict__, "q_mvar": -0.4})
    assert gate.offer(tampered, now_s=2.0).startswith("authentication failed: forged")
    assert gate.offer(good, now_s=2.0) is None


def test_a_forged_command_never_advances_the_gate():
    """A forged command far in the future (issue time and sequence) leaves the next authentic one acceptable."""
    gate = strict_gate()
    assert gate.offer(signed(sequence=1, issue_s=1.0), now_s=1.0) is None
    for forged in (signed(sequence=10**6, issue_s=1.2, key=WRONG_KEY), signed(sequence=10**6, issue_s=1.2, tag=b"")):
        assert gate.offer(forged, now_s=1.2).startswith("authentication failed")
        assert gate.last_key == (1 * NS, 1)
    assert gate.offer(signed(sequence=2, issue_s=1.25), now_s=1.25) is None


def test_transition_mode_accepts_untagged_and_still_refuses_forged():
    gate = CommandGate(BUS, CommandVerifier(KEY, allow_untagged=True).check_command)
    assert not CommandVerifier(KEY, allow_untagged=True).required
    assert CommandVerifier(KEY, allow_untagged=True).verifies
    assert gate.offer(signed(sequence=1, issue_s=1.0, tag=b""), now_s=1.0) is None
    assert gate.offer(signed(sequence=2, issue_s=1.25), now_s=1.25) is None
    assert gate.offer(signed(sequence=3, issue_s=1.5, key=WRONG_KEY), now_s=1.5).startswith(
        "authentication failed: forged")
    assert gate.offer(signed(sequence=1, issue_s=1.0, tag=b""), now_s=1.5).startswith("out of order")


def test_controller_counts_refusals_and_falls_back_while_only_forgeries_arrive():
    spec = FallbackSpec(mode="unity", reversion_timeout_s=0.5, ramp_time_s=0.0)
    controller = ReactivePowerController(spec, BUS, CommandVerifier(KEY).check_command)
    assert controller.offer(signed(q_mvar=0.3, sequence=1, issue_s=1.0), now_s=1.0) is None
    step = controller.step(1.01, 0.01, p_mw=0.1, s_rating_mva=0.5, v_pcc_pu=1.0, link_lost=False)
    assert step.control_mode == MODE_DISPATCHED and step.q_setpoint_mvar == pytest.approx(0.3)
    t_s = 1.1
    while t_s < 2.0:                   # a rogue keeps sending fresh, well-formed but untagged commands
        assert controller.offer(signed(q_mvar=-0.4, sequence=int(t_s * 100), issue_s=t_s, tag=b""), now_s=t_s)
        step = controller.step(t_s, 0.1, p_mw=0.1, s_rating_mva=0.5, v_pcc_pu=1.0, link_lost=False)
        assert step.q_setpoint_mvar != pytest.approx(-0.4)
        t_s += 0.1
    assert step.control_mode == MODE_UNITY_PF and step.q_setpoint_mvar == 0.0
    assert controller.commands_rejected == 9 and controller.commands_accepted == 1
    assert controller.last_rejection.startswith("authentication failed: unauthenticated")


def test_open_keystore_blank_is_none(tmp_path):
    assert open_keystore("") is None and open_keystore("  ") is None and open_keystore(None) is None
    path = tmp_path / "k.json"
    create_keystore(path, ["substation"])
    assert open_keystore(str(path)).devices == ("substation",)


# ----- the scenario's security section ----------------------------------------------------------------------
def write_scenario(folder: Path, security: object = None, name: str = "sec.yaml") -> Path:
    data = {"network": "thesis", "duration_s": 1.0,
            "plants": [{"bus": 3, "irradiance_w_m2": 1000}, {"bus": 5, "irradiance_w_m2": 500}],
            "loads": [{"bus": 4}]}
    if security is not None:
        data["security"] = security
    path = folder / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture()
def keys(tmp_path) -> Path:
    path = tmp_path / "keys" / "run.keys.json"
    path.parent.mkdir()
    create_keystore(path, device_names([3, 5], [2, 4, 6]))      # this file's scenario and variable_load
    return path


def test_no_security_section_means_a_per_run_keystore_with_required_tags(tmp_path):
    scenario = load_scenario(write_scenario(tmp_path))
    security = scenario.security
    assert security.enabled and security.per_run and security.mode == "per_run"
    assert security.keystore is None and security.require_auth and security.session == ""
    # outside a run (no keystore made yet) the nodes get no authentication parameters
    for values in node_parameters(scenario).values():
        assert "keystore" not in values["ros__parameters"] and "require_auth" not in values["ros__parameters"]
    assert "a keystore made for each run in its output folder" in scenario_summary_text(scenario)


def test_authenticate_false_turns_authentication_off(tmp_path):
    scenario = load_scenario(write_scenario(tmp_path, {"authenticate": False}))
    security = scenario.security
    assert not security.enabled and security.mode == "off" and not security.require_auth
    assert not security.per_run and security.keystore is None
    # a run leaves it off: no keystore, no session, no parameters
    assert security.for_run(tmp_path / "run.keys.json", "ab" * 16) == security
    for values in node_parameters(replace(scenario, security=security.for_run(tmp_path / "k", "ab" * 16))).values():
        assert not {"keystore", "require_auth", "auth_session"} & set(values["ros__parameters"])
    assert "security  OFF (security.authenticate: false)" in scenario_summary_text(scenario)


def test_for_run_gives_every_commanded_node_the_keystore_and_the_same_session(tmp_path, keys):
    session = "0123456789abcdef" * 2
    keyed = ["inverter_bus3", "inverter_bus5", "meter_bus4", NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER,
             NODE_SCENARIO_CLOCK]
    per_run = load_scenario(write_scenario(tmp_path))
    own = load_scenario(write_scenario(tmp_path, {"keystore": str(keys)}, name="own.yaml"))
    for scenario, keystore in ((per_run, tmp_path / "run" / "run.keys.json"), (own, keys)):
        run = replace(scenario, security=scenario.security.for_run(tmp_path / "run" / "run.keys.json", session))
        assert run.security.keystore == keystore and run.security.session == session
        params = node_parameters(run)
        for node in keyed:
            values = params[node]["ros__parameters"]
            assert values["keystore"] == str(keystore) and values["require_auth"] is True
            assert values["auth_session"] == session
        for node in set(params) - set(keyed):
            assert "auth_session" not in params[node]["ros__parameters"], node
        assert f"session {session}" in scenario_summary_text(run)
    assert replace(per_run, security=per_run.security.for_run(tmp_path / "k", session)).security.record() == {
        "mode": "per_run", "keystore": str(tmp_path / "k"), "require_auth": True, "session": session}


def test_keystore_relative_to_the_scenario_file_and_parameters_of_every_commanded_node(tmp_path, keys):
    scenario = load_scenario(write_scenario(tmp_path, {"keystore": "keys/run.keys.json"}))
    assert scenario.security.keystore == keys.resolve() and scenario.security.require_auth   # default true
    params = node_parameters(scenario)
    keyed = ["inverter_bus3", "inverter_bus5", "meter_bus4", NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER,
             NODE_SCENARIO_CLOCK]
    for node in keyed:
        values = params[node]["ros__parameters"]
        assert values["keystore"] == str(keys.resolve()) and values["require_auth"] is True
        assert os.path.isabs(values["keystore"])
    for node in set(params) - set(keyed):
        assert "keystore" not in params[node]["ros__parameters"], node
    assert "signed" in scenario_summary_text(scenario)


def test_transition_mode_and_absolute_path(tmp_path, keys):
    scenario = load_scenario(write_scenario(tmp_path, {"keystore": str(keys), "require_auth": False}))
    assert scenario.security.keystore == keys and not scenario.security.require_auth
    assert node_parameters(scenario)["inverter_bus3"]["ros__parameters"]["require_auth"] is False


def test_a_keystore_without_a_device_names_it(tmp_path):
    partial = tmp_path / "partial.json"
    create_keystore(partial, ["inverter/bus3", "substation"])
    with pytest.raises(ScenarioError) as info:
        load_scenario(write_scenario(tmp_path, {"keystore": "partial.json"}))
    assert info.value.field == "security.keystore"
    assert "no key for inverter/bus5" in info.value.message and "pvq keys create" in info.value.message


@pytest.mark.parametrize("security, field, fragment", [
    ({"keystore": "missing.json"}, "security.keystore", "no such file"),
    ({"keystore": ""}, "security.keystore", "must name a keystore file"),
    ({"keystore": 5}, "security.keystore", "must be a string"),
    ({"require_auth": False}, "security.require_auth", "needs security.keystore"),
    ({"authenticate": False, "require_auth": True}, "security.require_auth", "authenticate is false"),
    ({"authenticate": False, "keystore": "k.json"}, "security.authenticate", "remove one of the two"),
    ({"authenticate": "no"}, "security.authenticate", "true or false"),
    ({"keystore": "none"}, "security.keystore", "security.authenticate: false"),
    ({"keystore": "k.json", "require_auth": "yes"}, "security.require_auth", "true or false"),
    ({"keys": "k.json"}, "security.keys", "unknown key"),
])
def test_bad_security_sections_name_the_field(tmp_path, security, field, fragment):
    create_keystore(tmp_path / "k.json", device_names([3, 5], [4]))
    with pytest.raises(ScenarioError) as info:
        load_scenario(write_scenario(tmp_path, security))
    assert info.value.field == field and fragment in info.value.message, str(info.value)


def test_a_keystore_readable_by_others_is_refused_at_load_time(tmp_path, keys):
    keys.chmod(0o644)
    with pytest.raises(ScenarioError, match="chmod 600") as info:
        load_scenario(write_scenario(tmp_path, {"keystore": str(keys)}))
    assert info.value.field == "security.keystore"


def test_read_keystore_false_only_resolves_the_path(tmp_path):
    scenario = load_scenario(write_scenario(tmp_path, {"keystore": "not_yet.json"}), read_keystore=False)
    assert scenario.security.keystore == (tmp_path / "not_yet.json").resolve()


def test_require_auth_true_without_keystore_is_the_per_run_keystore(tmp_path):
    security = load_scenario(write_scenario(tmp_path, {"require_auth": True})).security
    assert security.enabled and security.per_run and security.require_auth


# ----- pvq run --keys ----------------------------------------------------------------------------------------
def run_args(scenario: str, keys_arg: str | None) -> argparse.Namespace:
    return argparse.Namespace(scenario=scenario, rtf=None, domain_id=None, keys=keys_arg)


def test_run_keys_overrides_the_scenario_keystore(tmp_path, keys, monkeypatch):
    scenario_path = write_scenario(tmp_path, {"keystore": "missing.json", "require_auth": True})
    monkeypatch.chdir(keys.parent)
    scenario = load_for_run(run_args(str(scenario_path), keys.name))   # relative to the current folder
    assert scenario.security.keystore == keys.resolve() and scenario.security.require_auth
    shipped = load_for_run(run_args("variable_load", str(keys)))
    assert shipped.security.keystore == keys and shipped.security.require_auth
    assert shipped.security.mode == "keystore"
    # --keys also turns on a scenario's authenticate: false
    off = write_scenario(tmp_path, {"authenticate": False}, name="off.yaml")
    assert load_for_run(run_args(str(off), None)).security.mode == "off"
    on = load_for_run(run_args(str(off), str(keys))).security
    assert on.mode == "keystore" and on.keystore == keys and on.require_auth


def test_run_keys_with_a_bad_file_is_a_cli_error(tmp_path):
    other = tmp_path / "other.json"
    create_keystore(other, ["inverter/bus3"])
    with pytest.raises(CliError, match="no key for inverter/bus5, meter/bus2, meter/bus4, meter/bus6, substation"):
        load_for_run(run_args("variable_load", str(other)))
    with pytest.raises(CliError, match="no such file"):
        load_for_run(run_args("variable_load", str(tmp_path / "none.json")))
    with pytest.raises(CliError, match="--keys"):
        load_for_run(run_args("variable_load", " "))


# ----- cross-run replay: session keys and the "from the future" check ------------------------------------------
SESSION_A = "a1" * 16
SESSION_B = "b2" * 16


def session_command(session: str, q_mvar: float = 0.2, sequence: int = 1, issue_s: float = 1.0,
                    valid_for_s: float = 1.0) -> Command:
    """A command signed with bus 3's key of ``session`` ("" = the long-term key)."""
    store = Keystore(path=Path("mem"), created="", keys={f"inverter/bus{BUS}": KEY}).for_session(session)
    return signed(q_mvar=q_mvar, sequence=sequence, issue_s=issue_s, valid_for_s=valid_for_s,
                  key=store.key(f"inverter/bus{BUS}"))


def session_gate(session: str) -> ReactivePowerController:
    store = Keystore(path=Path("mem"), created="", keys={f"inverter/bus{BUS}": KEY}).for_session(session)
    return ReactivePowerController(FallbackSpec(), BUS, CommandVerifier.for_device(store, f"inverter/bus{BUS}")
                                   .check_command)


def test_a_command_of_another_session_is_refused_as_forged_and_genuine_ones_go_on_being_followed():
    """The audit's replay: a command signed in an earlier run (issued at 100 s) offered at 0.3 s of a new run."""
    controller = session_gate(SESSION_B)
    captured = session_command(SESSION_A, q_mvar=-0.4, sequence=400, issue_s=100.0)
    reason = controller.offer(captured, 0.3)
    assert reason == "authentication failed: forged: HMAC mismatch (or signed for another run/session)"
    assert controller.gate.last_key is None
    # the same command shifted to now (an attacker cannot: the tag covers issue_time) would still be forged
    assert controller.offer(session_command(SESSION_A, sequence=1, issue_s=0.3), 0.3).startswith(
        "authentication failed: forged")
    for k in range(1, 5):
        assert controller.offer(session_command(SESSION_B, q_mvar=0.1, sequence=k, issue_s=0.25 * k + 0.25),
                                0.25 * k + 0.25) is None
    decision = controller.step(1.5, 0.02, 0.2, 0.5, 1.0, False)
    assert decision.control_mode == MODE_DISPATCHED and decision.q_target_mvar == pytest.approx(0.1)
    assert controller.commands_rejected == 2 and controller.commands_accepted == 4
    # without a session (nodes started by hand) a mismatch has the plain reason
    assert CommandVerifier(KEY).check_command(signed(key=WRONG_KEY)) == "forged: HMAC mismatch"


def test_an_authentic_command_from_the_future_is_refused_and_does_not_block_genuine_ones():
    """Long-term keys (no session): the replay of the audit is authentic; the gate refuses it by its issue time."""
    controller = session_gate("")
    captured = session_command("", q_mvar=-0.4, sequence=400, issue_s=100.0)
    reason = controller.offer(captured, 0.3)
    assert reason.startswith("from the future: issued 99.7 s after this device's time"), reason
    assert "tolerance 1 s" in reason and controller.gate.last_key is None
    for k in range(1, 5):
        t_s = 0.25 * k + 0.25
        assert controller.offer(session_command("", q_mvar=0.1, sequence=k, issue_s=t_s), t_s) is None
    assert controller.commands_rejected == 1 and controller.last_rejection == reason
    decision = controller.step(1.5, 0.02, 0.2, 0.5, 1.0, False)
    assert decision.control_mode == MODE_DISPATCHED and decision.q_target_mvar == pytest.approx(0.1)


@pytest.mark.parametrize("valid_for_s, ahead_s, refused", [
    (1.0, 0.999, False), (1.0, 1.001, True),        # within / beyond the command's own validity
    (0.2, 0.19, False), (0.2, 0.21, True),
    (0.0, FUTURE_TOLERANCE_S - 0.001, False),       # no expiry: the fixed tolerance
    (0.0, FUTURE_TOLERANCE_S + 0.001, True),
])
def test_future_tolerance_is_the_validity_or_the_fixed_constant(valid_for_s, ahead_s, refused):
    assert future_tolerance_s(valid_for_s) == (valid_for_s or FUTURE_TOLERANCE_S)
    now_s = 5.0
    reason = strict_gate().refusal(signed(issue_s=now_s + ahead_s, valid_for_s=valid_for_s), now_s)
    assert (reason is not None and reason.startswith("from the future")) == refused, reason


def test_a_forged_command_from_the_future_is_refused_as_forged():
    """Authentication comes first: the future check is for authentic commands only."""
    reason = strict_gate().refusal(signed(issue_s=100.0, key=WRONG_KEY), 0.3)
    assert reason == "authentication failed: forged: HMAC mismatch"


# ----- the feeder solver's SetpointGate ------------------------------------------------------------------------
def signed_setpoint(v_pu: float = 1.02, sequence: int = 1, issue_s: float = 1.0, valid_for_s: float = 1.0,
                    key: bytes = KEY) -> Setpoint:
    issue_ns = int(round(issue_s * NS))
    setpoint = Setpoint(v_pu=v_pu, sequence=sequence, issue_time_ns=issue_ns, valid_for_s=valid_for_s,
                        dispatch_id=sequence)
    return CommandSigner(Keystore(path=Path("mem"), created="", keys={"substation": key})).sign_setpoint(setpoint)


def test_setpoint_gate_refuses_expired_future_forged_and_older_setpoints_and_counts_them():
    gate = SetpointGate(CommandVerifier(KEY, kind="setpoint").check_setpoint)
    assert gate.offer(signed_setpoint(1.02, 1, issue_s=1.0), 1.1) is None
    expired = gate.offer(signed_setpoint(1.03, 2, issue_s=1.2, valid_for_s=1.0), 2.5)
    assert expired == "expired: issued at 1.2 s, valid for 1 s, now 2.5 s"
    future = gate.offer(signed_setpoint(1.04, 3, issue_s=100.0), 2.5)
    assert future.startswith("from the future: issued 97.5 s after this device's time")
    assert gate.offer(signed_setpoint(1.05, 4, issue_s=2.4, key=WRONG_KEY), 2.5) == \
        "authentication failed: forged: HMAC mismatch"
    assert gate.offer(signed_setpoint(1.02, 1, issue_s=1.0), 1.5).startswith("replay")
    assert gate.offer(signed_setpoint(1.06, 9, issue_s=0.9), 1.5).startswith("out of order")
    assert gate.offer(signed_setpoint(float("nan"), 5, issue_s=2.4), 2.5).startswith("invalid: v_pu")
    assert gate.offer(signed_setpoint(1.01, 6, issue_s=2.4, valid_for_s=-1.0), 2.5).startswith(
        "invalid: valid_for_s")
    # none of them moved the setpoint in force; a newer genuine one is applied (valid_for_s 0 = no expiry)
    assert gate.last_key == (1 * NS, 1) and gate.rejected == 7 and gate.accepted == 1
    assert gate.offer(signed_setpoint(0.99, 1, issue_s=2.45, valid_for_s=0.0), 30.0) is None
    assert gate.last_key == (int(2.45 * NS), 1) and gate.last_rejection.startswith("invalid: valid_for_s")


# ----- pvq run: the per-run keystore and session (plan_run + prepare, nothing started) ----------------------------
def test_a_run_makes_its_own_keystore_and_gives_every_node_one_fresh_session(tmp_path, keys):
    import stat

    from pvq_nodes.core.auth import load_keystore
    from pvq_nodes.launch.node_params import read_params_file
    from pvq_nodes.launch.plan import RUN_KEYSTORE_NAME, plan_run
    from pvq_nodes.launch.session import prepare

    keyed = ["inverter_bus3", "inverter_bus5", "meter_bus4", NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER,
             NODE_SCENARIO_CLOCK]
    scenario = load_scenario(write_scenario(tmp_path))
    plan = plan_run(scenario, tmp_path / "run", domain_id=150)
    run_keys = tmp_path / "run" / RUN_KEYSTORE_NAME
    assert plan.scenario.security.keystore == run_keys and not run_keys.exists()   # planning writes nothing
    prepare(plan)
    assert stat.S_IMODE(run_keys.stat().st_mode) == 0o600
    assert load_keystore(run_keys).devices == ("clock", "inverter/bus3", "inverter/bus5", "meter/bus4",
                                               "operator/operator", "substation")
    params = read_params_file(plan.params_path)
    sessions = {params[node]["ros__parameters"]["auth_session"] for node in keyed}
    assert sessions == {plan.scenario.security.session} and len(plan.scenario.security.session) == 32
    for node in keyed:
        values = params[node]["ros__parameters"]
        assert values["keystore"] == str(run_keys) and values["require_auth"] is True
    # another run of the same scenario: another session and other keys
    again = plan_run(scenario, tmp_path / "run2", domain_id=150)
    prepare(again)
    assert again.scenario.security.session != plan.scenario.security.session
    assert load_keystore(again.scenario.security.keystore).keys != load_keystore(run_keys).keys
    # the scenario's own keystore: a session, no per-run keystore
    own = plan_run(load_scenario(write_scenario(tmp_path, {"keystore": str(keys)}, name="own.yaml")),
                   tmp_path / "own", domain_id=150)
    prepare(own)
    assert not (tmp_path / "own" / RUN_KEYSTORE_NAME).exists()
    values = read_params_file(own.params_path)["inverter_bus3"]["ros__parameters"]
    assert values["keystore"] == str(keys) and len(values["auth_session"]) == 32
    # off: nothing
    off = plan_run(load_scenario(write_scenario(tmp_path, {"authenticate": False}, name="off.yaml")),
                   tmp_path / "off", domain_id=150)
    prepare(off)
    assert not (tmp_path / "off" / RUN_KEYSTORE_NAME).exists()
    for values in read_params_file(off.params_path).values():
        assert not {"keystore", "require_auth", "auth_session"} & set(values["ros__parameters"])
