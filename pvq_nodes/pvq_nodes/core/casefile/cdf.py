"""IEEE Common Data Format case files (``.cf``, ``.cdf``, ``.txt``): reader and writer.

The 1973 "Common format for exchange of solved load flow data" (ref. [2] of the thesis), with the variant of
the thesis' ``readCF`` (appendix A.2): an extra ``GENERATOR DATA FOLLOWS`` section that gives each generator's
P/Q limits and apparent-power rating. :func:`write_cdf` output reads back as the same network.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Sequence

from ..network import Branch, Bus, BusKind, Generator, Network
from .errors import CaseFileError, _Context, _show
from .text import (_INT_RE, _UnwritableValue, _build_network, _check_range, _fmt, _fmt_exp, _fmt_finite, _integer,
                   _number, _read_lines, _write_text)

CDF_SUFFIXES: tuple[str, ...] = (".cf", ".cdf", ".txt")

DEFAULT_V_MIN_PU = 0.95
DEFAULT_V_MAX_PU = 1.05

_VA_PER_MVA_EXP = 6                       # S in the generator section is in VA: MVA = VA * 10**-6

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
    for k, br in enumerate(network.branches):
        if br.g_pu:
            raise CaseFileError(f"branch {k + 1} ({br.from_bus}-{br.to_bus}) has shunt conductance "
                                f"g_pu={br.g_pu:g}, which the CDF format cannot hold; write a MATPOWER file",
                                out, None, "branch G")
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
