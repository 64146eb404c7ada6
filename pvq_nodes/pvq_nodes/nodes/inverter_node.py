"""inverter_node: one PV plant (array + inverter) at bus N, the SCADA outstation of that plant.

Every ``telemetry_period_s`` of sim time it steps the plant model (``model``) with the irradiance and
temperature profiles, the PCC voltage from ``/grid/state`` (physics plane) and the reactive power the core's
:class:`~pvq_nodes.core.reactive_power_controller.ReactivePowerController` decides, and publishes
``InverterTelemetry`` and, on the physics plane, the plant's injection (``/physics/injections``); it logs
each change of control mode. In lock-step (``pace``) the commands are taken at the start of each step. Commands
arrive through the fault layer (downlink of ``inverter/bus<N>``), are converted by
:mod:`pvq_nodes.ros.command_wire` and then verified (``keystore``) and gated as core ``Command`` objects;
refusals are counted in the telemetry. Parameters: docs/architecture.md; behaviour in detail: docs/msgpath.md
("The inverter node").
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from pvq_msgs.msg import FeederState, InverterTelemetry, ReactivePowerCommand, VoltVarCurve
from rclpy.event_handler import QoSRequestedDeadlineMissedInfo, QoSLivelinessChangedInfo, SubscriptionEventCallbacks
from rclpy.node import Node

from pvq_nodes.core.auth import CommandVerifier, inverter_device
from pvq_nodes.core.command_gate import clock_skew_s
from pvq_nodes.core.estimation import device_measurement
from pvq_nodes.core.lockstep import PHASE_DEVICES
from pvq_nodes.core.local_control import (FALLBACK_MODES, LINK_LOST, LINK_OK, LINK_STALE, MODE_DISPATCHED,
                                          MODE_FIXED_PF, MODE_HOLD_LAST, MODE_NO_COMMAND, MODE_UNITY_PF,
                                          MODE_VOLT_VAR, VOLT_VAR_CATEGORY_B_Q_PCT, VOLT_VAR_CATEGORY_B_V_PU,
                                          VOLT_VAR_POINTS, VOLT_VAR_Q_MAX_PCT, VOLT_VAR_V_MAX_PU, VOLT_VAR_V_MIN_PU,
                                          FallbackSpec, FallbackSpecError)
from pvq_nodes.core.plant import MAX_DT_S, MAX_V_PCC_PU, MIN_V_PCC_PU, Plant, PlantInputError, PlantParameterError
from pvq_nodes.core.plant_factory import MODELS, make_plant
from pvq_nodes.core.profiles import Profile
from pvq_nodes.core.pv_array import (MAX_CELL_TEMPERATURE_C, MAX_IRRADIANCE_W_M2, MIN_CELL_TEMPERATURE_C,
                                     THESIS_MODULE_NAME, THESIS_MODULES_IN_SERIES, PvArray, load_cec_module)
from pvq_nodes.core.reactive_power_controller import ReactivePowerController
from pvq_nodes.core.volt_var_curve import CurveGate
from pvq_nodes.core.security_events import KIND_COMMAND_REFUSED, command_refusal_is_security
from pvq_nodes.ros import topics
from pvq_nodes.ros.auth_params import declare_commander, declare_device_auth
from pvq_nodes.ros.command_wire import command_from_msg, curve_from_msg
from pvq_nodes.ros.convert import NS_PER_S, BusVoltageReader, inverter_telemetry_msg, power_injection_msg
from pvq_nodes.ros.telemetry_wire import TelemetryEncoder, sign_inverter_msg
from pvq_nodes.ros.impaired import LinkFaultLayer, declare_link_faults
from pvq_nodes.ros.lockstep import PacedNode
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import (config_error, declare_bool, declare_double, declare_double_array, declare_int,
                                  declare_measurement_noise, declare_string, profile_from_params,
                                  require_same_length)
from pvq_nodes.ros.security_events import security_reporter
from pvq_nodes.ros.qos import (COMMAND_QOS, STATE_QOS, TELEMETRY_QOS, lean_publisher_events,
                               lean_subscription_events, reliable, with_deadline)

NODE_NAME = "inverter"
DEFAULT_P_RATED_SHARE = 0.9        # p_rated_mw not given: 0.9 * s_rating_mva (as the scenario default)
MAX_TIME_S = 3600.0                # upper bound of the time parameters
#: control modes and link states as the log names them
MODE_TEXT = {MODE_DISPATCHED: "dispatched", MODE_HOLD_LAST: "hold", MODE_UNITY_PF: "unity",
             MODE_VOLT_VAR: "volt_var", MODE_FIXED_PF: "fixed_pf", MODE_NO_COMMAND: "no_command"}
LINK_TEXT = {LINK_OK: "ok", LINK_STALE: "stale", LINK_LOST: "lost"}
#: FallbackSpec field -> the node parameter that sets it
SPEC_PARAMETERS = {"mode": "fallback_mode", "power_factor": "fallback_power_factor",
                   "pf_absorbing": "fallback_pf_absorbing"}


def array_for_rating(p_rated_mw: float) -> PvArray:
    """The thesis module, 22 per string, with the number of strings closest to ``p_rated_mw`` at STC."""
    module = load_cec_module(THESIS_MODULE_NAME)
    string_w = module.p_mp_ref_w * THESIS_MODULES_IN_SERIES
    strings = max(1, int(round(p_rated_mw * 1e6 / string_w)))
    return PvArray(module, THESIS_MODULES_IN_SERIES, strings)


def declare_fallback(node: Node) -> FallbackSpec:
    """The fallback parameters, each checked for its range, then the cross-field rules of :class:`FallbackSpec`."""
    defaults = FallbackSpec()
    values: dict[str, Any] = {
        "mode": declare_string(node, "fallback_mode", defaults.mode, "reactive power when commands are stale",
                               choices=FALLBACK_MODES),
        "reversion_timeout_s": declare_double(
            node, "reversion_timeout_s", defaults.reversion_timeout_s,
            "a command older than this (sim time since issue) is stale, s",
            min_value=0.0, min_exclusive=True, max_value=MAX_TIME_S),
        "ramp_time_s": declare_double(node, "ramp_time_s", defaults.ramp_time_s,
                                      "transitions move Q by at most S per this time (0 = a step), s",
                                      min_value=0.0, max_value=MAX_TIME_S),
        "power_factor": declare_double(node, "fallback_power_factor", defaults.power_factor,
                                       "fixed_pf fallback: power factor", min_value=0.0, min_exclusive=True,
                                       max_value=1.0),
        "pf_absorbing": declare_bool(node, "fallback_pf_absorbing", defaults.pf_absorbing,
                                     "fixed_pf fallback: true = absorb vars (inductive)"),
        "volt_var_v_pu": declare_double_array(
            node, "volt_var_v_pu", f"volt_var fallback: V1..V{VOLT_VAR_POINTS}, increasing, pu",
            default=VOLT_VAR_CATEGORY_B_V_PU, min_value=VOLT_VAR_V_MIN_PU, max_value=VOLT_VAR_V_MAX_PU,
            min_exclusive=True, max_exclusive=True),
        "volt_var_q_pct": declare_double_array(
            node, "volt_var_q_pct", f"volt_var fallback: Q1..Q{VOLT_VAR_POINTS}, percent of S, + = injection",
            default=VOLT_VAR_CATEGORY_B_Q_PCT, min_value=-VOLT_VAR_Q_MAX_PCT, max_value=VOLT_VAR_Q_MAX_PCT),
        "start_in_fallback": declare_bool(node, "start_in_fallback", defaults.start_in_fallback,
                                          "run the fallback from t = 0, before any command (local control)"),
    }
    try:
        return FallbackSpec.from_dict(values)
    except FallbackSpecError as exc:
        field_name = str(exc).split(":", 1)[0].split("[", 1)[0]
        raise config_error(node, SPEC_PARAMETERS.get(field_name, field_name), str(exc)) from None


def auth_text(verifier: CommandVerifier | None) -> str:
    """The authentication mode for the start-up log line."""
    if verifier is None:
        return "commands not authenticated (no keystore)"
    keys = (f"keys of session {verifier.session}" if verifier.session else
            "long-term keys (no auth_session: tags of other runs verify too)")
    if verifier.required:
        return f"commands must carry a valid HMAC-SHA256 tag, {keys}"
    return f"transition mode: tags checked when present, untagged commands accepted, {keys}"


def rejection_kind(reason: str) -> str:
    """What a refusal is logged once for: ``"authentication failed: forged"``, ``"replay"``, ``"expired"``, ..."""
    if reason.startswith("authentication failed:"):
        return ":".join(reason.split(":", 2)[:2])
    return reason.split(" ", 1)[0].rstrip(":")


class InverterNode(PacedNode):
    """One PV plant: steps the plant model on a sim-time timer, follows Qcmd, publishes telemetry."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, phases=(PHASE_DEVICES,), **node_kwargs)
        self._bus = declare_int(self, "bus", 0, "case-file bus number of the PCC", min_value=1)
        self._read_v_pu = BusVoltageReader(self._bus)
        self._s_rating_mva = declare_double(self, "s_rating_mva", 0.5, "inverter apparent-power rating, MVA",
                                            min_value=0.0, min_exclusive=True, max_value=1000.0)
        p_rated_mw = declare_double(
            self, "p_rated_mw", math.nan,
            "array output at 1000 W/m2 and 25 C, MW (NaN: 0.9 * s_rating_mva)",
            min_value=0.0, min_exclusive=True, max_value=1000.0, allow_nan=True)
        if math.isnan(p_rated_mw):
            p_rated_mw = DEFAULT_P_RATED_SHARE * self._s_rating_mva
        model = declare_string(self, "model", "reduced", "plant model", choices=MODELS)
        response_time_s = declare_double(self, "response_time_s", 0.02,
                                         "first-order time constant of P and Q (reduced model), s",
                                         min_value=0.0, min_exclusive=True, max_value=3600.0)
        telemetry_period_s = declare_double(self, "telemetry_period_s", 0.02,
                                            "telemetry (and model step) period in sim time, s",
                                            min_value=0.0, min_exclusive=True, max_value=3600.0)
        irr_t = declare_double_array(self, "irradiance_t_s", "breakpoint times of the irradiance profile, s")
        irr_v = declare_double_array(self, "irradiance_w_m2", "irradiance at the breakpoints, W/m2",
                                     default=(1000.0,), min_value=0.0, max_value=MAX_IRRADIANCE_W_M2)
        tmp_t = declare_double_array(self, "temperature_t_s", "breakpoint times of the temperature profile, s")
        tmp_v = declare_double_array(self, "temperature_c", "cell temperature at the breakpoints, C",
                                     default=(25.0,), min_value=MIN_CELL_TEMPERATURE_C,
                                     max_value=MAX_CELL_TEMPERATURE_C)
        p_av_t = declare_double_array(self, "p_available_t_s", "breakpoint times of the AC output profile, s")
        p_av_v = declare_double_array(self, "p_available_mw", "the plant's available AC real power, MW, in place "
                                      "of the PV array (empty: the array model)", default=(), min_value=0.0,
                                      max_value=1000.0)
        self._p_available = (profile_from_params(self, "p_available_t_s", p_av_t, "p_available_mw", p_av_v)
                             if p_av_v else None)
        if self._p_available is not None and model != "reduced":
            raise config_error(self, "p_available_mw", f"needs model 'reduced' (the {model} model drives a PV array)")
        self._irradiance = profile_from_params(self, "irradiance_t_s", irr_t, "irradiance_w_m2", irr_v)
        self._temperature = profile_from_params(self, "temperature_t_s", tmp_t, "temperature_c", tmp_v)
        self._plant = self._make_plant(model, p_rated_mw, response_time_s)
        self._telemetry_period_s = telemetry_period_s
        spec = declare_fallback(self)
        deadline_s = declare_double(self, "command_deadline_s", 0.0,
                                    "QoS deadline of the command subscription, wall s (0 = none)",
                                    min_value=0.0, max_value=MAX_TIME_S)
        lease_s = declare_double(self, "liveliness_lease_s", 0.0,
                                 "liveliness lease of the command reader and telemetry writer, wall s (0 = none)",
                                 min_value=0.0, max_value=MAX_TIME_S)
        faults = declare_link_faults(self, "JSON of this node's downlink faults ('' = none)")
        rtf = declare_double(self, "real_time_factor", 1.0,
                             "sim seconds per wall second of the run: offered QoS deadlines (wall time) are the "
                             "sim-time periods divided by it", min_value=1e-6, max_value=1e6)

        command_writer, command_key = declare_commander(self)
        verifier, self._signer = declare_device_auth(self, inverter_device(self._bus), commands=True,
                                                     command_key=command_key)
        if self.lockstep and (deadline_s > 0.0 or lease_s > 0.0):
            self.get_logger().info("lock-step: no wall-time command deadline or liveliness lease (the reversion "
                                   "timeout, in sim time, supervises the link)")
            deadline_s = lease_s = 0.0

        self._v_pcc_pu = 1.0
        self._p_mw = 0.0
        self._controller = ReactivePowerController(spec, self._bus,
                                                   verifier.check_command if verifier is not None else None,
                                                   clock_skew_s(None if self.lockstep else rtf))
        self._deadline_missed = False
        self._writer_seen = False
        self._writer_alive = False
        self._latency_ms = -1.0
        self._logged_reasons: set[str] = set()
        self._last_step_s: float | None = None
        self._last_mode: int | None = None
        self._samples_published = 0                 # the next telemetry's sequence number
        self._noise = declare_measurement_noise(self)   # estimation.noise_at: devices (None: exact telemetry)

        telemetry_qos = (reliable(TELEMETRY_QOS) if self.lockstep else
                         with_deadline(TELEMETRY_QOS, telemetry_period_s / rtf, lease_s if lease_s > 0.0 else None))
        self._telemetry_pub = self.create_publisher(InverterTelemetry, topics.inverter_telemetry(self._bus),
                                                    telemetry_qos, event_callbacks=lean_publisher_events())
        self._telemetry_encoder = TelemetryEncoder(InverterTelemetry)
        self._injections = self.physics.injections()
        # a zero Duration is the DDS default: no deadline, infinite lease
        command_qos = with_deadline(COMMAND_QOS, deadline_s, lease_s if lease_s > 0.0 else None)
        self._faults = LinkFaultLayer(self, faults)
        self._command_deadline_s = deadline_s
        self._link = inverter_device(self._bus)     # the downlink fault layer names it so too
        inputs = self.phase_inputs(PHASE_DEVICES)   # lock-step: commands are taken at the start of the step
        if inputs is None:
            events = SubscriptionEventCallbacks(deadline=self.on_command_deadline_missed,
                                                liveliness=self.on_command_liveliness,
                                                incompatible_qos=self.on_command_incompatible_qos)
            self._faults.subscribe(ReactivePowerCommand, topics.inverter_command(self._bus), self.on_command,
                                   command_qos, link=self._link, direction="downlink", event_callbacks=events)
        else:
            inputs.adopt(self._link, self._faults.subscribe(
                ReactivePowerCommand, topics.inverter_command(self._bus), self.on_command, command_qos,
                link=self._link, direction="downlink", event_callbacks=lean_subscription_events(),
                callback_group=inputs.group))
        # Volt-VAR curves set centrally (plug-ins such as volt_var_opt): over the same downlink, same key
        self._curve_gate = CurveGate(self._bus, verifier.check_curve if verifier is not None else None,
                                     clock_skew_s(None if self.lockstep else rtf))
        curve_topic = topics.inverter_volt_var_curve(self._bus)
        if inputs is None:      # no event handlers: every plant has this reader, most runs never use it
            self._faults.subscribe(VoltVarCurve, curve_topic, self.on_curve, COMMAND_QOS, link=self._link,
                                   direction="downlink", event_callbacks=lean_subscription_events())
        else:
            inputs.adopt(f"{self._link}/volt_var_curve", self._faults.subscribe(
                VoltVarCurve, curve_topic, self.on_curve, COMMAND_QOS, link=self._link, direction="downlink",
                event_callbacks=lean_subscription_events(), callback_group=inputs.group))
        self.physics.subscribe(FeederState, topics.GRID_STATE, self.on_grid_state, STATE_QOS, phase=PHASE_DEVICES)
        self._security = security_reporter(self)
        self._security.guard(topics.inverter_command(self._bus), [command_writer])
        self.telemetry_timer = self.create_timer(telemetry_period_s, self.on_telemetry_timer)
        array = getattr(self._plant, "array", None)
        source = "AC output from p_available_mw (no array model)" if array is None else f"array {array!r}"
        self.get_logger().info(
            f"plant at bus {self._bus}: {model} model, S {self._s_rating_mva:g} MVA, {source}; telemetry every "
            f"{telemetry_period_s:g} s; fallback "
            f"{spec.mode} after {spec.reversion_timeout_s:g} s (ramp {spec.ramp_time_s:g} s"
            f"{', from the start' if spec.start_in_fallback else ''}); command deadline "
            f"{deadline_s:g} s, lease {lease_s:g} s; {auth_text(verifier)}")

    def _make_plant(self, model: str, p_rated_mw: float, response_time_s: float) -> Plant:
        params: dict[str, float] = {"s_rating_mva": self._s_rating_mva}
        if model == "reduced":
            params.update(p_time_constant_s=response_time_s, q_time_constant_s=response_time_s)
        try:
            if self._p_available is not None:        # its AC output is given: no array, no pvlib to load
                return make_plant(model, ac_only=True, **params)
            return make_plant(model, array=array_for_rating(p_rated_mw), **params)
        except PlantParameterError as exc:
            raise config_error(self, "model", f"{model!r} rejects the plant parameters: {exc}") from None

    # ----- callbacks --------------------------------------------------------------------------------
    def on_command(self, msg: ReactivePowerCommand, info: dict[str, Any]) -> None:
        """Offer a Qcmd to the controller; count and log (once per kind of reason) the refused ones."""
        received_ns = time.time_ns()
        self._deadline_missed = False                  # something arrived over the link
        now_s = self.get_clock().now().nanoseconds / NS_PER_S
        reason = self._controller.offer(command_from_msg(msg), now_s)
        if reason is not None:
            if command_refusal_is_security(reason):
                self._security.report(KIND_COMMAND_REFUSED, topics.inverter_command(self._bus), reason, log=False)
            kind = rejection_kind(reason)
            if kind not in self._logged_reasons:
                self._logged_reasons.add(kind)
                self.get_logger().warning(f"command rejected: {reason} (further rejections of this kind "
                                          f"are only counted)")
            return
        source_ns = int(info.get("source_timestamp", 0) or 0) if info else 0
        self._latency_ms = (received_ns - source_ns) / 1e6 if source_ns > 0 else -1.0

    def on_curve(self, msg: VoltVarCurve, _info: dict[str, Any] | None = None) -> None:
        """A Volt-VAR curve for this inverter's ``volt_var`` fallback: applied once it passes the gate; a refused
        one is a security event when its tag or order says so, as for commands."""
        curve = curve_from_msg(msg)
        reason = self._curve_gate.offer(curve, self.get_clock().now().nanoseconds / NS_PER_S)
        if reason is not None:
            if command_refusal_is_security(reason):
                self._security.report(KIND_COMMAND_REFUSED, topics.inverter_volt_var_curve(self._bus), reason,
                                      log=False)
            self.get_logger().warning(f"Volt-VAR curve {curve.sequence} refused: {reason}")
            return
        self._controller.set_volt_var_curve(curve.v_pu, curve.q_pct)
        if self._controller.curves_accepted == 1:
            mode = self._controller.spec.mode
            use = "applied once commands go stale" if mode == "volt_var" else f"unused: the fallback is {mode}"
            self.get_logger().info(f"Volt-VAR curve from the dispatcher ({use}): V {list(curve.v_pu)} pu, Q "
                                   f"{[round(q, 2) for q in curve.q_pct]} % (later curves are taken silently)")

    def on_command_incompatible_qos(self, event: Any) -> None:
        """A command writer whose QoS this reader cannot take: DDS never delivers its commands, so say so loudly
        (a security event, and an error in the log) instead of leaving the inverter silently on its fallback."""
        self._security.unheard_writer(topics.inverter_command(self._bus), event)

    def on_command_deadline_missed(self, event: QoSRequestedDeadlineMissedInfo) -> None:
        """No command within ``command_deadline_s`` (wall time): the link counts as lost until one arrives."""
        if not self._deadline_missed:
            self.get_logger().warning(f"command deadline missed ({event.total_count} in all): link lost")
        self._deadline_missed = True

    def supervise_impaired_downlink(self) -> None:
        """The command deadline on what the fault layer delivers (an impaired downlink only): nothing handed
        over for longer than ``command_deadline_s`` (wall time) is a missed deadline, until a command arrives."""
        if self._command_deadline_s <= 0.0 or self._deadline_missed:
            return
        silent_s = self._faults.silent_s(self._link, "downlink")
        if silent_s is not None and silent_s > self._command_deadline_s:
            self.get_logger().warning(f"no command delivered over the impaired downlink for {silent_s:.2f} s, "
                                      f"more than the {self._command_deadline_s:g} s deadline: link lost")
            self._deadline_missed = True

    def on_command_liveliness(self, event: QoSLivelinessChangedInfo) -> None:
        """Track whether a command writer is alive (after one has been seen)."""
        alive = event.alive_count > 0
        if alive:
            self._writer_seen = True
        elif self._writer_seen and self._writer_alive:
            self.get_logger().warning("the command writer is no longer alive: link lost")
        self._writer_alive = alive

    @property
    def link_lost(self) -> bool:
        """The command writer was alive once and is not now, or the command deadline was missed."""
        return self._deadline_missed or (self._writer_seen and not self._writer_alive)

    def on_grid_state(self, msg: FeederState) -> None:
        """Take this bus's voltage magnitude as the PCC voltage."""
        v_pu = self._read_v_pu(msg)
        if v_pu is not None and math.isfinite(v_pu):
            self._v_pcc_pu = v_pu

    def on_telemetry_timer(self) -> None:
        """Step the plant by the sim time elapsed and publish its telemetry."""
        now = self.get_clock().now()
        now_s = now.nanoseconds / NS_PER_S
        dt_s = self._telemetry_period_s if self._last_step_s is None else now_s - self._last_step_s
        if dt_s <= 0.0:
            return
        dt_s = min(dt_s, MAX_DT_S)
        p_available = None if self._p_available is None else self._p_available.value(now_s)
        irradiance = self._irradiance.value(now_s) if p_available is None else math.nan
        temperature = self._temperature.value(now_s) if p_available is None else math.nan
        v_pcc = min(max(self._v_pcc_pu, MIN_V_PCC_PU), MAX_V_PCC_PU)
        if v_pcc != self._v_pcc_pu:
            self._log_once("v_range", f"PCC voltage {self._v_pcc_pu:.4g} pu is outside the model's range; "
                                      f"using {v_pcc:g} pu")
        self.supervise_impaired_downlink()
        # the controller decides Q on the plant's present P (the model's previous output)
        decision = self._controller.step(now_s, dt_s, self._p_mw, self._s_rating_mva, v_pcc, self.link_lost)
        if decision.control_mode != self._last_mode:
            if self._last_mode is not None:
                self.get_logger().info(
                    f"t = {now_s:.3f} s: control mode {MODE_TEXT.get(self._last_mode, self._last_mode)} -> "
                    f"{MODE_TEXT.get(decision.control_mode, decision.control_mode)} (link state "
                    f"{LINK_TEXT.get(decision.link_state, decision.link_state)})")
            self._last_mode = decision.control_mode
        try:
            if p_available is None:
                out = self._plant.step(dt_s, irradiance_w_m2=irradiance, temperature_c=temperature,
                                       v_pcc_pu=v_pcc, q_cmd_mvar=decision.q_setpoint_mvar)
            else:
                out = self._plant.step(dt_s, irradiance_w_m2=0.0, temperature_c=25.0, v_pcc_pu=v_pcc,
                                       q_cmd_mvar=decision.q_setpoint_mvar, p_available_mw=p_available)
        except PlantInputError as exc:
            self._log_once("step", f"plant step refused its inputs: {exc}")
            return
        self._last_step_s = now_s
        self._p_mw = out.p_mw
        controller = self._controller
        command = controller.command
        p_meas, q_meas, v_meas = out.p_mw, out.q_mvar, self._v_pcc_pu
        if self._noise is not None:      # the plant's own measurement error; the grid gets the exact injection
            p_meas, q_meas, v_meas = device_measurement(self._noise, self.get_name(), self._samples_published,
                                                        out.p_mw, out.q_mvar, self._v_pcc_pu)
        stamp = now.to_msg()
        msg = inverter_telemetry_msg(
            stamp=stamp, frame_id=self.get_name(), sequence=self._samples_published, bus=self._bus,
            p_mw=p_meas, q_mvar=q_meas, q_cmd_mvar=out.q_cmd_limited_mvar, s_rating_mva=out.s_rating_mva,
            q_available_mvar=out.q_available_mvar, v_pu=v_meas, irradiance_w_m2=irradiance,
            temperature_c=temperature, control_mode=decision.control_mode,
            command_age_s=decision.command_age_s, link_state=decision.link_state,
            commands_rejected=controller.commands_rejected, commands_clipped=controller.commands_clipped,
            last_rejection=controller.last_rejection,
            q_cmd_received_mvar=command.q_mvar if command is not None else math.nan,
            command_latency_ms=self._latency_ms, into=self._telemetry_encoder.blank())
        if self._signer is not None:
            sign_inverter_msg(self._signer, msg)
        self._telemetry_pub.publish(self._telemetry_encoder.encode(msg))
        self._injections.put(power_injection_msg(
            stamp=stamp, frame_id=self.get_name(), sequence=self._samples_published, bus=self._bus,
            p_mw=out.p_mw, q_mvar=out.q_mvar), load=False)
        self._samples_published += 1

    def _log_once(self, key: str, text: str) -> None:
        if key not in self._logged_reasons:
            self._logged_reasons.add(key)
            self.get_logger().error(text)

    @property
    def commands_rejected(self) -> int:
        return self._controller.commands_rejected


def main(args: list[str] | None = None) -> int:
    """Console script ``inverter_node``."""
    return run_node(InverterNode, args)


if __name__ == "__main__":
    sys.exit(main())
