"""opf_dispatcher_node: the central controller -- every ``period_s`` of sim time, an OPF (or a plug-in
controller, ``controller``: docs/controllers.md) and one Qcmd per inverter.

It books the latest telemetry of every plant and monitored load (as it arrives, or at the ticks with
``read_telemetry_at_tick``), supervises the telemetry links (QoS deadline and liveliness, or at the tick, and
on what the fault layer ``link_faults`` delivers) and at each tick ``first_at_s + k * period_s`` runs
:meth:`pvq_nodes.core.dispatch.Dispatcher.dispatch`, then publishes one signed ``ReactivePowerCommand`` per
plant, the ``VoltageSetpoint``, any Volt-VAR curves a plug-in set (:mod:`pvq_nodes.ros.curve_sender`) and
``DispatcherStatus``, in that order. Commands and setpoint are built as core objects, signed with the
``keystore`` and put on the wire by :mod:`pvq_nodes.ros.command_wire`. Refused
telemetry of the security kinds, other nodes' writers on the telemetry topics and incompatible ones are
security events (:mod:`pvq_nodes.ros.security_events`), and so is a monitored input whose samples lag behind
the others' (a delay). Parameters: docs/architecture.md; behaviour in detail: docs/msgpath.md ("The dispatcher
node").
"""

from __future__ import annotations

import functools
import gc
import json
import math
import sys
import time
from typing import Any, Callable, Sequence

from pvq_msgs.msg import (DispatcherStatus, InverterTelemetry, LoadMeterTelemetry, ReactivePowerCommand,
                          StateEstimate, VoltageSetpoint)
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.command_gate import Command, Setpoint, clock_skew_s
from pvq_nodes.core.dispatch import DispatchConfigError, Dispatcher, build_opf
from pvq_nodes.core.dispatch_inputs import inverter_input_name, meter_input_name
from pvq_nodes.core.local_control import FallbackSpec, FallbackSpecError
from pvq_nodes.core.lockstep import PHASE_GRID
from pvq_nodes.core.names import NODE_STATE_ESTIMATOR, inverter_node_name, meter_node_name
from pvq_nodes.core.network import NetworkError
from pvq_nodes.core.security_events import (KIND_INCOMPATIBLE_WRITER, KIND_TELEMETRY_DELAYED,
                                            KIND_TELEMETRY_REFUSED, telemetry_refusal_is_security)
from pvq_nodes.core.telemetry_lag import LagWatch, lag_tolerance_s
from pvq_nodes.core.volt_var_curve import curve_receivers
from pvq_nodes.ros import topics
from pvq_nodes.ros.command_wire import CommandEncoder, setpoint_msg
from pvq_nodes.ros.curve_sender import CurveSender
from pvq_nodes.ros.controller_params import declare_controller
from pvq_nodes.ros.convert import NS_PER_S, dispatcher_status_msg, ns_to_time_msg, time_msg_to_s
from pvq_nodes.ros.impaired import LinkFaultLayer, declare_link_faults
from pvq_nodes.ros.lockstep import PacedNode
from pvq_nodes.ros.sampled import SampledInputs
from pvq_nodes.ros.security_events import security_reporter
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.auth_params import declare_dispatcher_auth
from pvq_nodes.ros.params import (config_error, declare_bool, declare_double, declare_double_array,
                                  declare_int_array, declare_meter_allowance, declare_string, require_same_length)
from pvq_nodes.ros.qos import (COMMAND_WRITER_QOS, POLLED_TELEMETRY_QOS, STATUS_QOS, TELEMETRY_QOS,
                               lean_subscription_events, reliable, with_deadline)
from pvq_nodes.ros.telemetry_wire import check_inverter_msg, check_meter_msg, verified_sample

NODE_NAME = "opf_dispatcher"
COMMAND_VALIDITY_PERIODS = 4.0      # command_valid_for_s not given: 4 * period_s
STALENESS_PERIODS = 4.0             # staleness_limit_s not given: 4 * period_s
DEFAULT_TELEMETRY_DEADLINE_S = 5 * 0.02   # 5 telemetry periods of the default 0.02 s
#: a dispatch's log line lists every plant's Qcmd up to this many plants, else their sum and range (the status
#: and the bag have each one; on a SimBench MV grid the list made a 1.5 kB line a minute)
LOGGED_QCMDS = 8
DEFAULT_LIVELINESS_LEASE_S = 1.0
MAX_QOS_TIME_S = 3600.0
MIN_TICK_NS = 1_000_000             # the tick timer never runs on a grid finer than 1 ms of sim time
#: ``read_telemetry_at_tick``: the telemetry is also read this long (sim s) before each tick (``pre_read_lead_s``)
DEFAULT_PRE_READ_LEAD_S = 0.05
UPLINK = "uplink"


def latest_tick_ns(first_ns: int, period_ns: int, now_ns: int) -> int | None:
    """The latest tick ``first_ns + k * period_ns`` (k >= 0) at or before ``now_ns``; None before the first."""
    if now_ns < first_ns:
        return None
    return first_ns + (now_ns - first_ns) // period_ns * period_ns


def tick_grid_ns(first_ns: int, period_ns: int, start_ns: int) -> int:
    """Period of a timer started at ``start_ns`` whose grid contains every ``first_ns + k * period_ns``.

    That is ``gcd((first_ns - start_ns) mod period_ns, period_ns)``; 0 when that step would be finer than
    :data:`MIN_TICK_NS` (then the ticks cannot all be exact).
    """
    step = math.gcd((first_ns - start_ns) % period_ns, period_ns)
    return step if step >= MIN_TICK_NS else 0


def parse_plant_fallbacks(node: Node, text: str, plant_buses: list[int]) -> dict[int, FallbackSpec]:
    """The ``plant_fallbacks`` parameter: a JSON list of ``FallbackSpec`` dicts in ``plant_buses`` order, by bus;
    ``""`` or ``[]`` = none given (every plant the default spec)."""
    name = "plant_fallbacks"
    if not text.strip():
        return {}
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise config_error(node, name, f"is not valid JSON: {exc}") from None
    if not isinstance(data, list):
        raise config_error(node, name, f"must be a JSON list of fallback specs, got {type(data).__name__} "
                                       f"{text!r}")
    if not data:
        return {}
    if len(data) != len(plant_buses):
        raise config_error(node, name, f"has {len(data)} entries but plant_buses has {len(plant_buses)} "
                                       f"({plant_buses}): one spec per plant, in that order")
    specs: dict[int, FallbackSpec] = {}
    for k, (bus, item) in enumerate(zip(plant_buses, data)):
        try:
            specs[bus] = FallbackSpec.from_dict(item)
        except (FallbackSpecError, TypeError) as exc:
            raise config_error(node, name, f"element [{k}] (bus {bus}): {exc}") from None
    return specs


def qcmd_text(q_cmd_mvar: dict[int, float]) -> str:
    """A dispatch's commands for its log line: ``Qcmd [bus3 +0.5000, ...]``, or for more than
    :data:`LOGGED_QCMDS` plants ``Qcmd of N plants: sum ..., bus.. ... to bus.. ...``."""
    if len(q_cmd_mvar) <= LOGGED_QCMDS:
        return "Qcmd [" + ", ".join(f"bus{b} {q:+.4f}" for b, q in q_cmd_mvar.items()) + "]"
    low = min(q_cmd_mvar, key=q_cmd_mvar.__getitem__)
    high = max(q_cmd_mvar, key=q_cmd_mvar.__getitem__)
    return (f"Qcmd of {len(q_cmd_mvar)} plants: sum {sum(q_cmd_mvar.values()):+.4f}, bus{low} "
            f"{q_cmd_mvar[low]:+.4f} to bus{high} {q_cmd_mvar[high]:+.4f}")


class OpfDispatcherNode(PacedNode):
    """Runs the dispatch on the sim-time grid and publishes commands, setpoint and status."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, phases=(PHASE_GRID,), **node_kwargs)
        network = declare_string(self, "network", "", "case file: absolute path or shipped case name",
                                 allow_empty=False)
        enabled = declare_bool(self, "enabled", True, "false = no-support baseline: Qcmd 0 to every inverter")
        q_support = declare_bool(self, "q_support", True, "false (with enabled) = the OPF with every inverter's "
                                 "Q fixed at 0: Qcmd 0 and the OPF's substation voltage")
        period_s = declare_double(self, "period_s", 0.25, "dispatch period in sim time, s",
                                  min_value=0.001, max_value=3600.0)
        first_at_s = declare_double(self, "first_at_s", math.nan, "sim time of the first dispatch, s "
                                    "(NaN: period_s)", min_value=0.0, min_exclusive=True, max_value=1e7,
                                    allow_nan=True)
        plant_buses = declare_int_array(self, "plant_buses", "bus of each PV plant", min_value=1, unique=True)
        ratings = declare_double_array(self, "plant_s_rating_mva", "rating of each plant (plant_buses order), MVA",
                                       min_value=0.0, min_exclusive=True)
        monitored = declare_int_array(self, "monitored_loads", "load buses whose meter telemetry the OPF uses",
                                      min_value=1, unique=True)
        valid_for_s = declare_double(self, "command_valid_for_s", math.nan,
                                     "validity written into each Qcmd, s (0 = no expiry; NaN: 4 * period_s)",
                                     min_value=0.0, max_value=1e7, allow_nan=True)
        staleness_s = declare_double(self, "staleness_limit_s", math.nan,
                                     "an input older than this (sim s) makes its device unavailable to the OPF "
                                     "(NaN: 4 * period_s)", min_value=0.0, min_exclusive=True, max_value=1e7,
                                     allow_nan=True)
        deadline_s = declare_double(self, "telemetry_deadline_s", DEFAULT_TELEMETRY_DEADLINE_S,
                                    "QoS deadline requested on the inverter telemetry subscriptions, wall s "
                                    "(0 = none)", min_value=0.0, max_value=MAX_QOS_TIME_S)
        lease_s = declare_double(self, "liveliness_lease_s", DEFAULT_LIVELINESS_LEASE_S,
                                 "liveliness lease requested of the inverter telemetry writers and offered by "
                                 "the command writers, wall s (0 = none)", min_value=0.0, max_value=MAX_QOS_TIME_S)
        at_tick = declare_bool(self, "read_telemetry_at_tick", False,
                               "read the telemetry at the dispatch ticks (links supervised at the tick) instead "
                               "of as it arrives (links supervised by QoS events)")
        pre_read_lead_s = declare_double(self, "pre_read_lead_s", DEFAULT_PRE_READ_LEAD_S,
                                         "with read_telemetry_at_tick: also read the telemetry this long before "
                                         "each tick, so that the tick takes only what arrived since, sim s "
                                         "(0 = off)", min_value=0.0, max_value=1e7)
        gone_ceases = declare_bool(self, "dead_plant_ceases", True,
                                   "a plant whose telemetry writer is no longer alive has ceased to energise: "
                                   "unavailable at P 0 and Q 0 (false: last P, the Q of its fallback)")
        faults = declare_link_faults(self, "JSON of the telemetry uplink faults ('' = none)")
        covert = declare_link_faults(self, "JSON of a delay attack's uplink impairments, applied by the fault layer "
                                           "and told to nothing else ('' = none; docs/security.md)",
                                     name="covert_link_faults")
        rtf = declare_double(self, "real_time_factor", 1.0,
                             "sim seconds per wall second of the run: offered QoS deadlines (wall time) are the "
                             "sim-time periods divided by it", min_value=1e-6, max_value=1e6)
        fallbacks_text = declare_string(self, "plant_fallbacks", "",
                                        "JSON list of each plant's FallbackSpec, plant_buses order ('' = defaults)")
        require_same_length(self, "plant_buses",
                            {"plant_buses": len(plant_buses), "plant_s_rating_mva": len(ratings)})
        fallbacks = parse_plant_fallbacks(self, fallbacks_text, plant_buses)
        allowance = declare_meter_allowance(self, monitored)      # meters reporting slower than the base period
        use_estimate = declare_bool(self, "use_estimate", False,
                                    "take every load from /estimator/state when fresh (estimation.mode wls)")
        if self.lockstep:      # every sample of a step is read at the tick; links are judged in sim time
            if deadline_s > 0.0 or lease_s > 0.0 or not at_tick:
                self.get_logger().info("lock-step: telemetry read at the ticks, no wall-time deadline or "
                                       "liveliness lease (the staleness limit, in sim time, supervises the links)")
            at_tick, deadline_s, lease_s = True, 0.0, 0.0
        self._signer, self._telemetry_verifier = declare_dispatcher_auth(self, plant_buses, list(monitored))
        if math.isnan(first_at_s):
            first_at_s = period_s
        if math.isnan(staleness_s):
            staleness_s = STALENESS_PERIODS * period_s
        self._valid_for_s = COMMAND_VALIDITY_PERIODS * period_s if math.isnan(valid_for_s) else valid_for_s

        try:
            case = read_case(network)
        except (ValueError, OSError) as exc:
            raise config_error(self, "network", str(exc)) from None
        for k, bus in enumerate(monitored):
            if not case.has_bus(bus):
                raise config_error(self, "monitored_loads", f"element [{k}] = {bus} is not a bus of {case.name!r} "
                                                            f"(buses: {case.bus_numbers})")
        try:
            feeder = case.with_inverters(list(zip(plant_buses, ratings)))
        except (NetworkError, KeyError) as exc:
            raise config_error(self, "plant_buses", str(exc)) from None
        t_build = time.perf_counter()
        controller_spec, controller = declare_controller(self, feeder, build=enabled)
        problem = build_opf(feeder, warm_up=True) if enabled and controller is None else None
        build_ms = (time.perf_counter() - t_build) * 1e3
        try:
            self._dispatcher = Dispatcher(feeder, plant_buses, monitored, problem=problem, enabled=enabled,
                                          staleness_limit_s=staleness_s, fallbacks=fallbacks,
                                          q_support=q_support, gone_ceases=gone_ceases, controller=controller,
                                          controller_name=controller_spec, use_estimates=use_estimate,
                                          meter_allowance_s=allowance,
                                          clock_skew_s=clock_skew_s(None if self.lockstep else rtf))
        except DispatchConfigError as exc:
            raise config_error(self, "plant_buses", str(exc)) from None

        # a zero Duration is the DDS default: no deadline, infinite lease
        command_qos = (COMMAND_WRITER_QOS if self.lockstep else
                       with_deadline(COMMAND_WRITER_QOS, period_s / rtf, lease_s if lease_s > 0.0 else None))
        self._command_pubs = {bus: self.create_publisher(ReactivePowerCommand, topics.inverter_command(bus),
                                                         command_qos) for bus in plant_buses}
        self._command_encoder = CommandEncoder()
        self._curves = CurveSender(self, self._signer,
                                   curve_receivers(fallbacks.items()) if controller is not None else ())
        self._setpoint_pub = self.create_publisher(VoltageSetpoint, topics.SUBSTATION_SETPOINT, command_qos)
        self._status_pub = self.create_publisher(DispatcherStatus, topics.DISPATCHER_STATUS, STATUS_QOS)

        self._deadline_s = deadline_s
        # a slow meter's deadline: the base one plus its report period less the base period (wall s)
        self._input_deadline_s = {meter_input_name(b): deadline_s + extra_s / rtf for b, extra_s in allowance.items()
                                  if deadline_s > 0.0}
        self._lease_s = lease_s
        self._security = security_reporter(self)
        self._refusals_reported: dict[tuple[str, str], int] = {}
        self._also_unsupervised: set[str] = set()
        inputs = self._dispatcher.book.input_names
        self._faults = LinkFaultLayer(self, faults.for_links(inputs, UPLINK) if faults is not None else None,
                                      covert.for_links(inputs, UPLINK) if covert is not None else None)
        # a delay attack's trace: genuine samples falling behind the other inputs' (their own links' latency and
        # jitter allowed); only the declared faults are known here
        declared = self._faults.table.links if self._faults.table is not None else ()
        self._lag = LagWatch(inputs, allowance_s={imp.link: imp.latency_s + imp.jitter_s for imp in declared},
                             tolerance_s=lag_tolerance_s(None if self.lockstep else rtf))
        self._sampled = SampledInputs(self) if at_tick else None
        self._undecodable_said = 0
        self._last_sample_wall_s: dict[str, float] = {}       # at_tick: when a tick last found samples
        inverter_qos = with_deadline(TELEMETRY_QOS, deadline_s, lease_s if lease_s > 0.0 else None)
        self._input_topics = {**{inverter_input_name(b): topics.inverter_telemetry(b) for b in plant_buses},
                              **{meter_input_name(b): topics.meter_telemetry(b) for b in monitored}}
        for bus in plant_buses:
            self._subscribe_telemetry(InverterTelemetry, topics.inverter_telemetry(bus), inverter_input_name(bus),
                                      functools.partial(self.on_inverter_telemetry, bus), inverter_qos,
                                      supervised=deadline_s > 0.0 or lease_s > 0.0)
        for bus in monitored:
            name = meter_input_name(bus)
            meter_qos = (with_deadline(TELEMETRY_QOS, self._input_deadline_s[name], lease_s if lease_s > 0.0 else None)
                         if name in self._input_deadline_s else inverter_qos)
            self._subscribe_telemetry(LoadMeterTelemetry, topics.meter_telemetry(bus), name,
                                      functools.partial(self.on_meter_telemetry, bus), meter_qos,
                                      supervised=deadline_s > 0.0 or lease_s > 0.0)
        self._estimate_input = None
        if use_estimate:         # read at the tick (lock-step: the estimate phase's, published before this one)
            if at_tick:
                self._estimate_input = SampledInputs(self)
                self._estimate_input.subscribe("estimator", StateEstimate, topics.ESTIMATOR_STATE,
                                               self.on_estimate, STATUS_QOS)
            else:
                self.create_subscription(StateEstimate, topics.ESTIMATOR_STATE, self.on_estimate, STATUS_QOS,
                                         event_callbacks=lean_subscription_events())
            self._security.guard(topics.ESTIMATOR_STATE, [NODE_STATE_ESTIMATOR])
        for bus in plant_buses:
            self._security.guard(topics.inverter_telemetry(bus), [inverter_node_name(bus)])
        for bus in monitored:
            self._security.guard(topics.meter_telemetry(bus), [meter_node_name(bus)])

        self._period_ns = int(round(period_s * NS_PER_S))
        self._first_ns = int(round(first_at_s * NS_PER_S))
        start_ns = self.get_clock().now().nanoseconds
        step_ns = tick_grid_ns(self._first_ns, self._period_ns, start_ns)
        exact = step_ns > 0
        if not exact:
            step_ns = self._period_ns
            self.get_logger().warning(
                f"first_at_s {first_at_s:g} s and period_s {period_s:g} s have no common grid of at least "
                f"{MIN_TICK_NS / 1e6:g} ms from the start time {start_ns / NS_PER_S:g} s: each tick is "
                f"dispatched at the next call of a {period_s:g} s timer, up to {period_s:g} s late")
        # the pre-read instants (tick - lead) go on the timer's grid too; not when that grid would be too fine
        self._pre_read_lead_ns = 0
        lead_ns = int(round(pre_read_lead_s * NS_PER_S))
        if at_tick and exact and 0 < lead_ns < self._period_ns:
            pre_step_ns = math.gcd(step_ns, tick_grid_ns(self._first_ns - lead_ns, self._period_ns, start_ns))
            if pre_step_ns >= MIN_TICK_NS:
                step_ns, self._pre_read_lead_ns = pre_step_ns, lead_ns
            else:
                self.get_logger().warning(f"pre_read_lead_s {pre_read_lead_s:g} s puts the reads before the ticks "
                                          f"on no grid of at least {MIN_TICK_NS / 1e6:g} ms: read at the ticks only")
        self._pre_read_tick_ns: int | None = None   # the tick whose pre-read was done
        self._last_tick_ns: int | None = None
        self._timer = self.create_timer(step_ns / NS_PER_S, self.on_tick_timer)
        # once, half a period after start-up: warm the OPF with the first telemetry (on_prepare_timer)
        self._prepare_timer = (self.create_timer(self._period_ns / 2 / NS_PER_S, self.on_prepare_timer)
                               if problem is not None else None)
        what = (f"OPF built and warmed up in {build_ms:.1f} ms ({problem.n_variables} variables, "
                f"{problem.n_constraints} constraints)" if problem is not None
                else f"plug-in controller {controller_spec} built in {build_ms:.1f} ms" if controller is not None
                else "dispatch disabled (no-support baseline)")
        if problem is not None and not q_support:
            what += "; no Q support: every Qcmd 0, the OPF sets only the substation voltage"
        impaired = sorted({imp.link for imp in self._faults.table.links}) if self._faults.table else []
        modes = ", ".join(f"bus{b} {spec.mode}" for b, spec in self._dispatcher.fallbacks.items())
        reading = "as it arrives" if not at_tick else "at the ticks" + (
            f" and {self._pre_read_lead_ns / NS_PER_S:g} s before each" if self._pre_read_lead_ns else "")
        self.get_logger().info(
            f"{what}; plants {plant_buses}, monitored loads {monitored}; dispatch at {first_at_s:g} s and every "
            f"{period_s:g} s; commands valid {self._valid_for_s:g} s; inputs stale after {staleness_s:g} s; "
            f"telemetry read {reading}; "
            f"telemetry deadline {deadline_s:g} s, lease {lease_s:g} s; fallbacks [{modes}]; impaired uplinks "
            f"{impaired or 'none'}; "
            + ("commands not signed, telemetry not verified (no keystore)" if self._signer is None else
               f"commands signed and telemetry verified (HMAC-SHA256, keystore {self._signer.keystore.path}"
               + ("" if self._telemetry_verifier.required else "; untagged telemetry accepted") + ")"))

    # ----- inputs -----------------------------------------------------------------------------------
    def _subscribe_telemetry(self, msg_type: Any, topic: str, name: str, callback: Callable[[Any], None],
                             qos: Any, *, supervised: bool) -> None:
        """One telemetry subscription over the uplink of ``name``, with its link events.

        ``supervised``: the QoS requests a deadline / lease, so an incompatible writer is possible: a security
        event, then also heard on a second subscription without them, while this one keeps supervising
        (docs/security.md, "Security events").
        """
        table = self._faults.table
        impaired = table is not None and table.impairment(name, UPLINK) is not None
        if self._sampled is None or (impaired and not self.lockstep):
            events = SubscriptionEventCallbacks(
                deadline=functools.partial(self.on_telemetry_deadline, name),
                liveliness=functools.partial(self.on_telemetry_liveliness, name),
                incompatible_qos=(functools.partial(self.on_telemetry_incompatible_qos, name, msg_type, topic,
                                                    callback) if supervised else None))
            self._faults.subscribe(msg_type, topic, callback, qos, link=name, direction=UPLINK,
                                   event_callbacks=events)
            return
        # read at the tick: no deadline / lease requested, no event handlers (see SampledInputs)
        self._sampled.adopt(name, self._faults.subscribe(
            msg_type, topic, callback, reliable(POLLED_TELEMETRY_QOS) if self.lockstep else POLLED_TELEMETRY_QOS,
            link=name, direction=UPLINK,
            event_callbacks=lean_subscription_events(), callback_group=self._sampled.group), records=True)
        self._last_sample_wall_s[name] = time.monotonic()

    def read_at_tick(self) -> None:
        """``read_telemetry_at_tick``: take the samples since the last tick and supervise the links: an input
        with no sample for longer than the deadline (wall time) is LINK_LOST (its next sample clears it)."""
        if self._sampled is None:
            return
        now_s = time.monotonic()
        newly_lost: list[str] = []
        for name, count in self._sampled.read().items():
            if count:                   # booking the samples cleared the link's LOST mark
                self._last_sample_wall_s[name] = now_s
                continue
            silent_s = now_s - self._last_sample_wall_s[name]
            if self._deadline_s > 0.0 and silent_s > self.deadline_of(name) \
                    and self._dispatcher.book.set_link_lost(name):
                newly_lost.append(name)
        if self._sampled.undecodable > self._undecodable_said:
            self.get_logger().warning(f"{self._sampled.undecodable - self._undecodable_said} telemetry sample(s) "
                                      f"did not decode and were dropped (last: {self._sampled.last_decode_error})")
            self._undecodable_said = self._sampled.undecodable
        if newly_lost:                  # one line per tick, however many links went silent at once
            shown = ", ".join(newly_lost[:10]) + (f" and {len(newly_lost) - 10} more" if len(newly_lost) > 10 else "")
            self.get_logger().warning(f"telemetry link(s) lost: {shown}: no sample for more than the "
                                      f"{self._deadline_s:g} s deadline"
                                      + (" (longer for the slower meters)" if self._input_deadline_s else ""))

    def deadline_of(self, name: str) -> float:
        """The telemetry deadline of input ``name`` (wall s): the base one, longer for a slow meter."""
        return self._input_deadline_s.get(name, self._deadline_s)

    def on_estimate(self, msg: StateEstimate) -> None:
        """A state estimate: its loads for the next dispatches (a failed estimate changes nothing)."""
        if msg.success:
            self._dispatcher.record_estimate(int(msg.estimate_id), time_msg_to_s(msg.header.stamp),
                                             dict(zip(msg.load_bus, zip(msg.load_p_mw, msg.load_q_mvar))))

    def supervise_impaired_links(self) -> None:
        """The deadline on what the fault layer delivers: an input over an impaired uplink with nothing handed
        over for longer than ``telemetry_deadline_s`` (wall time) is LINK_LOST (its next sample clears it).
        An outage of the fault layer drops samples DDS delivered, so the QoS deadline does not see it."""
        table = self._faults.table
        if table is None or self._deadline_s <= 0.0:
            return
        now_s = time.monotonic()
        newly_lost: list[str] = []
        for impairment in table.links:
            silent_s = self._faults.silent_s(impairment.link, UPLINK, now_s)
            if silent_s is not None and silent_s > self.deadline_of(impairment.link) \
                    and self._dispatcher.book.set_link_lost(impairment.link):
                newly_lost.append(f"{impairment.link} ({silent_s:.2f} s)")
        if newly_lost:
            self.get_logger().warning(f"impaired telemetry link(s) lost: {', '.join(newly_lost)} without a "
                                      f"delivered sample, more than the {self._deadline_s:g} s deadline")

    def on_inverter_telemetry(self, bus: int, msg: InverterTelemetry) -> None:
        """Book a plant's P, Q, PCC voltage and control mode with its stamp (refused when its tag does not
        verify, when not newer than the stored sample or from the future, when not finite or the reported
        rating is not a finite number > 0; reported at the next dispatch)."""
        book = self._dispatcher.book
        name = inverter_input_name(bus)
        if not self._authentic(check_inverter_msg, name, msg):
            return
        was_lost = book.link_lost(name)
        stamp_s = time_msg_to_s(msg.header.stamp)
        if book.record_inverter(bus, msg.p_mw, stamp_s, q_mvar=msg.q_mvar, v_pu=msg.v_pu,
                                control_mode=int(msg.control_mode), s_rating_mva=msg.s_rating_mva,
                                now_s=self.known_time_s(), sequence=self._replay_key(name, msg)):
            self._watch_lag(name, stamp_s)
        if was_lost:
            self._say_link_back(name, msg.header.stamp)

    def on_meter_telemetry(self, bus: int, msg: LoadMeterTelemetry) -> None:
        """Book a monitored load's measured P and Q with its stamp (refused as a plant's sample is)."""
        book = self._dispatcher.book
        name = meter_input_name(bus)
        if not self._authentic(check_meter_msg, name, msg):
            return
        was_lost = book.link_lost(name)
        stamp_s = time_msg_to_s(msg.header.stamp)
        if book.record_meter(bus, msg.p_mw, msg.q_mvar, stamp_s, now_s=self.known_time_s(),
                             sequence=self._replay_key(name, msg)):
            self._watch_lag(name, stamp_s)
        if was_lost:
            self._say_link_back(name, msg.header.stamp)

    def _watch_lag(self, name: str, stamp_s: float) -> None:
        """A booked sample that lags behind the other inputs', a run of them: a delay (docs/security.md)."""
        lag_s = self._lag.note(name, stamp_s)
        if lag_s is not None:
            self._security.report(KIND_TELEMETRY_DELAYED, name,
                                  f"{name} samples lag {lag_s:.3f} s behind the freshest input's (held back on "
                                  f"the way: a man in the middle?)")

    def _replay_key(self, name: str, msg: Any) -> int | None:
        """The sample's sequence, by which the book knows a replay; None for an input also heard on a second,
        unsupervised reader (an incompatible writer's), where a genuine sample arrives twice."""
        return None if name in self._also_unsupervised else int(msg.sequence)

    def _authentic(self, check: Callable[[Any, str, Any], str | None], name: str, msg: Any) -> bool:
        """Whether the sample of input ``name`` may be booked (no keystore: always). One whose tag does not verify
        (``check``: :func:`check_inverter_msg` or :func:`check_meter_msg`) is counted by the book, never booked
        (it cannot clear a lost link), and logged and sent as a security event the first time per link and reason
        kind (the dispatch ticks send the running counts: a flood costs no more per sample than the count)."""
        return verified_sample(self._telemetry_verifier, check, self._dispatcher.book, name, msg, self.get_logger(),
                               self._report_refusals)

    def _report_refusals(self) -> None:
        """Send the telemetry refusals of the security kinds counted since the last call as security events
        (the input is the source; a flood is counted, not sent sample by sample)."""
        for name, kinds in self._dispatcher.book.refusals().items():
            for kind, count in kinds.items():
                before = self._refusals_reported.get((name, kind), 0)
                if count > before and telemetry_refusal_is_security(kind):
                    self._refusals_reported[(name, kind)] = count
                    self._security.report(KIND_TELEMETRY_REFUSED, name, f"{kind} sample(s) refused",
                                          count=count - before, log=False)

    def _say_link_back(self, name: str, stamp: Any) -> None:
        """Log that a lost link's sample has arrived (a returning link, a restarted device: the time the
        dispatcher hears it again, which the next tick uses)."""
        now_s = self.get_clock().now().nanoseconds / NS_PER_S
        self.get_logger().info(f"telemetry link {name} back at t = {now_s:.3f} s: a sample stamped "
                               f"{time_msg_to_s(stamp):.3f} s")

    def on_telemetry_deadline(self, name: str, info: Any) -> None:
        """QoS deadline missed on the telemetry of ``name``: its link is lost until the next sample."""
        if self._dispatcher.book.set_link_lost(name):
            self.get_logger().warning(f"telemetry link {name} lost: no sample within the {self.deadline_of(name):g} "
                                      f"s deadline (missed {info.total_count} times so far)")

    def on_telemetry_liveliness(self, name: str, info: Any) -> None:
        """Liveliness changed on the telemetry of ``name``: no writer alive any more = link lost."""
        book = self._dispatcher.book
        if info.alive_count == 0 and (info.alive_count_change < 0 or info.not_alive_count_change > 0):
            if book.set_writer_gone(name):
                assumed = ""
                if name.startswith("inverter/"):
                    assumed = ("; the plant is taken to have ceased to energise (P 0, Q 0) until it is heard again"
                               if self._dispatcher.gone_ceases else "; the plant is taken to be in its fallback")
                self.get_logger().warning(f"telemetry link {name} lost: its writer is no longer alive{assumed}")
        elif info.alive_count > 0 and book.writer_gone(name):
            book.set_writer_gone(name, False)     # a writer is back; its next sample clears the lost mark

    def on_telemetry_incompatible_qos(self, name: str, msg_type: Any, topic: str, callback: Callable[[Any], None],
                                      info: Any) -> None:
        """A writer on the telemetry topic of ``name`` offers a longer deadline / lease than requested (or none),
        so DDS does not connect it to the supervised subscription: a security event (an intruder's, or a device
        started by hand with other settings). Its samples are heard on a second subscription without deadline
        and lease (their tags decide), and the supervised one goes on supervising the writers it has: no
        writer can switch the supervision off."""
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        self._security.report(
            KIND_INCOMPATIBLE_WRITER, topic,
            f"a writer on {topic} offers QoS incompatible with the requested deadline {self._deadline_s:g} s / "
            f"lease {self._lease_s:g} s ({policy}); heard without them, tags checked, {name} stays supervised")
        if name not in self._also_unsupervised:
            self._also_unsupervised.add(name)
            self._subscribe_telemetry(msg_type, topic, name, callback, TELEMETRY_QOS, supervised=False)

    # ----- dispatch ---------------------------------------------------------------------------------
    def on_prepare_timer(self) -> None:
        """Once, half a dispatch period after start-up and only before this instance's first dispatch: read the
        telemetry so far and solve the OPF with it outside the cycle (:meth:`Dispatcher.prepare`), so that the
        first dispatch starts from the measured state instead of the case file's."""
        timer, self._prepare_timer = self._prepare_timer, None
        if timer is None:
            return
        timer.cancel()
        if self._last_tick_ns is not None:
            return
        self.read_at_tick()
        self._prepare(self.get_clock().now().nanoseconds / NS_PER_S)

    def _prepare(self, now_s: float, when: str = "") -> None:
        """:meth:`Dispatcher.prepare` at ``now_s``, logged."""
        done = self._dispatcher.prepare(now_s)
        if done is not None:
            missing = f"; not heard from yet: {len(done.missing)} inputs (case-file values)" if done.missing else ""
            solves = f" ({done.solves} solves)" if done.solves > 1 else ""
            self.get_logger().info(f"OPF prepared for the first dispatch{when} at t = {now_s:g} s: {done.status}, "
                                   f"{done.iterations} iterations in {done.solve_ms:.1f} ms{solves}{missing}")

    def latest_due_tick_ns(self, now_ns: int) -> int | None:
        """The latest dispatch tick ``first_at_s + k * period_s`` at or before ``now_ns`` (None before the first)."""
        return latest_tick_ns(self._first_ns, self._period_ns, now_ns)

    def on_tick_timer(self) -> None:
        """Timer call: dispatch the latest tick due, once; or, ``pre_read_lead_s`` before a tick, read the
        telemetry (:meth:`pre_read`)."""
        t_tick = time.perf_counter()
        now_ns = self.get_clock().now().nanoseconds
        tick_ns = self.latest_due_tick_ns(now_ns)
        if tick_ns is None or (self._last_tick_ns is not None and tick_ns <= self._last_tick_ns):
            self.pre_read(now_ns, self._first_ns if tick_ns is None else tick_ns + self._period_ns)
            return
        if self._last_tick_ns is not None and tick_ns > self._last_tick_ns + self._period_ns:
            missed = (tick_ns - self._last_tick_ns) // self._period_ns - 1
            self.get_logger().warning(f"{missed} dispatch tick(s) before {tick_ns / NS_PER_S:g} s superseded: "
                                      f"the node did not run in time (host overloaded?)")
        late_ns = now_ns - tick_ns
        if late_ns * 10 > self._period_ns:
            self.get_logger().warning(f"dispatch due at {tick_ns / NS_PER_S:g} s runs {late_ns / 1e6:.0f} ms "
                                      f"of sim time late")
        self._last_tick_ns = tick_ns
        self.read_at_tick()
        if self._estimate_input is not None:
            self._estimate_input.read()
        self.supervise_impaired_links()
        # no garbage collection inside the cycle: a collection due now runs after it, in the idle time
        # before the next tick (the cycle allocates little; the telemetry callbacks between ticks a lot)
        collecting = gc.isenabled()
        gc.disable()
        try:
            self.dispatch(tick_ns, now_ns, t_tick)
        finally:
            if collecting:
                gc.enable()

    def pre_read(self, now_ns: int, next_tick_ns: int) -> None:
        """Read the sampled telemetry once within ``pre_read_lead_s`` before ``next_tick_ns``. The readers keep
        only their newest sample, so the tick then takes just the samples that arrived since and the dispatch
        uses the same inputs as a read of everything at the tick, with less of the reading inside its cycle."""
        if self._pre_read_lead_ns and now_ns >= next_tick_ns - self._pre_read_lead_ns \
                and self._pre_read_tick_ns != next_tick_ns:
            self._pre_read_tick_ns = next_tick_ns
            self.read_at_tick()
            if self._last_tick_ns is None and self._dispatcher.enabled:
                # before this instance's first tick, with the newest telemetry: the first dispatch then starts
                # where the OPF settled on inputs at most the lead old
                if self._prepare_timer is not None:
                    self._prepare_timer.cancel()
                    self._prepare_timer = None
                self._prepare(now_ns / NS_PER_S, " again, before its tick")

    def dispatch(self, tick_ns: int, now_ns: int, t_tick: float) -> None:
        """Run one dispatch due at ``tick_ns``, issued at ``now_ns`` (sim time); publish commands, setpoint
        and status. ``t_tick`` is the wall time (``perf_counter``) the tick callback started."""
        outcome = self._dispatcher.dispatch(now_ns / NS_PER_S)
        signer = self._signer
        encode = self._command_encoder.encode
        dispatch_id = int(outcome.dispatch_id)
        for bus, pub in self._command_pubs.items():
            command = Command(target_bus=bus, q_mvar=float(outcome.q_cmd_mvar[bus]), sequence=dispatch_id,
                              issue_time_ns=now_ns, valid_for_s=self._valid_for_s, dispatch_id=dispatch_id,
                              stamp_ns=now_ns)
            if signer is not None:
                command = signer.sign_command(command)
            pub.publish(encode(command))
        setpoint = Setpoint(v_pu=float(outcome.v_substation_pu), sequence=dispatch_id, issue_time_ns=now_ns,
                            valid_for_s=self._valid_for_s, dispatch_id=dispatch_id)
        if signer is not None:
            setpoint = signer.sign_setpoint(setpoint)
        self._setpoint_pub.publish(setpoint_msg(setpoint))
        self._curves.send(outcome.volt_var, dispatch_id=dispatch_id, now_ns=now_ns)
        cycle_ms = (time.perf_counter() - t_tick) * 1e3
        status = dispatcher_status_msg(outcome, stamp=ns_to_time_msg(tick_ns), cycle_ms=cycle_ms,
                                       refusals=self._dispatcher.book.refusals())
        self._status_pub.publish(status)
        self._report_refusals()
        if outcome.alarm:
            self.get_logger().warning(f"dispatch {outcome.dispatch_id} at {tick_ns / NS_PER_S:g} s: "
                                      f"{outcome.alarm.name}: {outcome.alarm_text}"
                                      + self._graph_note(outcome.inputs.missing))
        else:
            self.get_logger().info(f"dispatch {outcome.dispatch_id} at {tick_ns / NS_PER_S:g} s: "
                                   f"{qcmd_text(outcome.q_cmd_mvar)} Mvar, V {outcome.v_substation_pu:.4f} pu, "
                                   f"{outcome.solver_status} in {outcome.solve_ms:.1f} ms")


    def _graph_note(self, missing: Sequence[str]) -> str:
        """For inputs never received: how many writers of each topic DDS discovery shows this node (0 = the
        device's participant not discovered yet; more = discovered, yet nothing delivered)."""
        if not missing:
            return ""
        counts = ", ".join(f"{self._input_topics[name]} {self.count_publishers(self._input_topics[name])}"
                           for name in missing if name in self._input_topics)
        return f" (publishers in the DDS graph: {counts})"


def main(args: list[str] | None = None) -> int:
    """Console script ``opf_dispatcher_node``."""
    return run_node(OpfDispatcherNode, args)


if __name__ == "__main__":
    sys.exit(main())
