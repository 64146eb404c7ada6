"""Authenticated telemetry: a device tags each sample it sends, the dispatcher verifies it (IEC 62351-style
measurement authentication).

A sample's tag is HMAC-SHA256 over its canonical bytes (a domain prefix, then the fields the dispatcher decides
from, big-endian, one quiet NaN) with the device's *monitoring* key: ``HMAC-SHA256(device key, MONITOR_DOMAIN)``,
so that the monitoring direction has a key of its own beside the control direction's, as DNP3-SA keeps them
apart. The device key is the session key of the run (:meth:`Keystore.for_session`), so tags of another run fail.
Freshness (replayed, out-of-order and future-stamped samples) is the input book's
(:class:`pvq_nodes.core.dispatch_inputs.InputBook`). Byte layout: docs/security.md. No ROS.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from typing import Any, Mapping

from .keystore import Keystore, _check_key, inverter_device, meter_device
from .tags import TAG_BYTES, _double, _signed, _tag_bytes, _unsigned

__all__ = ["INVERTER_SAMPLE_FIELDS", "METER_SAMPLE_FIELDS", "MONITOR_DOMAIN", "TelemetrySigner",
           "TelemetryVerifier", "inverter_sample_bytes", "meter_sample_bytes", "monitor_key"]

#: Derivation prefix of a device's monitoring key (:func:`monitor_key`).
MONITOR_DOMAIN = b"pvq-monitor-v1"
_INVERTER_DOMAIN = b"pvq-tlm-inv-v1"
_METER_DOMAIN = b"pvq-tlm-met-v1"
_INVERTER_STRUCT = struct.Struct("!IQqIddddB")
_METER_STRUCT = struct.Struct("!IQqIdd")

#: Fields of an inverter sample that its tag covers, as :func:`inverter_sample_bytes` takes them.
INVERTER_SAMPLE_FIELDS = ("bus", "sequence", "stamp_sec", "stamp_nanosec", "p_mw", "q_mvar", "v_pu",
                          "s_rating_mva", "control_mode")
#: Fields of a meter sample that its tag covers.
METER_SAMPLE_FIELDS = ("bus", "sequence", "stamp_sec", "stamp_nanosec", "p_mw", "q_mvar")

#: Refusal reasons of :class:`TelemetryVerifier`; each starts with its kind and a colon.
REASON_NO_TAG = "unauthenticated: no auth_tag"
REASON_MISMATCH = "forged: HMAC mismatch"


def monitor_key(device_key: bytes) -> bytes:
    """The key a device tags its telemetry with: ``HMAC-SHA256(device_key, MONITOR_DOMAIN)``."""
    return hmac.new(_check_key(device_key), MONITOR_DOMAIN, hashlib.sha256).digest()


def inverter_sample_bytes(*, bus: int, sequence: int, stamp_sec: int, stamp_nanosec: int, p_mw: float,
                          q_mvar: float, v_pu: float, s_rating_mva: float, control_mode: int) -> bytes:
    """The canonical bytes of an inverter sample.

    :raises ValueError: a field that is not a number of its type or does not fit its width.
    """
    return _INVERTER_DOMAIN + _INVERTER_STRUCT.pack(
        _unsigned("bus", bus, 32), _unsigned("sequence", sequence, 64), _signed("stamp_sec", stamp_sec, 64),
        _unsigned("stamp_nanosec", stamp_nanosec, 32), _double("p_mw", p_mw), _double("q_mvar", q_mvar),
        _double("v_pu", v_pu), _double("s_rating_mva", s_rating_mva), _unsigned("control_mode", control_mode, 8))


def meter_sample_bytes(*, bus: int, sequence: int, stamp_sec: int, stamp_nanosec: int, p_mw: float,
                       q_mvar: float) -> bytes:
    """The canonical bytes of a load-meter sample.

    :raises ValueError: a field that is not a number of its type or does not fit its width.
    """
    return _METER_DOMAIN + _METER_STRUCT.pack(
        _unsigned("bus", bus, 32), _unsigned("sequence", sequence, 64), _signed("stamp_sec", stamp_sec, 64),
        _unsigned("stamp_nanosec", stamp_nanosec, 32), _double("p_mw", p_mw), _double("q_mvar", q_mvar))


class TelemetrySigner:
    """A device's side: the tags of its own samples, with its monitoring key.

    :param device_key: the device's key as the keystore of the run gives it (:meth:`Keystore.key`).
    """

    def __init__(self, device_key: bytes) -> None:
        self._key = monitor_key(device_key)

    def inverter_tag(self, **fields: Any) -> bytes:
        """The tag of an inverter sample (the :data:`INVERTER_SAMPLE_FIELDS` as keywords)."""
        return hmac.new(self._key, inverter_sample_bytes(**fields), hashlib.sha256).digest()

    def meter_tag(self, **fields: Any) -> bytes:
        """The tag of a load-meter sample (the :data:`METER_SAMPLE_FIELDS` as keywords)."""
        return hmac.new(self._key, meter_sample_bytes(**fields), hashlib.sha256).digest()


class TelemetryVerifier:
    """The dispatcher's side: was this sample made by the holder of the device's key, unchanged?

    :param device_keys: each telemetry source's device key, by device name (``inverter/bus<N>``,
        ``meter/bus<N>``).
    :param allow_untagged: transition mode (``require_auth: false``): an untagged sample passes, a tagged one
        must verify.
    """

    def __init__(self, device_keys: Mapping[str, bytes], *, allow_untagged: bool = False) -> None:
        self._keys = {device: monitor_key(key) for device, key in device_keys.items()}
        self._allow_untagged = bool(allow_untagged)

    @classmethod
    def for_sources(cls, keystore: Keystore, plant_buses: Any, load_buses: Any, *,
                    allow_untagged: bool = False) -> "TelemetryVerifier":
        """The verifier of every plant's and monitored load's telemetry with the keys of ``keystore``.

        :raises UnknownDeviceError: the keystore has no key for one of them.
        """
        devices = [inverter_device(b) for b in plant_buses] + [meter_device(b) for b in load_buses]
        return cls({device: keystore.key(device) for device in devices}, allow_untagged=allow_untagged)

    @property
    def required(self) -> bool:
        """True when every sample must carry a valid tag (not the transition mode)."""
        return not self._allow_untagged

    def check_inverter(self, device: str, tag: Any, **fields: Any) -> str | None:
        """``None`` when the inverter sample may be booked, else the refusal reason."""
        return self._check(device, tag, inverter_sample_bytes, fields)

    def check_meter(self, device: str, tag: Any, **fields: Any) -> str | None:
        """``None`` when the meter sample may be booked, else the refusal reason."""
        return self._check(device, tag, meter_sample_bytes, fields)

    def _check(self, device: str, raw: Any, canonical: Any, fields: Mapping[str, Any]) -> str | None:
        key = self._keys[device]
        received = _tag_bytes(raw)
        if raw is None or (received is not None and len(received) == 0):
            return None if self._allow_untagged else REASON_NO_TAG
        if received is None:
            return f"forged: auth_tag is not a byte string ({type(raw).__name__})"
        if len(received) != TAG_BYTES:
            return f"forged: auth_tag is {len(received)} bytes, expected {TAG_BYTES}"
        try:
            message = canonical(**fields)
        except ValueError as exc:          # a value no device could have signed
            return f"forged: {exc}"
        if hmac.compare_digest(hmac.new(key, message, hashlib.sha256).digest(), received):
            return None
        return REASON_MISMATCH
