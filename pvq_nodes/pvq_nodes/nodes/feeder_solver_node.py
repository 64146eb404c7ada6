"""feeder_solver_node: the physical feeder -- an AC power flow of the actual injections, on ``/grid/state``.

Every ``solve_period_s`` of sim time it solves the case ``network`` with the latest P and Q of every plant and
load, as they inject them on the physics plane (``/physics/injections``; never their SCADA telemetry), and the
substation setpoint in force, warm-started, and publishes ``FeederState`` (``converged: false`` with the last
good voltages when it fails) on the physics plane and its SCADA copy.
Setpoints arrive through the fault layer (downlink ``substation``), are converted by
:mod:`pvq_nodes.ros.command_wire` and go through the core's :class:`~pvq_nodes.core.command_gate.SetpointGate`
(authenticated with the ``keystore``); refusals are counted in ``FeederState``. Parameters:
docs/architecture.md; details: docs/msgpath.md ("The feeder solver node").
"""

from __future__ import annotations

import math
import sys
import time

from pvq_msgs.msg import FeederState, PowerInjection, PowerInjections, VoltageSetpoint
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from pvq_nodes.core.auth import SUBSTATION_DEVICE
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.command_gate import SetpointGate, clock_skew_s
from pvq_nodes.core.lockstep import PHASE_DEVICES, PHASE_GRID
from pvq_nodes.core.network import Network, NetworkError
from pvq_nodes.core.powerflow import PowerFlowNotConverged, PowerFlowSolver
from pvq_nodes.core.security_events import KIND_SETPOINT_REFUSED, command_refusal_is_security
from pvq_nodes.ros import topics
from pvq_nodes.ros.command_wire import setpoint_from_msg
from pvq_nodes.ros.convert import NS_PER_S, failed_feeder_state_msg, feeder_state_msg
from pvq_nodes.ros.impaired import LinkFaultLayer, declare_link_faults
from pvq_nodes.ros.lockstep import PacedNode
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.auth_params import declare_commander, declare_verifier
from pvq_nodes.ros.params import (config_error, declare_double, declare_double_array,
                                  declare_int_array, declare_string, require_same_length)
from pvq_nodes.ros.security_events import security_reporter
from pvq_nodes.ros.qos import COMMAND_QOS, PHYSICS_QOS, STATE_QOS, lean_publisher_events, lean_subscription_events

NODE_NAME = "feeder_solver"


def build_feeder(node: Node, case: Network, plant_buses: list[int], ratings_mva: list[float],
                 meter_buses: list[int]) -> Network:
    """The case with exactly the scenario's plants as inverters.

    :raises NodeConfigError: a plant or meter bus that the case does not have, or a plant at the slack bus.
    """
    for name, buses in (("meter_buses", meter_buses), ("plant_buses", plant_buses)):
        for k, bus in enumerate(buses):
            if not case.has_bus(bus):
                raise config_error(node, name, f"element [{k}] = {bus} is not a bus of {case.name!r} "
                                               f"(buses: {case.bus_numbers})")
    try:
        return case.with_inverters(list(zip(plant_buses, ratings_mva)))
    except NetworkError as exc:
        raise config_error(node, "plant_buses", str(exc)) from None


#: Default ``injection_timeout_s``: a plant's injections come every 0.02 s of sim time; 1 s (the scenario's
#: default liveliness lease) leaves room for a real-time run on a loaded host.
DEFAULT_INJECTION_TIMEOUT_S = 1.0


class FeederSolverNode(PacedNode):
    """Solves the feeder's power flow from the devices' physical injections and publishes the state.

    Lock-step: the setpoint is taken at the start of each step's device phase, the injections at the start of
    its grid phase, in which the solve timer fires."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, phases=(PHASE_DEVICES, PHASE_GRID), **node_kwargs)
        network = declare_string(self, "network", "", "case file: absolute path or shipped case name",
                                 allow_empty=False)
        solve_period_s = declare_double(self, "solve_period_s", 0.02, "power-flow period in sim time, s",
                                        min_value=0.0, min_exclusive=True, max_value=3600.0)
        plant_buses = declare_int_array(self, "plant_buses", "bus of each PV plant", min_value=1, unique=True)
        meter_buses = declare_int_array(self, "meter_buses", "bus of each load meter", min_value=1, unique=True)
        ratings = declare_double_array(self, "plant_s_rating_mva", "rating of each plant (plant_buses order), MVA",
                                       min_value=0.0, min_exclusive=True)
        v_setpoint = declare_double(self, "v_substation_pu", math.nan,
                                    "initial substation voltage, pu (NaN: the case file's)",
                                    min_value=0.5, max_value=1.5, allow_nan=True)
        rtf = declare_double(self, "real_time_factor", 1.0, "sim seconds per wall second of the run (the clock "
                             "skew a setpoint's issue time may have in real-time pace)", min_value=1e-6,
                             max_value=1e6)
        self._injection_timeout_s = declare_double(
            self, "injection_timeout_s", DEFAULT_INJECTION_TIMEOUT_S,
            "a plant without a physical injection for this long (sim s) has ceased to energise: its P and Q count "
            "as 0 until it injects again (0 = never)", min_value=0.0, max_value=3600.0)
        fault_table = declare_link_faults(
            self, "JSON LinkFaultTable; its substation downlink impairs the setpoint (''=none)")
        require_same_length(self, "plant_buses",
                            {"plant_buses": len(plant_buses), "plant_s_rating_mva": len(ratings)})
        try:
            case = read_case(network)
        except (ValueError, OSError) as exc:
            raise config_error(self, "network", str(exc)) from None
        if fault_table is not None:
            fault_table = fault_table.for_links(["substation"], ["downlink"])
        command_writer, command_key = declare_commander(self)
        self._verifier = declare_verifier(self, SUBSTATION_DEVICE, kind="setpoint", command_key=command_key)
        self._network = build_feeder(self, case, plant_buses, ratings, meter_buses)
        try:
            self._solver = PowerFlowSolver(self._network)
        except NetworkError as exc:
            raise config_error(self, "network", str(exc)) from None

        self._p_inv_mw = {bus: 0.0 for bus in plant_buses}
        self._q_inv_mvar = {bus: 0.0 for bus in plant_buses}
        self._last_injection_s: dict[int, float] = {}      # sim time each plant last injected
        self._tripped: set[int] = set()                     # plants that ceased to energise
        self._loads = {bus: (self._network.buses[self._network.bus_index(bus)].p_load_mw,
                             self._network.buses[self._network.bus_index(bus)].q_load_mvar)
                       for bus in meter_buses}
        self._v_slack_pu = float(self._network.slack_bus.v_pu) if math.isnan(v_setpoint) else v_setpoint
        self._gate = SetpointGate(self._verifier.check_setpoint if self._verifier is not None else None,
                                  clock_skew_s(None if self.lockstep else rtf))
        self._v0 = None
        self._last_good: FeederState | None = None
        self._failures = 0
        self._warned: set[str] = set()

        self._state_pub = self.physics.publisher(FeederState, topics.GRID_STATE, STATE_QOS,
                                                 event_callbacks=lean_publisher_events())
        # the SCADA domain's copy, for ROS tools (no pvq node reads it there)
        self._mirror_pub = (self.create_publisher(FeederState, topics.GRID_STATE, STATE_QOS,
                                                  event_callbacks=lean_publisher_events())
                            if self.physics.separate else None)
        self.physics.subscribe(PowerInjections, topics.PHYSICS_INJECTIONS, self.on_injections, PHYSICS_QOS,
                               phase=PHASE_GRID)
        self._faults = LinkFaultLayer(self, fault_table)
        inputs = self.phase_inputs(PHASE_DEVICES)
        if inputs is None:
            events = SubscriptionEventCallbacks(
                incompatible_qos=lambda event: self._security.unheard_writer(topics.SUBSTATION_SETPOINT, event))
            self._faults.subscribe(VoltageSetpoint, topics.SUBSTATION_SETPOINT, self.on_setpoint, COMMAND_QOS,
                                   link="substation", direction="downlink", event_callbacks=events)
        else:
            inputs.adopt("substation", self._faults.subscribe(
                VoltageSetpoint, topics.SUBSTATION_SETPOINT, self.on_setpoint, COMMAND_QOS, link="substation",
                direction="downlink", event_callbacks=lean_subscription_events(), callback_group=inputs.group))
        with self.in_phase(PHASE_GRID):
            self._timer = self.create_timer(solve_period_s, self.on_solve_timer)
        self._security = security_reporter(self)
        self._security.guard(topics.SUBSTATION_SETPOINT, [command_writer])
        if self.physics.separate:       # the SCADA copy: nobody else writes /grid/state there
            self._security.guard(topics.GRID_STATE, [])
        # nor on the physics plane (a participant of its domain tampering with the world)
        self._security.guard(topics.GRID_STATE, [], graph=self.physics.node)
        self.get_logger().info(
            f"feeder {self._network.name!r}: {self._network.n_bus} buses, plants at {plant_buses}, meters at "
            f"{meter_buses}; power flow every {solve_period_s:g} s from V = {self._v_slack_pu:g} pu; setpoints "
            + ("not authenticated (no keystore)" if self._verifier is None else
               "must carry a valid HMAC-SHA256 tag" if self._verifier.required else
               "checked when tagged (transition mode)")
            + ("" if self._verifier is None else
               f", keys of session {self._verifier.session}" if self._verifier.session else
               ", long-term keys (no auth_session: tags of other runs verify too)"))

    # ----- inputs -----------------------------------------------------------------------------------
    def on_injections(self, msg: PowerInjections) -> None:
        """Take every entry of a device process' injections, in order; an entry for a bus where the case has no
        such device is ignored (logged once per bus)."""
        now_s = self.get_clock().now().nanoseconds / NS_PER_S
        for entry in msg.inverters:
            if entry.bus in self._p_inv_mw:
                self.on_inverter_injection(entry.bus, entry, now_s)
            else:
                self._warn_once(f"stray inverter{entry.bus}", f"injection of {entry.header.frame_id!r} for bus "
                                f"{entry.bus} ignored: the feeder has no plant there (plants at "
                                f"{sorted(self._p_inv_mw)})")
        for entry in msg.loads:
            if entry.bus in self._loads:
                self.on_load_injection(entry.bus, entry)
            else:
                self._warn_once(f"stray meter{entry.bus}", f"load of {entry.header.frame_id!r} for bus {entry.bus} "
                                f"ignored: the feeder has no meter there (meters at {sorted(self._loads)})")

    def on_inverter_injection(self, bus: int, msg: PowerInjection, now_s: float | None = None) -> None:
        """Take a plant's actual P and Q (generator convention) as its injection (at sim time ``now_s``; None:
        the node's clock)."""
        if not (math.isfinite(msg.p_mw) and math.isfinite(msg.q_mvar)):
            self._warn_once(f"inverter{bus}", f"non-finite injection from the plant at bus {bus} ignored "
                                              f"(p_mw={msg.p_mw}, q_mvar={msg.q_mvar})")
            return
        self._p_inv_mw[bus] = float(msg.p_mw)
        self._q_inv_mvar[bus] = float(msg.q_mvar)
        if now_s is None:
            now_s = self.get_clock().now().nanoseconds / NS_PER_S
        self._last_injection_s[bus] = now_s
        if bus in self._tripped:
            self._tripped.discard(bus)
            self.get_logger().info(f"t = {now_s:.3f} s: the plant at bus {bus} injects again")

    def on_load_injection(self, bus: int, msg: PowerInjection) -> None:
        """Take a load's P and Q (load convention) as its bus load."""
        if not (math.isfinite(msg.p_mw) and math.isfinite(msg.q_mvar)):
            self._warn_once(f"meter{bus}", f"non-finite load from the meter at bus {bus} ignored "
                                           f"(p_mw={msg.p_mw}, q_mvar={msg.q_mvar})")
            return
        self._loads[bus] = (float(msg.p_mw), float(msg.q_mvar))

    def on_setpoint(self, msg: VoltageSetpoint) -> None:
        """Apply a valid, authentic, unexpired and newer substation voltage setpoint (the regulator follows it at
        once); count and log (once per kind of reason) the refused ones."""
        setpoint = setpoint_from_msg(msg)
        reason = self._gate.offer(setpoint, self.get_clock().now().nanoseconds / NS_PER_S)
        if reason is not None:
            if command_refusal_is_security(reason):
                self._security.report(KIND_SETPOINT_REFUSED, topics.SUBSTATION_SETPOINT, reason, log=False)
            kind = ":".join(reason.split(":", 2)[:2]) if reason.startswith("authentication") else \
                reason.split(":", 1)[0]
            self._warn_once(f"setpoint {kind}", f"substation setpoint refused: {reason} ({self._gate.rejected} "
                                                f"refused so far; further refusals of this kind are only counted)")
            return
        self._v_slack_pu = float(setpoint.v_pu)

    def setpoint_refusal(self, msg: VoltageSetpoint) -> str | None:
        """Why ``msg`` would not be applied now (None = it would): see :class:`SetpointGate`. Changes nothing."""
        return self._gate.refusal(setpoint_from_msg(msg), self.get_clock().now().nanoseconds / NS_PER_S)

    @property
    def setpoints_rejected(self) -> int:
        return self._gate.rejected

    @property
    def last_setpoint_rejection(self) -> str:
        return self._gate.last_rejection

    # ----- the physics ------------------------------------------------------------------------------
    def trip_silent_plants(self, now_s: float) -> None:
        """A plant whose last injection is older than ``injection_timeout_s`` has ceased to energise (IEEE 1547:
        an inverter whose controller is gone stops its output): its P and Q are 0 from now until it injects
        again. The feeder knows only that it hears nothing; a dead process and a stalled one look alike."""
        if self._injection_timeout_s <= 0.0:
            return
        for bus, last_s in self._last_injection_s.items():
            if bus not in self._tripped and now_s - last_s > self._injection_timeout_s:
                self._tripped.add(bus)
                self.get_logger().warning(
                    f"t = {now_s:.3f} s: the plant at bus {bus} has injected nothing for {now_s - last_s:.3f} s "
                    f"(> injection_timeout_s {self._injection_timeout_s:g} s): it ceased to energise; its last "
                    f"P {self._p_inv_mw[bus]:+.4f} MW, Q {self._q_inv_mvar[bus]:+.4f} Mvar count as 0")
                self._p_inv_mw[bus] = self._q_inv_mvar[bus] = 0.0

    def on_solve_timer(self) -> None:
        """Solve the power flow with the latest injections and publish ``/grid/state``."""
        now = self.get_clock().now()
        self.trip_silent_plants(now.nanoseconds / NS_PER_S)
        stamp = now.to_msg()
        t_start = time.perf_counter()
        try:
            result = self._solver.solve(p_inv_mw=self._p_inv_mw, q_inv_mvar=self._q_inv_mvar, loads=self._loads,
                                        v_slack_pu=self._v_slack_pu, v0=self._v0)
        except (PowerFlowNotConverged, ValueError) as exc:
            self._failures += 1
            iterations = getattr(exc, "iterations", 0)
            self.get_logger().error(f"power flow failed ({self._failures} so far): {exc}",
                                    throttle_duration_sec=1.0)
            msg = failed_feeder_state_msg(self._last_good, self._network, stamp=stamp, iterations=iterations,
                                          solve_ms=(time.perf_counter() - t_start) * 1e3,
                                          v_substation_pu=self._v_slack_pu,
                                          setpoints_rejected=self._gate.rejected,
                                          last_rejection=self._gate.last_rejection)
            self._publish_state(msg)
            return
        self._v0 = result.v
        msg = feeder_state_msg(self._network, result, stamp=stamp, p_inv_mw=self._p_inv_mw,
                               q_inv_mvar=self._q_inv_mvar, loads=self._loads, v_substation_pu=self._v_slack_pu,
                               setpoints_rejected=self._gate.rejected, last_rejection=self._gate.last_rejection)
        self._last_good = msg
        self._publish_state(msg)

    def _publish_state(self, msg: FeederState) -> None:
        self._state_pub.publish(msg)
        if self._mirror_pub is not None:
            self._mirror_pub.publish(msg)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    @property
    def network(self) -> Network:
        return self._network

    @property
    def v_substation_pu(self) -> float:
        """The substation voltage setpoint in force."""
        return self._v_slack_pu


def main(args: list[str] | None = None) -> int:
    """Console script ``feeder_solver_node``."""
    return run_node(FeederSolverNode, args)


if __name__ == "__main__":
    sys.exit(main())
