"""Time integrals of sampled signals over a given interval, shared by ``summary.json`` and the experiments.

:func:`integral_over` integrates sample-to-sample by the trapezoid rule over ``[start_s, end_s]``, holding the
first sample back to ``start_s`` and the last out to ``end_s`` (samples outside the interval only hold), so
that every report of a run (``summary.txt``, ``experiment.json``) integrates over the same time. Pure.
"""

from __future__ import annotations

import bisect
from typing import Any, Sequence

__all__ = ["SECONDS_PER_HOUR", "energy_kwh", "held_window", "integral_over", "sample_at", "trapezoid"]

SECONDS_PER_HOUR = 3600.0


def trapezoid(t: Sequence[float], y: Sequence[float]) -> float:
    """Trapezoid rule over samples already in time order (0 for fewer than two)."""
    return sum(0.5 * (y[k] + y[k + 1]) * (t[k + 1] - t[k]) for k in range(len(t) - 1))


def sample_at(t: Sequence[float], y: Sequence[Any], t_s: float) -> Any:
    """The sample in force at ``t_s``: the last one stamped at or before it (1 ns slack), None before the first.
    ``t`` must be sorted."""
    k = bisect.bisect_right(t, t_s + 1e-9) - 1
    return y[k] if k >= 0 else None


def held_window(t: Sequence[float], y: Sequence[Any], t_from: float | None, t_to: float | None
                ) -> tuple[list[float], list[Any]]:
    """The samples inside ``[t_from, t_to]`` with the first and last held out to the edges (``None``: the first
    or last sample's time). ``t`` must be sorted and not empty.

    :raises ValueError: no samples, or ``t`` and ``y`` of different lengths.
    """
    if not t or len(t) != len(y):
        raise ValueError(f"held_window: needs samples with one value each, got {len(t)} times and {len(y)} values")
    a = t[0] if t_from is None else t_from
    b = t[-1] if t_to is None else t_to
    inside = [(tk, yk) for tk, yk in zip(t, y) if a <= tk <= b]
    before = [(tk, yk) for tk, yk in zip(t, y) if tk < a]
    after = [(tk, yk) for tk, yk in zip(t, y) if tk > b]
    first = before[-1][1] if before else (inside[0][1] if inside else after[0][1])
    last = after[0][1] if after else (inside[-1][1] if inside else before[-1][1])
    times = [a] + [tk for tk, _ in inside] + [b]
    values = [first] + [yk for _, yk in inside] + [last]
    return times, values


def integral_over(t: Sequence[float], y: Sequence[float], start_s: float | None = None,
                  end_s: float | None = None) -> float:
    """Integral of the sampled ``y(t)`` over ``[start_s, end_s]`` (see the module docstring)."""
    times, values = held_window(t, y, start_s, end_s)
    return trapezoid(times, values)


def energy_kwh(t_s: Sequence[float], power_kw: Sequence[float], start_s: float | None = None,
               end_s: float | None = None) -> float:
    """Energy (kWh) of the sampled power ``power_kw`` over ``[start_s, end_s]`` (see :func:`integral_over`)."""
    return integral_over(t_s, power_kw, start_s, end_s) / SECONDS_PER_HOUR
