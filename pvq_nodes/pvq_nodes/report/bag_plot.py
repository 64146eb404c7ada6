"""``pvq bag plot``'s panels: the numeric fields of a topic's decoded messages against sim time, drawn.

:func:`field_panel` turns one field of a topic's ``(receive time ns, message)`` rows into a :class:`Panel`: x is
each message's header stamp (sim time) when the messages carry one, else the receive time since the bag's
start; an array field is one line per element, named by the message's parallel bus array (``bus``, or
``load_bus`` for ``load_*`` fields) where there is one; the y label carries the unit its name ends in. Samples
are drawn as steps (a sample holds until the next), so a load step is a step, not a ramp. No ROS.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["Panel", "PanelError", "draw_panels", "field_panel", "unit_of"]

#: field-name endings and their units (the project's naming: units in names)
UNITS = (("_mvarh", "Mvar·h"), ("_kwh", "kWh"), ("_mvar", "Mvar"), ("_mva", "MVA"), ("_mw", "MW"), ("_kw", "kW"),
         ("_pu_s", "pu·s"), ("_pu", "pu"), ("_deg", "deg"), ("_ms", "ms"), ("_s", "s"), ("_w_m2", "W/m²"),
         ("_c", "°C"), ("_pct", "%"))


class PanelError(ValueError):
    """A field that cannot be plotted (the message says which and why)."""


@dataclass(frozen=True)
class Panel:
    topic: str
    path: str
    times_s: np.ndarray
    data: np.ndarray                # one column per line
    labels: tuple[str, ...]
    ylabel: str
    xlabel: str


def unit_of(path: str) -> str:
    """The unit a field's name ends in (``v_pu`` -> ``pu``), ``""`` when it names none."""
    name = path.rsplit(".", 1)[-1]
    for ending, unit in UNITS:
        if name.endswith(ending):
            return unit
    return ""


def _value(msg: Any, path: str) -> Any:
    value = msg
    for name in path.split("."):
        value = getattr(value, name)
    return value


def _stamp_ns(msg: Any) -> int | None:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _bus_labels(msg: Any, path: str, width: int) -> list[str] | None:
    """``bus N`` names for the elements of an array field, from a parallel bus array of the same length."""
    name = path.rsplit(".", 1)[-1]
    parent = _value(msg, path.rsplit(".", 1)[0]) if "." in path else msg
    for candidate in (("load_bus",) if name.startswith("load_") else ()) + ("bus", "area_bus"):
        buses = getattr(parent, candidate, None)
        if (candidate != name and hasattr(buses, "__len__") and not isinstance(buses, (str, bytes))
                and len(buses) == width):
            return [f"bus {int(b)}" for b in buses]
    return None


def field_panel(topic: str, path: str, rows: Sequence[tuple[int, Any]], start_ns: int, *,
                time: str = "stamp") -> Panel:
    """One field of a topic's ``(receive time ns, message)`` rows as a panel.

    :param time: ``stamp`` (the header stamp, sim time, when every message has a non-zero one; else receive
        time) or ``receive`` (since ``start_ns``, the bag's start).
    :raises PanelError: a field that is not numeric.
    """
    values = [_value(msg, path) for _, msg in rows]
    stamps = [_stamp_ns(msg) for _, msg in rows]
    if time == "stamp" and all(s is not None for s in stamps) and any(stamps):
        times_s = np.array([s * 1e-9 for s in stamps])
        xlabel = "sim time (header stamp, s)"
    else:
        times_s = np.array([(t - start_ns) * 1e-9 for t, _ in rows])
        xlabel = "receive time since the start of the bag (s)"
    first = values[0]
    if isinstance(first, np.ndarray):
        if first.dtype.kind not in "biuf":
            raise PanelError(f"topic {topic}: field {path} is not numeric ({first.dtype})")
        width = max(len(v) for v in values)
        data = np.full((len(values), width), np.nan)
        for k, v in enumerate(values):
            data[k, :len(v)] = v
        labels = _bus_labels(rows[0][1], path, width) or [f"{path}[{i}]" for i in range(width)]
    elif isinstance(first, (bool, int, float, np.number, np.bool_)):
        data = np.array(values, dtype=float).reshape(-1, 1)
        labels = [path]
    else:
        raise PanelError(f"topic {topic}: field {path} is not numeric ({type(first).__name__})")
    unit = unit_of(path)
    return Panel(topic, path, times_s, data, tuple(labels), f"{path} ({unit})" if unit else path, xlabel)


def draw_panels(panels: Sequence[Panel], out: Path) -> Path:
    """One panel under the other, the samples as steps; the x label is the last panel's.

    :raises OSError: ``out`` cannot be written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False, figsize=(9, 2.2 * len(panels) + 0.8))
    try:
        for ax, panel in zip(axes[:, 0], panels):
            for column, label in enumerate(panel.labels):
                ax.plot(panel.times_s, panel.data[:, column], label=label, linewidth=1.0, drawstyle="steps-post")
            ax.set_title(panel.topic, fontsize=9)
            ax.set_ylabel(panel.ylabel, fontsize=8)
            ax.grid(True, alpha=0.3)
            if 1 < len(panel.labels) <= 12:
                ax.legend(fontsize=7, loc="best")
        axes[-1, 0].set_xlabel(panels[-1].xlabel)
        fig.tight_layout()
        fig.savefig(out, dpi=110)
    finally:
        plt.close(fig)
    return out
