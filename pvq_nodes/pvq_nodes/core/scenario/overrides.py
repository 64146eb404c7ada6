"""Overrides set on a scenario document before it is validated (``pvq run --rtf``, experiments, presets).

Overrides are nested mappings (``{"dispatch": {"enabled": False}}``) or field paths (``{"plants[0].bus": 5}``):
mappings merge, every other value (a profile ``{t_s, value}`` included) replaces. :func:`apply_overrides`
returns a copy of the document and the overridden paths, which :class:`FieldReader` marks in its messages.
"""

from __future__ import annotations

import re
from typing import Any, Mapping

from ..profiles import short_repr
from .errors import ScenarioError
from .fields import FieldReader, Segment, format_field

__all__ = ["apply_overrides", "copy_plain", "split_override_key"]

_OVERRIDE_TOKEN_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def split_override_key(key: str) -> tuple[Segment, ...] | None:
    """``"plants[0].bus"`` / ``"dispatch.enabled"`` -> segments, or ``None`` if malformed."""
    segments: list[Segment] = []
    pos = 0
    while pos < len(key):
        if segments and key[pos] == ".":
            pos += 1
            match = _OVERRIDE_TOKEN_RE.match(key, pos)
            if match is None or match.group(1) is None:
                return None
        else:
            match = _OVERRIDE_TOKEN_RE.match(key, pos)
            # the first token is a name; later ones without a dot must be indices
            if match is None or (match.group(1) is None) != bool(segments):
                return None
        segments.append(match.group(1) if match.group(1) is not None else int(match.group(2)))
        pos = match.end()
    return tuple(segments) if segments else None


def _flatten_overrides(overrides: Mapping[Any, Any], prefix: tuple[Segment, ...] = ()
                       ) -> list[tuple[tuple[Segment, ...], Any]]:
    """Nested dicts and dotted keys to ``(segments, value)`` leaves. Dicts merge; everything else replaces."""
    leaves: list[tuple[tuple[Segment, ...], Any]] = []
    for key, value in overrides.items():
        segments = split_override_key(key) if isinstance(key, str) else None
        if segments is None:
            raise ValueError(f"override key {short_repr(key)} is not a field path such as 'dispatch.enabled' "
                             f"or 'plants[0].irradiance_w_m2'")
        path = prefix + segments
        if isinstance(value, Mapping) and value and not _looks_like_profile(value):
            leaves.extend(_flatten_overrides(value, path))
        else:
            leaves.append((path, value))
    return leaves


def _looks_like_profile(value: Mapping[Any, Any]) -> bool:
    return set(value) <= {"t_s", "value"}


def apply_overrides(data: Any, overrides: Mapping[Any, Any], ctx: FieldReader) -> tuple[Any, list[tuple[Segment, ...]]]:
    """A deep copy of ``data`` with the overrides set; the overridden paths (for messages)."""
    if not isinstance(overrides, Mapping):
        raise ScenarioError(ctx.path, "", f"overrides must be a mapping, got {short_repr(overrides)}",
                            display=ctx.display)
    try:
        leaves = _flatten_overrides(overrides)
    except ValueError as exc:
        raise ScenarioError(ctx.path, "", str(exc), display=ctx.display) from None
    data = copy_plain(data)
    if data is None:
        data = {}
    paths = []
    for segments, value in leaves:
        node = data
        for depth, seg in enumerate(segments[:-1]):
            nxt_seg = segments[depth + 1]
            if isinstance(seg, str):
                if not isinstance(node, dict):
                    raise ctx.error(segments[:depth], "cannot apply the override: not a mapping here")
                if seg not in node or node[seg] is None:
                    node[seg] = [] if isinstance(nxt_seg, int) else {}
                node = node[seg]
            else:
                if not isinstance(node, list) or not 0 <= seg < len(node):
                    raise ScenarioError(ctx.path, format_field(segments[: depth + 1]),
                                        "cannot apply the override: no such list entry", display=ctx.display)
                node = node[seg]
        last = segments[-1]
        if isinstance(last, str):
            if not isinstance(node, dict):
                raise ScenarioError(ctx.path, format_field(segments[:-1]),
                                    "cannot apply the override: not a mapping here", display=ctx.display)
            node[last] = copy_plain(value)
        else:
            if not isinstance(node, list) or not 0 <= last < len(node):
                raise ScenarioError(ctx.path, format_field(segments), "cannot apply the override: no such list "
                                    "entry", display=ctx.display)
            node[last] = copy_plain(value)
        paths.append(segments)
    return data, paths


def copy_plain(value: Any, _memo: dict[int, Any] | None = None) -> Any:
    """A copy of nested dicts/lists (tuples become lists); leaves are shared.

    Shared sub-structures (YAML aliases) stay shared and cycles stay cycles, so copying is linear in the
    size of the document as written, never in its expanded size.
    """
    memo: dict[int, Any] = {} if _memo is None else _memo
    if not isinstance(value, (Mapping, list, tuple)):
        return value
    key = id(value)
    if key in memo:
        return memo[key]
    if isinstance(value, Mapping):
        out_map: dict[Any, Any] = {}
        memo[key] = out_map
        for k, v in value.items():
            out_map[k] = copy_plain(v, memo)
        return out_map
    out_list: list[Any] = []
    memo[key] = out_list
    out_list.extend(copy_plain(v, memo) for v in value)
    return out_list


# ================================================================================================
