"""The dispatcher's logic without ROS: the latest SCADA inputs, the OPF call, and what to do when it fails.

One dispatch (thesis section 4.2: every 0.25 s the interface hands the monitored values to the controller and
returns one reactive-power command per inverter) is, in this module::

    book.record_inverter(bus, p_mw, stamp_s)          # as telemetry arrives (any time)
    book.record_meter(bus, p_mw, q_mvar, stamp_s)
    outcome = dispatcher.dispatch(now_s)              # at each dispatch tick

:class:`InputBook` keeps the newest measurement of every plant (real power) and of every monitored load (real
and reactive power) with its time stamp, and refuses non-finite values. :meth:`Dispatcher.build_inputs` turns
the book into the OPF's inputs at ``now_s``: the value used for each input, its age (``-1`` when nothing was
ever received and the case file's value stands in), the names of the absent inputs (``inverter/bus5``,
``meter/bus4``), and notes (a measured P above the plant rating is clipped to the rating, because the OPF
refuses it, and the clipping is noted). :meth:`Dispatcher.dispatch` then solves the OPF (or, disabled, issues
0 Mvar to every inverter and the case file's substation voltage: the no-support baseline) and, when the OPF
fails, *holds the last commands* and raises the OPF-failed alarm with IPOPT's status.

Sign conventions are those of :mod:`pvq_nodes.core.network`: inverter P and Q in the generator convention
(positive into the grid, positive Q capacitive), loads in the load convention (positive Q inductive).

This module imports no ROS code; time is always an argument.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

from .network import Network
from .opf import OpfFailed, OpfInputError, OpfProblem

__all__ = [
    "DISPATCH_OPF_OPTIONS",
    "DispatchAlarm",
    "DispatchConfigError",
    "DispatchInputError",
    "DispatchOutcome",
    "Dispatcher",
    "InputBook",
    "Measurement",
    "OpfInputs",
    "build_opf",
    "inverter_input_name",
    "meter_input_name",
]

#: Age written for an input that was never received (the case file's value was used).
NO_INPUT_AGE_S = -1.0

#: IPOPT options of the dispatcher's OPF. The loss objective is flat in Q: at IPOPT's default ``tol`` of 1e-8
#: a warm-started solve and a cold one of the same inputs differ by up to ~5e-6 Mvar on the thesis feeder
#: (measured), at 1e-10 by ~3e-8 Mvar, for about the same solve time (2-3 ms). Commands are therefore
#: reproducible from the inputs the status reports to well within 1e-6 Mvar.
DISPATCH_OPF_OPTIONS: dict[str, float] = {"tol": 1e-10}


def build_opf(network: Network) -> OpfProblem:
    """The dispatcher's OPF for ``network``, built once (:data:`DISPATCH_OPF_OPTIONS`)."""
    return OpfProblem(network, options=DISPATCH_OPF_OPTIONS)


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
    """The dispatcher cannot be set up: a plant or monitored load names an unusable bus."""


class DispatchInputError(ValueError):
    """A measurement for a bus the dispatcher does not monitor (a wiring error in the caller)."""


def inverter_input_name(bus: int) -> str:
    """Name of a plant's input in ``missing_inputs`` and notes: ``inverter/bus<N>``."""
    return f"inverter/bus{int(bus)}"


def meter_input_name(bus: int) -> str:
    """Name of a monitored load's input: ``meter/bus<N>``."""
    return f"meter/bus{int(bus)}"


@dataclass(frozen=True)
class Measurement:
    """One telemetry sample: real (and for loads reactive) power with the time it was measured."""

    p_mw: float
    q_mvar: float
    stamp_s: float


class InputBook:
    """The newest measurement of each plant and monitored load, as SCADA telemetry delivers them.

    :param plant_buses: buses of the PV plants whose real power is monitored.
    :param load_buses: buses of the monitored loads.

    A sample with a non-finite value or stamp is refused (not stored); the refusal is remembered until
    :meth:`take_rejections` collects it, so that the next dispatch can raise the bad-input alarm. A sample
    older than the one stored (stamp going backwards, e.g. reordered delivery) is ignored.
    """

    def __init__(self, plant_buses: Iterable[int], load_buses: Iterable[int]) -> None:
        self._inverters: dict[int, Measurement | None] = {int(b): None for b in plant_buses}
        self._meters: dict[int, Measurement | None] = {int(b): None for b in load_buses}
        self._rejections: dict[str, str] = {}

    @property
    def plant_buses(self) -> tuple[int, ...]:
        return tuple(self._inverters)

    @property
    def load_buses(self) -> tuple[int, ...]:
        return tuple(self._meters)

    def record_inverter(self, bus: int, p_mw: float, stamp_s: float) -> bool:
        """Store a plant's measured real power (MW, generator convention) taken at ``stamp_s``.

        :returns: True if stored; False if refused (non-finite) or older than the stored sample.
        :raises DispatchInputError: ``bus`` is not a monitored plant.
        """
        if int(bus) not in self._inverters:
            raise DispatchInputError(f"no monitored plant at bus {bus} (plants: {list(self._inverters)})")
        return self._store(self._inverters, int(bus), inverter_input_name(bus), p_mw, 0.0, stamp_s)

    def record_meter(self, bus: int, p_mw: float, q_mvar: float, stamp_s: float) -> bool:
        """Store a monitored load's measured P and Q (MW, Mvar, load convention) taken at ``stamp_s``.

        :returns: True if stored; False if refused (non-finite) or older than the stored sample.
        :raises DispatchInputError: ``bus`` is not a monitored load.
        """
        if int(bus) not in self._meters:
            raise DispatchInputError(f"no monitored load at bus {bus} (monitored: {list(self._meters)})")
        return self._store(self._meters, int(bus), meter_input_name(bus), p_mw, q_mvar, stamp_s)

    def _store(self, table: dict[int, Measurement | None], bus: int, name: str, p_mw: float,
               q_mvar: float, stamp_s: float) -> bool:
        values = {"p_mw": p_mw, "q_mvar": q_mvar, "stamp_s": stamp_s}
        for field, value in values.items():
            try:
                finite = math.isfinite(float(value))
            except (TypeError, ValueError):
                finite = False
            if not finite:
                self._rejections[name] = f"{name} {field} = {value!r} refused (not a finite number)"
                return False
        previous = table[bus]
        if previous is not None and float(stamp_s) < previous.stamp_s:
            return False
        table[bus] = Measurement(float(p_mw), float(q_mvar), float(stamp_s))
        return True

    def latest_inverter(self, bus: int) -> Measurement | None:
        """The stored sample of the plant at ``bus`` (None if nothing was received)."""
        return self._inverters[int(bus)]

    def latest_meter(self, bus: int) -> Measurement | None:
        """The stored sample of the monitored load at ``bus`` (None if nothing was received)."""
        return self._meters[int(bus)]

    def take_rejections(self) -> tuple[str, ...]:
        """The refusals since the last call (one line per input, the latest reason), and forget them."""
        lines = tuple(self._rejections.values())
        self._rejections.clear()
        return lines


@dataclass(frozen=True)
class OpfInputs:
    """What one dispatch feeds the OPF, and how old each piece is.

    :ivar now_s: time of the dispatch.
    :ivar plant_buses: plants in dispatch order.
    :ivar p_inv_mw: real power used for every plant (measured, clipped to the rating, or the case file's).
    :ivar inverter_age_s: age of each plant input at ``now_s`` (``-1``: none received).
    :ivar load_buses: monitored loads in dispatch order.
    :ivar loads: ``(p_mw, q_mvar)`` used for every monitored load (measured or the case file's).
    :ivar load_age_s: age of each monitored load input (``-1``: none received).
    :ivar missing: names of the inputs never received, e.g. ``("inverter/bus5", "meter/bus4")``.
    :ivar rejected: refused samples since the previous dispatch, one line each.
    :ivar notes: adjustments made to the inputs (clipping), one line each.
    """

    now_s: float
    plant_buses: tuple[int, ...]
    p_inv_mw: Mapping[int, float]
    inverter_age_s: Mapping[int, float]
    load_buses: tuple[int, ...]
    loads: Mapping[int, tuple[float, float]]
    load_age_s: Mapping[int, float]
    missing: tuple[str, ...]
    rejected: tuple[str, ...]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class DispatchOutcome:
    """The result of one dispatch: the commands to publish and everything the status message reports.

    :ivar dispatch_id: 1 for the first dispatch, +1 for each one after (the commands' sequence number).
    :ivar now_s: time of the dispatch.
    :ivar enabled: False for the no-support baseline (Q = 0, case-file substation voltage).
    :ivar inputs: the OPF inputs used.
    :ivar q_cmd_mvar: command for every plant (generator convention); on OPF failure the held ones.
    :ivar v_substation_pu: substation voltage setpoint to issue.
    :ivar success: the commands come from this dispatch's OPF (or the baseline); False = held.
    :ivar solver_status: IPOPT's return status, ``"disabled"``, or ``"OpfInputError"``.
    :ivar iterations: IPOPT iterations (0 when disabled).
    :ivar solve_ms: wall time of the OPF solve, failed ones included (0 when disabled).
    :ivar objective_losses_kw: optimal active losses in kW; NaN when there is no OPF solution.
    :ivar alarm: the most severe alarm.
    :ivar alarm_text: every alarm and note of this dispatch, ``"; "``-separated (empty when all is well).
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
    :raises DispatchConfigError: a plant that is not an inverter of ``network``, a repeated bus, an unknown
        monitored-load bus, or ``enabled`` without a problem built for ``network``.
    """

    def __init__(self, network: Network, plant_buses: Sequence[int], load_buses: Sequence[int], *,
                 problem: OpfProblem | None = None, enabled: bool = True) -> None:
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
        if enabled:
            if problem is None:
                raise DispatchConfigError("an enabled dispatcher needs an OpfProblem")
            if problem.network is not network:
                raise DispatchConfigError("the OpfProblem was built for another network object")
        self._network = network
        self._problem = problem
        self._enabled = bool(enabled)
        self._plants = tuple(plants)
        self._loads = tuple(loads)
        self._rating_mva = {bus: float(inverters[bus].s_rating_mva or inverters[bus].p_max_mw) for bus in plants}
        self._case_p_mw = {bus: float(inverters[bus].p_mw) for bus in plants}
        self._case_loads = {bus: (network.buses[network.bus_index(bus)].p_load_mw,
                                  network.buses[network.bus_index(bus)].q_load_mvar) for bus in loads}
        self._case_v_substation_pu = float(network.slack_bus.v_pu)
        self.book = InputBook(plants, loads)
        self._dispatch_id = 0
        self._held_q_mvar = {bus: 0.0 for bus in plants}
        self._held_v_pu = self._case_v_substation_pu

    # ----- properties ------------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._enabled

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
    def held_commands_mvar(self) -> Mapping[int, float]:
        """The commands in force: those of the last successful dispatch (0 before any)."""
        return dict(self._held_q_mvar)

    @property
    def case_v_substation_pu(self) -> float:
        """The case file's substation voltage (the baseline setpoint)."""
        return self._case_v_substation_pu

    # ----- one dispatch ----------------------------------------------------------------------------
    def build_inputs(self, now_s: float) -> OpfInputs:
        """The OPF inputs at ``now_s`` from the newest measurements (see :class:`OpfInputs`).

        A plant's measured P whose magnitude exceeds its rating is clipped to the rating, with a note. Refused
        samples collected by the book since the last call are reported in ``rejected``.
        """
        missing: list[str] = []
        notes: list[str] = []
        p_inv: dict[int, float] = {}
        p_age: dict[int, float] = {}
        for bus in self._plants:
            sample = self.book.latest_inverter(bus)
            if sample is None:
                missing.append(inverter_input_name(bus))
                p_inv[bus] = self._case_p_mw[bus]
                p_age[bus] = NO_INPUT_AGE_S
                continue
            rating = self._rating_mva[bus]
            p_mw = sample.p_mw
            if abs(p_mw) > rating:
                clipped = math.copysign(rating, p_mw)
                notes.append(f"{inverter_input_name(bus)} P {p_mw:.6g} MW clipped to its rating {rating:.6g} MVA")
                p_mw = clipped
            p_inv[bus] = p_mw
            p_age[bus] = _age(now_s, sample.stamp_s)
        loads: dict[int, tuple[float, float]] = {}
        l_age: dict[int, float] = {}
        for bus in self._loads:
            sample = self.book.latest_meter(bus)
            if sample is None:
                missing.append(meter_input_name(bus))
                loads[bus] = self._case_loads[bus]
                l_age[bus] = NO_INPUT_AGE_S
                continue
            loads[bus] = (sample.p_mw, sample.q_mvar)
            l_age[bus] = _age(now_s, sample.stamp_s)
        return OpfInputs(now_s=float(now_s), plant_buses=self._plants, p_inv_mw=p_inv, inverter_age_s=p_age,
                         load_buses=self._loads, loads=loads, load_age_s=l_age, missing=tuple(missing),
                         rejected=self.book.take_rejections(), notes=tuple(notes))

    def dispatch(self, now_s: float) -> DispatchOutcome:
        """Run one dispatch at ``now_s``: build the inputs, solve (or apply the baseline), decide the alarm.

        On :class:`~pvq_nodes.core.opf.OpfFailed` (or an input the OPF refuses) the commands and setpoint
        of the last successful dispatch are held (0 Mvar and the case-file voltage before any) and
        ``success`` is False.
        """
        self._dispatch_id += 1
        inputs = self.build_inputs(now_s)
        problems: list[str] = []
        alarm = DispatchAlarm.NONE
        if not self._enabled:
            q_cmd = {bus: 0.0 for bus in self._plants}
            v_sub = self._case_v_substation_pu
            success, status, iterations, solve_ms, losses_kw = True, "disabled", 0, 0.0, math.nan
            self._held_q_mvar, self._held_v_pu = dict(q_cmd), v_sub
        else:
            problem = self._problem
            if problem is None:  # excluded by __init__; kept for type checkers
                raise DispatchConfigError("an enabled dispatcher needs an OpfProblem")
            t_start = time.perf_counter()
            try:
                result = problem.solve(p_inv_mw=inputs.p_inv_mw, loads=inputs.loads)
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
                q_cmd = {bus: float(result.q_inv_mvar[bus]) for bus in self._plants}
                v_sub = float(result.v_substation_pu)
                success, status, iterations = True, result.status, result.iterations
                solve_ms, losses_kw = result.solve_ms, result.losses_mw * 1e3
                self._held_q_mvar, self._held_v_pu = dict(q_cmd), v_sub
        if inputs.rejected:
            alarm = _worse(alarm, DispatchAlarm.BAD_INPUT)
            problems.extend(inputs.rejected)
        if inputs.missing:
            alarm = _worse(alarm, DispatchAlarm.INPUTS_MISSING)
            problems.append("no telemetry yet from " + ", ".join(inputs.missing) + " (case-file values used)")
        problems.extend(inputs.notes)
        return DispatchOutcome(
            dispatch_id=self._dispatch_id, now_s=float(now_s), enabled=self._enabled, inputs=inputs,
            q_cmd_mvar=q_cmd, v_substation_pu=v_sub, success=success, solver_status=status,
            iterations=int(iterations), solve_ms=float(solve_ms), objective_losses_kw=float(losses_kw),
            alarm=alarm, alarm_text="; ".join(problems),
        )


_SEVERITY = (DispatchAlarm.NONE, DispatchAlarm.INPUTS_MISSING, DispatchAlarm.BAD_INPUT, DispatchAlarm.OPF_FAILED)


def _worse(a: DispatchAlarm, b: DispatchAlarm) -> DispatchAlarm:
    """The more severe of two alarms."""
    return a if _SEVERITY.index(a) >= _SEVERITY.index(b) else b


def _age(now_s: float, stamp_s: float) -> float:
    """Age of a sample at ``now_s``; a stamp slightly ahead of ``now_s`` (another process saw the next clock
    tick first) counts as age 0."""
    return max(0.0, float(now_s) - float(stamp_s))
