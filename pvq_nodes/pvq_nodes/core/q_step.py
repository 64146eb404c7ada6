"""The Q-command step experiment on a detailed plant: the PCC trace and its settling and overshoot."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pvq_nodes.core.inverter_model import DetailedPlant
from pvq_nodes.core.plant import PlantInputError

@dataclass(frozen=True)
class QStepResponse:
    """A Q-command step on one plant: the PCC trace and its figures of merit.

    ``settling_s``: time after the step until Q stays within 2 % of the step size around its final value
    (the value at the end of the run); ``overshoot_pct``: largest excursion beyond the final value in the
    step's direction, in % of the step size; ``peak_s_over_rating``: max S / s_rating over the whole run.
    """

    time_s: tuple[float, ...]            # from the step
    q_mvar: tuple[float, ...]
    p_mw: tuple[float, ...]
    s_mva: tuple[float, ...]
    q_from_mvar: float
    q_to_mvar: float
    q_final_mvar: float
    q_before_mvar: float
    settling_s: float
    overshoot_pct: float
    peak_s_over_rating: float
    q_limited: bool


def simulate_q_step(plant: DetailedPlant, *, q_from_mvar: float, q_to_mvar: float, irradiance_w_m2: float = 1000.0,
                    temperature_c: float = 25.0, v_pcc_pu: float = 1.0, before_s: float = 0.02,
                    after_s: float = 0.1, dt_s: float | None = None) -> QStepResponse:
    """Run ``plant`` at ``q_from_mvar`` for ``before_s``, step the command to ``q_to_mvar``, run ``after_s``.

    :raises PlantInputError: equal commands (no step to measure) or a bad input.
    """
    if not (math.isfinite(q_from_mvar) and math.isfinite(q_to_mvar)) or q_from_mvar == q_to_mvar:
        raise PlantInputError(f"q_from_mvar={q_from_mvar!r} and q_to_mvar={q_to_mvar!r} must be finite and differ")
    if not (before_s >= 0.0 and after_s > 0.0):
        raise PlantInputError(f"before_s={before_s!r} must be >= 0 and after_s={after_s!r} > 0")
    h = dt_s if dt_s is not None else plant.params.control_step_s
    inputs = dict(irradiance_w_m2=irradiance_w_m2, temperature_c=temperature_c, v_pcc_pu=v_pcc_pu)
    peak_s = 0.0
    out = None
    for _ in range(int(round(before_s / h))):
        out = plant.step(h, q_cmd_mvar=q_from_mvar, **inputs)
        peak_s = max(peak_s, out.s_mva)
    if out is None:
        plant.initialize(q_cmd_mvar=q_from_mvar, **inputs)
        q_before = float("nan")
    else:
        q_before = out.q_mvar
    t0 = plant.time_s
    times, qs, ps, ss = [], [], [], []
    limited = False
    for _ in range(max(1, int(round(after_s / h)))):
        out = plant.step(h, q_cmd_mvar=q_to_mvar, **inputs)
        times.append(plant.time_s - t0)
        qs.append(out.q_mvar)
        ps.append(out.p_mw)
        ss.append(out.s_mva)
        limited = limited or abs(out.q_cmd_limited_mvar - q_to_mvar) > 1e-9
    q_final = qs[-1]
    step = q_to_mvar - q_from_mvar
    band = 0.02 * abs(step)
    settling = 0.0
    for k in range(len(qs) - 1, -1, -1):
        if abs(qs[k] - q_final) > band:
            settling = times[k + 1] if k + 1 < len(times) else math.inf
            break
    overshoot = max(0.0, max((q - q_final) * math.copysign(1.0, step) for q in qs)) / abs(step) * 100.0
    peak_s = max(peak_s, max(ss))
    return QStepResponse(time_s=tuple(times), q_mvar=tuple(qs), p_mw=tuple(ps), s_mva=tuple(ss),
                         q_from_mvar=q_from_mvar, q_to_mvar=q_to_mvar, q_final_mvar=q_final,
                         q_before_mvar=q_before, settling_s=settling, overshoot_pct=overshoot,
                         peak_s_over_rating=peak_s / plant.s_rating_mva, q_limited=limited)
