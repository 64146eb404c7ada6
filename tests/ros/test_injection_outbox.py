"""The devices' physical injections on /physics/injections: the process' outbox and the feeder solver's intake.

In-process, on a domain of the test's own. Real time: every entry goes out at once, one per message. Lock-step:
the outbox holds the entries until the step driver flushes it, then sends them as one message in put order. The
feeder solver takes every entry of a message by bus, the latest winning, and ignores (logging once) an entry
for a bus where its case has no such device.
"""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")

from pvq_msgs.msg import PowerInjection, PowerInjections  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from pvq_nodes.ros import topics  # noqa: E402
from pvq_nodes.ros.convert import ns_to_time_msg  # noqa: E402
from pvq_nodes.ros.physics_plane import PhysicsPlane  # noqa: E402
from pvq_nodes.ros.qos import PHYSICS_QOS  # noqa: E402

pytestmark = pytest.mark.ros

MATCH_TIMEOUT_S = 20.0


def _entry(bus: int, p_mw: float, t_ns: int = 0, node: str = "dev") -> PowerInjection:
    entry = PowerInjection(bus=bus, p_mw=p_mw, q_mvar=-p_mw / 10)
    entry.header.stamp = ns_to_time_msg(t_ns)
    entry.header.frame_id = node
    return entry


@pytest.fixture
def graph(ros_domain, wait_until):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    nodes = []

    def make(name: str):
        node = rclpy.create_node(name, context=context)
        nodes.append(node)
        return node

    executor = SingleThreadedExecutor(context=context)
    yield make, executor
    executor.shutdown(timeout_sec=1.0)
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=context)


def _listen(make, executor, wait_until, writer):
    listener = make("injection_listener")
    got: list[PowerInjections] = []
    listener.create_subscription(PowerInjections, topics.PHYSICS_INJECTIONS, got.append, PHYSICS_QOS)
    executor.add_node(listener)
    wait_until(lambda: writer.count_subscribers(topics.PHYSICS_INJECTIONS) >= 1, MATCH_TIMEOUT_S,
               "the listener to match the outbox")

    def spin_until(count: int) -> list[PowerInjections]:
        def enough():
            executor.spin_once(timeout_sec=0.05)
            return len(got) >= count
        wait_until(enough, MATCH_TIMEOUT_S, f"{count} injection message(s)")
        return got

    return got, spin_until


@pytest.mark.parametrize("pace", ["realtime", "lockstep"])
def test_the_outbox_sends_at_once_in_real_time_and_per_step_in_lockstep(graph, wait_until, pace):
    make, executor = graph
    owner = make("devices_owner")
    plane = PhysicsPlane(-1, owner, pace)
    outbox = plane.injections()
    assert plane.injections() is outbox                        # one writer per process
    got, spin_until = _listen(make, executor, wait_until, owner)
    outbox.put(_entry(3, 0.4, 20_000_000, "inverter_bus3"), load=False)
    outbox.put(_entry(4, 1.2, 20_000_000, "meter_bus4"), load=True)
    outbox.put(_entry(5, 0.3, 20_000_000, "inverter_bus5"), load=False)
    if pace == "realtime":
        assert plane.flush_injections() == 0                  # nothing held
        spin_until(3)
        assert [(len(m.inverters), len(m.loads)) for m in got] == [(1, 0), (0, 1), (1, 0)]
    else:
        for _ in range(10):
            executor.spin_once(timeout_sec=0.02)
        assert got == []                                      # held until the step driver flushes
        assert plane.flush_injections() == 3
        assert plane.flush_injections() == 0
        spin_until(1)
        assert len(got) == 1
        message = got[0]
        assert [(e.header.frame_id, e.bus, e.p_mw) for e in message.inverters] == [("inverter_bus3", 3, 0.4),
                                                                                    ("inverter_bus5", 5, 0.3)]
        assert [(e.bus, e.p_mw) for e in message.loads] == [(4, 1.2)]
        assert message.header.frame_id == "devices_owner" and message.header.stamp.nanosec == 20_000_000


def test_the_feeder_takes_each_entry_by_bus_and_ignores_strays(graph):
    from pvq_nodes.nodes.feeder_solver_node import FeederSolverNode

    make, _ = graph
    overrides = [Parameter("use_sim_time", value=True), Parameter("network", value="thesis"),
                 Parameter("plant_buses", value=[3, 5]), Parameter("plant_s_rating_mva", value=[0.5, 0.5]),
                 Parameter("meter_buses", value=[6])]
    context = make("unused").context
    feeder = FeederSolverNode(context=context, parameter_overrides=overrides)
    try:
        message = PowerInjections(inverters=[_entry(3, 0.2), _entry(4, 9.0), _entry(3, 0.45)],
                                  loads=[_entry(6, 2.5), _entry(2, 7.0)])
        feeder.on_injections(message)
        feeder.on_injections(PowerInjections(inverters=[_entry(4, 9.0)]))
        assert feeder._p_inv_mw == {3: 0.45, 5: 0.0}            # in order: the latest entry wins
        assert feeder._q_inv_mvar[3] == pytest.approx(-0.045)
        assert feeder._loads[6] == (2.5, -0.25)
        assert {"stray inverter4", "stray meter2"} <= feeder._warned
    finally:
        feeder.destroy_node()
