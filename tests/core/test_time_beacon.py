"""The authenticated time beacon (issue 16): the clock's tags, and the gate every node takes its time through."""

from __future__ import annotations

import hashlib
import hmac

import pytest

from pvq_nodes.core.auth import create_keystore, device_names
from pvq_nodes.core.auth.time_beacon import (CLOCK_DEVICE, TIME_DOMAIN, TimeBeaconGate, TimeBeaconSigner,
                                             beacon_bytes, time_key)


@pytest.fixture
def key(tmp_path) -> bytes:
    return create_keystore(tmp_path / "k.json", device_names([3], [4])).for_session("ab" * 16).key(CLOCK_DEVICE)


def test_canonical_bytes_and_tag_follow_the_documented_layout(key):
    raw = beacon_bytes(sequence=7, sec=12, nanosec=250_000_000)
    assert raw == TIME_DOMAIN + (7).to_bytes(8, "big") + (12).to_bytes(8, "big") + (250_000_000).to_bytes(4, "big")
    assert len(raw) == 31
    expected = hmac.new(hmac.new(key, TIME_DOMAIN, hashlib.sha256).digest(), raw, hashlib.sha256).digest()
    assert TimeBeaconSigner(key).tag(sequence=7, sec=12, nanosec=250_000_000) == expected
    assert time_key(key) != key
    with pytest.raises(ValueError, match="nanosec"):
        beacon_bytes(sequence=0, sec=0, nanosec=-1)


def test_gate_takes_the_clocks_beacons_in_order(key):
    signer, gate = TimeBeaconSigner(key), TimeBeaconGate(key)
    for seq, (sec, ns) in enumerate([(0, 0), (0, 5_000_000), (0, 10_000_000), (0, 10_000_000)]):
        assert gate.check(signer.tag(sequence=seq, sec=sec, nanosec=ns), sequence=seq, sec=sec, nanosec=ns) is None
    assert gate.last_sequence == 3 and gate.last_ns == 10_000_000 and gate.taken == 4
    # a lost beacon (sequence gap) is no refusal; rclpy's uint8[] arrives as array('B')
    import array
    tag = array.array("B", signer.tag(sequence=9, sec=1, nanosec=0))
    assert gate.check(tag, sequence=9, sec=1, nanosec=0) is None


def test_gate_refuses_untagged_forged_replayed_and_backward_beacons(key, tmp_path):
    signer, gate = TimeBeaconSigner(key), TimeBeaconGate(key)
    assert gate.check(signer.tag(sequence=5, sec=2, nanosec=0), sequence=5, sec=2, nanosec=0) is None
    assert gate.check(b"", sequence=6, sec=1000, nanosec=0).startswith("unauthenticated")
    assert gate.check(None, sequence=6, sec=1000, nanosec=0).startswith("unauthenticated")
    assert gate.check(b"x" * 31, sequence=6, sec=1000, nanosec=0).startswith("forged")
    # the clock's tag of another time, and a tag of the right fields made with another run's key
    assert gate.check(signer.tag(sequence=6, sec=3, nanosec=0), sequence=6, sec=1000, nanosec=0).startswith("forged")
    other = create_keystore(tmp_path / "o.json", device_names([3])).key(CLOCK_DEVICE)
    assert gate.check(TimeBeaconSigner(other).tag(sequence=6, sec=1000, nanosec=0), sequence=6, sec=1000,
                      nanosec=0).startswith("forged")
    # a copy of the taken beacon, an older one, and a genuine-looking one going back in time
    assert gate.check(signer.tag(sequence=5, sec=2, nanosec=0), sequence=5, sec=2, nanosec=0).startswith("replayed")
    assert gate.check(signer.tag(sequence=4, sec=1, nanosec=0), sequence=4, sec=1, nanosec=0).startswith("replayed")
    assert gate.check(signer.tag(sequence=8, sec=1, nanosec=0), sequence=8, sec=1, nanosec=0).startswith("backwards")
    assert gate.check(b"x" * 32, sequence=2**64, sec=0, nanosec=0).startswith("forged")   # does not fit: no crash
    assert gate.last_sequence == 5 and gate.last_ns == 2_000_000_000 and gate.refused == 9
