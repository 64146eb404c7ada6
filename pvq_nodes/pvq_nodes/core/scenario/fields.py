"""Typed reading of one scenario document: each getter checks a value and names its field path and line.

:class:`FieldReader` wraps the parsed data's node tree (:func:`~.yaml_dialect.parse_yaml`) and the paths that
overrides set; its ``error`` is a :class:`ScenarioError` at a field path such as ``loads[1].schedule[0].at_s``,
with the file's line, or "(set by an override)" for an overridden value.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from ..profiles import short_repr
from .errors import ScenarioError, format_number

__all__ = ["FieldReader", "Segment", "format_field"]

_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")

Segment = str | int


def format_field(segments: Sequence[Segment]) -> str:
    """``("loads", 1, "schedule", 0, "at_s")`` -> ``"loads[1].schedule[0].at_s"``."""
    out = ""
    for seg in segments:
        if isinstance(seg, int):
            out += f"[{seg}]"
        else:
            out += f".{seg}" if out else str(seg)
    return out


class FieldReader:
    """The file being validated: raises :class:`ScenarioError` with the field path and its line."""

    def __init__(self, path: Path, display: str, root: yaml.Node | None,
                 overridden: Sequence[tuple[Segment, ...]] = ()) -> None:
        self.path = path
        self.display = display
        self.root = root
        self.overridden = tuple(overridden)

    def is_overridden(self, segments: Sequence[Segment]) -> bool:
        """True when the value at ``segments`` was set by an override."""
        segments = tuple(segments)
        return any(segments[: len(over)] == over for over in self.overridden)

    def error(self, segments: Sequence[Segment], message: str) -> ScenarioError:
        segments = tuple(segments)
        for over in self.overridden:
            if segments[: len(over)] == over:
                return ScenarioError(self.path, format_field(segments), f"{message} (set by an override)",
                                     display=self.display)
        return ScenarioError(self.path, format_field(segments), message, self._line(segments), self.display)

    def _line(self, segments: Sequence[Segment]) -> int | None:
        node = self.root
        if node is None:
            return None
        line = node.start_mark.line + 1
        for seg in segments:
            nxt = None
            if isinstance(node, yaml.MappingNode) and isinstance(seg, str):
                for key_node, value_node in node.value:
                    if isinstance(key_node, yaml.ScalarNode) and key_node.value == seg:
                        nxt = value_node
                        break
            elif isinstance(node, yaml.SequenceNode) and isinstance(seg, int) and 0 <= seg < len(node.value):
                nxt = node.value[seg]
            if nxt is None:
                break
            node = nxt
            line = node.start_mark.line + 1
        return line

    # ----- typed getters ---------------------------------------------------------------------------
    def mapping(self, value: Any, segments: Sequence[Segment], allowed: Sequence[str],
                required: Sequence[str] = ()) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.error(segments, f"must be a mapping with keys {', '.join(allowed)}; got {short_repr(value)}")
        for key in value:
            if not isinstance(key, str) or key not in allowed:
                simple = isinstance(key, str) and _IDENT_RE.fullmatch(key) is not None
                where = tuple(segments) + (key,) if simple else segments
                raise self.error(where, f"unknown key {short_repr(key)}; allowed keys: {', '.join(allowed)}")
        for key in required:
            if key not in value:
                raise self.error(tuple(segments) + (key,), "required key missing")
        return value

    def sequence(self, value: Any, segments: Sequence[Segment], what: str) -> list:
        if not isinstance(value, list):
            raise self.error(segments, f"must be a list of {what}, got {short_repr(value)}")
        return value

    def number(self, value: Any, segments: Sequence[Segment], *, gt: float | None = None,
               ge: float | None = None, le: float | None = None, unit: str = "") -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(segments, f"must be a number, got {short_repr(value)}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise self.error(segments, f"must be a finite number, got {short_repr(value)}")
        if gt is not None and not number > gt:
            raise self.error(segments, f"must be > {format_number(gt)}{unit}, got {format_number(number)}")
        if ge is not None and not number >= ge:
            raise self.error(segments, f"must be >= {format_number(ge)}{unit}, got {format_number(number)}")
        if le is not None and not number <= le:
            raise self.error(segments, f"must be <= {format_number(le)}{unit}, got {format_number(number)}")
        return number

    def integer(self, value: Any, segments: Sequence[Segment]) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(segments, f"must be an integer, got {short_repr(value)}")
        return int(value)

    def boolean(self, value: Any, segments: Sequence[Segment]) -> bool:
        if not isinstance(value, bool):
            raise self.error(segments, f"must be true or false, got {short_repr(value)}")
        return value

    def string(self, value: Any, segments: Sequence[Segment]) -> str:
        if not isinstance(value, str):
            raise self.error(segments, f"must be a string, got {short_repr(value)}")
        return value
