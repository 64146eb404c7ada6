"""pvq_nodes.ros.cdr against rclpy's own serializer (rmw_fastrtps' typesupport, the one DDS uses).

Every pvq message type, with every field set to random values (strings of every length modulo 8, so that
each alignment after them is met; empty and full sequences), is serialized by rclpy and decoded by the
codec, and encoded by the codec and deserialized by rclpy: both must give the message's values back. Bad
bytes and bad values must raise CdrError naming the field. No DDS participant is started.
"""

from __future__ import annotations

import array
import math
import random

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

import pvq_msgs.msg as pvq_msgs  # noqa: E402
from pvq_nodes.ros.cdr import CdrError, CdrUnsupported, MessageCodec, Record, codec_for  # noqa: E402

pytestmark = pytest.mark.ros

MESSAGE_TYPES = [pvq_msgs.InverterTelemetry, pvq_msgs.LoadMeterTelemetry, pvq_msgs.ReactivePowerCommand,
                 pvq_msgs.VoltageSetpoint, pvq_msgs.FeederState, pvq_msgs.DispatcherStatus, pvq_msgs.LinkState,
                 pvq_msgs.SecurityEvent]

_INT_RANGES = {"uint8": (0, 255), "int8": (-128, 127), "uint16": (0, 65535), "int16": (-32768, 32767),
               "uint32": (0, 2 ** 32 - 1), "int32": (-2 ** 31, 2 ** 31 - 1), "uint64": (0, 2 ** 64 - 1),
               "int64": (-2 ** 63, 2 ** 63 - 1), "octet": (0, 255), "char": (0, 255)}


def _random_value(kind: str, rng: random.Random, nested: type | None) -> object:
    if kind in _INT_RANGES:
        low, high = _INT_RANGES[kind]
        return rng.choice([low, high, rng.randint(low, high)])
    if kind == "double":
        return rng.choice([rng.uniform(-1e6, 1e6), 0.0, -0.0, math.inf, 1e-300])
    if kind == "float":
        return float(rng.randint(-1000, 1000)) / 8      # exact in float32
    if kind == "boolean":
        return rng.random() < 0.5
    if kind == "string":
        return "".join(rng.choice("abcxyz _:-é") for _ in range(rng.randint(0, 17)))
    if kind.startswith("sequence<"):
        element = kind[len("sequence<"):-1]
        count = rng.choice([0, 1, rng.randint(2, 9)])
        return [_random_value(element, rng, None) for _ in range(count)]
    assert nested is not None, kind
    return _fill(nested(), rng)


def _fill(msg: object, rng: random.Random) -> object:
    """``msg`` with every field set to a random value of its type."""
    for name, kind in msg.get_fields_and_field_types().items():
        nested = type(getattr(msg, name)) if "/" in kind else None
        setattr(msg, name, _random_value(kind, rng, nested))
    return msg


def _leaves(msg: object) -> dict[str, object]:
    """Every field of a message or a record by dotted path (sequences as lists)."""
    out: dict[str, object] = {}
    for name, kind in type(msg).get_fields_and_field_types().items() if not isinstance(msg, Record) else \
            ((n, None) for n in msg._fields):
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types") or isinstance(value, Record):
            out.update({f"{name}.{k}": v for k, v in _leaves(value).items()})
        else:
            out[name] = list(value) if isinstance(value, (list, array.array, bytes)) else value
    return out


def _same(a: dict[str, object], b: dict[str, object]) -> bool:
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_the_codec_reads_and_writes_what_rclpy_does(msg_type):
    codec = MessageCodec(msg_type)
    rng = random.Random(msg_type.__name__)
    for _ in range(150):
        msg = _fill(msg_type(), rng)
        wire = serialize_message(msg)
        record = codec.decode(wire)
        assert _same(_leaves(record), _leaves(msg)), (msg, record)
        back = deserialize_message(codec.encode(record), msg_type)
        assert _same(_leaves(back), _leaves(msg)), (msg, back)
        # a real message encodes the same as its record
        assert deserialize_message(codec.encode(msg), msg_type) == back


def test_a_new_record_holds_the_message_defaults():
    for msg_type in MESSAGE_TYPES:
        codec = codec_for(msg_type)
        assert codec is not None
        assert _same(_leaves(codec.new()), _leaves(msg_type()))
        assert deserialize_message(codec.encode(codec.new()), msg_type) == msg_type()


def test_nan_and_records_compare_like_messages():
    codec = MessageCodec(pvq_msgs.InverterTelemetry)
    msg = pvq_msgs.InverterTelemetry(q_cmd_received_mvar=math.nan, last_rejection="stale")
    record = codec.decode(serialize_message(msg))
    assert math.isnan(record.q_cmd_received_mvar) and record.last_rejection == "stale"
    assert record.header.stamp.sec == 0 and record.header == codec.decode(serialize_message(msg)).header
    assert "last_rejection='stale'" in repr(record)


def test_bytes_that_are_not_the_message_raise_cdr_error_naming_the_type():
    codec = MessageCodec(pvq_msgs.InverterTelemetry)
    wire = serialize_message(_fill(pvq_msgs.InverterTelemetry(), random.Random(1)))
    with pytest.raises(CdrError, match="InverterTelemetry.*bytes do not hold"):
        codec.decode(wire[:40])
    with pytest.raises(CdrError, match="encapsulation"):
        codec.decode(b"\x00\x00\x00\x00" + wire[4:])        # big endian: not what rmw_fastrtps writes
    meter = MessageCodec(pvq_msgs.LoadMeterTelemetry)
    broken = bytearray(serialize_message(pvq_msgs.LoadMeterTelemetry(breaker_names=["a"])))
    broken[-12] = 0xFF                                       # a huge sequence count
    with pytest.raises(CdrError):
        meter.decode(bytes(broken))


def test_a_value_that_does_not_fit_its_field_raises_cdr_error_naming_it():
    codec = MessageCodec(pvq_msgs.ReactivePowerCommand)
    record = codec.new()
    record.target_bus = -1
    with pytest.raises(CdrError, match=r"ReactivePowerCommand\.target_bus: -1"):
        codec.encode(record)
    record.target_bus = 3
    record.header.frame_id = 7
    with pytest.raises(CdrError, match=r"header\.frame_id"):
        codec.encode(record)
    record.header.frame_id = "ok"
    record.auth_tag = [1, 300]
    with pytest.raises(CdrError, match="auth_tag"):
        codec.encode(record)
    with pytest.raises(CdrError, match="lacks a field"):
        codec.encode(object())


@pytest.mark.parametrize("kind", ["wstring", "string<8>", "sequence<uint8, 32>", "uint8[4]", "sequence<wstring>"])
def test_types_outside_the_compiled_kinds_are_refused_when_built(kind):
    odd = type("Odd", (), {"__module__": "demo.msg",
                           "get_fields_and_field_types": classmethod(lambda cls: {"x": "uint8", "field": kind})})
    with pytest.raises(CdrUnsupported, match="field"):
        MessageCodec(odd)
    assert codec_for(odd) is None
