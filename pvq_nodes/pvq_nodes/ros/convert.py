"""Conversions between pvq's state and telemetry messages and the numerical core; time stamps.

A callback turns a message into core values here, calls the core, and publishes what the builders here make of
the result; commands and setpoints have their own module, :mod:`pvq_nodes.ros.command_wire`. Stamps become
float seconds, or integer nanoseconds where exactness matters. Nothing here keeps state.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from pvq_msgs.msg import DispatcherStatus, FeederState, InverterTelemetry, LoadMeterTelemetry, PowerInjection
from pvq_msgs.srv import OperateBreaker
from rclpy.time import Time

from pvq_nodes.core.breakers import BreakerAction
from pvq_nodes.core.dispatch import DispatchOutcome
from pvq_nodes.core.network import Network
from pvq_nodes.core.powerflow import PowerFlowResult

__all__ = [
    "NS_PER_S",
    "BreakerActionError",
    "breaker_action_from_msg",
    "BusVoltageReader",
    "dispatcher_status_msg",
    "failed_feeder_state_msg",
    "feeder_state_msg",
    "inverter_telemetry_msg",
    "load_meter_msg",
    "net_injections",
    "ns_to_time_msg",
    "s_to_time_msg",
    "time_msg_to_ns",
    "time_msg_to_s",
    "time_to_s",
]

NS_PER_S = 1_000_000_000
_UINT32_MOD = 2 ** 32          # telemetry sequence numbers are uint32 and wrap


class BreakerActionError(ValueError):
    """An ``OperateBreaker`` request whose ``action`` is neither ``ACTION_OPEN`` nor ``ACTION_CLOSE``."""


# ----- time --------------------------------------------------------------------------------------------
def time_msg_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def time_msg_to_s(stamp: TimeMsg) -> float:
    """``builtin_interfaces/Time`` to seconds."""
    return time_msg_to_ns(stamp) / NS_PER_S


def ns_to_time_msg(t_ns: int) -> TimeMsg:
    """Integer nanoseconds (>= 0) to ``builtin_interfaces/Time``."""
    if t_ns < 0:
        raise ValueError(f"a ROS time stamp cannot be negative, got {t_ns} ns")
    sec, nanosec = divmod(int(t_ns), NS_PER_S)
    return TimeMsg(sec=sec, nanosec=nanosec)


def s_to_time_msg(t_s: float) -> TimeMsg:
    """Seconds (>= 0, finite) to ``builtin_interfaces/Time``, rounded to the nearest nanosecond."""
    if not math.isfinite(t_s):
        raise ValueError(f"a ROS time stamp must be finite, got {t_s}")
    return ns_to_time_msg(int(round(t_s * NS_PER_S)))


def time_to_s(now: Time) -> float:
    """An ``rclpy.time.Time`` (e.g. ``node.get_clock().now()``) to seconds."""
    return now.nanoseconds / NS_PER_S


# ----- feeder state -----------------------------------------------------------------------------------
class BusVoltageReader:
    """The voltage magnitude of one bus in ``/grid/state`` messages (None if the bus is not in one).

    The feeder solver sends its buses in the same order every time, so the position found once is checked and
    reused: one comparison per message instead of a scan of every bus (a 1,000-bus state reaches every field
    device 10 times a second; the scans were a large share of a grouped device process's CPU). A message with
    another bus order is searched again.
    """

    def __init__(self, bus: int) -> None:
        self.bus = int(bus)
        self._index = -1

    def __call__(self, state: FeederState) -> float | None:
        buses = state.bus
        k = self._index
        if not (0 <= k < len(buses) and int(buses[k]) == self.bus):
            k = next((i for i, number in enumerate(buses) if int(number) == self.bus), -1)
            self._index = k
            if k < 0:
                return None
        if k >= len(state.v_pu):
            return None
        return float(state.v_pu[k])


def feeder_state_msg(network: Network, result: PowerFlowResult, *, stamp: TimeMsg,
                     p_inv_mw: Mapping[int, float], q_inv_mvar: Mapping[int, float],
                     loads: Mapping[int, tuple[float, float]], v_substation_pu: float,
                     setpoints_rejected: int = 0, last_rejection: str = "") -> FeederState:
    """``/grid/state`` for a converged power flow.

    Net injections per bus are generation minus load (generator convention): the inverter output at its bus
    minus the bus load in force (``loads`` where given, else the case file's), and at the slack bus the
    substation's injection minus the slack bus's load.

    :param p_inv_mw: the inverter P used in the solve, by bus.
    :param q_inv_mvar: the inverter Q used, by bus.
    :param loads: the loads that replaced the case file's in the solve, ``{bus: (p_mw, q_mvar)}``.
    :param setpoints_rejected: / :param last_rejection: the substation setpoints refused so far and the latest
        reason (:class:`pvq_nodes.core.command_gate.SetpointGate`).
    """
    msg = FeederState()
    msg.header.stamp = stamp
    msg.converged = True
    msg.iterations = int(result.iterations)
    msg.solve_ms = float(result.solve_ms)
    msg.bus = [int(b) for b in result.bus_numbers]
    msg.v_pu = [float(v) for v in np.abs(result.v)]
    msg.angle_deg = [float(a) for a in np.rad2deg(np.angle(result.v))]
    p_inj, q_inj = net_injections(network, result, p_inv_mw=p_inv_mw, q_inv_mvar=q_inv_mvar, loads=loads)
    msg.p_injection_mw = p_inj
    msg.q_injection_mvar = q_inj
    msg.v_substation_pu = float(v_substation_pu)
    msg.p_substation_mw = float(result.p_substation_mw)
    msg.q_substation_mvar = float(result.q_substation_mvar)
    msg.losses_kw = float(result.losses_mw) * 1e3
    msg.losses_kvar = float(result.losses_mvar) * 1e3
    msg.setpoints_rejected = int(setpoints_rejected)
    msg.last_rejection = str(last_rejection)
    return msg


def net_injections(network: Network, result: PowerFlowResult, *, p_inv_mw: Mapping[int, float],
                   q_inv_mvar: Mapping[int, float],
                   loads: Mapping[int, tuple[float, float]]) -> tuple[list[float], list[float]]:
    """Net P and Q injection of every bus (generation - load, MW / Mvar) in bus order."""
    slack = network.slack_bus.number
    p_out: list[float] = []
    q_out: list[float] = []
    for bus in network.buses:
        p_load, q_load = loads.get(bus.number, (bus.p_load_mw, bus.q_load_mvar))
        p_gen = float(p_inv_mw.get(bus.number, 0.0))
        q_gen = float(q_inv_mvar.get(bus.number, 0.0))
        if bus.number == slack:
            p_gen += result.p_substation_mw
            q_gen += result.q_substation_mvar
        p_out.append(p_gen - float(p_load))
        q_out.append(q_gen - float(q_load))
    return p_out, q_out


def failed_feeder_state_msg(last: FeederState | None, network: Network, *, stamp: TimeMsg,
                            iterations: int, solve_ms: float, v_substation_pu: float,
                            setpoints_rejected: int = 0, last_rejection: str = "") -> FeederState:
    """``/grid/state`` after a failed power flow: ``converged`` false, the last good voltages repeated.

    Before any good solution the voltages are the flat start (every bus at ``v_substation_pu``, angle 0)
    and the powers NaN. The setpoint refusals are the present ones, as in :func:`feeder_state_msg`.
    """
    msg = FeederState()
    msg.header.stamp = stamp
    msg.converged = False
    msg.iterations = int(iterations)
    msg.solve_ms = float(solve_ms)
    msg.v_substation_pu = float(v_substation_pu)
    msg.setpoints_rejected = int(setpoints_rejected)
    msg.last_rejection = str(last_rejection)
    if last is not None:
        msg.bus = list(last.bus)
        msg.v_pu = list(last.v_pu)
        msg.angle_deg = list(last.angle_deg)
        msg.p_injection_mw = list(last.p_injection_mw)
        msg.q_injection_mvar = list(last.q_injection_mvar)
        msg.p_substation_mw = last.p_substation_mw
        msg.q_substation_mvar = last.q_substation_mvar
        msg.losses_kw = last.losses_kw
        msg.losses_kvar = last.losses_kvar
    else:
        n = network.n_bus
        msg.bus = [int(b) for b in network.bus_numbers]
        msg.v_pu = [float(v_substation_pu)] * n
        msg.angle_deg = [0.0] * n
        msg.p_injection_mw = [math.nan] * n
        msg.q_injection_mvar = [math.nan] * n
        msg.p_substation_mw = math.nan
        msg.q_substation_mvar = math.nan
        msg.losses_kw = math.nan
        msg.losses_kvar = math.nan
    return msg


# ----- breakers ---------------------------------------------------------------------------------------
def breaker_action_from_msg(action: int) -> BreakerAction:
    """``OperateBreaker.Request.action`` to the core's :class:`BreakerAction`.

    :raises BreakerActionError: a value other than ``ACTION_OPEN`` (0) / ``ACTION_CLOSE`` (1).
    """
    if action == OperateBreaker.Request.ACTION_OPEN:
        return BreakerAction.OPEN
    if action == OperateBreaker.Request.ACTION_CLOSE:
        return BreakerAction.CLOSE
    raise BreakerActionError(f"action must be ACTION_OPEN ({OperateBreaker.Request.ACTION_OPEN}) or "
                             f"ACTION_CLOSE ({OperateBreaker.Request.ACTION_CLOSE}), got {action}")


def power_injection_msg(*, stamp: TimeMsg, frame_id: str, sequence: int, bus: int, p_mw: float,
                        q_mvar: float) -> PowerInjection:
    """A device's physical injection (physics plane, an entry of ``/physics/injections``): generator convention
    for a plant, load convention for a meter.

    :param sequence: the device's step count (0 for its first), stored modulo 2**32.
    """
    return _device_sample(PowerInjection(), stamp, frame_id, sequence, bus, p_mw, q_mvar)


def _device_sample(msg: Any, stamp: TimeMsg, frame_id: str, sequence: int, bus: int, p_mw: float,
                   q_mvar: float) -> Any:
    """``msg`` with the fields every device sample has: stamp, source, sequence (mod 2**32), bus, P and Q."""
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.sequence = int(sequence) % _UINT32_MOD
    msg.bus = int(bus)
    msg.p_mw = float(p_mw)
    msg.q_mvar = float(q_mvar)
    return msg


def load_meter_msg(*, stamp: TimeMsg, sequence: int, bus: int, p_mw: float, q_mvar: float, v_pu: float,
                   breaker_names: Sequence[str], breaker_closed: Sequence[bool],
                   into: Any = None) -> LoadMeterTelemetry:
    """``/meter/bus<N>/telemetry`` (load convention).

    :param sequence: the meter's sample count (0 for its first sample), stored modulo 2**32.
    :param into: the message (or :mod:`~pvq_nodes.ros.cdr` record of one) to fill, every field but ``auth_tag``;
        None: a new message.
    """
    msg = LoadMeterTelemetry() if into is None else into
    msg.header.stamp = stamp
    msg.sequence = int(sequence) % _UINT32_MOD
    msg.bus = int(bus)
    msg.p_mw = float(p_mw)
    msg.q_mvar = float(q_mvar)
    msg.v_pu = float(v_pu)
    msg.breaker_names = [str(n) for n in breaker_names]
    msg.breaker_closed = [bool(c) for c in breaker_closed]
    return msg


# ----- dispatcher -------------------------------------------------------------------------------------
def dispatcher_status_msg(outcome: DispatchOutcome, *, stamp: TimeMsg, cycle_ms: float,
                          refusals: Mapping[str, Mapping[str, int]] | None = None) -> DispatcherStatus:
    """``/dispatcher/status`` with every field of one dispatch (link states and availability included) and the
    telemetry refused so far (``refusals``: by input and kind, :meth:`InputBook.refusals`)."""
    inputs = outcome.inputs
    msg = DispatcherStatus()
    msg.header.stamp = stamp
    msg.dispatch_id = int(outcome.dispatch_id)
    msg.enabled = bool(outcome.enabled)
    msg.solver_status = str(outcome.solver_status)
    msg.success = bool(outcome.success)
    msg.iterations = max(0, int(outcome.iterations))
    msg.solve_ms = float(outcome.solve_ms)
    msg.cycle_ms = float(cycle_ms)
    msg.objective_losses_kw = float(outcome.objective_losses_kw)
    msg.v_substation_pu = float(outcome.v_substation_pu)
    msg.opf_bus = [int(b) for b in outcome.opf_v_pu]
    msg.opf_v_pu = [float(v) for v in outcome.opf_v_pu.values()]
    msg.inverter_bus = [int(b) for b in inputs.plant_buses]
    msg.inverter_p_mw = [float(inputs.p_inv_mw[b]) for b in inputs.plant_buses]
    msg.inverter_input_age_s = [float(inputs.inverter_age_s[b]) for b in inputs.plant_buses]
    msg.inverter_link_state = [int(inputs.inverter_link_state[b]) for b in inputs.plant_buses]
    msg.inverter_available = [bool(inputs.available[b]) for b in inputs.plant_buses]
    msg.q_cmd_mvar = [float(outcome.q_cmd_mvar[b]) for b in inputs.plant_buses]
    msg.load_bus = [int(b) for b in inputs.load_buses]
    msg.load_p_mw = [float(inputs.loads[b][0]) for b in inputs.load_buses]
    msg.load_q_mvar = [float(inputs.loads[b][1]) for b in inputs.load_buses]
    msg.load_input_age_s = [float(inputs.load_age_s[b]) for b in inputs.load_buses]
    msg.load_link_state = [int(inputs.load_link_state[b]) for b in inputs.load_buses]
    msg.missing_inputs = list(inputs.missing)
    msg.unavailable_inputs = list(inputs.unavailable)
    msg.estimate_id = int(inputs.estimate_id)
    msg.alarm = int(outcome.alarm)
    msg.alarm_text = str(outcome.alarm_text)
    entries = [(name, kind, count) for name, kinds in sorted((refusals or {}).items())
               for kind, count in sorted(kinds.items())]
    msg.refusal_input = [name for name, _kind, _count in entries]
    msg.refusal_kind = [kind for _name, kind, _count in entries]
    msg.refusal_count = [int(count) for _name, _kind, count in entries]
    return msg


def inverter_telemetry_msg(*, stamp: TimeMsg, frame_id: str, sequence: int, bus: int, p_mw: float, q_mvar: float,
                           q_cmd_mvar: float, s_rating_mva: float, q_available_mvar: float, v_pu: float,
                           irradiance_w_m2: float, temperature_c: float, control_mode: int,
                           command_age_s: float, link_state: int, commands_rejected: int,
                           commands_clipped: int = 0, last_rejection: str = "",
                           q_cmd_received_mvar: float = math.nan,
                           command_latency_ms: float = -1.0, into: Any = None) -> InverterTelemetry:
    """``/inverter/bus<N>/telemetry`` (generator convention).

    :param sequence: the inverter's sample count (0 for its first sample), stored modulo 2**32.
    :param q_cmd_received_mvar: the last accepted command before clipping (NaN = none accepted).
    :param command_latency_ms: wall time from its publication to its reception (-1 = unknown).
    :param into: the message (or :mod:`~pvq_nodes.ros.cdr` record of one) to fill, every field but ``auth_tag``;
        None: a new message.
    """
    msg = _device_sample(InverterTelemetry() if into is None else into, stamp, frame_id, sequence, bus, p_mw,
                         q_mvar)
    msg.q_cmd_mvar = float(q_cmd_mvar)
    msg.s_rating_mva = float(s_rating_mva)
    msg.q_available_mvar = float(q_available_mvar)
    msg.v_pu = float(v_pu)
    msg.irradiance_w_m2 = float(irradiance_w_m2)
    msg.temperature_c = float(temperature_c)
    msg.control_mode = int(control_mode)
    msg.command_age_s = float(command_age_s)
    msg.link_state = int(link_state)
    msg.commands_rejected = int(commands_rejected)
    msg.commands_clipped = int(commands_clipped)
    msg.last_rejection = str(last_rejection)
    msg.q_cmd_received_mvar = float(q_cmd_received_mvar)
    msg.command_latency_ms = float(command_latency_ms)
    return msg
