"""What the state estimator estimates from, and what the dispatcher takes from its estimate.

:class:`EstimationSpec` is the scenario's ``estimation`` section: the mode (``none``: the dispatcher uses the
telemetry as it is; ``wls``: an estimator node estimates the state and every load, and the dispatcher takes its
loads from that estimate), each measurement kind's standard deviation, the seed of the measurement noise, the
pseudo-measurements' standard deviation and what a lost meter becomes.

:func:`measurement_set` turns one dispatch's SCADA picture into :class:`~pvq_nodes.core.state_estimation.Measurement`
objects: the substation's P, Q and voltage; each plant's P, Q and PCC voltage; each metered load's P and Q;
a pseudo-measurement (its expected value, a large sigma) for every load without a fresh meter sample; a virtual
zero injection at every bus with neither load nor plant; the P and Q at the from end of each metered branch. A
bus's plant and load sum into one injection measurement, their variances added. Noise, when a sigma is given,
is drawn per measurement from one seeded generator per estimate, in a fixed order, so a lock-step run's
estimates repeat exactly.

:func:`load_estimates` gives each load bus's estimated load (load convention): the estimated injection less the
plant's measured injection at that bus. No ROS.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field, replace
from typing import Collection, Mapping, Sequence

import numpy as np

from .dispatch_inputs import InputBook
from .network import Network
from .profiles import Profile
from .state_estimation import Estimate, EstimationError, Measurement, StateEstimator

__all__ = ["ESTIMATE_LEAD_S", "ESTIMATION_MODES", "LOST_METER_MODES", "NOISE_SOURCES", "BranchMeterError",
           "EstimateOutcome", "EstimationSpec", "FeederEstimator", "SubstationSample", "branch_meter_positions",
           "device_measurement", "load_estimates", "measurement_set"]

ESTIMATION_MODES = ("none", "wls")
#: a lost meter (not heard from within the telemetry deadline): its pseudo-measurement, or its last sample held
LOST_METER_MODES = ("pseudo", "hold")
#: where a measurement's error is drawn: by the estimator on what it receives, or by each meter and plant on
#: what it reports (then the dispatcher and ``pvq topic echo`` see it too; the substation's, whose RTU is the
#: feeder solver's exact grid state, is still drawn by the estimator)
NOISE_SOURCES = ("estimator", "devices")
#: real time: an estimate is made this long (sim s) before each dispatch tick, at least one clock step (a
#: timer fires on the clock's samples), so that it is there at the tick
ESTIMATE_LEAD_S = 0.02
#: sigma of a virtual zero injection (MW / Mvar): tiny, a bus with nothing on it injects nothing
ZERO_INJECTION_SIGMA = 1e-6
#: the smallest sigma of a pseudo-measurement (MW / Mvar), so that a load expected at 0 is not taken as known
PSEUDO_SIGMA_FLOOR = 1e-3


@dataclass(frozen=True)
class EstimationSpec:
    """The scenario's ``estimation`` section (defaults in brackets in docs/estimation.md).

    :ivar v_sigma_pu: voltage magnitude measurements (substation and plant PCCs).
    :ivar power_sigma_pct: real and reactive power measurements, percent of the value (meters, plants, the
        substation), with ``power_sigma_floor_mw`` as the least.
    :ivar pseudo_sigma_pct: pseudo-measurements, percent of their value (at least :data:`PSEUDO_SIGMA_FLOOR`).
    :ivar noise: add each measurement's error (drawn with its sigma) to its value; False = exact values with
        the same weights.
    :ivar seed: the noise's seed.
    :ivar noise_at: where the noise is drawn (:data:`NOISE_SOURCES`).
    :ivar lost_meter: ``pseudo`` (a stale meter's load is a pseudo-measurement) or ``hold`` (its last sample).
    :ivar bad_data: drop gross errors by the largest normalised residual.
    :ivar uncertainty: each bus's voltage sigma and every normalised residual at every estimate; False: only
        when the chi-square test suspects bad data (they cost a gain solve per measurement: 0.47 s instead of
        0.06 s an estimate at 1,000 buses, benchmarks/RESULTS.md).
    :ivar lead_s: real time: how long (sim s) before each dispatch tick the estimate is made, at least a clock
        step (lock-step: the estimate phase comes before the dispatcher's anyway).
    :ivar branch_meters: the metered branches, each ``(from_bus, to_bus)`` as the case file orients it: P and
        Q leaving ``from_bus`` (the substation RTU's kind of measurement: read from the physical grid state,
        their error drawn by the estimator, ``power_sigma_pct``).
    """

    mode: str = "none"
    v_sigma_pu: float = 0.005
    power_sigma_pct: float = 2.0
    power_sigma_floor_mw: float = 1e-4
    pseudo_sigma_pct: float = 50.0
    noise: bool = True
    seed: int = 1
    noise_at: str = "estimator"
    lost_meter: str = "pseudo"
    bad_data: bool = True
    uncertainty: bool = True
    branch_meters: tuple[tuple[int, int], ...] = ()
    lead_s: float = ESTIMATE_LEAD_S

    def __post_init__(self) -> None:
        object.__setattr__(self, "branch_meters", tuple((int(f), int(t)) for f, t in self.branch_meters))

    @property
    def enabled(self) -> bool:
        return self.mode != "none"

    @property
    def devices_add_noise(self) -> bool:
        """The meters and plants add their measurement error themselves."""
        return self.enabled and self.noise and self.noise_at == "devices"

    def power_sigma(self, value: float) -> float:
        return max(abs(value) * self.power_sigma_pct / 100.0, self.power_sigma_floor_mw)

    def pseudo_sigma(self, value: float) -> float:
        return max(abs(value) * self.pseudo_sigma_pct / 100.0, PSEUDO_SIGMA_FLOOR)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["branch_meters"] = [list(pair) for pair in self.branch_meters]
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> "EstimationSpec":
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


@dataclass(frozen=True)
class SubstationSample:
    """The substation RTU's measurement: P and Q into the feeder from the slack bus (generator convention) and
    the slack bus's voltage; with branch-flow meters, each metered branch's P and Q at its from end, by its
    position in ``network.branches`` (read from the same grid state)."""

    p_mw: float
    q_mvar: float
    v_pu: float
    branch_flows: Mapping[int, tuple[float, float]] = field(default_factory=dict)


def branch_meter_positions(network: Network, pairs: Sequence[tuple[int, int]]) -> tuple[int, ...]:
    """Each metered branch's position in ``network.branches``: the first branch from ``pairs[k][0]`` to
    ``pairs[k][1]`` as the case file orients it.

    :raises BranchMeterError: a pair that is no branch (or one written against its orientation), or a branch
        metered twice; its ``index`` is the pair's."""
    ends = [(br.from_bus, br.to_bus) for br in network.branches]
    out: list[int] = []
    for k, (f, t) in enumerate(pairs):
        pair = (int(f), int(t))
        if pair in ends:
            if ends.index(pair) in out:
                raise BranchMeterError(k, f"[{f}, {t}] is metered twice")
            out.append(ends.index(pair))
        elif pair[::-1] in ends:
            raise BranchMeterError(k, f"[{f}, {t}]: the branch of {network.name} runs from bus {t} to bus {f}, and "
                                      f"a branch meter measures at the from end: write [{t}, {f}]")
        else:
            raise BranchMeterError(k, f"[{f}, {t}] is not a branch of {network.name} (its first: "
                                      + ", ".join(f"[{a}, {b}]" for a, b in ends[:6])
                                      + (", ..." if len(ends) > 6 else "") + ")")
    return tuple(out)


class BranchMeterError(ValueError):
    """A branch meter that names no branch; ``index`` is its position in the list."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(f"branch_meters[{index}]: {message}")
        self.index = index
        self.detail = message


def measurement_set(network: Network, spec: EstimationSpec, *, estimate_id: int,
                    substation: SubstationSample | None,
                    plants: Mapping[int, tuple[float, float, float]],
                    meters: Mapping[int, tuple[float, float]],
                    expected_loads: Mapping[int, tuple[float, float]],
                    assumed_plants: Collection[int] = ()) -> tuple[list[Measurement], list[int]]:
    """The measurements of one estimate (see the module docstring) and the load buses that got a
    pseudo-measurement.

    :param plants: each plant's ``(p_mw, q_mvar, v_pu)`` as it reported them (generator convention).
    :param assumed_plants: plants of ``plants`` not heard from, whose values are assumed: pseudo-measurements
        (their sigma), no voltage.
    :param meters: each load bus with a meter sample to use, ``(p_mw, q_mvar)`` in load convention.
    :param expected_loads: load buses' pseudo values ``(p_mw, q_mvar)`` (load convention); a bus with a
        case-file load not in it has that load as its pseudo value.
    """
    rng = np.random.default_rng([int(spec.seed), int(estimate_id)]) if spec.noise else None
    at_devices = spec.noise_at == "devices"      # the devices' values carry their error already

    def noisy(value: float, sigma: float, device: bool = True) -> float:
        return value + float(rng.normal(0.0, sigma)) if rng is not None and not (device and at_devices) else value

    out: list[Measurement] = []
    slack = network.slack_bus.number
    if substation is not None:
        out.append(Measurement("v", slack, noisy(substation.v_pu, spec.v_sigma_pu, device=False),
                               spec.v_sigma_pu, "v@substation"))
    for bus in sorted(plants):
        v_pu = plants[bus][2]
        if math.isfinite(v_pu) and bus not in assumed_plants:
            out.append(Measurement("v", bus, noisy(v_pu, spec.v_sigma_pu), spec.v_sigma_pu, f"v@inverter/bus{bus}"))
    pseudo: list[int] = []
    expected = {b.number: (b.p_load_mw, b.q_load_mvar) for b in network.buses if b.p_load_mw or b.q_load_mvar}
    expected.update(expected_loads)
    for bus in sorted(set(expected) | set(meters) | set(plants) | {b.number for b in network.buses}):
        if bus == slack:
            continue
        p_inj, q_inj, var_p, var_q, parts = 0.0, 0.0, 0.0, 0.0, []
        if bus in assumed_plants:
            p_inj, q_inj, _v = plants[bus]
            var_p, var_q = spec.pseudo_sigma(p_inj) ** 2, spec.pseudo_sigma(q_inj) ** 2
            parts.append(f"assumed/inverter/bus{bus}")
        elif bus in plants:
            p_mw, q_mvar, _v = plants[bus]
            sp_, sq_ = spec.power_sigma(p_mw), spec.power_sigma(q_mvar)
            p_inj, q_inj = noisy(p_mw, sp_), noisy(q_mvar, sq_)
            var_p, var_q = sp_ ** 2, sq_ ** 2
            parts.append(f"inverter/bus{bus}")
        if bus in meters:
            p_mw, q_mvar = meters[bus]
            sp_, sq_ = spec.power_sigma(p_mw), spec.power_sigma(q_mvar)
            p_inj -= noisy(p_mw, sp_)
            q_inj -= noisy(q_mvar, sq_)
            var_p, var_q = var_p + sp_ ** 2, var_q + sq_ ** 2
            parts.append(f"meter/bus{bus}")
        elif bus in expected:
            p_mw, q_mvar = expected[bus]
            p_inj -= p_mw
            q_inj -= q_mvar
            var_p, var_q = var_p + spec.pseudo_sigma(p_mw) ** 2, var_q + spec.pseudo_sigma(q_mvar) ** 2
            parts.append(f"pseudo/bus{bus}")
            pseudo.append(bus)
        if not parts:
            parts.append("zero")
            var_p = var_q = ZERO_INJECTION_SIGMA ** 2
        name = "+".join(parts)
        out.append(Measurement("p", bus, p_inj, math.sqrt(var_p), f"p@{name}"))
        out.append(Measurement("q", bus, q_inj, math.sqrt(var_q), f"q@{name}"))
    if substation is not None:        # what the substation delivers, less the slack bus's own (case-file) load
        sb = network.slack_bus
        sp_, sq_ = spec.power_sigma(substation.p_mw), spec.power_sigma(substation.q_mvar)
        out.append(Measurement("p", slack, noisy(substation.p_mw, sp_, device=False) - sb.p_load_mw, sp_,
                               "p@substation"))
        out.append(Measurement("q", slack, noisy(substation.q_mvar, sq_, device=False) - sb.q_load_mvar, sq_,
                               "q@substation"))
        for pos in sorted(substation.branch_flows):
            p_mw, q_mvar = substation.branch_flows[pos]
            br = network.branches[pos]
            name = f"branch{br.from_bus}-{br.to_bus}"
            sp_, sq_ = spec.power_sigma(p_mw), spec.power_sigma(q_mvar)
            out.append(Measurement("p_flow", pos, noisy(p_mw, sp_, device=False), sp_, f"p_flow@{name}"))
            out.append(Measurement("q_flow", pos, noisy(q_mvar, sq_, device=False), sq_, f"q_flow@{name}"))
    return out, pseudo


def _source(label: str) -> str:
    return label.split("@", 1)[1]


def load_estimates(estimate: Estimate, load_buses: list[int] | tuple[int, ...],
                   plants: Mapping[int, tuple[float, float, float]]) -> dict[int, tuple[float, float]]:
    """Each load bus's estimated load ``(p_mw, q_mvar)``, load convention: the estimated net injection less the
    plant's measured P and Q where the bus has one."""
    loads = {}
    for bus in load_buses:
        p_gen, q_gen = (plants[bus][0], plants[bus][1]) if bus in plants else (0.0, 0.0)
        loads[int(bus)] = (p_gen - estimate.p_inj_mw[bus], q_gen - estimate.q_inj_mvar[bus])
    return loads


@dataclass(frozen=True)
class EstimateOutcome:
    """One estimate as the estimator node publishes it.

    :ivar success: False when no state could be estimated (``status`` says why; ``estimate`` None, no loads).
    :ivar loads: every load bus's estimated load (load convention).
    :ivar pseudo: the load buses whose pseudo-measurement stood in for a meter (none fresh, or unmetered).
    :ivar held: the lost meters whose last sample was used as if fresh (``lost_meter: hold``).
    :ivar measurements: how many measurements the estimate used (pseudo and virtual ones included).
    :ivar load_sigmas: each estimated load's standard deviation ``(p_mw, q_mvar)``: its bus's estimated
        injection's (the plant's measured output taken as given); NaN without ``uncertainty``.
    """

    estimate_id: int
    now_s: float
    success: bool
    status: str
    estimate: Estimate | None
    loads: Mapping[int, tuple[float, float]]
    pseudo: tuple[int, ...]
    held: tuple[int, ...]
    measurements: int
    solve_ms: float
    load_sigmas: Mapping[int, tuple[float, float]] = field(default_factory=dict)


class FeederEstimator:
    """The state estimator's bookkeeping: the newest telemetry (an :class:`~pvq_nodes.core.dispatch_inputs.InputBook`,
    so samples are refused as the dispatcher refuses them), the substation's newest sample, and one estimate per
    call of :meth:`estimate`.

    :param network: the feeder with an inverter at every plant bus.
    :param metered: the load buses whose meters reach SCADA; every other load bus is estimated from its
        pseudo-measurement.
    :param staleness_limit_s: a sample older than this (sim s) is not fresh.
    :param meter_lost_after_s: a meter not heard from for longer than this (sim s; default the staleness limit)
        is lost: its pseudo-measurement stands in (``lost_meter: pseudo``) or its last sample is held (``hold``).
        The estimator node gives it the dispatcher's telemetry deadline, what makes the dispatcher call a link
        LINK_LOST, so that a lost meter is replaced as soon as it is lost, not once its sample is stale.
    :param pseudo: a load bus's expected P and Q over time (load convention), its pseudo-measurement's value
        (a bus not in it: its case-file load).
    :param meter_allowance_s: a meter that reports less often than the others is lost only this much later
        (sim s, by bus: its report period less the base telemetry period).
    :param budget_s: wall time after which an estimate searches no further for bad data (real time: its
        latency bound; None, lock-step: no bound, so that a run repeats on any host).
    """

    def __init__(self, network: Network, plant_buses: list[int] | tuple[int, ...], metered: list[int] | tuple[int, ...],
                 spec: EstimationSpec, *, staleness_limit_s: float, meter_lost_after_s: float | None = None,
                 skew_s: float = 0.0, pseudo: Mapping[int, tuple[Profile, Profile]] | None = None,
                 meter_allowance_s: Mapping[int, float] | None = None, budget_s: float | None = None) -> None:
        self.network = network
        self.spec = spec
        self.book = InputBook(plant_buses, metered, skew_s)
        self._estimator = StateEstimator(network)
        self._staleness_limit_s = float(staleness_limit_s)
        self._meter_lost_after_s = min(float(staleness_limit_s), float(
            staleness_limit_s if meter_lost_after_s is None else meter_lost_after_s))
        self._pseudo = {int(b): pq for b, pq in (pseudo or {}).items()}
        self._meter_allowance_s = {int(b): max(float(a), 0.0) for b, a in (meter_allowance_s or {}).items()}
        self._budget_s = budget_s
        self._substation: tuple[SubstationSample, float] | None = None
        self._case_p_mw = {g.bus: float(g.p_mw) for g in network.inverters}
        self._load_buses = tuple(sorted({b.number for b in network.buses if b.p_load_mw or b.q_load_mvar}
                                        | set(int(b) for b in metered) | set(self._pseudo)))
        self._estimate_id = 0

    @property
    def load_buses(self) -> tuple[int, ...]:
        """Every bus whose load is estimated: the case file's load buses and the metered ones."""
        return self._load_buses

    def record_substation(self, sample: SubstationSample, stamp_s: float) -> None:
        """The substation's P, Q and voltage (and branch flows) at ``stamp_s`` (a sample with a non-finite value
        is ignored)."""
        flows = [x for pq in sample.branch_flows.values() for x in pq]
        if all(math.isfinite(x) for x in (sample.p_mw, sample.q_mvar, sample.v_pu, stamp_s, *flows)):
            self._substation = (sample, float(stamp_s))

    def _drop_companions(self, measurements: list[Measurement], estimate: Estimate,
                         budget_s: float | None) -> Estimate:
        """A device's P or Q dropped as bad data discredits the sample it came with: its other power value
        (same source label: one telemetry message) is dropped too and the state estimated again; kept as it was
        when that cannot be estimated. The substation's values stay (its voltage is the reference)."""
        bad = set(estimate.dropped)
        sources = {_source(label) for label in bad if _source(label) != "substation"}
        companions = [m for m in measurements if m.kind in ("p", "q", "p_flow", "q_flow") and m.label not in bad
                      and _source(m.label) in sources]
        if not companions:
            return estimate
        kept = [m for m in measurements if m.label not in bad and m not in companions]
        try:
            again = self._estimator.estimate(kept, drop_bad=self.spec.bad_data, uncertainty=self.spec.uncertainty,
                                             budget_s=budget_s)
        except EstimationError:
            return estimate
        return replace(again, dropped=estimate.dropped + tuple(m.label for m in companions) + again.dropped)

    def estimate(self, now_s: float) -> EstimateOutcome:
        """Estimate the state at ``now_s`` from the newest fresh samples (never raises: a failure is an
        outcome with ``success`` False and the reason in ``status``)."""
        self._estimate_id += 1
        limit_s = self._staleness_limit_s
        spec = self.spec
        plants: dict[int, tuple[float, float, float]] = {}
        for bus in self.book.plant_buses:
            sample = self.book.latest_inverter(bus)
            if sample is not None and now_s - sample.stamp_s <= limit_s:
                q = sample.q_mvar if math.isfinite(sample.q_mvar) else 0.0
                plants[bus] = (sample.p_mw, q, sample.v_pu)
        meters: dict[int, tuple[float, float]] = {}
        held: list[int] = []
        for bus in self.book.load_buses:
            sample = self.book.latest_meter(bus)
            if sample is None:
                continue
            if now_s - sample.stamp_s <= self._meter_lost_after_s + self._meter_allowance_s.get(bus, 0.0):
                meters[bus] = (sample.p_mw, sample.q_mvar)
            elif spec.lost_meter == "hold":
                meters[bus] = (sample.p_mw, sample.q_mvar)
                held.append(bus)
        substation = None
        if self._substation is not None and now_s - self._substation[1] <= limit_s:
            substation = self._substation[0]
        # a plant not heard from lately: its case-file P, Q 0, as pseudo-measurements
        silent = [b for b in self.book.plant_buses if b not in plants]
        for bus in silent:
            plants[bus] = (self._case_p_mw.get(bus, 0.0), 0.0, math.nan)
        measurements, pseudo = measurement_set(self.network, spec, estimate_id=self._estimate_id,
                                               substation=substation, plants=plants, meters=meters,
                                               expected_loads={b: (float(p.value(now_s)), float(q.value(now_s)))
                                                               for b, (p, q) in self._pseudo.items()},
                                               assumed_plants=silent)
        t_start = time.perf_counter()
        try:
            estimate = self._estimator.estimate(measurements, drop_bad=spec.bad_data, uncertainty=spec.uncertainty,
                                                budget_s=self._budget_s)
            # the estimate again without the companions gets what is left of the budget, not a budget of its own
            left_s = (None if self._budget_s is None
                      else max(self._budget_s - (time.perf_counter() - t_start), 0.0))
            estimate = self._drop_companions(measurements, estimate, left_s)
        except EstimationError as exc:
            return EstimateOutcome(self._estimate_id, float(now_s), False, f"failed: {exc}", None, {}, (),
                                   tuple(held), len(measurements), (time.perf_counter() - t_start) * 1e3)
        solve_ms = (time.perf_counter() - t_start) * 1e3
        loads = load_estimates(estimate, self._load_buses, plants)
        sigmas = {b: (estimate.p_inj_sigma_mw.get(b, math.nan), estimate.q_inj_sigma_mvar.get(b, math.nan))
                  for b in loads}
        status = "ok" if not estimate.search_cut else (f"ok; bad-data search cut short after {self._budget_s:g} s "
                                                       f"of wall time (chi-square test still failing)")
        return EstimateOutcome(self._estimate_id, float(now_s), True, status, estimate, loads, tuple(pseudo),
                               tuple(held), len(measurements), solve_ms, sigmas)


def device_measurement(spec: EstimationSpec, device: str, sequence: int, p_mw: float, q_mvar: float,
                       v_pu: float) -> tuple[float, float, float]:
    """What a meter or plant reports when it draws its own error (``noise_at: devices``): ``p_mw``, ``q_mvar``
    and ``v_pu`` each with a normal error of the spec's sigma, drawn from a generator keyed by the seed, the
    device's name and the sample's sequence number, so that a lock-step run repeats it exactly."""
    rng = np.random.default_rng([int(spec.seed), zlib.crc32(device.encode()), int(sequence)])
    errors = rng.normal(0.0, 1.0, 3)
    return (p_mw + float(errors[0]) * spec.power_sigma(p_mw), q_mvar + float(errors[1]) * spec.power_sigma(q_mvar),
            v_pu + float(errors[2]) * spec.v_sigma_pu if math.isfinite(v_pu) else v_pu)
