"""Signed breaker requests (pvq_nodes.core.auth.operators) and interlocks (pvq_nodes.core.breakers): a request
signed with the operator's session key passes once; unknown operators, missing or forged tags, another run's
session, replays, stale and future requests are refused with the reason; a panel never closes two breakers
of an interlock, whether by its initial state, its schedule or an operation."""

from __future__ import annotations

from dataclasses import replace

import pytest

from pvq_nodes.core.auth import create_keystore, meter_device, new_session_id
from pvq_nodes.core.auth.operators import (REQUEST_FUTURE_S, REQUEST_VALID_S, BreakerAuthority, BreakerRequest,
                                           operator_device, operators_of, request_bytes, sign_request)
from pvq_nodes.core.breakers import BreakerError, BreakerPanel, LoadBranch, ScheduledOperation
from pvq_nodes.core.breakers import BreakerAction

NS = 1_000_000_000


@pytest.fixture
def keystores(tmp_path):
    """The long-term keystore (meter bus4, operators alice and bob) and its keys for one run's session."""
    store = create_keystore(tmp_path / "keys.json", [meter_device(4), operator_device("alice"),
                                                     operator_device("bob")])
    return store, store.for_session(new_session_id())


def request(**changes) -> BreakerRequest:
    base = BreakerRequest(bus=4, breaker="BRK4a", action=0, operator="alice", sequence=7, issue_time_ns=2 * NS)
    return replace(base, **changes)


def test_a_signed_request_passes_once_and_says_who_asked(keystores):
    _, session = keystores
    authority = BreakerAuthority.for_keystore(session)
    assert authority.operators == ("alice", "bob") and operators_of(session) == ["alice", "bob"]
    signed = sign_request(session, request())
    assert len(signed.auth_tag) == 32
    assert authority.refusal(signed, now_s=2.5) is None
    assert authority.refusal(signed, now_s=2.6).startswith("replay: sequence 7 is not above alice's last, 7")
    later = sign_request(session, request(sequence=8, action=1, breaker="BRK4b"))
    assert authority.refusal(later, now_s=2.7) is None
    bob = sign_request(session, request(operator="bob", sequence=1))     # every operator has a counter
    assert authority.refusal(bob, now_s=2.7) is None


@pytest.mark.parametrize("change, needle", [
    ({"operator": "mallory"}, "unknown operator 'mallory' (operators of the keystore: alice, bob)"),
    ({"auth_tag": b""}, "unauthenticated: no auth_tag"),
    ({"auth_tag": bytes(32)}, "forged: HMAC mismatch"),
    ({"breaker": "BRK4b"}, "forged: HMAC mismatch"),           # a field changed after signing
    ({"action": 1}, "forged: HMAC mismatch"),
    ({"bus": 6}, "forged: HMAC mismatch"),                     # a request of another meter
])
def test_what_is_not_the_operators_request_is_refused(keystores, change, needle):
    _, session = keystores
    signed = sign_request(session, request())
    assert needle in BreakerAuthority.for_keystore(session).refusal(replace(signed, **change), now_s=2.5)


def test_another_runs_tag_and_the_long_term_key_fail(keystores):
    store, session = keystores
    other_run = store.for_session(new_session_id())
    authority = BreakerAuthority.for_keystore(session)
    assert "forged" in authority.refusal(sign_request(other_run, request()), now_s=2.5)
    assert "forged" in authority.refusal(sign_request(store, request(sequence=9)), now_s=2.5)


def test_stale_and_future_requests_are_refused(keystores):
    _, session = keystores
    authority = BreakerAuthority.for_keystore(session)
    signed = sign_request(session, request())
    assert authority.refusal(signed, now_s=2.0 + REQUEST_VALID_S + 0.1).startswith("expired: issued at 2 s")
    assert authority.refusal(signed, now_s=2.0 - REQUEST_FUTURE_S - 0.1).startswith("from the future")
    assert authority.refusal(signed, now_s=2.0 - REQUEST_FUTURE_S + 0.1) is None   # within the tolerance


def test_without_a_keystore_nothing_is_checked_and_names_are_checked():
    assert BreakerAuthority(None).refusal(request(auth_tag=b""), now_s=0.0) is None
    assert not BreakerAuthority(None).checks
    for bad in ("", "a b", "x" * 65, "-lead"):
        with pytest.raises(ValueError, match="operator name"):
            operator_device(bad)
    assert operator_device("grid-ops.1") == "operator/grid-ops.1"
    with pytest.raises(ValueError, match="out of range"):
        request_bytes(request(bus=-1))


def branches() -> list[LoadBranch]:
    return [LoadBranch("BRK4a", 3.0, 1.7, True), LoadBranch("BRK4b", 1.0, 0.0, False)]


def test_an_interlock_refuses_closing_the_second_breaker_until_the_first_is_open():
    panel = BreakerPanel(branches(), interlocks=[("BRK4a", "BRK4b")])
    refused = panel.operate("BRK4b", "close")
    assert not refused.success and not refused.closed
    assert refused.reason.startswith("interlock: closing BRK4b would leave BRK4a and BRK4b closed together")
    assert panel.closed == (True, False)
    assert panel.operate("BRK4a", "open").success and panel.operate("BRK4b", "close").success
    assert panel.closed == (False, True)
    assert BreakerPanel(branches()).operate("BRK4b", "close").success         # no interlock: both may close


def test_the_initial_state_and_the_schedule_must_keep_the_interlocks():
    both = [LoadBranch("BRK4a", 3.0, 1.7, True), LoadBranch("BRK4b", 1.0, 0.0, True)]
    with pytest.raises(BreakerError, match="the initial state breaks an interlock: BRK4a and BRK4b closed"):
        BreakerPanel(both, interlocks=[("BRK4a", "BRK4b")])
    close_first = [ScheduledOperation(1.1, "BRK4b", BreakerAction.CLOSE),
                   ScheduledOperation(1.1, "BRK4a", BreakerAction.OPEN)]
    with pytest.raises(BreakerError, match=r"the schedule breaks an interlock at 1.1 s \(close BRK4b\)"):
        BreakerPanel(branches(), close_first, [("BRK4a", "BRK4b")])
    panel = BreakerPanel(branches(), close_first[::-1], [("BRK4a", "BRK4b")])      # open first: fine
    assert [op.breaker for op in panel.advance(1.1)] == ["BRK4a", "BRK4b"] and panel.closed == (False, True)
    for bad in ([("BRK4a",)], [("BRK4a", "BRK9")], [("BRK4a", "BRK4a")]):
        with pytest.raises(BreakerError, match=r"interlocks\[0\]"):
            BreakerPanel(branches(), interlocks=bad)


def test_the_scenario_reads_interlocks_and_names_a_bad_one():
    from pvq_nodes.core.scenario import ScenarioError, load_scenario

    scenario = load_scenario("variable_load")
    by_bus = {load.bus: load for load in scenario.loads}
    assert by_bus[4].interlocks == (("BRK4a", "BRK4b"),) and by_bus[6].interlocks == (("BRK6a", "BRK6b"),)
    assert by_bus[4].panel().interlocks == (("BRK4a", "BRK4b"),)
    with pytest.raises(ScenarioError, match=r"loads\[1\]\.interlocks\[0\].*unknown breaker\(s\) BRK9"):
        load_scenario("variable_load", overrides={"loads[1].interlocks": [["BRK4a", "BRK9"]]})
