"""``pvq bag plot``'s panels (issue 19): x in sim time from the header stamps, array elements named by bus, y
labels with the unit of the field's name, steps rather than ramps."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from pvq_nodes.report.bag_plot import PanelError, draw_panels, field_panel, unit_of


@dataclass
class Stamp:
    sec: int
    nanosec: int


@dataclass
class Header:
    stamp: Stamp


@dataclass
class Telemetry:
    header: Header
    bus: int
    auth_tag: np.ndarray


@dataclass
class State:
    header: Header
    bus: np.ndarray
    v_pu: np.ndarray
    losses_kw: float
    load_bus: np.ndarray = field(default_factory=lambda: np.array([4, 6], dtype=np.uint32))
    load_p_mw: np.ndarray = field(default_factory=lambda: np.array([1.0, 3.0]))
    status: str = "ok"


def rows(stamped: bool = True):
    out = []
    for k in range(3):
        stamp = Stamp(0, 20_000_000 * (k + 1)) if stamped else Stamp(0, 0)
        out.append((5_000_000_000 + k * 300_000_000,
                    State(Header(stamp), np.array([1, 3, 5], dtype=np.uint32), np.array([1.0, 0.99, 0.98 - k / 100]),
                          70.0 + k)))
    return out


def test_units_come_from_the_field_names():
    assert unit_of("v_pu") == "pu" and unit_of("losses_kw") == "kW" and unit_of("q_mvar") == "Mvar"
    assert unit_of("header.stamp.sec") == "" and unit_of("utility_q_mvarh") == "Mvar·h"
    assert unit_of("voltage_violation_pu_s") == "pu·s" and unit_of("iterations") == ""


def test_sim_time_from_stamps_and_buses_name_the_lines():
    panel = field_panel("/grid/state", "v_pu", rows(), start_ns=5_000_000_000)
    assert panel.times_s.tolist() == pytest.approx([0.02, 0.04, 0.06])
    assert panel.xlabel.startswith("sim time")
    assert panel.labels == ("bus 1", "bus 3", "bus 5") and panel.ylabel == "v_pu (pu)"
    assert panel.data.shape == (3, 3) and panel.data[2, 2] == pytest.approx(0.96)
    loads = field_panel("/estimator/state", "load_p_mw", rows(), start_ns=5_000_000_000)
    assert loads.labels == ("bus 4", "bus 6") and loads.ylabel == "load_p_mw (MW)"


def test_a_scalar_bus_field_names_no_array():
    sample = Telemetry(Header(Stamp(0, 20_000_000)), 5, np.array([1, 2, 3], dtype=np.uint8))
    panel = field_panel("/inverter/bus5/telemetry", "auth_tag", [(0, sample)], start_ns=0)
    assert panel.labels == ("auth_tag[0]", "auth_tag[1]", "auth_tag[2]")


def test_receive_time_when_asked_or_when_there_are_no_stamps():
    asked = field_panel("/grid/state", "losses_kw", rows(), start_ns=5_000_000_000, time="receive")
    assert asked.times_s.tolist() == pytest.approx([0.0, 0.3, 0.6]) and asked.xlabel.startswith("receive time")
    unstamped = field_panel("/grid/state", "losses_kw", rows(stamped=False), start_ns=5_000_000_000)
    assert unstamped.xlabel.startswith("receive time")


def test_a_text_field_is_refused_and_a_figure_is_drawn(tmp_path):
    with pytest.raises(PanelError, match="status is not numeric"):
        field_panel("/grid/state", "status", rows(), start_ns=0)
    out = draw_panels([field_panel("/grid/state", "v_pu", rows(), start_ns=0)], tmp_path / "p.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
