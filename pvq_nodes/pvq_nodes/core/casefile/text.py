"""Text and number helpers shared by the case-file readers and writers (private to the package).

Reading: a case file is a modest-sized UTF-8 text file; numbers are plain decimal tokens, never NaN.
Writing: numbers as the shortest text that reads back exactly.
"""

from __future__ import annotations

import math
import re
from decimal import Decimal
from pathlib import Path
from typing import Iterable, Sequence

from ..network import Branch, Bus, Generator, Network, NetworkError
from .errors import CaseFileError, _Context, _show

_MAX_FILE_BYTES = 64 * 1024 * 1024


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


def _write_text(out: Path, lines: Iterable[str]) -> None:
    try:
        out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise CaseFileError(f"cannot write the file: {exc.strerror or exc}", out) from exc
