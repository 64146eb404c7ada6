"""The web HMI on a real run (issue 19), in a real headless Chromium: ``pvq run variable_load --faults
bus5_outage --hmi PORT`` serves the page while the run goes on over DDS; the page shows the capacitor's and the
fuse's breaker events and the Bus5 link loss, and every value it shows equals the bag's message of the same sim
time. Replayed afterwards with ``pvq hmi --bag``, the page ends on the bag's last state, and a bus search shows
that bus's voltage from it."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from pvq_nodes.report.summary import stamp_s
from tests.system.browser import READ_PAGE, chromium, wait_until
from tests.system.helpers import Launched, domain_ids, messages

pytestmark = [pytest.mark.ros, pytest.mark.browser]

RUN_TIMEOUT_S = 300
#: what variable_load's breakers and bus5_outage's link cut must put in the page's event list
EXPECTED = ("BRK6a at bus 6 opened", "BRK4a at bus 4 opened", "inverter/bus5 uplink: up -> down")
domain_id = domain_ids(11, 60, offset=67)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def by_stamp(bag: Path, topic: str) -> dict[float, object]:
    return {stamp_s(m.header.stamp): m for m in messages(bag, topic)}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The live run, the page as read while it ran (once both events showed), and the run's folder."""
    out = tmp_path_factory.mktemp("hmi") / "run"
    port, domain = free_port(), domain_id()
    run = Launched("run", "variable_load", "--faults", "bus5_outage", "--pace", "realtime", "--rtf", "0.25",
                   "--domain-id", str(domain), "--out", str(out), "--no-plots", "--hmi", f"127.0.0.1:{port}")
    try:
        run.wait_for_line(f"serving http://127.0.0.1:{port}/", 120)
        with chromium() as page:
            page.get(f"http://127.0.0.1:{port}/")
            shown = wait_until(page, lambda p: (lambda r: r if r["inverters"] and len(EXPECTED) == sum(
                any(e in text for _, text in r["events"]) for e in EXPECTED) else None)(p.execute_script(READ_PAGE)),
                RUN_TIMEOUT_S, f"the events {EXPECTED}")
            page.save_screenshot(str(out.parent / "live.png"))
        code, stderr = run.finish(RUN_TIMEOUT_S)
        assert code == 0, stderr[-3000:]
    finally:
        run.kill()
    return shown, out


def test_the_page_shows_the_runs_breaker_events_and_link_loss(live):
    shown, _ = live
    events = [text for _, text in shown["events"]]
    assert [e for e in EXPECTED if any(e in text for text in events)] == list(EXPECTED), events
    breaker_6a = next(text for text in events if "BRK6a" in text)
    assert breaker_6a.startswith("breaker 0.60 s:")                    # at its sim time (scenario: 0.6 s)


def test_the_values_shown_equal_the_bags_at_the_same_sim_time(live):
    shown, out = live
    grid = by_stamp(out / "bag", "/grid/state")[float(shown["grid_t"])]
    assert [float(shown[k]) for k in ("v_substation", "p_substation", "q_substation", "losses_kw")] == [
        grid.v_substation_pu, grid.p_substation_mw, grid.q_substation_mvar, grid.losses_kw]
    for row in shown["inverters"]:
        bus = int(row["id"].split("-")[1])
        sample = by_stamp(out / "bag", f"/inverter/bus{bus}/telemetry")[float(row["t"])]
        assert [float(c) for c in row["cells"][1:4]] == [sample.p_mw, sample.q_mvar, sample.q_cmd_mvar]
    for row in shown["meters"]:
        bus = int(row["id"].split("-")[1])
        sample = by_stamp(out / "bag", f"/meter/bus{bus}/telemetry")[float(row["t"])]
        assert [float(c) for c in row["cells"][1:4]] == [sample.p_mw, sample.q_mvar, sample.v_pu]


def test_a_replay_ends_on_the_bags_last_state(live):
    _, out = live
    port = free_port()
    replay = Launched("hmi", "--bag", str(out), "--speed", "0", "--listen", f"127.0.0.1:{port}", "--timeout", "120")
    try:
        replay.wait_for_line("replayed", 60)
        with chromium() as page:
            page.get(f"http://127.0.0.1:{port}/")
            last = messages(out / "bag", "/grid/state")[-1]
            wait_until(page, lambda p: float(p.execute_script(READ_PAGE)["grid_t"] or -1) == stamp_s(
                last.header.stamp), 30, "the last grid state")
            page.find_element("id", "bus-search").send_keys("6\n")
            v6 = wait_until(page, lambda p: p.execute_script(READ_PAGE)["selected_v"], 10, "bus 6's voltage")
            assert float(v6) == last.v_pu[list(last.bus).index(6)]
            kinds = {k for k, _ in page.execute_script(READ_PAGE)["events"]}
            assert {"breaker", "link"} <= kinds
    finally:
        replay.kill()
