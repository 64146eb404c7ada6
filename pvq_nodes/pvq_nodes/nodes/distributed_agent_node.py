"""distributed_agent_node: the agents of the distributed controller (``dispatch.mode: distributed``): one beside
each plant (``agent_bus<N>``) and the substation's (``agent_substation``).

At each dispatch tick (in lock-step in the grid phase, as the dispatcher would) the agent takes its plant's
real power from the plant's own telemetry (it sits beside the plant), the monitored loads of its area from their
meters (over their uplinks, faults and tag checks as the dispatcher's), and runs ``rounds`` message rounds with
its peers over ``/agent/bus<N>/exchange`` (:class:`pvq_nodes.core.controllers.distributed.DistributedAgent`),
then commands its plant on its ``q_cmd`` topic, signed with the plant's key. A peer's message crosses the peer's
uplink: the fault layer's decision on it is taken here, a dropped or delayed one is not used in its round. A
peer not heard within ``round_timeout_s`` (wall) is not waited for again in that dispatch. The substation's
agent takes every plant's last message of a dispatch and sets the substation voltage
(:class:`~pvq_nodes.core.controllers.distributed.SubstationAgent`), signed with the substation's key. Design and
parameters: docs/controllers.md ("The distributed controller").
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from typing import Any

from pvq_msgs.msg import AgentExchange, InverterTelemetry, LoadMeterTelemetry, ReactivePowerCommand, VoltageSetpoint

from pvq_nodes.core.auth import inverter_device, meter_device
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.command_gate import Command, Setpoint
from pvq_nodes.core.controller import ControllerError, q_capability_mvar
from pvq_nodes.core.controllers.distributed import AgentOptions, DistributedAgent, DistributedModel, SubstationAgent
from pvq_nodes.core.faults import DIRECTIONS, decide
from pvq_nodes.core.lockstep import PHASE_GRID
from pvq_nodes.core.names import (NODE_AGENT_SUBSTATION, SUBSTATION_LINK, agent_node_name, inverter_link_name,
                                  meter_link_name)
from pvq_nodes.core.network import NetworkError
from pvq_nodes.core.security_events import KIND_TELEMETRY_REFUSED
from pvq_nodes.nodes.opf_dispatcher_node import UPLINK, latest_tick_ns, tick_grid_ns
from pvq_nodes.ros import topics
from pvq_nodes.ros.auth_params import declare_agent_auth, declare_substation_agent_auth
from pvq_nodes.ros.command_wire import command_msg, setpoint_msg
from pvq_nodes.ros.convert import NS_PER_S, ns_to_time_msg, time_msg_to_s
from pvq_nodes.ros.impaired import LinkFaultLayer, declare_link_faults
from pvq_nodes.ros.lockstep import PacedNode
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import (config_error, declare_double, declare_double_array, declare_int,
                                  declare_int_array, declare_string, require_same_length)
from pvq_nodes.ros.qos import (AGENT_EXCHANGE_QOS, COMMAND_WRITER_QOS, POLLED_TELEMETRY_QOS,
                               lean_subscription_events, reliable, with_deadline)
from pvq_nodes.ros.sampled import SampledInputs
from pvq_nodes.ros.security_events import security_reporter
from pvq_nodes.ros.telemetry_wire import check_inverter_msg, check_meter_msg

DOWNLINK = DIRECTIONS[1]
_POLL_S = 0.0002                  # between two looks at the peers' readers while a round waits


class PeerLinks:
    """An agent's readers of the plants' agent messages: each crosses its sender's uplink and the receiver's own
    link's downlink (``own_link``; the fault layer's decisions are taken here: a dropped or delayed message is
    marked as arrived but not used), its tag is checked, and what passes goes to ``use(peer, msg)``. Read on
    demand (:meth:`wait_for`) while a round waits."""

    def __init__(self, node: Any, peers: list[int], own_link: str, faults: Any, verifier: Any, use: Any,
                 refuse: Any) -> None:
        self._node, self._faults, self._verifier, self._use, self._refuse = node, faults, verifier, use, refuse
        self._own_link = own_link
        self.arrived: dict[int, tuple[int, int]] = {p: (0, -1) for p in peers}     # (dispatch, round)
        self.dropped = 0
        self._inputs = SampledInputs(node)
        for peer in peers:
            self._inputs.subscribe(f"agent{peer}", AgentExchange, topics.agent_exchange(peer),
                                   functools.partial(self.on_message, peer), AGENT_EXCHANGE_QOS)

    def on_message(self, peer: int, msg: AgentExchange) -> None:
        topic = topics.agent_exchange(peer)
        if int(msg.bus) != peer:
            return self._refuse(topic, f"forged: bus {msg.bus} on the topic of bus {peer}")
        key = (int(msg.dispatch_id), int(msg.round))
        if key > self.arrived[peer]:
            self.arrived[peer] = key
        if self._faults is not None:
            now_s = self._node.get_clock().now().nanoseconds / NS_PER_S
            for link, direction in ((inverter_link_name(peer), UPLINK), (self._own_link, DOWNLINK)):
                impairment = self._faults.impairment(link, direction)
                decision = decide(impairment, self._faults.seed, int(msg.sequence), now_s) if impairment else None
                if decision is not None and (decision.drop or decision.delay_s > 0.0):
                    self.dropped += 1
                    return
        if self._verifier is not None:
            reason = self._verifier.check(msg.auth_tag, **exchange_fields(msg))
            if reason is not None:
                return self._refuse(topic, reason)
        try:
            self._use(peer, msg)
        except ControllerError as exc:
            self._refuse(topic, f"malformed: {exc}")

    def wait_for(self, peers: set[int], key: tuple[int, int], timeout_s: float) -> set[int]:
        """Read until each of ``peers`` has sent its message of ``key`` (dispatch, round), or ``timeout_s``
        (wall) passed; returns the peers still not heard."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._inputs.read()
            late = {p for p in peers if self.arrived[p] < key}
            if not late or time.monotonic() >= deadline:
                return late
            time.sleep(_POLL_S)


def exchange_fields(msg: AgentExchange) -> dict[str, Any]:
    """The fields of an agent message its tag covers (:func:`pvq_nodes.core.auth.exchange.exchange_bytes`)."""
    return dict(bus=int(msg.bus), dispatch_id=int(msg.dispatch_id), round_index=int(msg.round),
                sequence=int(msg.sequence), stamp_sec=int(msg.header.stamp.sec),
                stamp_nanosec=int(msg.header.stamp.nanosec), q_mvar=float(msg.q_mvar),
                area_bus=[int(b) for b in msg.area_bus], net_q_mvar=[float(q) for q in msg.net_q_mvar],
                net_p_mw=[float(p) for p in msg.net_p_mw])


def _areas(msg: AgentExchange) -> tuple[dict[int, float], dict[int, float]]:
    buses = [int(b) for b in msg.area_bus]
    if not len(buses) == len(msg.net_q_mvar) == len(msg.net_p_mw):
        raise ControllerError(f"area_bus has {len(buses)} buses, net_q_mvar {len(msg.net_q_mvar)}, net_p_mw "
                              f"{len(msg.net_p_mw)}")
    return dict(zip(buses, map(float, msg.net_q_mvar))), dict(zip(buses, map(float, msg.net_p_mw)))


class _AgentBase(PacedNode):
    """What both kinds of agent declare: the feeder, the plants, the dispatch ticks and the options."""

    def _declare_common(self) -> tuple[Any, list[int], list[float], float, float]:
        network_spec = declare_string(self, "network", "", "case file: absolute path or shipped case name",
                                      allow_empty=False)
        plant_buses = declare_int_array(self, "plant_buses", "bus of every PV plant (every agent)", min_value=1,
                                        unique=True)
        ratings = declare_double_array(self, "plant_s_rating_mva", "rating of each plant (plant_buses order), MVA",
                                       min_value=0.0, min_exclusive=True)
        period_s = declare_double(self, "period_s", 0.25, "dispatch period in sim time, s", min_value=0.0,
                                  min_exclusive=True, max_value=3600.0)
        first_at_s = declare_double(self, "first_at_s", math.nan, "sim time of the first dispatch, s (NaN = "
                                    "period_s)", min_value=0.0)
        self._valid_for_s = declare_double(self, "command_valid_for_s", 1.0, "validity of each command, sim s",
                                           min_value=0.0, min_exclusive=True)
        options_text = declare_string(self, "options", "", "JSON of the agents' options (rounds, round_timeout_s)")
        lease_s = declare_double(self, "liveliness_lease_s", 0.0, "liveliness lease offered by the command writer, "
                                 "wall s (0 = none)", min_value=0.0, max_value=1e6)
        rtf = declare_double(self, "real_time_factor", 1.0, "sim seconds per wall second: the command writer's "
                             "offered deadline is the dispatch period divided by it", min_value=1e-6, max_value=1e6)
        self._faults = declare_link_faults(self, "JSON of the uplink faults of the plants and the area's meters")
        require_same_length(self, "plant_buses",
                            {"plant_buses": len(plant_buses), "plant_s_rating_mva": len(ratings)})
        try:
            self._options = AgentOptions.from_mapping(json.loads(options_text) if options_text.strip() else {},
                                                      "options")
        except (ValueError, TypeError, ControllerError) as exc:
            raise config_error(self, "options", str(exc)) from None
        try:
            network = read_case(network_spec).with_inverters(list(zip(plant_buses, ratings)))
            model = DistributedModel.of(network)
        except (NetworkError, KeyError, OSError, ValueError, ControllerError) as exc:
            raise config_error(self, "network", str(exc)) from None
        self._security = security_reporter(self)
        self._refused = 0
        self._period_ns = int(round(period_s * NS_PER_S))
        first_at_s = period_s if math.isnan(first_at_s) else first_at_s
        self._first_ns = int(round(first_at_s * NS_PER_S))
        self._last_ns: int | None = None
        # the QoS the commanded device requests (as the dispatcher's writers offer it): in real time a deadline
        # of one dispatch period and the lease; in lock-step none
        self._command_qos = (COMMAND_WRITER_QOS if self.lockstep else
                             with_deadline(COMMAND_WRITER_QOS, period_s / rtf, lease_s if lease_s > 0.0 else None))
        return model, list(plant_buses), list(ratings), period_s, first_at_s

    def _start_ticks(self) -> None:
        step_ns = tick_grid_ns(self._first_ns, self._period_ns, self.get_clock().now().nanoseconds) or self._period_ns
        self._timer = self.create_timer(step_ns / NS_PER_S, self.on_timer)

    def _due(self) -> tuple[int, int] | None:
        """``(dispatch id, now ns)`` when a dispatch tick is due, else None."""
        now_ns = self.get_clock().now().nanoseconds
        due_ns = latest_tick_ns(self._first_ns, self._period_ns, now_ns)
        if due_ns is None or (self._last_ns is not None and due_ns <= self._last_ns):
            return None
        self._last_ns = due_ns
        return (due_ns - self._first_ns) // self._period_ns + 1, now_ns

    def _refuse(self, topic: str, reason: str) -> None:
        self._refused += 1
        self._security.report(KIND_TELEMETRY_REFUSED, topic, reason, log=self._refused == 1)

    def on_timer(self) -> None:
        raise NotImplementedError


class DistributedAgentNode(_AgentBase):
    """Books its plant's and area's telemetry; at each tick runs the rounds with its peers and commands."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__("distributed_agent", phases=(PHASE_GRID,), **node_kwargs)
        bus = declare_int(self, "bus", 0, "bus of this agent's plant", min_value=1)
        monitored = declare_int_array(self, "monitored_loads", "load buses whose meters reach SCADA (the area's "
                                      "are read)", min_value=1, unique=True)
        staleness_s = declare_double(self, "staleness_limit_s", math.nan, "a meter sample older than this is not "
                                     "used (its case-file load is), sim s (NaN = 4 * period_s)", min_value=0.0,
                                     min_exclusive=True)
        model, plant_buses, ratings, period_s, first_at_s = self._declare_common()
        if bus not in plant_buses:
            raise config_error(self, "bus", f"{bus} is not among plant_buses {plant_buses}")
        if self.get_name() != agent_node_name(bus):
            raise config_error(self, "bus", f"the node is named {self.get_name()!r}, the agent of bus {bus} is "
                                            f"{agent_node_name(bus)!r}")
        network = model.network
        self._agent = DistributedAgent(model, bus)
        self._bus = bus
        self._rating = dict(zip(plant_buses, ratings))[bus]
        self._peers = [b for b in plant_buses if b != bus]
        area = set(model.area[bus])
        self._meters = [b for b in monitored if b in area]
        case_p, case_q = network.p_load_mw(), network.q_load_mvar()
        self._case = {b: (float(case_p[network.bus_index(b)]), float(case_q[network.bus_index(b)]))
                      for b in self._meters}
        self._staleness_s = 4.0 * period_s if math.isnan(staleness_s) else staleness_s
        self._auth = declare_agent_auth(self, bus, plant_buses, self._meters)

        self._p_mw = 0.0                                              # the plant's real power; until heard, none
        self._meter: dict[int, tuple[float, float, float]] = {}       # bus -> (P, Q, stamp s)
        inputs = self.phase_inputs(PHASE_GRID)
        qos = reliable(POLLED_TELEMETRY_QOS) if self.lockstep else POLLED_TELEMETRY_QOS
        meter_links = [meter_link_name(b) for b in self._meters]
        self._layer = LinkFaultLayer(self, self._faults.for_links(meter_links, UPLINK) if self._faults is not None
                                     else None)
        self._subscribe(inputs, "plant", InverterTelemetry, topics.inverter_telemetry(bus), self.on_plant, qos)
        for b, link in zip(self._meters, meter_links):
            self._subscribe(inputs, link, LoadMeterTelemetry, topics.meter_telemetry(b),
                            functools.partial(self.on_meter, b), qos, link=link)
        self._links = PeerLinks(self, self._peers, inverter_link_name(bus), self._faults,
                                self._auth.peers if self._auth else None, self._hear, self._refuse)
        self._exchange_pub = self.create_publisher(AgentExchange, topics.agent_exchange(bus), AGENT_EXCHANGE_QOS)
        self._command_pub = self.create_publisher(ReactivePowerCommand, topics.inverter_command(bus),
                                                  self._command_qos)
        self._sequence = 0
        self._start_ticks()
        self.get_logger().info(
            f"agent of plant {bus}: area {sorted(area)} (meters {self._meters}), peers {self._peers}; "
            f"{self._options.rounds} rounds a dispatch at {first_at_s:g} s and every {period_s:g} s"
            + ("; messages and commands signed (HMAC-SHA256)" if self._auth is not None else "; nothing signed"))

    def _subscribe(self, inputs: Any, key: str, msg_type: Any, topic: str, callback: Any, qos: Any,
                   link: str = "") -> None:
        """The plant's telemetry directly (the agent is beside it), a meter's over its uplink's faults."""
        group = {"callback_group": inputs.group} if inputs is not None else {}
        if link:
            sub = self._layer.subscribe(msg_type, topic, callback, qos, link=link, direction=UPLINK,
                                        event_callbacks=lean_subscription_events(), **group)
        else:
            sub = self.create_subscription(msg_type, topic, callback, qos, event_callbacks=lean_subscription_events(),
                                           **group)
        if inputs is not None:
            inputs.adopt(key, sub)

    # ----- inputs -----------------------------------------------------------------------------------
    def on_plant(self, msg: InverterTelemetry) -> None:
        if self._auth is not None:
            reason = check_inverter_msg(self._auth.telemetry, inverter_device(self._bus), msg)
            if reason is not None:
                return self._refuse(topics.inverter_telemetry(self._bus), reason)
        self._p_mw = float(msg.p_mw)

    def on_meter(self, bus: int, msg: LoadMeterTelemetry) -> None:
        if self._auth is not None:
            reason = check_meter_msg(self._auth.telemetry, meter_device(bus), msg)
            if reason is not None:
                return self._refuse(topics.meter_telemetry(bus), reason)
        self._meter[bus] = (float(msg.p_mw), float(msg.q_mvar), time_msg_to_s(msg.header.stamp))

    def _hear(self, peer: int, msg: AgentExchange) -> None:
        self._agent.hear(peer, _areas(msg)[0])

    # ----- the rounds ---------------------------------------------------------------------------------
    def on_timer(self) -> None:
        due = self._due()
        if due is None:
            return
        dispatch_id, now_ns = due
        now_s = now_ns / NS_PER_S
        loads = {b: ((p, q) if now_s - stamp <= self._staleness_s else self._case[b])
                 for b, (p, q, stamp) in self._meter.items()}
        loads.update({b: self._case[b] for b in self._meters if b not in loads})
        started = time.perf_counter()
        self._agent.begin(q_capability_mvar(self._p_mw, self._rating), loads, self._p_mw)
        missed: set[int] = set()
        rounds = self._options.rounds
        for r in range(rounds):
            self._send(dispatch_id, r, now_ns, self._agent.message())
            missed |= self._links.wait_for(set(self._peers) - missed, (dispatch_id, r), self._options.round_timeout_s)
            self._agent.step()
        q = self._agent.q_mvar
        self._send(dispatch_id, rounds, now_ns, self._agent.finish())     # the command: for the substation
        command = Command(target_bus=self._bus, q_mvar=q, sequence=dispatch_id, issue_time_ns=now_ns,
                          valid_for_s=self._valid_for_s, dispatch_id=dispatch_id, stamp_ns=now_ns)
        if self._auth is not None:
            command = self._auth.commands.sign_command(command)
        self._command_pub.publish(command_msg(command))
        wall_ms = (time.perf_counter() - started) * 1e3
        self.get_logger().info(f"dispatch {dispatch_id} at {now_s:g} s: Qcmd {q:+.4f} Mvar after {rounds} rounds "
                               f"({wall_ms:.1f} ms wall, {self._agent.compute_s * 1e3:.2f} ms compute)"
                               + (f"; peers not heard in time: {sorted(missed)}" if missed else "")
                               + (f"; {self._links.dropped} peer message(s) lost to link faults so far"
                                  if self._links.dropped else ""))

    def _send(self, dispatch_id: int, round_index: int, now_ns: int, net_q: dict[int, float]) -> None:
        self._sequence += 1
        net_p = self._agent.net_p_mw()
        msg = AgentExchange()
        msg.header.stamp = ns_to_time_msg(now_ns)
        msg.bus, msg.dispatch_id, msg.round, msg.sequence = self._bus, int(dispatch_id), round_index, self._sequence
        msg.area_bus = [int(b) for b in net_q]
        msg.net_q_mvar = [float(q) for q in net_q.values()]
        msg.net_p_mw = [float(net_p.get(b, 0.0)) for b in net_q]
        msg.q_mvar = float(self._agent.q_mvar)
        msg.compute_ms = float(self._agent.compute_s * 1e3)
        if self._auth is not None:
            msg.auth_tag = list(self._auth.messages.tag(**exchange_fields(msg)))
        self._exchange_pub.publish(msg)


class SubstationAgentNode(_AgentBase):
    """Hears every plant's last message of each dispatch and sets the substation voltage."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_AGENT_SUBSTATION, phases=(PHASE_GRID,), **node_kwargs)
        model, plant_buses, _ratings, period_s, first_at_s = self._declare_common()
        self._agent = SubstationAgent(model)
        self._plants = plant_buses
        self._auth = declare_substation_agent_auth(self, plant_buses)
        self._final: dict[int, tuple[dict[int, float], dict[int, float]]] = {}
        self._links = PeerLinks(self, plant_buses, SUBSTATION_LINK, self._faults,
                                self._auth.peers if self._auth else None, self._hear, self._refuse)
        self._setpoint_pub = self.create_publisher(VoltageSetpoint, topics.SUBSTATION_SETPOINT, self._command_qos)
        self._start_ticks()
        self.get_logger().info(f"substation agent: hears plants {plant_buses}, sets the substation voltage at "
                               f"{first_at_s:g} s and every {period_s:g} s"
                               + ("; setpoints signed (HMAC-SHA256)" if self._auth is not None else ""))

    def _hear(self, peer: int, msg: AgentExchange) -> None:
        if int(msg.round) == self._options.rounds:          # the plant's command: its last message
            net_q, net_p = _areas(msg)
            self._agent.hear(peer, net_q, net_p)

    def on_timer(self) -> None:
        due = self._due()
        if due is None:
            return
        dispatch_id, now_ns = due
        rounds = self._options.rounds
        # the plants finish their rounds first: allow every round its timeout
        missed = self._links.wait_for(set(self._plants), (dispatch_id, rounds),
                                      (rounds + 1) * self._options.round_timeout_s)
        v_pu = self._agent.v_setpoint_pu()
        setpoint = Setpoint(v_pu=v_pu, sequence=dispatch_id, issue_time_ns=now_ns, valid_for_s=self._valid_for_s,
                            dispatch_id=dispatch_id)
        if self._auth is not None:
            setpoint = self._auth.commands.sign_setpoint(setpoint)
        self._setpoint_pub.publish(setpoint_msg(setpoint))
        self.get_logger().info(f"dispatch {dispatch_id} at {now_ns / NS_PER_S:g} s: V {v_pu:.4f} pu"
                               + (f"; plants not heard in time: {sorted(missed)}" if missed else ""))


def main(args: list[str] | None = None) -> int:
    return run_node(DistributedAgentNode, args)


if __name__ == "__main__":
    sys.exit(main())
