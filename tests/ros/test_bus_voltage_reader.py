"""BusVoltageReader: a field device's PCC voltage from ``/grid/state``, with the bus position cached."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from pvq_msgs.msg import FeederState  # noqa: E402

from pvq_nodes.ros.convert import BusVoltageReader  # noqa: E402

pytestmark = pytest.mark.ros


def state(buses: list[int], v_pu: list[float]) -> FeederState:
    return FeederState(bus=buses, v_pu=v_pu)


def test_reads_its_bus_and_follows_a_changed_bus_order():
    read = BusVoltageReader(5)
    assert read(state([1, 2, 5, 9], [1.0, 0.99, 0.97, 0.95])) == pytest.approx(0.97)
    assert read(state([1, 2, 5, 9], [1.0, 0.99, 0.96, 0.95])) == pytest.approx(0.96)   # same position
    assert read(state([5, 1, 2], [0.93, 1.0, 0.99])) == pytest.approx(0.93)            # searched again
    assert read(state([1, 2, 5], [1.0, 0.99, 0.98])) == pytest.approx(0.98)


def test_a_state_without_the_bus_or_its_voltage_gives_none():
    read = BusVoltageReader(7)
    assert read(state([1, 2, 5], [1.0, 0.99, 0.97])) is None
    assert read(state([], [])) is None
    short = BusVoltageReader(5)
    assert short(state([1, 2, 5], [1.0, 0.99])) is None                                 # malformed: no crash
