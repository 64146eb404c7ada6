"""Process faults of a run: ``faults.events`` as kill and restart actions at sim time, and how deaths are judged.

:class:`EventSchedule` (pure: sim time is passed in) turns the events into actions; :class:`ProcessFaults`
executes them on a :class:`~.supervisor.Supervisor` and tells scheduled, tolerated and fatal deaths apart.
"""

from __future__ import annotations

import math
import signal
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Sequence

from pvq_nodes.core.fault_events import KILL_SIGNALS

from .supervisor import ProcessDied, Supervisor, SupervisorError, describe_returncode

__all__ = [
    "EVENT_SIGNALS",
    "EventSchedule",
    "EventScheduleError",
    "ProcessFaults",
    "ScheduledAction",
    "TIME_SLACK_S",
]

#: Signals a scheduled process event may send (``faults.events[].signal``), by name without ``SIG``.
EVENT_SIGNALS = KILL_SIGNALS

#: Sim-time slack when comparing an action's time with the clock (sums such as 0.9 + 0.3 are not exact).
TIME_SLACK_S = 1e-9


class EventScheduleError(ValueError):
    """A process event that cannot be executed (bad field, unknown node, overlapping with another event)."""


@dataclass(frozen=True)
class ScheduledAction:
    """What to do at sim time ``at_s``: ``kind`` ``"kill"`` (send ``signal`` to ``node``) or ``"restart"`` it.

    ``event_index`` is the index of the process event (``faults.events[i]``) the action belongs to.
    """

    at_s: float
    kind: str
    node: str
    signal: str
    event_index: int

    @property
    def signum(self) -> int:
        return int(signal.Signals["SIG" + self.signal])


class EventSchedule:
    """The process events of a run as kill and restart actions in sim-time order. Pure: time is passed in.

    Each event (anything with ``at_s``, ``node``, ``signal`` and ``restart_after_s``, such as
    :class:`pvq_nodes.core.fault_events.ProcessEvent`) becomes a kill at ``at_s`` and, with
    ``restart_after_s``, a restart at ``at_s + restart_after_s``. :meth:`due` hands out every action whose
    time has come, each once, in time order (a restart before a kill at the same time); a restart whose
    kill found nothing to kill is dropped with :meth:`cancel_restart`.

    :param nodes: the node names of the run (``None``: not checked).
    :param protected: nodes that may not be killed (the run cannot go on without them), with the reason.
    :raises EventScheduleError: a bad signal or time, an unknown or protected node, or two events of one
        node that overlap (a kill while it is still down from an earlier one); the message names
        ``faults.events[i]``.
    """

    def __init__(self, events: Sequence[object], *, nodes: Iterable[str] | None = None,
                 protected: Mapping[str, str] | None = None) -> None:
        known = None if nodes is None else list(nodes)
        protected = dict(protected or {})
        self.events = tuple(events)
        actions: list[ScheduledAction] = []
        for index, event in enumerate(self.events):
            where = f"faults.events[{index}]"
            node = str(getattr(event, "node", ""))
            sig = str(getattr(event, "signal", "KILL")).upper().removeprefix("SIG")
            at_s = _event_time(getattr(event, "at_s", None), f"{where}.at_s")
            after = getattr(event, "restart_after_s", None)
            if known is not None and node not in known:
                raise EventScheduleError(f"{where}.node: no node {node!r} in this run; nodes: {', '.join(known)}")
            if node in protected:
                raise EventScheduleError(f"{where}.node: {node} cannot be killed: {protected[node]}")
            if sig not in EVENT_SIGNALS:
                raise EventScheduleError(f"{where}.signal: must be one of {', '.join(EVENT_SIGNALS)}, got {sig!r}")
            actions.append(ScheduledAction(at_s, "kill", node, sig, index))
            if after is not None:
                after_s = _event_time(after, f"{where}.restart_after_s")
                if after_s <= 0:
                    raise EventScheduleError(f"{where}.restart_after_s: must be > 0, got {after_s:g}")
                actions.append(ScheduledAction(round(at_s + after_s, 9), "restart", node, sig, index))
        self._check_overlaps(actions)
        self._pending = sorted(actions, key=lambda a: (a.at_s, a.kind != "restart", a.event_index))

    @staticmethod
    def _check_overlaps(actions: Sequence[ScheduledAction]) -> None:
        """Per node: each kill after the restart of the one before (and none after a kill without restart)."""
        by_node: dict[str, list[ScheduledAction]] = {}
        for action in actions:
            by_node.setdefault(action.node, []).append(action)
        for node, node_actions in by_node.items():
            kills = sorted((a for a in node_actions if a.kind == "kill"), key=lambda a: (a.at_s, a.event_index))
            restarts = {a.event_index: a for a in node_actions if a.kind == "restart"}
            for earlier, later in zip(kills, kills[1:]):
                up_again = restarts.get(earlier.event_index)
                if up_again is None:
                    raise EventScheduleError(
                        f"faults.events[{later.event_index}]: {node} is killed at {earlier.at_s:g} s by "
                        f"faults.events[{earlier.event_index}] and not restarted, so it cannot be killed at "
                        f"{later.at_s:g} s")
                if later.at_s <= up_again.at_s + TIME_SLACK_S:
                    raise EventScheduleError(
                        f"faults.events[{later.event_index}].at_s: {node} is down from {earlier.at_s:g} s to "
                        f"{up_again.at_s:g} s (faults.events[{earlier.event_index}]); a kill at {later.at_s:g} s "
                        f"must come after its restart")

    def due(self, now_s: float) -> list[ScheduledAction]:
        """The actions with ``at_s <= now_s`` not handed out before, in the order to execute them."""
        if now_s is None or not math.isfinite(now_s):
            return []
        count = 0
        while count < len(self._pending) and self._pending[count].at_s <= now_s + TIME_SLACK_S:
            count += 1
        ready, self._pending = self._pending[:count], self._pending[count:]
        return ready

    def cancel_restart(self, event_index: int) -> bool:
        """Drop the pending restart of event ``event_index``; ``True`` if there was one."""
        before = len(self._pending)
        self._pending = [a for a in self._pending if not (a.kind == "restart" and a.event_index == event_index)]
        return len(self._pending) < before

    @property
    def pending(self) -> list[ScheduledAction]:
        """Actions not handed out yet, in time order."""
        return list(self._pending)

    @property
    def next_at_s(self) -> float | None:
        """Time of the next action, ``None`` when none is left."""
        return self._pending[0].at_s if self._pending else None


def _event_time(value: object, where: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise EventScheduleError(f"{where}: must be a number of sim seconds, got {value!r}") from None
    if not math.isfinite(number) or number < 0:
        raise EventScheduleError(f"{where}: must be a finite time >= 0, got {value!r}")
    return number


class ProcessFaults:
    """Executes an :class:`EventSchedule` on a :class:`Supervisor` and watches for deaths during a run.

    Call :meth:`step` often with the current sim time: it sends the signals and restarts that are due and
    looks at every process that has ended since. A death is

    * *scheduled* when the process had been sent its event's signal (or was being stopped): recorded in its
      event only;
    * *tolerated* when ``tolerate(name)`` is true (a field device, the dispatcher): recorded in
      :attr:`deaths`, announced at once through ``say`` and the run goes on;
    * *fatal* otherwise: :class:`ProcessDied` is raised.

    :attr:`records` holds one JSON-ready record per event (what was done, at which sim time and wall time
    since ``t0_monotonic_s``); :meth:`finish` marks what the run's end cut short.

    :param ignore: processes whose end is the caller's business (the scenario clock).
    """

    def __init__(self, supervisor: Supervisor, schedule: EventSchedule, *, tolerate: Callable[[str], bool],
                 say: Callable[[str], None] = lambda _text: None, ignore: Iterable[str] = (),
                 t0_monotonic_s: float | None = None) -> None:
        self._supervisor = supervisor
        self._schedule = schedule
        self._tolerate = tolerate
        self._say = say
        self._ignore = set(ignore)
        self._t0 = time.monotonic() if t0_monotonic_s is None else t0_monotonic_s
        self.records: list[dict[str, object]] = [
            {"node": str(e.node), "signal": str(getattr(e, "signal", "KILL")).upper().removeprefix("SIG"),
             "at_s": float(e.at_s),
             "restart_after_s": None if getattr(e, "restart_after_s", None) is None else float(e.restart_after_s),
             "status": "not reached", "executed_at_s": None, "wall_s": None, "pid": None, "ended": None,
             "exit_code": None, "ended_at_s": None, "restarted_at_s": None, "restart_wall_s": None,
             "new_pid": None}
            for e in schedule.events]
        self.deaths: list[dict[str, object]] = []

    def _wall_s(self) -> float:
        return round(time.monotonic() - self._t0, 3)

    def step(self, now_s: float | None) -> None:
        """Execute the actions due at ``now_s`` (sim seconds; ``None``: time not known yet), then look at deaths.

        :raises ProcessDied: a process whose death the run cannot survive has ended.
        """
        if now_s is not None:
            for action in self._schedule.due(now_s):
                self._execute(action, now_s)
        self.check_deaths(now_s)

    def _execute(self, action: ScheduledAction, now_s: float) -> None:
        record = self.records[action.event_index]
        proc = self._supervisor.process(action.node)
        if action.kind == "kill":
            # a death not seen yet is classified first, so that a crash is not taken for the scheduled kill
            self.check_deaths(now_s)
            record.update(executed_at_s=round(now_s, 6), wall_s=self._wall_s(), pid=proc.pid)
            if self._supervisor.signal_process(action.node, action.signum):
                record["status"] = "down" if record["restart_after_s"] is None else "restart not reached"
                self._supervisor.append_to_log(
                    action.node, f"---- pvq run: SIG{action.signal} sent to pid {proc.pid} at t = {now_s:.3f} s "
                                 f"sim (faults.events[{action.event_index}]) ----")
            else:
                record["status"] = f"skipped: {action.node} had already ended ({describe_returncode(proc.returncode)})"
                self._schedule.cancel_restart(action.event_index)
            return
        if str(record["status"]).startswith("skipped"):  # handed out together with its kill, which found nothing
            return
        marker = (f"---- pvq run: restarted at t = {now_s:.3f} s sim after SIG{action.signal} at "
                  f"{record['at_s']:g} s (faults.events[{action.event_index}]) ----")
        self.check_deaths(now_s)
        try:
            new = self._supervisor.restart(action.node, marker=marker)
        except SupervisorError as exc:
            record["status"] = f"restart failed: {exc}"
            self._say(f"pvq run: {exc}")
            return
        self.check_deaths(now_s)  # the old instance, if restart() had to kill it
        record.update(status="restarted", restarted_at_s=round(now_s, 6), restart_wall_s=self._wall_s(),
                      new_pid=new.pid)

    def check_deaths(self, now_s: float | None) -> None:
        """Classify every process that has ended since the last look (see the class docstring).

        :raises ProcessDied: a fatal death (the first one, in start order).
        """
        fatal: ProcessDied | None = None
        for proc in self._supervisor.new_deaths():
            if proc.name in self._ignore:
                proc.death_reported = False  # the caller looks at it
                continue
            code = proc.returncode
            at_s = None if now_s is None else round(now_s, 6)
            if proc.exit_expected:
                for record in self.records:
                    if record["node"] == proc.name and record["pid"] == proc.pid and record["ended"] is None:
                        record.update(ended=describe_returncode(code), exit_code=code, ended_at_s=at_s)
                continue
            died = ProcessDied(proc.name, code if code is not None else 0, proc.log_tail())
            tolerated = self._tolerate(proc.name)
            self.deaths.append({"node": proc.name, "pid": proc.pid, "how": describe_returncode(code),
                                "exit_code": code, "at_s": at_s, "wall_s": self._wall_s(),
                                "generation": proc.generation, "tolerated": tolerated})
            if tolerated:
                when = "" if at_s is None else f"t = {at_s:.2f} s sim; "
                self._say(f"pvq run: {died} ({when}the run goes on without it)")
            elif fatal is None:
                fatal = died
        if fatal is not None:
            raise fatal

    @property
    def tolerated_deaths(self) -> list[dict[str, object]]:
        return [d for d in self.deaths if d["tolerated"]]

    def finish(self) -> list[dict[str, object]]:
        """The records at the end of the run (``status`` says what was not reached)."""
        return [dict(record) for record in self.records]
