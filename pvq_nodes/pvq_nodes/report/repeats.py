"""Repeated runs of one experiment variant: the mean and the 95 % confidence interval of every metric.

Pure. :func:`mean_ci95` gives a sample's mean and the half-width of its two-sided 95 % Student-t confidence
interval; :func:`aggregate_repeats` turns the records of N repeats of one variant into one record whose metrics
are the means, with ``<metric>_ci95`` (half-width, None for one repeat) and ``<metric>_values`` beside them.
"""

from __future__ import annotations

import math
import statistics
from typing import Any, Mapping, Sequence

__all__ = ["CI_LEVEL", "aggregate_repeats", "mean_ci95", "student_t_quantile"]

CI_LEVEL = 0.95


def student_t_quantile(df: int, level: float = CI_LEVEL) -> float:
    """The two-sided ``level`` quantile of Student's t with ``df`` degrees of freedom (12.706 for df 1).

    :raises ValueError: ``df`` < 1 or ``level`` outside (0, 1).
    """
    if df < 1 or not 0.0 < level < 1.0:
        raise ValueError(f"student_t_quantile: needs df >= 1 and 0 < level < 1, got df {df}, level {level}")
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.5 + level / 2.0, df))


def mean_ci95(values: Sequence[float]) -> tuple[float, float | None]:
    """``(mean, half-width of the 95 % confidence interval of the mean)``; the half-width is None for a single
    value (no spread to estimate).

    :raises ValueError: no values, or a value that is not a finite number.
    """
    xs = [float(v) for v in values]
    if not xs or not all(math.isfinite(x) for x in xs):
        raise ValueError(f"mean_ci95: needs finite numbers, got {list(values)!r}")
    mean = statistics.fmean(xs)
    if len(xs) < 2:
        return mean, None
    return mean, student_t_quantile(len(xs) - 1) * statistics.stdev(xs) / math.sqrt(len(xs))


def aggregate_repeats(records: Sequence[Mapping[str, Any]], keys: Sequence[str], *,
                      variant: str) -> dict[str, Any]:
    """One record for the repeats ``records`` of ``variant``: the first record's other fields, then for each
    of ``keys`` the mean over the repeats (None unless every repeat has a number: a repeat that never
    recovered is not averaged away), ``<key>_ci95`` and ``<key>_values``; ``repeats``, ``seeds``, ``runs`` (the
    records themselves), and ``failed`` / ``recovered`` over all of them.

    :raises ValueError: no records.
    """
    if not records:
        raise ValueError(f"aggregate_repeats: no records for {variant!r}")
    out: dict[str, Any] = {k: v for k, v in records[0].items() if k not in keys}
    out.update(variant=variant, repeats=len(records), seeds=[r.get("seed") for r in records],
               runs=[dict(r) for r in records], failed=any(bool(r.get("failed")) for r in records))
    if any("recovered" in r for r in records):
        out["recovered"] = all(bool(r.get("recovered", True)) for r in records)
    for key in keys:
        values = [r.get(key) for r in records]
        out[f"{key}_values"] = values
        numbers = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
                   and math.isfinite(v)]
        if len(numbers) == len(values):
            out[key], out[f"{key}_ci95"] = mean_ci95(numbers)
        else:
            out[key], out[f"{key}_ci95"] = None, None
    return out
