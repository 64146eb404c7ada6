"""inverter_node: one PV plant (array + inverter) at bus N, the SCADA outstation of that plant.

Every ``telemetry_period_s`` of sim time it steps the plant model
(:func:`pvq_nodes.core.inverter_model.make_plant`, ``model`` reduced by default) by the sim time elapsed
since the previous step, with the irradiance and temperature profiles at the present time, the PCC voltage
of its bus from the latest ``/grid/state`` (1.0 pu until the first arrives) and the reactive-power command in
force; the model's real-power-first limiter clips the command to ``sqrt(S^2 - P^2)``. It then publishes
``InverterTelemetry`` on ``/inverter/bus<N>/telemetry`` (stamp = now, ``frame_id`` = node name).

Commands (``/inverter/bus<N>/q_cmd``) are accepted only when ``target_bus`` is this bus, ``q_mvar`` is
finite and ``sequence`` is newer than the last accepted one; every other command is counted in
``commands_rejected`` (each reason is logged once).

Array size: the plant's PV array is the thesis module (22 modules per string, :mod:`pvq_nodes.core.pv_array`)
with as many strings as bring its nameplate closest to ``p_rated_mw`` (at least one), so the rating is
met to within one string (6.4 kW). ``response_time_s`` is the reduced model's time constant of both P and Q;
the detailed model has its own control dynamics and ignores it.

Parameters (docs/architecture.md): ``bus``, ``s_rating_mva``, ``p_rated_mw``, ``model``, ``response_time_s``,
``telemetry_period_s``, ``irradiance_t_s`` / ``irradiance_w_m2``, ``temperature_t_s`` / ``temperature_c``
(profiles: breakpoints, linear between, held outside; one value = a constant).
"""

from __future__ import annotations

import math
import sys

from pvq_msgs.msg import FeederState, InverterTelemetry, ReactivePowerCommand
from rclpy.node import Node

from pvq_nodes.core.inverter_model import (MAX_DT_S, MAX_V_PCC_PU, MIN_V_PCC_PU, MODELS, Plant,
                                           PlantInputError, PlantParameterError, make_plant)
from pvq_nodes.core.profiles import Profile
from pvq_nodes.core.pv_array import (MAX_CELL_TEMPERATURE_C, MAX_IRRADIANCE_W_M2, MIN_CELL_TEMPERATURE_C,
                                     THESIS_MODULE_NAME, THESIS_MODULES_IN_SERIES, PvArray, load_cec_module)
from pvq_nodes.ros import topics
from pvq_nodes.ros.convert import NS_PER_S, bus_voltage_pu, inverter_telemetry_msg, time_msg_to_s
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import (config_error, declare_double, declare_double_array, declare_int, declare_string,
                                  require_same_length)
from pvq_nodes.ros.qos import COMMAND_QOS, STATE_QOS, TELEMETRY_QOS

NODE_NAME = "inverter"
DEFAULT_P_RATED_SHARE = 0.9        # p_rated_mw not given: 0.9 * s_rating_mva (as the scenario default)


def array_for_rating(p_rated_mw: float) -> PvArray:
    """The thesis module, 22 per string, with the number of strings closest to ``p_rated_mw`` at STC."""
    module = load_cec_module(THESIS_MODULE_NAME)
    string_w = module.p_mp_ref_w * THESIS_MODULES_IN_SERIES
    strings = max(1, int(round(p_rated_mw * 1e6 / string_w)))
    return PvArray(module, THESIS_MODULES_IN_SERIES, strings)


def profile_from_params(node: Node, name_t: str, t_s: list[float], name_v: str, values: list[float]) -> Profile:
    """A profile from a ``*_t_s`` / value parameter pair; one value and at most one time = a constant."""
    if len(values) == 1 and len(t_s) <= 1:
        return Profile.constant(values[0])
    if not values:
        raise config_error(node, name_v, "needs at least one value")
    require_same_length(node, name_v, {name_v: len(values), name_t: len(t_s)})
    try:
        return Profile(tuple(t_s), tuple(values))
    except ValueError as exc:
        raise config_error(node, name_t, str(exc)) from None


class InverterNode(Node):
    """One PV plant: steps the plant model on a sim-time timer, follows Qcmd, publishes telemetry."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._bus = declare_int(self, "bus", 0, "case-file bus number of the PCC", min_value=1)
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
        self._irradiance = profile_from_params(self, "irradiance_t_s", irr_t, "irradiance_w_m2", irr_v)
        self._temperature = profile_from_params(self, "temperature_t_s", tmp_t, "temperature_c", tmp_v)
        self._plant = self._make_plant(model, p_rated_mw, response_time_s)
        self._telemetry_period_s = telemetry_period_s

        self._v_pcc_pu = 1.0
        self._q_cmd_mvar = 0.0
        self._command_issue_s: float | None = None
        self._last_sequence: int | None = None
        self._rejected = 0
        self._logged_reasons: set[str] = set()
        self._last_step_s: float | None = None

        self._telemetry_pub = self.create_publisher(InverterTelemetry, topics.inverter_telemetry(self._bus),
                                                    TELEMETRY_QOS)
        self.create_subscription(ReactivePowerCommand, topics.inverter_command(self._bus), self.on_command,
                                 COMMAND_QOS)
        self.create_subscription(FeederState, topics.GRID_STATE, self.on_grid_state, STATE_QOS)
        self._timer = self.create_timer(telemetry_period_s, self.on_telemetry_timer)
        self.get_logger().info(
            f"plant at bus {self._bus}: {model} model, S {self._s_rating_mva:g} MVA, array "
            f"{getattr(self._plant, 'array', None)!r}; telemetry every {telemetry_period_s:g} s")

    def _make_plant(self, model: str, p_rated_mw: float, response_time_s: float) -> Plant:
        params: dict[str, float] = {"s_rating_mva": self._s_rating_mva}
        if model == "reduced":
            params.update(p_time_constant_s=response_time_s, q_time_constant_s=response_time_s)
        try:
            return make_plant(model, array=array_for_rating(p_rated_mw), **params)
        except PlantParameterError as exc:
            raise config_error(self, "model", f"{model!r} rejects the plant parameters: {exc}") from None

    # ----- callbacks --------------------------------------------------------------------------------
    def on_command(self, msg: ReactivePowerCommand) -> None:
        """Accept a Qcmd for this bus with a newer sequence; count and log (once per reason) the others."""
        reason = None
        if int(msg.target_bus) != self._bus:
            reason = f"target_bus {msg.target_bus} is not this inverter's bus {self._bus}"
        elif not math.isfinite(msg.q_mvar):
            reason = f"q_mvar {msg.q_mvar} is not finite"
        elif self._last_sequence is not None and int(msg.sequence) <= self._last_sequence:
            reason = f"sequence {msg.sequence} is not newer than {self._last_sequence}"
        if reason is not None:
            self._rejected += 1
            kind = reason.split(" ", 1)[0]
            if kind not in self._logged_reasons:
                self._logged_reasons.add(kind)
                self.get_logger().warning(f"command rejected: {reason} (further rejections of this kind "
                                          f"are only counted)")
            return
        self._q_cmd_mvar = float(msg.q_mvar)
        self._command_issue_s = time_msg_to_s(msg.issue_time)
        self._last_sequence = int(msg.sequence)

    def on_grid_state(self, msg: FeederState) -> None:
        """Take this bus's voltage magnitude as the PCC voltage."""
        v_pu = bus_voltage_pu(msg, self._bus)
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
        irradiance = self._irradiance.value(now_s)
        temperature = self._temperature.value(now_s)
        v_pcc = min(max(self._v_pcc_pu, MIN_V_PCC_PU), MAX_V_PCC_PU)
        if v_pcc != self._v_pcc_pu:
            self._log_once("v_range", f"PCC voltage {self._v_pcc_pu:.4g} pu is outside the model's range; "
                                      f"using {v_pcc:g} pu")
        try:
            out = self._plant.step(dt_s, irradiance_w_m2=irradiance, temperature_c=temperature,
                                   v_pcc_pu=v_pcc, q_cmd_mvar=self._q_cmd_mvar)
        except PlantInputError as exc:
            self._log_once("step", f"plant step refused its inputs: {exc}")
            return
        self._last_step_s = now_s
        has_command = self._command_issue_s is not None
        age_s = now_s - self._command_issue_s if self._command_issue_s is not None else -1.0
        self._telemetry_pub.publish(inverter_telemetry_msg(
            stamp=now.to_msg(), frame_id=self.get_name(), bus=self._bus, p_mw=out.p_mw, q_mvar=out.q_mvar,
            q_cmd_mvar=out.q_cmd_limited_mvar, s_rating_mva=out.s_rating_mva,
            q_available_mvar=out.q_available_mvar, v_pu=self._v_pcc_pu, irradiance_w_m2=irradiance,
            temperature_c=temperature,
            control_mode=InverterTelemetry.MODE_DISPATCHED if has_command else InverterTelemetry.MODE_NO_COMMAND,
            command_age_s=max(age_s, 0.0) if has_command else -1.0, link_state=InverterTelemetry.LINK_OK,
            commands_rejected=self._rejected))

    def _log_once(self, key: str, text: str) -> None:
        if key not in self._logged_reasons:
            self._logged_reasons.add(key)
            self.get_logger().error(text)

    @property
    def commands_rejected(self) -> int:
        return self._rejected


def main(args: list[str] | None = None) -> int:
    """Console script ``inverter_node``."""
    return run_node(InverterNode, args)


if __name__ == "__main__":
    sys.exit(main())
