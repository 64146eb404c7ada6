"""The authenticated time beacon: the scenario clock tags each sim time it gives, every node checks it.

``/clock`` (``rosgraph_msgs/Clock``) has no room for a tag and stays for ROS tools; beside it the clock sends
``pvq_msgs/TimeBeacon`` (time, sequence, tag), and with a keystore a pvq node takes its sim time only from beacons
that pass :class:`TimeBeaconGate`: tagged with the clock's key (the ``clock`` device of the keystore, in the
run's session), a sequence above the last one taken and a time not before it. So no writer without the key can
move a node's time, forward or back, and a copy of an old beacon is refused, as DNP3-SA counts time set among
its critical messages. Byte layout: docs/security.md ("Time beacon"). No ROS.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from typing import Any

from .keystore import CLOCK_DEVICE, _check_key
from .tags import TAG_BYTES, _signed, _tag_bytes, _unsigned

__all__ = ["CLOCK_DEVICE", "TIME_DOMAIN", "TimeBeaconGate", "TimeBeaconSigner", "beacon_bytes", "time_key"]

#: Derivation prefix of the beacon key, and the prefix of the canonical bytes.
TIME_DOMAIN = b"pvq-time-v1"
_STRUCT = struct.Struct("!QqI")


def time_key(device_key: bytes) -> bytes:
    """The key beacons are tagged with: ``HMAC-SHA256(clock device key, TIME_DOMAIN)``."""
    return hmac.new(_check_key(device_key), TIME_DOMAIN, hashlib.sha256).digest()


def beacon_bytes(*, sequence: int, sec: int, nanosec: int) -> bytes:
    """The canonical bytes of a beacon: ``TIME_DOMAIN | sequence u64 | sec i64 | nanosec u32``, big-endian
    (31 bytes).

    :raises ValueError: a field that is not an integer of its width.
    """
    return TIME_DOMAIN + _STRUCT.pack(_unsigned("sequence", sequence, 64), _signed("sec", sec, 64),
                                      _unsigned("nanosec", nanosec, 32))


class TimeBeaconSigner:
    """The clock's side: the tag of each beacon, with the beacon key of ``device_key``."""

    def __init__(self, device_key: bytes) -> None:
        self._key = time_key(device_key)

    def tag(self, *, sequence: int, sec: int, nanosec: int) -> bytes:
        return hmac.new(self._key, beacon_bytes(sequence=sequence, sec=sec, nanosec=nanosec),
                        hashlib.sha256).digest()


class TimeBeaconGate:
    """A node's side: which beacons may set its time. Remembers the last one taken.

    :meth:`check` returns None for a beacon to take (and takes it), else the refusal reason, which starts with
    its kind: ``unauthenticated``, ``forged``, ``replayed`` (a sequence not above the last taken) or
    ``backwards`` (a time before the last taken).
    """

    def __init__(self, device_key: bytes) -> None:
        self._key = time_key(device_key)
        self.last_sequence: int | None = None
        self.last_ns: int | None = None
        self.taken = 0
        self.refused = 0

    def check(self, tag: Any, *, sequence: int, sec: int, nanosec: int) -> str | None:
        reason = self._reason(tag, sequence, sec, nanosec)
        if reason is None:
            self.last_sequence, self.last_ns = int(sequence), int(sec) * 1_000_000_000 + int(nanosec)
            self.taken += 1
        else:
            self.refused += 1
        return reason

    def _reason(self, raw: Any, sequence: int, sec: int, nanosec: int) -> str | None:
        received = _tag_bytes(raw)
        if raw is None or (received is not None and len(received) == 0):
            return "unauthenticated: no auth_tag"
        if received is None or len(received) != TAG_BYTES:
            return "forged: auth_tag is not a 32-byte string"
        try:
            message = beacon_bytes(sequence=sequence, sec=sec, nanosec=nanosec)
        except ValueError as exc:
            return f"forged: {exc}"
        if not hmac.compare_digest(hmac.new(self._key, message, hashlib.sha256).digest(), received):
            return "forged: HMAC mismatch (or signed for another run/session)"
        if self.last_sequence is not None and int(sequence) <= self.last_sequence:
            return f"replayed: sequence {int(sequence)} not above the last taken, {self.last_sequence}"
        t_ns = int(sec) * 1_000_000_000 + int(nanosec)
        if self.last_ns is not None and t_ns < self.last_ns:
            return (f"backwards: t = {t_ns / 1e9:.6f} s before the last taken, "
                    f"{self.last_ns / 1e9:.6f} s")
        return None
