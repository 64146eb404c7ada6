"""Time profiles of scenario inputs (irradiance, temperature): piecewise linear, held outside their span.

A profile is one number (a constant) or breakpoints, e.g. ``irradiance_w_m2: {t_s: [0, 2], value: [50, 1000]}``::

    value ^        o------  held
          |  o---o/          (breakpoints o)
          +---------------> t_s

Time is always an argument, never read from a clock. This module imports no ROS code.
"""

from __future__ import annotations

import math
import reprlib
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any, Mapping

__all__ = ["Profile", "ProfileError", "profile_points", "short_repr"]

_SPEC_KEYS = ("t_s", "value")


def _is_number(value: Any) -> bool:
    """True for int/float values that are not bools (YAML ``true`` must not pass as 1)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _to_float(value: Any, where: str) -> float:
    """``float(value)`` for a real number, else :class:`ValueError` naming ``where``."""
    if not _is_number(value):
        raise ValueError(f"{where}: must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        raise ValueError(f"{where}: must be a finite number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{where}: must be a finite number, got {value!r}")
    return number


class ProfileError(ValueError):
    """A malformed profile spec. ``field`` is the offending field path, ``reason`` the explanation."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class Profile:
    """A piecewise-linear function of time given by breakpoints ``(t_s[i], values[i])``.

    ``t_s`` is strictly increasing, both tuples have the same length (at least one point) and every
    entry is finite. Construction with anything else raises :class:`ValueError`.
    """

    t_s: tuple[float, ...]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        t_s = tuple(_to_float(t, f"t_s[{i}]") for i, t in enumerate(self.t_s))
        values = tuple(_to_float(v, f"value[{i}]") for i, v in enumerate(self.values))
        if not t_s:
            raise ValueError("a profile needs at least one point, got none")
        if len(t_s) != len(values):
            raise ValueError(f"t_s and value must have the same length, got {len(t_s)} and {len(values)}")
        for i in range(1, len(t_s)):
            if not t_s[i] > t_s[i - 1]:
                raise ValueError(f"t_s must be strictly increasing, got t_s[{i - 1}] = {t_s[i - 1]} "
                                 f"and t_s[{i}] = {t_s[i]}")
        object.__setattr__(self, "t_s", t_s)
        object.__setattr__(self, "values", values)

    # ----- construction ----------------------------------------------------------------------------
    @classmethod
    def constant(cls, value: float) -> "Profile":
        """A profile equal to ``value`` at every time (one breakpoint at t = 0)."""
        return cls((0.0,), (value,))

    @classmethod
    def from_spec(cls, spec: Any, field: str) -> "Profile":
        """Build a profile from a scenario-file entry: a number, or ``{t_s: [...], value: [...]}``.

        :param spec: the parsed YAML value.
        :param field: the field name used in error messages (e.g. ``"plants[0].irradiance_w_m2"``).
        :raises ProfileError: (a :class:`ValueError`) the spec is malformed; ``str()`` starts with
            ``field`` (or ``field.t_s[i]`` / ``field.value[i]`` for one bad entry).
        """
        if _is_number(spec):
            try:
                return cls.constant(spec)
            except ValueError:
                raise ProfileError(field, f"must be a finite number, got {spec!r}") from None
        if not isinstance(spec, Mapping):
            raise ProfileError(field, f"must be a number or a mapping {{t_s: [...], value: [...]}}, "
                                      f"got {_short(spec)}")
        unknown = [k for k in spec if k not in _SPEC_KEYS]
        if unknown:
            raise ProfileError(field, f"unknown key {_short(unknown[0])}; allowed keys: {', '.join(_SPEC_KEYS)}")
        for key in _SPEC_KEYS:
            if key not in spec:
                raise ProfileError(field, f"missing key {key!r} (a profile is {{t_s: [...], value: [...]}})")
            if not isinstance(spec[key], (list, tuple)):
                raise ProfileError(f"{field}.{key}", f"must be a list of numbers, got {_short(spec[key])}")
        for key in _SPEC_KEYS:
            for i, entry in enumerate(spec[key]):
                if not _is_number(entry):
                    raise ProfileError(f"{field}.{key}[{i}]", f"must be a number, got {_short(entry)}")
                try:
                    finite = math.isfinite(float(entry))
                except OverflowError:
                    finite = False
                if not finite:
                    raise ProfileError(f"{field}.{key}[{i}]", f"must be a finite number, got {_short(entry)}")
        try:
            return cls(tuple(spec["t_s"]), tuple(spec["value"]))
        except ValueError as exc:
            raise ProfileError(field, str(exc)) from None

    # ----- evaluation ------------------------------------------------------------------------------
    def value(self, t_s: float) -> float:
        """The profile at time ``t_s`` (linear between breakpoints, held constant outside them)."""
        times, values = self.t_s, self.values
        if t_s <= times[0]:
            return values[0]
        if t_s >= times[-1]:
            return values[-1]
        k = bisect_right(times, t_s)          # times[k-1] <= t_s < times[k]
        t0, t1 = times[k - 1], times[k]
        v0, v1 = values[k - 1], values[k]
        return v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)

    @property
    def is_constant(self) -> bool:
        """True when every breakpoint has the same value."""
        return all(v == self.values[0] for v in self.values)

    @property
    def minimum(self) -> float:
        """The smallest value the profile takes (a breakpoint value, as it is piecewise linear)."""
        return min(self.values)

    @property
    def maximum(self) -> float:
        """The largest value the profile takes."""
        return max(self.values)

    def to_spec(self) -> float | dict[str, list[float]]:
        """The inverse of :meth:`from_spec`: a number for a one-point profile, else the mapping."""
        if len(self.t_s) == 1:
            return self.values[0]
        return {"t_s": list(self.t_s), "value": list(self.values)}


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 3, 6, 6, 4
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 40, 40, 40


def short_repr(value: Any, limit: int = 60) -> str:
    """A bounded ``repr(value)`` for error messages about arbitrary parsed input.

    Depth, list lengths and strings are cut (:mod:`reprlib`), so that even a huge structure built from
    shared YAML aliases (a "billion laughs" document) is described in constant time.
    """
    try:
        text = _REPR.repr(value)
    except Exception:  # noqa: BLE001 - a message helper must never fail
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


_short = short_repr


def profile_points(profile: Profile) -> tuple[list[float], list[float]]:
    """``(t_s, values)`` as float lists, the form node parameters take (``*_t_s`` and the values)."""
    return [float(t) for t in profile.t_s], [float(v) for v in profile.values]
