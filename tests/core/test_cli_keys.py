"""``pvq keys create|show|check``: the real ``pvq`` command of the venv in a subprocess."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.auth import load_keystore
from pvq_nodes.core.scenario import shipped_scenarios

_SCRIPT = Path(sys.executable).with_name("pvq")
PVQ = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "pvq_nodes"]
VARIABLE_LOAD_DEVICES = ["clock", "inverter/bus3", "inverter/bus5", "meter/bus2", "meter/bus4", "meter/bus6",
                         "operator/operator", "substation"]


def pvq(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*PVQ, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pvq: error: "), proc.stderr
    return lines[0]


def test_create_show_check(tmp_path):
    created = pvq("keys", "create", "variable_load", cwd=tmp_path)
    assert created.returncode == 0, created.stderr
    path = tmp_path / "variable_load.keys.json"              # the default: <scenario name>.keys.json here
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    store = load_keystore(path)
    assert list(store.devices) == VARIABLE_LOAD_DEVICES
    secrets = [store.key(d).hex() for d in store.devices]
    for device in VARIABLE_LOAD_DEVICES:
        assert f"{device}" in created.stdout and store.fingerprint(device) in created.stdout

    shown = pvq("keys", "show", str(path), cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    for device in VARIABLE_LOAD_DEVICES:
        assert any(device in line and store.fingerprint(device) in line for line in shown.stdout.splitlines())
    shown_json = pvq("keys", "show", str(path), "--json", cwd=tmp_path)
    assert json.loads(shown_json.stdout)["devices"] == {d: store.fingerprint(d) for d in VARIABLE_LOAD_DEVICES}
    for text in (created.stdout, shown.stdout, shown_json.stdout):
        assert not any(secret in text for secret in secrets)   # never the keys themselves

    checked = pvq("keys", "check", str(path), "variable_load", cwd=tmp_path)
    assert checked.returncode == 0, checked.stderr
    assert "a key for every device" in checked.stdout


def test_create_refuses_to_overwrite_without_force(tmp_path):
    out = tmp_path / "site.json"
    assert pvq("keys", "create", "constant_q", "--out", str(out), cwd=tmp_path).returncode == 0
    before = out.read_bytes()
    line = _one_line_error(pvq("keys", "create", "constant_q", "--out", str(out), cwd=tmp_path))
    assert str(out) in line and "already exists" in line and "--force" in line
    assert out.read_bytes() == before
    forced = pvq("keys", "create", "constant_q", "--out", str(out), "--force", cwd=tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert out.read_bytes() != before
    assert stat.S_IMODE(out.stat().st_mode) == 0o600


def test_check_names_the_devices_without_a_key(tmp_path):
    """A keystore made for a one-plant scenario lacks the second inverter of variable_load."""
    doc = yaml.safe_load(shipped_scenarios()["variable_load"].read_text())
    doc["name"] = "one_plant"
    doc["plants"] = [p for p in doc["plants"] if p["bus"] == 3]
    doc["network"] = "thesis"
    scenario = tmp_path / "one_plant.yaml"
    scenario.write_text(yaml.safe_dump(doc, sort_keys=False))
    made = pvq("keys", "create", str(scenario), cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    path = tmp_path / "one_plant.keys.json"
    assert list(load_keystore(path).devices) == ["clock", "inverter/bus3", "meter/bus2", "meter/bus4",
                                                 "meter/bus6", "operator/operator", "substation"]

    proc = pvq("keys", "check", str(path), "variable_load", cwd=tmp_path)
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert "no key for inverter/bus5" in proc.stderr and "inverter/bus3, inverter/bus5, meter/bus2, meter/bus4, meter/bus6, substation, clock" in proc.stderr
    # the other way round: every device present, with one further key noted
    proc = pvq("keys", "check", str(tmp_path / "variable_load.keys.json"), str(scenario), cwd=tmp_path)
    assert proc.returncode == 2                                  # no such keystore yet
    assert pvq("keys", "create", "variable_load", cwd=tmp_path).returncode == 0
    proc = pvq("keys", "check", str(tmp_path / "variable_load.keys.json"), str(scenario), cwd=tmp_path)
    assert proc.returncode == 0 and "(1 further: inverter/bus5); operators: operator" in proc.stdout, proc.stdout


@pytest.mark.parametrize("argv, fragments", [
    (["keys", "create", "no_such_scenario"], ["no_such_scenario", "shipped scenarios"]),
    (["keys", "show", "absent.json"], ["absent.json", "no such file"]),
    (["keys", "check", "absent.json", "variable_load"], ["absent.json", "no such file"]),
    (["keys"], ["ACTION"]),
    (["keys", "create", "constant_q", "--out", "no_dir/k.json"], ["cannot write in no_dir"]),
])
def test_bad_usage_is_one_line_exit_2(tmp_path, argv, fragments):
    line = _one_line_error(pvq(*argv, cwd=tmp_path))
    for fragment in fragments:
        assert fragment in line, line


def test_show_refuses_a_world_readable_keystore(tmp_path):
    assert pvq("keys", "create", "constant_q", cwd=tmp_path).returncode == 0
    path = tmp_path / "constant_q.keys.json"
    path.chmod(0o644)
    line = _one_line_error(pvq("keys", "show", str(path), cwd=tmp_path))
    assert f"chmod 600 {path}" in line
    path.write_text("{not json")
    path.chmod(0o600)
    assert "not JSON" in _one_line_error(pvq("keys", "show", str(path), cwd=tmp_path))


def test_create_learns_operators_and_check_lists_them(tmp_path):
    made = pvq("keys", "create", "variable_load", "--out", "ops.json", "--operator", "alice", "--operator", "bob",
               cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    devices = list(load_keystore(tmp_path / "ops.json").devices)
    assert "operator/alice" in devices and "operator/bob" in devices and "operator/operator" not in devices
    checked = pvq("keys", "check", "ops.json", "variable_load", cwd=tmp_path)
    assert checked.returncode == 0 and checked.stdout.rstrip().endswith("operators: alice, bob"), checked.stdout
    bad = pvq("keys", "create", "variable_load", "--out", "bad.json", "--operator", "a b", cwd=tmp_path)
    assert "--operator: operator name 'a b'" in _one_line_error(bad)
    assert not (tmp_path / "bad.json").exists()
