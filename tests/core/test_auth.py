"""Authenticated commands: canonical bytes, HMAC tags, the receiver's verifier, and the keystore file."""

from __future__ import annotations

import array
import hashlib
import hmac
import json
import math
import os
import pickle
import stat
import struct
from pathlib import Path

import pytest

from pvq_nodes.core import auth
from pvq_nodes.core.auth import (CommandSigner, CommandVerifier, Keystore, KeystoreError, UnknownDeviceError,
                                 command_bytes, command_fields, command_tag, create_keystore, device_names,
                                 load_keystore, setpoint_bytes, setpoint_fields, setpoint_tag,
                                 verify_command, verify_setpoint)
from pvq_nodes.core.command_gate import Command, Setpoint

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))

QCMD = dict(target_bus=3, q_mvar=-0.125, sequence=41, issue_sec=1_700_000_000, issue_nanosec=250_000_000,
            valid_for_s=1.0, dispatch_id=41)
VSET = dict(v_pu=1.02, sequence=7, issue_sec=12, issue_nanosec=500, valid_for_s=1.0, dispatch_id=7)

# A different value for each field, of the same type, that still packs.
QCMD_CHANGES = dict(target_bus=5, q_mvar=-0.12500000000000003, sequence=42, issue_sec=1_700_000_001,
                    issue_nanosec=250_000_001, valid_for_s=1.5, dispatch_id=40)
VSET_CHANGES = dict(v_pu=1.0200000000000002, sequence=8, issue_sec=13, issue_nanosec=501, valid_for_s=0.0,
                    dispatch_id=6)


# ================================================================================================
# canonical bytes
# ================================================================================================
def test_command_bytes_follow_the_documented_layout():
    expected = (b"pvq-qcmd-v1" + struct.pack(">I", 3) + struct.pack(">d", -0.125) + struct.pack(">Q", 41)
                + struct.pack(">q", 1_700_000_000) + struct.pack(">I", 250_000_000) + struct.pack(">d", 1.0)
                + struct.pack(">Q", 41))
    assert command_bytes(**QCMD) == expected
    assert len(expected) == 59


def test_setpoint_bytes_follow_the_documented_layout():
    expected = (b"pvq-vset-v1" + struct.pack(">d", 1.02) + struct.pack(">Q", 7) + struct.pack(">q", 12)
                + struct.pack(">I", 500) + struct.pack(">d", 1.0) + struct.pack(">Q", 7))
    assert setpoint_bytes(**VSET) == expected
    assert len(expected) == 55


def test_tag_is_hmac_sha256_of_the_canonical_bytes():
    """Independent oracle: the standard library's HMAC over the bytes built by hand above."""
    assert command_tag(KEY, **QCMD) == hmac.new(KEY, command_bytes(**QCMD), hashlib.sha256).digest()
    assert setpoint_tag(KEY, **VSET) == hmac.new(KEY, setpoint_bytes(**VSET), hashlib.sha256).digest()
    assert len(command_tag(KEY, **QCMD)) == auth.TAG_BYTES == 32


@pytest.mark.parametrize("name, value, fragment", [
    ("target_bus", -1, "unsigned 32-bit"),
    ("target_bus", 2 ** 32, "unsigned 32-bit"),
    ("sequence", -1, "unsigned 64-bit"),
    ("sequence", 2 ** 64, "unsigned 64-bit"),
    ("issue_sec", 2 ** 63, "signed 64-bit"),
    ("issue_nanosec", 2 ** 32, "unsigned 32-bit"),
    ("dispatch_id", 1.0, "must be an integer"),
    ("sequence", "1", "must be an integer"),
    ("q_mvar", "0.1", "must be a number"),
    ("valid_for_s", None, "must be a number"),
])
def test_fields_that_cannot_be_packed_are_named(name, value, fragment):
    with pytest.raises(ValueError, match=fragment) as info:
        command_tag(KEY, **(QCMD | {name: value}))
    assert name in str(info.value)
    # and a receiver never accepts them (nobody could have signed them)
    assert verify_command(KEY, command_tag(KEY, **QCMD), **(QCMD | {name: value})) is False


def test_domain_prefix_keeps_a_qcmd_tag_from_verifying_as_a_setpoint():
    # the same numbers in both layouts where they overlap
    same = dict(sequence=1, issue_sec=2, issue_nanosec=3, valid_for_s=4.0, dispatch_id=5)
    q_tag = command_tag(KEY, target_bus=0, q_mvar=1.0, **same)
    assert not verify_setpoint(KEY, q_tag, v_pu=1.0, **same)
    assert command_bytes(target_bus=0, q_mvar=1.0, **same)[11:] != setpoint_bytes(v_pu=1.0, **same)[11:]


# ================================================================================================
# tags: round trip, every single change refused
# ================================================================================================
def test_round_trip():
    assert verify_command(KEY, command_tag(KEY, **QCMD), **QCMD)
    assert verify_setpoint(KEY, setpoint_tag(KEY, **VSET), **VSET)


@pytest.mark.parametrize("name", auth.COMMAND_FIELDS)
def test_any_single_command_field_change_fails(name):
    tag = command_tag(KEY, **QCMD)
    changed = QCMD | {name: QCMD_CHANGES[name]}
    assert changed != QCMD
    assert not verify_command(KEY, tag, **changed)
    assert verify_command(KEY, command_tag(KEY, **changed), **changed)


@pytest.mark.parametrize("name", auth.SETPOINT_FIELDS)
def test_any_single_setpoint_field_change_fails(name):
    tag = setpoint_tag(KEY, **VSET)
    changed = VSET | {name: VSET_CHANGES[name]}
    assert not verify_setpoint(KEY, tag, **changed)


def test_every_single_bit_flip_of_the_tag_fails():
    tag = command_tag(KEY, **QCMD)
    for bit in range(8 * len(tag)):
        flipped = bytearray(tag)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert not verify_command(KEY, bytes(flipped), **QCMD), bit


def test_wrong_key_fails():
    assert not verify_command(OTHER_KEY, command_tag(KEY, **QCMD), **QCMD)
    assert not verify_setpoint(OTHER_KEY, setpoint_tag(KEY, **VSET), **VSET)


@pytest.mark.parametrize("tag", [b"", b"\x00", "truncated", "extended", None, 7, "text", [300] * 32])
def test_truncated_extended_or_non_byte_tags_fail(tag):
    good = command_tag(KEY, **QCMD)
    if tag == "truncated":
        tag = good[:-1]
    elif tag == "extended":
        tag = good + b"\x00"
    assert verify_command(KEY, tag, **QCMD) is False


def test_tag_as_ros_delivers_it():
    """rclpy gives ``uint8[]`` as ``array.array('B')`` (or a list of ints); both verify."""
    tag = command_tag(KEY, **QCMD)
    assert verify_command(KEY, array.array("B", tag), **QCMD)
    assert verify_command(KEY, list(tag), **QCMD)
    assert verify_command(KEY, bytearray(tag), **QCMD)


def test_nan_packs_as_one_canonical_nan_and_never_equals_a_number():
    nan_fields = QCMD | {"q_mvar": math.nan}
    tag = command_tag(KEY, **nan_fields)
    assert command_bytes(**nan_fields)[15:23] == bytes.fromhex("7ff8000000000000")
    other_nans = [-math.nan, struct.unpack(">d", bytes.fromhex("7ff0000000000001"))[0],
                  struct.unpack(">d", bytes.fromhex("fff8000000000abc"))[0]]
    for other in other_nans:
        assert math.isnan(other)
        assert verify_command(KEY, tag, **(QCMD | {"q_mvar": other}))
    for number in (0.0, -0.0, 1.0, math.inf, -math.inf, 1.7976931348623157e308, 5e-324):
        assert not verify_command(KEY, tag, **(QCMD | {"q_mvar": number})), number
    # and a number's tag never verifies a NaN
    assert not verify_command(KEY, command_tag(KEY, **QCMD), **nan_fields)


def test_negative_zero_is_a_different_value():
    zero = QCMD | {"q_mvar": 0.0}
    assert not verify_command(KEY, command_tag(KEY, **zero), **(QCMD | {"q_mvar": -0.0}))


def test_keys_shorter_than_32_bytes_or_not_bytes_are_refused():
    with pytest.raises(ValueError, match="at least 32"):
        command_tag(KEY[:31], **QCMD)
    with pytest.raises(TypeError, match="bytes"):
        command_tag(KEY.hex(), **QCMD)
    with pytest.raises(ValueError, match="at least 32"):
        CommandVerifier(b"short")


# ================================================================================================
# the receiver's hook
# ================================================================================================
def _command(tag=b"", **changes):
    """The core Command of QCMD (with ``changes``) carrying ``tag``."""
    f = QCMD | changes
    return Command(target_bus=f["target_bus"], q_mvar=f["q_mvar"], sequence=f["sequence"],
                   issue_time_ns=f["issue_sec"] * 1_000_000_000 + f["issue_nanosec"], valid_for_s=f["valid_for_s"],
                   dispatch_id=f["dispatch_id"], auth_tag=tag)


def _setpoint(tag=b"", **changes):
    f = VSET | changes
    return Setpoint(v_pu=f["v_pu"], sequence=f["sequence"],
                    issue_time_ns=f["issue_sec"] * 1_000_000_000 + f["issue_nanosec"], valid_for_s=f["valid_for_s"],
                    dispatch_id=f["dispatch_id"], auth_tag=tag)


def test_core_objects_give_the_canonical_fields():
    assert command_fields(_command()) == QCMD
    assert setpoint_fields(_setpoint()) == VSET


def test_verifier_accepts_authentic_and_names_each_refusal():
    verifier = CommandVerifier(KEY)
    assert verifier.required and verifier.kind == "qcmd"
    tag = command_tag(KEY, **QCMD)
    assert verifier.check_command(_command(tag)) is None
    assert verifier.check_command(_command(array.array("B", tag))) is None       # a uint8[] as rclpy gives it
    assert verifier.check_command(_command()) == "unauthenticated: no auth_tag"
    assert verifier.check_command(_command(tag, q_mvar=0.4)) == "forged: HMAC mismatch"
    assert verifier.check_command(_command(command_tag(OTHER_KEY, **QCMD))) == "forged: HMAC mismatch"
    assert verifier.check_command(_command(tag[:16])) == "forged: auth_tag is 16 bytes, expected 32"
    assert verifier.check_command(_command("x" * 32)).startswith("forged: auth_tag is not a byte string")
    for reason in (auth.REASON_NO_TAG, auth.REASON_MISMATCH):
        assert reason.split(":")[0] in ("unauthenticated", "forged")


def test_verifier_without_key_requires_nothing():
    verifier = CommandVerifier(None)
    assert not verifier.required
    assert verifier.check_command(_command()) is None
    assert verifier.check_command(_command(b"\x00" * 5)) is None


def test_verifier_passes_replays_through_to_the_gate():
    """Authenticity only: a replayed authentic command passes here (the CommandGate refuses it)."""
    verifier = CommandVerifier(KEY)
    command = _command(command_tag(KEY, **QCMD))
    assert verifier.check_command(command) is None and verifier.check_command(command) is None


def test_verifier_of_setpoints():
    verifier = CommandVerifier(KEY, kind="setpoint")
    tag = setpoint_tag(KEY, **VSET)
    assert verifier.check_setpoint(_setpoint(tag)) is None
    assert verifier.check_setpoint(_setpoint(tag, v_pu=1.05)) == "forged: HMAC mismatch"
    with pytest.raises(ValueError, match="kind"):
        CommandVerifier(KEY, kind="breaker")


def test_a_verifier_checks_only_its_kind():
    with pytest.raises(TypeError, match="setpoints"):
        CommandVerifier(KEY, kind="setpoint").check_command(_command())
    with pytest.raises(TypeError, match="commands"):
        CommandVerifier(KEY).check_setpoint(_setpoint())


# ================================================================================================
# keystore
# ================================================================================================
DEVICES = ["inverter/bus3", "inverter/bus5", "substation"]


def test_device_names():
    assert device_names([3, 5]) == DEVICES + ["clock"]
    assert device_names([3], [4]) == ["inverter/bus3", "meter/bus4", "substation", "clock"]
    assert auth.inverter_device(12) == "inverter/bus12"


def test_create_and_load_round_trip(tmp_path):
    path = tmp_path / "k.json"
    made = create_keystore(path, DEVICES)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    doc = json.loads(path.read_text())
    assert set(doc) == {"format", "version", "algorithm", "created", "devices"}
    assert (doc["format"], doc["version"], doc["algorithm"]) == ("pvq-keystore", 1, "HMAC-SHA256")
    assert list(doc["devices"]) == DEVICES
    assert all(len(v) == 64 and int(v, 16) >= 0 for v in doc["devices"].values())
    loaded = load_keystore(path)
    assert loaded.devices == tuple(sorted(DEVICES))
    for device in DEVICES:
        assert loaded.key(device) == made.key(device) == bytes.fromhex(doc["devices"][device])
        assert loaded.fingerprint(device) == hashlib.sha256(loaded.key(device)).hexdigest()[:16]
    assert len({loaded.key(d) for d in DEVICES}) == 3           # independent random keys
    assert doc["devices"]["substation"] not in repr(loaded) and "keys" not in repr(loaded)
    assert not [p for p in tmp_path.iterdir() if p.name != "k.json"]   # no temporary file left


def test_create_is_not_affected_by_a_permissive_umask(tmp_path):
    old = os.umask(0)
    try:
        create_keystore(tmp_path / "k.json", DEVICES)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "k.json").stat().st_mode) == 0o600


def test_create_refuses_to_overwrite_unless_asked(tmp_path):
    path = tmp_path / "k.json"
    first = create_keystore(path, DEVICES)
    before = path.read_bytes()
    with pytest.raises(KeystoreError, match="already exists") as info:
        create_keystore(path, DEVICES)
    assert info.value.path == str(path)
    assert path.read_bytes() == before
    second = create_keystore(path, DEVICES, overwrite=True)
    assert second.key("substation") != first.key("substation")
    assert load_keystore(path).key("substation") == second.key("substation")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("names, fragment", [
    ([], "no devices"),
    (["inverter/bus3", "inverter/bus3"], "given twice"),
    (["bad name"], "bad device name"),
    ([""], "bad device name"),
    ([3], "bad device name"),
])
def test_create_rejects_bad_device_lists(tmp_path, names, fragment):
    with pytest.raises(KeystoreError, match=fragment):
        create_keystore(tmp_path / "k.json", names)
    assert not (tmp_path / "k.json").exists()


def test_create_in_a_missing_folder_or_onto_a_folder(tmp_path):
    with pytest.raises(KeystoreError, match="cannot write in"):
        create_keystore(tmp_path / "absent" / "k.json", DEVICES)
    with pytest.raises(KeystoreError, match="is a folder"):
        create_keystore(tmp_path, DEVICES)


def test_unknown_device_names_the_devices_present(tmp_path):
    store = create_keystore(tmp_path / "k.json", DEVICES)
    with pytest.raises(KeyError) as info:
        store.key("inverter/bus9")
    assert isinstance(info.value, UnknownDeviceError)
    text = str(info.value)
    assert "'inverter/bus9'" in text and "inverter/bus3, inverter/bus5, substation" in text
    assert str(tmp_path / "k.json") in text
    assert store.missing(["inverter/bus3", "inverter/bus9"]) == ["inverter/bus9"]


def _good_doc() -> dict:
    return {"format": "pvq-keystore", "version": 1, "algorithm": "HMAC-SHA256",
            "created": "2026-01-01T12:00:00+00:00", "devices": {"inverter/bus3": "ab" * 32, "substation": "cd" * 40}}


def _write_store(tmp_path: Path, content, mode: int = 0o600) -> Path:
    path = tmp_path / "store.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    else:
        path.write_text(json.dumps(content))
    path.chmod(mode)
    return path


def test_a_hand_written_keystore_loads(tmp_path):
    store = load_keystore(_write_store(tmp_path, _good_doc()))
    assert store.key("inverter/bus3") == bytes([0xab]) * 32
    assert len(store.key("substation")) == 40
    assert store.created == "2026-01-01T12:00:00+00:00"


def _edit(**changes):
    doc = _good_doc()
    for key, value in changes.items():
        if value is KeyError:
            del doc[key]
        else:
            doc[key] = value
    return doc


@pytest.mark.parametrize("content, field, fragment", [
    ("", "", "not JSON"),
    ("{", "", "not JSON"),
    (b"\xff\xfe{}", "", "not UTF-8"),
    ("[1, 2]", "", "must be a JSON object"),
    ('{"format": "pvq-keystore", "format": "x"}', "", "duplicate key 'format'"),
    (_edit(format=KeyError), "format", "missing"),
    (_edit(devices=KeyError), "devices", "missing"),
    (_edit(extra=1), "extra", "unknown key"),
    (_edit(format="pem"), "format", "must be 'pvq-keystore'"),
    (_edit(version=2), "version", "version 2 is not supported"),
    (_edit(version="1"), "version", "not supported"),
    (_edit(version=True), "version", "not supported"),
    (_edit(algorithm="HMAC-SHA1"), "algorithm", "'HMAC-SHA256'"),
    (_edit(created=5), "created", "ISO 8601"),
    (_edit(created="yesterday"), "created", "not an ISO 8601 time"),
    (_edit(devices=[]), "devices", "must be an object"),
    (_edit(devices={}), "devices", "no devices"),
    (_edit(devices={"bad name": "ab" * 32}), "devices", "bad device name"),
    (_edit(devices={"substation": 12}), "devices.substation", "string of hex digits"),
    (_edit(devices={"substation": "zz" + "ab" * 31}), "devices.substation", "not hexadecimal (character 1"),
    (_edit(devices={"substation": "a" * 65}), "devices.substation", "odd number"),
    (_edit(devices={"substation": "ab" * 16}), "devices.substation", "16 bytes, too short: at least 32"),
])
def test_keystore_errors_name_file_and_field(tmp_path, content, field, fragment):
    path = _write_store(tmp_path, content)
    with pytest.raises(KeystoreError) as info:
        load_keystore(path)
    err = info.value
    assert (err.path, err.field) == (str(path), field), str(err)
    assert fragment in err.message, str(err)
    assert str(err).startswith(f"{path}: " + (f"{field}: " if field else ""))
    assert "\n" not in str(err)
    for secret in ("ab" * 16, "cd" * 40):
        assert secret not in str(err)                 # never key material in a message


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620, 0o660, 0o601])
def test_keystore_accessible_by_others_is_refused_with_chmod_advice(tmp_path, mode):
    path = _write_store(tmp_path, _good_doc(), mode)
    with pytest.raises(KeystoreError) as info:
        load_keystore(path)
    assert f"{mode:04o}" in str(info.value)
    assert f"chmod 600 {path}" in str(info.value)
    path.chmod(0o600)
    assert load_keystore(path).devices == ("inverter/bus3", "substation")
    path.chmod(0o400)
    assert load_keystore(path).devices == ("inverter/bus3", "substation")


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(KeystoreError, match="no such file; create one with `pvq keys create"):
        load_keystore(tmp_path / "absent.json")
    with pytest.raises(KeystoreError, match="not a regular file"):
        load_keystore(tmp_path)


def test_keystore_error_pickles():
    err = KeystoreError("k.json", "version", "bad")
    copy = pickle.loads(pickle.dumps(err))
    assert (copy.path, copy.field, copy.message, str(copy)) == ("k.json", "version", "bad", "k.json: version: bad")
    assert str(KeystoreError("k.json", "", "gone")) == "k.json: gone"
    assert isinstance(err, ValueError)


# ================================================================================================
# signer and verifier from one keystore: the wiring the dispatcher and the devices use
# ================================================================================================
def test_signer_and_per_device_verifiers(tmp_path):
    store = create_keystore(tmp_path / "k.json", DEVICES)
    signer = CommandSigner(load_keystore(tmp_path / "k.json"))
    bus3 = CommandVerifier.for_device(store, "inverter/bus3")
    bus5 = CommandVerifier.for_device(store, "inverter/bus5")
    substation = CommandVerifier.for_device(store, "substation", kind="setpoint")
    command = signer.sign_command(_command())
    assert command.auth_tag == signer.command_tag(_command()) and command == _command(command.auth_tag)
    assert bus3.check_command(command) is None
    assert bus5.check_command(command) == "forged: HMAC mismatch"     # a Qcmd for bus 3 is not valid at bus 5
    assert substation.check_setpoint(signer.sign_setpoint(_setpoint())) is None
    with pytest.raises(UnknownDeviceError):
        signer.sign_command(_command(target_bus=9))
    with pytest.raises(UnknownDeviceError):
        CommandVerifier.for_device(store, "inverter/bus9")
    assert not CommandVerifier.for_device(None, "inverter/bus9").required
    assert isinstance(signer.keystore, Keystore)


# ================================================================================================
# session keys
# ================================================================================================
SESSION = "0f" * 16


def test_session_key_is_hmac_of_the_domain_and_the_session_bytes():
    expected = hmac.new(KEY, b"pvq-session-v1" + bytes.fromhex(SESSION), hashlib.sha256).digest()
    assert auth.session_key(KEY, SESSION) == expected
    assert auth.session_key(KEY, SESSION.upper()) == expected
    assert auth.session_key(KEY, "") == KEY                          # no session: the long-term key
    assert auth.session_key(KEY, "1" * 32) != expected


@pytest.mark.parametrize("session, fragment", [
    ("abc", "32 hex digits"), ("g" * 32, "32 hex digits"), ("0" * 34, "32 hex digits"), (5, "must be a string"),
])
def test_malformed_session_ids_are_refused(session, fragment):
    with pytest.raises(ValueError, match=fragment):
        auth.parse_session_id(session)


def test_new_session_ids_are_fresh_and_well_formed():
    ids = {auth.new_session_id() for _ in range(20)}
    assert len(ids) == 20 and all(len(auth.parse_session_id(i)) == 16 for i in ids)


def test_a_session_keystore_signs_tags_that_verify_only_in_that_session(tmp_path):
    store = create_keystore(tmp_path / "k.json", device_names([3]))
    run_a, run_b = store.for_session(SESSION), store.for_session("1" * 32)
    assert store.for_session("") is store and run_a.session == SESSION and run_a.devices == store.devices
    assert run_a.key("inverter/bus3") == auth.session_key(store.key("inverter/bus3"), SESSION)
    with pytest.raises(ValueError, match="already bound to session"):
        run_a.for_session("1" * 32)
    command = CommandSigner(run_a).sign_command(_command())
    assert CommandVerifier.for_device(run_a, "inverter/bus3").check_command(command) is None
    other = CommandVerifier.for_device(run_b, "inverter/bus3")
    assert other.session == "1" * 32
    assert other.check_command(command) == auth.REASON_MISMATCH_SESSION
    assert auth.REASON_MISMATCH_SESSION.startswith(auth.REASON_MISMATCH)
    assert CommandVerifier.for_device(store, "inverter/bus3").check_command(command) == auth.REASON_MISMATCH
    assert run_a.key("inverter/bus3").hex() not in repr(run_a) and store.key("inverter/bus3").hex() not in repr(run_a)
