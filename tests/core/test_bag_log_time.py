"""``report.bag_log_time`` (issue 19): the recorder's parameter from the scenario, and a bad value named."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.interfaces import Nodetype

from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.node_params import node_parameters
from pvq_nodes.ros.bag import cdr_leading_stamp_ns, leads_with_stamp, make_typestore


def test_the_recorder_gets_the_log_time_the_report_section_names():
    assert "log_time" not in node_parameters(load_scenario("variable_load"))["recorder"]["ros__parameters"]
    sim = load_scenario("variable_load", overrides={"report": {"bag_log_time": "sim"}})
    assert sim.bag_log_time == "sim"
    assert node_parameters(sim)["recorder"]["ros__parameters"]["log_time"] == "sim"
    with pytest.raises(ScenarioError, match=r"report\.bag_log_time.*must be one of receive, sim, got 'wall'"):
        load_scenario("variable_load", overrides={"report": {"bag_log_time": "wall"}})


def test_the_stamp_leading_a_message_is_read_from_its_cdr_without_deserialising_it():
    store = make_typestore()
    header = store.types["std_msgs/msg/Header"]
    time_type = store.types["builtin_interfaces/msg/Time"]
    state = store.types["pvq_msgs/msg/FeederState"]
    assert leads_with_stamp(store, "pvq_msgs/msg/FeederState") and leads_with_stamp(store, "rosgraph_msgs/msg/Clock")
    assert leads_with_stamp(store, "pvq_msgs/msg/InverterTelemetry")     # constants before the header
    assert not leads_with_stamp(store, "pvq_msgs/msg/StepAck")
    fields = {name: _zero(store, kind) for name, kind in store.fielddefs["pvq_msgs/msg/FeederState"][1][1:]}
    message = state(header=header(stamp=time_type(sec=12, nanosec=345_000_000), frame_id="feeder"), **fields)
    data = store.serialize_cdr(message, "pvq_msgs/msg/FeederState")
    assert cdr_leading_stamp_ns(data) == 12_345_000_000
    big_endian = store.serialize_cdr(message, "pvq_msgs/msg/FeederState", little_endian=False)
    assert cdr_leading_stamp_ns(big_endian) == 12_345_000_000
    assert cdr_leading_stamp_ns(data[:8]) is None


def _zero(store, kind):
    """A default value of one field (rosbags needs each given)."""
    nodetype, details = kind
    if nodetype == Nodetype.BASE:
        return "" if details[0] == "string" else (False if details[0] == "bool" else 0)
    if nodetype in (Nodetype.SEQUENCE, Nodetype.ARRAY):
        return np.zeros(0 if nodetype == Nodetype.SEQUENCE else details[1])
    raise AssertionError(f"unexpected field kind {kind}")
