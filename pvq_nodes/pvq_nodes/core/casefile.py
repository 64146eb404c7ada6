"""Feeder case files: readers and writers for IEEE Common Data Format and MATPOWER version 2.

Two formats are understood:

* **IEEE Common Data Format** (``.cf``, ``.cdf``, ``.txt``), the 1973 "Common format for exchange of solved
  load flow data" (ref. [2] of the thesis), with the variant of the thesis' ``readCF`` (appendix A.2): an extra
  ``GENERATOR DATA FOLLOWS`` section that gives each generator's P/Q limits and apparent-power rating.
* **MATPOWER version 2** (``.m``): the ``mpc.baseMVA``, ``mpc.bus``, ``mpc.gen`` and ``mpc.branch`` literals of a
  MATPOWER case file. No MATLAB code is executed; a file that converts its own data with code (as MATPOWER's own
  ``case33bw.m`` does at its end) is rejected with a message saying so.

Entry point: :func:`read_case` takes a shipped case name (see :func:`shipped_cases`) or a path and dispatches on
the file extension. Every problem in a file raises :class:`CaseFileError`, which names the file, the line and the
field. The writers :func:`write_cdf` and :func:`write_matpower` export a :class:`~pvq_nodes.core.network.Network`
(for example a generated feeder) so that reading the file back gives the same network.

Units follow :mod:`pvq_nodes.core.network`: powers in MW / Mvar (load convention for loads, generator convention
for generation), impedances in per unit on the case's MVA base.

This module imports no ROS code.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Iterable, Sequence

from .network import Branch, Bus, BusKind, Generator, Network, NetworkError

__all__ = [
    "CDF_SUFFIXES",
    "MATPOWER_SUFFIXES",
    "CaseFileError",
    "read_case",
    "read_cdf",
    "read_matpower",
    "shipped_cases",
    "write_cdf",
    "write_matpower",
]

CDF_SUFFIXES: tuple[str, ...] = (".cf", ".cdf", ".txt")
MATPOWER_SUFFIXES: tuple[str, ...] = (".m",)

DEFAULT_V_MIN_PU = 0.95
DEFAULT_V_MAX_PU = 1.05

_CASES_DIR = Path(__file__).resolve().parents[1] / "data" / "cases"
_MAX_FILE_BYTES = 64 * 1024 * 1024
_VA_PER_MVA_EXP = 6                       # S in the generator section is in VA: MVA = VA * 10**-6


# ================================================================================================
# errors
# ================================================================================================
class CaseFileError(ValueError):
    """A case file that cannot be read (or a network that cannot be written).

    :ivar path: the file, as given.
    :ivar line: 1-based line number, or ``None`` when the problem is not on one line.
    :ivar field: the field or section concerned (``"bus load MW"``, ``"mpc.branch"``), or ``None``.
    :ivar message: what is wrong, naming the offending value.

    ``str()`` is one line: ``"<path>:<line>: <field>: <message>"`` (parts that are ``None`` are left out).
    """

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None, line: int | None = None,
                 field: str | None = None) -> None:
        self.message = " ".join(str(message).split())
        self.path = os.fspath(path) if path is not None else None
        self.line = line
        self.field = field
        super().__init__(self._format())

    def _format(self) -> str:
        where = self.path if self.path is not None else "<case>"
        if self.line is not None:
            where += f":{self.line}"
        parts = [where]
        if self.field:
            parts.append(self.field)
        parts.append(self.message)
        return ": ".join(parts)

    def __str__(self) -> str:
        return self._format()

    def __reduce__(self):  # keep the attributes through pickling (multiprocessing, pytest-xdist)
        return (self.__class__, (self.message, self.path, self.line, self.field))


def _show(text: str, limit: int = 40) -> str:
    """``text`` quoted for a message, shortened."""
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return repr(text)


@dataclass
class _Context:
    """The file being read, so that helpers can raise errors that name it."""

    path: Path

    def error(self, message: str, line: int | None = None, field_name: str | None = None) -> CaseFileError:
        return CaseFileError(message, self.path, line, field_name)


# ================================================================================================
# shipped cases and dispatch
# ================================================================================================
def shipped_cases() -> dict[str, Path]:
    """The case files shipped with the package, by name (the file name without extension)."""
    cases: dict[str, Path] = {}
    if _CASES_DIR.is_dir():
        for path in sorted(_CASES_DIR.iterdir()):
            if path.is_file() and path.suffix.lower() in CDF_SUFFIXES + MATPOWER_SUFFIXES:
                cases.setdefault(path.stem, path)
    return cases


def read_case(case: str | os.PathLike[str]) -> Network:
    """Read a feeder from a shipped case name (``"thesis"``, ``"case33bw"``) or a case file path.

    The format follows the extension: ``.cf``/``.cdf``/``.txt`` are IEEE Common Data Format
    (:func:`read_cdf`), ``.m`` is MATPOWER version 2 (:func:`read_matpower`).

    :raises CaseFileError: unknown name that is not a file (the message lists the shipped names), unknown
        extension, or any problem in the file.
    """
    shipped = shipped_cases()
    if isinstance(case, str) and case in shipped:
        path = shipped[case]
    else:
        path = Path(os.fspath(case))
        names = ", ".join(sorted(shipped)) or "(none)"
        try:
            is_file, exists = path.is_file(), path.exists()
        except OSError as exc:            # e.g. ENAMETOOLONG: the name cannot even be looked up
            raise CaseFileError(f"not a shipped case name and not a usable path ({exc.strerror or exc}); "
                                f"shipped cases: {names}", path) from None
        if not is_file:
            what = "not a regular file" if exists else "no such file"
            raise CaseFileError(f"not a shipped case name and {what}; shipped cases: {names}", path)
    suffix = path.suffix.lower()
    if suffix in CDF_SUFFIXES:
        return read_cdf(path)
    if suffix in MATPOWER_SUFFIXES:
        return read_matpower(path)
    raise CaseFileError(
        f"unknown case file extension {suffix or '(none)'!r}; expected one of "
        f"{', '.join(CDF_SUFFIXES)} (IEEE Common Data Format) or {', '.join(MATPOWER_SUFFIXES)} (MATPOWER)", path)


# ================================================================================================
# text and number helpers shared by both formats
# ================================================================================================
def _read_lines(ctx: _Context) -> list[str]:
    """The file's lines (without line ends), after checking that it is a modest-sized UTF-8 text file."""
    path = ctx.path
    if not path.exists():
        raise ctx.error("no such file")
    if not path.is_file():
        raise ctx.error("not a regular file")
    try:
        size = path.stat().st_size
        if size > _MAX_FILE_BYTES:
            raise ctx.error(f"file is {size} bytes, larger than the {_MAX_FILE_BYTES} bytes accepted for a case file")
        data = path.read_bytes()
    except OSError as exc:
        raise ctx.error(f"cannot read the file: {exc.strerror or exc}") from exc
    nul = data.find(b"\x00")
    if nul >= 0:
        raise ctx.error("not a text file (NUL byte)", data.count(b"\n", 0, nul) + 1)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ctx.error(f"not a text file: byte 0x{data[exc.start]:02x} is not valid UTF-8", line) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    for k, line in enumerate(lines):
        bad = _CONTROL_RE.search(line)
        if bad:
            raise ctx.error(f"not a text file: control character 0x{ord(bad.group()):02x} in column "
                            f"{bad.start() + 1}", k + 1)
    return lines


_CONTROL_RE = re.compile(r"[\x00-\x08\x0b\x0e-\x1f\x7f]")      # tab and form feed are allowed
_NUMBER_RE = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity)", re.IGNORECASE)
_INT_RE = re.compile(r"[+-]?\d+")


def _number(ctx: _Context, token: str, line: int, field_name: str, *, allow_inf: bool = False) -> float:
    """``token`` as a float; ``inf`` only where ``allow_inf`` (limits), never NaN."""
    if not _NUMBER_RE.fullmatch(token):
        raise ctx.error(f"{_show(token)} is not a number", line, field_name)
    value = float(token)
    if math.isinf(value) and not allow_inf:
        raise ctx.error(f"{_show(token)} is not a finite number", line, field_name)
    return value


def _integer(ctx: _Context, token: str, line: int, field_name: str) -> int:
    if not _INT_RE.fullmatch(token):
        raise ctx.error(f"{_show(token)} is not an integer", line, field_name)
    return int(token)


def _integral(ctx: _Context, token: str, line: int, field_name: str) -> int:
    """A MATLAB number that must hold an integer value (``3`` or ``3.0``)."""
    value = _number(ctx, token, line, field_name)
    if not value.is_integer():
        raise ctx.error(f"{_show(token)} is not an integer", line, field_name)
    return int(value)


class _UnwritableValue(ValueError):
    """A value a writer cannot put in a file; the writer turns it into a :class:`CaseFileError`."""


def _fmt_finite(value: float, what: str) -> str:
    """:func:`_fmt` of a value that must be finite (``what`` names it when it is not)."""
    if not math.isfinite(value):
        raise _UnwritableValue(f"{what} is {value!r} on this MVA base: not writable")
    return _fmt(value)


def _fmt(value: float) -> str:
    """Shortest text that reads back as exactly ``value`` (``1`` rather than ``1.0``; ``Inf`` for infinity)."""
    value = float(value)
    if math.isinf(value):
        return "Inf" if value > 0 else "-Inf"
    if math.isnan(value):
        raise _UnwritableValue("NaN cannot be written to a case file")
    text = repr(value)
    if text.endswith(".0"):
        text = text[:-2]
    return "0" if text == "-0" else text


def _fmt_exp(value: float) -> str:
    """Like :func:`_fmt` but in exponent notation (``6.430830175195001E-04``), as CDF files usually are."""
    value = float(value)
    if value == 0:
        return "0.0"
    if math.isinf(value) or math.isnan(value):
        return _fmt(value)
    dec = Decimal(repr(value))
    sign, digit_tuple, _ = dec.as_tuple()
    digits = "".join(str(d) for d in digit_tuple).rstrip("0") or "0"
    mantissa = digits[0] + "." + (digits[1:] or "0")
    return f"{'-' if sign else ''}{mantissa}E{dec.adjusted():+03d}"


def _check_range(ctx: _Context, ok: bool, message: str, line: int, field_name: str) -> None:
    if not ok:
        raise ctx.error(message, line, field_name)


def _build_network(ctx: _Context, name: str, s_base_mva: float, buses: Sequence[Bus],
                   branches: Sequence[Branch], generators: Sequence[Generator]) -> Network:
    """The network, with any :class:`NetworkError` of its constructor turned into a :class:`CaseFileError`."""
    source = str(ctx.path)
    try:
        return Network(name, s_base_mva, tuple(buses), tuple(branches), tuple(generators), source=source)
    except NetworkError as exc:
        message = str(exc)
        if message.startswith(source + ": "):
            message = message[len(source) + 2:]
        raise ctx.error(message) from exc


# ================================================================================================
# IEEE Common Data Format
# ================================================================================================
# Fields of a bus line after the bus number and name (whitespace separated); the last one is optional.
_CDF_BUS_FIELDS = ("area", "zone", "type", "final voltage (pu)", "angle (deg)", "load MW", "load Mvar",
                   "gen MW", "gen Mvar", "base kV", "desired voltage (pu)", "max Mvar or V", "min Mvar or V",
                   "shunt G (pu)", "shunt B (pu)", "remote bus")
_CDF_BUS_REQUIRED = 15
_CDF_BRANCH_FIELDS = ("from bus", "to bus", "area", "zone", "circuit", "type", "R (pu)", "X (pu)", "B (pu)",
                      "MVA rating 1", "MVA rating 2", "MVA rating 3", "control bus", "side", "turns ratio",
                      "phase shift (deg)", "min tap", "max tap", "tap step", "min voltage", "max voltage")
_CDF_BRANCH_REQUIRED = 10
_CDF_GEN_FIELDS = ("bus", "Pmax MW", "Pmin MW", "Qmax Mvar", "Qmin Mvar", "S (VA)", "cost a", "cost b", "cost c")
_CDF_GEN_REQUIRED = 6

_CDF_BUS_KIND = {0: BusKind.PQ, 1: BusKind.PQ, 2: BusKind.PV, 3: BusKind.SLACK}
_CDF_TYPE_OF_KIND = {BusKind.PQ: 0, BusKind.PV: 2, BusKind.SLACK: 3}

# Section headers (upper case prefixes) and the section they open; "skip" sections are read past.
_CDF_SECTIONS = (("BUS DATA", "BUS DATA"), ("BRANCH DATA", "BRANCH DATA"), ("GENERATOR DATA", "GENERATOR DATA"),
                 ("LOSS ZONE", "skip"), ("INTERCHANGE DATA", "skip"), ("TIE LINE", "skip"))
_CDF_TERMINATOR_RE = re.compile(r"-9+")


def _cdf_section_of(text: str) -> str | None:
    upper = text.strip().upper()
    for prefix, section in _CDF_SECTIONS:
        if upper.startswith(prefix):
            return section
    return None


def _is_end_of_data(text: str) -> bool:
    return text.strip().upper().startswith("END OF DATA")


def _is_terminator(text: str) -> bool:
    tokens = text.split()
    return bool(tokens) and _CDF_TERMINATOR_RE.fullmatch(tokens[0]) is not None


@dataclass
class _CdfSection:
    name: str
    header_line: int
    rows: list[tuple[int, str]] = field(default_factory=list)


@dataclass
class _CdfBusRow:
    line: int
    bus: Bus
    cdf_type: int
    p_gen_mw: float
    q_gen_mvar: float
    q_max_mvar: float
    q_min_mvar: float


def _cdf_sections(ctx: _Context, lines: Sequence[str]) -> tuple[int, str, dict[str, _CdfSection]]:
    """Split the file into title card and sections; returns (title line number, title, sections by name)."""
    k = 0
    while k < len(lines) and not lines[k].strip():
        k += 1
    if k == len(lines):
        raise ctx.error("empty case file: no title card", len(lines) or None)
    title_line, title = k + 1, lines[k]
    if _cdf_section_of(title) or _is_end_of_data(title):
        raise ctx.error("the first line must be the title card (MVA base in columns 32-37), "
                        f"found a section header {_show(title.strip())}", title_line, "title card")
    sections: dict[str, _CdfSection] = {}
    k += 1
    while True:
        if k >= len(lines):
            raise ctx.error("no 'END OF DATA' line: the file ends early (truncated?)", len(lines), "END OF DATA")
        text = lines[k]
        if not text.strip():
            k += 1
            continue
        if _is_end_of_data(text):
            break
        name = _cdf_section_of(text)
        if name is None:
            raise ctx.error(f"line {_show(text.strip())} is outside any section; expected a header such as "
                            "'BUS DATA FOLLOWS' or 'END OF DATA'", k + 1)
        section = _CdfSection(name if name != "skip" else text.strip().split()[0].upper(), k + 1)
        if name != "skip" and name in sections:
            raise ctx.error(f"second {name} section (the first starts at line {sections[name].header_line})",
                            k + 1, name)
        k += 1
        while True:
            if k >= len(lines):
                raise ctx.error(f"section starting at line {section.header_line} is not terminated by -999 "
                                "(end of file reached)", section.header_line, section.name)
            text = lines[k]
            if _is_terminator(text):
                k += 1
                break
            if _cdf_section_of(text) or _is_end_of_data(text):
                raise ctx.error(f"section starting at line {section.header_line} is not terminated by -999 "
                                f"before {_show(text.strip())}", k + 1, section.name)
            if text.strip():
                section.rows.append((k + 1, text))
            k += 1
        if name != "skip":
            sections[name] = section
    for required in ("BUS DATA", "BRANCH DATA"):
        if required not in sections:
            raise ctx.error(f"no '{required} FOLLOWS' section before END OF DATA", k + 1, required)
    return title_line, title, sections


def _cdf_split_bus_line(ctx: _Context, line: int, text: str) -> tuple[str, str, list[str]]:
    """(number token, name, remaining tokens) of a bus line.

    Standard files are column based for the number (cols 1-4) and the name (cols 6-17, may contain spaces);
    files in the thesis' whitespace-separated style give the name as one token. The column reading is used
    when the line fits it (number in cols 1-4, col 5 and col 18 blank, right count of values after col 18).
    """
    n_ok = (_CDF_BUS_REQUIRED, len(_CDF_BUS_FIELDS))
    column_layout = (len(text) > 18 and _INT_RE.fullmatch(text[0:4].strip() or "x") is not None
                     and text[4] == " " and text[17] == " " and "\t" not in text[:18])
    if column_layout:
        rest = text[18:].split()
        if n_ok[0] <= len(rest) <= n_ok[1]:
            return text[0:4].strip(), text[5:17].strip(), rest
    tokens = text.split()
    if len(tokens) >= 2 and n_ok[0] <= len(tokens) - 2 <= n_ok[1]:
        return tokens[0], tokens[1], tokens[2:]
    n_values = len(text[18:].split()) if column_layout else max(len(tokens) - 2, 0)
    raise ctx.error(f"bus line has {n_values} values after the bus number and name, expected "
                    f"{n_ok[0]} or {n_ok[1]} ({', '.join(_CDF_BUS_FIELDS)})", line, "bus data")


def _cdf_buses(ctx: _Context, section: _CdfSection, s_base_mva: float) -> list[_CdfBusRow]:
    rows: list[_CdfBusRow] = []
    seen: dict[int, int] = {}
    slack_line: int | None = None
    for line, text in section.rows:
        number_token, name, values = _cdf_split_bus_line(ctx, line, text)
        number = _integer(ctx, number_token, line, "bus number")
        _check_range(ctx, number > 0, f"bus number must be positive, got {number}", line, "bus number")
        if number in seen:
            raise ctx.error(f"duplicate bus {number} (first defined at line {seen[number]})", line, "bus number")
        seen[number] = line
        f = dict(zip(_CDF_BUS_FIELDS, values))
        for key in ("area", "zone"):
            _integer(ctx, f[key], line, f"bus {key}")
        cdf_type = _integer(ctx, f["type"], line, "bus type")
        if cdf_type not in _CDF_BUS_KIND:
            raise ctx.error(f"bus type {cdf_type} is not 0 (PQ), 1 (PQ, Q limits), 2 (PV) or 3 (slack)",
                            line, "bus type")
        if cdf_type == 3:
            if slack_line is not None:
                raise ctx.error(f"second slack bus (type 3); the slack is already defined at line {slack_line}",
                                line, "bus type")
            slack_line = line
        num = {key: _number(ctx, f[key], line, f"bus {key}", allow_inf=key.startswith(("max", "min")))
               for key in _CDF_BUS_FIELDS[3:15]}
        if "remote bus" in f:
            _integer(ctx, f["remote bus"], line, "bus remote bus")
        v_pu = num["final voltage (pu)"]
        _check_range(ctx, v_pu > 0, f"voltage must be positive, got {f['final voltage (pu)']}", line,
                     "bus final voltage (pu)")
        _check_range(ctx, num["base kV"] >= 0, f"base kV must not be negative, got {f['base kV']}", line,
                     "bus base kV")
        q_max, q_min = num["max Mvar or V"], num["min Mvar or V"]
        _check_range(ctx, q_max >= q_min, f"max ({f['max Mvar or V']}) is below min ({f['min Mvar or V']})",
                     line, "bus max Mvar or V")
        shunt = {}
        for key in ("shunt G (pu)", "shunt B (pu)"):               # held in MW / Mvar at 1.0 pu
            shunt[key] = num[key] * s_base_mva
            _check_range(ctx, math.isfinite(shunt[key]), f"{f[key]} pu on the {_fmt(s_base_mva)} MVA base is "
                         f"beyond any floating-point number of MW / Mvar", line, f"bus {key}")
        bus = Bus(number=number, name=name, kind=_CDF_BUS_KIND[cdf_type], base_kv=num["base kV"], v_pu=v_pu,
                  angle_deg=num["angle (deg)"], p_load_mw=num["load MW"], q_load_mvar=num["load Mvar"],
                  g_shunt_mw=shunt["shunt G (pu)"], b_shunt_mvar=shunt["shunt B (pu)"],
                  v_min_pu=DEFAULT_V_MIN_PU, v_max_pu=DEFAULT_V_MAX_PU)
        rows.append(_CdfBusRow(line, bus, cdf_type, num["gen MW"], num["gen Mvar"], q_max, q_min))
    if slack_line is None:
        raise ctx.error("no slack bus (type 3) in the bus data", section.header_line, "bus type")
    return rows


def _cdf_branches(ctx: _Context, section: _CdfSection, bus_numbers: set[int]) -> list[Branch]:
    branches: list[Branch] = []
    n_min, n_max = _CDF_BRANCH_REQUIRED, len(_CDF_BRANCH_FIELDS)
    for line, text in section.rows:
        tokens = text.split()
        if not n_min <= len(tokens) <= n_max:
            raise ctx.error(f"branch line has {len(tokens)} values, expected {n_min} to {n_max} "
                            f"({', '.join(_CDF_BRANCH_FIELDS[:n_min])}, ...)", line, "branch data")
        f = dict(zip(_CDF_BRANCH_FIELDS, tokens))
        ends = []
        for key in ("from bus", "to bus"):
            number = _integer(ctx, f[key], line, f"branch {key}")
            if number not in bus_numbers:
                raise ctx.error(f"unknown bus {number} (not in the bus data)", line, f"branch {key}")
            ends.append(number)
        if ends[0] == ends[1]:
            raise ctx.error(f"branch connects bus {ends[0]} to itself", line, "branch to bus")
        for key in ("area", "zone", "circuit", "type", "control bus", "side"):
            if key in f:
                _integer(ctx, f[key], line, f"branch {key}")
        num = {key: _number(ctx, f[key], line, f"branch {key}") for key in _CDF_BRANCH_FIELDS[6:] if key in f
               and key not in ("control bus", "side")}
        if num["R (pu)"] == 0 and num["X (pu)"] == 0:
            raise ctx.error("zero impedance (R = X = 0)", line, "branch R (pu), X (pu)")
        rate = num["MVA rating 1"]
        _check_range(ctx, rate >= 0, f"rating must not be negative, got {f['MVA rating 1']}", line,
                     "branch MVA rating 1")
        ratio = num.get("turns ratio", 0.0)
        _check_range(ctx, ratio >= 0, f"turns ratio must not be negative, got {f.get('turns ratio')}", line,
                     "branch turns ratio")
        branches.append(Branch(ends[0], ends[1], r_pu=num["R (pu)"], x_pu=num["X (pu)"], b_pu=num["B (pu)"],
                               rate_mva=rate, tap_ratio=ratio if ratio != 0 else 1.0,
                               shift_deg=num.get("phase shift (deg)", 0.0)))
    return branches


def _va_to_mva(ctx: _Context, token: str, line: int) -> float:
    """S in VA (generator section) to MVA, exactly (decimal shift, no binary rounding on the way)."""
    field_name = "generator S (VA)"
    value = _number(ctx, token, line, field_name)
    _check_range(ctx, value >= 0, f"rating must not be negative, got {token}", line, field_name)
    try:
        return float(Decimal(token).scaleb(-_VA_PER_MVA_EXP))
    except InvalidOperation:  # pragma: no cover - the regex admits only Decimal-readable text
        raise ctx.error(f"{_show(token)} is not a number", line, field_name) from None


def _cdf_generators(ctx: _Context, section: _CdfSection, bus_numbers: set[int],
                    slack: int) -> list[Generator]:
    gens: list[Generator] = []
    inverter_line: dict[int, int] = {}
    rows = section.rows
    if rows and rows[0][1].lstrip().startswith("("):
        rows = rows[1:]                                       # column header line, as in the thesis' readCF
    n_min, n_max = _CDF_GEN_REQUIRED, len(_CDF_GEN_FIELDS)
    for line, text in rows:
        tokens = text.split()
        if not n_min <= len(tokens) <= n_max:
            raise ctx.error(f"generator line has {len(tokens)} values, expected {n_min} to {n_max} "
                            f"({', '.join(_CDF_GEN_FIELDS)})", line, "generator data")
        f = dict(zip(_CDF_GEN_FIELDS, tokens))
        bus = _integer(ctx, f["bus"], line, "generator bus")
        if bus not in bus_numbers:
            raise ctx.error(f"unknown bus {bus} (not in the bus data)", line, "generator bus")
        if bus != slack:
            if bus in inverter_line:
                raise ctx.error(f"second generator at bus {bus} (the first is at line {inverter_line[bus]}); "
                                "only the slack bus may have several", line, "generator bus")
            inverter_line[bus] = line
        num = {key: _number(ctx, f[key], line, f"generator {key}", allow_inf=True)
               for key in ("Pmax MW", "Pmin MW", "Qmax Mvar", "Qmin Mvar")}
        for key in ("cost a", "cost b", "cost c"):
            if key in f:
                _number(ctx, f[key], line, f"generator {key}")
        _check_range(ctx, num["Pmax MW"] >= num["Pmin MW"],
                     f"Pmax ({f['Pmax MW']}) is below Pmin ({f['Pmin MW']})", line, "generator Pmax MW")
        _check_range(ctx, num["Qmax Mvar"] >= num["Qmin Mvar"],
                     f"Qmax ({f['Qmax Mvar']}) is below Qmin ({f['Qmin Mvar']})", line, "generator Qmax Mvar")
        gens.append(Generator(bus, p_max_mw=num["Pmax MW"], p_min_mw=num["Pmin MW"], q_max_mvar=num["Qmax Mvar"],
                              q_min_mvar=num["Qmin Mvar"], s_rating_mva=_va_to_mva(ctx, f["S (VA)"], line)))
    return gens


def read_cdf(path: str | os.PathLike[str]) -> Network:
    """Read an IEEE Common Data Format file (the thesis' variant with a generator section is accepted).

    Layout: a title card (MVA base in columns 32-37), ``BUS DATA FOLLOWS`` ... ``-999``,
    ``BRANCH DATA FOLLOWS`` ... ``-999``, optionally ``GENERATOR DATA FOLLOWS`` ... ``-999`` (an optional first
    line starting with ``(`` is a column header), optional ``LOSS ZONES``, ``INTERCHANGE DATA`` and ``TIE LINES``
    sections (skipped), and ``END OF DATA``.

    * Bus lines: number (cols 1-4), name (cols 6-17, may contain spaces; a single token in whitespace-separated
      files), then whitespace separated: area, zone, type (0/1 PQ, 2 PV, 3 slack), final V (pu), angle (deg),
      load MW, load Mvar, gen MW, gen Mvar, base kV, desired V (pu), max Mvar/V, min Mvar/V, shunt G (pu),
      shunt B (pu), [remote bus]. Shunts are converted to MW / Mvar at 1.0 pu with the MVA base.
      ``Bus.v_pu`` is the final voltage; voltage limits are not in the format and default to 0.95 / 1.05 pu.
    * Branch lines: from, to, area, zone, circuit, type, R, X, B (pu), MVA rating 1 (0 = none), then optional
      ratings 2 and 3, control bus, side, final turns ratio (0 means 1), phase shift (deg), ...
    * Generator lines: bus, Pmax MW, Pmin MW, Qmax Mvar, Qmin Mvar, S in **VA** (0 = no rating), [cost a b c].
      A generator's scheduled P/Q is the gen MW / Mvar of its bus line (given to the first generator at a bus).
    * Without a generator section, every type 2 and 3 bus gets a generator with the bus line's gen MW / Mvar
      and Q limits from its max/min Mvar (for the slack, 0/0 means unlimited), no rating, P fixed at gen MW
      (unlimited at the slack).
    * Generation on a bus line with no generator at that bus is netted against the bus's load.

    The network is named after the file (without extension).

    :raises CaseFileError: any problem in the file, naming the line and field.
    """
    ctx = _Context(Path(os.fspath(path)))
    lines = _read_lines(ctx)
    title_line, title, sections = _cdf_sections(ctx, lines)
    base_text = title[31:37].strip()
    if not base_text:
        raise ctx.error("no MVA base in columns 32-37 of the title card", title_line, "MVA base")
    s_base_mva = _number(ctx, base_text, title_line, "MVA base")
    _check_range(ctx, s_base_mva > 0, f"MVA base must be positive, got {base_text}", title_line, "MVA base")

    bus_rows = _cdf_buses(ctx, sections["BUS DATA"], s_base_mva)
    bus_numbers = {row.bus.number for row in bus_rows}
    slack = next(row.bus.number for row in bus_rows if row.cdf_type == 3)
    branches = _cdf_branches(ctx, sections["BRANCH DATA"], bus_numbers)

    if "GENERATOR DATA" in sections:
        gens = _cdf_generators(ctx, sections["GENERATOR DATA"], bus_numbers, slack)
    else:
        gens = []
        for row in bus_rows:
            if row.cdf_type == 3:
                unlimited = row.q_max_mvar == 0 and row.q_min_mvar == 0
                gens.append(Generator(row.bus.number, p_max_mw=math.inf, p_min_mw=-math.inf,
                                      q_max_mvar=math.inf if unlimited else row.q_max_mvar,
                                      q_min_mvar=-math.inf if unlimited else row.q_min_mvar))
            elif row.cdf_type == 2:
                gens.append(Generator(row.bus.number, p_max_mw=row.p_gen_mw, p_min_mw=row.p_gen_mw,
                                      q_max_mvar=row.q_max_mvar, q_min_mvar=row.q_min_mvar))

    # Scheduled generation from the bus lines: to the first generator at the bus, or netted into the load.
    first_gen: dict[int, int] = {}
    for k, gen in enumerate(gens):
        first_gen.setdefault(gen.bus, k)
    buses: list[Bus] = []
    for row in bus_rows:
        bus = row.bus
        k = first_gen.get(bus.number)
        if k is not None:
            gens[k] = replace(gens[k], p_mw=row.p_gen_mw, q_mvar=row.q_gen_mvar)
        elif row.p_gen_mw != 0 or row.q_gen_mvar != 0:
            bus = replace(bus, p_load_mw=bus.p_load_mw - row.p_gen_mw, q_load_mvar=bus.q_load_mvar - row.q_gen_mvar)
        buses.append(bus)
    return _build_network(ctx, ctx.path.stem, s_base_mva, buses, branches, gens)


def _cdf_bus_line(bus: Bus, values: Sequence[str]) -> str | None:
    rest = " ".join(values)
    if 0 < bus.number <= 9999 and len(bus.name) <= 12 and bus.name == bus.name.strip() and "\t" not in bus.name:
        return f"{bus.number:>4d} {bus.name:<12s} {rest}"
    if bus.name and not any(ch.isspace() for ch in bus.name):
        return f"{bus.number} {bus.name} {rest}"
    return None


def write_cdf(network: Network, path: str | os.PathLike[str]) -> Path:
    """Write ``network`` as an IEEE Common Data Format file with the thesis' generator section.

    Reading the file back with :func:`read_cdf` gives the same buses, branches and generators, except what the
    format cannot hold: bus voltage limits (read back as 0.95 / 1.05 pu), generator costs, and the split of
    scheduled P/Q between several generators at one bus (all of it goes back to the first). Shunts go through a
    per-unit conversion and may differ in the last bit.

    :returns: the path written.
    :raises CaseFileError: a bus that cannot be written (a name with spaces that does not fit columns 6-17) or
        the file cannot be written.
    """
    out = Path(os.fspath(path))
    try:
        return _write_cdf(network, out)
    except _UnwritableValue as exc:
        raise CaseFileError(str(exc), out) from None


def _write_cdf(network: Network, out: Path) -> Path:
    base = network.s_base_mva
    gens_at: dict[int, list[Generator]] = {}
    for gen in network.generators:
        gens_at.setdefault(gen.bus, []).append(gen)

    case_id = " ".join(network.name.split())[:28]
    base_text = next((text for text in (f"{base:6.1f}", f"{_fmt(base):>6s}")
                      if len(text) == 6 and float(text) == base), None)
    if base_text is None:
        raise CaseFileError(f"MVA base {base!r} does not fit the 6 columns (32-37) of the title card", out, None,
                            "MVA base")
    title = f" {'':8s} {'pvq write_cdf':<20s} {base_text} {'':4s} {'':1s} {case_id}"
    lines = [title, f"BUS DATA FOLLOWS                            {network.n_bus} ITEMS"]
    for bus in network.buses:
        gens = gens_at.get(bus.number, [])
        q_max = gens[0].q_max_mvar if gens else 0.0
        q_min = gens[0].q_min_mvar if gens else 0.0
        values = ["1", "1", str(_CDF_TYPE_OF_KIND[bus.kind]), _fmt(bus.v_pu), _fmt(bus.angle_deg),
                  _fmt(bus.p_load_mw), _fmt(bus.q_load_mvar), _fmt(sum(g.p_mw for g in gens)),
                  _fmt(sum(g.q_mvar for g in gens)), _fmt(bus.base_kv),
                  _fmt(bus.v_pu if bus.kind != BusKind.PQ else 0.0), _fmt(q_max), _fmt(q_min),
                  _fmt_finite(bus.g_shunt_mw / base, f"bus {bus.number} shunt G (pu)"),
                  _fmt_finite(bus.b_shunt_mvar / base, f"bus {bus.number} shunt B (pu)"), "0"]
        line = _cdf_bus_line(bus, values)
        if line is None:
            raise CaseFileError(f"bus {bus.number} name {bus.name!r} has spaces and does not fit columns 6-17",
                                out, None, "bus name")
        lines.append(line)
    lines += ["-999", f"BRANCH DATA FOLLOWS                         {len(network.branches)} ITEMS"]
    for br in network.branches:
        is_line = br.tap_ratio == 1.0 and br.shift_deg == 0.0
        lines.append(" ".join([f"{br.from_bus:>4d}", f"{br.to_bus:>4d}", "1", "1", "1", "0" if is_line else "1",
                               _fmt_exp(br.r_pu), _fmt_exp(br.x_pu), _fmt_exp(br.b_pu), _fmt(br.rate_mva), "0",
                               "0", "0", "0", _fmt(0.0 if is_line else br.tap_ratio), _fmt(br.shift_deg)]))
    lines += ["-999", f"GENERATOR DATA FOLLOWS                      {len(network.generators)} ITEMS",
              "(Bus  Pmax_MW  Pmin_MW  Qmax_Mvar  Qmin_Mvar  S_VA  a  b  c)"]
    for gen in network.generators:
        if not math.isfinite(gen.s_rating_mva):
            raise CaseFileError(f"generator at bus {gen.bus} has rating {gen.s_rating_mva}; only finite ratings "
                                "can be written", out, None, "generator S (VA)")
        s_va = Decimal(repr(float(gen.s_rating_mva))).scaleb(_VA_PER_MVA_EXP)
        lines.append(" ".join([f"{gen.bus:>4d}", _fmt(gen.p_max_mw), _fmt(gen.p_min_mw), _fmt(gen.q_max_mvar),
                               _fmt(gen.q_min_mvar), _decimal_text(s_va), "0", "0", "0"]))
    lines += ["-999", "END OF DATA"]
    _write_text(out, lines)
    return out


def _decimal_text(value: Decimal) -> str:
    """A decimal in plain (non-exponent) notation: ``Decimal('5E+5')`` -> ``500000``."""
    return format(value, "f")


def _write_text(out: Path, lines: Iterable[str]) -> None:
    try:
        out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise CaseFileError(f"cannot write the file: {exc.strerror or exc}", out) from exc


# ================================================================================================
# MATPOWER version 2
# ================================================================================================
# Column indices (0-based) and names, as MATPOWER's idx_bus / idx_gen / idx_brch.
BUS_I, BUS_TYPE, PD, QD, GS, BS, BUS_AREA, VM, VA, BASE_KV, ZONE, VMAX, VMIN = range(13)
GEN_BUS, PG, QG, QMAX, QMIN, VG, MBASE, GEN_STATUS, PMAX, PMIN = range(10)
F_BUS, T_BUS, BR_R, BR_X, BR_B, RATE_A, RATE_B, RATE_C, TAP, SHIFT, BR_STATUS = range(11)
_BUS_COLUMNS = ("BUS_I", "BUS_TYPE", "PD", "QD", "GS", "BS", "BUS_AREA", "VM", "VA", "BASE_KV", "ZONE", "VMAX",
                "VMIN")
_GEN_COLUMNS = ("GEN_BUS", "PG", "QG", "QMAX", "QMIN", "VG", "MBASE", "GEN_STATUS", "PMAX", "PMIN")
_BRANCH_COLUMNS = ("F_BUS", "T_BUS", "BR_R", "BR_X", "BR_B", "RATE_A", "RATE_B", "RATE_C", "TAP", "SHIFT",
                   "BR_STATUS")
_MATRIX_COLUMNS = {"bus": _BUS_COLUMNS, "gen": _GEN_COLUMNS, "branch": _BRANCH_COLUMNS}

_MP_REF, _MP_PV, _MP_PQ, _MP_ISOLATED = 3, 2, 1, 4
_MP_BUS_KIND = {_MP_PQ: BusKind.PQ, _MP_PV: BusKind.PV, _MP_REF: BusKind.SLACK}
_MP_TYPE_OF_KIND = {BusKind.PQ: _MP_PQ, BusKind.PV: _MP_PV, BusKind.SLACK: _MP_REF}

_ASSIGN_RE = re.compile(r"mpc\.([A-Za-z_]\w*)\s*=(?!=)\s*(.*)", re.DOTALL)
_FUNCTION_RE = re.compile(r"function\s+([A-Za-z_]\w*)\s*=\s*([A-Za-z_]\w*)\s*(\(\s*\))?\s*;?")
_STRING_RE = re.compile(r"'([^']*)'|\"([^\"]*)\"")


@dataclass
class _Matrix:
    name: str
    start_line: int
    rows: list[tuple[int, list[str]]] = field(default_factory=list)


def _strip_matlab_comment(text: str) -> tuple[str, bool]:
    """(code without ``%`` comment or ``...`` continuation, whether the line continues on the next one)."""
    quote: str | None = None
    prev = ""
    k = 0
    while k < len(text):
        ch = text[k]
        if quote:
            if ch == quote:
                quote = None
        elif ch == "%":
            return text[:k], False
        elif text.startswith("...", k):
            return text[:k], True
        elif ch == '"' or (ch == "'" and not (prev.isalnum() or prev in "_)]}'.")):
            quote = ch
        if not ch.isspace():
            prev = ch
        k += 1
    return text, False


def _matlab_logical_lines(lines: Sequence[str]) -> list[tuple[int, str]]:
    """(first line number, code) with comments removed and ``...`` continuations joined."""
    out: list[tuple[int, str]] = []
    pending: tuple[int, str] | None = None
    in_block_comment = False
    for k, raw in enumerate(lines):
        if raw.strip() == "%{":
            in_block_comment = True
            continue
        if in_block_comment:
            if raw.strip() == "%}":
                in_block_comment = False
            continue
        code, continues = _strip_matlab_comment(raw)
        if pending is not None:
            start, code = pending[0], pending[1] + " " + code
        else:
            start = k + 1
        if continues:
            pending = (start, code)
        else:
            pending = None
            out.append((start, code))
    if pending is not None:
        out.append(pending)
    return out


def _find_unquoted(text: str, chars: str) -> int:
    quote: str | None = None
    prev = ""
    for k, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = None
        elif ch in chars:
            return k
        elif ch == '"' or (ch == "'" and not (prev.isalnum() or prev in "_)]}'.")):
            quote = ch
        if not ch.isspace():
            prev = ch
    return -1


def _mp_statements(ctx: _Context, lines: Sequence[str]) -> tuple[dict[str, tuple[int, str]], dict[str, _Matrix]]:
    """Scalar assignments ``mpc.x = value;`` and matrices ``mpc.x = [ ... ];`` of a MATPOWER file."""
    scalars: dict[str, tuple[int, str]] = {}
    matrices: dict[str, _Matrix] = {}
    current: _Matrix | None = None        # an open [ ] literal
    closer = "]"
    queue = list(reversed(_matlab_logical_lines(lines)))
    while queue:
        line, code = queue.pop()
        if current is not None:
            stripped = code.strip()
            if _ASSIGN_RE.match(stripped) or stripped.startswith("function"):
                raise ctx.error(f"matrix opened at line {current.start_line} is not closed with '{closer};' before "
                                f"{_show(stripped)}", line, f"mpc.{current.name}")
            end = _find_unquoted(code, closer)
            body = code if end < 0 else code[:end]
            if closer == "]":
                if _find_unquoted(body, "[{") >= 0:
                    raise ctx.error("nested '[' or '{' inside a matrix", line, f"mpc.{current.name}")
                for row_text in body.split(";"):
                    tokens = row_text.replace(",", " ").split()
                    if tokens:
                        current.rows.append((line, tokens))
            if end >= 0:
                rest = code[end + 1:].lstrip()
                if rest.startswith(";"):
                    rest = rest[1:]
                if current.name in matrices:
                    raise ctx.error(f"second definition (the first is at line {matrices[current.name].start_line})",
                                    current.start_line, f"mpc.{current.name}")
                matrices[current.name] = current
                current = None
                if rest.strip():
                    queue.append((line, rest))
            continue
        stripped = code.strip().rstrip(",").strip()
        if not stripped or stripped in ("end", "end;", "return", "return;"):
            continue
        function = _FUNCTION_RE.fullmatch(stripped)
        if stripped.startswith("function"):
            if function is None:
                raise ctx.error("only MATPOWER version 2 case files ('function mpc = name') are supported", line,
                                "function")
            continue
        assign = _ASSIGN_RE.fullmatch(stripped)
        if assign is None:
            raise ctx.error(f"unsupported statement {_show(stripped)}: the reader does not run MATLAB code; "
                            "write the final numbers into the mpc matrices", line)
        name, rhs = assign.group(1), assign.group(2).strip()
        if rhs.startswith("[") or (rhs.startswith("{") and name not in _MATRIX_COLUMNS):
            closer = "]" if rhs[0] == "[" else "}"   # cell arrays (bus_name, ...) are skipped to their end
            current = _Matrix(name, line)
            queue.append((line, rhs[1:]))
            continue
        if name in _MATRIX_COLUMNS:
            raise ctx.error(f"expected a matrix literal '[ ... ];', found {_show(rhs)}", line, f"mpc.{name}")
        end = _find_unquoted(rhs, ";")
        if end >= 0:
            rhs, rest = rhs[:end].strip(), rhs[end + 1:]
            if rest.strip():
                queue.append((line, rest))
        if name in scalars:
            raise ctx.error(f"second definition (the first is at line {scalars[name][0]})", line, f"mpc.{name}")
        scalars[name] = (line, rhs)
    if current is not None:
        raise ctx.error(f"matrix is not closed with '{closer};' (end of file reached)", current.start_line,
                        f"mpc.{current.name}")
    return scalars, matrices


def _mp_matrix(ctx: _Context, matrices: dict[str, _Matrix], name: str, n_lines: int) -> list[tuple[int, list[str]]]:
    columns = _MATRIX_COLUMNS[name]
    if name not in matrices:
        raise ctx.error(f"no 'mpc.{name} = [ ... ];' matrix in the file", n_lines, f"mpc.{name}")
    matrix = matrices[name]
    width = len(matrix.rows[0][1]) if matrix.rows else 0
    for line, tokens in matrix.rows:
        if len(tokens) != width:
            raise ctx.error(f"row has {len(tokens)} columns but the first row has {width}", line, f"mpc.{name}")
        if len(tokens) < len(columns):
            raise ctx.error(f"row has {len(tokens)} columns, at least {len(columns)} required "
                            f"({' '.join(columns)})", line, f"mpc.{name}")
    return matrix.rows


def read_matpower(path: str | os.PathLike[str]) -> Network:
    """Read a MATPOWER version 2 case file (``mpc.baseMVA``, ``mpc.bus``, ``mpc.gen``, ``mpc.branch``).

    Only literals are read: rows separated by ``;`` or new lines, values by spaces, tabs or commas, ``%``
    comments and ``...`` continuations. ``mpc.gencost`` and other fields are ignored; any other MATLAB statement
    is rejected (the reader never runs code, so a file that converts its own numbers would be misread).

    Column meanings are MATPOWER's: bus ``BUS_I TYPE PD QD GS BS AREA VM VA BASE_KV ZONE VMAX VMIN``, gen
    ``BUS PG QG QMAX QMIN VG MBASE STATUS PMAX PMIN ...``, branch ``F T R X B RATEA RATEB RATEC RATIO ANGLE
    STATUS ...``. Isolated buses (type 4), the branches and generators attached to them, and out-of-service
    branches and generators (``STATUS`` 0) are dropped. A ratio of 0 means 1 (a line). Voltage limits come from
    ``VMIN``/``VMAX``; the voltage of a PV or reference bus with a generator is the generator's ``VG``.

    Buses are named ``Bus<number>``. A generator at the reference bus is the substation (no rating); any other
    generator is an inverter whose ``s_rating_mva`` is its ``PMAX``: a PV inverter's real-power limit equals
    its apparent-power rating (no rating when ``PMAX`` is not positive and finite).

    :raises CaseFileError: any problem in the file, naming the line and field.
    """
    ctx = _Context(Path(os.fspath(path)))
    lines = _read_lines(ctx)
    n_lines = max(len(lines), 1)
    scalars, matrices = _mp_statements(ctx, lines)

    if "version" in scalars:
        line, text = scalars["version"]
        match = _STRING_RE.fullmatch(text)
        version = match.group(1) if match and match.group(1) is not None else (match.group(2) if match else text)
        if version != "2":
            raise ctx.error(f"MATPOWER case format version {_show(text)} is not supported (only '2')", line,
                            "mpc.version")
    if "baseMVA" not in scalars:
        raise ctx.error("no 'mpc.baseMVA = ...;' in the file", n_lines, "mpc.baseMVA")
    line, text = scalars["baseMVA"]
    s_base_mva = _number(ctx, text, line, "mpc.baseMVA")
    _check_range(ctx, s_base_mva > 0, f"base must be positive, got {text}", line, "mpc.baseMVA")

    # ---- buses
    bus_line: dict[int, int] = {}
    isolated: set[int] = set()
    bus_values: list[tuple[int, int, int, list[float]]] = []      # (line, number, type, values)
    slack_line: int | None = None
    for line, tokens in _mp_matrix(ctx, matrices, "bus", n_lines):
        where = "mpc.bus {}"
        number = _integral(ctx, tokens[BUS_I], line, where.format("BUS_I"))
        _check_range(ctx, number > 0, f"bus number must be positive, got {tokens[BUS_I]}", line,
                     where.format("BUS_I"))
        if number in bus_line:
            raise ctx.error(f"duplicate bus {number} (first defined at line {bus_line[number]})", line,
                            where.format("BUS_I"))
        bus_line[number] = line
        bus_type = _integral(ctx, tokens[BUS_TYPE], line, where.format("BUS_TYPE"))
        if bus_type not in (1, 2, 3, 4):
            raise ctx.error(f"bus type {bus_type} is not 1 (PQ), 2 (PV), 3 (reference) or 4 (isolated)", line,
                            where.format("BUS_TYPE"))
        values = [_number(ctx, tokens[c], line, where.format(_BUS_COLUMNS[c])) for c in range(len(_BUS_COLUMNS))]
        if bus_type == _MP_ISOLATED:
            isolated.add(number)
            continue
        if bus_type == _MP_REF:
            if slack_line is not None:
                raise ctx.error(f"second reference bus (type 3); the first is at line {slack_line}", line,
                                where.format("BUS_TYPE"))
            slack_line = line
        _check_range(ctx, values[VM] > 0, f"voltage must be positive, got {tokens[VM]}", line, where.format("VM"))
        _check_range(ctx, values[BASE_KV] >= 0, f"base kV must not be negative, got {tokens[BASE_KV]}", line,
                     where.format("BASE_KV"))
        _check_range(ctx, values[VMAX] >= values[VMIN], f"VMAX ({tokens[VMAX]}) is below VMIN ({tokens[VMIN]})",
                     line, where.format("VMAX"))
        bus_values.append((line, number, bus_type, values))
    if slack_line is None:
        first = matrices["bus"].start_line
        raise ctx.error("no reference bus (type 3) in the bus matrix", first, "mpc.bus BUS_TYPE")
    slack = next(number for _, number, t, _ in bus_values if t == _MP_REF)

    # ---- generators
    gens: list[Generator] = []
    gen_vg: dict[int, float] = {}
    inverter_line: dict[int, int] = {}
    for line, tokens in _mp_matrix(ctx, matrices, "gen", n_lines):
        where = "mpc.gen {}"
        bus = _integral(ctx, tokens[GEN_BUS], line, where.format("GEN_BUS"))
        if bus not in bus_line:
            raise ctx.error(f"unknown bus {bus} (not in mpc.bus)", line, where.format("GEN_BUS"))
        values = {c: _number(ctx, tokens[c], line, where.format(_GEN_COLUMNS[c]),
                             allow_inf=c in (QMAX, QMIN, PMAX, PMIN)) for c in range(len(_GEN_COLUMNS))}
        if values[GEN_STATUS] <= 0 or bus in isolated:
            continue
        if bus != slack:
            if bus in inverter_line:
                raise ctx.error(f"second in-service generator at bus {bus} (the first is at line "
                                f"{inverter_line[bus]}); only the reference bus may have several", line,
                                where.format("GEN_BUS"))
            inverter_line[bus] = line
        _check_range(ctx, values[PMAX] >= values[PMIN], f"PMAX ({tokens[PMAX]}) is below PMIN ({tokens[PMIN]})",
                     line, where.format("PMAX"))
        _check_range(ctx, values[QMAX] >= values[QMIN], f"QMAX ({tokens[QMAX]}) is below QMIN ({tokens[QMIN]})",
                     line, where.format("QMAX"))
        _check_range(ctx, values[VG] > 0, f"voltage set point must be positive, got {tokens[VG]}", line,
                     where.format("VG"))
        p_max = values[PMAX]
        s_rating = p_max if bus != slack and 0 < p_max < math.inf else 0.0
        gens.append(Generator(bus, p_max_mw=p_max, p_min_mw=values[PMIN], q_max_mvar=values[QMAX],
                              q_min_mvar=values[QMIN], s_rating_mva=s_rating, p_mw=values[PG],
                              q_mvar=values[QG]))
        gen_vg.setdefault(bus, values[VG])

    # ---- branches
    branches: list[Branch] = []
    for line, tokens in _mp_matrix(ctx, matrices, "branch", n_lines):
        where = "mpc.branch {}"
        ends = []
        for c in (F_BUS, T_BUS):
            number = _integral(ctx, tokens[c], line, where.format(_BRANCH_COLUMNS[c]))
            if number not in bus_line:
                raise ctx.error(f"unknown bus {number} (not in mpc.bus)", line, where.format(_BRANCH_COLUMNS[c]))
            ends.append(number)
        values = [_number(ctx, tokens[c], line, where.format(_BRANCH_COLUMNS[c]))
                  for c in range(len(_BRANCH_COLUMNS))]
        if values[BR_STATUS] <= 0 or ends[0] in isolated or ends[1] in isolated:
            continue
        if ends[0] == ends[1]:
            raise ctx.error(f"branch connects bus {ends[0]} to itself", line, where.format("T_BUS"))
        if values[BR_R] == 0 and values[BR_X] == 0:
            raise ctx.error("zero impedance (BR_R = BR_X = 0)", line, where.format("BR_R, BR_X"))
        _check_range(ctx, values[RATE_A] >= 0, f"rating must not be negative, got {tokens[RATE_A]}", line,
                     where.format("RATE_A"))
        _check_range(ctx, values[TAP] >= 0, f"ratio must not be negative, got {tokens[TAP]}", line,
                     where.format("TAP"))
        branches.append(Branch(ends[0], ends[1], r_pu=values[BR_R], x_pu=values[BR_X], b_pu=values[BR_B],
                               rate_mva=values[RATE_A], tap_ratio=values[TAP] if values[TAP] != 0 else 1.0,
                               shift_deg=values[SHIFT]))

    buses = []
    for _, number, bus_type, values in bus_values:
        v_pu = gen_vg.get(number, values[VM]) if bus_type in (_MP_PV, _MP_REF) else values[VM]
        buses.append(Bus(number, f"Bus{number}", _MP_BUS_KIND[bus_type], base_kv=values[BASE_KV], v_pu=v_pu,
                         angle_deg=values[VA], p_load_mw=values[PD], q_load_mvar=values[QD],
                         g_shunt_mw=values[GS], b_shunt_mvar=values[BS], v_min_pu=values[VMIN],
                         v_max_pu=values[VMAX]))
    return _build_network(ctx, ctx.path.stem, s_base_mva, buses, branches, gens)


def write_matpower(network: Network, path: str | os.PathLike[str]) -> Path:
    """Write ``network`` as a MATPOWER version 2 case file (all numbers final, per unit / MW; no code).

    Reading it back with :func:`read_matpower` gives the same network, except what the format cannot hold:
    bus names (read back as ``Bus<number>``) and an inverter rating different from its ``p_max_mw`` (read back
    as ``p_max_mw``). The function name is the file name, made a valid MATLAB identifier.

    :returns: the path written.
    :raises CaseFileError: the file cannot be written.
    """
    out = Path(os.fspath(path))
    try:
        return _write_matpower(network, out)
    except _UnwritableValue as exc:
        raise CaseFileError(str(exc), out) from None


def _write_matpower(network: Network, out: Path) -> Path:
    function = re.sub(r"\W", "_", out.stem) or "case"
    if not function[0].isalpha():
        function = "case_" + function
    lines = [f"function mpc = {function}",
             f"%{function.upper()}  {network.name} (written by pvq write_matpower)",
             "",
             "%% MATPOWER Case Format : Version 2",
             "mpc.version = '2';",
             "",
             "%% system MVA base",
             f"mpc.baseMVA = {_fmt(network.s_base_mva)};",
             "",
             "%% bus data",
             "%\tbus_i\ttype\tPd\tQd\tGs\tBs\tarea\tVm\tVa\tbaseKV\tzone\tVmax\tVmin",
             "mpc.bus = ["]
    for bus in network.buses:
        row = [str(bus.number), str(_MP_TYPE_OF_KIND[bus.kind]), _fmt(bus.p_load_mw), _fmt(bus.q_load_mvar),
               _fmt(bus.g_shunt_mw), _fmt(bus.b_shunt_mvar), "1", _fmt(bus.v_pu), _fmt(bus.angle_deg),
               _fmt(bus.base_kv), "1", _fmt(bus.v_max_pu), _fmt(bus.v_min_pu)]
        lines.append("\t" + "\t".join(row) + ";")
    lines += ["];", "", "%% generator data", "%\tbus\tPg\tQg\tQmax\tQmin\tVg\tmBase\tstatus\tPmax\tPmin",
              "mpc.gen = ["]
    for gen in network.generators:
        v_set = network.buses[network.bus_index(gen.bus)].v_pu
        row = [str(gen.bus), _fmt(gen.p_mw), _fmt(gen.q_mvar), _fmt(gen.q_max_mvar), _fmt(gen.q_min_mvar),
               _fmt(v_set), _fmt(network.s_base_mva), "1", _fmt(gen.p_max_mw), _fmt(gen.p_min_mw)]
        lines.append("\t" + "\t".join(row) + ";")
    lines += ["];", "", "%% branch data",
              "%\tfbus\ttbus\tr\tx\tb\trateA\trateB\trateC\tratio\tangle\tstatus\tangmin\tangmax",
              "mpc.branch = ["]
    for br in network.branches:
        is_line = br.tap_ratio == 1.0 and br.shift_deg == 0.0
        row = [str(br.from_bus), str(br.to_bus), _fmt(br.r_pu), _fmt(br.x_pu), _fmt(br.b_pu), _fmt(br.rate_mva),
               "0", "0", _fmt(0.0 if is_line else br.tap_ratio), _fmt(br.shift_deg), "1", "-360", "360"]
        lines.append("\t" + "\t".join(row) + ";")
    lines += ["];", "", "%%-----  OPF Data  -----%%", "%% generator cost data (unused by pvq)",
              "%\t2\tstartup\tshutdown\tn\tc(n-1)\t...\tc0", "mpc.gencost = ["]
    lines += ["\t2\t0\t0\t3\t0\t0\t0;" for _ in network.generators]
    lines += ["];"]
    _write_text(out, lines)
    return out
