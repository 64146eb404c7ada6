"""Telemetry tags (core.auth.telemetry) and the input book's freshness rules (core.dispatch_inputs): issue 16."""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct

import pytest

from pvq_nodes.core.auth import TelemetrySigner, TelemetryVerifier, create_keystore, device_names, meter_device
from pvq_nodes.core.auth.telemetry import MONITOR_DOMAIN, inverter_sample_bytes, meter_sample_bytes, monitor_key
from pvq_nodes.core.command_gate import clock_skew_s
from pvq_nodes.core.dispatch_inputs import FUTURE_TOLERANCE_S, InputBook

KEY = bytes(range(32))
INVERTER = dict(bus=3, sequence=7, stamp_sec=1, stamp_nanosec=250_000_000, p_mw=0.31, q_mvar=0.12, v_pu=0.987,
                s_rating_mva=0.5, control_mode=0)
METER = dict(bus=4, sequence=9, stamp_sec=2, stamp_nanosec=0, p_mw=3.0, q_mvar=1.7)


def test_the_monitoring_key_is_an_hmac_of_the_device_key():
    assert monitor_key(KEY) == hmac.new(KEY, MONITOR_DOMAIN, hashlib.sha256).digest() != KEY


def test_the_canonical_bytes_follow_the_documented_layout():
    assert inverter_sample_bytes(**INVERTER) == b"pvq-tlm-inv-v1" + struct.pack(
        "!IQqIddddB", 3, 7, 1, 250_000_000, 0.31, 0.12, 0.987, 0.5, 0)
    assert meter_sample_bytes(**METER) == b"pvq-tlm-met-v1" + struct.pack("!IQqIdd", 4, 9, 2, 0, 3.0, 1.7)


def test_a_signed_sample_verifies_and_any_change_is_forged():
    signer, verifier = TelemetrySigner(KEY), TelemetryVerifier({"inverter/bus3": KEY, "meter/bus4": KEY})
    tag = signer.inverter_tag(**INVERTER)
    assert verifier.check_inverter("inverter/bus3", tag, **INVERTER) is None
    for field, value in (("p_mw", 0.45), ("sequence", 8), ("stamp_sec", 2), ("control_mode", 1), ("bus", 5)):
        assert verifier.check_inverter("inverter/bus3", tag, **{**INVERTER, field: value}) == \
            "forged: HMAC mismatch", field
    meter_tag = signer.meter_tag(**METER)
    assert verifier.check_meter("meter/bus4", meter_tag, **METER) is None
    assert verifier.check_meter("meter/bus4", meter_tag, **{**METER, "q_mvar": -2.5}) == "forged: HMAC mismatch"
    # a tag made with the device key itself (the control direction's), not the monitoring key, fails
    raw = hmac.new(KEY, inverter_sample_bytes(**INVERTER), hashlib.sha256).digest()
    assert verifier.check_inverter("inverter/bus3", raw, **INVERTER) == "forged: HMAC mismatch"


def test_untagged_and_malformed_tags_are_refused_with_their_reason():
    verifier = TelemetryVerifier({"meter/bus4": KEY})
    assert verifier.check_meter("meter/bus4", b"", **METER) == "unauthenticated: no auth_tag"
    assert verifier.check_meter("meter/bus4", [], **METER) == "unauthenticated: no auth_tag"
    assert verifier.check_meter("meter/bus4", os.urandom(16), **METER) == "forged: auth_tag is 16 bytes, expected 32"
    assert verifier.check_meter("meter/bus4", 5, **METER).startswith("forged: auth_tag is not a byte string")
    nan = TelemetrySigner(KEY).meter_tag(**{**METER, "p_mw": math.nan})        # one quiet NaN: still verifies
    assert verifier.check_meter("meter/bus4", nan, **{**METER, "p_mw": float("-nan")}) is None
    lenient = TelemetryVerifier({"meter/bus4": KEY}, allow_untagged=True)
    assert lenient.check_meter("meter/bus4", b"", **METER) is None and not lenient.required
    assert lenient.check_meter("meter/bus4", os.urandom(32), **METER) == "forged: HMAC mismatch"


def test_the_verifier_takes_every_source_from_a_keystore(tmp_path):
    store = create_keystore(tmp_path / "k.json", device_names([3, 5], [2, 4, 6]))
    assert meter_device(4) in store.devices and "substation" in store.devices
    verifier = TelemetryVerifier.for_sources(store, [3, 5], [4, 6])
    tag = TelemetrySigner(store.key("meter/bus6")).meter_tag(**{**METER, "bus": 6})
    assert verifier.check_meter("meter/bus6", tag, **{**METER, "bus": 6}) is None
    assert verifier.check_meter("meter/bus4", tag, **{**METER, "bus": 6}) == "forged: HMAC mismatch"
    with pytest.raises(KeyError, match="meter/bus9"):
        TelemetryVerifier.for_sources(store, [3], [9])


def test_a_future_stamp_is_refused_and_does_not_make_genuine_samples_look_old():
    book = InputBook([3], [4])
    assert not book.record_meter(4, 3.0, -2.5, 1e6, now_s=1.0)               # the fake of the issue
    assert book.latest_meter(4) is None
    assert book.record_meter(4, 3.0, 1.7, 1.02, now_s=1.0)                    # genuine, within the tolerance
    assert book.record_meter(4, 3.0, 1.7, 1.04, now_s=1.04)                   # and the next one is not "older"
    assert not book.record_inverter(3, 0.45, 1.0 + FUTURE_TOLERANCE_S + 0.01, now_s=1.0)
    assert book.refusals() == {"meter/bus4": {"future": 1}, "inverter/bus3": {"future": 1}}
    assert any("from the future" in line for line in book.take_rejections())  # raises the bad-input alarm


def test_the_run_s_clock_skew_widens_the_future_check():
    """Real time at rtf 8: a starved dispatcher may trail a device by 2 s of sim time; the fake of t = 1e6 s is
    still refused."""
    book = InputBook([3], [4], skew_s=clock_skew_s(8.0))
    assert book.record_inverter(3, 0.45, 1.0 + FUTURE_TOLERANCE_S + 1.9, now_s=1.0)
    assert not book.record_inverter(3, 0.45, 1.0 + FUTURE_TOLERANCE_S + 2.1, now_s=1.0)
    assert not book.record_meter(4, 3.0, -2.5, 1e6, now_s=1.0)
    assert book.refusals() == {"inverter/bus3": {"future": 1}, "meter/bus4": {"future": 1}}


def test_older_samples_are_counted_and_refused_samples_never_clear_a_lost_link():
    book = InputBook([3], [4])
    assert book.record_meter(4, 3.0, 1.7, 1.0)
    book.set_link_lost("meter/bus4")
    assert not book.record_meter(4, 3.0, 1.7, 0.5)                            # a replay of an old sample
    assert book.link_lost("meter/bus4")
    assert book.refuse("meter/bus4", "forged: HMAC mismatch") is True         # first of its kind
    assert book.refuse("meter/bus4", "forged: HMAC mismatch") is False
    assert book.link_lost("meter/bus4")
    assert book.refusals() == {"meter/bus4": {"out_of_order": 1, "forged": 2}}
    assert book.record_meter(4, 3.0, 1.7, 1.1)                                # genuine and newer: the link is back
    assert not book.link_lost("meter/bus4")
    with pytest.raises(Exception, match="no input named"):
        book.refuse("meter/bus9", "forged: x")


def test_a_copy_of_a_booked_sample_is_a_replay_and_a_reordered_one_is_not():
    book = InputBook([3], [4])
    for k, stamp in enumerate((1.00, 1.02, 1.04)):
        assert book.record_meter(4, 3.0, 1.7, stamp, sequence=k)
    assert not book.record_meter(4, 3.0, 1.7, 1.02, sequence=1)               # the captured sample, again
    assert not book.record_meter(4, 3.0, 1.7, 1.04, sequence=2)               # even the newest one
    assert not book.record_meter(4, 3.0, 1.7, 1.03, sequence=7)               # older, never booked: reordered
    assert book.refusals() == {"meter/bus4": {"replayed": 2, "out_of_order": 1}}
    assert any("replayed" in line for line in book.take_rejections())
    assert book.record_meter(4, 3.0, 1.7, 1.04)                               # without a sequence: not checked
    for k in range(300):                                                      # the window forgets the oldest
        book.record_inverter(3, 0.1, 2.0 + k * 0.02, sequence=k)
    assert book.record_inverter(3, 0.1, 8.0, sequence=0)                      # (2.0, 0) fell out of the window
    assert not book.record_inverter(3, 0.1, 8.0, sequence=0)


def test_the_canonical_lengths_are_the_documented_ones():
    assert len(inverter_sample_bytes(**INVERTER)) == 71 and len(meter_sample_bytes(**METER)) == 54


def test_a_fake_booked_before_the_clock_does_not_hold_genuine_samples_back():
    """Before its first /clock the dispatcher has no time to check stamps against (now_s None); a fake stamped
    1e6 s booked then must not make every genuine sample after the clock look out of order."""
    book = InputBook([3], [4])
    assert book.record_meter(4, 3.0, -2.5, 1e6, now_s=None)                 # no clock yet: booked
    assert book.record_meter(4, 3.0, 1.7, 0.26, now_s=0.26)                 # the clock runs: genuine replaces it
    assert book.latest_meter(4).q_mvar == 1.7
    assert not book.record_meter(4, 3.0, 1.7, 0.20, now_s=0.27)             # and ordering holds again
