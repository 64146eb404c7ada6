"""A run's results as pandas tables in sim time, for notebooks and scripts: ``load(run_dir)``.

Every table is indexed by sim time ``t_s`` (the messages' header stamps) and labelled by bus and device:
:attr:`RunResults.voltages_pu` has a column per bus (``bus 1``, ...); ``grid``, ``inverters``, ``meters``,
``commands`` and ``dispatches`` are long tables (one row per message, a ``bus`` column where there is one);
:meth:`RunResults.inverter` and :meth:`RunResults.meter` give one device's rows. ``summary`` is the run's
summary.json. Read from the run's bag with pvq's decoder (no ROS); a bag cut short by a killed recorder is
read up to its last complete message. Example: docs/examples/results.ipynb.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from .summary import RunSeries

__all__ = ["ResultsError", "RunResults", "load"]


class ResultsError(ValueError):
    """A folder that holds no run (the message names it and what is missing)."""


def _table(rows: list[Any]) -> pd.DataFrame:
    """Dataclass samples as a table indexed by ``t_s`` (an empty table when there are none)."""
    if not rows:
        return pd.DataFrame(index=pd.Index([], name="t_s"))
    frame = pd.DataFrame([dataclasses.asdict(r) for r in rows])
    return frame.set_index("t_s").sort_index(kind="stable")


@dataclass(frozen=True)
class RunResults:
    """One run's tables (see the module docstring)."""

    run_dir: Path
    summary: dict[str, Any]
    grid: pd.DataFrame
    voltages_pu: pd.DataFrame
    inverters: pd.DataFrame
    meters: pd.DataFrame
    commands: pd.DataFrame
    dispatches: pd.DataFrame

    def inverter(self, bus: int) -> pd.DataFrame:
        """The telemetry of the plant at ``bus``.

        :raises KeyError: no plant there (the message lists the plant buses)."""
        return self._device(self.inverters, bus, "plant")

    def meter(self, bus: int) -> pd.DataFrame:
        """The telemetry of the load meter at ``bus``.

        :raises KeyError: no meter there (the message lists the meter buses)."""
        return self._device(self.meters, bus, "meter")

    @staticmethod
    def _device(table: pd.DataFrame, bus: int, what: str) -> pd.DataFrame:
        buses = sorted(int(b) for b in table["bus"].unique()) if "bus" in table else []
        if int(bus) not in buses:
            raise KeyError(f"no {what} at bus {bus} in this run ({what} buses: {buses or 'none'})")
        return table[table["bus"] == int(bus)].drop(columns="bus")


def load(run_dir: str | Path) -> RunResults:
    """The results of the run in ``run_dir`` (a ``pvq run --out`` folder, or its ``bag`` folder).

    :raises ResultsError: no bag there.
    """
    from . import load_series

    folder = Path(run_dir).expanduser()
    bag = folder / "bag" if (folder / "bag").is_dir() else folder
    if not (bag / "metadata.yaml").exists() and not any(bag.glob("*.mcap")):
        raise ResultsError(f"{folder}: no run here (no bag folder with metadata.yaml or an .mcap file; give the "
                           f"folder `pvq run --out` wrote)")
    series = load_series(bag)
    summary_path = (bag.parent if bag.name == "bag" else folder) / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return from_series(series, bag.parent if bag.name == "bag" else folder, summary)


def from_series(series: RunSeries, run_dir: Path, summary: dict[str, Any] | None = None) -> RunResults:
    """The tables of a decoded run (:func:`pvq_nodes.report.load_series`)."""
    grid = _table(series.grid)
    voltages = pd.DataFrame(index=pd.Index([], name="t_s"))
    if series.grid:
        buses = series.grid[-1].bus
        voltages = pd.DataFrame([list(s.v_pu) + [float("nan")] * (len(buses) - len(s.v_pu)) for s in series.grid],
                                index=pd.Index([s.t_s for s in series.grid], name="t_s"),
                                columns=[f"bus {b}" for b in buses]).sort_index(kind="stable")
        grid = grid.drop(columns=["bus", "v_pu"])
    flat = lambda group: [s for samples in group.values() for s in samples]  # noqa: E731
    return RunResults(run_dir=Path(run_dir), summary=dict(summary or {}), grid=grid, voltages_pu=voltages,
                      inverters=_table(flat(series.inverters)), meters=_table(flat(series.meters)),
                      commands=_table(flat(series.commands)), dispatches=_table(series.dispatches))
