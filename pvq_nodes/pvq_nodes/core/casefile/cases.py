"""Shipped case files by name, and :func:`read_case`, which reads a name or a path in the format of its extension."""

from __future__ import annotations

import os
from pathlib import Path

from ..network import Network
from .cdf import CDF_SUFFIXES, read_cdf
from .errors import CaseFileError
from .matpower import MATPOWER_SUFFIXES, read_matpower

_CASES_DIR = Path(__file__).resolve().parents[2] / "data" / "cases"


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
