"""A CPU wake-up latency limit held for the length of a run (scenario ``processes.cpu_latency_us``).

Linux PM QoS: while this process holds ``/dev/cpu_dma_latency`` open with a limit written to it, the cpuidle
governor chooses no idle state whose exit latency is above it; the kernel drops the request when the file is
closed, also when the process dies (docs/architecture.md, "Scheduling"). Needs root; refused, or without the
device, the run goes on without the limit and :class:`CpuLatencyRequest` says why.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pvq_nodes.core.scenario import CPU_LATENCY_MAX_US

#: The PM QoS device of the CPU latency limit.
CPU_LATENCY_DEVICE = Path("/dev/cpu_dma_latency")
#: Where the kernel names the cpuidle driver in use.
CPUIDLE_DRIVER_PATH = Path("/sys/devices/system/cpu/cpuidle/current_driver")


def cpuidle_driver(path: Path = CPUIDLE_DRIVER_PATH) -> str | None:
    """The cpuidle driver in use (``haltpoll``, ``intel_idle``, ``acpi_idle``, ``none``), or None if unknown."""
    try:
        return path.read_text(encoding="utf-8").strip() or None
    except OSError:
        return None


def limit_in_force_us(device: Path = CPU_LATENCY_DEVICE) -> int | None:
    """The CPU latency limit in force now, every holder's smallest (2,000,000,000: none); None if unreadable.
    Opening the device to read it adds a request of 'no limit', which changes nothing."""
    try:
        fd = os.open(device, os.O_RDONLY)
    except OSError:
        return None
    try:
        raw = os.read(fd, 4)
    except OSError:
        return None
    finally:
        os.close(fd)
    return struct.unpack("=i", raw)[0] if len(raw) == 4 else None


@dataclass
class CpuLatencyRequest:
    """Holds ``latency_us`` as the CPU latency limit from :meth:`open` to :meth:`close` (a context manager).

    :ivar held: the request is in force (the device took it).
    :ivar in_force_us: the limit the device reported back once the request was made (every holder's smallest).
    :ivar note: one line on what the request does here, or why it was not made.
    """

    latency_us: int
    device: Path = CPU_LATENCY_DEVICE
    driver_path: Path = CPUIDLE_DRIVER_PATH
    held: bool = False
    in_force_us: int | None = None
    note: str = ""
    _fd: int | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.latency_us, bool) or not isinstance(self.latency_us, int) \
                or not 0 <= self.latency_us <= CPU_LATENCY_MAX_US:
            raise ValueError(f"CPU latency limit must be an integer number of microseconds within "
                             f"0..{CPU_LATENCY_MAX_US}, got {self.latency_us!r}")

    def open(self) -> CpuLatencyRequest:
        """Make the request; never raises for a machine that cannot take it (see :attr:`note`)."""
        if self._fd is not None:
            return self
        try:
            fd = os.open(self.device, os.O_RDWR)
        except FileNotFoundError:
            self.note = f"not held: {self.device} does not exist (a kernel without PM QoS)"
            return self
        except PermissionError:
            self.note = f"not held: no permission to write {self.device} (needs root)"
            return self
        except OSError as exc:
            self.note = f"not held: cannot open {self.device}: {exc.strerror or exc}"
            return self
        try:
            os.write(fd, struct.pack("=i", self.latency_us))
        except OSError as exc:
            os.close(fd)
            self.note = f"not held: {self.device} refused {self.latency_us} us: {exc.strerror or exc}"
            return self
        self._fd, self.held = fd, True
        self.in_force_us = limit_in_force_us(self.device)
        driver = cpuidle_driver(self.driver_path)
        if driver in (None, "none"):
            self.note = (f"held at {self.latency_us} us, but this machine's CPUs have no cpuidle driver "
                         f"({'unknown' if driver is None else 'none'}): idle is the hypervisor's or firmware's "
                         f"halt, which the limit cannot shorten")
        else:
            self.note = (f"held at {self.latency_us} us ({self.device}, cpuidle driver {driver}): idle CPUs "
                         + ("poll instead of halting" if self.latency_us == 0
                            else f"take no idle state slower than {self.latency_us} us to leave"))
        return self

    def close(self) -> None:
        """Drop the request (the kernel drops it with the file)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def record(self) -> dict[str, Any]:
        """What summary.json says of the request."""
        return {"requested_us": self.latency_us, "held": self.held, "in_force_us": self.in_force_us,
                "cpuidle_driver": cpuidle_driver(self.driver_path), "note": self.note}

    def __enter__(self) -> CpuLatencyRequest:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
