"""A bad ``ROS_DOMAIN_ID`` is one clear line and exit 2 from the graph commands, never a traceback or Fast DDS's
raw error (issue 19); commands that do not join a graph do not care."""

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
