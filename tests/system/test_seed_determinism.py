"""Random link loss is reproducible from the seed on real runs: ``pvq run`` twice with the same seed drops the
same messages on every impaired link, and a run with another seed drops others.

The drop decision is a function of (seed, link, direction, the message's sequence number): telemetry carries
the device's sample count, so a sample that a late timer stamps a clock step off the 0.02 s grid (seen on loaded
hosts: 0.165 instead of 0.16 s) has the same fate in every run. What is still judged on the receiver's sim time
is whether a sample falls in the loss window [0.11, 0.71) s; its edges lie between telemetry samples (20 ms of
wall time at rtf 0.5 from the nearest one), so a sample that reaches the dispatcher a little late is judged in
or out of the window as in the other run. After the window nothing is dropped, so the last link-state report of
each link holds the run's final drop count. The bag's telemetry (the recorder is not impaired) gives every
sample's sequence number, from which :func:`pvq_nodes.core.faults.decide` says which ones the dispatcher had to
drop: their number must be the count it reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from pvq_nodes.core.faults import LinkImpairment, decide
from pvq_nodes.ros import topics
from tests.system.helpers import domain_ids, messages, run_pvq, scenario_file

pytestmark = [pytest.mark.ros]

RUN_TIMEOUT_S = 300
domain_id = domain_ids(201, 32, offset=24)
WINDOW_S = (0.11, 0.71)
LOSS_PCT = 30.0
LINKS = ["inverter/bus3", "inverter/bus5", "meter/bus4", "meter/bus6"]   # the dispatcher's four uplinks


@dataclass
class LossRun:
    """What one run dropped, by link: the reported count and the samples the draws pick from the bag."""

    seed: int
    dropped: dict[str, int]                      # link -> the count of its last /faults/link_state report
    window: dict[str, tuple[tuple[int, float], ...]]   # link -> (sequence, stamp s) of the samples in the window
    drawn: dict[str, tuple[int, ...]]            # link -> the sequences of those the seed's draws drop


def telemetry_topic(link: str) -> str:
    kind, bus = link.split("/bus")
    return topics.inverter_telemetry(int(bus)) if kind == "inverter" else topics.meter_telemetry(int(bus))


def run_with_loss(tmp_path, name: str, seed: int) -> LossRun:
    """One run of variable_load with 30 % loss on every uplink inside the window."""
    path = scenario_file(tmp_path, name, duration_s=1.2, faults={"seed": seed, "links": [
        {"link": "all", "direction": "uplink", "loss_pct": LOSS_PCT, "from_s": WINDOW_S[0], "to_s": WINDOW_S[1]}]})
    out = tmp_path / name
    done = run_pvq("run", str(path), "--out", str(out), "--domain-id", str(domain_id()), "--no-plots",
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    last: dict[str, int] = {}
    last_t_s: dict[str, float] = {}
    for report in messages(out / "bag", "/faults/link_state"):
        assert report.header.frame_id == "opf_dispatcher" and report.direction == "uplink", report
        t_s = report.header.stamp.sec + report.header.stamp.nanosec * 1e-9
        if t_s >= last_t_s.get(report.link, -1.0):
            last_t_s[report.link], last[report.link] = t_s, report.dropped
    assert sorted(last) == LINKS, last
    assert all(t_s > WINDOW_S[1] for t_s in last_t_s.values()), last_t_s     # a report after the window, per link
    window: dict[str, tuple[tuple[int, float], ...]] = {}
    drawn: dict[str, tuple[int, ...]] = {}
    for link in LINKS:
        samples = [(m.sequence, m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
                   for m in messages(out / "bag", telemetry_topic(link))]
        impairment = LinkImpairment(link, "uplink", loss_pct=LOSS_PCT, from_s=WINDOW_S[0], to_s=WINDOW_S[1])
        window[link] = tuple((sequence, round(t_s, 4)) for sequence, t_s in samples
                             if WINDOW_S[0] <= t_s < WINDOW_S[1])
        sequences = [sequence for sequence, _ in window[link]]
        assert len(sequences) >= 25 and sequences == list(range(sequences[0], sequences[0] + len(sequences))), \
            f"{link}: the bag lacks samples of the window: {window[link]}"
        drawn[link] = tuple(sequence for sequence, t_s in window[link] if decide(impairment, seed, sequence, t_s).drop)
    return LossRun(seed=seed, dropped=last, window=window, drawn=drawn)


@pytest.mark.slow          # three runs: about a minute on a 2-core host
def test_same_seed_same_drops_other_seed_other_drops(tmp_path):
    first = run_with_loss(tmp_path, "seed1_a", seed=1)
    assert all(3 <= n <= 20 for n in first.dropped.values()), first.dropped      # ~30 samples each in the window
    # the dispatcher dropped exactly the samples whose draws fall under 30 %
    assert first.dropped == {link: len(drawn) for link, drawn in first.drawn.items()}, (first.dropped, first.drawn)
    other = run_with_loss(tmp_path, "seed2", seed=2)
    assert other.dropped == {link: len(drawn) for link, drawn in other.drawn.items()}, (other.dropped, other.drawn)
    assert other.dropped != first.dropped
    assert all(other.drawn[link] != first.drawn[link] for link in LINKS), (first.drawn, other.drawn)
    again = run_with_loss(tmp_path, "seed1_b", seed=1)
    restamped = [link for link in LINKS if again.window[link] != first.window[link]]
    if restamped:       # what made the stamp-keyed draws differ; the sequence-keyed ones must not
        print(f"telemetry stamps differed between the two seed-1 runs on {restamped}")
    assert again.dropped == first.dropped, (first.dropped, again.dropped, restamped)
    assert again.drawn == first.drawn
