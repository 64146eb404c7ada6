"""The fault table (JSON form, validation) and the per-message decision (pvq_nodes.core.faults)."""

from __future__ import annotations

import hashlib
import json

import pytest

from pvq_nodes.core.faults import (DIRECTIONS, STATE_DEGRADED, STATE_DOWN, STATE_UP, FaultSpecError,
                                   LinkFaultTable, LinkImpairment, Outage, decide, is_link_name, unit_draw)

NS = 1_000_000_000
SEQUENCES = list(range(10_000))                            # a device's first 10,000 samples (200 s at 50 Hz)
CLOCK_STEP_S = 0.005                                       # one scenario clock step


def table(**link: object) -> LinkFaultTable:
    entry = {"link": "inverter/bus5", "direction": "downlink", **link}
    return LinkFaultTable.from_dict({"seed": 1, "links": [entry]})


# ----- JSON form ----------------------------------------------------------------------------------------
def test_json_round_trip_keeps_every_field() -> None:
    original = LinkFaultTable(seed=7, links=(
        LinkImpairment("inverter/bus5", "downlink", outages=(Outage(0.6, 1.2), Outage(1.5, 1.75)),
                       loss_pct=12.5, latency_s=0.05, jitter_s=0.01, from_s=0.25, to_s=2.0),
        LinkImpairment("meter/bus4", "uplink"),
        LinkImpairment("substation", "downlink", latency_s=0.1),
    ))
    text = original.to_json()
    assert LinkFaultTable.from_json(text) == original
    assert LinkFaultTable.from_dict(json.loads(json.dumps(original.to_dict()))) == original
    assert json.loads(text)["links"][0]["outages"] == [[0.6, 1.2], [1.5, 1.75]]
    assert json.loads(text)["links"][1]["to_s"] is None


def test_empty_parameter_means_no_faults_and_defaults_fill_in() -> None:
    assert LinkFaultTable.from_json("") is None
    assert LinkFaultTable.from_json("  ") is None
    parsed = LinkFaultTable.from_json('{"links": [{"link": "substation", "direction": "downlink", '
                                      '"outages": [{"from_s": 1, "to_s": 2}]}]}')
    assert parsed == LinkFaultTable(seed=0, links=(LinkImpairment("substation", "downlink",
                                                                  outages=(Outage(1.0, 2.0),)),))


@pytest.mark.parametrize("name, ok", [
    ("inverter/bus5", True), ("meter/bus12", True), ("substation", True),
    ("inverter/bus05", False), ("inverter/bus0", False), ("meter/bus", False), ("all", False),
    ("inverter/bus5/", False), ("Substation", False), (5, False),
])
def test_link_names(name: object, ok: bool) -> None:
    assert is_link_name(name) is ok


@pytest.mark.parametrize("entry, field, value", [
    ({"link": "inverter/bus05"}, "links[0].link", "'inverter/bus05'"),
    ({"link": "all"}, "links[0].link", "'all'"),
    ({"direction": "both"}, "links[0].direction", "'both'"),
    ({"loss_pct": 101}, "links[0].loss_pct", "101"),
    ({"loss_pct": -1}, "links[0].loss_pct", "-1"),
    ({"loss_pct": "30"}, "links[0].loss_pct", "'30'"),
    ({"latency_s": -0.1}, "links[0].latency_s", "-0.1"),
    ({"jitter_s": -0.01}, "links[0].jitter_s", "-0.01"),
    ({"jitter_s": float("nan")}, "links[0].jitter_s", "nan"),
    ({"from_s": -1}, "links[0].from_s", "-1"),
    ({"from_s": 2.0, "to_s": 1.0}, "links[0].to_s", "1.0"),
    ({"outages": [[1.2, 0.6]]}, "links[0].outages[0].to_s", "0.6"),
    ({"outages": [[0.5, 0.5]]}, "links[0].outages[0].to_s", "0.5"),
    ({"outages": [[-0.5, 0.5]]}, "links[0].outages[0].from_s", "-0.5"),
    ({"outages": [[0.1, 0.2], [0.5]]}, "links[0].outages[1]", "[0.5]"),
    ({"outages": [{"from_s": 0.1}]}, "links[0].outages[0].to_s", "missing"),
    ({"outages": 0.5}, "links[0].outages", "0.5"),
    ({"latency": 0.1}, "links[0].latency", "unknown key"),
])
def test_every_validation_error_names_its_field_and_value(entry: dict, field: str, value: str) -> None:
    data = {"seed": 1, "links": [{"link": "inverter/bus5", "direction": "downlink", **entry}]}
    with pytest.raises(FaultSpecError) as info:
        LinkFaultTable.from_dict(data)
    message = str(info.value)
    assert message.startswith(field + ":"), message
    assert value in message, message


@pytest.mark.parametrize("data, field", [
    ({"seed": "x"}, "seed"), ({"seed": True}, "seed"), ({"links": {}}, "links"),
    ({"links": [{"direction": "uplink"}]}, "links[0].link"), ({"links": [{"link": "substation"}]},
                                                               "links[0].direction"),
    ({"links": [1]}, "links[0]"), ({"seeds": 1}, "seeds"),
    ({"links": [{"link": "meter/bus4", "direction": "uplink"}, {"link": "meter/bus4", "direction": "uplink"}]},
     "links[1]"),
])
def test_table_level_errors_name_their_field(data: dict, field: str) -> None:
    with pytest.raises(FaultSpecError, match=r"^" + field.replace("[", r"\[").replace("]", r"\]") + ":"):
        LinkFaultTable.from_dict(data)


def test_bad_json_is_a_spec_error() -> None:
    with pytest.raises(FaultSpecError, match="not valid JSON"):
        LinkFaultTable.from_json("{seed: 1")


def test_for_links_and_impairment_lookup() -> None:
    full = LinkFaultTable(seed=3, links=(
        LinkImpairment("inverter/bus5", "downlink", loss_pct=10), LinkImpairment("inverter/bus5", "uplink"),
        LinkImpairment("meter/bus4", "uplink"), LinkImpairment("substation", "downlink"),
    ))
    mine = full.for_links(["inverter/bus5"], "downlink")
    assert mine.seed == 3 and [(i.link, i.direction) for i in mine.links] == [("inverter/bus5", "downlink")]
    uplinks = full.for_links(["inverter/bus5", "meter/bus4", "substation"], ["uplink"])
    assert [i.link for i in uplinks.links] == ["inverter/bus5", "meter/bus4"]
    assert full.for_links("substation").links == (LinkImpairment("substation", "downlink"),)
    assert full.impairment("inverter/bus5", "downlink").loss_pct == 10
    assert full.impairment("meter/bus4", "downlink") is None
    assert set(DIRECTIONS) == {"uplink", "downlink"}


# ----- the decision -------------------------------------------------------------------------------------
def drops(faults: LinkFaultTable, now_s: float = 1.0, sequences: list[int] = SEQUENCES) -> list[bool]:
    impairment = faults.links[0]
    return [decide(impairment, faults.seed, sequence, now_s).drop for sequence in sequences]


def test_random_loss_is_a_function_of_seed_link_direction_and_sequence() -> None:
    faults = table(loss_pct=30)
    first = drops(faults)
    assert drops(faults) == first                                   # same seed and sequences: same drops
    assert drops(faults, now_s=5.0) == first                        # receive time does not matter
    reseeded = LinkFaultTable(seed=2, links=faults.links)
    assert drops(reseeded) != first
    other_link = LinkFaultTable.from_dict({"seed": 1, "links": [
        {"link": "inverter/bus6", "direction": "downlink", "loss_pct": 30}]})
    assert drops(other_link) != first
    other_direction = table(loss_pct=30, direction="uplink")
    assert drops(other_direction) != first
    assert drops(faults, sequences=[k + 1 for k in SEQUENCES]) != first   # it is the sequence that is drawn on
    share = sum(first) / len(first)
    assert 0.27 <= share <= 0.33, share
    for other in (reseeded, other_link, other_direction):           # the patterns are not merely shifted ...
        assert sum(drops(other)) / len(first) == pytest.approx(0.30, abs=0.03)
        both = sum(a and b for a, b in zip(first, drops(other))) / len(first)
        assert both == pytest.approx(0.09, abs=0.02), both          # ... they are independent (0.3 * 0.3)


def test_the_same_sequence_stamped_a_clock_step_apart_has_the_same_fate() -> None:
    """The measured case of issue 15: between two runs, 5 of 100 meter samples were stamped (and so handled by
    the receiver) one clock step later. Their sequence numbers are the same, so are the drops and delays."""
    impairment = table(loss_pct=30, latency_s=0.05, jitter_s=0.02, from_s=0.0).links[0]
    period_s = 0.02
    late = {7, 23, 48, 61, 90}
    first = [decide(impairment, 1, k, k * period_s + 0.001) for k in range(100)]
    again = [decide(impairment, 1, k, k * period_s + 0.001 + (CLOCK_STEP_S if k in late else 0.0))
             for k in range(100)]
    assert again == first
    assert 15 <= sum(d.drop for d in first) <= 45                    # the test has drops to lose
    assert len({d.delay_s for d in first if not d.drop}) > 50        # and delays that differ per message


def test_the_draw_follows_its_documented_recipe() -> None:
    """unit_draw's contract, recomputed here: blake2b-64 of "seed|link|direction|sequence|purpose" / 2**64."""
    for seed, link, direction, sequence, purpose in [(1, "meter/bus4", "uplink", 0, "loss"),
                                                     (7, "inverter/bus5", "downlink", 2 ** 32 - 1, "jitter"),
                                                     (0, "substation", "downlink", 123456789012, "loss")]:
        text = f"{seed}|{link}|{direction}|{sequence}|{purpose}".encode()
        expected = int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "big") / 2.0 ** 64
        assert unit_draw(seed, link, direction, sequence, purpose) == expected
    assert unit_draw(1, "meter/bus4", "uplink", 5, "loss") != unit_draw(1, "meter/bus4", "uplink", 5, "jitter")


@pytest.mark.parametrize("sequence", [-1, 1.0, "3", True, None])
def test_a_sequence_that_is_not_a_count_is_refused(sequence: object) -> None:
    with pytest.raises(ValueError, match=r"^sequence: must be an integer >= 0, got "):
        unit_draw(1, "meter/bus4", "uplink", sequence, "loss")
    with pytest.raises(ValueError, match=r"^sequence: "):
        decide(table(loss_pct=30).links[0], 1, sequence, 1.0)


def test_decide_with_a_table_picks_the_link() -> None:
    faults = table(outages=[[0.5, 1.0]])
    assert decide(faults, 1, 0, 0.7, link="inverter/bus5", direction="downlink").cause == "outage"
    assert not decide(faults, 1, 0, 0.7, link="inverter/bus5", direction="uplink").drop
    assert not decide(None, 1, 0, 0.7).drop
    with pytest.raises(TypeError):
        decide(faults, 1, 0, 0.7)


def test_no_loss_and_full_loss() -> None:
    assert not any(drops(table(loss_pct=0)))
    assert all(drops(table(loss_pct=100)))


def test_outage_edges_are_exact() -> None:
    impairment = table(outages=[[0.6, 1.2], [1.5, 1.75]]).links[0]
    for now_s, dropped in [(0.0, False), (0.5999999, False), (0.6, True), (1.0, True), (1.1999999, True),
                           (1.2, False), (1.4999, False), (1.5, True), (1.75, False), (10.0, False)]:
        decision = decide(impairment, 1, 123, now_s)
        assert decision.drop is dropped, now_s
        assert decision.cause == ("outage" if dropped else None)
        assert impairment.state_at(now_s) == (STATE_DOWN if dropped else STATE_UP), now_s


def test_loss_latency_and_jitter_only_in_their_window() -> None:
    impairment = table(loss_pct=100, from_s=1.0, to_s=2.0).links[0]
    assert [decide(impairment, 1, 0, t).drop for t in (0.99, 1.0, 1.99, 2.0)] == [False, True, True, False]
    assert [impairment.state_at(t) for t in (0.99, 1.0, 2.0)] == [STATE_UP, STATE_DEGRADED, STATE_UP]
    assert impairment.in_force_at(1.5) == (100.0, 0.0, 0.0) and impairment.in_force_at(2.5) == (0.0, 0.0, 0.0)
    delayed = table(latency_s=0.05, from_s=1.0).links[0]
    assert decide(delayed, 1, 0, 0.5).delay_s == 0.0
    late = decide(delayed, 1, 0, 100.0)
    assert late == type(late)(drop=False, delay_s=0.05, cause="latency")
    assert delayed.boundaries_s() == (1.0,)


def test_outage_wins_over_the_window() -> None:
    impairment = table(outages=[[1.0, 1.5]], latency_s=0.1).links[0]
    assert decide(impairment, 1, 0, 1.2).drop
    assert impairment.state_at(1.2) == STATE_DOWN and impairment.state_at(1.6) == STATE_DEGRADED
    assert table().links[0].state_at(1.0) == STATE_UP      # nothing configured: up


def test_jitter_stays_within_bounds_and_is_deterministic() -> None:
    impairment = table(latency_s=0.05, jitter_s=0.02).links[0]
    delays = [decide(impairment, 1, sequence, 1.0).delay_s for sequence in SEQUENCES[:2000]]
    assert all(0.05 <= d <= 0.07 for d in delays)
    assert min(delays) < 0.052 and max(delays) > 0.068                # spread over the whole range
    assert delays == [decide(impairment, 1, sequence, 3.0).delay_s for sequence in SEQUENCES[:2000]]
    kept = [decide(table(loss_pct=30, jitter_s=0.02).links[0], 1, s, 1.0) for s in SEQUENCES[:2000]]
    assert all(d.drop or 0.0 <= d.delay_s <= 0.02 for d in kept)
