"""Telemetry tags on the wire: the fields of an ``InverterTelemetry`` / ``LoadMeterTelemetry`` message (or a
:mod:`~pvq_nodes.ros.cdr` record of one) that its ``auth_tag`` covers (:mod:`pvq_nodes.core.auth.telemetry`).

A device signs its message last (:func:`sign_inverter_msg`, :func:`sign_meter_msg`); the dispatcher checks it
first (:func:`check_inverter_msg`, :func:`check_meter_msg`), before anything of it is booked.
"""

from __future__ import annotations

from typing import Any, Callable

from pvq_nodes.core.auth.telemetry import TelemetrySigner, TelemetryVerifier

__all__ = ["check_inverter_msg", "check_meter_msg", "sign_inverter_msg", "sign_meter_msg", "verified_sample"]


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
