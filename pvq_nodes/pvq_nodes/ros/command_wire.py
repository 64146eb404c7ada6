"""Commands and setpoints on the wire: the one conversion between the core's objects and their messages.

A core :class:`~pvq_nodes.core.command_gate.Command` is sent as ``pvq_msgs/ReactivePowerCommand``, a
:class:`~pvq_nodes.core.command_gate.Setpoint` as ``pvq_msgs/VoltageSetpoint`` and a
:class:`~pvq_nodes.core.volt_var_curve.CurveUpdate` as ``pvq_msgs/VoltVarCurve``. The sender builds and signs the
core object (:class:`~pvq_nodes.core.auth.CommandSigner`) and converts it here last; the receiver converts here
first and verifies and gates the core object. :class:`CommandEncoder` writes commands as CDR bytes through
:mod:`pvq_nodes.ros.cdr` (the bytes rclpy would send for the same message).
"""

from __future__ import annotations

from typing import Any

from pvq_msgs.msg import ReactivePowerCommand, VoltageSetpoint, VoltVarCurve

from pvq_nodes.core.command_gate import NS_PER_S, Command, Setpoint
from pvq_nodes.core.volt_var_curve import CurveUpdate
from pvq_nodes.ros import cdr
from pvq_nodes.ros.convert import time_msg_to_ns

__all__ = ["CommandEncoder", "command_from_msg", "command_msg", "curve_from_msg", "curve_msg", "fill_command_msg",
           "setpoint_from_msg", "setpoint_msg"]


def _set_time(time_msg: Any, t_ns: int) -> None:
    """Set a ``builtin_interfaces/Time`` (message or record) to ``t_ns`` (>= 0) nanoseconds."""
    if t_ns < 0:
        raise ValueError(f"a ROS time stamp cannot be negative, got {t_ns} ns")
    time_msg.sec, time_msg.nanosec = divmod(int(t_ns), NS_PER_S)


def fill_command_msg(msg: Any, command: Command) -> Any:
    """Set every field of ``msg`` (a ``ReactivePowerCommand`` or a :mod:`~pvq_nodes.ros.cdr` record of it) from
    ``command``; returns ``msg``."""
    header = msg.header
    _set_time(header.stamp, command.stamp_ns)
    header.frame_id = command.frame_id
    msg.target_bus = int(command.target_bus)
    msg.q_mvar = float(command.q_mvar)
    msg.sequence = int(command.sequence)
    _set_time(msg.issue_time, command.issue_time_ns)
    msg.valid_for_s = float(command.valid_for_s)
    msg.dispatch_id = int(command.dispatch_id)
    msg.auth_tag = bytes(command.auth_tag)
    return msg


def command_msg(command: Command) -> ReactivePowerCommand:
    """``command`` as a ``ReactivePowerCommand`` message."""
    return fill_command_msg(ReactivePowerCommand(), command)


def command_from_msg(msg: Any) -> Command:
    """The core's view of a received ``ReactivePowerCommand`` (message or record)."""
    return Command(target_bus=int(msg.target_bus), q_mvar=float(msg.q_mvar), sequence=int(msg.sequence),
                   issue_time_ns=time_msg_to_ns(msg.issue_time), valid_for_s=float(msg.valid_for_s),
                   dispatch_id=int(msg.dispatch_id), stamp_ns=time_msg_to_ns(msg.header.stamp),
                   frame_id=str(msg.header.frame_id), auth_tag=bytes(msg.auth_tag))


def setpoint_msg(setpoint: Setpoint, *, stamp_ns: int | None = None) -> VoltageSetpoint:
    """``setpoint`` as a ``VoltageSetpoint``; the header stamp is ``stamp_ns`` (default: the issue time)."""
    msg = VoltageSetpoint()
    _set_time(msg.header.stamp, setpoint.issue_time_ns if stamp_ns is None else stamp_ns)
    msg.v_pu = float(setpoint.v_pu)
    msg.sequence = int(setpoint.sequence)
    _set_time(msg.issue_time, setpoint.issue_time_ns)
    msg.valid_for_s = float(setpoint.valid_for_s)
    msg.dispatch_id = int(setpoint.dispatch_id)
    msg.auth_tag = bytes(setpoint.auth_tag)
    return msg


def setpoint_from_msg(msg: Any) -> Setpoint:
    """The core's view of a received ``VoltageSetpoint`` (integer-nanosecond issue time)."""
    return Setpoint(v_pu=float(msg.v_pu), sequence=int(msg.sequence), issue_time_ns=time_msg_to_ns(msg.issue_time),
                    valid_for_s=float(msg.valid_for_s), dispatch_id=int(msg.dispatch_id),
                    auth_tag=bytes(msg.auth_tag))


def curve_msg(curve: CurveUpdate) -> VoltVarCurve:
    """``curve`` as a ``VoltVarCurve`` (header stamp: the issue time)."""
    msg = VoltVarCurve()
    _set_time(msg.header.stamp, curve.issue_time_ns)
    msg.target_bus = int(curve.target_bus)
    msg.sequence = int(curve.sequence)
    _set_time(msg.issue_time, curve.issue_time_ns)
    msg.dispatch_id = int(curve.dispatch_id)
    msg.v_pu = [float(v) for v in curve.v_pu]
    msg.q_pct = [float(q) for q in curve.q_pct]
    msg.auth_tag = bytes(curve.auth_tag)
    return msg


def curve_from_msg(msg: Any) -> CurveUpdate:
    """The core's view of a received ``VoltVarCurve``."""
    return CurveUpdate(target_bus=int(msg.target_bus), sequence=int(msg.sequence),
                       issue_time_ns=time_msg_to_ns(msg.issue_time), dispatch_id=int(msg.dispatch_id),
                       v_pu=tuple(float(v) for v in msg.v_pu), q_pct=tuple(float(q) for q in msg.q_pct),
                       auth_tag=bytes(msg.auth_tag))


class CommandEncoder:
    """Commands as what a ``ReactivePowerCommand`` publisher takes: CDR bytes, encoded from one record per
    target bus refilled for each command, or a message when the codec does not compile the type."""

    def __init__(self) -> None:
        self._codec = cdr.codec_for(ReactivePowerCommand)    # looked up here: a benchmark replaces it
        self._records: dict[int, Any] = {}

    @property
    def raw(self) -> bool:
        """True when :meth:`encode` gives CDR bytes (else messages)."""
        return self._codec is not None

    def encode(self, command: Command) -> bytes | ReactivePowerCommand:
        """``command`` as serialized CDR (or as a message without a codec)."""
        codec = self._codec
        if codec is None:
            return command_msg(command)
        record = self._records.get(command.target_bus)
        if record is None:
            record = self._records[command.target_bus] = codec.new()
        return codec.encode(fill_command_msg(record, command))
