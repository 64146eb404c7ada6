"""The dispatcher's inputs: the newest SCADA sample of every plant and monitored load, and what the OPF gets.

:class:`InputBook` keeps the newest measurement of each input with its stamp (refusing non-finite values, bad
control modes and ratings, and samples older than the stored one) and the links marked lost;
:class:`OpfInputs` is what one dispatch built from it (:meth:`pvq_nodes.core.dispatch.Dispatcher.build_inputs`).
Inputs are named ``inverter/bus<N>`` and ``meter/bus<N>``. No ROS; time is always an argument.
"""

from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass
from typing import Iterable, Mapping

#: How far ahead of the dispatcher's own time a sample's stamp may be (the devices' clocks run ahead of a busy
#: dispatcher's: 0.16 s seen in a real-time run on a loaded host, where 0.1 s refused genuine samples); a later
#: stamp is refused as from the future, so that it can neither pass as fresh nor make the genuine samples after
#: it look out of order for longer than this (sim s).
FUTURE_TOLERANCE_S = 0.5
#: Kinds of refusal the book counts per input (:meth:`InputBook.refusals`); a verifier's reason is counted
#: under the word before its colon (``unauthenticated``, ``forged``).
REFUSAL_KINDS = ("unauthenticated", "forged", "future", "replayed", "out_of_order", "invalid")
#: How many booked samples per input the book remembers by (stamp, sequence) to know a replay of one.
REPLAY_WINDOW = 256

__all__ = [
    "DispatchInputError",
    "InputBook",
    "InputLinkState",
    "Measurement",
    "OpfInputs",
    "inverter_input_name",
    "meter_input_name",
]


class InputLinkState(enum.IntEnum):
    """The telemetry link of one input as the dispatcher sees it; values equal ``DispatcherStatus.LINK_*``."""

    OK = 0        # a sample younger than the staleness limit
    STALE = 1     # no sample younger than the staleness limit (or none at all)
    LOST = 2      # the node reported a missed QoS deadline or a writer no longer alive (until the next sample)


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
    """One telemetry sample with the time it was measured.

    :ivar p_mw: real power (plant: generator convention; load: load convention).
    :ivar q_mvar: reactive power; NaN when a plant's telemetry did not give it.
    :ivar stamp_s: measurement time.
    :ivar v_pu: a plant's PCC voltage; NaN when not given (and for loads).
    :ivar control_mode: a plant's reported ``InverterTelemetry.MODE_*``; None when not given (and for loads).
    """

    p_mw: float
    q_mvar: float
    stamp_s: float
    v_pu: float = math.nan
    control_mode: int | None = None


class InputBook:
    """The newest measurement of each plant and monitored load, as SCADA telemetry delivers them.

    :param plant_buses: buses of the PV plants whose real power is monitored.
    :param load_buses: buses of the monitored loads.

    A sample with a non-finite value or stamp (or a control mode that is not a non-negative integer, or a
    reported ``s_rating_mva`` that is not a finite number > 0) is refused (not stored); the refusal is
    remembered until :meth:`take_rejections` collects it, so that the next dispatch can raise the bad-input
    alarm. A sample older than the one stored (stamp going backwards: reordered delivery or a replay) is refused,
    and so is one stamped more than :data:`FUTURE_TOLERANCE_S` after the ``now_s`` given with it. Every refusal
    is counted per input and kind (:meth:`refusals`), also those of a tag verifier (:meth:`refuse`). A sample given
    with its ``sequence`` that has the stamp and sequence of one of the last :data:`REPLAY_WINDOW` booked is a
    copy of it (``replayed``), which a reordered delivery never is. A link marked
    lost (:meth:`set_link_lost`) is cleared by the next sample on it that is neither older than the stored one
    nor from the future, stored or not (a sample with a bad value still proves the link); a sample refused by the
    verifier never reaches the book. A writer marked gone (:meth:`set_writer_gone`: no writer of the input
    alive, e.g. its process died) is also lost; the next booked sample clears both marks. ``skew_s`` widens the
    future check by the clock skew the run allows (:func:`pvq_nodes.core.command_gate.clock_skew_s`).
    """

    def __init__(self, plant_buses: Iterable[int], load_buses: Iterable[int], skew_s: float = 0.0) -> None:
        self.skew_s = float(skew_s)
        self._inverters: dict[int, Measurement | None] = {int(b): None for b in plant_buses}
        self._meters: dict[int, Measurement | None] = {int(b): None for b in load_buses}
        self._rejections: dict[str, str] = {}
        self._lost: set[str] = set()
        self._gone: set[str] = set()
        self._refusals: dict[str, dict[str, int]] = {}
        self._booked: dict[str, collections.deque[tuple[float, int]]] = {}
        self._booked_keys: dict[str, set[tuple[float, int]]] = {}

    @property
    def plant_buses(self) -> tuple[int, ...]:
        return tuple(self._inverters)

    @property
    def load_buses(self) -> tuple[int, ...]:
        return tuple(self._meters)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Every input's name: the plants' ``inverter/bus<N>``, then the loads' ``meter/bus<N>``."""
        return (tuple(inverter_input_name(b) for b in self._inverters)
                + tuple(meter_input_name(b) for b in self._meters))

    def record_inverter(self, bus: int, p_mw: float, stamp_s: float, *, q_mvar: float | None = None,
                        v_pu: float | None = None, control_mode: int | None = None,
                        s_rating_mva: float | None = None, now_s: float | None = None,
                        sequence: int | None = None) -> bool:
        """Store a plant's telemetry taken at ``stamp_s``: real power (MW, generator convention) and, when
        given, its reactive power (Mvar), PCC voltage (pu) and control mode (``InverterTelemetry.MODE_*``).

        ``s_rating_mva``, when given, is the rating the plant reports; it is only checked (a rating that is
        negative, zero, NaN or infinite marks the whole sample as corrupt), the OPF keeps the configured one.

        :returns: True if stored; False if refused (non-finite, bad mode, bad rating, from the future after
            ``now_s``, a copy of a booked sample by ``sequence``) or older than the stored sample.
        :raises DispatchInputError: ``bus`` is not a monitored plant.
        """
        if int(bus) not in self._inverters:
            raise DispatchInputError(f"no monitored plant at bus {bus} (plants: {list(self._inverters)})")
        name = inverter_input_name(bus)
        if self._replayed(name, stamp_s, sequence):
            return False
        if not self._fresh(name, self._inverters[int(bus)], stamp_s, now_s):
            return False
        self._lost.discard(name)
        self._gone.discard(name)
        values = {"p_mw": p_mw, "stamp_s": stamp_s}
        if q_mvar is not None:
            values["q_mvar"] = q_mvar
        if v_pu is not None:
            values["v_pu"] = v_pu
        if s_rating_mva is not None:
            values["s_rating_mva"] = s_rating_mva
        if not self._all_finite(name, values):
            return False
        if s_rating_mva is not None and not float(s_rating_mva) > 0.0:
            self._invalid(name, f"{name} s_rating_mva = {s_rating_mva!r} refused (a rating must be a finite "
                                f"number > 0)")
            return False
        if control_mode is not None and (isinstance(control_mode, bool) or not isinstance(control_mode, int)
                                         or control_mode < 0):
            self._invalid(name, f"{name} control_mode = {control_mode!r} refused (not a mode number)")
            return False
        sample = Measurement(float(p_mw), math.nan if q_mvar is None else float(q_mvar), float(stamp_s),
                             math.nan if v_pu is None else float(v_pu), control_mode)
        self._inverters[int(bus)] = sample
        self._remember(name, stamp_s, sequence)
        return True

    def record_meter(self, bus: int, p_mw: float, q_mvar: float, stamp_s: float, *,
                     now_s: float | None = None, sequence: int | None = None) -> bool:
        """Store a monitored load's measured P and Q (MW, Mvar, load convention) taken at ``stamp_s``.

        :returns: True if stored; False if refused (non-finite, from the future after ``now_s``) or older
            than the stored sample.
        :raises DispatchInputError: ``bus`` is not a monitored load.
        """
        if int(bus) not in self._meters:
            raise DispatchInputError(f"no monitored load at bus {bus} (monitored: {list(self._meters)})")
        name = meter_input_name(bus)
        if self._replayed(name, stamp_s, sequence):
            return False
        if not self._fresh(name, self._meters[int(bus)], stamp_s, now_s):
            return False
        self._lost.discard(name)
        self._gone.discard(name)
        if not self._all_finite(name, {"p_mw": p_mw, "q_mvar": q_mvar, "stamp_s": stamp_s}):
            return False
        self._meters[int(bus)] = Measurement(float(p_mw), float(q_mvar), float(stamp_s))
        self._remember(name, stamp_s, sequence)
        return True

    def _replayed(self, name: str, stamp_s: float, sequence: int | None) -> bool:
        """True (counted) when ``(stamp_s, sequence)`` is that of a sample booked before."""
        if sequence is None or (float(stamp_s), int(sequence)) not in self._booked_keys.get(name, ()):
            return False
        self._rejections[name] = (f"{name} sample stamped {float(stamp_s):.6g} s, sequence {int(sequence)} refused: "
                                  f"replayed (a copy of a sample booked before)")
        self._count(name, "replayed")
        return True

    def _remember(self, name: str, stamp_s: float, sequence: int | None) -> None:
        if sequence is None:
            return
        keys = self._booked_keys.setdefault(name, set())
        window = self._booked.setdefault(name, collections.deque())
        key = (float(stamp_s), int(sequence))
        keys.add(key)
        window.append(key)
        if len(window) > REPLAY_WINDOW:
            keys.discard(window.popleft())

    def refuse(self, name: str, reason: str) -> bool:
        """Count a sample of input ``name`` that was refused before it reached the book (a tag that does not
        verify: ``reason`` is the verifier's, its kind the word before the colon). Never clears a lost link.

        :returns: True the first time this input has a refusal of this kind.
        :raises DispatchInputError: ``name`` is not an input of this book.
        """
        if name not in self.input_names:
            raise DispatchInputError(f"no input named {name!r} (inputs: {', '.join(self.input_names)})")
        self._rejections[name] = f"{name} sample refused: {reason}"
        return self._count(name, reason.split(":", 1)[0].strip() or "invalid")

    def refusals(self) -> dict[str, dict[str, int]]:
        """Refused samples so far, by input and kind (:data:`REFUSAL_KINDS`); inputs without any are left out."""
        return {name: dict(kinds) for name, kinds in self._refusals.items()}

    def _count(self, name: str, kind: str) -> bool:
        kinds = self._refusals.setdefault(name, {})
        kinds[kind] = kinds.get(kind, 0) + 1
        return kinds[kind] == 1

    def _invalid(self, name: str, text: str) -> None:
        self._rejections[name] = text
        self._count(name, "invalid")

    def set_link_lost(self, name: str, lost: bool = True) -> bool:
        """Mark the telemetry link of input ``name`` (``inverter/bus<N>``, ``meter/bus<N>``) lost, or not.

        :returns: True if this changed the mark.
        :raises DispatchInputError: ``name`` is not an input of this book.
        """
        return self._set_mark(self._lost, name, lost)

    def link_lost(self, name: str) -> bool:
        """Whether the link of input ``name`` is marked lost."""
        return name in self._lost

    def set_writer_gone(self, name: str, gone: bool = True) -> bool:
        """Mark input ``name`` as having no writer alive (its device's process died, or a partition cut its
        host off: the two look alike from here), or not. Marking it gone also marks its link lost; clearing
        the mark leaves the link mark alone (the next sample clears that).

        :returns: True if this changed the gone mark.
        :raises DispatchInputError: ``name`` is not an input of this book.
        """
        changed = self._set_mark(self._gone, name, gone)
        if gone:
            self._lost.add(name)
        return changed

    def writer_gone(self, name: str) -> bool:
        """Whether input ``name`` is marked as having no writer alive."""
        return name in self._gone

    def _set_mark(self, marks: set[str], name: str, on: bool) -> bool:
        """Put input ``name`` into ``marks`` (or take it out); whether that changed them."""
        if name not in self.input_names:
            raise DispatchInputError(f"no input named {name!r} (inputs: {', '.join(self.input_names)})")
        changed = (name in marks) != bool(on)
        if on:
            marks.add(name)
        else:
            marks.discard(name)
        return changed

    def _all_finite(self, name: str, values: Mapping[str, object]) -> bool:
        for field, value in values.items():
            try:
                finite = math.isfinite(float(value))  # type: ignore[arg-type]
            except (TypeError, ValueError):
                finite = False
            if not finite:
                self._invalid(name, f"{name} {field} = {value!r} refused (not a finite number)")
                return False
        return True

    def _fresh(self, name: str, previous: Measurement | None, stamp_s: float, now_s: float | None) -> bool:
        """False (counted) for a stamp from the future or older than the stored sample's: such a sample proves
        nothing about the link (it may be a replay) and is not stored. A stamp that is no number passes here
        (the finite check refuses it)."""
        try:
            stamp = float(stamp_s)
        except (TypeError, ValueError):
            return True
        if now_s is not None and stamp > float(now_s) + FUTURE_TOLERANCE_S + self.skew_s:
            self._rejections[name] = (f"{name} sample stamped {stamp:.6g} s refused: from the future "
                                      f"(now {float(now_s):.6g} s)")
            self._count(name, "future")
            return False
        limit_s = None if now_s is None else float(now_s) + FUTURE_TOLERANCE_S + self.skew_s
        ahead_of_clock = limit_s is not None and previous is not None and previous.stamp_s > limit_s
        if previous is not None and stamp < previous.stamp_s and not ahead_of_clock:
            self._count(name, "out_of_order")
            return False
        return True       # (a stored sample from the future, booked before the clock, holds nothing back)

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
    :ivar loads: ``(p_mw, q_mvar)`` used for every monitored load (measured, or the case file's when
        missing or stale).
    :ivar load_age_s: age of each monitored load input (``-1``: none received).
    :ivar missing: names of the inputs never received, e.g. ``("inverter/bus5", "meter/bus4")``.
    :ivar rejected: refused samples since the previous dispatch, one line each.
    :ivar notes: adjustments made to the inputs (clipping, a plant reporting a fallback mode), one line each.
    :ivar available: every plant: False = the OPF keeps its Q at ``q_fixed_mvar`` (stale input, or it
        reports a fallback mode).
    :ivar q_fixed_mvar: the Q an unavailable plant is assumed to hold, by bus (unavailable plants only).
    :ivar unavailable: names of the inputs older than the staleness limit, in input order.
    :ivar unavailable_details: one line per stale input: its age and what the OPF assumed instead.
    :ivar inverter_link_state: link state of every plant's telemetry.
    :ivar load_link_state: link state of every monitored load's telemetry.
    :ivar estimate_id: the state estimate whose loads were used (every load bus then in ``loads``); 0 = none.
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
    available: Mapping[int, bool]
    q_fixed_mvar: Mapping[int, float]
    unavailable: tuple[str, ...]
    unavailable_details: tuple[str, ...]
    inverter_link_state: Mapping[int, InputLinkState]
    load_link_state: Mapping[int, InputLinkState]
    estimate_id: int = 0
