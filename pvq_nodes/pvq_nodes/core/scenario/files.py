"""Finding and reading scenario and fault-preset files: shipped names (``data/scenarios``, ``data/faults``) or
paths, read as UTF-8 text of at most 1 MiB. Every problem is a :class:`ScenarioError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

from ..profiles import short_repr
from .errors import ScenarioError

__all__ = ["is_bare_name", "is_file_name", "locate_scenario", "read_text", "shipped_fault_presets",
           "shipped_scenarios"]

_SCENARIOS_DIR = Path(__file__).resolve().parents[2] / "data" / "scenarios"
_FAULT_PRESETS_DIR = Path(__file__).resolve().parents[2] / "data" / "faults"
_SCENARIO_SUFFIXES = (".yaml", ".yml")
_MAX_FILE_BYTES = 1024 * 1024


def shipped_scenarios() -> dict[str, Path]:
    """The scenario files shipped with the package, by name (file name without extension), sorted."""
    found: dict[str, Path] = {}
    if _SCENARIOS_DIR.is_dir():
        for path in sorted(_SCENARIOS_DIR.iterdir()):
            if path.is_file() and path.suffix.lower() in _SCENARIO_SUFFIXES:
                found.setdefault(path.stem, path)
    return found


def is_bare_name(text: str) -> bool:
    return os.sep not in text and "/" not in text and not Path(text).suffix


def locate_scenario(path_or_name: str | os.PathLike[str]) -> tuple[Path, str]:
    """The scenario file for a shipped name or a path, and how messages should name it."""
    if isinstance(path_or_name, str) and is_bare_name(path_or_name):
        shipped = shipped_scenarios()
        if path_or_name in shipped:
            return shipped[path_or_name], shipped[path_or_name].name
        if not is_file_name(path_or_name, "scenario", shipped):
            names = ", ".join(shipped) or "(none)"
            raise ScenarioError(path_or_name, "", f"not a shipped scenario name and no such file; "
                                                  f"shipped scenarios: {names}")
    try:
        path = Path(os.fspath(path_or_name))
    except TypeError:
        raise ScenarioError("<scenario>", "", f"expected a scenario name or path, got {short_repr(path_or_name)}") \
            from None
    return path, os.fspath(path)


def is_file_name(name: str, what: str, shipped: Mapping[str, Path]) -> bool:
    """``Path(name).is_file()``, with an OS error (a name too long for the file system) as a ScenarioError."""
    try:
        return Path(name).is_file()
    except OSError as exc:
        raise ScenarioError(name, "", f"not a shipped {what} name, and not a usable file name "
                                      f"({exc.strerror or exc}); shipped {what}s: {', '.join(shipped) or '(none)'}"
                            ) from None


def read_text(path: Path, display: str) -> str:
    try:
        if not path.is_file():
            what = "not a regular file" if path.exists() else "no such file"
            raise ScenarioError(path, "", what, display=display)
        size = path.stat().st_size
        if size > _MAX_FILE_BYTES:
            raise ScenarioError(path, "", f"file too large for a scenario ({size} bytes, limit "
                                          f"{_MAX_FILE_BYTES})", display=display)
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(path, "", f"not UTF-8 text ({exc.reason} at byte {exc.start})", display=display) \
            from None
    except OSError as exc:
        raise ScenarioError(path, "", f"cannot read: {exc.strerror or exc}", display=display) from None


def shipped_fault_presets() -> dict[str, Path]:
    """The fault presets shipped with the package (``data/faults/<name>.yaml``), by name, sorted."""
    found: dict[str, Path] = {}
    if _FAULT_PRESETS_DIR.is_dir():
        for path in sorted(_FAULT_PRESETS_DIR.iterdir()):
            if path.is_file() and path.suffix.lower() in _SCENARIO_SUFFIXES:
                found.setdefault(path.stem, path)
    return found
