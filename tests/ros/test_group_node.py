"""group_node: several field devices in one process behave as they do in processes of their own.

A real group_node process hosts two inverters and two meters of the thesis feeder (variable_load's
parameters); the test publishes /clock and /grid/state itself. Checked: the group has a single /clock and a
single /grid/state subscription, every device publishes its telemetry on its own topic with stamps on the sim
clock (so every node's clock follows the shared subscription), all at the same instants (one shared telemetry
timer), and its own bus's voltage from the shared feeder state, and a bad parameter of one node stops the group with exit 2 naming that node.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from pvq_msgs.msg import FeederState, InverterTelemetry, LoadMeterTelemetry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from pvq_nodes.core.scenario import load_scenario  # noqa: E402
from pvq_nodes.launch.node_params import write_params_file  # noqa: E402
from pvq_nodes.nodes.group_node import node_class, parse_node_list  # noqa: E402
from pvq_nodes.ros import topics  # noqa: E402
from pvq_nodes.ros.convert import NS_PER_S  # noqa: E402
from pvq_nodes.ros.qos import CLOCK_QOS, STATE_QOS, TELEMETRY_QOS  # noqa: E402

pytestmark = pytest.mark.ros

GROUP = ["inverter_bus3", "inverter_bus5", "meter_bus4", "meter_bus6"]
STARTUP_TIMEOUT_S = 60.0
CLOCK_STEP_NS = 5_000_000
#: A feeder state with a voltage of its own at every bus, so that each device's reading shows which bus it took.
STATE_V_PU = {1: 1.0, 2: 0.991, 3: 0.982, 4: 0.973, 5: 0.964, 6: 0.955}


def test_node_list_is_checked():
    assert parse_node_list("inverter_bus3, meter_bus4") == ["inverter_bus3", "meter_bus4"]
    for bad, words in (("", "at least one"), ("inverter_bus3,inverter_bus3", "twice"), ("pump_bus3", "pump_bus3")):
        with pytest.raises(ValueError, match=words):
            parse_node_list(bad)
    assert node_class("meter_bus12").__name__ == "LoadMeterNode"


def test_grouped_devices_share_one_clock_and_publish_their_telemetry(processes, probe, tmp_path: Path, wait_until):
    params = write_params_file(load_scenario("variable_load"), tmp_path / "params.yaml")
    group = processes.python("-m", "pvq_nodes.nodes.group_node", "--nodes", ",".join(GROUP),
                             "--ros-args", "--params-file", str(params), name="group")
    wait_until(lambda: len(probe.subscriber_nodes("/clock")) >= 1 or group.popen.poll() is not None,
               STARTUP_TIMEOUT_S, "the group to subscribe to /clock")
    assert group.popen.poll() is None, group.stderr

    node = rclpy.create_node("_group_test", context=probe.context)
    executor = SingleThreadedExecutor(context=probe.context)
    executor.add_node(node)
    clock_pub = node.create_publisher(Clock, "/clock", CLOCK_QOS)
    state_pub = node.create_publisher(FeederState, topics.GRID_STATE, STATE_QOS)
    state = FeederState(converged=True, bus=list(STATE_V_PU), v_pu=list(STATE_V_PU.values()))
    stamps: dict[str, list[int]] = {}
    voltages: dict[str, float] = {}

    def keep(name: str):
        def on_telemetry(msg) -> None:
            stamps.setdefault(name, []).append(msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec)
            voltages[name] = msg.v_pu
        return on_telemetry

    for bus in (3, 5):
        node.create_subscription(InverterTelemetry, topics.inverter_telemetry(bus), keep(f"inverter_bus{bus}"),
                                 TELEMETRY_QOS)
    for bus in (4, 6):
        node.create_subscription(LoadMeterTelemetry, topics.meter_telemetry(bus), keep(f"meter_bus{bus}"),
                                 TELEMETRY_QOS)
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while any(node.count_publishers(t) == 0 for t in (topics.inverter_telemetry(3), topics.meter_telemetry(6))):
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, "telemetry publishers of the group not discovered"
        # each device node subscribes /clock as it is built (use_sim_time) until the group gives them its one clock,
        # and the graph shows a removed subscription a moment longer (seen in CI: 4 subscriber nodes listed)
        graph_deadline = time.monotonic() + 10.0
        while len(clock_subscribers := probe.subscriber_nodes("/clock")) != 1 and time.monotonic() < graph_deadline:
            executor.spin_once(timeout_sec=0.05)
        assert len(clock_subscribers) == 1, f"one /clock subscription per group, got {clock_subscribers}"
        state_subscribers = probe.subscriber_nodes(topics.GRID_STATE)
        assert len(state_subscribers) == 1, f"one /grid/state subscription per group, got {state_subscribers}"
        assert "one /grid/state subscription for 4 devices, 3 telemetry timers merged" in group.stderr, group.stderr

        sim_ns = 0
        deadline = time.monotonic() + 30.0
        def read_every_bus() -> bool:
            return all(abs(voltages.get(name, 0.0) - STATE_V_PU[int(name.rsplit("bus", 1)[1])]) < 1e-12
                       for name in GROUP)

        while sim_ns < 400_000_000 or any(len(stamps.get(name, [])) < 5 for name in GROUP) or not read_every_bus():
            sim_ns += CLOCK_STEP_NS
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(sim_ns, NS_PER_S)
            clock_pub.publish(msg)
            if sim_ns % (20 * CLOCK_STEP_NS) == 0:
                state_pub.publish(state)
            executor.spin_once(timeout_sec=0.002)
            assert time.monotonic() < deadline, (f"telemetry counts {({k: len(v) for k, v in stamps.items()})}, "
                                                 f"voltages {voltages}")
        for name in GROUP:
            seen = stamps[name]
            assert all(0 < s <= sim_ns for s in seen), f"{name} stamps off the sim clock: {seen[:5]}"
            assert seen == sorted(seen), f"{name} stamps go backwards"
        # One timer drives every device's telemetry: within one of its callbacks the shared clock cannot move, so
        # all devices stamp the same instants (with a timer each, a /clock sample could fall between them).
        low = max(stamps[name][0] for name in GROUP)
        high = min(stamps[name][-1] for name in GROUP)
        windows = {name: [t for t in stamps[name] if low <= t <= high] for name in GROUP}
        assert len(windows[GROUP[0]]) >= 3, windows
        assert all(w == windows[GROUP[0]] for w in windows.values()), windows
    finally:
        node.destroy_node()
        executor.shutdown()


def test_bad_parameter_of_one_node_stops_the_group_naming_it(processes, tmp_path: Path):
    params = write_params_file(load_scenario("variable_load", overrides={"plants[1].s_rating_mva": 0.5}),
                               tmp_path / "params.yaml")
    text = params.read_text().replace("telemetry_period_s: 0.02", "telemetry_period_s: -1.0", 2)
    params.write_text(text)
    group = processes.python("-m", "pvq_nodes.nodes.group_node", "--nodes", ",".join(GROUP),
                             "--ros-args", "--params-file", str(params), name="group_bad")
    assert group.wait(STARTUP_TIMEOUT_S) == 2
    assert "telemetry_period_s" in group.stderr
    assert group.stderr.split(":", 1)[0].strip() in GROUP


@pytest.mark.parametrize("lean", [False, True])
def test_a_lean_group_s_devices_have_their_topics_and_no_services(processes, probe, tmp_path: Path, wait_until,
                                                                    lean):
    """``--lean`` (the launcher's default for grouped devices): the device nodes are in the graph with their own
    topics, but without parameter or type-description services and without a /rosout writer; without it they
    have what every ROS node has."""
    params = write_params_file(load_scenario("variable_load"), tmp_path / "params.yaml")
    group = processes.python("-m", "pvq_nodes.nodes.group_node", "--nodes", ",".join(GROUP),
                             *(["--lean"] if lean else []), "--ros-args", "--params-file", str(params),
                             name="group_lean" if lean else "group_full")
    node = probe.node

    def graph_of(name: str) -> tuple[set[str], set[str]]:
        return ({t for t, _ in node.get_publisher_names_and_types_by_node(name, "/")},
                {s for s, _ in node.get_service_names_and_types_by_node(name, "/")})

    def settled() -> bool:
        assert group.popen.poll() is None, group.stderr
        if not all(name in node.get_node_names() for name in GROUP):
            return False
        published, services = graph_of("meter_bus6")
        return topics.meter_telemetry(6) in published and (lean or len(services) >= 7)

    wait_until(settled, STARTUP_TIMEOUT_S, "the group's device nodes and their endpoints in the graph")
    for name in GROUP:
        published, services = graph_of(name)
        bus = int(name.rsplit("bus", 1)[1])
        meter = name.startswith("meter")
        assert (topics.meter_telemetry(bus) if meter else topics.inverter_telemetry(bus)) in published, name
        if lean:
            assert "/rosout" not in published, (name, published)
            assert services <= ({topics.breaker_service(bus)} if meter else set()), (name, services)
        else:
            assert "/rosout" in published, (name, published)
            assert {f"/{name}/get_parameters", f"/{name}/get_type_description"} <= services, (name, services)
    if lean:       # pvq param says why a device node it can see does not answer
        ask = processes.python("-m", "pvq_nodes", "param", "get", "/meter_bus6", "bus", "--timeout", "2",
                               name="param_get_lean")
        assert ask.wait(60.0) != 0
        assert "node /meter_bus6 runs without parameter services" in ask.stderr, ask.stderr
