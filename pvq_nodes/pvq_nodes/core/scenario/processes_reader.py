"""Reader of the ``processes`` section: one process per node, or field devices grouped into shared
processes; realtime scheduling; the CPU wake-up latency limit. A grouped device cannot be killed by
``faults.events`` (its process holds other devices).
"""

from __future__ import annotations

from typing import Any, Sequence

from ..fault_events import ProcessEvent
from ..names import inverter_node_bus
from ..profiles import short_repr
from .fields import FieldReader
from .model import (CPU_LATENCY_MAX_US, DEFAULT_DEVICES_PER_PROCESS, MAX_DEVICES_PER_PROCESS, PROCESS_MODES,
                    ProcessLayout)

__all__ = ["read_processes"]

_PROCESSES_KEYS = ("mode", "devices_per_process", "realtime", "cpu_latency_us", "device_services")


def read_processes(value: Any, events: Sequence[ProcessEvent], ctx: FieldReader) -> ProcessLayout:
    """The ``processes`` section (see :class:`ProcessLayout`); a scheduled kill of a grouped device is refused,
    since it would take the other devices of its process down with it."""
    at = ("processes",)
    raw = ctx.mapping(value if value is not None else {}, at, _PROCESSES_KEYS)
    mode = ctx.string(raw.get("mode", "per_node"), at + ("mode",))
    if mode not in PROCESS_MODES:
        raise ctx.error(at + ("mode",), f"must be one of {', '.join(PROCESS_MODES)}, got {short_repr(mode)}")
    size = ctx.integer(raw.get("devices_per_process", DEFAULT_DEVICES_PER_PROCESS), at + ("devices_per_process",))
    if not 1 <= size <= MAX_DEVICES_PER_PROCESS:
        raise ctx.error(at + ("devices_per_process",), f"must be within 1..{MAX_DEVICES_PER_PROCESS}, got {size}")
    realtime = ctx.boolean(raw.get("realtime", True), at + ("realtime",))
    cpu_latency_us = raw.get("cpu_latency_us")
    if cpu_latency_us is not None:
        cpu_latency_us = ctx.integer(cpu_latency_us, at + ("cpu_latency_us",))
        if not 0 <= cpu_latency_us <= CPU_LATENCY_MAX_US:
            raise ctx.error(at + ("cpu_latency_us",), f"must be within 0..{CPU_LATENCY_MAX_US} microseconds "
                                                      f"(or left out: no limit), got {cpu_latency_us}")
    device_services = ctx.boolean(raw.get("device_services", False), at + ("device_services",))
    layout = ProcessLayout(mode=mode, devices_per_process=size, realtime=realtime, cpu_latency_us=cpu_latency_us,
                           device_services=device_services)
    if layout.grouped:
        for k, event in enumerate(events):
            if inverter_node_bus(event.node) is not None or event.node.startswith("meter_bus"):
                raise ctx.error(("faults", "events", k, "node"),
                                f"{event.node} shares a process with other devices (processes.mode grouped); "
                                f"kill it in a per_node run, or kill the dispatcher/solver instead")
    return layout
