"""Profiles from table files: a column of a CSV or Parquet file as a :class:`~pvq_nodes.core.profiles.Profile`.

A scenario may take a device's input from a table instead of inline breakpoints::

    irradiance_w_m2: {file: weather.csv, column: ghi_w_m2}               # linear between rows
    profile: {file: loads.csv, p_column: p4_mw, q_column: q4_mvar, hold: step, time_column: time,
              start: "2016-06-01T00:00:00"}

The time column (``time_column``, default ``t_s``) holds seconds, or ISO 8601 timestamps counted from ``start``
(default: the first row). ``hold: linear`` interpolates between rows; ``hold: step`` holds each row's value
until the next row (as SimBench's 15-minute values are meant), written as breakpoints a microsecond before
each change. ``scale`` multiplies every value. A ``.parquet`` file (read with pyarrow) may hold the times as
numbers or as timestamps (naive ones are UTC). Errors name the file, the column and the row. No ROS.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
from pathlib import Path
from typing import Mapping, Sequence

from .profiles import Profile

__all__ = ["HOLDS", "STEP_EDGE_S", "TableError", "TableSpec", "read_columns", "spec_from_mapping", "table_profile"]

HOLDS = ("linear", "step")
#: how long before each change a step-held profile's breakpoint sits (s): far below any period pvq runs at
STEP_EDGE_S = 1e-6
#: the largest table read (rows): a year of minutes
MAX_ROWS = 600_000


class TableError(ValueError):
    """A table that cannot be a profile; the message names the file, and the column and row when it can."""


class TableSpec:
    """Where a profile's values are: ``file`` (a path; relative to ``folder``), ``time_column``, ``start``
    (ISO time of t = 0, for an ISO time column), ``hold`` and ``scale``."""

    def __init__(self, file: str | Path, *, folder: Path | None = None, time_column: str = "t_s",
                 start: str | None = None, hold: str = "linear", scale: float = 1.0) -> None:
        path = Path(file).expanduser()
        self.path = path if path.is_absolute() or folder is None else (folder / path)
        self.time_column = str(time_column)
        if hold not in HOLDS:
            raise TableError(f"hold must be one of {', '.join(HOLDS)}, got {hold!r}")
        self.hold = hold
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale):
            raise TableError(f"scale must be a finite number, got {scale!r}")
        self.scale = float(scale)
        self.start = None if start is None else _parse_time(str(start), f"start {start!r}")


def _parse_time(text: str, where: str) -> _dt.datetime:
    try:
        stamp = _dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise TableError(f"{where}: not a number of seconds or an ISO 8601 time") from None
    return stamp if stamp.tzinfo is not None else stamp.replace(tzinfo=_dt.timezone.utc)


_CACHE: dict[tuple[Path, float], tuple[list[str], list[list[str]]]] = {}


def read_columns(path: Path) -> tuple[list[str], list[list[str]]]:
    """The header and the rows of a CSV or Parquet file, as text (cached by path and modification time).

    :raises TableError: a file that cannot be read, is empty, has no header or is too long.
    """
    try:
        stamp = path.stat().st_mtime
    except OSError as exc:
        raise TableError(f"{path}: cannot read the table: {exc.strerror}") from None
    cached = _CACHE.get((path, stamp))
    if cached is not None:
        return cached
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        rows = _parquet_rows(path)
    elif suffix in (".csv", ".txt"):
        try:
            with open(path, newline="", encoding="utf-8") as f:
                rows = list(csv.reader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise TableError(f"{path}: cannot read the table: {exc}") from None
    else:
        raise TableError(f"{path}: tables are CSV files (.csv, with a header row) or Parquet files (.parquet)")
    rows = [r for r in rows if r and any(cell.strip() for cell in r)]
    if len(rows) < 2:
        raise TableError(f"{path}: needs a header row and at least one row of values")
    if len(rows) - 1 > MAX_ROWS:
        raise TableError(f"{path}: {len(rows) - 1} rows, more than the {MAX_ROWS} a profile may have")
    header = [cell.strip() for cell in rows[0]]
    _CACHE[(path, stamp)] = (header, rows[1:])
    return header, rows[1:]


def _parquet_rows(path: Path) -> list[list[str]]:
    """A Parquet file as CSV would give it: the column names, then each row's cells as text (timestamps in
    ISO 8601, missing values empty)."""
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise TableError(f"{path}: reading Parquet needs pyarrow (launch_scripts/setup.sh installs it)") from None
    try:
        table = pq.read_table(path)
    except Exception as exc:   # noqa: BLE001 - pyarrow raises its own errors for damaged or foreign files
        raise TableError(f"{path}: cannot read the Parquet table: {exc}") from None
    if table.num_rows > MAX_ROWS:
        raise TableError(f"{path}: {table.num_rows} rows, more than the {MAX_ROWS} a profile may have")
    columns = [[_cell(v) for v in table.column(k).to_pylist()] for k in range(table.num_columns)]
    return [list(table.column_names)] + [list(row) for row in zip(*columns)]


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, (_dt.datetime, _dt.date)):
        return value.isoformat()
    if isinstance(value, float):
        return repr(value)
    return str(value)


def table_profile(spec: TableSpec, column: str) -> Profile:
    """The profile of ``column`` (``scale`` applied, ``hold`` as asked) against the time column.

    :raises TableError: a missing column, a cell that is no finite number, times that do not increase.
    """
    header, rows = read_columns(spec.path)
    where = spec.path
    for name in (spec.time_column, column):
        if name not in header:
            raise TableError(f"{where}: no column {name!r} (columns: {', '.join(header)})")
    k_time, k_value = header.index(spec.time_column), header.index(column)
    times: list[float] = []
    values: list[float] = []
    origin = spec.start
    for r, row in enumerate(rows, start=2):          # row 1 is the header
        if max(k_time, k_value) >= len(row):
            raise TableError(f"{where}: row {r} has {len(row)} cells, no {column!r}")
        times.append(_seconds(row[k_time], origin, f"{where}: row {r}, column {spec.time_column!r}"))
        if origin is None and not _is_float(row[k_time]):
            origin = _parse_time(row[k_time], f"{where}: row {r}")
            times[-1] = 0.0
        values.append(_number(row[k_value], f"{where}: row {r}, column {column!r}") * spec.scale)
    for k in range(1, len(times)):
        if not times[k] > times[k - 1]:
            raise TableError(f"{where}: row {k + 2}, column {spec.time_column!r}: time {times[k]:g} s does not "
                             f"come after the row before ({times[k - 1]:g} s)")
    if spec.hold == "step":
        times, values = _stepped(times, values)
    return Profile(tuple(times), tuple(values))


def _stepped(times: Sequence[float], values: Sequence[float]) -> tuple[list[float], list[float]]:
    """Breakpoints of a step-held series: each value held until :data:`STEP_EDGE_S` before the next row."""
    t_out, v_out = [times[0]], [values[0]]
    for k in range(1, len(times)):
        edge = times[k] - min(STEP_EDGE_S, (times[k] - times[k - 1]) / 2.0)
        if values[k] != values[k - 1]:
            t_out.append(edge)
            v_out.append(values[k - 1])
        t_out.append(times[k])
        v_out.append(values[k])
    return t_out, v_out


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _seconds(text: str, origin: _dt.datetime | None, where: str) -> float:
    if _is_float(text):
        return _number(text, where)
    if origin is None:
        return 0.0                                   # the first row of an ISO column is t = 0
    return (_parse_time(text, where) - origin).total_seconds()


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TableError(f"{where}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise TableError(f"{where}: {text.strip()!r} is not a finite number")
    return value


def spec_from_mapping(raw: Mapping[str, object], folder: Path | None, allowed: Sequence[str]) -> TableSpec:
    """A :class:`TableSpec` from a scenario mapping with ``file`` and the keys in ``allowed`` (besides
    ``time_column``, ``start``, ``hold``, ``scale``).

    :raises TableError: an unknown key, or a bad value of one.
    """
    known = ("file", "time_column", "start", "hold", "scale", *allowed)
    unknown = [k for k in raw if k not in known]
    if unknown:
        raise TableError(f"unknown key {unknown[0]!r}; allowed keys: {', '.join(known)}")
    return TableSpec(str(raw["file"]), folder=folder, time_column=str(raw.get("time_column", "t_s")),
                     start=None if raw.get("start") is None else str(raw["start"]),
                     hold=str(raw.get("hold", "linear")), scale=raw.get("scale", 1.0))  # type: ignore[arg-type]
