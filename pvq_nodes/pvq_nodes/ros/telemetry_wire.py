"""Telemetry tags on the wire: the fields of an ``InverterTelemetry`` / ``LoadMeterTelemetry`` message (or a
:mod:`~pvq_nodes.ros.cdr` record of one) that its ``auth_tag`` covers (:mod:`pvq_nodes.core.auth.telemetry`).

A device signs its message last (:func:`sign_inverter_msg`, :func:`sign_meter_msg`) and publishes it as
:class:`TelemetryEncoder` gives it; the dispatcher checks it first (:func:`check_inverter_msg`,
:func:`check_meter_msg`), before anything of it is booked.
"""

from __future__ import annotations

from typing import Any, Callable

from pvq_nodes.core.auth.telemetry import TelemetrySigner, TelemetryVerifier
from pvq_nodes.ros import cdr

__all__ = ["TelemetryEncoder", "check_inverter_msg", "check_meter_msg", "sign_inverter_msg", "sign_meter_msg",
           "verified_sample"]


class TelemetryEncoder:
    """One device's telemetry as its publisher takes it: CDR bytes (:mod:`pvq_nodes.ros.cdr`, the bytes rclpy
    would send) from one record refilled for every sample, or the message itself when the codec does not compile
    the type: rclpy's message construction and conversion were some 40 % of a telemetry publish's CPU
    (docs/msgpath.md, "CDR codec")."""

    def __init__(self, msg_type: Any) -> None:
        self._type = msg_type
        self._codec = cdr.codec_for(msg_type)
        self._record = None if self._codec is None else self._codec.new()

    def blank(self) -> Any:
        """What to fill for the next sample: the record, its ``auth_tag`` emptied (the fill functions of
        :mod:`pvq_nodes.ros.convert` set every other field), or a new message."""
        if self._record is None:
            return self._type()
        self._record.auth_tag = b""
        return self._record

    def encode(self, msg: Any) -> Any:
        """``msg`` (what :meth:`blank` gave, filled and signed) as its publisher takes it."""
        return msg if self._codec is None else self._codec.encode(msg)


def _inverter_fields(msg: Any) -> dict[str, Any]:
    stamp = msg.header.stamp
    return {"bus": msg.bus, "sequence": msg.sequence, "stamp_sec": stamp.sec, "stamp_nanosec": stamp.nanosec,
            "p_mw": msg.p_mw, "q_mvar": msg.q_mvar, "v_pu": msg.v_pu, "s_rating_mva": msg.s_rating_mva,
            "control_mode": msg.control_mode}


def _meter_fields(msg: Any) -> dict[str, Any]:
    stamp = msg.header.stamp
    return {"bus": msg.bus, "sequence": msg.sequence, "stamp_sec": stamp.sec, "stamp_nanosec": stamp.nanosec,
            "p_mw": msg.p_mw, "q_mvar": msg.q_mvar}


def sign_inverter_msg(signer: TelemetrySigner, msg: Any) -> Any:
    """Set ``msg.auth_tag`` (an ``InverterTelemetry`` whose other fields are final); returns ``msg``."""
    msg.auth_tag = signer.inverter_tag(**_inverter_fields(msg))
    return msg


def sign_meter_msg(signer: TelemetrySigner, msg: Any) -> Any:
    """Set ``msg.auth_tag`` (a ``LoadMeterTelemetry`` whose other fields are final); returns ``msg``."""
    msg.auth_tag = signer.meter_tag(**_meter_fields(msg))
    return msg


def check_inverter_msg(verifier: TelemetryVerifier, device: str, msg: Any) -> str | None:
    """``None`` when the inverter sample verifies, else the refusal reason."""
    return verifier.check_inverter(device, msg.auth_tag, **_inverter_fields(msg))


def check_meter_msg(verifier: TelemetryVerifier, device: str, msg: Any) -> str | None:
    """``None`` when the meter sample verifies, else the refusal reason."""
    return verifier.check_meter(device, msg.auth_tag, **_meter_fields(msg))


def verified_sample(verifier: TelemetryVerifier | None, check: Callable[[TelemetryVerifier, str, Any], str | None],
                    book: Any, name: str, msg: Any, logger: Any,
                    on_new_refusal: Callable[[], None] | None = None) -> bool:
    """Whether the sample ``msg`` of input ``name`` may be booked (no verifier: always). One whose tag does not
    verify (``check``: :func:`check_inverter_msg` or :func:`check_meter_msg`) is counted by ``book`` (an
    :class:`~pvq_nodes.core.dispatch_inputs.InputBook`), never booked, and logged the first time per input and
    reason kind, when ``on_new_refusal`` is called too (a flood costs no more per sample than the count)."""
    if verifier is None:
        return True
    reason = check(verifier, name, msg)
    if reason is None:
        return True
    if book.refuse(name, reason):
        logger.warning(f"telemetry from {name} refused: {reason} (further refusals of this kind are counted, "
                       f"not logged)")
        if on_new_refusal is not None:
            on_new_refusal()
    return False
