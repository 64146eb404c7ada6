"""The dispatcher's link supervision as a real opf_dispatcher_node process over DDS (docs/architecture.md,
"Communication faults, detection and fallbacks").

The test is the rest of the SCADA system: it publishes ``/clock`` (sim time at real-time pace, so the QoS
deadline, counted in wall time, means what it says), the telemetry of two plants (bus 3, bus 5) and two
monitored loads (bus 4, bus 6, the thesis' heavy loading) and records the status, the commands and the
security events. The plants' telemetry writers offer what an inverter node offers (deadline 0.02 s, lease 1 s);
a silent intruder's writer on bus 5's topic offers no deadline and no lease, which DDS cannot connect to the
dispatcher's supervised subscription: the dispatcher must report it as a security event and keep supervising
bus 5 (once it made the dispatcher ignore bus 5's deadline and liveliness events). Bus 5 falls silent, then resumes: the status must report it unavailable (its Q fixed at 0
by its ``unity`` fallback) while the commands keep coming, and available again at the next dispatch after it
resumed.

Every wait has a timeout; nothing is synchronised by a fixed sleep; the test uses its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import time
from typing import Any, Callable, Iterator

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from pvq_msgs.msg import (DispatcherStatus, InverterTelemetry, LoadMeterTelemetry, ReactivePowerCommand,  # noqa: E402
                          SecurityEvent)
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.time import Time as RosTime  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from pvq_nodes.core.casefile import read_case  # noqa: E402
from pvq_nodes.core.dispatch import Dispatcher, build_opf  # noqa: E402
from pvq_nodes.core.local_control import FallbackSpec  # noqa: E402
from pvq_nodes.ros import topics  # noqa: E402
from pvq_nodes.ros.convert import dispatcher_status_msg, s_to_time_msg  # noqa: E402
from pvq_nodes.ros.node_main import NodeConfigError  # noqa: E402
from pvq_nodes.ros.qos import (CLOCK_QOS, COMMAND_QOS, SECURITY_EVENTS_QOS, TELEMETRY_QOS,  # noqa: E402
                               with_deadline)
from tests.ros.bench_node import BenchNode  # noqa: E402

pytestmark = pytest.mark.ros

NS_PER_S = 1_000_000_000
PLANTS = (3, 5)
MONITORED = (4, 6)
HEAVY = {4: (3.0, 1.7), 6: (3.0, 1.7)}       # thesis 5.3 before the breaker operations
PERIOD_S = 0.25
STALENESS_S = 0.5
DEADLINE_S = 0.25                             # wall s: a test process stalled by a busy host rarely misses it
CLOCK_STEP_NS = 5_000_000
TELEMETRY_EVERY_STEPS = 4                     # 0.02 s
SILENT_FROM_S = 1.0                           # bus 5 stops publishing after this dispatch ...
RESUME_AFTER_UNAVAILABLE_S = 0.27             # ... and resumes this long after the first dispatch without it
STARTUP_TIMEOUT_S = 45.0                      # a Python process importing rclpy and casadi on a busy 2-core host
RUN_TIMEOUT_S = 20.0
LINK_OK, LINK_STALE, LINK_LOST = DispatcherStatus.LINK_OK, DispatcherStatus.LINK_STALE, DispatcherStatus.LINK_LOST

#: The recorder's view of the status: every message (the writer keeps only the last one for late joiners).
STATUS_LOG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)


def dispatcher_params() -> dict:
    return {"use_sim_time": True, "network": "thesis", "enabled": True, "period_s": PERIOD_S,
            "first_at_s": PERIOD_S, "plant_buses": list(PLANTS), "plant_s_rating_mva": [0.5, 0.5],
            "monitored_loads": list(MONITORED), "command_valid_for_s": 1.0, "staleness_limit_s": STALENESS_S,
            "telemetry_deadline_s": DEADLINE_S, "liveliness_lease_s": 1.0,
            "plant_fallbacks": json.dumps([FallbackSpec().to_dict(), FallbackSpec(mode="unity").to_dict()])}


def stamp_s(stamp) -> float:
    return stamp.sec + stamp.nanosec / NS_PER_S


class Rig(BenchNode):
    """The test's node: clock, telemetry writers, status and command readers; steps sim time at wall pace."""

    def __init__(self, domain_id: int, *, intruder: bool = False) -> None:
        super().__init__("links_rig", domain_id)
        n = self.node
        self.clock_pub = n.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        # what inverter_node offers; the intruder offers nothing (infinite deadline and lease)
        self.inverter_pubs = {bus: n.create_publisher(InverterTelemetry, topics.inverter_telemetry(bus),
                                                      with_deadline(TELEMETRY_QOS, 0.02, 1.0)) for bus in PLANTS}
        self.intruder = (n.create_publisher(InverterTelemetry, topics.inverter_telemetry(5), TELEMETRY_QOS)
                         if intruder else None)
        self.security_events: list[SecurityEvent] = []
        self.meter_pubs = {bus: n.create_publisher(LoadMeterTelemetry, topics.meter_telemetry(bus),
                                                   with_deadline(TELEMETRY_QOS, 0.02, 1.0)) for bus in MONITORED}
        self.status: list[DispatcherStatus] = []
        self.commands: dict[int, list[ReactivePowerCommand]] = {bus: [] for bus in PLANTS}
        self.readers = [n.create_subscription(DispatcherStatus, topics.DISPATCHER_STATUS, self.status.append,
                                              STATUS_LOG_QOS)]
        self.readers += [n.create_subscription(ReactivePowerCommand, topics.inverter_command(bus),
                                               self.commands[bus].append, COMMAND_QOS) for bus in PLANTS]
        self.readers.append(n.create_subscription(SecurityEvent, topics.SECURITY_EVENTS, self.security_events.append,
                                                  SECURITY_EVENTS_QOS))
        self.sim_ns = 0
        self.steps = 0
        self.silent: set[int] = set()
        self.last_sent_s: dict[int, float] = {}
        self.resuming: set[int] = set()
        self.first_resumed_s: dict[int, float] = {}
        self.inverter_fields: dict[int, dict[str, float]] = {bus: {} for bus in PLANTS}   # overrides per plant
        self.loads: dict[int, tuple[float, float]] = dict(HEAVY)

    def matched(self) -> bool:
        writers = [self.clock_pub, *self.inverter_pubs.values(), *self.meter_pubs.values()]
        return (all(w.get_subscription_count() >= 1 for w in writers)
                and all(r.get_publisher_count() >= 1 for r in self.readers))

    def step(self) -> None:
        """One clock step; telemetry of every device not silenced, stamped now, every 0.02 s of sim time."""
        self.sim_ns += CLOCK_STEP_NS
        self.steps += 1
        stamp = RosTime(nanoseconds=self.sim_ns).to_msg()
        self.clock_pub.publish(Clock(clock=stamp))
        if self.steps % TELEMETRY_EVERY_STEPS:
            return
        for bus, pub in self.inverter_pubs.items():
            if bus in self.silent:
                continue
            if bus in self.resuming:
                self.resuming.discard(bus)
                self.first_resumed_s[bus] = self.sim_ns / NS_PER_S
            self.last_sent_s[bus] = self.sim_ns / NS_PER_S
            fields = {"p_mw": 0.0, "q_mvar": 0.0, "s_rating_mva": 0.5, "v_pu": 1.0, **self.inverter_fields[bus]}
            msg = InverterTelemetry(bus=bus, control_mode=InverterTelemetry.MODE_DISPATCHED, **fields)
            msg.header.stamp = stamp
            pub.publish(msg)
        for bus, pub in self.meter_pubs.items():
            msg = LoadMeterTelemetry(bus=bus, p_mw=self.loads[bus][0], q_mvar=self.loads[bus][1], v_pu=1.0)
            msg.header.stamp = stamp
            pub.publish(msg)

    def silence(self, bus: int) -> None:
        self.silent.add(bus)

    def resume(self, bus: int) -> None:
        self.silent.discard(bus)
        self.resuming.add(bus)

    def run_until(self, condition: Callable[[], bool], timeout_s: float, what: str, dispatcher,
                  clock: bool = True) -> None:
        """Spin (and, with ``clock``, step sim time at wall pace) until ``condition`` or fail naming ``what``."""
        deadline = time.monotonic() + timeout_s
        next_step = time.monotonic()
        while not condition():
            now = time.monotonic()
            if now > deadline:
                pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}; dispatcher stderr:\n"
                            f"{dispatcher.stderr[-3000:]}")
            if dispatcher.popen.poll() is not None:
                pytest.fail(f"opf_dispatcher exited with {dispatcher.popen.returncode} while waiting for {what}:\n"
                            f"{dispatcher.stderr[-3000:]}")
            if clock and now >= next_step:
                self.step()
                next_step = max(next_step + CLOCK_STEP_NS / NS_PER_S, now)
            self.executor.spin_once(timeout_sec=max(0.0, min(next_step - time.monotonic(), 0.005)))


@contextlib.contextmanager
def dispatcher_and_rig(processes, ros_domain, tmp_path, *, intruder: bool = False,
                       **overrides) -> Iterator[tuple[Any, Rig]]:
    """A real opf_dispatcher_node process with :func:`dispatcher_params` (and ``overrides``) and the test's rig
    (with ``intruder``: a silent writer on bus 5's topic), once the dispatcher has matched every writer and reader of
    the rig; the rig is closed afterwards."""
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"opf_dispatcher": {"ros__parameters": {**dispatcher_params(), **overrides}}}))
    dispatcher = processes.python("-m", "pvq_nodes.nodes.opf_dispatcher_node", "--ros-args", "--params-file",
                                  str(params), name="opf_dispatcher")
    rig = Rig(int(ros_domain["ROS_DOMAIN_ID"]), intruder=intruder)
    try:
        rig.run_until(rig.matched, STARTUP_TIMEOUT_S, "the dispatcher to match every writer and reader",
                      dispatcher, clock=False)
        yield dispatcher, rig
    finally:
        rig.close()


@pytest.mark.parametrize("at_tick", [False, True], ids=["on_arrival", "at_tick"])
def test_silent_plant_becomes_unavailable_and_returns(processes, ros_domain, tmp_path, at_tick):
    """Both ways of reading the telemetry: QoS-event supervision (on arrival), beside an intruder whose silent
    writer on bus 5's topic offers QoS the supervised reader cannot take, and the dispatcher's own at the ticks
    (``read_telemetry_at_tick``), where no deadline is requested (and no intruder runs: it would connect)."""
    with dispatcher_and_rig(processes, ros_domain, tmp_path, read_telemetry_at_tick=at_tick,
                            intruder=not at_tick) as (dispatcher, rig):
        if not at_tick:
            def incompatible() -> list[SecurityEvent]:
                return [e for e in rig.security_events if e.kind == "incompatible_writer"]

            said = "security event incompatible_writer (/inverter/bus5/telemetry)"
            rig.run_until(lambda: incompatible() and said in dispatcher.stderr, 10.0,
                          "the dispatcher's security event for the intruder (message and log line)", dispatcher,
                          clock=False)
            event = incompatible()[0]
            assert (event.reporter, event.source) == ("opf_dispatcher", "/inverter/bus5/telemetry"), event
            assert "stays supervised" in event.detail and event.count >= 1
        assert "bus3/telemetry offers" not in dispatcher.stderr     # the genuine writers are compatible

        # 1. every input fresh
        rig.run_until(lambda: any(stamp_s(s.header.stamp) >= SILENT_FROM_S - 1e-9 for s in rig.status),
                      RUN_TIMEOUT_S, f"the dispatch at {SILENT_FROM_S:g} s", dispatcher)
        healthy = [s for s in rig.status if stamp_s(s.header.stamp) >= 2 * PERIOD_S - 1e-9]
        assert healthy
        for s in healthy:
            assert list(s.inverter_available) == [True, True] and list(s.unavailable_inputs) == []
            # either plant could show a transient LOST if this process stalls
            assert s.inverter_link_state[0] in (LINK_OK, LINK_LOST) and s.inverter_link_state[1] in (LINK_OK,
                                                                                                     LINK_LOST)
            assert list(s.load_link_state) == [LINK_OK, LINK_OK]
            assert s.alarm == DispatcherStatus.ALARM_NONE, s.alarm_text
            assert list(s.q_cmd_mvar) == pytest.approx([0.5, 0.5], abs=1e-4)
        assert any(s.inverter_link_state[1] == LINK_OK for s in healthy)
        if at_tick:  # read 0.05 s before each tick too, and at the tick what arrived since: the newest sample
            assert "telemetry read at the ticks and 0.05 s before each" in dispatcher.stderr
            # the OPF prepared once more at the read before the first tick, with the newest telemetry -- unless
            # the node first ran after that tick was due (a stalled start on a loaded host: the tick is late)
            again = re.search(r"OPF prepared for the first dispatch again, before its tick at t = ([0-9.]+) s: "
                              r"Solve_Succeeded", dispatcher.stderr)
            first_late = re.search(r"dispatch due at \S+ s runs \d+ ms of sim time late", dispatcher.stderr)
            assert again or (first_late and first_late.start() < dispatcher.stderr.index("dispatch 1 at ")), \
                dispatcher.stderr[-3000:]
            if again:
                assert again.start() < dispatcher.stderr.index("dispatch 1 at ")
            for ages in ([s.inverter_input_age_s[0] for s in healthy], [s.load_input_age_s[1] for s in healthy]):
                assert sorted(ages)[len(ages) // 2] <= TELEMETRY_EVERY_STEPS * CLOCK_STEP_NS / NS_PER_S + 1e-9, ages

        # 2. bus 5 falls silent: unavailable once its last sample is older than the staleness limit
        rig.silence(5)
        last_s = rig.last_sent_s[5]

        def bus5_unavailable() -> DispatcherStatus | None:
            return next((s for s in rig.status if "inverter/bus5" in s.unavailable_inputs), None)

        rig.run_until(lambda: bus5_unavailable() is not None, RUN_TIMEOUT_S, "a status listing inverter/bus5 "
                      "in unavailable_inputs", dispatcher)
        first_out = bus5_unavailable()
        tick_out_s = stamp_s(first_out.header.stamp)
        # the first dispatch whose issue time is more than the limit after bus 5's last sample
        assert last_s + STALENESS_S - PERIOD_S < tick_out_s <= last_s + STALENESS_S + PERIOD_S
        previous = [s for s in rig.status if s.dispatch_id < first_out.dispatch_id]
        assert previous and all(s.inverter_available[1] for s in previous)
        assert list(first_out.inverter_available) == [True, False]
        assert first_out.inverter_link_state[0] in (LINK_OK, LINK_LOST)      # supervised too: a stall shows
        assert first_out.inverter_link_state[1] in (LINK_STALE, LINK_LOST)
        assert first_out.inverter_input_age_s[1] > STALENESS_S
        assert first_out.inverter_input_age_s[1] < tick_out_s - last_s + PERIOD_S
        assert first_out.alarm == DispatcherStatus.ALARM_INPUTS_MISSING and first_out.success
        assert "inverter/bus5" in first_out.alarm_text and "unity" in first_out.alarm_text
        assert first_out.q_cmd_mvar[1] == pytest.approx(0.0, abs=1e-9)    # unity fallback: Q held at 0
        assert first_out.q_cmd_mvar[0] == pytest.approx(0.5, abs=1e-4)
        # a silent writer misses its 0.1 s deadline long before the 0.5 s limit: the link shows LOST (beside
        # the intruder's writer too: it cannot switch the supervision off)
        silent = [s for s in rig.status if stamp_s(s.header.stamp) > last_s + DEADLINE_S + PERIOD_S]
        assert any(s.inverter_link_state[1] == LINK_LOST for s in silent), [list(s.inverter_link_state)
                                                                             for s in silent]
        if at_tick:
            assert "telemetry link(s) lost: inverter/bus5" in dispatcher.stderr
            assert "incompatible_writer" not in dispatcher.stderr

        # the commands keep coming, to both plants, with the dispatch's values
        rig.run_until(lambda: all(any(c.dispatch_id == first_out.dispatch_id for c in rig.commands[bus])
                                  for bus in PLANTS), 5.0, "the commands of that dispatch", dispatcher)
        for k, bus in enumerate(PLANTS):
            cmd = next(c for c in rig.commands[bus] if c.dispatch_id == first_out.dispatch_id)
            assert cmd.q_mvar == first_out.q_cmd_mvar[k]

        # 3. bus 5 resumes just after a dispatch: the next dispatch has it back
        rig.run_until(lambda: rig.sim_ns / NS_PER_S >= tick_out_s + RESUME_AFTER_UNAVAILABLE_S, RUN_TIMEOUT_S,
                      "sim time to pass the resume point", dispatcher)
        rig.resume(5)
        rig.run_until(lambda: 5 in rig.first_resumed_s and any(
            stamp_s(s.header.stamp) > rig.first_resumed_s[5] for s in rig.status), RUN_TIMEOUT_S,
            "the first dispatch after bus 5 resumed", dispatcher)
        back = next(s for s in rig.status if stamp_s(s.header.stamp) > rig.first_resumed_s[5])
        assert list(back.inverter_available) == [True, True], back.alarm_text
        assert list(back.unavailable_inputs) == [] and back.inverter_link_state[0] in (LINK_OK, LINK_LOST)
        assert back.inverter_link_state[1] in (LINK_OK, LINK_LOST)          # no longer STALE
        assert back.alarm == DispatcherStatus.ALARM_NONE, back.alarm_text
        assert 0.0 <= back.inverter_input_age_s[1] < PERIOD_S
        assert back.q_cmd_mvar[1] == pytest.approx(0.5, abs=1e-4)


OUTAGE_S = (0.9, 1.8)        # application-layer outage of bus 5's and meter 6's uplinks (fault layer)


def test_application_layer_outage_shows_link_lost_and_clears(processes, ros_domain, tmp_path):
    """The fault layer drops samples DDS has delivered, so no QoS deadline is missed: the dispatcher must
    supervise what the layer hands over. The rig keeps publishing bus 5's and meter 6's telemetry all through
    the outage. The dispatch at 1.25 s sees bus 5 silent for >= 0.35 s (wall, the rig's clock runs at wall pace
    or slower), more than the 0.25 s deadline but less than the 0.5 s staleness limit: only the delivered-sample
    supervision can mark it LINK_LOST there. Every dispatch of the outage shows LINK_LOST, the first after it
    LINK_OK (the next delivered sample clears the mark)."""
    faults = {"seed": 1, "links": [{"link": link, "direction": "uplink", "outages": [list(OUTAGE_S)]}
                                   for link in ("inverter/bus5", "meter/bus6")]}
    with dispatcher_and_rig(processes, ros_domain, tmp_path, link_faults=json.dumps(faults)) as (dispatcher, rig):
        end_s = OUTAGE_S[1] + 2 * PERIOD_S
        rig.run_until(lambda: any(stamp_s(s.header.stamp) >= end_s - 1e-9 for s in rig.status), RUN_TIMEOUT_S,
                      f"the dispatch at {end_s:g} s", dispatcher)
        by_tick = {round(stamp_s(s.header.stamp), 3): s for s in rig.status}
        during = [by_tick[t] for t in (1.25, 1.5, 1.75)]
        for s in during:
            assert s.inverter_link_state[1] == LINK_LOST, (stamp_s(s.header.stamp), list(s.inverter_link_state))
            assert s.load_link_state[1] == LINK_LOST, (stamp_s(s.header.stamp), list(s.load_link_state))
        assert during[0].inverter_input_age_s[1] < STALENESS_S          # LOST before it is stale
        assert "impaired telemetry link(s) lost: inverter/bus5" in dispatcher.stderr
        after = by_tick[2.0]                                              # samples since 1.8 s
        assert after.inverter_link_state[1] == LINK_OK and after.load_link_state[1] == LINK_OK, \
            (list(after.inverter_link_state), list(after.load_link_state))
        assert 0.0 <= after.inverter_input_age_s[1] < PERIOD_S and list(after.unavailable_inputs) == []
        # before the outage the impaired links were supervised too, and nothing was lost
        before = [by_tick[t] for t in (0.5, 0.75)]
        assert all(s.load_link_state[1] == LINK_OK for s in before), [list(s.load_link_state) for s in before]


BAD_FROM_S = 0.6             # bus 5 reports a NaN P from here ...
RATING_FROM_S = 1.1          # ... then a negative rating ...
INFEASIBLE_FROM_S = 1.6      # ... and from here the loads are more than the feeder can serve in the voltage band
END_S = 2.4


def test_bad_telemetry_and_an_infeasible_opf_through_the_node(processes, ros_domain, tmp_path):
    """The dispatcher node on real DDS refuses telemetry that is not finite or reports a negative rating (status
    alarm BAD_INPUT naming the input; the last good sample is used), and when the loads cannot be served it
    holds the last feasible commands with the OPF-failed alarm; it keeps dispatching every period throughout."""
    with dispatcher_and_rig(processes, ros_domain, tmp_path, staleness_limit_s=10.0) as (dispatcher, rig):
        for until_s, change in ((BAD_FROM_S, lambda: rig.inverter_fields[5].update(p_mw=math.nan)),
                                (RATING_FROM_S, lambda: rig.inverter_fields[5].update(p_mw=0.0, s_rating_mva=-0.5)),
                                (INFEASIBLE_FROM_S, lambda: (rig.inverter_fields[5].clear(),
                                                             rig.loads.update({4: (60.0, 30.0), 6: (60.0, 30.0)}))),
                                (END_S, lambda: None)):
            rig.run_until(lambda: rig.sim_ns / NS_PER_S >= until_s, RUN_TIMEOUT_S, f"sim time {until_s:g} s",
                          dispatcher)
            change()
        rig.run_until(lambda: any(stamp_s(s.header.stamp) >= END_S - 1e-9 for s in rig.status), RUN_TIMEOUT_S,
                      f"the dispatch at {END_S:g} s", dispatcher)
        by_tick = {round(stamp_s(s.header.stamp), 3): s for s in rig.status}
        assert sorted(by_tick)[:9] == [0.25 * k for k in range(1, 10)]    # one dispatch every period throughout
        good = by_tick[0.5]
        assert good.alarm == DispatcherStatus.ALARM_NONE and good.success, good.alarm_text
        for t_s in (0.75, 1.0, 1.25, 1.5):                                 # NaN P, then a negative rating
            s = by_tick[t_s]
            assert s.alarm == DispatcherStatus.ALARM_BAD_INPUT and "inverter/bus5" in s.alarm_text, (t_s, s.alarm_text)
            assert s.success and s.inverter_p_mw[1] == 0.0                 # the last good sample, dispatched
        assert "rating" in by_tick[1.25].alarm_text
        failed = [by_tick[t] for t in (1.75, 2.0, 2.25)]
        for s in failed:
            assert s.alarm == DispatcherStatus.ALARM_OPF_FAILED and not s.success, (s.alarm, s.alarm_text)
            assert list(s.q_cmd_mvar) == list(by_tick[1.5].q_cmd_mvar)     # the last feasible commands, held
            assert "OPF failed" in s.alarm_text
        assert dispatcher.popen.poll() is None


# ----- the status message and the parameters, in-process ---------------------------------------------------
def test_status_message_carries_availability_and_link_states():
    network = read_case("thesis").with_inverters({3: 0.5, 5: 0.5})
    d = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network), staleness_limit_s=STALENESS_S)
    for bus in PLANTS:
        d.book.record_inverter(bus, 0.0, 0.2)
    for bus, (p, q) in HEAVY.items():
        d.book.record_meter(bus, p, q, 0.2)
    d.book.record_inverter(3, 0.0, 1.0)
    d.book.record_meter(6, 3.0, 1.7, 1.0)
    d.book.set_link_lost("inverter/bus5")
    outcome = d.dispatch(1.0)
    msg = dispatcher_status_msg(outcome, stamp=s_to_time_msg(1.0), cycle_ms=1.0)
    assert list(msg.inverter_available) == [True, False]
    assert list(msg.inverter_link_state) == [LINK_OK, LINK_LOST]
    assert list(msg.load_link_state) == [LINK_STALE, LINK_OK]
    assert list(msg.unavailable_inputs) == ["inverter/bus5", "meter/bus4"]
    assert list(msg.missing_inputs) == []
    assert msg.alarm == DispatcherStatus.ALARM_INPUTS_MISSING


@pytest.mark.parametrize("overrides, needle", [
    ({"plant_fallbacks": "[{\"mode\": \"hold\"}]"}, "has 1 entries but plant_buses has 2"),
    ({"plant_fallbacks": "[{}, {\"mode\": \"warp\"}]"}, "element [1] (bus 5): mode"),
    ({"plant_fallbacks": "{\"mode\": \"hold\"}"}, "must be a JSON list"),
    ({"plant_fallbacks": "[{"}, "is not valid JSON"),
    ({"link_faults": "{\"links\": [{\"link\": \"inverter/bus5\", \"direction\": \"sideways\"}]}"}, "direction"),
    ({"staleness_limit_s": 0.0}, "staleness_limit_s"),
    ({"telemetry_deadline_s": -0.1}, "telemetry_deadline_s"),
    ({"liveliness_lease_s": 1e9}, "liveliness_lease_s"),
])
def test_bad_link_parameters_name_the_parameter(ros_domain, overrides, needle):
    from pvq_nodes.nodes.opf_dispatcher_node import OpfDispatcherNode

    values = {**dispatcher_params(), **overrides}
    name = next(iter(overrides))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    try:
        with pytest.raises(NodeConfigError) as info:
            OpfDispatcherNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        assert f"parameter {name!r}" in str(info.value) and needle in str(info.value)
    finally:
        rclpy.try_shutdown(context=context)


def test_link_parameters_defaults_follow_the_period(ros_domain):
    from pvq_nodes.nodes.opf_dispatcher_node import OpfDispatcherNode

    values = {k: v for k, v in dispatcher_params().items()
              if k not in ("staleness_limit_s", "telemetry_deadline_s", "liveliness_lease_s", "plant_fallbacks")}
    values["period_s"] = 0.5
    values["enabled"] = False                                  # no OPF build needed here
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    try:
        node = OpfDispatcherNode(context=context, parameter_overrides=[Parameter(k, value=v)
                                                                        for k, v in values.items()])
        try:
            assert node._dispatcher.staleness_limit_s == pytest.approx(2.0)   # 4 * period_s
            assert node.get_parameter("telemetry_deadline_s").value == pytest.approx(0.1)
            assert node.get_parameter("liveliness_lease_s").value == pytest.approx(1.0)
            assert set(node._dispatcher.fallbacks.values()) == {FallbackSpec()}
            assert math.isnan(node.get_parameter("staleness_limit_s").value)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
