"""Figures of a study run (many devices, hours of sim time): the grid as a whole rather than device by device.

:func:`plot_study` writes ``losses.png`` (feeder losses, kW, against time), ``voltage_envelope.png`` (the lowest
and highest bus voltage at each sample against the tightest bus limits), ``utility_pq.png`` (the substation's P
and Q), ``plant_q_heatmap.png`` (each plant's Q as a share of what its capability left it, -1..1, against
time) and ``voltage_profile.png`` (bus voltages against their distance in branches from the substation, at the
sim times asked for, else at the samples of the day's lowest and highest voltage and the middle of the run).
:func:`is_study` says when a run gets these instead of :func:`~pvq_nodes.report.plots.plot_run`'s per-device
figures. Time axes are in hours from two hours of sim time on. Generator convention for plants and the utility.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - the backend must be chosen first

from ..core.network import Network  # noqa: E402
from .integrals import sample_at  # noqa: E402
from .plots import _save  # noqa: E402 - one way to write a figure for every report
from .summary import GridSample, RunSeries  # noqa: E402

__all__ = ["MAX_DEVICE_FIGURES", "feeder_depth", "is_study", "plot_study", "profile_states"]

#: More field devices than this: a run gets the study figures (one figure per device would be hundreds).
MAX_DEVICE_FIGURES = 12
_SIZE_IN = (9.0, 4.0)
_HOURS_FROM_S = 7200.0


def is_study(series: RunSeries) -> bool:
    """True for a run with more than :data:`MAX_DEVICE_FIGURES` plants and meters."""
    return len(series.inverters) + len(series.meters) > MAX_DEVICE_FIGURES


def feeder_depth(network: Network) -> dict[int, int]:
    """Each bus's distance from the slack bus in branches (breadth first; unreachable buses left out)."""
    adjacent: dict[int, list[int]] = {}
    for br in network.branches:
        adjacent.setdefault(br.from_bus, []).append(br.to_bus)
        adjacent.setdefault(br.to_bus, []).append(br.from_bus)
    slack = network.slack_bus.number
    depth = {slack: 0}
    queue = deque([slack])
    while queue:
        bus = queue.popleft()
        for other in adjacent.get(bus, ()):
            if other not in depth:
                depth[other] = depth[bus] + 1
                queue.append(other)
    return depth


def _time_axis(duration_s: float | None, times_s: Sequence[float]) -> tuple[float, str]:
    span = duration_s or (max(times_s) if times_s else 0.0)
    return (3600.0, "time (h, simulated)") if span >= _HOURS_FROM_S else (1.0, "time (s, simulated)")


def _figure(title: str, ylabel: str, xlabel: str):
    fig, ax = plt.subplots(figsize=_SIZE_IN)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def plot_study(series: RunSeries, network: Network, out_dir: str | Path, *, title: str = "",
               duration_s: float | None = None, profile_at_s: Sequence[float] = ()) -> list[Path]:
    """Write the study figures of one run into ``out_dir``; returns their paths (none without grid states).
    ``profile_at_s``: the sim times of the voltage profiles (the grid state in force at each: the last sample
    at or before it)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = [s for s in series.grid if s.v_pu]
    if not grid:
        return []
    prefix = f"{title}: " if title else ""
    unit, xlabel = _time_axis(duration_s, [s.t_s for s in grid])
    t = [s.t_s / unit for s in grid]
    written = []

    fig, ax = _figure(f"{prefix}feeder losses", "active losses (kW)", xlabel)
    ax.plot(t, [s.losses_kw for s in grid])
    written.append(_save(fig, out / "losses.png"))

    v_min = max(b.v_min_pu for b in network.buses)      # the tightest limits any bus has
    v_max = min(b.v_max_pu for b in network.buses)
    fig, ax = _figure(f"{prefix}voltage envelope over all buses", "voltage magnitude (pu)", xlabel)
    ax.fill_between(t, [min(s.v_pu) for s in grid], [max(s.v_pu) for s in grid], alpha=0.35, label="min..max")
    ax.axhline(v_min, color="red", linestyle="--", linewidth=1, label=f"limits {v_min:g} / {v_max:g} pu")
    ax.axhline(v_max, color="red", linestyle="--", linewidth=1)
    ax.legend(loc="best", fontsize="small")
    written.append(_save(fig, out / "voltage_envelope.png"))

    fig, ax = _figure(f"{prefix}utility at the substation", "MW & Mvar (generator convention)", xlabel)
    ax.plot(t, [s.p_substation_mw for s in grid], label="P")
    ax.plot(t, [s.q_substation_mvar for s in grid], label="Q")
    ax.legend(loc="best", fontsize="small")
    written.append(_save(fig, out / "utility_pq.png"))

    plants = sorted(b for b, samples in series.inverters.items() if samples)
    if plants:
        written.append(_heatmap(series, plants, unit, xlabel, prefix, out / "plant_q_heatmap.png"))

    depth = feeder_depth(network)
    picks = profile_states(grid, profile_at_s, unit)
    fig, ax = _figure(f"{prefix}voltage along the feeder", "voltage magnitude (pu)",
                      "distance from the substation (branches)")
    for label, sample in picks.items():
        points = sorted((depth[b], v) for b, v in zip(sample.bus, sample.v_pu) if b in depth)
        ax.plot([d for d, _ in points], [v for _, v in points], ".", alpha=0.7,
                label=f"{label}, t = {sample.t_s / unit:.4g} {'h' if unit > 1 else 's'}")
    ax.axhline(v_min, color="red", linestyle="--", linewidth=1)
    ax.axhline(v_max, color="red", linestyle="--", linewidth=1)
    ax.legend(loc="best", fontsize="small")
    written.append(_save(fig, out / "voltage_profile.png"))
    return written


def profile_states(grid: Sequence[GridSample], profile_at_s: Sequence[float] = (), unit_s: float = 1.0
                   ) -> dict[str, GridSample]:
    """The grid samples the voltage profile shows, by legend label: at each of ``profile_at_s`` the one in
    force (the last at or before it; the first when none is), else the lowest and highest voltage and the
    middle of the run. ``unit_s``: the labels' time unit (3600 = hours)."""
    if not profile_at_s:
        return {"lowest voltage": min(grid, key=lambda s: min(s.v_pu)), "highest voltage":
                max(grid, key=lambda s: max(s.v_pu)), "middle of the run": grid[len(grid) // 2]}
    times = [s.t_s for s in grid]
    return {f"at {t_s / unit_s:.4g} {'h' if unit_s > 1 else 's'}": sample_at(times, grid, t_s) or grid[0]
            for t_s in profile_at_s}


def _heatmap(series: RunSeries, plants: list[int], unit: float, xlabel: str, prefix: str, path: Path) -> Path:
    """Each plant's Q over what its capability left it (+-1 = all of it), as rows against sample time."""
    times = sorted({s.t_s for b in plants for s in series.inverters[b]})
    column = {t: k for k, t in enumerate(times)}
    grid = [[math.nan] * len(times) for _ in plants]
    for row, bus in enumerate(plants):
        for s in series.inverters[bus]:
            share = s.q_mvar / s.q_available_mvar if s.q_available_mvar > 1e-12 else 0.0
            grid[row][column[s.t_s]] = max(-1.0, min(1.0, share))
    fig, ax = plt.subplots(figsize=(_SIZE_IN[0], max(3.0, min(10.0, 0.08 * len(plants) + 2.0))))
    extent = (times[0] / unit, times[-1] / unit, len(plants) - 0.5, -0.5)
    image = ax.imshow(grid, aspect="auto", cmap="RdBu", vmin=-1.0, vmax=1.0, extent=extent,
                      interpolation="nearest")
    ax.set_title(f"{prefix}plant Q as a share of its capability sqrt(S² - P²)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("plant (bus)")
    step = max(1, len(plants) // 20)
    ax.set_yticks(range(0, len(plants), step))
    ax.set_yticklabels([str(plants[k]) for k in range(0, len(plants), step)], fontsize="small")
    fig.colorbar(image, ax=ax, label="Q / Q available (+ supplies vars)")
    return _save(fig, path)
