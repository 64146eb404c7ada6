"""The HMI page in a real headless Chromium (issue 19), fed by an :class:`HmiView` without DDS: a generated
1,000-bus feeder is drawn whole, a bus search zooms onto the bus and shows its voltage as the power flow found
it, and a breaker event and a link loss appear in the page's event list and tables. The page is read-only: a
WebSocket client's message changes nothing."""

from __future__ import annotations

import json
import threading
from types import SimpleNamespace as Msg
from urllib.request import urlopen

import numpy as np
import pytest

from pvq_nodes.core.network import radial_feeder
from pvq_nodes.core.powerflow import solve_power_flow
from pvq_nodes.ros.hmi.server import HmiServer
from pvq_nodes.ros.hmi.view import HmiView
from tests.system.browser import READ_PAGE, chromium, wait_until

pytestmark = pytest.mark.browser


def header(t_s: float) -> Msg:
    return Msg(stamp=Msg(sec=int(t_s), nanosec=round((t_s % 1) * 1e9)), frame_id="")


@pytest.fixture(scope="module")
def feeder():
    network = radial_feeder(1000, seed=7)
    result = solve_power_flow(network)
    view, lock = HmiView(network, title="radial 1000", duration_s=10.0), threading.Lock()
    v = result.v_mag_pu
    angle = np.rad2deg(np.angle(result.v))
    view.take("/grid/state", Msg(header=header(1.0), converged=True, bus=list(network.bus_numbers), v_pu=list(v),
                                 angle_deg=list(angle), v_substation_pu=float(v[0]), p_substation_mw=1.0,
                                 q_substation_mvar=0.5, losses_kw=10.0, losses_kvar=5.0, setpoints_rejected=0))
    server = HmiServer(view, lock, port=0, period_s=0.1).start()
    yield network, result, view, lock, server
    server.stop()


def test_a_1000_bus_feeder_is_drawn_whole_and_a_search_zooms_onto_the_bus(feeder):
    network, result, _, _, server = feeder
    with chromium() as page:
        page.get(server.url)
        wait_until(page, lambda p: p.execute_script(READ_PAGE)["grid_t"] == "1", 30, "the grid state")
        drawn = page.execute_script("return document.getElementById('diagram').data[2].x.length")
        assert drawn == network.n_bus
        page.find_element("id", "bus-search").send_keys("777\n")
        shown = wait_until(page, lambda p: p.execute_script(READ_PAGE)["selected_v"], 10, "bus 777's voltage")
        assert float(shown) == result.v_mag_pu[network.bus_index(777)]
        x_range = page.execute_script("return document.getElementById('diagram').layout.xaxis.range")
        x_777 = HmiView(network).feeder()["buses"][network.bus_index(777)]["x"]
        assert x_range[0] < x_777 < x_range[1] and x_range[1] - x_range[0] < 0.5 * drawn
        page.find_element("id", "bus-search").clear()
        page.find_element("id", "bus-search").send_keys("no-such-bus\n")
        assert "no bus no-such-bus" in page.find_element("id", "search-message").text


def test_a_breaker_event_and_a_link_loss_appear_on_the_page(feeder):
    network, _, view, lock, server = feeder
    with chromium() as page:
        page.get(server.url)
        wait_until(page, lambda p: p.execute_script(READ_PAGE)["grid_t"] == "1", 30, "the grid state")
        with lock:
            for t_s, closed in ((1.2, True), (1.4, False)):
                view.take("/meter/bus9/telemetry", Msg(header=header(t_s), p_mw=0.1, q_mvar=0.05, v_pu=0.99,
                                                       breaker_names=["BRK9"], breaker_closed=[closed]))
            view.take("/faults/link_state", Msg(header=header(1.5), link="meter/bus9", direction="uplink", state=1,
                                                loss_pct=0.0, latency_s=0.0, delivered=5, dropped=2))
        shown = wait_until(page, lambda p: (lambda r: r if len(r["events"]) >= 2 else None)(
            p.execute_script(READ_PAGE)), 10, "two events")
        assert ["breaker", "breaker 1.40 s: BRK9 at bus 9 opened"] in shown["events"]
        assert ["link", "link 1.50 s: meter/bus9 uplink: up -> down"] in shown["events"]
        cells = page.execute_script(   # one read: the tables are redrawn at every push
            "return [document.querySelector('#meters [data-breaker=BRK9]').textContent,"
            "        document.querySelector(\"#links tr[data-link='meter/bus9 uplink'] td.down\").textContent]")
        assert cells == ["BRK9 open", "down"]


def test_the_page_is_read_only(feeder):
    _, _, view, _, server = feeder
    before = json.loads(urlopen(f"{server.url}state.json", timeout=10).read())
    with chromium() as page:
        page.get(server.url)
        wait_until(page, lambda p: p.execute_script(READ_PAGE)["connection"] == "connected", 30, "a connection")
        page.execute_script("const ws = new WebSocket(`ws://${location.host}/ws`);"
                            "ws.onopen = () => ws.send(JSON.stringify({op: 'breaker', bus: 9, close: true}));")
        page.execute_script("return new Promise((done) => setTimeout(done, 500))")
    after = json.loads(urlopen(f"{server.url}state.json", timeout=10).read())
    assert after["messages"] == before["messages"] and after["meters"] == before["meters"]
