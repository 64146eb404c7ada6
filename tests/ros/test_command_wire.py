"""pvq_nodes.ros.command_wire: core commands and setpoints to and from their messages, and the tag across it.

The encoder's CDR bytes must deserialize (rclpy's own typesupport) to the message that command_msg builds, which
must give the core object back; a command signed as a core object must verify after the wire round trip, also
through rclpy's uint8[] conversion. No DDS participant is started.
"""

from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

import pvq_msgs.msg as pvq_msgs  # noqa: E402
from pvq_nodes.core.auth import CommandSigner, CommandVerifier, Keystore  # noqa: E402
from pvq_nodes.core.command_gate import Command, Setpoint  # noqa: E402
from pvq_nodes.ros import cdr  # noqa: E402
from pvq_nodes.ros.command_wire import (CommandEncoder, command_from_msg, command_msg, setpoint_from_msg,  # noqa: E402
                                        setpoint_msg)

pytestmark = pytest.mark.ros

NS = 1_000_000_000
KEYS = Keystore(path="mem", created="", keys={"inverter/bus3": bytes(range(32)), "substation": bytes(range(1, 33))})
COMMAND = Command(target_bus=3, q_mvar=-0.125, sequence=41, issue_time_ns=12 * NS + 7, valid_for_s=1.0,
                  dispatch_id=41, stamp_ns=12 * NS + 9, frame_id="dispatcher")
SETPOINT = Setpoint(v_pu=1.02, sequence=7, issue_time_ns=3 * NS + 250_000_000, valid_for_s=1.0, dispatch_id=7)


def test_a_command_survives_the_message_and_the_cdr_bytes():
    signed = CommandSigner(KEYS).sign_command(COMMAND)
    msg = command_msg(signed)
    assert (msg.issue_time.sec, msg.issue_time.nanosec, msg.header.stamp.nanosec) == (12, 7, 9)
    assert command_from_msg(msg) == signed
    encoded = CommandEncoder().encode(signed)
    assert isinstance(encoded, bytes)
    assert deserialize_message(encoded, pvq_msgs.ReactivePowerCommand) == msg
    assert command_from_msg(deserialize_message(serialize_message(msg), pvq_msgs.ReactivePowerCommand)) == signed
    assert command_from_msg(cdr.codec_for(pvq_msgs.ReactivePowerCommand).decode(encoded)) == signed


def test_the_encoder_reuses_one_record_per_bus_without_leaking_fields():
    encoder = CommandEncoder()
    signed = CommandSigner(KEYS).sign_command(COMMAND)
    encoder.encode(signed)
    unsigned = Command(target_bus=3, q_mvar=0.5, sequence=42, issue_time_ns=13 * NS, dispatch_id=42)
    back = deserialize_message(encoder.encode(unsigned), pvq_msgs.ReactivePowerCommand)
    assert command_from_msg(back) == unsigned and len(back.auth_tag) == 0 and back.header.frame_id == ""


def test_the_encoder_falls_back_to_messages_without_a_codec(monkeypatch):
    monkeypatch.setattr(cdr, "codec_for", lambda msg_type: None)
    encoder = CommandEncoder()
    assert not encoder.raw
    msg = encoder.encode(COMMAND)
    assert isinstance(msg, pvq_msgs.ReactivePowerCommand) and command_from_msg(msg) == COMMAND


def test_signed_core_objects_verify_after_the_wire():
    command = CommandSigner(KEYS).sign_command(COMMAND)
    received = command_from_msg(deserialize_message(CommandEncoder().encode(command), pvq_msgs.ReactivePowerCommand))
    verifier = CommandVerifier.for_device(KEYS, "inverter/bus3")
    assert verifier.check_command(received) is None
    changed = command_msg(command)
    changed.q_mvar = 0.4
    assert verifier.check_command(command_from_msg(changed)) == "forged: HMAC mismatch"

    setpoint = CommandSigner(KEYS).sign_setpoint(SETPOINT)
    msg = deserialize_message(serialize_message(setpoint_msg(setpoint)), pvq_msgs.VoltageSetpoint)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 250_000_000)
    assert setpoint_from_msg(msg) == setpoint
    substation = CommandVerifier.for_device(KEYS, "substation", kind="setpoint")
    assert substation.check_setpoint(setpoint_from_msg(msg)) is None
    msg.auth_tag = []
    assert substation.check_setpoint(setpoint_from_msg(msg)) == "unauthenticated: no auth_tag"


def test_a_negative_time_is_refused():
    with pytest.raises(ValueError, match="negative"):
        command_msg(Command(target_bus=3, q_mvar=0.0, sequence=1, issue_time_ns=-1))
    assert math.isnan(command_from_msg(command_msg(Command(3, math.nan, 1, 0))).q_mvar)
