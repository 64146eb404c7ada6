"""``dispatch.mode: external`` without DDS (issue 18): the scenario reader, the controller key and its signer,
the node parameters, the run's contract file and the report of a controller nobody followed."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from pvq_nodes.core.auth import (CommandSigner, CommandVerifier, Keystore, UnknownDeviceError, controller_device,
                                 create_keystore, device_names, inverter_device, load_keystore)
from pvq_nodes.core.command_gate import Command, Setpoint
from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.external_controller import contract, write_contract
from pvq_nodes.launch.node_params import node_parameters, recorded_topics
from pvq_nodes.report.external import external_record
from pvq_nodes.report.summary import InverterSample, RunSeries

EXTERNAL = {"dispatch.mode": "external", "dispatch.controller": "my_ctrl"}
_SCRIPT = Path(sys.executable).with_name("pvq")
PVQ = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "pvq_nodes"]


def external(**more) -> object:
    return load_scenario("variable_load", overrides={**EXTERNAL, **more})


# ----- the scenario ------------------------------------------------------------------------------------------
def test_external_mode_runs_no_dispatcher_and_names_its_controller():
    scenario = external()
    d = scenario.dispatch
    assert d.external == "my_ctrl" and not d.runs_dispatcher and d.commanded and d.wait_for_controller_s == 60.0
    assert "opf_dispatcher" not in scenario.node_names
    assert load_scenario("variable_load").dispatch.external == ""


@pytest.mark.parametrize("overrides, field, text", [
    ({"dispatch.mode": "external"}, "dispatch", "mode external needs controller"),
    ({**EXTERNAL, "dispatch.controller": "my-ctrl"}, "dispatch.controller", "a ROS node name"),
    ({**EXTERNAL, "dispatch.controller": "3ctrl"}, "dispatch.controller", "a ROS node name"),
    ({**EXTERNAL, "dispatch.options": {"a": 1}}, "dispatch.options", "only for dispatch.mode plugin"),
    ({**EXTERNAL, "pace": "lockstep"}, "pace", "use pace: realtime"),
    ({**EXTERNAL, "dispatch.wait_for_controller_s": 0}, "dispatch.wait_for_controller_s", "> 0"),
    ({"dispatch.wait_for_controller_s": 5}, "dispatch.wait_for_controller_s", "only for dispatch.mode external"),
])
def test_bad_external_sections_are_named(overrides, field, text):
    with pytest.raises(ScenarioError) as info:
        load_scenario("variable_load", overrides=overrides)
    assert field in str(info.value) and text in str(info.value), str(info.value)


def test_a_long_external_scenario_defaults_to_real_time():
    """Without a pace key a long scenario runs in lock-step; an external controller cannot be stepped."""
    assert load_scenario("variable_load", overrides={"duration_s": 600}).lockstep
    assert not external(duration_s=600).lockstep


def test_a_scenario_keystore_without_the_controller_key_names_the_fix(tmp_path: Path):
    scenario = load_scenario("variable_load")
    path = tmp_path / "k.json"
    create_keystore(path, device_names(scenario.plant_buses, scenario.meter_buses))
    with pytest.raises(ScenarioError) as info:
        external(**{"security.keystore": str(path)})
    assert "no key for controller/my_ctrl" in str(info.value) and "--controller my_ctrl" in str(info.value)


# ----- the controller's key ----------------------------------------------------------------------------------
def _store(tmp_path: Path) -> Keystore:
    return create_keystore(tmp_path / "k.json", [inverter_device(3), "substation", controller_device("my_ctrl")])


def test_the_controller_signs_with_its_own_key_for_every_device(tmp_path: Path):
    session = load_keystore(_store(tmp_path).path).for_session("ab" * 16)
    signer = CommandSigner(session, controller="my_ctrl")
    command = signer.sign_command(Command(target_bus=3, q_mvar=0.1, sequence=1, issue_time_ns=250_000_000,
                                          valid_for_s=1.0))
    by_controller = CommandVerifier.for_device(session, controller_device("my_ctrl"))
    assert by_controller.check_command(command) is None
    assert CommandVerifier.for_device(session, inverter_device(3)).check_command(command).startswith("forged")
    setpoint = signer.sign_setpoint(Setpoint(v_pu=1.02, sequence=1, issue_time_ns=250_000_000, valid_for_s=1.0))
    assert CommandVerifier.for_device(session, controller_device("my_ctrl"), kind="setpoint").check_setpoint(
        setpoint) is None
    with pytest.raises(UnknownDeviceError):
        CommandSigner(session, controller="other")
    with pytest.raises(ValueError, match="ROS node name"):
        controller_device("a/b")


def test_keys_create_adds_the_controller_key(tmp_path: Path):
    done = subprocess.run([*PVQ, "keys", "create", "variable_load", "--controller", "my_ctrl", "--out", "k.json"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "controller/my_ctrl" in load_keystore(tmp_path / "k.json").devices
    bad = subprocess.run([*PVQ, "keys", "create", "variable_load", "--controller", "my-ctrl", "--out", "j.json"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and "--controller: controller name 'my-ctrl'" in bad.stderr


# ----- the run: parameters and contract ----------------------------------------------------------------------
def test_devices_take_commands_from_the_controller(tmp_path: Path):
    scenario = external()
    scenario = scenario.__class__(**{**scenario.__dict__,
                                     "security": scenario.security.for_run(tmp_path / "run.keys.json", "cd" * 16)})
    params = node_parameters(scenario)
    assert "opf_dispatcher" not in params
    for node in ("inverter_bus3", "inverter_bus5", "feeder_solver"):
        p = params[node]["ros__parameters"]
        assert p["command_writer"] == "my_ctrl" and p["command_key"] == "controller/my_ctrl", node
    recorded = recorded_topics(scenario)
    assert "/inverter/bus3/q_cmd" in recorded               # waited for; a setpoint is the controller's choice
    assert "/substation/v_setpoint" not in recorded and "/dispatcher/status" not in recorded
    store = create_keystore(tmp_path / "run.keys.json", ["controller/my_ctrl", "substation"])
    path = write_contract(scenario, 42, tmp_path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    data = json.loads(path.read_text())
    assert data == contract(scenario, 42) and data["domain_id"] == 42
    assert data["authentication"]["session"] == "cd" * 16 and data["authentication"]["key"] == "controller/my_ctrl"
    assert [p["command"] for p in data["plants"]] == ["/inverter/bus3/q_cmd", "/inverter/bus5/q_cmd"]
    # wall-time QoS: one dispatch period at the run's real-time factor (0.25 s at rtf 0.5)
    assert data["qos"]["deadline_s"] == pytest.approx(0.5) and data["qos"]["durability"] == "transient_local"
    assert all(store.key(d).hex() not in path.read_text() for d in store.devices)      # names it, holds no key


def test_without_authentication_the_devices_keep_no_key():
    params = node_parameters(external(**{"security.authenticate": False}))
    inverter = params["inverter_bus3"]["ros__parameters"]
    assert inverter["command_writer"] == "my_ctrl" and "command_key" not in inverter


# ----- the report --------------------------------------------------------------------------------------------
def _samples(bus: int, modes: list[int]) -> list[InverterSample]:
    return [InverterSample(t_s=0.02 * k, bus=bus, p_mw=0.0, q_mvar=0.0, q_cmd_mvar=0.0, s_rating_mva=0.5,
                           q_available_mvar=0.5, v_pu=1.0, irradiance_w_m2=1.0, control_mode=m)
            for k, m in enumerate(modes)]


def test_an_inverter_that_never_followed_is_a_degraded_reason():
    series = RunSeries(inverters={3: _samples(3, [5, 0, 0, 0]), 5: _samples(5, [5, 5, 5, 5])})
    record, reasons = external_record(series, [3, 5], "my_ctrl")
    assert record["plants"]["3"]["followed_share"] == 0.75 and record["plants"]["5"]["followed_share"] == 0.0
    assert reasons == ["external controller my_ctrl: the inverter at bus 5 never followed a command (no Qcmd "
                       "recorded on its topic)"]
