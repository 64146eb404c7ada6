"""Canonical bytes and HMAC-SHA256 tags of commands and setpoints (layout: docs/msgpath.md).

A tag covers the fields of a :class:`~pvq_nodes.core.command_gate.Command` or
:class:`~pvq_nodes.core.command_gate.Setpoint` except the header (stamp, frame id), packed big-endian without
padding after a domain prefix (``pvq-qcmd-v1`` / ``pvq-vset-v1``); every NaN packs as the one quiet NaN. The
keyword functions take the fields as the canonical layout has them (issue time in seconds and nanoseconds);
:func:`command_fields` / :func:`setpoint_fields` give them for a core object. No ROS.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import operator
import struct
from typing import Any

from ..command_gate import NS_PER_S, Command, Setpoint
from .keystore import _check_key, _short

__all__ = [
    "COMMAND_FIELDS",
    "CURVE_FIELDS",
    "SETPOINT_FIELDS",
    "TAG_BYTES",
    "command_bytes",
    "command_fields",
    "command_tag",
    "curve_bytes",
    "curve_fields",
    "curve_tag",
    "setpoint_bytes",
    "setpoint_fields",
    "setpoint_tag",
    "verify_command",
    "verify_curve",
    "verify_setpoint",
]

TAG_BYTES = 32                    # HMAC-SHA256 output

_QCMD_DOMAIN = b"pvq-qcmd-v1"
_VSET_DOMAIN = b"pvq-vset-v1"
_CURVE_DOMAIN = b"pvq-vvc-v1"
_CURVE_STRUCT = struct.Struct("!IQqIQI")
_QCMD_STRUCT = struct.Struct("!IdQqIdQ")
_VSET_STRUCT = struct.Struct("!dQqIdQ")
_CANONICAL_NAN = struct.unpack("!d", bytes.fromhex("7ff8000000000000"))[0]

#: Field names of a Qcmd as :func:`command_tag` takes them (``issue_time`` split into seconds and nanoseconds).
COMMAND_FIELDS = ("target_bus", "q_mvar", "sequence", "issue_sec", "issue_nanosec", "valid_for_s", "dispatch_id")
#: Field names of a Volt-VAR curve (``pvq_msgs/VoltVarCurve``).
CURVE_FIELDS = ("target_bus", "sequence", "issue_sec", "issue_nanosec", "dispatch_id", "v_pu", "q_pct")
#: Field names of a substation voltage setpoint.
SETPOINT_FIELDS = ("v_pu", "sequence", "issue_sec", "issue_nanosec", "valid_for_s", "dispatch_id")


def command_fields(command: Command) -> dict[str, Any]:
    """The :data:`COMMAND_FIELDS` of a core ``Command`` (``issue_time_ns`` split into seconds and nanoseconds)."""
    issue_sec, issue_nanosec = divmod(int(command.issue_time_ns), NS_PER_S)
    return {"target_bus": command.target_bus, "q_mvar": command.q_mvar, "sequence": command.sequence,
            "issue_sec": issue_sec, "issue_nanosec": issue_nanosec, "valid_for_s": command.valid_for_s,
            "dispatch_id": command.dispatch_id}


def curve_fields(curve: Any) -> dict[str, Any]:
    """The :data:`CURVE_FIELDS` of a :class:`~pvq_nodes.core.volt_var_curve.CurveUpdate`."""
    issue_sec, issue_nanosec = divmod(int(curve.issue_time_ns), NS_PER_S)
    return {"target_bus": curve.target_bus, "sequence": curve.sequence, "issue_sec": issue_sec,
            "issue_nanosec": issue_nanosec, "dispatch_id": curve.dispatch_id, "v_pu": tuple(curve.v_pu),
            "q_pct": tuple(curve.q_pct)}


def setpoint_fields(setpoint: Setpoint) -> dict[str, Any]:
    """The :data:`SETPOINT_FIELDS` of a core ``Setpoint``."""
    issue_sec, issue_nanosec = divmod(int(setpoint.issue_time_ns), NS_PER_S)
    return {"v_pu": setpoint.v_pu, "sequence": setpoint.sequence, "issue_sec": issue_sec,
            "issue_nanosec": issue_nanosec, "valid_for_s": setpoint.valid_for_s,
            "dispatch_id": setpoint.dispatch_id}


def _unsigned(name: str, value: Any, bits: int) -> int:
    number = _integer(name, value)
    if not 0 <= number < (1 << bits):
        raise ValueError(f"{name} = {number} does not fit in an unsigned {bits}-bit integer")
    return number


def _signed(name: str, value: Any, bits: int) -> int:
    number = _integer(name, value)
    if not -(1 << (bits - 1)) <= number < (1 << (bits - 1)):
        raise ValueError(f"{name} = {number} does not fit in a signed {bits}-bit integer")
    return number


def _integer(name: str, value: Any) -> int:
    try:
        return operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {_short(value)}") from None


def _double(name: str, value: Any) -> float:
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a number, got {_short(value)}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {_short(value)}") from None
    return _CANONICAL_NAN if math.isnan(number) else number


def command_bytes(*, target_bus: int, q_mvar: float, sequence: int, issue_sec: int, issue_nanosec: int,
                  valid_for_s: float, dispatch_id: int) -> bytes:
    """The canonical bytes of a Qcmd (layout: docs/msgpath.md).

    :raises ValueError: a field that is not a number of its type or does not fit its width.
    """
    return _QCMD_DOMAIN + _QCMD_STRUCT.pack(
        _unsigned("target_bus", target_bus, 32), _double("q_mvar", q_mvar),
        _unsigned("sequence", sequence, 64), _signed("issue_sec", issue_sec, 64),
        _unsigned("issue_nanosec", issue_nanosec, 32), _double("valid_for_s", valid_for_s),
        _unsigned("dispatch_id", dispatch_id, 64))


def setpoint_bytes(*, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int, valid_for_s: float,
                   dispatch_id: int) -> bytes:
    """The canonical bytes of a substation voltage setpoint (layout: docs/msgpath.md).

    :raises ValueError: a field that is not a number of its type or does not fit its width.
    """
    return _VSET_DOMAIN + _VSET_STRUCT.pack(
        _double("v_pu", v_pu), _unsigned("sequence", sequence, 64), _signed("issue_sec", issue_sec, 64),
        _unsigned("issue_nanosec", issue_nanosec, 32), _double("valid_for_s", valid_for_s),
        _unsigned("dispatch_id", dispatch_id, 64))


def curve_bytes(*, target_bus: int, sequence: int, issue_sec: int, issue_nanosec: int, dispatch_id: int,
                v_pu: Any, q_pct: Any) -> bytes:
    """The canonical bytes of a Volt-VAR curve: the domain, the fixed fields, the point count, then every V and
    every Q (layout: docs/msgpath.md).

    :raises ValueError: a field that does not fit, or V and Q of different lengths.
    """
    volts, vars_ = list(v_pu), list(q_pct)
    if len(volts) != len(vars_):
        raise ValueError(f"v_pu has {len(volts)} points, q_pct {len(vars_)}")
    head = _CURVE_STRUCT.pack(_unsigned("target_bus", target_bus, 32), _unsigned("sequence", sequence, 64),
                              _signed("issue_sec", issue_sec, 64), _unsigned("issue_nanosec", issue_nanosec, 32),
                              _unsigned("dispatch_id", dispatch_id, 64), len(volts))
    points = [_double("v_pu", v) for v in volts] + [_double("q_pct", q) for q in vars_]
    return _CURVE_DOMAIN + head + struct.pack(f"!{len(points)}d", *points)


def curve_tag(key: bytes, **fields: Any) -> bytes:
    """HMAC-SHA256 (32 bytes) of a curve's canonical bytes (:func:`curve_bytes` fields) with the inverter's key."""
    return _hmac(key, curve_bytes(**fields))


def verify_curve(key: bytes, tag: Any, **fields: Any) -> bool:
    """True when ``tag`` is the HMAC of these curve fields with ``key`` (constant-time comparison)."""
    return _verify(key, tag, lambda: curve_bytes(**fields))


def _hmac(key: Any, message: bytes) -> bytes:
    return hmac.new(_check_key(key), message, hashlib.sha256).digest()


def command_tag(key: bytes, *, target_bus: int, q_mvar: float, sequence: int, issue_sec: int,
                issue_nanosec: int, valid_for_s: float, dispatch_id: int) -> bytes:
    """HMAC-SHA256 (32 bytes) of a Qcmd's canonical bytes with the target inverter's key.

    :raises ValueError: a key shorter than :data:`MIN_KEY_BYTES`, or a field that cannot be packed.
    :raises TypeError: a key that is not bytes.
    """
    return _hmac(key, command_bytes(target_bus=target_bus, q_mvar=q_mvar, sequence=sequence,
                                    issue_sec=issue_sec, issue_nanosec=issue_nanosec,
                                    valid_for_s=valid_for_s, dispatch_id=dispatch_id))


def setpoint_tag(key: bytes, *, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int,
                 valid_for_s: float, dispatch_id: int) -> bytes:
    """HMAC-SHA256 (32 bytes) of a voltage setpoint's canonical bytes with the substation's key."""
    return _hmac(key, setpoint_bytes(v_pu=v_pu, sequence=sequence, issue_sec=issue_sec,
                                     issue_nanosec=issue_nanosec, valid_for_s=valid_for_s,
                                     dispatch_id=dispatch_id))


def _tag_bytes(tag: Any) -> bytes | None:
    """``tag`` as bytes when it is a byte string or a sequence of byte values (rclpy gives ``uint8[]`` as
    ``array.array('B')``), else ``None``. An ``int`` is not a tag (``bytes(5)`` would be five zeros)."""
    if isinstance(tag, (bytes, bytearray, memoryview)):
        return bytes(tag)
    if tag is None or isinstance(tag, (int, float, str)):
        return None
    try:
        return bytes(tag)
    except (TypeError, ValueError, OverflowError):
        return None


def _verify(key: bytes, tag: Any, canonical: Any) -> bool:
    key = _check_key(key)
    received = _tag_bytes(tag)
    if received is None or len(received) != TAG_BYTES:
        return False
    try:
        message = canonical()
    except ValueError:  # a value no sender could have signed
        return False
    return hmac.compare_digest(hmac.new(key, message, hashlib.sha256).digest(), received)


def verify_command(key: bytes, tag: Any, *, target_bus: int, q_mvar: float, sequence: int, issue_sec: int,
                   issue_nanosec: int, valid_for_s: float, dispatch_id: int) -> bool:
    """True when ``tag`` is the HMAC of these Qcmd fields with ``key`` (constant-time comparison).

    False, never an exception, for a tag of the wrong length or type and for field values that cannot be packed.
    """
    return _verify(key, tag, lambda: command_bytes(
        target_bus=target_bus, q_mvar=q_mvar, sequence=sequence, issue_sec=issue_sec,
        issue_nanosec=issue_nanosec, valid_for_s=valid_for_s, dispatch_id=dispatch_id))


def verify_setpoint(key: bytes, tag: Any, *, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int,
                    valid_for_s: float, dispatch_id: int) -> bool:
    """True when ``tag`` is the HMAC of these setpoint fields with ``key`` (constant-time comparison)."""
    return _verify(key, tag, lambda: setpoint_bytes(
        v_pu=v_pu, sequence=sequence, issue_sec=issue_sec, issue_nanosec=issue_nanosec,
        valid_for_s=valid_for_s, dispatch_id=dispatch_id))
