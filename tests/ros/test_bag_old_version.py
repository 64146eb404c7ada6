"""``pvq bag echo`` of a bag recorded with an older version of a message (LoadMeterTelemetry before its
``auth_tag``, issue 16): the current rclpy class cannot read its bytes, so the messages are decoded with the
definition embedded in the bag, and printed without the missing field, instead of a Fast CDR traceback.
"""

from __future__ import annotations

import subprocess
import sys

import numpy
import pytest

pytest.importorskip("pvq_msgs.msg")

pytestmark = pytest.mark.ros

#: LoadMeterTelemetry as it was before the auth_tag field (the fields, in order, that the bytes below carry)
OLD_DEFINITION = """std_msgs/Header header
uint32 sequence
uint32 bus
float64 p_mw
float64 q_mvar
float64 v_pu
string[] breaker_names
bool[] breaker_closed
"""


def test_bag_echo_reads_a_message_of_an_older_version(tmp_path):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from pvq_nodes.ros.bag.writer import BagWriter

    store = get_typestore(Stores.ROS2_KILTED)
    store.register(get_types_from_msg(OLD_DEFINITION, "pvq_msgs/msg/LoadMeterTelemetry"))
    old = store.types["pvq_msgs/msg/LoadMeterTelemetry"]
    header = store.types["std_msgs/msg/Header"](stamp=store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=5),
                                               frame_id="meter_bus4")
    msg = old(header=header, sequence=7, bus=4, p_mw=3.0, q_mvar=1.7, v_pu=0.99, breaker_names=["BRK4a"],
              breaker_closed=numpy.array([True]))
    bag = tmp_path / "old"
    with BagWriter(bag, store) as writer:
        writer.add_topic("/meter/bus4/telemetry", "pvq_msgs/msg/LoadMeterTelemetry")
        writer.write("/meter/bus4/telemetry", 1_000_000_005, store.serialize_cdr(msg, old.__msgtype__))
    done = subprocess.run([sys.executable, "-m", "pvq_nodes", "bag", "echo", str(bag), "/meter/bus4/telemetry"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert "sequence: 7\n" in done.stdout and "q_mvar: 1.7\n" in done.stdout and "- BRK4a\n" in done.stdout
    assert "auth_tag" not in done.stdout
