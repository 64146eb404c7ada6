"""Authenticated commands wired into the inverter's gate, the scenario's ``security`` section and ``pvq run --keys``.

The gate tests use the real :class:`CommandGate` / :class:`ReactivePowerController` with a real
:class:`CommandVerifier` (no stand-ins): authentication runs before the ordering check, so a forged command
never advances the last accepted ``(issue_time, sequence)``; replays, reordering and expiry of *authentic*
commands are the gate's refusals.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest
import yaml

from pvq_nodes.cli import CliError
from pvq_nodes.cli.run_cmd import _load as load_for_run
from pvq_nodes.core.auth import (CommandSigner, CommandVerifier, Keystore, core_command_fields, create_keystore,
                                 device_names, open_keystore)
from pvq_nodes.core.fallback import (MODE_DISPATCHED, MODE_UNITY_PF, Command, CommandGate, FallbackSpec,
                                     ReactivePowerController)
from pvq_nodes.core.scenario import (NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, ScenarioError, load_scenario,
                                     node_parameters, scenario_summary_text)

NS = 1_000_000_000
KEY = bytes(range(32))
WRONG_KEY = bytes(range(100, 132))
BUS = 3


def signed(bus: int = BUS, q_mvar: float = 0.2, sequence: int = 1, issue_s: float = 1.0, valid_for_s: float = 1.0,
           key: bytes = KEY, tag: bytes | None = None) -> Command:
    """A core Command whose tag is made over its fields with ``key`` (or given as ``tag``)."""
    issue_ns = int(round(issue_s * NS))
    if tag is None:
        signer = CommandSigner(Keystore(path=Path("mem"), created="", keys={f"inverter/bus{bus}": key}))
        tag = signer.command_tag(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_sec=issue_ns // NS,
                                 issue_nanosec=issue_ns % NS, valid_for_s=valid_for_s, dispatch_id=sequence)
    return Command(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_time_ns=issue_ns,
                   valid_for_s=valid_for_s, dispatch_id=sequence, auth_tag=tag)


def strict_gate() -> CommandGate:
    return CommandGate(BUS, CommandVerifier(KEY).check_command)


# ----- the gate with a verifier -----------------------------------------------------------------------------
def test_core_command_fields_split_the_issue_time_exactly():
    command = signed(issue_s=12.000000007)
    fields = core_command_fields(command)
    assert (fields["issue_sec"], fields["issue_nanosec"]) == (12, 7)
    assert CommandVerifier(KEY).check(fields) is None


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
    create_keystore(path, device_names([3, 5]))
    return path


def test_no_security_section_means_no_authentication_and_no_parameters(tmp_path):
    scenario = load_scenario(write_scenario(tmp_path))
    assert not scenario.security.enabled and scenario.security.keystore is None
    assert not scenario.security.require_auth
    for values in node_parameters(scenario).values():
        assert "keystore" not in values["ros__parameters"] and "require_auth" not in values["ros__parameters"]
    assert "not authenticated" in scenario_summary_text(scenario)


def test_keystore_relative_to_the_scenario_file_and_parameters_of_every_commanded_node(tmp_path, keys):
    scenario = load_scenario(write_scenario(tmp_path, {"keystore": "keys/run.keys.json"}))
    assert scenario.security.keystore == keys.resolve() and scenario.security.require_auth   # default true
    params = node_parameters(scenario)
    commanded = ["inverter_bus3", "inverter_bus5", NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER]
    for node in commanded:
        values = params[node]["ros__parameters"]
        assert values["keystore"] == str(keys.resolve()) and values["require_auth"] is True
        assert os.path.isabs(values["keystore"])
    for node in set(params) - set(commanded):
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
    ({"require_auth": True}, "security.require_auth", "needs security.keystore"),
    ({"keystore": "k.json", "require_auth": "yes"}, "security.require_auth", "true or false"),
    ({"keys": "k.json"}, "security.keys", "unknown key"),
])
def test_bad_security_sections_name_the_field(tmp_path, security, field, fragment):
    create_keystore(tmp_path / "k.json", device_names([3, 5]))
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


def test_require_auth_false_without_keystore_is_fine(tmp_path):
    assert not load_scenario(write_scenario(tmp_path, {"require_auth": False})).security.enabled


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


def test_run_keys_with_a_bad_file_is_a_cli_error(tmp_path):
    other = tmp_path / "other.json"
    create_keystore(other, ["inverter/bus3"])
    with pytest.raises(CliError, match="no key for inverter/bus5, substation"):
        load_for_run(run_args("variable_load", str(other)))
    with pytest.raises(CliError, match="no such file"):
        load_for_run(run_args("variable_load", str(tmp_path / "none.json")))
    with pytest.raises(CliError, match="--keys"):
        load_for_run(run_args("variable_load", " "))
