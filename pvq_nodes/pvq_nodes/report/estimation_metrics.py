"""How good a run's state estimates were: each ``/estimator/state`` against the physical grid at its time.

:func:`estimation_metrics` takes a run's decoded ``(topic, message)`` pairs: the estimates, ``/grid/state`` (the
true voltages: the last state solved before the estimate's sim time, the one its substation measurement came
from; in lock-step the estimate precedes its step's power flow, and on a one-minute SimBench run the state
solved at the estimate's own time differs from it by whatever the previous dispatch changed, 0.06 pu once the
substation setpoint moved) and the loads' physical
draw, the ``loads`` of ``/physics/injections`` (the true loads; a bus no device draws from keeps
``case_loads``' value). It
returns the voltage error (pu) and the load error (MW, over every load bus the estimate gives), the number of
estimates, the failed ones and the measurements dropped as bad data. No ROS.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

from .integrals import sample_at

__all__ = ["ESTIMATION_TOPICS", "estimation_metrics"]

ESTIMATOR_STATE = "/estimator/state"
GRID_STATE = "/grid/state"
PHYSICS_INJECTIONS = "/physics/injections"
ESTIMATION_TOPICS = (ESTIMATOR_STATE, GRID_STATE, PHYSICS_INJECTIONS)
#: a grid state stamped within this of an estimate's time is solved after it (the estimate's truth is the one before)
SOLVED_BEFORE_S = 1e-6


def _t(msg: Any) -> float:
    return float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9


def estimation_metrics(messages: Iterable[tuple[str, Any]],
                       case_loads: Mapping[int, tuple[float, float]] | None = None) -> dict[str, Any]:
    """The estimates' errors against the physics (see the module docstring); every error None without a
    successful estimate."""
    estimates: list[Any] = []
    grid: list[tuple[float, dict[int, float]]] = []
    loads: dict[int, list[tuple[float, float]]] = {}
    for topic, msg in messages:
        if topic == ESTIMATOR_STATE:
            estimates.append(msg)
        elif topic == GRID_STATE:
            grid.append((_t(msg), dict(zip((int(b) for b in msg.bus), (float(v) for v in msg.v_pu)))))
        elif topic == PHYSICS_INJECTIONS:
            for entry in msg.loads:
                loads.setdefault(int(entry.bus), []).append((_t(entry), float(entry.p_mw)))
    grid.sort(key=lambda g: g[0])
    grid_t = [g[0] for g in grid]
    grid_v = [g[1] for g in grid]
    load_t = {b: [s[0] for s in sorted(samples)] for b, samples in loads.items()}
    load_p = {b: [s[1] for s in sorted(samples)] for b, samples in loads.items()}
    v_err: list[float] = []
    p_err: list[float] = []
    failed = dropped = 0
    for est in estimates:
        if not est.success:
            failed += 1
            continue
        dropped += len(est.dropped)
        t_s = _t(est)
        truth = sample_at(grid_t, grid_v, t_s - SOLVED_BEFORE_S)
        if truth is not None:
            v_err += [abs(float(v) - truth[int(b)]) for b, v in zip(est.bus, est.v_pu) if int(b) in truth]
        for bus, p in zip(est.load_bus, est.load_p_mw):
            bus = int(bus)
            if bus in load_t:
                true_p = sample_at(load_t[bus], load_p[bus], t_s)
            else:
                true_p = (case_loads or {}).get(bus, (None, None))[0]
            if true_p is not None and math.isfinite(float(p)):
                p_err.append(abs(float(p) - float(true_p)))

    def mean(values: list[float]) -> float | None:
        return sum(values) / len(values) if values else None

    return {"estimates": len(estimates), "estimates_failed": failed, "bad_data_dropped": dropped,
            "v_error_mean_pu": mean(v_err), "v_error_max_pu": max(v_err) if v_err else None,
            "load_error_mean_mw": mean(p_err), "load_error_max_mw": max(p_err) if p_err else None}
