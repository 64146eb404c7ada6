"""Signed breaker operations: an operator's request, its canonical bytes and tag, and the meter's check.

An operator is a keystore entry ``operator/<name>`` (:func:`operator_device`); a run's tags are made with its
session key, as every other tag. :class:`BreakerRequest` holds what a request says; :func:`request_tag` tags it
with the operator's key, :class:`BreakerAuthority` (at the meter) refuses an untagged request, one of an
unknown operator, a forged one, one issued more than :data:`REQUEST_VALID_S` before the meter's time or
:data:`REQUEST_FUTURE_S` after it, and one whose sequence is not above the operator's last accepted one (a
replay), and says who asked. Layout (big-endian, no padding)::

    b"pvq-brk-v1" | bus u32 | action u8 | sequence u64 | issue_sec i64 | issue_nanosec u32
                  | len(breaker) u8 | breaker utf-8 | len(operator) u8 | operator utf-8

No ROS (docs/security.md, "Breaker operations").
"""

from __future__ import annotations

import hashlib
import hmac
import re
import struct
from dataclasses import dataclass, replace
from typing import Mapping

from .keystore import Keystore
from .tags import TAG_BYTES, _tag_bytes

__all__ = [
    "DEFAULT_OPERATOR",
    "OPERATOR_PREFIX",
    "REQUEST_FUTURE_S",
    "REQUEST_VALID_S",
    "BreakerAuthority",
    "BreakerRequest",
    "operator_device",
    "operators_of",
    "request_bytes",
    "request_tag",
    "sign_request",
]

OPERATOR_PREFIX = "operator/"
#: The operator a per-run keystore and ``pvq keys create`` give a key to unless told otherwise.
DEFAULT_OPERATOR = "operator"
#: A request is valid this long after its issue time (the meter's sim time, s): an operator's request that took
#: longer is refused as expired, so that a captured request cannot be played much later.
REQUEST_VALID_S = 10.0
#: How far after the meter's time a request may be issued (s): the operator's clock is the run's /clock too.
REQUEST_FUTURE_S = 1.0
_DOMAIN = b"pvq-brk-v1"
_HEAD = struct.Struct("!IBQqI")
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
NS_PER_S = 1_000_000_000


def operator_device(name: str) -> str:
    """``operator/<name>``, the keystore entry of operator ``name``.

    :raises ValueError: a name that is empty, too long or has other characters than letters, digits, ``_.-``.
    """
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(f"operator name {name!r}: 1-64 letters, digits, '_', '.' or '-', starting with a letter "
                         f"or digit")
    return OPERATOR_PREFIX + name


def operators_of(keystore: Keystore) -> list[str]:
    """The operator names a keystore has keys for, sorted."""
    return [device[len(OPERATOR_PREFIX):] for device in keystore.devices if device.startswith(OPERATOR_PREFIX)]


@dataclass(frozen=True)
class BreakerRequest:
    """What a breaker request says: the meter's ``bus``, the ``breaker``, ``action`` (0 open, 1 close, as
    ``OperateBreaker``), who asks, their counter and the issue time (ns of the run's time), and the tag."""

    bus: int
    breaker: str
    action: int
    operator: str
    sequence: int
    issue_time_ns: int
    auth_tag: bytes = b""


def request_bytes(request: BreakerRequest) -> bytes:
    """The canonical bytes of ``request`` (the module docstring).

    :raises ValueError: a field that cannot be packed (a negative bus, a name longer than 255 bytes, ...).
    """
    breaker, operator = request.breaker.encode("utf-8"), request.operator.encode("utf-8")
    if len(breaker) > 255 or len(operator) > 255:
        raise ValueError("breaker and operator names must be at most 255 bytes")
    issue_sec, issue_nanosec = divmod(int(request.issue_time_ns), NS_PER_S)
    try:
        head = _HEAD.pack(int(request.bus), int(request.action), int(request.sequence), issue_sec, issue_nanosec)
    except struct.error as exc:
        raise ValueError(f"breaker request field out of range: {exc}") from None
    return _DOMAIN + head + bytes([len(breaker)]) + breaker + bytes([len(operator)]) + operator


def request_tag(key: bytes, request: BreakerRequest) -> bytes:
    """HMAC-SHA256 of ``request``'s canonical bytes with the operator's ``key``."""
    return hmac.new(key, request_bytes(request), hashlib.sha256).digest()


def sign_request(keystore: Keystore, request: BreakerRequest) -> BreakerRequest:
    """``request`` with its tag, made with ``keystore``'s key of its operator (a session's keystore: the
    run's session key).

    :raises UnknownDeviceError: the keystore has no key for the operator.
    """
    key = keystore.key(operator_device(request.operator))
    return replace(request, auth_tag=request_tag(key, request))


class BreakerAuthority:
    """The meter's check of breaker requests, with the operators' keys of its keystore (``keys``:
    ``{operator name: key}``; None = no keystore, nothing is checked)."""

    def __init__(self, keys: Mapping[str, bytes] | None) -> None:
        self._keys = None if keys is None else dict(keys)
        self._last_sequence: dict[str, int] = {}

    @classmethod
    def for_keystore(cls, keystore: Keystore | None) -> "BreakerAuthority":
        if keystore is None:
            return cls(None)
        return cls({name: keystore.key(operator_device(name)) for name in operators_of(keystore)})

    @property
    def checks(self) -> bool:
        """Whether requests are checked (a keystore was given)."""
        return self._keys is not None

    @property
    def operators(self) -> tuple[str, ...]:
        return tuple(sorted(self._keys or ()))

    def refusal(self, request: BreakerRequest, now_s: float) -> str | None:
        """Why ``request`` is refused at the meter's time ``now_s``, or None (then its sequence is the
        operator's last); never raises for what a caller sent."""
        if self._keys is None:
            return None
        tag = _tag_bytes(request.auth_tag)
        if not tag:
            return "unauthenticated: no auth_tag"
        key = self._keys.get(request.operator)
        if key is None:
            known = ", ".join(self.operators) or "none"
            return f"unknown operator {request.operator!r} (operators of the keystore: {known})"
        try:
            expected = request_tag(key, request)
        except ValueError as exc:
            return f"invalid: {exc}"
        if len(tag) != TAG_BYTES or not hmac.compare_digest(expected, tag):
            return "forged: HMAC mismatch (another key, another run's session, or a changed field)"
        issue_s = int(request.issue_time_ns) / NS_PER_S
        if issue_s > now_s + REQUEST_FUTURE_S:
            return f"from the future: issued at {issue_s:.6g} s, the meter's time is {now_s:.6g} s"
        if now_s > issue_s + REQUEST_VALID_S:
            return f"expired: issued at {issue_s:.6g} s, valid for {REQUEST_VALID_S:g} s, now {now_s:.6g} s"
        last = self._last_sequence.get(request.operator)
        if last is not None and int(request.sequence) <= last:
            return f"replay: sequence {int(request.sequence)} is not above {request.operator}'s last, {last}"
        self._last_sequence[request.operator] = int(request.sequence)
        return None

