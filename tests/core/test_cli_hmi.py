"""``pvq hmi`` and ``pvq run --hmi/--foxglove`` (issue 19): bad input is one line naming the option or folder,
never a traceback; the viewers a run starts are its own ``pvq hmi`` / ``pvq foxglove`` processes, drawing the
scenario's case."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from pvq_nodes.cli.hmi_cmd import listen_address
from pvq_nodes.core.scenario import load_scenario
from pvq_nodes.launch.viewers import viewer_commands


def pvq(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pvq_nodes", *argv], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("text, expected", [("8080", ("127.0.0.1", 8080)), ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                            ("localhost:0", ("localhost", 0))])
def test_listen_addresses_are_host_and_port(text, expected):
    assert listen_address(text) == expected


@pytest.mark.parametrize("text", ["abc", "70000", "host:", "-1"])
def test_a_bad_listen_address_is_refused(text):
    with pytest.raises(argparse.ArgumentTypeError, match=r"\[HOST:\]PORT"):
        listen_address(text)


@pytest.mark.parametrize("argv, message, code", [
    (["run", "variable_load", "--hmi", "abc"], "argument --hmi: expected [HOST:]PORT", 2),
    (["hmi", "--listen", "70000"], "argument --listen: expected [HOST:]PORT with a port 0-65535", 2),
    (["hmi", "--bag", "/nonexistent/run"], "bag /nonexistent/run does not exist", 2),
])
def test_bad_input_is_one_line(argv, message, code):
    done = pvq(*argv)
    assert done.returncode == code and message in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_a_folder_without_a_bag_and_a_missing_case_are_named(tmp_path):
    done = pvq("hmi", "--bag", str(tmp_path), "--timeout", "1")
    assert done.returncode == 1 and f"bag {tmp_path}" in done.stderr and "not a rosbag2 bag" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_run_starts_its_viewers_on_the_scenarios_case():
    scenario = load_scenario("variable_load")
    hmi, foxglove = viewer_commands(scenario, hmi=("127.0.0.1", 8080), foxglove=("127.0.0.1", 8765), python="py")
    assert hmi[:4] == ["py", "-m", "pvq_nodes", "hmi"]
    assert hmi[hmi.index("--network") + 1] == str(scenario.network_path) and "127.0.0.1:8080" in hmi
    assert float(hmi[hmi.index("--duration") + 1]) == scenario.duration_s
    assert foxglove[3:] == ["foxglove", "--host", "127.0.0.1", "--port", "8765"]
    assert viewer_commands(scenario) == []


def test_a_bag_with_nothing_the_hmi_shows_is_an_error_before_the_page_starts(tmp_path):
    from pvq_nodes.ros.bag import BagWriter, make_typestore

    store = make_typestore()
    with BagWriter(tmp_path / "run" / "bag", store) as bag:
        bag.add_topic("/test/x", "std_msgs/msg/Float64")
        data = store.serialize_cdr(store.types["std_msgs/msg/Float64"](data=1.0), "std_msgs/msg/Float64")
        bag.write("/test/x", 1_000_000_000, data)
    done = pvq("hmi", "--bag", str(tmp_path / "run"), "--network", "thesis", "--timeout", "5")
    assert done.returncode == 1 and "none of the topics the HMI shows (topics: /test/x)" in done.stderr
    assert "serving" not in done.stderr and "Traceback" not in done.stderr, done.stderr
