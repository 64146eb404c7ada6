"""Sampling the processes of a run from /proc: CPU seconds, peak RSS and PSS per process, machine-wide load.

:class:`ProcSampler` is a thread that follows every process whose command line holds a marker (the run's
params path) every :data:`SAMPLE_PERIOD_S`; :func:`wait_for_quiet` waits for the shared machine to calm down.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

SAMPLE_PERIOD_S = 0.5
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def _read_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` (None: it is gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()   # after "pid (comm) "; fields[0] is the state (field 3)
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime (14), stime (15)


def _read_memory_kb(pid: int) -> tuple[int, int, int] | None:
    """``(VmRSS, VmHWM, Pss)`` of ``pid`` in kB (Pss 0 when smaps_rollup is unreadable; None: it is gone)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    values = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            values[key] = int(rest.split()[0])
    if not values:
        return None
    pss = 0
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                pss = int(line.split()[1])
                break
    except OSError:
        pass
    return values.get("VmRSS", 0), values.get("VmHWM", 0), pss


def _machine_jiffies() -> tuple[int, int]:
    """(busy, total) jiffies of the whole machine from /proc/stat."""
    fields = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    total = sum(fields[:8])
    return total - idle, total


def machine_busy_share(seconds: float) -> float:
    """Share of all CPUs busy over the next ``seconds`` (every process of the machine)."""
    busy0, total0 = _machine_jiffies()
    time.sleep(seconds)
    busy1, total1 = _machine_jiffies()
    return (busy1 - busy0) / (total1 - total0) if total1 > total0 else math.nan


@dataclass
class ProcTrack:
    """What the sampler saw of one process."""

    pid: int
    name: str
    nodes: int                       # ROS nodes it hosts
    devices: int                     # field devices among them
    samples: list[tuple[float, float]] = field(default_factory=list)   # (monotonic s, cpu s)
    peak_rss_kb: int = 0             # VmHWM: the kernel's own peak resident set
    peak_pss_kb: int = 0             # largest proportional set size sampled (shared pages split between users)

    def cpu_at(self, t_s: float) -> float | None:
        """CPU seconds at monotonic time ``t_s`` (linear between samples, 0 before the first; None: no sample)."""
        if not self.samples:
            return None
        if t_s <= self.samples[0][0]:
            return 0.0 if t_s < self.samples[0][0] else self.samples[0][1]
        for (ta, ca), (tb, cb) in zip(self.samples, self.samples[1:]):
            if ta <= t_s <= tb:
                return ca + (t_s - ta) / (tb - ta) * (cb - ca) if tb > ta else cb
        return self.samples[-1][1]


class ProcSampler:
    """A thread that samples every process whose command line holds ``marker`` (the run's params path)."""

    def __init__(self, marker: str, names: dict[tuple[str, ...], tuple[str, int, int]],
                 period_s: float = SAMPLE_PERIOD_S) -> None:
        self._marker = marker.encode()
        self._names = names          # argv after the interpreter -> (process name, nodes, devices)
        self._period_s = period_s
        self.tracks: dict[int, ProcTrack] = {}
        self.machine: list[tuple[float, int, int]] = []   # (monotonic s, busy jiffies, total jiffies)
        self.wall_minus_monotonic_s = time.time() - time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="proc-sampler", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def _identify(self, argv: list[str]) -> tuple[str, int, int]:
        for key, value in self._names.items():      # the command's tail (a wrapper may come before "-m")
            if len(argv) >= len(key) and tuple(argv[-len(key):]) == key:
                return value
        return ("other: " + " ".join(argv[1:4]), 0, 0)

    def _scan(self) -> None:
        now = time.monotonic()
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            pid = int(entry.name)
            if pid not in self.tracks:
                try:
                    raw = Path(f"/proc/{pid}/cmdline").read_bytes()
                except OSError:
                    continue
                if self._marker not in raw:
                    continue
                argv = [part.decode(errors="replace") for part in raw.split(b"\0") if part]
                if len(argv) < 2 or argv[0].endswith("sh"):
                    continue                          # a shell wrapper: its exec'd python is what counts
                self.tracks[pid] = ProcTrack(pid, *self._identify(argv))
            track = self.tracks[pid]
            cpu = _read_cpu_s(pid)
            memory = _read_memory_kb(pid)
            if cpu is None or memory is None:
                continue
            track.samples.append((now, cpu))
            track.peak_rss_kb = max(track.peak_rss_kb, memory[0], memory[1])
            track.peak_pss_kb = max(track.peak_pss_kb, memory[2])
        busy, total = _machine_jiffies()
        self.machine.append((now, busy, total))

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._scan()
            except Exception as exc:  # noqa: BLE001 - a sampler hiccup must not end the run
                print(f"bench_scale: sampler: {type(exc).__name__}: {exc}", file=sys.stderr)
            self._stop.wait(self._period_s)
        self._scan()

    def machine_busy_share(self, t0: float, t1: float) -> float:
        """Share of all CPUs busy between monotonic t0 and t1 (every process of the machine)."""
        inside = [m for m in self.machine if t0 - self._period_s <= m[0] <= t1 + self._period_s]
        if len(inside) < 2:
            return math.nan
        busy = inside[-1][1] - inside[0][1]
        total = inside[-1][2] - inside[0][2]
        return busy / total if total > 0 else math.nan



def wait_for_quiet(busy_below: float, max_wait_s: float) -> float:
    """Wait (at most ``max_wait_s``) until the machine is less than ``busy_below`` busy over 3 s; the last share."""
    deadline = time.monotonic() + max_wait_s
    share = machine_busy_share(3.0)
    while share >= busy_below and time.monotonic() < deadline:
        print(f"bench_scale: machine {100 * share:.0f} % busy before the run; waiting for < "
              f"{100 * busy_below:.0f} %", flush=True)
        time.sleep(5.0)
        share = machine_busy_share(3.0)
    return share
