"""opf_dispatcher_node: the central controller -- every ``period_s`` of sim time, an OPF and one Qcmd per inverter.

At start-up it reads the case file ``network``, puts the plants in as inverters (``plant_s_rating_mva``) and
builds the OPF once (:func:`pvq_nodes.core.dispatch.build_opf`; the build time is logged). It keeps the
latest ``InverterTelemetry`` (P, Q, PCC voltage, control mode) of every plant and ``LoadMeterTelemetry`` P/Q of
every monitored load (``monitored_loads``) with their stamps; unmonitored loads come from the case file.

Reading the telemetry: as it arrives (default), or, with ``read_telemetry_at_tick``, at the dispatch ticks
(:class:`pvq_nodes.ros.sampled.SampledInputs`, SCADA polling): each DDS reader holds the newest sample of its
device (``POLLED_TELEMETRY_QOS``, depth 1) and each tick takes it before it builds the OPF's inputs, so that
the node does not wake up for every sample of every device between ticks (140 devices at 10 Hz kept the
dispatcher's executor busy most of a CPU core), nor convert samples a newer one replaced (with depth 5, 2-3
samples per device and tick, most of the tick's read time at 140 devices). What a dispatch uses is the same
either way: the newest sample of each input, with its stamp. At the tick the links are then supervised by the
node itself instead of by DDS QoS events: an input whose reader held no sample at this tick and none for
longer than ``telemetry_deadline_s`` (wall time) is LINK_LOST; no deadline and no lease are requested, so every
writer connects. Telemetry over an impaired link (``link_faults``) is read as it arrives in both modes, since
the fault layer releases it on its own timers.

Telemetry links (docs/architecture.md, "Communication faults, detection and fallbacks"): every telemetry
subscription is the uplink of ``inverter/bus<N>`` / ``meter/bus<N>`` through the fault layer
(:class:`pvq_nodes.ros.impaired.LinkFaultLayer`, impairments from ``link_faults``). An input older than
``staleness_limit_s`` makes its device unavailable to the OPF (a plant's Q fixed at what its fallback in
``plant_fallbacks`` implies, a load from the case file; :class:`pvq_nodes.core.dispatch.Dispatcher`). The
inverter telemetry subscriptions request a QoS deadline ``telemetry_deadline_s`` and a liveliness lease
``liveliness_lease_s`` (wall time, as DDS counts them; 0 = none); a missed deadline or a writer no longer
alive marks the link LINK_LOST until its next sample. An impaired uplink is also supervised on what the fault
layer delivers, since its drops come after DDS delivered the samples and so miss no QoS deadline: at each tick,
an impaired input with no sample handed over for longer than ``telemetry_deadline_s`` (wall time, as DDS
counts it; :meth:`LinkFaultLayer.silent_s`) is LINK_LOST until its next delivered sample. DDS connects a
writer only if it offers a deadline and a lease no longer than those requested: an inverter writer offering a
longer one or none (e.g. an inverter
started with ``liveliness_lease_s`` 0) is reported once (incompatible QoS) and then heard on a second,
unsupervised subscription, so its data still arrive. The meter telemetry subscriptions are supervised the same
way (load_meter_node offers its period and the lease). The command and setpoint writers offer a deadline of
``period_s / real_time_factor`` (the period in wall time) and the lease
``liveliness_lease_s``, no longer than what the inverters' command subscriptions request in a scenario run
(``command_deadline_s`` > ``period_s``, the run's one lease).

Dispatch ticks are at ``first_at_s + k * period_s`` of sim time exactly. One ROS timer on the sim clock,
created at start-up, fires on a grid that contains every tick: its period is the largest step that puts both
``first_at_s`` and ``period_s`` on its grid (``period_s`` itself when ``first_at_s`` is a multiple of it).
Each call dispatches the latest tick due (``first_at_s + k * period_s <= now``) unless it was dispatched
already. So a call that comes late -- the process was busy, or the clock had already run when the node
started (rcl then skips the missed timer periods) -- still dispatches the tick it missed, late, instead of
dropping it; ticks older than the latest due one are superseded by it. With ``read_telemetry_at_tick`` the
grid also holds the instants ``pre_read_lead_s`` before each tick, where the telemetry is read once (so that
the tick itself takes only the samples that arrived since: the readers keep their newest sample only, so the
inputs are the same); before the node's first tick the OPF is also prepared there with what it read
(:meth:`Dispatcher.prepare`, as half a period after start-up), so that the first dispatch starts from inputs at
most the lead old. The samples read at a tick are taken raw and decoded by :mod:`pvq_nodes.ros.cdr`, and
the commands are encoded by it and published raw: the same fields on the wire, without rclpy's conversion
through the message classes (1,000 buses, 100 plants + 40 meters: the tick's read and the commands 3.0 ms
against 4.3 ms at the median; benchmarks/RESULTS.md, scale).

Each dispatch (logic in :class:`pvq_nodes.core.dispatch.Dispatcher`) publishes, in this order:

1. one ``ReactivePowerCommand`` per inverter on ``/inverter/bus<N>/q_cmd`` (``sequence`` = dispatch id,
   ``issue_time`` = now, ``valid_for_s`` = ``command_valid_for_s``): the OPF's Q, or 0 when ``enabled`` is
   false (no-support baseline), or the last successful commands when the OPF fails;
2. the ``VoltageSetpoint`` on ``/substation/v_setpoint`` (the OPF's substation voltage; disabled: the case
   file's);
3. ``DispatcherStatus`` on ``/dispatcher/status`` with the inputs used, their ages and link states, each
   plant's availability, the missing and unavailable inputs, the solver's status, iterations and time,
   ``cycle_ms`` (wall time from the tick to the last command published), the optimal losses in kW and the
   alarm.

Authenticated commands (docs/architecture.md, "Authenticated commands"): with a ``keystore`` every Qcmd and
the setpoint carry an HMAC-SHA256 ``auth_tag`` (:class:`pvq_nodes.core.auth.CommandSigner`) made with the key
of ``inverter/bus<N>`` / ``substation``, computed last, over the fields as published. The keystore must hold
the key of every plant and of the substation (a missing one is a configuration error at start-up naming
it). ``require_auth`` changes nothing in what the dispatcher sends (it signs whenever it has a keystore); true
without a keystore is a configuration error, as for the devices.

Refused telemetry: a sample whose ``p_mw``, ``q_mvar``, ``v_pu`` or stamp is not finite, or whose
``s_rating_mva`` is not a finite number > 0, is not used (the previous sample stands) and is reported at the
next dispatch (alarm BAD_INPUT, the input and field named in ``alarm_text``).

Time stamps: the status' ``header.stamp`` is the dispatch tick, the grid time the dispatch was due; the
commands' and setpoint's ``header.stamp`` and ``issue_time`` are the sim time at which they were issued
("now" in the callback). The two differ by the process's scheduling latency (0 or one clock step on an idle
host; more on a loaded one, which is logged when it exceeds a tenth of the period). Input ages are measured
from the issue time.

Parameters (docs/architecture.md): ``network``, ``enabled``, ``period_s``, ``first_at_s``, ``plant_buses``,
``plant_s_rating_mva``, ``monitored_loads``, ``command_valid_for_s``, ``staleness_limit_s``,
``telemetry_deadline_s``, ``liveliness_lease_s``, ``read_telemetry_at_tick`` (bool, false), ``pre_read_lead_s``
(0.05; with ``read_telemetry_at_tick`` the telemetry is also read that long before each tick), ``link_faults``
(JSON of a LinkFaultTable, "" = none; only the uplinks of this node's inputs apply), ``plant_fallbacks`` (JSON
list of ``FallbackSpec.to_dict()`` in ``plant_buses`` order; "" or "[]" = every plant the default FallbackSpec),
``keystore`` (path, "" = none),
``require_auth``.
"""

from __future__ import annotations

import functools
import gc
import json
import math
import sys
import time
from typing import Any, Callable

from pvq_msgs.msg import (DispatcherStatus, InverterTelemetry, LoadMeterTelemetry, ReactivePowerCommand,
                          VoltageSetpoint)
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from pvq_nodes.core.auth import CommandSigner, device_names
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.dispatch import (DispatchConfigError, Dispatcher, build_opf, inverter_input_name,
                                     meter_input_name)
from pvq_nodes.core.fallback import FallbackSpec, FallbackSpecError
from pvq_nodes.core.faults import FaultSpecError, LinkFaultTable
from pvq_nodes.core.network import NetworkError
from pvq_nodes.ros import topics
from pvq_nodes.ros.cdr import codec_for
from pvq_nodes.ros.convert import (NS_PER_S, dispatcher_status_msg, ns_to_time_msg, q_command_msg, setpoint_msg,
                                   time_msg_to_s)
from pvq_nodes.ros.impaired import LinkFaultLayer
from pvq_nodes.ros.sampled import SampledInputs
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.auth_params import declare_keystore
from pvq_nodes.ros.params import (config_error, declare_bool, declare_double, declare_double_array,
                                  declare_int_array, declare_string, require_same_length)
from pvq_nodes.ros.qos import (COMMAND_WRITER_QOS, POLLED_TELEMETRY_QOS, STATUS_QOS, TELEMETRY_QOS,
                               lean_subscription_events, with_deadline)

NODE_NAME = "opf_dispatcher"
COMMAND_VALIDITY_PERIODS = 4.0      # command_valid_for_s not given: 4 * period_s
STALENESS_PERIODS = 4.0             # staleness_limit_s not given: 4 * period_s
DEFAULT_TELEMETRY_DEADLINE_S = 5 * 0.02   # 5 telemetry periods of the default 0.02 s
DEFAULT_LIVELINESS_LEASE_S = 1.0
MAX_QOS_TIME_S = 3600.0
MIN_TICK_NS = 1_000_000             # the tick timer never runs on a grid finer than 1 ms of sim time
#: ``read_telemetry_at_tick``: the telemetry is also read this long (sim s) before each tick (``pre_read_lead_s``)
DEFAULT_PRE_READ_LEAD_S = 0.05
UPLINK = "uplink"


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


def parse_link_faults(node: Node, text: str) -> LinkFaultTable | None:
    """The ``link_faults`` parameter: JSON of a :class:`LinkFaultTable`; ``""`` = no faults (None)."""
    try:
        return LinkFaultTable.from_json(text)
    except (FaultSpecError, TypeError, ValueError) as exc:
        raise config_error(node, "link_faults", str(exc)) from None


def declare_signer(node: Node, plant_buses: list[int]) -> CommandSigner | None:
    """The ``keystore`` and ``require_auth`` parameters as the signer of every command (None = no keystore:
    commands go out unauthenticated).

    :raises NodeConfigError: an unusable keystore, one without the key of a plant or of the substation
        (``keystore``), or ``require_auth`` true without a keystore (``require_auth``).
    """
    path, keystore, _require = declare_keystore(
        node, path_doc="keystore file with the key of every commanded device, absolute path ('' = none: commands "
                       "are not signed)",
        require_doc="the devices refuse untagged commands (needs a keystore; the dispatcher signs whenever it "
                    "has one)",
        without_keystore="the devices would refuse every command")
    if keystore is None:
        return None
    devices = device_names(plant_buses)
    missing = keystore.missing(devices)
    if missing:
        raise config_error(node, "keystore", f"{path} has no key for {', '.join(missing)} (needed: "
                                             f"{', '.join(devices)}; has: {', '.join(keystore.devices)})")
    return CommandSigner(keystore)


class OpfDispatcherNode(Node):
    """Runs the dispatch on the sim-time grid and publishes commands, setpoint and status."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        network = declare_string(self, "network", "", "case file: absolute path or shipped case name",
                                 allow_empty=False)
        enabled = declare_bool(self, "enabled", True, "false = no-support baseline: Qcmd 0 to every inverter")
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
        faults = parse_link_faults(self, declare_string(self, "link_faults", "",
                                                        "JSON of the telemetry uplink faults ('' = none)"))
        rtf = declare_double(self, "real_time_factor", 1.0,
                             "sim seconds per wall second of the run: offered QoS deadlines (wall time) are the "
                             "sim-time periods divided by it", min_value=1e-6, max_value=1e6)
        fallbacks_text = declare_string(self, "plant_fallbacks", "",
                                        "JSON list of each plant's FallbackSpec, plant_buses order ('' = defaults)")
        require_same_length(self, "plant_buses",
                            {"plant_buses": len(plant_buses), "plant_s_rating_mva": len(ratings)})
        fallbacks = parse_plant_fallbacks(self, fallbacks_text, plant_buses)
        self._signer = declare_signer(self, plant_buses)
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
        problem = build_opf(feeder, warm_up=True) if enabled else None
        build_ms = (time.perf_counter() - t_build) * 1e3
        try:
            self._dispatcher = Dispatcher(feeder, plant_buses, monitored, problem=problem, enabled=enabled,
                                          staleness_limit_s=staleness_s, fallbacks=fallbacks)
        except DispatchConfigError as exc:
            raise config_error(self, "plant_buses", str(exc)) from None

        # a zero Duration is the DDS default: no deadline, infinite lease
        command_qos = with_deadline(COMMAND_WRITER_QOS, period_s / rtf, lease_s if lease_s > 0.0 else None)
        self._command_pubs = {bus: self.create_publisher(ReactivePowerCommand, topics.inverter_command(bus),
                                                         command_qos) for bus in plant_buses}
        # one command record per plant, refilled and encoded at each dispatch (None: rclpy's messages)
        self._command_codec = codec_for(ReactivePowerCommand)
        self._command_records = {bus: self._command_codec.new() for bus in plant_buses} \
            if self._command_codec is not None else None
        for bus, record in (self._command_records or {}).items():
            record.target_bus = int(bus)
        self._setpoint_pub = self.create_publisher(VoltageSetpoint, topics.SUBSTATION_SETPOINT, command_qos)
        self._status_pub = self.create_publisher(DispatcherStatus, topics.DISPATCHER_STATUS, STATUS_QOS)

        self._deadline_s = deadline_s
        self._lease_s = lease_s
        self._unsupervised: set[str] = set()
        inputs = self._dispatcher.book.input_names
        self._faults = LinkFaultLayer(self, faults.for_links(inputs, UPLINK) if faults is not None else None)
        self._sampled = SampledInputs(self) if at_tick else None
        self._undecodable_said = 0
        self._last_sample_wall_s: dict[str, float] = {}       # at_tick: when a tick last found samples
        inverter_qos = with_deadline(TELEMETRY_QOS, deadline_s, lease_s if lease_s > 0.0 else None)
        for bus in plant_buses:
            self._subscribe_telemetry(InverterTelemetry, topics.inverter_telemetry(bus), inverter_input_name(bus),
                                      functools.partial(self.on_inverter_telemetry, bus), inverter_qos,
                                      supervised=deadline_s > 0.0 or lease_s > 0.0)
        for bus in monitored:
            self._subscribe_telemetry(LoadMeterTelemetry, topics.meter_telemetry(bus), meter_input_name(bus),
                                      functools.partial(self.on_meter_telemetry, bus), inverter_qos,
                                      supervised=deadline_s > 0.0 or lease_s > 0.0)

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
                else "dispatch disabled (no-support baseline)")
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
            + ("commands not signed (no keystore)" if self._signer is None else
               f"commands signed (HMAC-SHA256, keystore {self._signer.keystore.path})"))

    # ----- inputs -----------------------------------------------------------------------------------
    def _subscribe_telemetry(self, msg_type: Any, topic: str, name: str, callback: Callable[[Any], None],
                             qos: Any, *, supervised: bool) -> None:
        """One telemetry subscription over the uplink of ``name``, with its link events.

        ``supervised``: the QoS requests a deadline / lease, so an incompatible writer is possible; it is then
        heard on a second subscription without them (see the module docstring).
        """
        table = self._faults.table
        impaired = table is not None and table.impairment(name, UPLINK) is not None
        if self._sampled is None or impaired:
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
            msg_type, topic, callback, POLLED_TELEMETRY_QOS, link=name, direction=UPLINK,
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
            if self._deadline_s > 0.0 and silent_s > self._deadline_s and self._dispatcher.book.set_link_lost(name):
                newly_lost.append(name)
        if self._sampled.undecodable > self._undecodable_said:
            self.get_logger().warning(f"{self._sampled.undecodable - self._undecodable_said} telemetry sample(s) "
                                      f"did not decode and were dropped (last: {self._sampled.last_decode_error})")
            self._undecodable_said = self._sampled.undecodable
        if newly_lost:                  # one line per tick, however many links went silent at once
            shown = ", ".join(newly_lost[:10]) + (f" and {len(newly_lost) - 10} more" if len(newly_lost) > 10 else "")
            self.get_logger().warning(f"telemetry link(s) lost: {shown}: no sample for more than the "
                                      f"{self._deadline_s:g} s deadline")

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
            if silent_s is not None and silent_s > self._deadline_s \
                    and self._dispatcher.book.set_link_lost(impairment.link):
                newly_lost.append(f"{impairment.link} ({silent_s:.2f} s)")
        if newly_lost:
            self.get_logger().warning(f"impaired telemetry link(s) lost: {', '.join(newly_lost)} without a "
                                      f"delivered sample, more than the {self._deadline_s:g} s deadline")

    def on_inverter_telemetry(self, bus: int, msg: InverterTelemetry) -> None:
        """Book a plant's P, Q, PCC voltage and control mode with its stamp (refused when not finite or the
        reported rating is not a finite number > 0; reported at the next dispatch)."""
        book = self._dispatcher.book
        was_lost = book.link_lost(name := inverter_input_name(bus))
        book.record_inverter(bus, msg.p_mw, time_msg_to_s(msg.header.stamp), q_mvar=msg.q_mvar, v_pu=msg.v_pu,
                             control_mode=int(msg.control_mode), s_rating_mva=msg.s_rating_mva)
        if was_lost:
            self._say_link_back(name, msg.header.stamp)

    def on_meter_telemetry(self, bus: int, msg: LoadMeterTelemetry) -> None:
        """Book a monitored load's measured P and Q with its stamp."""
        book = self._dispatcher.book
        was_lost = book.link_lost(name := meter_input_name(bus))
        book.record_meter(bus, msg.p_mw, msg.q_mvar, time_msg_to_s(msg.header.stamp))
        if was_lost:
            self._say_link_back(name, msg.header.stamp)

    def _say_link_back(self, name: str, stamp: Any) -> None:
        """Log that a lost link's sample has arrived (a returning link, a restarted device: the time the
        dispatcher hears it again, which the next tick uses)."""
        now_s = self.get_clock().now().nanoseconds / NS_PER_S
        self.get_logger().info(f"telemetry link {name} back at t = {now_s:.3f} s: a sample stamped "
                               f"{time_msg_to_s(stamp):.3f} s")

    def on_telemetry_deadline(self, name: str, info: Any) -> None:
        """QoS deadline missed on the telemetry of ``name``: its link is lost until the next sample."""
        if name in self._unsupervised:
            return
        if self._dispatcher.book.set_link_lost(name):
            self.get_logger().warning(f"telemetry link {name} lost: no sample within the {self._deadline_s:g} s "
                                      f"deadline (missed {info.total_count} times so far)")

    def on_telemetry_liveliness(self, name: str, info: Any) -> None:
        """Liveliness changed on the telemetry of ``name``: no writer alive any more = link lost."""
        if name in self._unsupervised:
            return
        if info.alive_count == 0 and (info.alive_count_change < 0 or info.not_alive_count_change > 0):
            if self._dispatcher.book.set_link_lost(name):
                self.get_logger().warning(f"telemetry link {name} lost: its writer is no longer alive")

    def on_telemetry_incompatible_qos(self, name: str, msg_type: Any, topic: str, callback: Callable[[Any], None],
                                      info: Any) -> None:
        """A telemetry writer of ``name`` offers a longer deadline / lease than requested, so DDS will not
        connect it: say so once and hear it on a subscription without deadline and lease."""
        if name in self._unsupervised:
            return
        self._unsupervised.add(name)
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        self.get_logger().warning(
            f"the telemetry writer on {topic} offers QoS incompatible with the requested deadline "
            f"{self._deadline_s:g} s / lease {self._lease_s:g} s ({policy}); {name} is now heard without "
            f"deadline and liveliness supervision (staleness only)")
        self._subscribe_telemetry(msg_type, topic, name, callback, TELEMETRY_QOS, supervised=False)

    # ----- dispatch ---------------------------------------------------------------------------------
    def on_prepare_timer(self) -> None:
        """Once, half a dispatch period after start-up and only before this instance's first dispatch: read the
        telemetry so far and solve the OPF with it outside the cycle (:meth:`Dispatcher.prepare`), so that the
        first dispatch starts from the measured state instead of the case file's (at 1,000 buses 15 IPOPT
        iterations, 99 ms, in the first dispatch's cycle otherwise)."""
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
        if now_ns < self._first_ns:
            return None
        return self._first_ns + (now_ns - self._first_ns) // self._period_ns * self._period_ns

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
                # where the OPF settled on inputs at most the lead old (1,000 buses, 100 + 40 devices: the
                # first dispatch took 2 IPOPT iterations and 14-15 ms, against 4 and 20.5 ms before)
                if self._prepare_timer is not None:
                    self._prepare_timer.cancel()
                    self._prepare_timer = None
                self._prepare(now_ns / NS_PER_S, " again, before its tick")

    def dispatch(self, tick_ns: int, now_ns: int, t_tick: float) -> None:
        """Run one dispatch due at ``tick_ns``, issued at ``now_ns`` (sim time); publish commands, setpoint
        and status. ``t_tick`` is the wall time (``perf_counter``) the tick callback started."""
        outcome = self._dispatcher.dispatch(now_ns / NS_PER_S)
        stamp = ns_to_time_msg(now_ns)
        signer = self._signer
        codec, records = self._command_codec, self._command_records
        for bus, pub in self._command_pubs.items():
            if records is None:
                command = q_command_msg(stamp=stamp, bus=bus, q_mvar=outcome.q_cmd_mvar[bus],
                                        dispatch_id=outcome.dispatch_id, valid_for_s=self._valid_for_s)
            else:   # the fields q_command_msg sets, on this plant's record
                command = records[bus]
                command.header.stamp = command.issue_time = stamp
                command.q_mvar = float(outcome.q_cmd_mvar[bus])
                command.sequence = command.dispatch_id = int(outcome.dispatch_id)
                command.valid_for_s = float(self._valid_for_s)
            if signer is not None:
                signer.sign_command(command)
            pub.publish(command if records is None else codec.encode(command))
        setpoint = setpoint_msg(stamp=stamp, v_pu=outcome.v_substation_pu, dispatch_id=outcome.dispatch_id,
                                valid_for_s=self._valid_for_s)
        if signer is not None:
            signer.sign_setpoint(setpoint)
        self._setpoint_pub.publish(setpoint)
        cycle_ms = (time.perf_counter() - t_tick) * 1e3
        status = dispatcher_status_msg(outcome, stamp=ns_to_time_msg(tick_ns), cycle_ms=cycle_ms)
        self._status_pub.publish(status)
        if outcome.alarm:
            self.get_logger().warning(f"dispatch {outcome.dispatch_id} at {tick_ns / NS_PER_S:g} s: "
                                      f"{outcome.alarm.name}: {outcome.alarm_text}")
        else:
            q_text = ", ".join(f"bus{b} {q:+.4f}" for b, q in outcome.q_cmd_mvar.items())
            self.get_logger().info(f"dispatch {outcome.dispatch_id} at {tick_ns / NS_PER_S:g} s: Qcmd [{q_text}] "
                                   f"Mvar, V {outcome.v_substation_pu:.4f} pu, {outcome.solver_status} in "
                                   f"{outcome.solve_ms:.1f} ms")


def main(args: list[str] | None = None) -> int:
    """Console script ``opf_dispatcher_node``."""
    return run_node(OpfDispatcherNode, args)


if __name__ == "__main__":
    sys.exit(main())
