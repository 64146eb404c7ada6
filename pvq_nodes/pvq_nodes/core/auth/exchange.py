"""Tags of the distributed controller's agent messages (``pvq_msgs/AgentExchange``): HMAC-SHA256 with the
sending plant's monitoring key (:func:`~pvq_nodes.core.auth.telemetry.monitor_key`: the agent speaks for its
plant, as its telemetry does) over ``b"pvq-agent-v1"`` and, big-endian, ``uint32 bus, uint64 dispatch_id,
uint32 round, uint32 sequence, int64 stamp_sec, uint32 stamp_nanosec, float64 q_mvar, uint32 count`` and
``count`` triples ``(uint32 bus, float64 net_q_mvar, float64 net_p_mw)``. No ROS.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from typing import Any, Mapping, Sequence

from .telemetry import REASON_MISMATCH, REASON_NO_TAG, monitor_key
from .tags import TAG_BYTES, _double, _signed, _tag_bytes, _unsigned

__all__ = ["ExchangeSigner", "ExchangeVerifier", "exchange_bytes"]

_DOMAIN = b"pvq-agent-v1"
_HEAD = struct.Struct("!IQIIqIdI")
_ENTRY = struct.Struct("!Idd")


def exchange_bytes(*, bus: int, dispatch_id: int, round_index: int, sequence: int, stamp_sec: int,
                   stamp_nanosec: int, q_mvar: float, area_bus: Sequence[int], net_q_mvar: Sequence[float],
                   net_p_mw: Sequence[float]) -> bytes:
    """The canonical bytes of one agent message.

    :raises ValueError: a field that does not fit its type, or buses and values of different lengths.
    """
    if not len(area_bus) == len(net_q_mvar) == len(net_p_mw):
        raise ValueError(f"area_bus has {len(area_bus)} buses, net_q_mvar {len(net_q_mvar)} values, net_p_mw "
                         f"{len(net_p_mw)}")
    head = _HEAD.pack(_unsigned("bus", bus, 32), _unsigned("dispatch_id", dispatch_id, 64),
                      _unsigned("round", round_index, 32), _unsigned("sequence", sequence, 32),
                      _signed("stamp_sec", stamp_sec, 64), _unsigned("stamp_nanosec", stamp_nanosec, 32),
                      _double("q_mvar", q_mvar), _unsigned("count", len(area_bus), 32))
    entries = b"".join(_ENTRY.pack(_unsigned("area_bus", b, 32), _double("net_q_mvar", q), _double("net_p_mw", p))
                       for b, q, p in zip(area_bus, net_q_mvar, net_p_mw))
    return _DOMAIN + head + entries


class ExchangeSigner:
    """An agent's side: tags its messages with its plant's monitoring key (the run's session key of the plant)."""

    def __init__(self, device_key: bytes) -> None:
        self._key = monitor_key(device_key)

    def tag(self, **fields: Any) -> bytes:
        return hmac.new(self._key, exchange_bytes(**fields), hashlib.sha256).digest()


class ExchangeVerifier:
    """The receiving agent's side: was this message made by the peer plant's key holder, unchanged?

    :param device_keys: each peer's plant key, by peer bus.
    :param allow_untagged: ``require_auth: false``: an untagged message passes, a tagged one must verify.
    """

    def __init__(self, device_keys: Mapping[int, bytes], *, allow_untagged: bool = False) -> None:
        self._keys = {int(bus): monitor_key(key) for bus, key in device_keys.items()}
        self._allow_untagged = bool(allow_untagged)

    def check(self, tag: Any, **fields: Any) -> str | None:
        """``None`` when the message may be used, else the refusal reason (kind first, then a colon)."""
        key = self._keys.get(int(fields["bus"]))
        if key is None:
            return f"forged: no agent at bus {fields['bus']}"
        received = _tag_bytes(tag)
        if tag is None or (received is not None and len(received) == 0):
            return None if self._allow_untagged else REASON_NO_TAG
        if received is None or len(received) != TAG_BYTES:
            return f"forged: auth_tag is not {TAG_BYTES} bytes"
        try:
            message = exchange_bytes(**fields)
        except ValueError as exc:
            return f"forged: {exc}"
        if hmac.compare_digest(hmac.new(key, message, hashlib.sha256).digest(), received):
            return None
        return REASON_MISMATCH
