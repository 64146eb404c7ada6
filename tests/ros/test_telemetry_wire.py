"""pvq_nodes.ros.telemetry_wire: a device's telemetry as CDR bytes from one reused record, and its tag.

The encoder's bytes must deserialize (rclpy's own typesupport) to the message the fill functions build on a new
message; a record reused for the next sample must carry none of the last one's fields (an unsigned sample after
a signed one has no tag); a signed sample must verify after the wire round trip. No DDS participant is started.
"""

from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

import pvq_msgs.msg as pvq_msgs  # noqa: E402
from pvq_nodes.core.auth import Keystore  # noqa: E402
from pvq_nodes.core.auth.telemetry import TelemetrySigner, TelemetryVerifier  # noqa: E402
from pvq_nodes.ros.convert import inverter_telemetry_msg, load_meter_msg  # noqa: E402
from pvq_nodes.ros.telemetry_wire import (TelemetryEncoder, check_inverter_msg, check_meter_msg,  # noqa: E402
                                          sign_inverter_msg, sign_meter_msg)

pytestmark = pytest.mark.ros

KEYS = Keystore(path="mem", created="", keys={"inverter/bus3": bytes(range(32)), "meter/bus6": bytes(range(2, 34))})


def _inverter(k: int, into: object = None) -> object:
    return inverter_telemetry_msg(
        stamp=Time(sec=10 + k, nanosec=250_000_000), frame_id="inverter_bus3", sequence=k, bus=3, p_mw=0.4 + k,
        q_mvar=-0.1 * k, q_cmd_mvar=0.05, s_rating_mva=0.5, q_available_mvar=0.3, v_pu=1.01, irradiance_w_m2=math.nan,
        temperature_c=25.0 + k, control_mode=k % 3, command_age_s=0.5, link_state=k % 2, commands_rejected=k,
        commands_clipped=2 * k, last_rejection="stale" * (k % 2), q_cmd_received_mvar=math.nan if k else 0.1,
        command_latency_ms=1.5 * k, into=into)


def _meter(k: int, names: list[str], into: object = None) -> object:
    return load_meter_msg(stamp=Time(sec=k, nanosec=7), sequence=k, bus=6, p_mw=3.0 - k, q_mvar=1.2, v_pu=0.98,
                          breaker_names=names, breaker_closed=[bool((i + k) % 2) for i in range(len(names))],
                          into=into)


def _fields(msg: object) -> dict[str, object]:
    """Every field of ``msg``, nested messages as dicts, sequences as lists and NaN as the string 'nan' (a
    message's == says NaN != NaN)."""
    out: dict[str, object] = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            value = _fields(value)
        elif isinstance(value, float) and math.isnan(value):
            value = "nan"
        elif not isinstance(value, (str, int, float)):
            value = list(value)
        out[name] = value
    return out


def _same(a: object, b: object) -> bool:
    return _fields(a) == _fields(b)


def test_inverter_telemetry_bytes_are_the_message_and_a_reused_record_keeps_nothing_of_the_last():
    encoder = TelemetryEncoder(pvq_msgs.InverterTelemetry)
    signer = TelemetrySigner(KEYS.key("inverter/bus3"))
    signed = encoder.encode(sign_inverter_msg(signer, _inverter(1, into=encoder.blank())))
    assert isinstance(signed, bytes)
    expected = sign_inverter_msg(signer, _inverter(1))
    received = deserialize_message(signed, pvq_msgs.InverterTelemetry)
    assert _same(received, expected)
    assert check_inverter_msg(TelemetryVerifier(KEYS.keys), "inverter/bus3", received) is None
    unsigned = deserialize_message(encoder.encode(_inverter(2, into=encoder.blank())), pvq_msgs.InverterTelemetry)
    assert _same(unsigned, _inverter(2)) and len(unsigned.auth_tag) == 0
    assert unsigned.header.stamp.sec == 12 and unsigned.sequence == 2 and unsigned.last_rejection == ""


def test_meter_telemetry_bytes_are_the_message_with_breakers_and_without_them():
    encoder = TelemetryEncoder(pvq_msgs.LoadMeterTelemetry)
    signer = TelemetrySigner(KEYS.key("meter/bus6"))
    with_breakers = encoder.encode(sign_meter_msg(signer, _meter(1, ["load_a", "cap"], into=encoder.blank())))
    received = deserialize_message(with_breakers, pvq_msgs.LoadMeterTelemetry)
    assert _same(received, sign_meter_msg(signer, _meter(1, ["load_a", "cap"])))
    assert list(received.breaker_closed) == [True, False]
    assert check_meter_msg(TelemetryVerifier(KEYS.keys), "meter/bus6", received) is None
    tampered = deserialize_message(with_breakers, pvq_msgs.LoadMeterTelemetry)
    tampered.p_mw += 0.5
    assert check_meter_msg(TelemetryVerifier(KEYS.keys), "meter/bus6", tampered) is not None
    bare = deserialize_message(encoder.encode(_meter(2, [], into=encoder.blank())), pvq_msgs.LoadMeterTelemetry)
    assert _same(bare, _meter(2, [])) and list(bare.breaker_names) == [] and len(bare.auth_tag) == 0
