"""The dispatcher's logic without ROS: one dispatch from the latest inputs, and what to do when it fails.

:meth:`Dispatcher.dispatch` builds the OPF's inputs from its :class:`~pvq_nodes.core.dispatch_inputs.InputBook`
(:meth:`Dispatcher.build_inputs`: stale and fallback plants unavailable, their Q fixed at what their fallback
implies), solves the OPF (or, disabled, the no-support baseline; without Q support, the OPF with every Q fixed
at 0, for its substation voltage) and returns a :class:`DispatchOutcome`; a failed OPF holds the last commands
with the OPF-failed alarm. Design: docs/architecture.md ("Communication
faults, detection and fallbacks"), docs/msgpath.md. Sign conventions are those of :mod:`pvq_nodes.core.network`.
No ROS; time is always an argument.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

from .controller import ControllerError, ControllerInputs, check_commands, q_capability_mvar
from .dispatch_inputs import (InputBook, InputLinkState, Measurement, OpfInputs, inverter_input_name,
                              meter_input_name)
from .local_control import MODE_DISPATCHED, MODE_NO_COMMAND, FallbackSpec, implied_q_mvar
from .network import Network
from .opf import OpfFailed, OpfInputError, OpfProblem, OpfResult

__all__ = [
    "DISPATCH_OPF_OPTIONS",
    "DispatchAlarm",
    "DispatchConfigError",
    "DispatchOutcome",
    "Dispatcher",
    "PrepareOutcome",
    "build_opf",
]

#: Sim time after a dispatch within which a commanded plant's telemetry may still show its old mode (command
#: latency plus the telemetry sample in flight); a sample later than that in a fallback mode = command ignored.
COMMAND_GRACE_S = 0.1

#: Age written for an input that was never received (the case file's value was used).
NO_INPUT_AGE_S = -1.0

#: Control modes in which a plant follows the dispatcher's next command (the others are fallbacks).
COMMANDABLE_MODES = (MODE_DISPATCHED, MODE_NO_COMMAND)

#: PCC voltage assumed for a Volt-VAR fallback when the plant never reported one.
NOMINAL_V_PU = 1.0

#: Most solves :meth:`Dispatcher.prepare` runs on the same inputs until one takes a single iteration (1,000
#: buses, the same inputs from the case file's state: 14, 2, then 1 iteration).
PREPARE_MAX_SOLVES = 3

#: IPOPT options of the dispatcher's OPF (over :data:`pvq_nodes.core.opf.DEFAULT_IPOPT_OPTIONS`): ``tol`` 3e-9
#: makes every command reproducible from the inputs the status reports (``pvq opf``) to well within 1e-6 Mvar
#: (benchmarks/RESULTS.md, "the dispatcher's options").
DISPATCH_OPF_OPTIONS: dict[str, float] = {"tol": 3e-9}


def build_opf(network: Network, *, warm_up: bool = False) -> OpfProblem:
    """The dispatcher's OPF for ``network``, built once (:data:`DISPATCH_OPF_OPTIONS`).

    ``warm_up``: solve it once with the case file's loads and inverter P before returning, so that the first
    dispatch is warm-started from that solution and runs no first-call code paths. A warm-up the OPF cannot
    solve is dropped: the first dispatch then starts cold, as without it.
    """
    problem = OpfProblem(network, options=DISPATCH_OPF_OPTIONS)
    if warm_up:
        try:
            problem.solve()
        except OpfFailed:
            problem.reset_warm_start()
    return problem


class DispatchAlarm(enum.IntEnum):
    """Alarm of one dispatch; values equal the ``ALARM_*`` constants of ``pvq_msgs/DispatcherStatus``.

    When several apply, the most severe is reported: OPF_FAILED, then BAD_INPUT, then INPUTS_MISSING;
    the alarm text lists them all.
    """

    NONE = 0
    OPF_FAILED = 1
    INPUTS_MISSING = 2
    BAD_INPUT = 3


class DispatchConfigError(ValueError):
    """The dispatcher cannot be set up: a plant or monitored load names an unusable bus, or a bad limit."""


@dataclass(frozen=True)
class DispatchOutcome:
    """The result of one dispatch: the commands to publish and everything the status message reports.

    :ivar dispatch_id: 1 for the first dispatch, +1 for each one after (the commands' sequence number).
    :ivar now_s: time of the dispatch.
    :ivar enabled: False for the no-support baseline (Q = 0, case-file substation voltage).
    :ivar inputs: the OPF inputs used (with availability and link states).
    :ivar q_cmd_mvar: command for every plant (generator convention); on OPF failure the held ones.
    :ivar v_substation_pu: substation voltage setpoint to issue.
    :ivar success: the commands come from this dispatch's OPF (or the baseline); False = held.
    :ivar solver_status: IPOPT's return status, ``"disabled"``, or ``"OpfInputError"``.
    :ivar iterations: IPOPT iterations (0 when disabled).
    :ivar solve_ms: wall time of the OPF solve, failed ones included (0 when disabled).
    :ivar objective_losses_kw: optimal active losses in kW; NaN when there is no OPF solution.
    :ivar alarm: the most severe alarm.
    :ivar alarm_text: every alarm and note of this dispatch, ``"; "``-separated (empty when all is well).
    :ivar volt_var: Volt-VAR curves a plug-in set this dispatch, ``{bus: (V1..V4, Q1..Q4 %)}`` (to be sent).
    :ivar opf_v_pu: the voltage magnitude at every bus of this dispatch's OPF solution (empty: none).
    """

    dispatch_id: int
    now_s: float
    enabled: bool
    inputs: OpfInputs
    q_cmd_mvar: Mapping[int, float]
    v_substation_pu: float
    success: bool
    solver_status: str
    iterations: int
    solve_ms: float
    objective_losses_kw: float
    alarm: DispatchAlarm
    alarm_text: str
    volt_var: Mapping[int, tuple[tuple[float, ...], tuple[float, ...]]] = field(default_factory=dict)
    opf_v_pu: Mapping[int, float] = field(default_factory=dict)


class Dispatcher:
    """Turns the latest measurements into one dispatch: OPF inputs, the OPF, commands, alarms.

    :param network: the feeder as the OPF sees it, with an inverter at every plant bus (its
        ``s_rating_mva`` is the rating measured P is clipped to; its ``Generator.p_mw`` and the bus loads are
        the case-file values used for inputs not received yet).
    :param plant_buses: the plants to dispatch, in command order; each must be an inverter of ``network``.
    :param load_buses: the monitored loads; the OPF takes every other load from ``network``.
    :param problem: the OPF built once for ``network`` (required when ``enabled``; unused otherwise).
    :param enabled: False gives the no-support baseline: every command 0 Mvar, the case file's substation
        voltage, no OPF solve.
    :param staleness_limit_s: an input older than this makes its device unavailable (``inf``: never).
    :param meter_allowance_s: a monitored meter that reports less often than the others may be this much older
        (sim s, by bus; its report period less the base telemetry period): its own staleness limit is
        ``staleness_limit_s`` plus it.
    :param fallbacks: each plant's fallback, by bus (what Q it holds when unavailable); a plant not given has
        the default :class:`~pvq_nodes.core.local_control.FallbackSpec` (hold the last command).
    :param q_support: False (with ``enabled``) gives the no-support baseline at the OPF's substation voltage:
        the OPF runs with every plant's Q fixed at 0, every command is 0 Mvar and the substation setpoint is the
        one that OPF chooses (``dispatch.mode: zero_q_opf_voltage``). Ignored when not ``enabled``.
    :param controller: a plug-in (:mod:`pvq_nodes.core.controller`) that decides the commands instead of the
        OPF (``dispatch.mode: plugin``; ``problem`` is then not needed); its commands are checked
        (:func:`~pvq_nodes.core.controller.check_commands`), and one that raises or returns unusable commands
        holds the last good ones with the OPF-failed alarm.
    :param gone_ceases: a plant whose telemetry writer is marked gone (:meth:`InputBook.set_writer_gone`) has
        ceased to energise (IEEE 1547), so it is unavailable at P = 0 and Q = 0 (``dispatch.dead_plant:
        cease_to_energise``); False treats it as any stale plant: last P, Q of its fallback (``fallback``).
    :param clock_skew_s: how much further than the book's future tolerance a sample's stamp may be ahead in
        this run (:class:`InputBook`'s ``skew_s``).
    :raises DispatchConfigError: a plant that is not an inverter of ``network``, a repeated bus, an unknown
        monitored-load bus, ``enabled`` without a problem built for ``network``, a staleness limit that is not
        > 0, or a fallback for a bus that is not a plant.
    """

    def __init__(self, network: Network, plant_buses: Sequence[int], load_buses: Sequence[int], *,
                 problem: OpfProblem | None = None, enabled: bool = True, staleness_limit_s: float = math.inf,
                 fallbacks: Mapping[int, FallbackSpec] | None = None, q_support: bool = True,
                 gone_ceases: bool = True, controller: Any = None, controller_name: str = "controller",
                 clock_skew_s: float = 0.0, use_estimates: bool = False,
                 meter_allowance_s: Mapping[int, float] | None = None) -> None:
        plants = [int(b) for b in plant_buses]
        loads = [int(b) for b in load_buses]
        inverters = {g.bus: g for g in network.inverters}
        for what, buses in (("plant", plants), ("monitored load", loads)):
            if len(set(buses)) != len(buses):
                raise DispatchConfigError(f"{what} buses repeat a bus: {buses}")
        for bus in plants:
            if bus not in inverters:
                raise DispatchConfigError(f"plant bus {bus} is not an inverter bus of network {network.name!r} "
                                          f"(inverter buses: {sorted(inverters)})")
        for bus in loads:
            if not network.has_bus(bus):
                raise DispatchConfigError(f"monitored load bus {bus} is not a bus of network {network.name!r}")
        if enabled and controller is None:
            if problem is None:
                raise DispatchConfigError("an enabled dispatcher needs an OpfProblem or a controller")
            if problem.network is not network:
                raise DispatchConfigError("the OpfProblem was built for another network object")
        try:
            limit_ok = float(staleness_limit_s) > 0.0        # NaN compares False
        except (TypeError, ValueError):
            limit_ok = False
        if not limit_ok:
            raise DispatchConfigError(f"staleness_limit_s must be > 0 (inf: never stale), got {staleness_limit_s!r}")
        specs: dict[int, FallbackSpec] = {bus: FallbackSpec() for bus in plants}
        for bus, spec in (fallbacks or {}).items():
            if int(bus) not in specs:
                raise DispatchConfigError(f"fallback given for bus {bus}, which is not a plant (plants: {plants})")
            if not isinstance(spec, FallbackSpec):
                raise DispatchConfigError(f"fallback of bus {bus} must be a FallbackSpec, got {spec!r}")
            specs[int(bus)] = spec
        self._network = network
        self._problem = problem
        self._enabled = bool(enabled)
        self._q_support = bool(q_support)
        self._gone_ceases = bool(gone_ceases)
        self._controller = controller
        self._controller_name = str(controller_name)
        self._plants = tuple(plants)
        self._loads = tuple(loads)
        self._staleness_limit_s = float(staleness_limit_s)
        self._meter_allowance_s = {int(b): float(a) for b, a in (meter_allowance_s or {}).items()}
        for bus, allowance_s in self._meter_allowance_s.items():
            if bus not in loads or not allowance_s >= 0.0:
                raise DispatchConfigError(f"meter allowance {allowance_s!r} s given for bus {bus}: it must be >= 0 "
                                          f"and for a monitored load (monitored: {loads})")
        self._fallbacks = specs
        self._rating_mva = {bus: float(inverters[bus].s_rating_mva or inverters[bus].p_max_mw) for bus in plants}
        self._case_p_mw = {bus: float(inverters[bus].p_mw) for bus in plants}
        self._case_loads = {bus: (network.buses[network.bus_index(bus)].p_load_mw,
                                  network.buses[network.bus_index(bus)].q_load_mvar) for bus in loads}
        self._case_v_substation_pu = float(network.slack_bus.v_pu)
        self.book = InputBook(plants, loads, clock_skew_s)
        self._dispatch_id = 0
        self._held_q_mvar = {bus: 0.0 for bus in plants}
        self._commanded_s: dict[int, float | None] = {bus: None for bus in plants}   # see COMMAND_GRACE_S
        self._held_v_pu = self._case_v_substation_pu
        self._issued_q_mvar: dict[int, float | None] = {bus: None for bus in plants}
        self._use_estimates = bool(use_estimates)
        self._estimate: tuple[int, float, dict[int, tuple[float, float]]] | None = None

    # ----- properties ------------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def q_support(self) -> bool:
        """False: every plant's Q is fixed at 0 in the OPF and commanded 0 (the OPF only sets the voltage)."""
        return self._q_support

    @property
    def plant_buses(self) -> tuple[int, ...]:
        return self._plants

    @property
    def load_buses(self) -> tuple[int, ...]:
        return self._loads

    @property
    def network(self) -> Network:
        return self._network

    @property
    def staleness_limit_s(self) -> float:
        return self._staleness_limit_s

    @property
    def gone_ceases(self) -> bool:
        """Whether a plant whose writer is gone is taken to have ceased to energise (P 0, Q 0)."""
        return self._gone_ceases

    @property
    def fallbacks(self) -> Mapping[int, FallbackSpec]:
        """Every plant's fallback, by bus."""
        return dict(self._fallbacks)

    @property
    def held_commands_mvar(self) -> Mapping[int, float]:
        """The commands in force: those of the last successful dispatch (0 before any)."""
        return dict(self._held_q_mvar)

    @property
    def last_issued_mvar(self) -> Mapping[int, float | None]:
        """The command issued to each plant at the last dispatch (None before the first)."""
        return dict(self._issued_q_mvar)

    @property
    def case_v_substation_pu(self) -> float:
        """The case file's substation voltage (the baseline setpoint)."""
        return self._case_v_substation_pu

    # ----- one dispatch ----------------------------------------------------------------------------
    def record_estimate(self, estimate_id: int, stamp_s: float, loads: Mapping[int, tuple[float, float]]) -> bool:
        """A state estimate's loads (every load bus, load convention) for the dispatches to come (with
        ``use_estimates``); an older estimate than the stored one, or one with a non-finite load, is ignored.
        True if stored."""
        if self._estimate is not None and float(stamp_s) < self._estimate[1]:
            return False
        checked = {int(b): (float(p), float(q)) for b, (p, q) in loads.items()}
        if not checked or not all(math.isfinite(p) and math.isfinite(q) for p, q in checked.values()):
            return False
        self._estimate = (int(estimate_id), float(stamp_s), checked)
        return True

    def build_inputs(self, now_s: float, *, take_rejections: bool = True) -> OpfInputs:
        """The OPF inputs at ``now_s`` from the newest measurements (see :class:`OpfInputs` and the module
        docstring for availability and link states).

        A plant's measured P whose magnitude exceeds its rating is clipped to the rating, with a note. Refused
        samples collected by the book since the last call are reported in ``rejected`` (and forgotten; with
        ``take_rejections=False`` they are left for the next call).
        """
        limit_s = self._staleness_limit_s
        missing: list[str] = []
        notes: list[str] = []
        unavailable: list[str] = []
        details: list[str] = []
        p_inv: dict[int, float] = {}
        p_age: dict[int, float] = {}
        available: dict[int, bool] = {}
        q_fixed: dict[int, float] = {}
        inv_link: dict[int, InputLinkState] = {}
        for bus in self._plants:
            name = inverter_input_name(bus)
            sample = self.book.latest_inverter(bus)
            available[bus] = True
            if sample is None:
                missing.append(name)
                p_inv[bus] = self._case_p_mw[bus]
                p_age[bus] = NO_INPUT_AGE_S
                inv_link[bus] = self._link_state(name, stale=True)
                continue
            rating = self._rating_mva[bus]
            p_mw = sample.p_mw
            if abs(p_mw) > rating:
                clipped = math.copysign(rating, p_mw)
                notes.append(f"{name} P {p_mw:.6g} MW clipped to its rating {rating:.6g} MVA")
                p_mw = clipped
            p_inv[bus] = p_mw
            age_s = p_age[bus] = _age(now_s, sample.stamp_s)
            stale = age_s > limit_s
            inv_link[bus] = self._link_state(name, stale=stale)
            if self._gone_ceases and self.book.writer_gone(name):
                available[bus] = False
                p_inv[bus] = q_fixed[bus] = 0.0
                unavailable.append(name)
                details.append(f"{name} ({age_s:.3g} s old): its writer is gone, so it ceased to energise: "
                               f"P 0 MW, Q fixed at 0 Mvar")
            elif stale:
                available[bus] = False
                q_fixed[bus], how = self._fallback_q(bus, sample, p_mw)
                unavailable.append(name)
                details.append(f"{name} ({age_s:.3g} s old): Q fixed at {q_fixed[bus]:+.4f} Mvar ({how})")
            elif sample.control_mode is not None and sample.control_mode not in COMMANDABLE_MODES:
                commanded_s = self._commanded_s.get(bus)
                if commanded_s is None or sample.stamp_s <= commanded_s + COMMAND_GRACE_S:
                    notes.append(f"{name} reports control mode {sample.control_mode} (a fallback) and has not been "
                                 f"commanded since: commanded as available")
                    continue
                available[bus] = False
                if math.isfinite(sample.q_mvar):
                    q_fixed[bus], how = sample.q_mvar, "its reported Q"
                else:
                    q_fixed[bus], how = self._fallback_q(bus, sample, p_mw)
                notes.append(f"{name} reports control mode {sample.control_mode} (a fallback): Q fixed at "
                             f"{q_fixed[bus]:+.4f} Mvar ({how})")
        loads: dict[int, tuple[float, float]] = {}
        l_age: dict[int, float] = {}
        load_link: dict[int, InputLinkState] = {}
        estimate_id, estimated = 0, None
        if self._use_estimates:
            estimate = self._estimate
            if estimate is not None and now_s - estimate[1] <= limit_s:
                estimate_id, estimated = estimate[0], estimate[2]
            else:
                notes.append("no fresh state estimate" + (f" (the last is {now_s - estimate[1]:.3g} s old)"
                                                          if estimate is not None else "")
                             + ": the meters' telemetry and the case-file loads used")
        for bus in self._loads:
            name = meter_input_name(bus)
            sample = self.book.latest_meter(bus)
            if sample is None:
                missing.append(name)
                loads[bus] = self._case_loads[bus]
                l_age[bus] = NO_INPUT_AGE_S
                load_link[bus] = self._link_state(name, stale=True)
                continue
            age_s = l_age[bus] = _age(now_s, sample.stamp_s)
            stale = age_s > limit_s + self._meter_allowance_s.get(bus, 0.0)
            load_link[bus] = self._link_state(name, stale=stale)
            if stale:
                loads[bus] = self._case_loads[bus]
                unavailable.append(name)
                p_used, q_used = loads[bus] if estimated is None else estimated.get(bus, loads[bus])
                what = "case-file" if estimated is None else "estimated"
                details.append(f"{name} ({age_s:.3g} s old): {what} load {p_used:.6g} MW, {q_used:.6g} Mvar used")
            else:
                loads[bus] = (sample.p_mw, sample.q_mvar)
        if estimated is not None:
            loads.update(estimated)              # every load bus, metered or not, as estimated
        return OpfInputs(now_s=float(now_s), plant_buses=self._plants, p_inv_mw=p_inv, inverter_age_s=p_age,
                         load_buses=self._loads, loads=loads, load_age_s=l_age, missing=tuple(missing),
                         rejected=self.book.take_rejections() if take_rejections else (), notes=tuple(notes),
                         available=available,
                         q_fixed_mvar=q_fixed, unavailable=tuple(unavailable), unavailable_details=tuple(details),
                         inverter_link_state=inv_link, load_link_state=load_link, estimate_id=estimate_id)

    def _controller_inputs(self, inputs: OpfInputs) -> ControllerInputs:
        """What a plug-in controller is given for ``inputs`` (:class:`~pvq_nodes.core.controller.ControllerInputs`)."""
        plants = inputs.plant_buses
        samples = {bus: self.book.latest_inverter(bus) for bus in plants}
        ages = {inverter_input_name(b): float(inputs.inverter_age_s[b]) for b in plants}
        ages.update({meter_input_name(b): float(inputs.load_age_s[b]) for b in inputs.load_buses})
        return ControllerInputs(
            t_s=float(inputs.now_s), plant_buses=plants, p_inv_mw=dict(inputs.p_inv_mw),
            s_rating_mva=dict(self._rating_mva),
            q_max_mvar={b: q_capability_mvar(inputs.p_inv_mw[b], self._rating_mva[b]) for b in plants},
            available=dict(inputs.available), q_fixed_mvar=dict(inputs.q_fixed_mvar),
            plant_v_pu={b: samples[b].v_pu if samples[b] is not None else math.nan for b in plants},
            load_buses=inputs.load_buses, loads=dict(inputs.loads), last_q_mvar=dict(self._held_q_mvar),
            last_v_substation_pu=float(self._held_v_pu), input_age_s=ages)

    def _link_state(self, name: str, *, stale: bool) -> InputLinkState:
        if self.book.link_lost(name):
            return InputLinkState.LOST
        return InputLinkState.STALE if stale else InputLinkState.OK

    def _fallback_q(self, bus: int, sample: Measurement, p_mw: float) -> tuple[float, str]:
        """What plant ``bus`` settles to in its fallback at P ``p_mw`` (the fixed Q and how it was found)."""
        spec = self._fallbacks[bus]
        how = f"fallback {spec.mode}"
        v_pu = sample.v_pu
        if spec.mode == "volt_var" and not math.isfinite(v_pu):
            v_pu = NOMINAL_V_PU
            how += f", no PCC voltage reported: {NOMINAL_V_PU:g} pu assumed"
        elif spec.mode == "volt_var":
            how += f" at {v_pu:.4f} pu"
        q_mvar = implied_q_mvar(spec, last_command_mvar=self._issued_q_mvar[bus], p_mw=p_mw,
                                s_rating_mva=self._rating_mva[bus], v_pu=v_pu)
        return q_mvar, how

    def prepare(self, now_s: float, *, max_solves: int = PREPARE_MAX_SOLVES) -> PrepareOutcome | None:
        """Solve the OPF with the inputs at ``now_s``, outside any dispatch, only to warm-start the next one.

        Nothing a dispatch reports or holds changes: no dispatch id is used, no command is issued or held, the
        book's refusals stay for the next dispatch; a failed solve leaves the OPF's warm start where it was.
        The dispatcher's OPF is built warm-started from the case file's loads and inverter P
        (:func:`build_opf`), and the first dispatch of a run then starts far from its measured inputs (1,000
        buses, 100 plants at 800 W/m2: 15 IPOPT iterations, 99 ms, against 1 iteration and 8 ms for every
        dispatch from the fifth on); preparing with the first telemetry before the first tick moves that cost
        out of the dispatch cycle. A solve that moved far also changes the OPF's objective scale (see
        :mod:`pvq_nodes.core.opf`), after which the same inputs still take 2 iterations: the inputs are solved
        again, up to ``max_solves`` times in all, until a solve takes one iteration. Returns None when disabled
        (no OPF).
        """
        if not self._enabled or self._problem is None:
            return None
        inputs = self.build_inputs(now_s, take_rejections=False)
        iterations, solve_ms, solves, status = 0, 0.0, 0, ""
        while solves < max(1, max_solves):
            t_start = time.perf_counter()
            solves += 1
            try:
                result = self._solve(self._problem, inputs, q_support=self._q_support)
            except OpfFailed as exc:
                return PrepareOutcome(success=False, status=exc.status, iterations=iterations + exc.iterations,
                                      solve_ms=solve_ms + (time.perf_counter() - t_start) * 1e3,
                                      missing=inputs.missing, solves=solves)
            except OpfInputError:
                return PrepareOutcome(success=False, status="OpfInputError", iterations=iterations,
                                      solve_ms=solve_ms + (time.perf_counter() - t_start) * 1e3,
                                      missing=inputs.missing, solves=solves)
            iterations += result.iterations
            solve_ms += result.solve_ms
            status = result.status
            if result.iterations <= 1:
                break
        return PrepareOutcome(success=True, status=status, iterations=iterations, solve_ms=solve_ms,
                              missing=inputs.missing, solves=solves)

    @staticmethod
    def _solve(problem: OpfProblem, inputs: OpfInputs, *, q_support: bool = True) -> OpfResult:
        """The OPF on ``inputs``: measured P and loads, unavailable plants held at their fixed Q (without
        ``q_support``: every plant held at 0 Mvar)."""
        if not q_support:
            return problem.solve(p_inv_mw=inputs.p_inv_mw, loads=inputs.loads,
                                 available={bus: False for bus in inputs.plant_buses},
                                 q_fixed_mvar={bus: 0.0 for bus in inputs.plant_buses})
        return problem.solve(p_inv_mw=inputs.p_inv_mw, loads=inputs.loads, available=inputs.available,
                             q_fixed_mvar=inputs.q_fixed_mvar)

    def dispatch(self, now_s: float) -> DispatchOutcome:
        """Run one dispatch at ``now_s``: build the inputs, solve (or apply the baseline), decide the alarm.

        Unavailable plants enter the OPF with their Q fixed (:attr:`OpfInputs.q_fixed_mvar`). On
        :class:`~pvq_nodes.core.opf.OpfFailed` (or an input the OPF refuses) the commands and setpoint of the
        last successful dispatch are held (0 Mvar and the case-file voltage before any) and ``success`` is
        False. Without ``q_support`` every command is exactly 0 Mvar and only the substation setpoint comes
        from the OPF.
        """
        self._dispatch_id += 1
        inputs = self.build_inputs(now_s)
        problems: list[str] = []
        alarm = DispatchAlarm.NONE
        curves: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        opf_v_pu: dict[int, float] = {}
        if not self._enabled:
            q_cmd = {bus: 0.0 for bus in self._plants}
            v_sub = self._case_v_substation_pu
            success, status, iterations, solve_ms, losses_kw = True, "disabled", 0, 0.0, math.nan
            self._held_q_mvar, self._held_v_pu = dict(q_cmd), v_sub
        elif self._controller is not None:
            t_start = time.perf_counter()
            given = self._controller_inputs(inputs)
            try:
                checked = check_commands(self._controller.dispatch(given, float(now_s)), given,
                                         name=self._controller_name)
            except Exception as exc:   # noqa: BLE001 - a plug-in's failure holds the commands, never the node
                q_cmd, v_sub = dict(self._held_q_mvar), self._held_v_pu
                success, status, iterations, losses_kw = False, "controller_failed", 0, math.nan
                alarm = DispatchAlarm.OPF_FAILED
                cause = str(exc) if isinstance(exc, ControllerError) else f"{type(exc).__name__}: {exc}"
                problems.append(f"controller {self._controller_name} failed ({cause}); holding the last commands")
            else:
                q_cmd, v_sub = checked.q_mvar, checked.v_substation_pu
                success, status, iterations, losses_kw = True, checked.status, checked.iterations, checked.losses_kw
                problems.extend(checked.notes)
                self._held_q_mvar, self._held_v_pu = dict(q_cmd), v_sub
                curves = checked.volt_var
                for bus, (v_pts, q_pts) in curves.items():     # what the plant falls back to from now on
                    self._fallbacks[bus] = replace(self._fallbacks[bus], volt_var_v_pu=v_pts, volt_var_q_pct=q_pts)
            solve_ms = (time.perf_counter() - t_start) * 1e3
        else:
            problem = self._problem
            if problem is None:  # excluded by __init__; kept for type checkers
                raise DispatchConfigError("an enabled dispatcher needs an OpfProblem")
            t_start = time.perf_counter()
            try:
                result = self._solve(problem, inputs, q_support=self._q_support)
            except OpfFailed as exc:
                q_cmd, v_sub = dict(self._held_q_mvar), self._held_v_pu
                success, status, iterations, losses_kw = False, exc.status, exc.iterations, math.nan
                solve_ms = (time.perf_counter() - t_start) * 1e3
                alarm = DispatchAlarm.OPF_FAILED
                problems.append(f"OPF failed: IPOPT status {exc.status} after {exc.iterations} iterations; "
                                f"holding the last commands")
            except OpfInputError as exc:
                q_cmd, v_sub = dict(self._held_q_mvar), self._held_v_pu
                success, status, iterations, losses_kw = False, "OpfInputError", 0, math.nan
                solve_ms = (time.perf_counter() - t_start) * 1e3
                alarm = DispatchAlarm.BAD_INPUT
                problems.append(f"OPF refused its inputs ({exc}); holding the last commands")
            else:
                q_cmd = {bus: float(result.q_inv_mvar[bus]) if self._q_support else 0.0 for bus in self._plants}
                v_sub = float(result.v_substation_pu)
                success, status, iterations = True, result.status, result.iterations
                solve_ms, losses_kw = result.solve_ms, result.losses_mw * 1e3
                opf_v_pu = {int(bus): float(v) for bus, v in result.v_pu.items()}
                self._held_q_mvar, self._held_v_pu = dict(q_cmd), v_sub
        self._issued_q_mvar = {bus: float(q) for bus, q in q_cmd.items()}
        for bus in self._plants:
            if (not self._enabled or inverter_input_name(bus) in inputs.unavailable
                    or inputs.inverter_link_state[bus] is not InputLinkState.OK):
                # stale or its link lost: whether it hears us is unknown, so a fallback it reports when its link
                # returns is not "ignoring a command", and the first fresh sample re-optimises it with the rest
                self._commanded_s[bus] = None
            elif inputs.available[bus]:
                self._commanded_s[bus] = float(now_s)   # an OPF command it should follow
        if inputs.rejected:
            alarm = _worse(alarm, DispatchAlarm.BAD_INPUT)
            problems.extend(inputs.rejected)
        if inputs.missing:
            alarm = _worse(alarm, DispatchAlarm.INPUTS_MISSING)
            problems.append("no telemetry yet from " + ", ".join(inputs.missing) + " (case-file values used)")
        if inputs.unavailable:
            alarm = _worse(alarm, DispatchAlarm.INPUTS_MISSING)
            problems.append(f"unavailable (telemetry older than {self._staleness_limit_s:g} s, or its writer gone): "
                            + ", ".join(inputs.unavailable_details))
        problems.extend(inputs.notes)
        return DispatchOutcome(
            dispatch_id=self._dispatch_id, now_s=float(now_s), enabled=self._enabled, inputs=inputs,
            q_cmd_mvar=q_cmd, v_substation_pu=v_sub, success=success, solver_status=status,
            iterations=int(iterations), solve_ms=float(solve_ms), objective_losses_kw=float(losses_kw),
            alarm=alarm, alarm_text="; ".join(problems), volt_var=curves, opf_v_pu=opf_v_pu,
        )


@dataclass(frozen=True)
class PrepareOutcome:
    """What :meth:`Dispatcher.prepare` did: the last solve's success and IPOPT status, the iterations and wall
    time (ms) of its solves together, the inputs that were not received yet (their case-file values were
    used) and how many solves it ran."""

    success: bool
    status: str
    iterations: int
    solve_ms: float
    missing: tuple[str, ...]
    solves: int = 1


_SEVERITY = (DispatchAlarm.NONE, DispatchAlarm.INPUTS_MISSING, DispatchAlarm.BAD_INPUT, DispatchAlarm.OPF_FAILED)


def _worse(a: DispatchAlarm, b: DispatchAlarm) -> DispatchAlarm:
    """The more severe of two alarms."""
    return a if _SEVERITY.index(a) >= _SEVERITY.index(b) else b


def _age(now_s: float, stamp_s: float) -> float:
    """Age of a sample at ``now_s``; a stamp slightly ahead of ``now_s`` (another process saw the next clock
    tick first) counts as age 0."""
    return max(0.0, float(now_s) - float(stamp_s))
