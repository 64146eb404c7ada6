"""``pvq controller new NAME``: the real ``pvq`` command of the venv in a subprocess; the skeleton it writes
loads as a scenario, and its own tests pass."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from pvq_nodes.core.scenario import load_scenario

_SCRIPT = Path(sys.executable).with_name("pvq")
PVQ = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "pvq_nodes"]


def pvq(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*PVQ, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_the_skeleton_loads_runs_its_tests_and_names_its_class(tmp_path: Path):
    done = pvq("controller", "new", "my_volt_var", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    folder = tmp_path / "my_volt_var"
    assert sorted(p.name for p in folder.iterdir()) == ["README.md", "my_volt_var.py", "my_volt_var.yaml",
                                                        "test_my_volt_var.py"]
    assert "pvq run my_volt_var/my_volt_var.yaml" in done.stdout
    scenario = load_scenario(folder / "my_volt_var.yaml")
    assert scenario.dispatch.controller == "my_volt_var:MyVoltVar" and scenario.dispatch.mode.value == "plugin"
    assert scenario.loads == load_scenario("variable_load").loads          # the base scenario's, unchanged
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(folder)],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert tests.returncode == 0 and "2 passed" in tests.stdout, tests.stdout + tests.stderr


def test_the_skeleton_s_test_fails_for_a_controller_that_breaks_the_rules(tmp_path: Path):
    """The generated test can fail: a controller asking for more Q than the plants have is caught."""
    assert pvq("controller", "new", "greedy", cwd=tmp_path).returncode == 0
    module = tmp_path / "greedy" / "greedy.py"
    module.write_text(module.read_text().replace("self.share * inputs.q_max_mvar[bus]", "2.0"))
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "greedy")],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert tests.returncode == 1 and "1 failed" in tests.stdout, tests.stdout


def test_bad_names_an_existing_folder_and_a_bad_base_are_refused(tmp_path: Path):
    for name in ("My", "class", "1x", "a-b"):
        bad = pvq("controller", "new", name, cwd=tmp_path)
        assert bad.returncode == 2 and f"NAME {name!r}" in bad.stderr, bad.stderr
    assert pvq("controller", "new", "mine", cwd=tmp_path).returncode == 0
    again = pvq("controller", "new", "mine", cwd=tmp_path)
    assert again.returncode == 2 and "already exists" in again.stderr
    assert pvq("controller", "new", "mine", "--force", "--base", "constant_q", cwd=tmp_path).returncode == 0
    assert yaml.safe_load((tmp_path / "mine" / "mine.yaml").read_text())["description"].startswith("constant_q")
    base = pvq("controller", "new", "other", "--base", "no_such_scenario", cwd=tmp_path)
    assert base.returncode == 2 and "--base no_such_scenario" in base.stderr
