"""state_estimator_node: weighted-least-squares state estimation of the feeder from what SCADA sees.

It reads every plant's telemetry, the metered loads' telemetry (over the same uplinks as the dispatcher, with
the same link faults and tag checks) and the substation's P, Q and voltage (from ``/grid/state``: the substation
RTU; the branch-flow meters' P and Q are read from the same state), and at each dispatch tick (in real time
``estimate_lead_s`` before it) estimates the state and every load
(:class:`pvq_nodes.core.estimation.FeederEstimator`); it publishes ``pvq_msgs/StateEstimate`` on
``/estimator/state``, which the dispatcher takes its loads from (``estimation.mode: wls``). In lock-step it
works in the estimate phase, between the devices and the grid. Parameters: docs/estimation.md.
"""

from __future__ import annotations

import functools
import json
import math
import sys
from typing import Any

import numpy as np
from pvq_msgs.msg import FeederState, InverterTelemetry, LoadMeterTelemetry, StateEstimate

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.dispatch_inputs import inverter_input_name, meter_input_name
from pvq_nodes.core.estimation import (ESTIMATE_LEAD_S, BranchMeterError, EstimateOutcome, EstimationSpec,
                                       FeederEstimator, SubstationSample, branch_meter_positions)
from pvq_nodes.core.lockstep import PHASE_ESTIMATE
from pvq_nodes.core.network import NetworkError
from pvq_nodes.core.one_line import branch_flows
from pvq_nodes.core.profiles import Profile, ProfileError
from pvq_nodes.nodes.opf_dispatcher_node import UPLINK, latest_tick_ns, tick_grid_ns
from pvq_nodes.ros import topics
from pvq_nodes.ros.auth_params import declare_estimator_auth
from pvq_nodes.ros.convert import NS_PER_S, ns_to_time_msg, time_msg_to_s
from pvq_nodes.ros.impaired import LinkFaultLayer, declare_link_faults
from pvq_nodes.ros.lockstep import PacedNode
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import (config_error, declare_double, declare_double_array, declare_int_array,
                                  declare_meter_allowance, declare_string, require_same_length)
from pvq_nodes.ros.qos import (POLLED_TELEMETRY_QOS, STATE_QOS, STATUS_QOS, lean_subscription_events,
                               reliable)
from pvq_nodes.ros.sampled import SampledInputs
from pvq_nodes.ros.telemetry_wire import check_inverter_msg, check_meter_msg, verified_sample

NODE_NAME = "state_estimator"


class StateEstimatorNode(PacedNode):
    """Books the telemetry, estimates at the ticks, publishes the estimate."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, phases=(PHASE_ESTIMATE,), **node_kwargs)
        network_spec = declare_string(self, "network", "", "case file: absolute path or shipped case name",
                                      allow_empty=False)
        plant_buses = declare_int_array(self, "plant_buses", "bus of each PV plant", min_value=1, unique=True)
        ratings = declare_double_array(self, "plant_s_rating_mva", "rating of each plant (plant_buses order), MVA",
                                       min_value=0.0, min_exclusive=True)
        metered = declare_int_array(self, "metered_loads", "load buses whose meters reach SCADA", min_value=1,
                                    unique=True)
        period_s = declare_double(self, "period_s", 0.25, "estimate (dispatch) period in sim time, s",
                                  min_value=0.0, min_exclusive=True, max_value=3600.0)
        first_at_s = declare_double(self, "first_at_s", math.nan, "sim time of the first dispatch tick, s "
                                    "(NaN = period_s)", min_value=0.0)
        staleness_s = declare_double(self, "staleness_limit_s", math.nan, "a sample older than this is not fresh, "
                                     "sim s (NaN = 4 * period_s)", min_value=0.0, min_exclusive=True)
        lost_after_s = declare_double(self, "meter_lost_after_s", math.nan, "a meter not heard from for longer "
                                      "than this is lost (its pseudo-measurement or its last sample, as "
                                      "estimation.lost_meter says), sim s (NaN = the staleness limit)",
                                      min_value=0.0, min_exclusive=True)
        lead_s = declare_double(self, "estimate_lead_s", ESTIMATE_LEAD_S,
                                "real time: estimate this long before each tick, sim s (at most the period and the "
                                "first tick's time)", min_value=0.0)
        budget_s = declare_double(self, "bad_data_budget_s", 0.0, "real time: no further search for bad data once "
                                  "an estimate has taken this long, wall s (0 = no bound)", min_value=0.0)
        spec_text = declare_string(self, "estimation", "", "JSON of the EstimationSpec ('' = defaults)")
        pseudo_text = declare_string(self, "pseudo_profiles", "", "JSON list of {bus, p_t_s, p_mw, q_t_s, q_mvar}: "
                                     "the loads' expected values ('' = their case-file loads)")
        faults = declare_link_faults(self, "JSON of the telemetry uplink faults ('' = none)")
        allowance = declare_meter_allowance(self, metered)
        require_same_length(self, "plant_buses",
                            {"plant_buses": len(plant_buses), "plant_s_rating_mva": len(ratings)})
        try:
            spec = EstimationSpec.from_dict(json.loads(spec_text)) if spec_text.strip() else EstimationSpec()
        except (ValueError, TypeError) as exc:
            raise config_error(self, "estimation", f"is not a valid estimation spec: {exc}") from None
        try:
            feeder = read_case(network_spec).with_inverters(list(zip(plant_buses, ratings)))
        except (NetworkError, KeyError, OSError, ValueError) as exc:
            raise config_error(self, "network", str(exc)) from None
        try:
            self._branch_positions = branch_meter_positions(feeder, spec.branch_meters)
        except BranchMeterError as exc:
            raise config_error(self, "estimation", str(exc)) from None
        first_at_s = period_s if math.isnan(first_at_s) else first_at_s
        staleness_s = 4.0 * period_s if math.isnan(staleness_s) else staleness_s
        pseudo = self._pseudo_profiles(pseudo_text)
        lost_after_s = staleness_s if math.isnan(lost_after_s) else min(lost_after_s, staleness_s)
        self._estimator = FeederEstimator(feeder, plant_buses, metered, spec, staleness_limit_s=staleness_s,
                                          meter_lost_after_s=lost_after_s, pseudo=pseudo,
                                          meter_allowance_s=allowance,
                                          budget_s=budget_s if budget_s > 0.0 and not self.lockstep else None)
        self._verifier = declare_estimator_auth(self, plant_buses, metered)

        inputs = self.phase_inputs(PHASE_ESTIMATE)      # lock-step: read at the start of the estimate phase
        # real time: read at each estimate, not sample by sample (at 1,000 buses 140 inputs at 10 Hz kept the
        # executor so busy that the timer ran once in 5 s)
        self._sampled = SampledInputs(self) if inputs is None else None
        inputs = inputs if inputs is not None else self._sampled
        names = self._estimator.book.input_names
        self._faults = LinkFaultLayer(self, faults.for_links(names, UPLINK) if faults is not None else None)
        qos = reliable(POLLED_TELEMETRY_QOS) if self.lockstep else POLLED_TELEMETRY_QOS
        for bus in plant_buses:
            self._subscribe(inputs, InverterTelemetry, topics.inverter_telemetry(bus), inverter_input_name(bus),
                            functools.partial(self.on_inverter_telemetry, bus), qos)
        for bus in metered:
            self._subscribe(inputs, LoadMeterTelemetry, topics.meter_telemetry(bus), meter_input_name(bus),
                            functools.partial(self.on_meter_telemetry, bus), qos)
        self.physics.subscribe(FeederState, topics.GRID_STATE, self.on_grid_state, STATE_QOS, phase=PHASE_ESTIMATE)
        self._pub = self.create_publisher(StateEstimate, topics.ESTIMATOR_STATE, STATUS_QOS)

        self._period_ns = int(round(period_s * NS_PER_S))
        first_ns = int(round(first_at_s * NS_PER_S))
        lead_ns = 0 if self.lockstep else max(min(int(round(lead_s * NS_PER_S)), self._period_ns - 1, first_ns), 0)
        self._first_ns = first_ns - lead_ns
        start_ns = self.get_clock().now().nanoseconds
        step_ns = tick_grid_ns(self._first_ns, self._period_ns, start_ns) or self._period_ns
        self._last_ns: int | None = None
        self._timer = self.create_timer(step_ns / NS_PER_S, self.on_timer)
        self.get_logger().info(
            f"estimating {len(feeder.buses)} buses from plants {plant_buses}, meters {metered} and the substation "
            f"({len(pseudo)} loads with pseudo profiles, the others their case-file loads"
            + (f"; {len(self._branch_positions)} branch-flow meters" if self._branch_positions else "") + ") "
            f"at {first_at_s:g} s and every {period_s:g} s"
            + (f" ({lead_ns / NS_PER_S:g} s before each tick)" if lead_ns else "")
            + f"; samples stale after {staleness_s:g} s; a meter silent for {lost_after_s:g} s is lost: "
            + f"{spec.lost_meter}; noise "
            + (f"seeded {spec.seed}" if spec.noise else "off")
            + ("; telemetry verified (HMAC-SHA256)" if self._verifier is not None else "; telemetry not verified"))

    def _pseudo_profiles(self, text: str) -> dict[int, tuple[Profile, Profile]]:
        if not text.strip():
            return {}
        try:
            return {int(e["bus"]): (Profile(tuple(e["p_t_s"]), tuple(e["p_mw"])),
                                    Profile(tuple(e["q_t_s"]), tuple(e["q_mvar"]))) for e in json.loads(text)}
        except (ValueError, TypeError, KeyError, ProfileError) as exc:
            raise config_error(self, "pseudo_profiles", f"is not a list of pseudo profiles: {exc}") from None

    def _subscribe(self, inputs: Any, msg_type: Any, topic: str, name: str, callback: Any, qos: Any) -> None:
        table = self._faults.table
        if not self.lockstep and table is not None and table.impairment(name, UPLINK) is not None:
            # an impaired uplink delivers on the fault layer's own schedule, as the dispatcher's does
            self._faults.subscribe(msg_type, topic, callback, qos, link=name, direction=UPLINK,
                                   event_callbacks=lean_subscription_events())
            return
        inputs.adopt(name, self._faults.subscribe(msg_type, topic, callback, qos, link=name, direction=UPLINK,
                                                  event_callbacks=lean_subscription_events(),
                                                  callback_group=inputs.group))

    # ----- inputs -----------------------------------------------------------------------------------
    def _authentic(self, check: Any, name: str, msg: Any) -> bool:
        return verified_sample(self._verifier, check, self._estimator.book, name, msg, self.get_logger())

    def on_inverter_telemetry(self, bus: int, msg: InverterTelemetry) -> None:
        name = inverter_input_name(bus)
        if self._authentic(check_inverter_msg, name, msg):
            self._estimator.book.record_inverter(bus, msg.p_mw, time_msg_to_s(msg.header.stamp), q_mvar=msg.q_mvar,
                                                 v_pu=msg.v_pu, now_s=self.known_time_s(), sequence=int(msg.sequence))

    def on_meter_telemetry(self, bus: int, msg: LoadMeterTelemetry) -> None:
        name = meter_input_name(bus)
        if self._authentic(check_meter_msg, name, msg):
            self._estimator.book.record_meter(bus, msg.p_mw, msg.q_mvar, time_msg_to_s(msg.header.stamp),
                                              now_s=self.known_time_s(), sequence=int(msg.sequence))

    def on_grid_state(self, msg: FeederState) -> None:
        """The substation RTU: what the utility delivers into the feeder and the substation's voltage; the
        branch-flow meters: P and Q leaving each metered branch's from bus."""
        flows: dict[int, tuple[float, float]] = {}
        if self._branch_positions:
            network = self._estimator.network
            try:
                every = branch_flows(network, np.asarray(msg.v_pu, dtype=float), np.asarray(msg.angle_deg,
                                                                                             dtype=float))
            except ValueError as exc:          # a state of another feeder: no branch flows from it
                self.get_logger().warning(f"/grid/state gives no branch flows: {exc}", throttle_duration_sec=5.0)
                return
            flows = {pos: (float(every.p_from_mw[pos]), float(every.q_from_mvar[pos]))
                     for pos in self._branch_positions}
        self._estimator.record_substation(SubstationSample(float(msg.p_substation_mw), float(msg.q_substation_mvar),
                                                           float(msg.v_substation_pu), flows),
                                          time_msg_to_s(msg.header.stamp))

    # ----- the estimate -------------------------------------------------------------------------------
    def on_timer(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        due_ns = latest_tick_ns(self._first_ns, self._period_ns, now_ns)
        if due_ns is None or (self._last_ns is not None and due_ns <= self._last_ns):
            return
        self._last_ns = due_ns
        if self._sampled is not None:
            self._sampled.read()
        outcome = self._estimator.estimate(now_ns / NS_PER_S)
        self._pub.publish(estimate_msg(outcome, self._estimator.network.bus_numbers, now_ns))
        if not outcome.success:
            self.get_logger().warning(f"estimate {outcome.estimate_id} at {now_ns / NS_PER_S:g} s: {outcome.status}",
                                      throttle_duration_sec=5.0)
        elif outcome.estimate is not None and outcome.estimate.dropped:
            self.get_logger().warning(f"estimate {outcome.estimate_id} at {now_ns / NS_PER_S:g} s dropped bad data: "
                                      f"{', '.join(outcome.estimate.dropped)}")


def estimate_msg(outcome: EstimateOutcome, buses: tuple[int, ...] | list[int], stamp_ns: int) -> StateEstimate:
    """``/estimator/state`` for one outcome (arrays empty when it failed)."""
    msg = StateEstimate()
    msg.header.stamp = ns_to_time_msg(stamp_ns)
    msg.estimate_id = int(outcome.estimate_id)
    msg.success = bool(outcome.success)
    msg.status = str(outcome.status)
    msg.solve_ms = float(outcome.solve_ms)
    msg.measurements = int(outcome.measurements)
    est = outcome.estimate
    msg.max_normalised_residual = math.nan
    if est is None:
        return msg
    msg.iterations = int(est.iterations)
    msg.objective = float(est.objective)
    msg.bus = [int(b) for b in buses]
    msg.v_pu = [float(est.v_pu[b]) for b in buses]
    msg.v_sigma_pu = [float(est.v_sigma_pu.get(b, math.nan)) for b in buses]
    msg.angle_deg = [float(est.angle_deg[b]) for b in buses]
    load_buses = sorted(outcome.loads)
    msg.load_bus = load_buses
    msg.load_p_mw = [float(outcome.loads[b][0]) for b in load_buses]
    msg.load_q_mvar = [float(outcome.loads[b][1]) for b in load_buses]
    nan_pair = (math.nan, math.nan)
    msg.load_p_sigma_mw = [float(outcome.load_sigmas.get(b, nan_pair)[0]) for b in load_buses]
    msg.load_q_sigma_mvar = [float(outcome.load_sigmas.get(b, nan_pair)[1]) for b in load_buses]
    pseudo = set(outcome.pseudo)
    msg.load_pseudo = [b in pseudo for b in load_buses]
    msg.dropped = list(est.dropped)
    finite = [abs(r) for r in est.residuals.values() if math.isfinite(r)]
    msg.max_normalised_residual = max(finite) if finite else math.nan
    return msg


def main(args: list[str] | None = None) -> int:
    return run_node(StateEstimatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
