"""Fault presets (``data/faults/<name>.yaml``, for ``pvq experiment comm-loss --faults NAME,...``).

A preset is ``{description, faults, min_duration_s}``; :func:`load_fault_preset` gives its ``faults`` section
with every key filled in, to be applied over a scenario as the override ``{"faults": ...}``, which replaces the
scenario's own faults. The preset's fields are checked against the scenario when that loads.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..profiles import short_repr
from .errors import ScenarioError
from .faults_reader import FAULTS_KEYS, NETWORK_FAULT_KEYS
from .fields import FieldReader
from .files import is_bare_name, is_file_name, read_text, shipped_fault_presets
from .overrides import copy_plain
from .yaml_dialect import parse_yaml

__all__ = ["fault_preset_description", "fault_preset_min_duration_s", "load_fault_preset"]

_PRESET_KEYS = ("description", "faults", "min_duration_s")


def _read_fault_preset(name_or_path: str | os.PathLike[str]) -> tuple[str, dict[str, Any], float | None]:
    """``(description, faults, min_duration_s)`` of a preset file, the ``faults`` section with every key filled
    in (``min_duration_s`` ``None`` when the preset does not ask for one)."""
    if isinstance(name_or_path, str) and is_bare_name(name_or_path):
        shipped = shipped_fault_presets()
        if name_or_path in shipped:
            path, display = shipped[name_or_path], shipped[name_or_path].name
        elif is_file_name(name_or_path, "fault preset", shipped):
            path, display = Path(name_or_path), name_or_path
        else:
            raise ScenarioError(name_or_path, "", f"not a shipped fault preset name and no such file; shipped "
                                                  f"fault presets: {', '.join(shipped) or '(none)'}")
    else:
        try:
            path = Path(os.fspath(name_or_path))
        except TypeError:
            raise ScenarioError("<fault preset>", "", f"expected a fault preset name or path, got "
                                                      f"{short_repr(name_or_path)}") from None
        display = os.fspath(path)
    data, root = parse_yaml(read_text(path, display), path, display)
    ctx = FieldReader(path, display, root)
    if data is None:
        raise ScenarioError(path, "", "empty file; a fault preset is a mapping with keys description, faults",
                            display=display)
    top = ctx.mapping(data, (), _PRESET_KEYS, required=("faults",))
    description = ctx.string(top["description"], ("description",)) if top.get("description") is not None else ""
    min_duration_s = None
    if top.get("min_duration_s") is not None:
        min_duration_s = ctx.number(top["min_duration_s"], ("min_duration_s",), gt=0.0)
    faults = ctx.mapping(top["faults"] if top["faults"] is not None else {}, ("faults",), FAULTS_KEYS)
    seed = faults.get("seed")
    if seed is not None:
        seed = ctx.integer(seed, ("faults", "seed"))
    section = {"seed": 0 if seed is None else seed,
               "links": ctx.sequence(faults.get("links") or [], ("faults", "links"), "link impairments"),
               "events": ctx.sequence(faults.get("events") or [], ("faults", "events"), "events"),
               "network": ctx.mapping(faults.get("network") or {}, ("faults", "network"), NETWORK_FAULT_KEYS)}
    return description, copy_plain(section), min_duration_s


def load_fault_preset(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``faults`` section of a fault preset (a shipped name, see :func:`shipped_fault_presets`, or a path),
    with every key (``seed``, ``links``, ``events``, ``network``) filled in, so that
    ``load_scenario(scenario, overrides={"faults": load_fault_preset(name)})`` gives the run exactly the
    preset's faults (whatever faults the scenario file had are replaced). The preset's fields are checked
    against the scenario there (buses, node names, duration).

    :raises ScenarioError: unknown name, unreadable file, or a preset that is not ``{description, faults}``.
    """
    return _read_fault_preset(name_or_path)[1]


def fault_preset_min_duration_s(name_or_path: str | os.PathLike[str]) -> float | None:
    """The ``min_duration_s`` of a fault preset: the shortest run in which its faults and the recovery from them
    fit (e.g. a restarted process has to start, be discovered and act before the run ends); ``None`` = any.
    ``pvq experiment comm-loss`` runs every variant at least that long, baselines included, so that the
    records integrate over the same time."""
    return _read_fault_preset(name_or_path)[2]


def fault_preset_description(name_or_path: str | os.PathLike[str]) -> str:
    """The ``description`` of a fault preset (``""`` without one)."""
    return _read_fault_preset(name_or_path)[0]


# ================================================================================================
