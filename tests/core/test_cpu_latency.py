"""The CPU latency limit a run may hold (``processes.cpu_latency_us``, pvq_nodes.launch.cpu_latency)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from pvq_nodes.launch.cpu_latency import (CPU_LATENCY_DEVICE, CpuLatencyRequest, cpuidle_driver,
                                          limit_in_force_us)


real_device = pytest.mark.skipif(not (CPU_LATENCY_DEVICE.exists() and os.access(CPU_LATENCY_DEVICE, os.W_OK)),
                                 reason=f"{CPU_LATENCY_DEVICE} is missing or not writable here (needs root)")


@real_device
def test_the_limit_is_in_force_while_held_and_dropped_on_close():
    before = limit_in_force_us()
    request = CpuLatencyRequest(0)
    with request:
        assert request.held and request.in_force_us == 0
        assert limit_in_force_us() == 0
    assert limit_in_force_us() == before
    record = request.record()
    assert record["requested_us"] == 0 and record["held"] is True and record["in_force_us"] == 0
    assert record["note"].startswith("held at 0 us")


@real_device
def test_a_larger_limit_does_not_loosen_a_smaller_one_held_elsewhere():
    with CpuLatencyRequest(0), CpuLatencyRequest(300) as loose:
        assert loose.held and loose.in_force_us == 0
        assert "no idle state slower than 300 us" in loose.note or "no cpuidle driver" in loose.note


def test_a_machine_without_the_device_runs_without_the_limit_and_says_why(tmp_path):
    request = CpuLatencyRequest(0, device=tmp_path / "cpu_dma_latency").open()
    assert not request.held and request.in_force_us is None
    assert request.note == f"not held: {tmp_path / 'cpu_dma_latency'} does not exist (a kernel without PM QoS)"
    request.close()   # nothing to close: no error


def test_without_a_cpuidle_driver_the_note_says_the_limit_cannot_help(tmp_path):
    device = tmp_path / "device"
    device.write_bytes(b"")
    driver = tmp_path / "current_driver"
    driver.write_text("none\n")
    with CpuLatencyRequest(0, device=device, driver_path=driver) as request:
        assert request.held
        assert "no cpuidle driver (none)" in request.note and "cannot shorten" in request.note
    assert device.read_bytes() == struct.pack("=i", 0)   # the 32-bit limit, as the kernel reads it


def test_an_unreadable_device_gives_no_limit_value(tmp_path):
    assert limit_in_force_us(tmp_path / "missing") is None


def test_the_driver_is_read_from_sysfs(tmp_path):
    assert cpuidle_driver(tmp_path / "missing") is None
    (tmp_path / "d").write_text("haltpoll\n")
    assert cpuidle_driver(tmp_path / "d") == "haltpoll"
    if Path("/sys/devices/system/cpu/cpuidle/current_driver").exists():
        assert cpuidle_driver()


@pytest.mark.parametrize("value", [-1, 1_000_001, 2.5, True, "0"])
def test_a_bad_limit_is_refused_naming_the_value(value):
    with pytest.raises(ValueError, match=r"0\.\.1000000, got " + repr(value).replace(".", r"\.")):
        CpuLatencyRequest(value)
