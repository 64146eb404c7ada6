"""pvq's Fast DDS participant profile: the file, and how it is named in the environment of a run."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from pvq_nodes.launch.supervisor import launch_environment
from pvq_nodes.ros.dds_profile import PROFILE_PATH, PROFILES_FILE_VAR, use_pvq_profile

NS = {"f": "http://www.eprosima.com"}


def test_profile_is_the_default_participant_profile_with_type_propagation_disabled():
    root = ET.parse(PROFILE_PATH).getroot()
    participants = root.findall("f:profiles/f:participant", NS)
    defaults = [p for p in participants if p.get("is_default_profile") == "true"]
    assert len(defaults) == 1, "exactly one default participant profile"
    properties = {p.findtext("f:name", namespaces=NS): p.findtext("f:value", namespaces=NS)
                  for p in defaults[0].findall("f:rtps/f:propertiesPolicy/f:properties/f:property", NS)}
    assert properties == {"fastdds.type_propagation": "disabled"}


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
