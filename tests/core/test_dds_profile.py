"""pvq's Fast DDS participant profile: the file, and how it is named in the environment of a run."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from pvq_nodes.process.contract import PROFILE_PATH, PROFILES_FILE_VAR, launch_environment, use_pvq_profile

NS = {"f": "http://www.eprosima.com"}


def test_profile_is_the_default_participant_profile_with_type_propagation_disabled():
    root = ET.parse(PROFILE_PATH).getroot()
    participants = root.findall("f:profiles/f:participant", NS)
    defaults = [p for p in participants if p.get("is_default_profile") == "true"]
    assert len(defaults) == 1, "exactly one default participant profile"
    properties = {p.findtext("f:name", namespaces=NS): p.findtext("f:value", namespaces=NS)
                  for p in defaults[0].findall("f:rtps/f:propertiesPolicy/f:properties/f:property", NS)}
    assert properties == {"fastdds.type_propagation": "disabled"}


def test_profile_announces_participants_often_enough_for_a_stalled_peer():
    """Periodic announcements every 0.5 s (Fast DDS: 3 s), 10 initial ones 50 ms apart, dropped after 10 s."""
    root = ET.parse(PROFILE_PATH).getroot()
    [default] = [p for p in root.findall("f:profiles/f:participant", NS) if p.get("is_default_profile") == "true"]
    config = default.find("f:rtps/f:builtin/f:discovery_config", NS)

    def seconds(path: str) -> float:
        node = config.find(path, NS)
        return int(node.findtext("f:sec", "0", NS)) + int(node.findtext("f:nanosec", "0", NS)) / 1e9

    assert seconds("f:leaseAnnouncement") == 0.5
    assert seconds("f:initialAnnouncements/f:period") == 0.05
    assert int(config.findtext("f:initialAnnouncements/f:count", namespaces=NS)) == 10
    assert seconds("f:leaseDuration") == 10.0


SPAWN_A_NODE = """
import rclpy
from rclpy.node import Node
rclpy.init()
Node("profile_check").destroy_node()
rclpy.shutdown()
"""


@pytest.mark.ros
def test_fast_dds_reads_the_profile_without_an_error():
    """Fast DDS only logs a profile it cannot parse (XMLPARSER Error) and goes on with its defaults."""
    env = dict(os.environ, ROS_DOMAIN_ID="57", **{PROFILES_FILE_VAR: str(PROFILE_PATH)})
    done = subprocess.run([sys.executable, "-c", SPAWN_A_NODE], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "XMLPARSER" not in done.stderr and "Error" not in done.stderr, done.stderr


def test_profile_is_named_unless_the_environment_names_one():
    env: dict[str, str] = {}
    assert use_pvq_profile(env) == str(PROFILE_PATH)
    assert env == {PROFILES_FILE_VAR: str(PROFILE_PATH)}
    own = {PROFILES_FILE_VAR: "/etc/site/dds.xml"}
    assert use_pvq_profile(own) == "/etc/site/dds.xml"
    assert own == {PROFILES_FILE_VAR: "/etc/site/dds.xml"}
    empty = {PROFILES_FILE_VAR: ""}            # set but empty counts as unset, as for Fast DDS
    assert use_pvq_profile(empty) == str(PROFILE_PATH)


def test_launch_environment_names_the_profile_and_keeps_the_callers():
    assert launch_environment(5, base={"PATH": "/bin"})[PROFILES_FILE_VAR] == str(PROFILE_PATH)
    kept = launch_environment(5, base={PROFILES_FILE_VAR: "/etc/site/dds.xml"})
    assert kept[PROFILES_FILE_VAR] == "/etc/site/dds.xml"


@pytest.mark.parametrize("n_devices, period_ns", [(0, 1_000_000), (5, 1_000_000), (100, 5_000_000),
                                                   (184, 9_200_000), (1000, 20_000_000)])
def test_the_lockstep_heartbeat_grows_with_the_devices_within_its_bounds(n_devices, period_ns):
    from pvq_nodes.process.contract import lockstep_heartbeat_ns, lockstep_profile_text

    assert lockstep_heartbeat_ns(n_devices) == period_ns
    text = lockstep_profile_text(period_ns)
    assert text.count(f"<nanosec>{period_ns}</nanosec></heartbeat_period>") == 1
