"""Figures of a run in the manner of thesis figures 5.1-5.12 (matplotlib, Agg backend, PNG files).

One figure per inverter, per meter, the utility Q, the bus voltages and, for experiments, the metrics; the
list and the axis ranges are in docs/bag.md (Reports). Generator convention for inverters and the utility,
load convention for loads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - the backend must be chosen first

from .summary import RunSeries  # noqa: E402

__all__ = ["RunMarks", "plot_bars", "plot_controllers", "plot_experiment", "plot_objective", "plot_observability",
           "plot_run"]

_DPI = 110
_SIZE_IN = (8.0, 4.0)


def _limits(values: Sequence[float], lo: float, hi: float) -> tuple[float, float]:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return lo, hi
    low, high = min(finite), max(finite)
    pad = 0.05 * max(high - low, abs(hi - lo) * 0.1, 1e-6)
    return min(lo, low - pad), max(hi, high + pad)


def _axes(title: str, ylabel: str, duration_s: float | None):
    fig, ax = plt.subplots(figsize=_SIZE_IN)
    ax.set_title(title)
    ax.set_xlabel("time (s, simulated)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if duration_s:
        ax.set_xlim(0.0, duration_s)
        ax.set_xticks([duration_s * k / 8 for k in range(9)])
    return fig, ax


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class RunMarks:
    """What a run's figures mark besides the data: breaker operations (a dash-dot line and its label), dispatch
    ticks (ticks along the bottom; left out beyond :data:`MAX_TICKS`), fault windows (shaded, labelled) and, on
    the voltage figure, the band (dashed)."""

    breaker_events: tuple[tuple[float, str], ...] = ()
    dispatch_s: tuple[float, ...] = ()
    fault_windows: tuple[tuple[float, float, str], ...] = ()
    v_band_pu: tuple[float, float] | None = None


#: more dispatch ticks than this are not drawn (they would fill the axis)
MAX_TICKS = 200


def _mark(ax: Any, marks: RunMarks | None) -> None:
    if marks is None:
        return
    for k, (t0, t1, label) in enumerate(marks.fault_windows):
        ax.axvspan(t0, t1, color="tab:orange", alpha=0.15, linewidth=0, label="fault" if k == 0 else None)
        ax.text(t0, 0.01, f" {label}", transform=ax.get_xaxis_transform(), va="bottom", fontsize="xx-small",
                color="tab:orange")
    for k, (t, label) in enumerate(marks.breaker_events):
        ax.axvline(t, color="tab:red", linestyle="-.", linewidth=0.8, label="breaker" if k == 0 else None)
        ax.text(t, 0.98, f"{label} ", transform=ax.get_xaxis_transform(), rotation=90, va="top", ha="right",
                fontsize="xx-small", color="tab:red")
    if 0 < len(marks.dispatch_s) <= MAX_TICKS:
        ax.plot(marks.dispatch_s, [0.0] * len(marks.dispatch_s), "|", color="grey", markersize=6,
                transform=ax.get_xaxis_transform(), label="dispatch")


def plot_run(series: RunSeries, out_dir: str | Path, *, title: str = "", duration_s: float | None = None,
             substation_bus: int | None = None, marks: RunMarks | None = None) -> list[Path]:
    """Write the figures of one run into ``out_dir``; returns their paths (a figure without data is skipped).
    Samples are drawn as steps (a sample holds until the next); ``marks`` adds breaker operations, dispatch
    ticks, fault windows and the voltage band."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prefix = f"{title}: " if title else ""
    written: list[Path] = []

    for bus, samples in sorted(series.inverters.items()):
        if not samples:
            continue
        t = [s.t_s for s in samples]
        fig, ax = _axes(f"{prefix}inverter at Bus{bus}", "power output (MW & Mvar)", duration_s)
        cap = [math.sqrt(max(0.0, s.s_rating_mva ** 2 - s.p_mw ** 2)) for s in samples]
        ax.plot(t, cap, ":", color="grey", linewidth=1, label="±sqrt(S²-P²)")
        ax.plot(t, [-c for c in cap], ":", color="grey", linewidth=1)
        ax.plot(t, [s.p_mw for s in samples], label=f"P{bus}", drawstyle="steps-post")
        ax.plot(t, [s.q_mvar for s in samples], label=f"Q{bus}", drawstyle="steps-post")
        commands = series.commands.get(bus, [])
        values = [s.p_mw for s in samples] + [s.q_mvar for s in samples]
        if commands:
            t_cmd = [c.t_s for c in commands] + ([t[-1]] if t[-1] > commands[-1].t_s else [])
            q_cmd = [c.q_mvar for c in commands] + ([commands[-1].q_mvar] if t[-1] > commands[-1].t_s else [])
            ax.step(t_cmd, q_cmd, where="post", linestyle="--", label=f"Qcmd{bus}")
            values += q_cmd
        else:
            ax.plot(t, [s.q_cmd_mvar for s in samples], "--", label=f"Qcmd{bus} (in force)")
        ax.set_ylim(*_limits(values, -1.0, 1.0))
        _mark(ax, marks)
        ax.legend(loc="lower right", fontsize="small", ncol=4)
        written.append(_save(fig, out / f"inverter_bus{bus}.png"))

    for bus, samples in sorted(series.meters.items()):
        if not samples:
            continue
        t = [s.t_s for s in samples]
        fig, ax = _axes(f"{prefix}load at Bus{bus}", f"Bus{bus} load (MW & Mvar)", duration_s)
        ax.plot(t, [s.p_mw for s in samples], label=f"P{bus}", drawstyle="steps-post")
        ax.plot(t, [s.q_mvar for s in samples], label=f"Q{bus}", drawstyle="steps-post")
        ax.set_ylim(*_limits([s.p_mw for s in samples] + [s.q_mvar for s in samples], -2.0, 10.0))
        _mark(ax, marks)
        ax.legend(loc="upper right", fontsize="small")
        written.append(_save(fig, out / f"load_bus{bus}.png"))

    if series.grid:
        t = [s.t_s for s in series.grid]
        q = [s.q_substation_mvar for s in series.grid]
        where = f"Bus{substation_bus}" if substation_bus is not None else "the substation"
        fig, ax = _axes(f"{prefix}reactive power supplied by the utility at {where}", "reactive power (Mvar)",
                        duration_s)
        ax.plot(t, q, label=f"Q{substation_bus if substation_bus is not None else ''}", drawstyle="steps-post")
        ax.set_ylim(*_limits(q, -6.0, 6.0))
        _mark(ax, marks)
        ax.legend(loc="upper right", fontsize="small")
        written.append(_save(fig, out / "utility_q.png"))

        fig, ax = _axes(f"{prefix}bus voltages", "voltage magnitude (pu)", duration_s)
        buses = series.grid[-1].bus
        for k, bus in enumerate(buses):
            ax.plot(t, [s.v_pu[k] if k < len(s.v_pu) else math.nan for s in series.grid], label=f"Bus{bus}",
                    drawstyle="steps-post")
        if marks is not None and marks.v_band_pu is not None:
            for k, limit in enumerate(marks.v_band_pu):
                ax.axhline(limit, color="black", linestyle="--", linewidth=0.8,
                           label=f"band {marks.v_band_pu[0]:g}-{marks.v_band_pu[1]:g} pu" if k == 0 else None)
        _mark(ax, marks)
        ax.legend(loc="best", fontsize="small", ncol=min(len(buses), 3))
        written.append(_save(fig, out / "bus_voltages.png"))
    return written


def plot_objective(with_support: RunSeries, without_support: RunSeries, out_dir: str | Path, *,
                   duration_s: float | None = None, substation_bus: int | None = None) -> Path:
    """``utility_q_comparison.png``: the utility's Q with and without inverter support (figures 5.11/5.12)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    where = f"Bus{substation_bus}" if substation_bus is not None else "the substation"
    fig, ax = _axes(f"reactive power supplied by the utility at {where}", "reactive power (Mvar)", duration_s)
    values: list[float] = []
    for series, label in ((without_support, "without inverter support"), (with_support, "with inverter support")):
        q = [s.q_substation_mvar for s in series.grid]
        ax.plot([s.t_s for s in series.grid], q, label=label)
        values += q
    ax.set_ylim(*_limits(values, -6.0, 6.0))
    ax.legend(loc="upper right", fontsize="small")
    return _save(fig, out / "utility_q_comparison.png")


#: The panels of the comm-loss metrics figure: record key and axis label.
EXPERIMENT_METRICS = (("energy_loss_kwh", "energy losses (kWh)"),
                      ("voltage_violation_pu_s", "voltage violation (pu·s)"),
                      ("utility_q_mvarh", "utility Q (Mvar·h)"),
                      ("max_command_age_s", "max command age (s)"),
                      ("recovery_s", "recovery time (s)"))


def plot_experiment(rows: Sequence[dict], series: dict[str, RunSeries | None], out_dir: str | Path) -> list[Path]:
    """Figures of a comm-loss experiment (see :mod:`pvq_nodes.launch.experiment`).

    :param rows: one metrics record per variant (``variant``, ``fault``, ``fallback``, the keys of
        :data:`EXPERIMENT_METRICS`, ``recovered``); baselines first.
    :param series: the decoded run of each variant by its key (None when its bag could not be read).

    The metrics figure has one panel per entry of :data:`EXPERIMENT_METRICS`; a faulted run that never
    recovered (``recovered`` false, ``recovery_s`` null) is marked "none" in the recovery panel, so that it is
    not mistaken for a fault without recovery time to show.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    labels = [str(r.get("variant")) for r in rows]
    metrics = EXPERIMENT_METRICS
    fig, axes = plt.subplots(len(metrics), 1, figsize=(9.0, 2.6 * len(metrics)), sharex=True)
    for ax, (key, ylabel) in zip(axes, metrics):
        values = [r.get(key) if isinstance(r.get(key), (int, float)) else math.nan for r in rows]
        colors = ["tab:green" if r.get("kind") == "baseline" else "tab:purple" if r.get("kind") == "local"
                  else "tab:red" if r.get("failed") else "tab:blue" for r in rows]
        ax.bar(range(len(rows)), values, color=colors)
        ax.set_ylabel(ylabel, fontsize="small")
        ax.grid(True, axis="y", alpha=0.3)
        if key == "recovery_s":
            for k, r in enumerate(rows):
                if r.get("kind") == "fault" and r.get("recovered") is False:
                    ax.text(k, 0.0, "none", ha="center", va="bottom", fontsize="x-small", color="tab:red")
    axes[-1].set_xticks(range(len(rows)))
    axes[-1].set_xticklabels(labels, rotation=40, ha="right", fontsize="small")
    axes[0].set_title("comm-loss experiment: green baselines, purple local strategies, blue faulted runs")
    written.append(_save(fig, out / "experiment_metrics.png"))

    faults = sorted({str(r.get("fault")) for r in rows if r.get("kind") == "fault"})
    for fault in faults:
        fig, ax = _axes(f"feeder losses under {fault}", "active losses (kW)", None)
        for r in rows:
            keep = r.get("kind") == "baseline" or r.get("fault") == fault
            run = series.get(str(r.get("variant")))
            if not keep or run is None or not run.grid:
                continue
            style = "--" if r.get("kind") == "baseline" else "-"
            ax.plot([s.t_s for s in run.grid], [s.losses_kw for s in run.grid], style, label=str(r.get("variant")))
        ax.legend(loc="best", fontsize="small")
        written.append(_save(fig, out / f"experiment_losses_{fault}.png"))
    return written


def plot_attacks(records: Sequence[dict], path: str | Path, *, title: str = "") -> Path:
    """``pvq experiment attacks``: per attack, with authentication on and off, the largest change of a Qcmd
    against the unattacked run and the losses against it; a detected attack's bar is hatched."""
    kinds = list(dict.fromkeys(r["attack"] for r in records))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 1.1 * len(kinds) + 2.0), 6.5), sharex=True)
    width = 0.38
    for panel, (key, label) in zip(axes, (("max_qcmd_change_mvar", "largest Qcmd change (Mvar)"),
                                          ("losses_vs_baseline_pct", "losses vs unattacked (%)"))):
        for offset, authenticated, colour in ((-width / 2, True, "tab:green"), (width / 2, False, "tab:red")):
            labelled = False
            for k, kind in enumerate(kinds):
                row = next((r for r in records if r["attack"] == kind and r["authenticated"] is authenticated),
                           None)
                value = None if row is None else row.get(key)
                if value is None:
                    continue
                panel.bar(k + offset, value, width, color=colour, hatch="//" if row["detected"] else None,
                          edgecolor="black", label=None if labelled else
                          "authentication " + ("on" if authenticated else "off"))
                labelled = True
        panel.set_ylabel(label)
        panel.axhline(0.0, color="black", linewidth=0.6)
        panel.grid(True, axis="y", alpha=0.3)
    axes[0].legend(loc="best", fontsize="small", title="hatched: detected", title_fontsize="small")
    axes[-1].set_xticks(range(len(kinds)), kinds, rotation=30, ha="right")
    if title:
        axes[0].set_title(title)
    return _save(fig, Path(path))


#: the panels of ``pvq experiment controllers``
CONTROLLER_METRICS = (("energy_loss_kwh", "energy losses (kWh)"),
                      ("voltage_violation_pu_s", "voltage violation (pu·s)"),
                      ("utility_q_mvarh", "utility Q (Mvar·h)"),
                      ("solve_ms_mean", "compute per dispatch (ms)"))
OBSERVABILITY_METRICS = (("loss_vs_perfect_pct", "losses vs perfect (%)"),
                         ("voltage_violation_pu_s", "voltage violation (pu·s)"),
                         ("v_error_mean_pu", "mean |V error| (pu)"), ("load_error_mean_mw", "mean |P load error| (MW)"))


def bar_axis_range(values: Sequence[float]) -> tuple[float, float] | None:
    """The y range of a bar panel whose values would all look alike from zero: when every finite value has
    one sign and their spread is under a quarter of the smallest magnitude, the range around them (a tenth of
    the spread, at least 0.5 % of the values, either side); None = from zero, as bars usually are."""
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < 2 or not (all(v > 0 for v in finite) or all(v < 0 for v in finite)):
        return None
    low, high = min(finite), max(finite)
    smallest = min(abs(low), abs(high))
    if high - low >= 0.25 * smallest:
        return None
    margin = max(0.1 * (high - low), 0.005 * smallest)
    return low - margin, high + margin


def _bar_label(value: Any, failed: bool) -> str:
    """What a bar says above it: its value, ``failed`` (the run failed: no value), ``n/a`` (not applicable
    to it, e.g. no dispatcher's compute time) or ``no value``."""
    if failed:
        return "failed"
    if value is None:
        return "n/a"
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return "no value"
    return f"{value:.4g}"


def plot_bars(records: Sequence[dict], out_dir: str | Path, *, by: str, metrics: Sequence[tuple[str, str]],
              title: str, name: str) -> Path:
    """Per metric, one bar group per value of ``by`` (in first-seen order), one bar per fault, each labelled
    with its value (or ``failed`` / ``n/a`` / ``no value``, where no bar is drawn: a zero bar says 0). A panel
    whose values would look alike from zero is drawn around them (:func:`bar_axis_range`) and says so in its
    label. Written to ``out_dir/name``."""
    groups = list(dict.fromkeys(str(r[by]) for r in records))
    faults = list(dict.fromkeys(str(r["fault"]) for r in records))
    fig, axes = plt.subplots(len(metrics), 1, figsize=(max(6.0, 1.3 * len(groups) + 2.0), 9.0), sharex=True)
    width = 0.8 / max(1, len(faults))
    for ax, (key, label) in zip(axes, metrics):
        drawn: list[tuple[float, Any, bool]] = []
        for j, fault in enumerate(faults):
            values = []
            for k, g in enumerate(groups):
                record = next((r for r in records if str(r[by]) == g and r["fault"] == fault), None)
                value = record.get(key) if record is not None else math.nan
                number = value if isinstance(value, (int, float)) and math.isfinite(value) else math.nan
                values.append(number)
                drawn.append((k - 0.4 + width * (j + 0.5), value, bool(record and record.get("failed"))))
            ax.bar([k - 0.4 + width * (j + 0.5) for k in range(len(groups))], values, width, label=fault)
        span = bar_axis_range([v for _, v, _ in drawn if isinstance(v, (int, float))])
        if span is not None:
            ax.set_ylim(*span)
            label += " (axis not from 0)"
        low, high = ax.get_ylim()
        ax.set_ylim(low, high + 0.18 * (high - low))                   # room for the labels above the bars
        bottom = low if span is not None else 0.0
        for x, value, failed in drawn:
            number = value if isinstance(value, (int, float)) and math.isfinite(value) else None
            text = _bar_label(value, failed)
            ax.text(x, number if number is not None else bottom, text, ha="center", va="bottom", rotation=90,
                    fontsize="xx-small", color="black" if number is not None else "tab:red",
                    style="normal" if number is not None else "italic")
        ax.set_ylabel(label, fontsize="small")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].legend(title="fault", fontsize="small")
    axes[-1].set_xticks(range(len(groups)))
    axes[-1].set_xticklabels([g.rsplit(":", 1)[-1] for g in groups], rotation=30, ha="right", fontsize="small")
    axes[0].set_title(title)
    return _save(fig, Path(out_dir) / name)


def plot_controllers(records: Sequence[dict], out_dir: str | Path) -> Path:
    """``pvq experiment controllers``: per metric, one bar group per controller, one bar per fault."""
    return plot_bars(records, out_dir, by="controller", metrics=CONTROLLER_METRICS,
                     title="controllers compared on one scenario", name="experiment_controllers.png")


def plot_observability(records: Sequence[dict], out_dir: str | Path) -> Path:
    """``pvq experiment observability``: per metric, one bar group per kind of knowledge, one bar per fault."""
    return plot_bars(records, out_dir, by="knowledge", metrics=OBSERVABILITY_METRICS,
                     title="what the dispatcher knows of the loads", name="experiment_observability.png")
