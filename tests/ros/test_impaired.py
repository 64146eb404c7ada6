"""The fault layer over real DDS: a publisher process, a /clock driven by the test in lock step, and
an in-test node receiving through LinkFaultLayer (or the real feeder_solver_node process).

The test owns sim time: it publishes one /clock step, waits until the receiving node's clock shows it, and
only then publishes the next; so outage edges, delays and report times are exact in sim time whatever the
machine's load, while messages arrive at the publisher's wall-clock rate. Random loss is keyed on the message's
``sequence``: the same sequences sent twice with other stamps lose the same messages.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field

import pytest
import yaml

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time as TimeMsg  # noqa: E402
from pvq_msgs.msg import FeederState, LinkState, VoltageSetpoint  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from pvq_nodes.core.faults import (STATE_DEGRADED, STATE_DOWN, STATE_UP, LinkFaultTable,  # noqa: E402
                                   LinkImpairment, Outage, decide)
from pvq_nodes.ros import topics  # noqa: E402
from pvq_nodes.ros.impaired import LinkFaultLayer  # noqa: E402
from pvq_nodes.ros.qos import CLOCK_QOS, COMMAND_QOS, LINK_STATE_QOS, STATE_QOS  # noqa: E402

MS = 1_000_000
STEP_NS = 10 * MS                     # the test's /clock step
OUTAGE = (550 * MS, 1250 * MS)        # not on whole seconds, so change reports and periodic ones differ
LATENCY_FROM_NS = 2350 * MS
LATENCY_S = 0.3
END_NS = 3400 * MS
DISCOVERY_TIMEOUT_S = 15.0            # as tests/ros/conftest.py
OUTAGE_END_FEEDER_NS = 500 * MS


class SimClock:
    """A /clock publisher in the test's context that steps in lock step with one watched node."""

    def __init__(self, node: Node, executor: SingleThreadedExecutor, watched: Node) -> None:
        self.publisher = node.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        self.executor = executor
        self.watched = watched
        self.now_ns = 0

    def step_to(self, t_ns: int, timeout_s: float = 10.0) -> None:
        msg = Clock(clock=TimeMsg(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000))
        deadline = time.monotonic() + timeout_s
        last_sent = 0.0
        while self.watched.get_clock().now().nanoseconds != t_ns:
            if time.monotonic() - last_sent > 0.05:           # best effort, depth 1: resend until seen
                self.publisher.publish(msg)
                last_sent = time.monotonic()
            if time.monotonic() > deadline:
                pytest.fail(f"clock step to {t_ns} ns not seen by {self.watched.get_name()}")
            self.executor.spin_once(timeout_sec=0.005)
        self.now_ns = t_ns

    def republish(self) -> None:
        """Send the current time again (for other processes that may have missed it)."""
        self.publisher.publish(Clock(clock=TimeMsg(sec=self.now_ns // 1_000_000_000,
                                                   nanosec=self.now_ns % 1_000_000_000)))

    def spin(self, wall_s: float) -> None:
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)


@dataclass
class Recorder:
    """What the test observes, each entry with the watched node's sim time in ns."""

    clock_node: Node
    arrivals: list[tuple[int, int]] = field(default_factory=list)                # (sequence, t_ns) from DDS
    deliveries: list[tuple[int, int, bool]] = field(default_factory=list)        # (sequence, t_ns, had info)
    reports: list[LinkState] = field(default_factory=list)

    def now_ns(self) -> int:
        return self.clock_node.get_clock().now().nanoseconds


@pytest.fixture
def ros_context(ros_domain):
    context = Context()
    rclpy.init(args=[], context=context)
    executor = SingleThreadedExecutor(context=context)
    yield context, executor
    executor.shutdown()
    context.try_shutdown()


def stamp_ns(msg: LinkState) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_core_states_are_the_message_constants():
    assert (STATE_UP, STATE_DOWN, STATE_DEGRADED) == (
        LinkState.STATE_UP, LinkState.STATE_DOWN, LinkState.STATE_DEGRADED)


def test_outage_latency_and_link_state_reports(processes, ros_context, wait_until):
    """Drops exactly the outage window, delays by the configured sim time, reports every change and second."""
    context, executor = ros_context
    table = LinkFaultTable(seed=4, links=(LinkImpairment(
        "substation", "downlink", outages=(Outage(OUTAGE[0] / 1e9, OUTAGE[1] / 1e9),), latency_s=LATENCY_S,
        from_s=LATENCY_FROM_NS / 1e9),))
    receiver = Node("impaired_receiver", context=context, enable_rosout=False, start_parameter_services=False,
                    parameter_overrides=[Parameter("use_sim_time", value=True)])
    helper = Node("impaired_test_helper", context=context, enable_rosout=False, start_parameter_services=False)
    plain = Node("unimpaired_receiver", context=context, enable_rosout=False, start_parameter_services=False)
    covert_node = Node("covert_receiver", context=context, enable_rosout=False, start_parameter_services=False,
                       parameter_overrides=[Parameter("use_sim_time", value=True)])
    for node in (receiver, helper, plain, covert_node):
        executor.add_node(node)
    seen = Recorder(receiver)
    # a delay attack's man in the middle: the same latency, applied covertly (no table, counts or reports)
    covert_layer = LinkFaultLayer(covert_node, None, covert=LinkFaultTable(links=(LinkImpairment(
        "substation", "downlink", latency_s=LATENCY_S, from_s=LATENCY_FROM_NS / 1e9),)))
    covert_seen: list[tuple[int, int]] = []
    covert_layer.subscribe(VoltageSetpoint, topics.SUBSTATION_SETPOINT,
                           lambda msg: covert_seen.append((msg.sequence, covert_node.get_clock().now().nanoseconds)),
                           COMMAND_QOS, link="substation", direction="downlink")

    def on_setpoint(msg: VoltageSetpoint, info: dict) -> None:       # two arguments: gets MessageInfo too
        seen.deliveries.append((msg.sequence, seen.now_ns(), info["source_timestamp"] > 0))

    layer = LinkFaultLayer(receiver, table)
    layer.subscribe(VoltageSetpoint, topics.SUBSTATION_SETPOINT, on_setpoint, COMMAND_QOS,
                    link="substation", direction="downlink")
    receiver.create_subscription(VoltageSetpoint, topics.SUBSTATION_SETPOINT,
                                 lambda msg: seen.arrivals.append((msg.sequence, seen.now_ns())), COMMAND_QOS)
    helper.create_subscription(LinkState, topics.FAULTS_LINK_STATE, seen.reports.append, LINK_STATE_QOS)
    # a layer without faults: a plain subscription, no report publisher
    LinkFaultLayer(plain, None).subscribe(VoltageSetpoint, topics.SUBSTATION_SETPOINT, lambda msg: None,
                                          COMMAND_QOS, link="substation", direction="downlink")
    clock = SimClock(helper, executor, receiver)

    publisher = processes.publisher({
        "topic": topics.SUBSTATION_SETPOINT, "type": "pvq_msgs/msg/VoltageSetpoint", "qos": "COMMAND_QOS",
        "messages": [{"v_pu": 1.01}], "mode": "counter", "counter_field": "sequence", "period_s": 0.01,
        "wait_for_subscribers": 4}, name="setpoint_publisher")
    wait_until(lambda: receiver.count_subscribers(topics.FAULTS_LINK_STATE) >= 1, DISCOVERY_TIMEOUT_S,
               "the link-state listener to match")
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    while not seen.arrivals:
        assert publisher.popen.poll() is None, publisher.stderr
        assert time.monotonic() < deadline, "no setpoint arrived from the publisher process"
        clock.spin(0.02)
    plain_topics = [name for name, _ in plain.get_publisher_names_and_types_by_node("unimpaired_receiver", "/")]
    assert topics.FAULTS_LINK_STATE not in plain_topics, plain_topics

    for t_ns in range(STEP_NS, END_NS + 1, STEP_NS):
        clock.step_to(t_ns)
        clock.spin(0.004)                           # let a few messages in at this sim time
    publisher.signal(signal.SIGINT)
    publisher.wait(15.0)
    clock.spin(0.3)

    # every message either dropped, delivered or still held back (the last LATENCY_S of sim time)
    delivered, dropped = layer.counts("substation", "downlink")
    assert delivered == len(seen.deliveries)
    assert delivered + dropped + layer.pending == len(seen.arrivals)
    assert layer.counts("substation", "uplink") == (0, 0)

    arrival_ns = dict(seen.arrivals)
    delivered_seq = {seq for seq, _, _ in seen.deliveries}
    inside = [seq for seq, t in seen.arrivals if OUTAGE[0] + STEP_NS <= t < OUTAGE[1] - STEP_NS]
    near_edges = [seq for seq, t in seen.arrivals if OUTAGE[0] - STEP_NS <= t < OUTAGE[1] + STEP_NS]
    assert len(inside) >= 5, f"too few messages in the outage to test it: {seen.arrivals}"
    assert not delivered_seq & set(inside)
    assert len(inside) <= dropped <= len(near_edges)
    assert not [(seq, t) for seq, t, _ in seen.deliveries if OUTAGE[0] <= t < OUTAGE[1]]
    for seq, t in seen.arrivals:                                   # outside the outage: all delivered
        if t < OUTAGE[0] - STEP_NS or OUTAGE[1] + STEP_NS <= t < END_NS - int(LATENCY_S * 1e9) - 2 * STEP_NS:
            assert seq in delivered_seq, (seq, t)
    delayed = [(seq, t_deliver - arrival_ns[seq]) for seq, t_deliver, _ in seen.deliveries
               if arrival_ns[seq] >= LATENCY_FROM_NS + STEP_NS]
    assert len(delayed) >= 5
    for seq, delay_ns in delayed:
        assert LATENCY_S * 1e9 - STEP_NS <= delay_ns <= LATENCY_S * 1e9 + 2 * STEP_NS, (seq, delay_ns)
    before = [t_deliver - arrival_ns[seq] for seq, t_deliver, _ in seen.deliveries
              if arrival_ns[seq] < LATENCY_FROM_NS - STEP_NS]
    assert before and max(before) <= STEP_NS                       # no delay before the window
    assert [seq for seq, _, _ in seen.deliveries] == sorted(delivered_seq)    # in order
    assert all(had_info for _, _, had_info in seen.deliveries)

    # reports: the first tick, every change exactly at its edge, every whole second
    reports = [r for r in seen.reports if r.link == "substation" and r.direction == "downlink"]
    assert all(r.header.frame_id == "impaired_receiver" for r in reports)
    timeline = [(stamp_ns(r), r.state) for r in reports]
    assert timeline == [
        (STEP_NS, LinkState.STATE_UP), (OUTAGE[0], LinkState.STATE_DOWN), (1000 * MS, LinkState.STATE_DOWN),
        (OUTAGE[1], LinkState.STATE_UP), (2000 * MS, LinkState.STATE_UP),
        (LATENCY_FROM_NS, LinkState.STATE_DEGRADED), (3000 * MS, LinkState.STATE_DEGRADED)], timeline
    assert [r.latency_s for r in reports] == [0.0] * 5 + [LATENCY_S] * 2
    assert all(r.loss_pct == 0.0 and r.jitter_s == 0.0 for r in reports)
    assert reports[0].dropped == 0
    assert reports[3].dropped == reports[4].dropped == dropped      # no drops after the outage
    assert [r.delivered for r in reports] == sorted(r.delivered for r in reports)
    assert reports[-1].delivered <= delivered

    # the covert layer delays as the table does (no outage) and tells nobody
    assert covert_layer.table is None and covert_layer.counts("substation", "downlink") == (0, 0)
    assert covert_layer.silent_s("substation", "downlink") is None
    assert not [r for r in seen.reports if r.header.frame_id == "covert_receiver"]
    held = [(seq, t - arrival_ns[seq]) for seq, t in covert_seen if arrival_ns.get(seq, 0) >= LATENCY_FROM_NS + STEP_NS]
    assert len(held) >= 5 and all(LATENCY_S * 1e9 - 2 * STEP_NS <= d <= LATENCY_S * 1e9 + 3 * STEP_NS
                                  for _, d in held), held[:5]
    assert {seq for seq, t in seen.arrivals if OUTAGE[0] + STEP_NS <= t < OUTAGE[1] - STEP_NS} \
        <= {seq for seq, _ in covert_seen}                          # the other layer's outage is not its


def test_feeder_solver_drops_the_setpoint_in_an_outage(processes, ros_context, tmp_path):
    """The real feeder_solver: a setpoint sent in the outage is dropped (and reported), the next one applies."""
    context, executor = ros_context
    faults = LinkFaultTable(seed=0, links=(LinkImpairment("substation", "downlink", outages=(Outage(0.0, 0.5),)),
                                           LinkImpairment("inverter/bus3", "downlink", loss_pct=100.0)))
    params = tmp_path / "feeder.yaml"
    params.write_text(yaml.safe_dump({"feeder_solver": {"ros__parameters": {
        "use_sim_time": True, "network": "thesis", "solve_period_s": 0.02, "v_substation_pu": 1.0,
        "link_faults": faults.to_json()}}}))
    feeder = processes.python("-m", "pvq_nodes.nodes.feeder_solver_node", "--ros-args", "--params-file",
                              str(params), name="feeder_solver")
    node = Node("feeder_test", context=context, enable_rosout=False, start_parameter_services=False,
                parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor.add_node(node)
    states: list[FeederState] = []
    reports: list[LinkState] = []
    state_sub = node.create_subscription(FeederState, topics.GRID_STATE, states.append, STATE_QOS)
    report_sub = node.create_subscription(LinkState, topics.FAULTS_LINK_STATE, reports.append, LINK_STATE_QOS)
    setpoints = node.create_publisher(VoltageSetpoint, topics.SUBSTATION_SETPOINT, COMMAND_QOS)
    clock = SimClock(node, executor, node)

    def spin_until(predicate, what: str) -> None:
        deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
        while not predicate():
            assert feeder.popen.poll() is None, feeder.stderr
            if time.monotonic() > deadline:
                pytest.fail(f"timed out waiting for {what}\n{feeder.stderr[-2000:]}")
            clock.republish()
            clock.spin(0.02)

    # matched, not only seen in the graph: the feeder's first link report (volatile) goes out at its first tick
    spin_until(lambda: setpoints.get_subscription_count() >= 1 and clock.publisher.get_subscription_count() >= 2
               and report_sub.get_publisher_count() >= 1 and state_sub.get_publisher_count() >= 1,
               "the feeder to match")
    for t_ns in range(STEP_NS, 200 * MS + 1, STEP_NS):
        clock.step_to(t_ns)
    # the feeder's clock follows ours (it may lag, never lead): once it reported, it is inside [0, 0.2] s
    spin_until(lambda: reports, "the feeder's first link report")
    assert reports[0].state == LinkState.STATE_DOWN and stamp_ns(reports[0]) <= 200 * MS
    setpoints.publish(VoltageSetpoint(v_pu=1.03, sequence=1))        # in the outage: dropped
    for t_ns in range(210 * MS, 600 * MS + 1, STEP_NS):
        clock.step_to(t_ns)
        clock.spin(0.002)
    spin_until(lambda: any(stamp_ns(r) >= OUTAGE_END_FEEDER_NS for r in reports), "the report at the outage end")
    up = next(r for r in reports if stamp_ns(r) >= OUTAGE_END_FEEDER_NS)
    assert (up.link, up.direction, up.state, up.header.frame_id) == (
        "substation", "downlink", LinkState.STATE_UP, "feeder_solver")
    assert (up.dropped, up.delivered) == (1, 0)
    assert {r.link for r in reports} == {"substation"}               # only its own link is applied
    assert states and all(s.v_substation_pu == pytest.approx(1.0) for s in states)

    setpoints.publish(VoltageSetpoint(v_pu=1.04, sequence=2))        # after the outage: applied
    t_ns = clock.now_ns
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    while not (states and states[-1].v_substation_pu == pytest.approx(1.04)):
        assert time.monotonic() < deadline, f"setpoint not applied; last {states[-1].v_substation_pu}"
        t_ns += STEP_NS
        clock.step_to(t_ns)
        clock.spin(0.002)


BAD_LINK_FAULTS = [
    ("{not json", "not valid JSON"),
    ('{"links": [{"link": "substation", "direction": "sideways"}]}', "links[0].direction"),
    ('{"links": [{"link": "substation", "direction": "downlink", "outages": [[2, 1]]}]}', "links[0].outages[0]"),
]


def test_feeder_solver_refuses_bad_link_faults(processes, tmp_path):
    """A bad ``link_faults`` stops the feeder at start-up: exit 2, one line naming the parameter and field."""
    started = []
    for k, (text, _) in enumerate(BAD_LINK_FAULTS):
        params = tmp_path / f"bad{k}.yaml"
        params.write_text(yaml.safe_dump({"feeder_solver": {"ros__parameters": {
            "use_sim_time": True, "network": "thesis", "link_faults": text}}}))
        started.append(processes.python("-m", "pvq_nodes.nodes.feeder_solver_node", "--ros-args",
                                        "--params-file", str(params), name=f"bad_feeder{k}"))
    for proc, (_, detail) in zip(started, BAD_LINK_FAULTS):
        assert proc.wait(30.0) == 2, proc.stderr
        lines = [line for line in proc.stderr.splitlines() if ": error: " in line]
        assert len(lines) == 1, proc.stderr
        assert lines[0].startswith("feeder_solver: error: parameter 'link_faults': "), lines[0]
        assert detail in lines[0] and "Traceback" not in proc.stderr, proc.stderr


def test_a_message_type_without_a_sequence_is_refused(ros_context):
    """The draws key on ``msg.sequence``: a type without one cannot be subscribed through the layer, impaired or
    not, and no subscription is left behind."""
    context, _ = ros_context
    node = Node("impaired_refusal", context=context, enable_rosout=False, start_parameter_services=False)
    impaired = LinkFaultLayer(node, LinkFaultTable(seed=1, links=(LinkImpairment("substation", "downlink",
                                                                                 loss_pct=30.0),)))
    for layer in (impaired, LinkFaultLayer(node, None)):
        with pytest.raises(TypeError, match=r"^FeederState on /grid/state: .*'sequence'.*it has no 'sequence'"):
            layer.subscribe(FeederState, topics.GRID_STATE, lambda msg: None, STATE_QOS, link="substation",
                            direction="downlink")
    assert list(node.subscriptions) == []
    node.destroy_node()


def test_random_loss_keys_on_the_sequence_not_the_stamp(ros_context, wait_until):
    """Over real DDS: the same sequence numbers sent twice, the second time stamped a clock step later, lose the
    same messages, exactly those whose draw falls under loss_pct."""
    context, executor = ros_context
    impairment = LinkImpairment("substation", "downlink", loss_pct=30.0)
    receiver = Node("sequence_receiver", context=context, enable_rosout=False, start_parameter_services=False)
    sender = Node("sequence_sender", context=context, enable_rosout=False, start_parameter_services=False)
    for node in (receiver, sender):
        executor.add_node(node)
    delivered: dict[int, list[int]] = {0: [], 1: []}          # round -> sequences handed over
    arrived: list[tuple[int, int]] = []                        # (round, sequence) as DDS delivered them
    layer = LinkFaultLayer(receiver, LinkFaultTable(seed=3, links=(impairment,)))
    layer.subscribe(VoltageSetpoint, topics.SUBSTATION_SETPOINT,
                    lambda msg: delivered[msg.dispatch_id].append(msg.sequence), COMMAND_QOS,
                    link="substation", direction="downlink")
    receiver.create_subscription(VoltageSetpoint, topics.SUBSTATION_SETPOINT,
                                 lambda msg: arrived.append((msg.dispatch_id, msg.sequence)), COMMAND_QOS)
    publisher = sender.create_publisher(VoltageSetpoint, topics.SUBSTATION_SETPOINT, COMMAND_QOS)

    def spin_until(predicate, what: str) -> None:
        deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
        while not predicate():
            if time.monotonic() > deadline:
                pytest.fail(f"timed out waiting for {what}")
            executor.spin_once(timeout_sec=0.005)

    spin_until(lambda: publisher.get_subscription_count() >= 2, "the two subscriptions to match")
    count = 120
    for round_ in (0, 1):
        for sequence in range(count):
            t_ns = sequence * 20 * MS + round_ * 5 * MS
            publisher.publish(VoltageSetpoint(v_pu=1.0, sequence=sequence, dispatch_id=round_,
                                              header=Header(stamp=TimeMsg(sec=t_ns // 1_000_000_000,
                                                                          nanosec=t_ns % 1_000_000_000))))
            spin_until(lambda: len(arrived) == round_ * count + sequence + 1, f"round {round_} sequence {sequence}")
    assert arrived == [(r, k) for r in (0, 1) for k in range(count)]
    kept = [k for k in range(count) if not decide(impairment, 3, k, 0.0).drop]
    assert delivered[0] == kept and delivered[1] == kept
    assert 20 <= count - len(kept) <= 55                      # ~30 % lost
    assert layer.counts("substation", "downlink") == (2 * len(kept), 2 * (count - len(kept)))
