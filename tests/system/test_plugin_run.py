"""Plug-in controllers over real DDS (issue 18, docs/controllers.md): ``pvq run variable_load`` with
``dispatch.mode: plugin``.

- The controller of docs/controllers.md, taken from the doc's first Python block and nothing else, in a folder
  of its own that is the run's working directory: every dispatch gives each plant 0.8 of the Q it has left at
  its measured P, with the plug-in's status word, and the run is ok.
- The shipped exact-OPF plug-in issues the thesis' commands (section 5.3), as the built-in dispatcher does.
- The skeleton ``pvq controller new`` writes runs as it is.
- A controller that does not import is refused before anything starts, naming dispatch.controller.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
from pathlib import Path

import pytest

from tests.system.helpers import dispatch_at, domain_ids, pvq_command, read_log, read_summary

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
RUN_TIMEOUT_S = 400
domain_id = domain_ids(11, 60, offset=47)
#: thesis 5.3 at the dispatches (tests/system/test_run.py)
EXPECTED = {0.5: (0.4999, 0.4999), 1.0: (0.4999, 0.2775), 1.5: (0.1851, -0.4999)}


def pvq_in(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(pvq_command(*args), capture_output=True, text=True, timeout=RUN_TIMEOUT_S, cwd=folder,
                          env=dict(os.environ))


def test_the_documented_controller_drives_the_thesis_scenario(tmp_path: Path):
    doc = (REPO / "docs" / "controllers.md").read_text()
    code = re.search(r"```python\n(.*?)```", doc, re.S).group(1)
    (tmp_path / "my_controller.py").write_text(code)
    out = tmp_path / "run"
    done = pvq_in(tmp_path, "run", "variable_load", "--set", "dispatch.mode=plugin", "--set",
                  "dispatch.controller=my_controller:HalfHeadroom", "--set", "dispatch.options={share: 0.8}",
                  "--pace", "lockstep", "--out", str(out), "--domain-id", str(domain_id()), "--no-plots")
    assert done.returncode == 0, done.stderr[-4000:]
    summary = read_summary(out)
    # lock-step: a real-time run on a loaded host may record fewer samples than sent and be "degraded" (seen
    # in CI: 90 of 100 inverter samples), which says nothing about the controller
    assert summary["result"] == "ok", summary.get("degraded_reasons")
    assert len(summary["dispatches"]) == 8
    for d in summary["dispatches"]:
        assert d["success"] and d["status"] == "half_headroom", d
        for bus in ("3", "5"):
            p_mw = d["inputs"]["pv_p_mw"][bus]
            assert d["q_cmd_mvar"][bus] == pytest.approx(0.8 * math.sqrt(0.5 ** 2 - p_mw ** 2), abs=1e-9), d
    assert "plug-in controller my_controller:HalfHeadroom built" in read_log(out, "opf_dispatcher")


def test_the_skeleton_of_pvq_controller_new_runs_as_it_is(tmp_path: Path):
    """``pvq controller new my_algo`` then ``pvq run my_algo/my_algo.yaml``, from the folder that holds it."""
    made = pvq_in(tmp_path, "controller", "new", "my_algo")
    assert made.returncode == 0, made.stderr
    out = tmp_path / "run"
    done = pvq_in(tmp_path, "run", "my_algo/my_algo.yaml", "--pace", "lockstep", "--out", str(out),
                  "--domain-id", str(domain_id()), "--no-plots")
    assert done.returncode == 0, done.stderr[-4000:]
    summary = read_summary(out)
    assert summary["result"] == "ok", summary.get("degraded_reasons")
    assert summary["dispatches"] and all(d["status"] == "my_algo" for d in summary["dispatches"])
    last = summary["dispatches"][-1]
    p_mw = last["inputs"]["pv_p_mw"]["5"]
    assert last["q_cmd_mvar"]["5"] == pytest.approx(0.5 * math.sqrt(0.5 ** 2 - p_mw ** 2), abs=1e-9)


def test_the_exact_opf_plugin_issues_the_thesis_commands(tmp_path: Path):
    out = tmp_path / "run"
    done = pvq_in(tmp_path, "run", "variable_load", "--set", "dispatch.mode=plugin", "--set",
                  "dispatch.controller=pvq_nodes.core.controllers.opf:ExactOpf", "--out", str(out),
                  "--domain-id", str(domain_id()), "--no-plots")
    assert done.returncode == 0, done.stderr[-4000:]
    summary = read_summary(out)
    for t_s, expected in EXPECTED.items():
        issued = dispatch_at(summary, t_s, out)
        assert [issued["q_cmd_mvar"]["3"], issued["q_cmd_mvar"]["5"]] == pytest.approx(list(expected), abs=2e-3)
        assert issued["status"] == "Solve_Succeeded"


def test_a_controller_that_does_not_import_is_refused_before_the_run(tmp_path: Path):
    (tmp_path / "broken_controller.py").write_text("import numpy\nraise RuntimeError('half-written')\n")
    done = pvq_in(tmp_path, "run", "variable_load", "--set", "dispatch.mode=plugin", "--set",
                  "dispatch.controller=broken_controller:Mine", "--out", str(tmp_path / "run"), "--no-plots")
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    assert "dispatch.controller: broken_controller:Mine: module 'broken_controller' does not import: " \
           "RuntimeError: half-written" in done.stderr
    assert not (tmp_path / "run").exists()
