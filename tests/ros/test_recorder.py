"""recorder_node and the bag tools, with real publisher and recorder processes over DDS.

Oracles: the publishers' own counters (a reliable topic must arrive complete and in order), the values they
published, rclpy's advertised type hash, rosbags' ``AnyReader`` (an independent reader of the bag) and the
QoS the publishers were created with.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.ros

pytest.importorskip("pvq_msgs.msg")

STATUS_VALUES = {
    "header": {"stamp": {"sec": 5, "nanosec": 250}, "frame_id": "opf"},
    "dispatch_id": 20, "enabled": True, "solver_status": "Solve_Succeeded", "success": True,
    "iterations": 11, "solve_ms": 12.5, "cycle_ms": 14.0, "objective_losses_kw": 87.25, "v_substation_pu": 1.02,
    "opf_bus": [1, 2], "opf_v_pu": [1.02, 1.01], "inverter_bus": [3, 5], "inverter_p_mw": [0.45, 0.4], "inverter_input_age_s": [0.02, -1.0],
    "inverter_link_state": [0, 1], "inverter_available": [True, True],
    "q_cmd_mvar": [0.2, -0.1], "load_bus": [4], "load_p_mw": [3.0], "load_q_mvar": [1.7],
    "load_input_age_s": [0.04], "load_link_state": [0], "missing_inputs": [], "unavailable_inputs": [],
    "estimate_id": 3, "alarm": 0, "alarm_text": "", "refusal_input": ["inverter/bus5"], "refusal_kind": ["future"],
    "refusal_count": [2],
}
FEEDER_VALUES = {"converged": True, "bus": [1, 2, 3], "v_pu": [1.03, 1.0, 0.97], "losses_kw": 42.5}
TELEMETRY_VALUES = {"bus": 3, "p_mw": 0.45, "q_mvar": 0.1, "s_rating_mva": 0.5, "v_pu": 1.01}
#: Publisher specs (tests/ros/conftest.py PUBLISHER_SCRIPT): feeder states counting up in ``iterations`` from the
#: first subscription on, so that a reliable topic's record can be checked complete and in order; telemetry.
FEEDER_PUBLISHER = {"topic": "/grid/state", "type": "pvq_msgs/msg/FeederState", "qos": "STATE_QOS",
                    "messages": [FEEDER_VALUES], "mode": "counter", "counter_field": "iterations",
                    "wait_for_subscribers": 1, "period_s": 0.02}
TELEMETRY_PUBLISHER = {"topic": "/inverter/bus3/telemetry", "type": "pvq_msgs/msg/InverterTelemetry",
                       "qos": "TELEMETRY_QOS", "messages": [TELEMETRY_VALUES], "period_s": 0.02}

RECORD_TIMEOUT_S = 30.0


def _recorder(processes, bag: Path, *extra_params: str, name: str = "recorder"):
    params = ["-p", f"output_dir:={bag}", "-p", "discovery_period_s:=0.2", *extra_params]
    return processes.python("-m", "pvq_nodes.nodes.recorder_node", "--ros-args", *params, name=name)


def _feeder_and_telemetry(processes, probe):
    """Start the :data:`FEEDER_PUBLISHER` (returned) and the :data:`TELEMETRY_PUBLISHER`; wait until both topics
    are discovered."""
    feeder_pub = processes.publisher(FEEDER_PUBLISHER, name="feeder_pub")
    processes.publisher(TELEMETRY_PUBLISHER, name="telemetry_pub")
    probe.wait_for_topic("/grid/state")
    probe.wait_for_topic("/inverter/bus3/telemetry")
    return feeder_pub


def _published(process) -> int:
    lines = [line for line in process.stdout.splitlines() if line.startswith("PUBLISHED ")]
    return int(lines[-1].split()[1]) if lines else 0


def _read_bag(bag: Path) -> dict[str, list[tuple[int, object]]]:
    from rosbags.highlevel import AnyReader

    messages: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag]) as reader:  # no typestore given: the definitions embedded in the bag are used
        for connection, timestamp, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(
                (timestamp, reader.deserialize(raw, connection.msgtype)))
        connections = {c.topic: c for c in reader.connections}
    return messages, connections


def test_recorder_records_every_topic_and_closes_the_bag_on_sigint(processes, probe, wait_until,
                                                                   tmp_path: Path) -> None:
    from rosbags.interfaces import QosDurability, QosReliability, QosTime

    status_pub = processes.publisher(
        {"topic": "/dispatcher/status", "type": "pvq_msgs/msg/DispatcherStatus", "qos": "STATUS_QOS",
         "messages": [STATUS_VALUES], "mode": "once", "period_s": 0.02}, name="status_pub")
    feeder_pub = processes.publisher(FEEDER_PUBLISHER, name="feeder_pub")
    processes.publisher(TELEMETRY_PUBLISHER, name="telemetry_pub")
    processes.publisher(
        {"topic": "/clock", "type": "rosgraph_msgs/msg/Clock", "qos": "CLOCK_QOS",
         "messages": [{"clock": {"sec": 7, "nanosec": 5}}], "period_s": 0.02}, name="clock_pub")
    for topic in ("/dispatcher/status", "/grid/state", "/inverter/bus3/telemetry", "/clock"):
        probe.wait_for_topic(topic)
    wait_until(lambda: _published(status_pub) == 1, RECORD_TIMEOUT_S, "the status message to be published")
    hashes = {topic: str(probe.node.get_publishers_info_by_topic(topic)[0].topic_type_hash)
              for topic in ("/dispatcher/status", "/grid/state")}

    bag = tmp_path / "run_bag"
    wall_start_ns = time.time_ns()
    recorder = _recorder(processes, bag)
    for topic in ("/dispatcher/status", "/grid/state", "/inverter/bus3/telemetry", "/clock"):
        wait_until(lambda: f"first message on {topic}" in recorder.stderr, RECORD_TIMEOUT_S,
                   f"the recorder's first message on {topic}")
    wait_until(lambda: _published(feeder_pub) >= 25, RECORD_TIMEOUT_S, "25 feeder states")
    recorder.signal(signal.SIGINT)
    assert recorder.wait(20) == 0, recorder.stderr
    wall_end_ns = time.time_ns()
    assert f"closed {bag}:" in recorder.stderr

    messages, connections = _read_bag(bag)
    assert {t: c.msgtype for t, c in connections.items() if not t.startswith(("/rosout", "/parameter"))} == {
        "/dispatcher/status": "pvq_msgs/msg/DispatcherStatus", "/grid/state": "pvq_msgs/msg/FeederState",
        "/inverter/bus3/telemetry": "pvq_msgs/msg/InverterTelemetry", "/clock": "rosgraph_msgs/msg/Clock"}

    # reliable topic: complete and in order from the first message after the recorder matched
    counters = [m.iterations for _, m in messages["/grid/state"]]
    assert len(counters) >= 1
    assert counters == list(range(len(counters)))
    first = messages["/grid/state"][0][1]
    assert list(first.v_pu) == FEEDER_VALUES["v_pu"] and first.losses_kw == 42.5 and first.converged

    # transient-local status published before the recorder started: recorded once, values intact
    assert len(messages["/dispatcher/status"]) == 1
    status = messages["/dispatcher/status"][0][1]
    assert status.solver_status == "Solve_Succeeded" and status.dispatch_id == 20
    assert list(status.q_cmd_mvar) == [0.2, -0.1] and status.header.frame_id == "opf"

    assert messages["/inverter/bus3/telemetry"] and messages["/clock"]
    assert messages["/clock"][0][1].clock.sec == 7

    # receive timestamps: wall clock, inside the recording, non-decreasing per topic
    for topic, rows in messages.items():
        stamps = [t for t, _ in rows]
        assert stamps == sorted(stamps), topic
        if topic != "/rosout":  # /rosout replays history with the original stamps
            assert wall_start_ns - 10**9 <= stamps[0] and stamps[-1] <= wall_end_ns, topic

    # the publishers' QoS is stored as the offered profile
    def offered(topic: str):
        return connections[topic].ext.offered_qos_profiles

    assert [q.reliability for q in offered("/grid/state")] == [QosReliability.RELIABLE]
    assert [q.durability for q in offered("/grid/state")] == [QosDurability.VOLATILE]
    assert [q.durability for q in offered("/dispatcher/status")] == [QosDurability.TRANSIENT_LOCAL]
    assert [q.reliability for q in offered("/inverter/bus3/telemetry")] == [QosReliability.BEST_EFFORT]
    assert [q.reliability for q in offered("/clock")] == [QosReliability.BEST_EFFORT]
    assert offered("/grid/state")[0].deadline == QosTime(9223372036, 854775807)  # infinite, as DDS reports

    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["version"] == 9 and metadata["storage_identifier"] == "mcap"
    by_topic = {t["topic_metadata"]["name"]: t for t in metadata["topics_with_message_count"]}
    for topic, type_hash in hashes.items():  # rclpy's advertised hash == the hash of the registered .msg
        assert by_topic[topic]["topic_metadata"]["type_description_hash"] == type_hash
    for topic, rows in messages.items():
        assert by_topic[topic]["message_count"] == len(rows)

    # pvq bag info / echo / plot on the same bag
    info = processes.run_pvq("bag", "info", str(bag))
    assert info.returncode == 0, info.stderr
    total = sum(len(rows) for rows in messages.values())
    assert f"\nMessages:          {total}\n" in info.stdout
    assert "\nStorage id:        mcap\n" in info.stdout
    assert (f"Topic: /grid/state | Type: pvq_msgs/msg/FeederState | Count: {len(counters)} | "
            f"Serialization Format: cdr") in info.stdout
    assert "Topic: /dispatcher/status | Type: pvq_msgs/msg/DispatcherStatus | Count: 1 |" in info.stdout

    echoed = processes.run_pvq("bag", "echo", str(bag), "/dispatcher/status")
    assert echoed.returncode == 0, echoed.stderr
    assert echoed.stdout.endswith("---\n")
    assert yaml.safe_load(echoed.stdout.removesuffix("---\n")) == STATUS_VALUES

    csv_run = processes.run_pvq("bag", "echo", str(bag), "/grid/state", "--csv", "--field", "header", "-n", "2")
    assert csv_run.stdout == "0,0,\n0,0,\n"

    png = tmp_path / "plot.png"
    plot = processes.run_pvq("bag", "plot", str(bag), "--topic", "/grid/state", "--field", "iterations",
                             "--field", "v_pu", "--topic", "/inverter/bus3/telemetry", "--out", str(png))
    assert plot.returncode == 0, plot.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    bad_field = processes.run_pvq("bag", "plot", str(bag), "--topic", "/grid/state", "--field", "nope")
    assert bad_field.returncode == 2 and "no field 'nope'" in bad_field.stderr
    bad_topic = processes.run_pvq("bag", "echo", str(bag), "/not/recorded")
    assert bad_topic.returncode == 2 and "has no topic /not/recorded" in bad_topic.stderr


def test_recorder_with_a_topic_list_closes_on_sigterm(processes, probe, wait_until, tmp_path: Path) -> None:
    _feeder_and_telemetry(processes, probe)

    bag = tmp_path / "only_state"
    recorder = _recorder(processes, bag, "-p", "topics:=['grid/state']")
    wait_until(lambda: "first message on /grid/state" in recorder.stderr, RECORD_TIMEOUT_S,
               "the recorder's first message")
    recorder.signal(signal.SIGTERM)
    assert recorder.wait(20) == 0, recorder.stderr

    messages, connections = _read_bag(bag)
    assert list(connections) == ["/grid/state"]
    counters = [m.iterations for _, m in messages["/grid/state"]]
    assert counters == list(range(len(counters))) and counters


def test_recorder_refuses_an_existing_output_dir(processes, tmp_path: Path) -> None:
    existing = tmp_path / "old_bag"
    existing.mkdir()
    (existing / "keep.txt").write_text("precious")
    recorder = _recorder(processes, existing)
    assert recorder.wait(30) == 2
    assert f"{existing} exists already; refusing to overwrite it" in recorder.stderr
    assert len(recorder.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in existing.iterdir()) == ["keep.txt"]

    missing = processes.python("-m", "pvq_nodes.nodes.recorder_node", name="no_dir")  # output_dir not given
    assert missing.wait(30) == 2
    assert "parameter 'output_dir'" in missing.stderr and len(missing.stderr.strip().splitlines()) == 1


def test_recorder_skips_a_type_without_definition_and_records_the_rest(
        ros_domain, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Definitions available for FeederState only: InverterTelemetry is logged and skipped, never fatal."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from pvq_msgs.msg import FeederState, InverterTelemetry
    from pvq_nodes.nodes.recorder_node import RecorderNode
    from pvq_nodes.ros.bag import typestore as typestore_module
    from pvq_nodes.ros.qos import STATE_QOS, TELEMETRY_QOS

    definitions = tmp_path / "msgs"
    definitions.mkdir()
    (definitions / "FeederState.msg").write_text((typestore_module.pvq_msg_dir() / "FeederState.msg").read_text())
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "empty_prefix"))
    monkeypatch.setattr(typestore_module, "SOURCE_MSGS_DIR", definitions)

    context = Context()
    rclpy.init(args=[], context=context)
    executor = SingleThreadedExecutor(context=context)
    bag = tmp_path / "partial"
    try:
        publisher_node = Node("partial_pub", context=context)
        state_pub = publisher_node.create_publisher(FeederState, "/grid/state", STATE_QOS)
        telemetry_pub = publisher_node.create_publisher(InverterTelemetry, "/inverter/bus3/telemetry",
                                                        TELEMETRY_QOS)
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter("output_dir", value=str(bag)), Parameter("discovery_period_s", value=0.05)])
        executor.add_node(publisher_node)
        executor.add_node(recorder)

        def spin_until(predicate, what: str) -> None:
            deadline = time.monotonic() + RECORD_TIMEOUT_S
            while not predicate():
                if time.monotonic() > deadline:
                    pytest.fail(f"timed out waiting for {what}")
                state_pub.publish(FeederState(iterations=7))
                telemetry_pub.publish(InverterTelemetry(bus=3))
                executor.spin_once(timeout_sec=0.02)

        spin_until(lambda: "/grid/state" in recorder.recorded_topics
                   and "/inverter/bus3/telemetry" in recorder._skipped, "the recorder's discovery")
        assert "pvq_msgs/msg/InverterTelemetry" in recorder._skipped["/inverter/bus3/telemetry"]
        spin_until(lambda: recorder._bag.message_count("/grid/state") >= 3, "three recorded states")
        recorder.close()
        recorder.close()  # idempotent
    finally:
        executor.shutdown(timeout_sec=1)
        context.try_shutdown()

    messages, connections = _read_bag(bag)
    assert "/grid/state" in connections and "/inverter/bus3/telemetry" not in connections
    assert {m.iterations for _, m in messages["/grid/state"]} == {7}


def test_bag_writer_refuses_existing_paths_and_reports_unclosed_bags(tmp_path: Path) -> None:
    from rclpy.qos import QoSProfile

    from pvq_nodes.ros.bag import (BagExistsError, BagNotClosedError, BagWriter, UnknownMessageTypeError,
                                   format_bag_info, make_typestore, qos_to_bag, read_bag_info,
                                   read_messages)
    from pvq_nodes.ros.qos import COMMAND_QOS, with_deadline

    typestore = make_typestore()
    existing = tmp_path / "exists"
    existing.mkdir()
    with pytest.raises(BagExistsError, match=f"{existing} exists already"):
        BagWriter(existing, typestore)

    from rclpy.duration import Duration
    from rosbags.interfaces import QosDurability, QosHistory, QosTime

    qos = qos_to_bag(with_deadline(COMMAND_QOS, 1.5))
    assert (qos.depth, qos.history, qos.durability) == (5, QosHistory.KEEP_LAST, QosDurability.TRANSIENT_LOCAL)
    assert qos.deadline == QosTime(1, 500_000_000) and qos.lifespan == QosTime(0, 0)
    infinite = QoSProfile(depth=1, lifespan=Duration(nanoseconds=2**63 - 1))
    assert qos_to_bag(infinite).lifespan == QosTime(9223372036, 854775807)  # as rosbag2 writes "infinite"

    bag = tmp_path / "written"
    with BagWriter(bag, typestore) as writer:
        from rclpy.serialization import serialize_message

        from pvq_msgs.msg import VoltageSetpoint
        writer.add_topic("/substation/v_setpoint", "pvq_msgs/msg/VoltageSetpoint", [COMMAND_QOS, QoSProfile(depth=1)])
        with pytest.raises(UnknownMessageTypeError, match="ghost_msgs/msg/Nothing"):
            writer.add_topic("/ghost", "ghost_msgs/msg/Nothing")
        for k in range(3):
            writer.write("/substation/v_setpoint", 1_000_000_000 + k * 500_000_000,
                         serialize_message(VoltageSetpoint(v_pu=1.0 + k / 100, sequence=k)))
            writer.flush()  # one MCAP chunk per message: the reader must still see all of them
        assert (bag / "written.mcap").stat().st_size > 0 and not (bag / "metadata.yaml").exists()
    writer.close()
    decoded = [(m.timestamp_ns, reader.deserialize(m.rawdata, m.msgtype)) for m, reader in read_messages(bag)]
    assert [(t, v.sequence, v.v_pu) for t, v in decoded] == [
        (1_000_000_000, 0, 1.0), (1_500_000_000, 1, 1.01), (2_000_000_000, 2, 1.02)]

    info = read_bag_info(bag)
    assert info.message_count == 3 and info.duration_ns == 1_000_000_000 and info.start_ns == 1_000_000_000
    summary = info.topic("/substation/v_setpoint")
    assert summary.message_count == 3 and len(summary.offered_qos_profiles) == 2
    text = format_bag_info(info)
    assert "\nDuration:          1.000s\n" in text
    assert "(1.000)\nEnd:" in text and text.rstrip().endswith(
        "Topic: /substation/v_setpoint | Type: pvq_msgs/msg/VoltageSetpoint | Count: 3 | "
        "Serialization Format: cdr")

    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "killed.mcap").write_bytes(b"\x89MCAP0\r\n")  # killed before the header record was written
    with pytest.raises(BagNotClosedError, match="killed.mcap has no complete MCAP header record"):
        read_bag_info(killed)
    assert not (killed / "metadata.yaml").exists()


def test_bag_info_of_an_unrecoverable_bag_fails_with_one_line(processes, tmp_path: Path) -> None:
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "killed.mcap").write_bytes(b"\x89MCAP0\r\n")
    result = processes.run_pvq("bag", "info", str(killed))
    assert result.returncode == 1
    assert result.stderr == (f"pvq: error: bag {killed}: no metadata.yaml, and killed.mcap has no complete MCAP "
                             f"header record (8 bytes): nothing to recover (its writer was killed right after "
                             f"creating it)\n")
    (killed / "killed.mcap").write_bytes(b"not an mcap file")
    result = processes.run_pvq("bag", "info", str(killed))
    assert result.returncode == 1 and "not an MCAP file" in result.stderr
    assert len(result.stderr.splitlines()) == 1


def test_each_test_gets_its_own_domain(ros_domain, probe) -> None:
    """The fixture's domain is in 100..200 and is the one in-process contexts use."""
    import os

    domain = int(os.environ["ROS_DOMAIN_ID"])
    assert 100 <= domain <= 200 and ros_domain["ROS_DOMAIN_ID"] == str(domain)
    assert probe.context.get_domain_id() == domain


# ---- recovery of bags whose writer did not close them (issue 6) ---------------------------------------------

T0_NS = 1_700_000_000_000_000_000


def _feeder_bytes(k: int) -> bytes:
    from rclpy.serialization import serialize_message

    from pvq_msgs.msg import FeederState
    return serialize_message(FeederState(iterations=k, bus=[1, 2], v_pu=[1.0, 0.99], angle_deg=[0.0, -0.1],
                                         p_injection_mw=[1.0, -1.0], q_injection_mvar=[0.5, -0.5]))


def _setpoint_bytes(k: int) -> bytes:
    from rclpy.serialization import serialize_message

    from pvq_msgs.msg import VoltageSetpoint
    return serialize_message(VoltageSetpoint(v_pu=1.0 + k / 1000, sequence=k))


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_a_killed_writers_file_is_recovered_up_to_its_last_flush(tmp_path: Path) -> None:
    """Oracles: the writer's own counts at each flush, the same bag closed cleanly (its metadata.yaml written by
    rosbags), the publish times given to the writer, and every truncation of the file (chunks all or nothing)."""
    from pvq_nodes.ros.bag import (BagNotClosedError, BagWriter, being_written, format_bag_info, make_typestore,
                                   mcap_is_closed, read_bag_info, read_messages, recover_bag, scan_mcap)
    from pvq_nodes.ros.qos import COMMAND_QOS

    typestore = make_typestore()
    bag = tmp_path / "live"
    mcap = bag / "live.mcap"
    writer = BagWriter(bag, typestore).open()
    flushed: list[tuple[int, int]] = []  # (file size after the flush, messages per topic by then)
    try:
        writer.add_topic("/substation/v_setpoint", "pvq_msgs/msg/VoltageSetpoint", [COMMAND_QOS])
        writer.add_topic("/grid/state", "pvq_msgs/msg/FeederState")
        for k in range(30):
            stamp_ns = T0_NS + k * 10_000_000
            writer.write("/substation/v_setpoint", stamp_ns, _setpoint_bytes(k), publish_time_ns=stamp_ns - 1000 - k)
            writer.write("/grid/state", stamp_ns + 5, _feeder_bytes(k))
            if k in (9, 19):
                writer.flush()
                flushed.append((mcap.stat().st_size, k + 1))
        # messages 20..29 are still in the writer's memory: the file holds two complete chunks
        assert being_written(mcap) and not mcap_is_closed(mcap)
        live = read_bag_info(bag)
        assert live.message_count == 40 and "still being written" in live.recovery
        assert not (bag / "metadata.yaml").exists()  # a live writer's bag gets no metadata
        snapshot = mcap.read_bytes()
    finally:
        writer.close()
    assert not being_written(mcap) and mcap_is_closed(mcap)
    closed = scan_mcap(mcap, collect=True, topics=["/substation/v_setpoint"])
    assert closed.closed and closed.message_count == 60
    assert [(m.log_time_ns - m.publish_time_ns) for m in closed.messages] == [1000 + k for k in range(30)]
    assert all(m.publish_time_ns == m.log_time_ns for m in scan_mcap(mcap, collect=True, topics=["/grid/state"]).messages)

    # every truncation of the live file: each topic a prefix, complete chunks only, growing with the cut
    cut_dir = tmp_path / "cuts"
    cut_dir.mkdir()
    cut_file = cut_dir / "cut.mcap"
    previous = 0
    for cut in range(0, len(snapshot) + 1, 11):
        cut_file.write_bytes(snapshot[:cut])
        try:
            scan = scan_mcap(cut_file, collect=True)
        except BagNotClosedError:
            assert cut < 100  # only a file cut inside its header record is unrecoverable
            continue
        except Exception as exc:  # noqa: BLE001
            assert cut < 8, f"cut at {cut}: {exc}"  # inside the magic: 'not an MCAP file'
            continue
        sequences = {}
        for message in scan.messages:
            channel = scan.channels[message.channel_id]
            decoded = typestore.deserialize_cdr(message.data, channel.msgtype)
            sequences.setdefault(channel.topic, []).append(
                decoded.sequence if channel.topic == "/substation/v_setpoint" else decoded.iterations)
        counts = {len(v) for v in sequences.values()} or {0}
        assert len(counts) == 1, (cut, sequences)
        n = counts.pop()
        assert n in (0, 10, 20) and all(v == list(range(n)) for v in sequences.values())
        assert n >= previous and not scan.closed
        assert n >= max([c for size, c in flushed if size <= cut], default=0)
        previous = n
    assert previous == 20

    # the folder a SIGKILL leaves: the MCAP without summary, no metadata.yaml
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "killed.mcap").write_bytes(snapshot[:-3])  # the last record cut short, too
    info = read_bag_info(killed)
    assert info.recovered and info.message_count == 40
    assert info.start_ns == T0_NS and info.end_ns == T0_NS + 19 * 10_000_000 + 5
    assert "metadata rebuilt by pvq" in info.recovery and "last complete message on /grid/state" in info.recovery
    assert "Recovered:         metadata rebuilt by pvq" in format_bag_info(info)
    meta = _metadata(killed)
    reference = _metadata(bag)  # what rosbags wrote on the clean close of the same bag
    assert meta["custom_data"]["pvq_recovered"] == "true"
    assert meta["custom_data"]["pvq_recovered_message_count"] == "40"
    assert meta["custom_data"]["pvq_recovered_until_ns"] == str(info.end_ns)
    assert meta["message_count"] == 40 and meta["relative_file_paths"] == ["killed.mcap"]
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0_NS
    for ours, theirs in zip(meta["topics_with_message_count"], reference["topics_with_message_count"]):
        assert ours["topic_metadata"] == theirs["topic_metadata"]  # type, hash, offered QoS, format
        assert (ours["message_count"], theirs["message_count"]) == (20, 30)
    assert read_bag_info(killed) == info  # now read back from the metadata.yaml written

    rows = [(m, reader.deserialize(m.rawdata, m.msgtype)) for m, reader in read_messages(killed)]
    assert len(rows) == 40 and [m.timestamp_ns for m, _ in rows] == sorted(m.timestamp_ns for m, _ in rows)
    setpoints = [(m, v) for m, v in rows if m.topic == "/substation/v_setpoint"]
    assert [v.sequence for _, v in setpoints] == list(range(20))
    assert [m.timestamp_ns - m.publish_time_ns for m, _ in setpoints] == [1000 + k for k in range(20)]
    assert [v.iterations for m, v in rows if m.topic == "/grid/state"] == list(range(20))

    # a closed MCAP whose metadata.yaml went missing: rebuilt from the complete data, in memory when asked
    orphan = tmp_path / "orphan"
    orphan.mkdir()
    (orphan / "orphan.mcap").write_bytes(mcap.read_bytes())
    in_memory = recover_bag(orphan, write_metadata=False)
    assert not in_memory.metadata_written and not (orphan / "metadata.yaml").exists()
    assert in_memory.info.message_count == 60 and in_memory.info.recovery.startswith("metadata.yaml was missing")
    assert [(t.name, t.message_count) for t in in_memory.info.topics] == [
        (t["topic_metadata"]["name"], t["message_count"]) for t in reference["topics_with_message_count"]]
    assert len(list(read_messages(orphan))) == 60 and (orphan / "metadata.yaml").exists()


def test_a_sigkilled_recorder_leaves_a_bag_that_pvq_reads_up_to_the_kill(processes, probe, wait_until,
                                                                         tmp_path: Path) -> None:
    from pvq_nodes.ros.bag import BagError, read_messages

    feeder_pub = _feeder_and_telemetry(processes, probe)

    bag = tmp_path / "killed_bag"
    recorder = _recorder(processes, bag, "-p", "flush_period_s:=0.2")
    # both topics matched and recorded (the telemetry's publisher may match the recorder later than the feeder's)
    for topic in ("/grid/state", "/inverter/bus3/telemetry"):
        wait_until(lambda: f"first message on {topic}" in recorder.stderr, RECORD_TIMEOUT_S,
                   f"the recorder's first message on {topic}")
    wait_until(lambda: _published(feeder_pub) >= 30, RECORD_TIMEOUT_S, "30 feeder states")
    published = _published(feeder_pub)

    def flushed(topic: str) -> list:
        try:
            return [reader.deserialize(m.rawdata, m.msgtype) for m, reader in read_messages(bag, [topic])]
        except BagError:  # topic not in a flushed chunk yet
            return []

    def flushed_counters() -> list[int]:
        return [msg.iterations for msg in flushed("/grid/state")]

    # the periodic flush makes what was recorded readable while the recorder runs (and writes no metadata)
    wait_until(lambda: len(flushed_counters()) >= published and flushed("/inverter/bus3/telemetry"),
               RECORD_TIMEOUT_S, f"the recorder's flushes to hold the first {published} feeder states and telemetry")
    assert not (bag / "metadata.yaml").exists()

    recorder.signal(signal.SIGKILL)
    assert recorder.wait(20) == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists() and list(bag.glob("*.mcap"))

    info = processes.run_pvq("bag", "info", str(bag))
    assert info.returncode == 0, info.stderr
    assert info.stderr.startswith(f"pvq: note: bag {bag}: metadata rebuilt by pvq from the MCAP data")
    assert "\nRecovered:         metadata rebuilt by pvq" in info.stdout
    count = int(re.search(r"Topic: /grid/state \| Type: pvq_msgs/msg/FeederState \| Count: (\d+) \|",
                          info.stdout).group(1))
    assert count >= published
    assert "Topic: /inverter/bus3/telemetry | Type: pvq_msgs/msg/InverterTelemetry |" in info.stdout
    meta = _metadata(bag)
    assert meta["custom_data"]["pvq_recovered"] == "true"
    by_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert by_topic["/grid/state"]["message_count"] == count
    assert by_topic["/grid/state"]["topic_metadata"]["type_description_hash"] == str(
        probe.node.get_publishers_info_by_topic("/grid/state")[0].topic_type_hash)

    counters = flushed_counters()  # the reader: every complete message, a reliable topic complete and in order
    assert counters == list(range(count))

    echoed = processes.run_pvq("bag", "echo", str(bag), "/grid/state", "--field", "iterations",
                               "--filter", "m % 10 == 0")
    assert echoed.returncode == 0, echoed.stderr
    assert [int(v) for v in echoed.stdout.split("\n---\n") if v.strip()] == list(range(0, count, 10))
    png = tmp_path / "killed.png"
    plot = processes.run_pvq("bag", "plot", str(bag), "--topic", "/grid/state", "--field", "iterations",
                             "--out", str(png))
    assert plot.returncode == 0, plot.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_physics_injections_are_recorded_with_a_deep_queue() -> None:
    """Every device process writes /physics/injections (in real time an entry per device and model step): the
    recorder's queue for it is at least the physics readers' depth; other topics keep the base depth."""
    from types import SimpleNamespace

    from pvq_nodes.nodes.recorder_node import RECORD_QOS, recording_qos
    from pvq_nodes.ros.qos import PHYSICS_INJECTIONS_DEPTH, PHYSICS_QOS, STATE_QOS

    physics = recording_qos(RECORD_QOS, "/physics/injections", [SimpleNamespace(qos_profile=PHYSICS_QOS)] * 3)[0]
    state = recording_qos(RECORD_QOS, "/grid/state", [SimpleNamespace(qos_profile=STATE_QOS)])[0]
    assert physics.depth == PHYSICS_INJECTIONS_DEPTH > RECORD_QOS.depth == state.depth
    assert physics.reliability.name == "RELIABLE"                  # adapted to the writers as before
