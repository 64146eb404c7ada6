"""``pvq foxglove`` on a running run (issue 19): a WebSocket client speaking the Foxglove protocol (subprotocol
``foxglove.sdk.v1``, what foxglove-sdk 0.30's server speaks and the Foxglove app connects with) sees the run's
topics advertised with their ROS 2 message definitions, subscribes to /grid/state and gets CDR that decodes to
the feeder's six buses, logged at its header stamp (sim time), from the first message on."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import pytest

from pvq_nodes.ros.bag.typestore import make_typestore
from tests.system.helpers import Launched, domain_ids

pytestmark = pytest.mark.ros
websockets_sync = pytest.importorskip("websockets.sync.client")

RUN_TIMEOUT_S = 300
domain_id = domain_ids(11, 60, offset=61)


def test_foxglove_clients_see_the_runs_topics_and_decode_them(tmp_path: Path, monkeypatch):
    domain = domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    port = 18765 + os.getpid() % 1000
    run = Launched("run", "variable_load", "--domain-id", str(domain), "--out", str(tmp_path / "run"), "--no-plots",
                   "--pace", "realtime", "--rtf", "1", "--set", "duration_s=40")
    bridge = None
    try:
        run.wait_for_sim_time(1.0, RUN_TIMEOUT_S)
        bridge = Launched("foxglove", "--port", str(port), "--timeout", "60")
        bridge.wait_for_line(f"serving ws://127.0.0.1:{port}", 60)
        bridge.wait_for(lambda: any("/grid/state" in line for line in bridge.lines), 60, "/grid/state bridged")
        with websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                     open_timeout=30) as ws:
            channels: dict[str, dict] = {}
            wanted = {"/grid/state", "/inverter/bus5/telemetry"}   # advertised over one or more frames
            while not wanted <= channels.keys():
                frame = ws.recv(timeout=30)
                if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
                    channels.update({c["topic"]: c for c in json.loads(frame)["channels"]})
            grid = channels["/grid/state"]
            assert grid["encoding"] == "cdr" and grid["schemaEncoding"] == "ros2msg"
            assert grid["schemaName"] == "pvq_msgs/msg/FeederState" and "float64[] v_pu" in grid["schema"]
            assert "/inverter/bus5/telemetry" in channels and "/physics/step" not in channels
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": grid["id"]}]}))
            while True:
                frame = ws.recv(timeout=30)
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    break
        subscription, log_time_ns = struct.unpack_from("<IQ", frame, 1)
        state = make_typestore().deserialize_cdr(frame[13:], "pvq_msgs/msg/FeederState")
        assert subscription == 7 and len(state.v_pu) == 6 and list(state.bus) == [1, 2, 3, 4, 5, 6]
        assert log_time_ns == state.header.stamp.sec * 1_000_000_000 + state.header.stamp.nanosec   # sim time
        assert 1.0 <= log_time_ns * 1e-9 <= 40.0
    finally:
        if bridge is not None:
            bridge.kill()
        run.kill()
