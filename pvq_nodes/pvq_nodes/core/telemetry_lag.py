"""Which telemetry inputs lag behind the others: the trace a delay attack leaves in genuine samples.

A man in the middle who holds a device's samples back changes no tag; what it cannot hide is that the
samples' stamps fall behind those of the other inputs. :class:`LagWatch` keeps the freshest stamp booked of any
input and, for each booked sample, its lag behind it; an input whose samples lag by more than its allowance
(the latency and jitter its link is meant to have) plus the run's tolerance (:func:`lag_tolerance_s`),
:data:`LAG_RUN` times in a row, is delayed. Comparing with the other inputs instead of the receiver's clock
keeps a receiver that was held up (whose queued samples are all old together) from looking attacked. No ROS; stamps are arguments.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

__all__ = ["LAG_RUN", "LAG_TOLERANCE_S", "LAG_WALL_TOLERANCE_S", "LagWatch", "lag_tolerance_s"]

#: lag beyond an input's allowance that counts (sim s): 5 telemetry periods of the thesis' 0.02 s
LAG_TOLERANCE_S = 0.1
#: in real-time pace, also this much wall time (s; times the real-time factor in sim time): a sender process
#: the host starves stamps with a clock that lags too (an overloaded run at rtf 8 had meters 0.15 s of sim time,
#: 19 ms of wall time, behind the freshest input), and that is no attack
LAG_WALL_TOLERANCE_S = 0.25
#: lagging samples in a row before an input is delayed (one late burst is not an attack)
LAG_RUN = 5


def lag_tolerance_s(real_time_factor: float | None) -> float:
    """The tolerance of a run: :data:`LAG_TOLERANCE_S`, plus :data:`LAG_WALL_TOLERANCE_S` of wall time in
    real-time pace at ``real_time_factor`` (None: lock-step, where no process can lag in wall time)."""
    if real_time_factor is None:
        return LAG_TOLERANCE_S
    return LAG_TOLERANCE_S + float(real_time_factor) * LAG_WALL_TOLERANCE_S


class LagWatch:
    """The lag of each input's booked samples behind the freshest booked sample of any input.

    :param names: the inputs watched.
    :param allowance_s: the lag each input may have by design (its link's latency + jitter), default 0.
    :param tolerance_s: / :param run: see :data:`LAG_TOLERANCE_S` and :data:`LAG_RUN`.
    """

    def __init__(self, names: Iterable[str], *, allowance_s: Mapping[str, float] | None = None,
                 tolerance_s: float = LAG_TOLERANCE_S, run: int = LAG_RUN) -> None:
        self._limit_s = {name: float((allowance_s or {}).get(name, 0.0)) + float(tolerance_s) for name in names}
        self._run = max(1, int(run))
        self._lagging = {name: 0 for name in self._limit_s}
        self._freshest_s = -math.inf
        self.max_lag_s = {name: 0.0 for name in self._limit_s}

    def note(self, name: str, stamp_s: float) -> float | None:
        """Book that a sample of ``name`` stamped ``stamp_s`` was taken; its lag (s) when it is the
        :data:`LAG_RUN`-th or later lagging sample in a row of that input, else None. An input not watched is
        only used for the freshest stamp."""
        stamp = float(stamp_s)
        if not math.isfinite(stamp):
            return None
        self._freshest_s = max(self._freshest_s, stamp)
        limit = self._limit_s.get(name)
        if limit is None:
            return None
        lag = self._freshest_s - stamp
        self.max_lag_s[name] = max(self.max_lag_s[name], lag)
        if lag <= limit:
            self._lagging[name] = 0
            return None
        self._lagging[name] += 1
        return lag if self._lagging[name] >= self._run else None
