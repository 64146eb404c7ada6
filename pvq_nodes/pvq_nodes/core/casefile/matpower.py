"""MATPOWER version 2 case files (``.m``): reader and writer.

The reader takes the ``mpc.baseMVA``, ``mpc.bus``, ``mpc.gen`` and ``mpc.branch`` literals of a MATPOWER case
file. No MATLAB code is executed; a file that converts its own data with code (as MATPOWER's own
``case33bw.m`` does at its end) is rejected with a message saying so. :func:`write_matpower` output reads back
as the same network.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from ..network import Branch, Bus, BusKind, Generator, Network
from .errors import CaseFileError, _Context, _show
from .text import _UnwritableValue, _build_network, _check_range, _fmt, _integral, _number, _read_lines, _write_text

MATPOWER_SUFFIXES: tuple[str, ...] = (".m",)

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
            else:                          # a cell array: its quoted strings, one row per string
                for match in _STRING_RE.finditer(body.replace("''", "\0")):
                    text = match.group(1) if match.group(1) is not None else match.group(2)
                    current.rows.append((line, [text.replace("\0", "'")]))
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


def _mp_bus_names(ctx: _Context, matrices: dict[str, _Matrix], bus_line: dict[int, int]) -> dict[int, str]:
    """MATPOWER's optional ``mpc.bus_name`` cell array (one quoted name per ``mpc.bus`` row), by bus number."""
    if "bus_name" not in matrices:
        return {}
    matrix = matrices["bus_name"]
    if len(matrix.rows) != len(bus_line):
        raise ctx.error(f"{len(matrix.rows)} names but mpc.bus has {len(bus_line)} rows; give one name per bus",
                        matrix.start_line, "mpc.bus_name")
    return {number: tokens[0] for number, (_, tokens) in zip(bus_line, matrix.rows)}


def _mp_branch_g(ctx: _Context, matrices: dict[str, _Matrix], n_branch_rows: int) -> list[float]:
    """pvq's ``mpc.branch_g`` column (one value per ``mpc.branch`` row: the branch's total shunt conductance,
    per unit, as pandapower's BR_G), or zeros when the file has none. MATPOWER itself ignores the field."""
    if "branch_g" not in matrices:
        return [0.0] * n_branch_rows
    matrix = matrices["branch_g"]
    if len(matrix.rows) != n_branch_rows:
        raise ctx.error(f"{len(matrix.rows)} rows but mpc.branch has {n_branch_rows}; give one value per branch",
                        matrix.start_line, "mpc.branch_g")
    values = []
    for line, tokens in matrix.rows:
        if len(tokens) != 1:
            raise ctx.error(f"row has {len(tokens)} columns; expected 1 (the branch's shunt conductance)", line,
                            "mpc.branch_g")
        value = _number(ctx, tokens[0], line, "mpc.branch_g")
        _check_range(ctx, value >= 0, f"shunt conductance must not be negative, got {tokens[0]}", line,
                     "mpc.branch_g")
        values.append(value)
    return values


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

    Buses are named from ``mpc.bus_name`` when the file has it, else ``Bus<number>``; ``mpc.branch_g`` (pvq's,
    one value per branch row) gives branch shunt conductances. A generator at the reference bus is the
    substation (no rating); any other generator is an inverter whose ``s_rating_mva`` is its ``PMAX``: a PV inverter's real-power limit equals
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
    branch_rows = _mp_matrix(ctx, matrices, "branch", n_lines)
    shunt_g = _mp_branch_g(ctx, matrices, len(branch_rows))
    for row, (line, tokens) in enumerate(branch_rows):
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
                               g_pu=shunt_g[row], rate_mva=values[RATE_A],
                               tap_ratio=values[TAP] if values[TAP] != 0 else 1.0, shift_deg=values[SHIFT]))

    names = _mp_bus_names(ctx, matrices, bus_line)
    buses = []
    for _, number, bus_type, values in bus_values:
        v_pu = gen_vg.get(number, values[VM]) if bus_type in (_MP_PV, _MP_REF) else values[VM]
        buses.append(Bus(number, names.get(number, f"Bus{number}"), _MP_BUS_KIND[bus_type],
                         base_kv=values[BASE_KV], v_pu=v_pu, angle_deg=values[VA], p_load_mw=values[PD], q_load_mvar=values[QD],
                         g_shunt_mw=values[GS], b_shunt_mvar=values[BS], v_min_pu=values[VMIN],
                         v_max_pu=values[VMAX]))
    return _build_network(ctx, ctx.path.stem, s_base_mva, buses, branches, gens)


def write_matpower(network: Network, path: str | os.PathLike[str]) -> Path:
    """Write ``network`` as a MATPOWER version 2 case file (all numbers final, per unit / MW; no code).

    Reading it back with :func:`read_matpower` gives the same network, except what the format cannot hold: an
    inverter rating different from its ``p_max_mw`` (read back as ``p_max_mw``). Bus names other than
    ``Bus<number>`` go into MATPOWER's ``mpc.bus_name``; branch shunt conductances into ``mpc.branch_g``. The
    function name is the file name, made a valid MATLAB identifier.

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
    lines += ["];"]
    if any(bus.name != f"Bus{bus.number}" for bus in network.buses):
        lines += ["", "%% bus names", "mpc.bus_name = {"]
        lines += ["\t'" + bus.name.replace("'", "''") + "';" for bus in network.buses]
        lines += ["};"]
    if any(br.g_pu for br in network.branches):
        lines += ["", "%% branch shunt conductance, p.u. (pvq extension, as pandapower's BR_G: a transformer's",
                  "%% magnetising losses, half at each end; MATPOWER ignores this field)", "mpc.branch_g = ["]
        lines += [f"\t{_fmt(br.g_pu)};" for br in network.branches]
        lines += ["];"]
    lines += ["", "%%-----  OPF Data  -----%%", "%% generator cost data (unused by pvq)",
              "%\t2\tstartup\tshutdown\tn\tc(n-1)\t...\tc0", "mpc.gencost = ["]
    lines += ["\t2\t0\t0\t3\t0\t0\t0;" for _ in network.generators]
    lines += ["];"]
    _write_text(out, lines)
    return out
