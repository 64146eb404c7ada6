"""What a newcomer sees (issue 19): a bad ``ROS_DOMAIN_ID`` is one clear line and exit 2 from the graph commands,
never a traceback or Fast DDS's raw error (commands that join no graph do not care); a missing topic points at
``pvq topic list`` and the last run's domain; progress lines give the wall time and the time left."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from pvq_nodes.process.contract import domain_id_env_problem


@pytest.mark.parametrize("value, ok", [("", True), ("0", True), ("232", True), ("abc", False), ("999", False),
                                       ("-1", False), ("1.5", False)])
def test_the_domain_id_must_be_an_integer_within_0_to_232(value, ok):
    problem = domain_id_env_problem({"ROS_DOMAIN_ID": value})
    assert (problem == "") is ok
    if not ok:
        assert f"ROS_DOMAIN_ID={value!r}" in problem and "0..232" in problem


@pytest.mark.parametrize("argv", [["topic", "list"], ["node", "list"]])
def test_graph_commands_refuse_a_bad_domain_id_in_one_line(argv):
    done = subprocess.run([sys.executable, "-m", "pvq_nodes", *argv], capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, ROS_DOMAIN_ID="abc"))
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "is not a ROS domain id" in done.stderr and "Traceback" not in done.stderr


def test_a_command_without_a_graph_runs_whatever_the_domain_id():
    done = subprocess.run([sys.executable, "-m", "pvq_nodes", "pf", "thesis"], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, ROS_DOMAIN_ID="abc"))
    assert done.returncode == 0, done.stderr


def test_a_missing_topic_points_at_topic_list_and_the_last_runs_domain(tmp_path, monkeypatch):
    import json
    import time

    from pvq_nodes.cli.topic_cmd import missing_topic_hint

    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert missing_topic_hint(tmp_path) == "`pvq topic list` shows the topics on this domain"
    for name, domain in (("old", 120), ("new", 150)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"domain_id": domain}))
        time.sleep(0.01)
    assert missing_topic_hint(tmp_path).endswith(f"the last run here, {tmp_path / 'new'}, was on ROS_DOMAIN_ID=150")
    monkeypatch.setenv("ROS_DOMAIN_ID", "150")                   # already there: nothing to add
    assert missing_topic_hint(tmp_path) == "`pvq topic list` shows the topics on this domain"


def test_progress_lines_say_the_wall_time_and_the_time_left():
    from pvq_nodes.launch.execution import _Progress

    line = _Progress(None, 86400.0, 1.0).line
    assert line(3600.0, 40.0, 90.0) == "  t = 3600.00 / 86400.00 s sim  (rtf 40.00, 2 min wall)"   # < 5 %: no guess
    assert line(43200.0, 40.0, 1000.0).endswith("(rtf 40.00, 17 min wall, about 17 min to go)")
    assert line(86400.0, 40.0, 2000.0).endswith("33 min wall)")                       # done: nothing left
    assert line(10.0, 1.0, 0.5).endswith("0.5 s wall)")                                # too early to project
