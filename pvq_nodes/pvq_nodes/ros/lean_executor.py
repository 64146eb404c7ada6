"""The executor of pvq's node processes: :class:`LeanExecutor`, rclpy's single-threaded executor with its wait set
planned once per change of entities instead of rebuilt on every wake-up, and :func:`make_executor`.

Ready callbacks are called the way rclpy calls them; whatever involves futures (a node with a client, tasks)
runs through rclpy's own ``spin_once``. Services and discovery QoS events are waited on at most every
:data:`SLOW_PERIOD_S`. A node's ``wake_gap_s`` spaces the wake-ups, each of which then takes every queued message.
``PVQ_EXECUTOR`` (:data:`EXECUTOR_CHOICES`) selects rclpy's executors instead. Its
private rclpy access is all in :mod:`pvq_nodes.ros.rclpy_private`; the design is in docs/rclpy.md.
"""

from __future__ import annotations

import inspect
import os
import threading
import time
from typing import Any, Callable, Mapping

from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.timer import Timer, TimerInfo
from rclpy.utilities import timeout_sec_to_nsec
from rclpy.waitable import NumberOfEntities

from pvq_nodes.ros import rclpy_private as private

EXECUTOR_ENV = "PVQ_EXECUTOR"
#: ``lean``: :class:`LeanExecutor`; ``rclpy``: rclpy's SingleThreadedExecutor; ``events``: rclpy's experimental
#: EventsExecutor (C++), the peers the scale benchmark measures it against.
EXECUTOR_CHOICES = ("lean", "rclpy", "events")


def executor_choice(environ: Mapping[str, str] | None = None) -> str:
    """``PVQ_EXECUTOR`` (``lean`` when unset or empty).

    :raises ValueError: a value not in :data:`EXECUTOR_CHOICES`."""
    value = (os.environ if environ is None else environ).get(EXECUTOR_ENV, "").strip().lower() or "lean"
    if value not in EXECUTOR_CHOICES:
        raise ValueError(f"{EXECUTOR_ENV} must be one of {', '.join(EXECUTOR_CHOICES)}, got {value!r}")
    return value


def make_executor(environ: Mapping[str, str] | None = None) -> Executor:
    """The executor of a pvq node process: :class:`LeanExecutor`, or the one ``PVQ_EXECUTOR`` names."""
    choice = executor_choice(environ)
    if choice == "rclpy":
        return SingleThreadedExecutor()
    if choice == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return LeanExecutor()


#: A subscription with this attribute set true is drained at every wake-up, before the timers run (up to
#: WAKE_GAP_TAKES messages): a topic that many writers share, such as the physics plane's injections, whose
#: samples of one instant must all be taken before the timer that uses them (the feeder's solve) fires.
DRAIN_EACH_WAKE = "drain_each_wake"


#: Services and the QoS events of discovery (incompatible QoS or type, matched) are put in the wait set at most
#: this often (wall time); a wait without them is cut to end by then, so they are served within this time (plus
#: the callback running then). Everything else -- messages, timers, deadline and liveliness events -- is in
#: every wait.
SLOW_PERIOD_S = 0.1
#: the most messages one subscription's callback is given per wake-up of an executor with a wake gap
WAKE_GAP_TAKES = 1000
_SLOW_EVENT_WORDS = ("INCOMPATIBLE", "MATCHED")

#: The SIGINT guard conditions of executors shut down in this process, kept for the life of the process: rclpy's
#: deferred signal-handling thread walks its list of registered guard conditions without a lock, so one
#: unregistered and destroyed while that thread is still on its way to it (a SIGINT or SIGTERM arrives, the main
#: thread stops, shuts the executor down) is a freed list or a freed guard condition under the thread: a general
#: protection fault in ``rcl_trigger_guard_condition``, seen as recorders ending by SIGSEGV after a clean run.
#: Left registered, a late trigger only wakes a wait set nobody waits on.
_KEPT_SIGINT_GUARDS: list[Any] = []


def _is_slow(waitable: Any) -> bool:
    """A QoS event handler of discovery (see :data:`SLOW_PERIOD_S`); anything else is not slow."""
    event_type = getattr(waitable, "event_type", None)
    name = getattr(event_type, "name", "")
    return isinstance(name, str) and any(word in name for word in _SLOW_EVENT_WORDS)


def _timer_info_parameter(callback: Callable[..., Any]) -> str | None:
    """The first parameter of ``callback`` annotated :class:`TimerInfo` (rclpy passes the info by that name; as
    rclpy, an annotation only counts as the class itself, not as the string of a postponed annotation)."""
    try:
        parameters = inspect.signature(callback).parameters.values()
    except (TypeError, ValueError):
        return None
    for parameter in parameters:
        if parameter.annotation == TimerInfo:
            return parameter.name
    return None


class _Plan:
    """What one wait set holds: the entities, their handles (held in use) and the ready-handle maps."""

    def __init__(self, executor: "LeanExecutor", nodes: list[Node], context: Context) -> None:
        may_run = executor.can_execute
        self.subscriptions: dict[int, Subscription] = {}
        self.timers: dict[int, Timer] = {}
        self.services: dict[int, Any] = {}
        self.guards: dict[int, Any] = {}
        self.waitables: list[Any] = []          # waited on in every wait
        self.slow_waitables: list[Any] = []     # with the services, at most every SLOW_PERIOD_S
        self.has_clients = False
        self._held: list[Any] = []
        counts = NumberOfEntities()
        try:
            for node in nodes:
                if any(True for _ in node.clients):
                    self.has_clients = True
                for entities, by_pointer in ((node.subscriptions, self.subscriptions), (node.timers, self.timers),
                                             (node.services, self.services), (node.guards, self.guards)):
                    for entity in entities:
                        if may_run(entity) and self._hold(entity.handle):
                            by_pointer[private.pointer(entity)] = entity
                for waitable in node.waitables:
                    if may_run(waitable) and self._hold(waitable):
                        (self.slow_waitables if _is_slow(waitable) else self.waitables).append(waitable)
                        counts += waitable.get_num_entities()
            self.own_guards = private.executor_guard_conditions(executor)
            for gc in self.own_guards:
                self._hold(gc.handle)
            if not self._hold(context.handle):
                raise ExternalShutdownException()
            self.wait_set = private.new_wait_set(
                subscriptions=counts.num_subscriptions + len(self.subscriptions),
                guard_conditions=counts.num_guard_conditions + len(self.guards) + len(self.own_guards),
                timers=counts.num_timers + len(self.timers), clients=counts.num_clients,
                services=counts.num_services + len(self.services), events=counts.num_events, context=context)
        except BaseException:
            self.release()
            raise
        self._timer_parameter: dict[int, tuple[Callable[..., Any], str | None]] = {}

    def _hold(self, handle: Any) -> bool:
        """Mark ``handle`` in use until :meth:`release` (False: it is destroyed already)."""
        if not private.hold(handle):
            return False
        self._held.append(handle)
        return True

    def release(self) -> None:
        """Let every held handle go (a destroy requested meanwhile completes now)."""
        held, self._held = self._held, []
        for handle in reversed(held):
            private.let_go(handle)

    @property
    def has_slow(self) -> bool:
        return bool(self.services or self.slow_waitables)

    def fill(self, slow: bool) -> None:
        """Put the entities in the wait set: all of them, or (``slow`` False) all but the slow ones."""
        wait_set = self.wait_set
        private.fill_wait_set(wait_set, subscriptions=self.subscriptions.values(),
                              services=self.services.values() if slow else (), timers=self.timers.values(),
                              guard_conditions=(*self.guards.values(), *self.own_guards))
        if slow:
            for waitable in self.slow_waitables:
                waitable.add_to_wait_set(wait_set)
        for waitable in self.waitables:
            waitable.add_to_wait_set(wait_set)

    def timer_parameter(self, tmr: Timer, callback: Callable[..., Any]) -> str | None:
        """:func:`_timer_info_parameter` of the timer's callback, looked up again only when it changes."""
        key = id(tmr)
        cached = self._timer_parameter.get(key)
        if cached is None or cached[0] is not callback:
            cached = (callback, _timer_info_parameter(callback))
            self._timer_parameter[key] = cached
        return cached[1]


class LeanExecutor(SingleThreadedExecutor):
    """rclpy's single-threaded executor with a wait set planned once per change of entities (docs/rclpy.md)."""

    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__(context=context)
        self._plan: _Plan | None = None
        self._replan = True
        self._next_slow_s = 0.0
        self._spin_lock = threading.Lock()          # held by the thread in spin_once
        #: wall time at least between two wake-ups (s; 0: none), the largest ``wake_gap_s`` of its nodes: a
        #: node with hundreds of readers whose lag does not matter lets messages gather, instead of filling and
        #: waiting on a wait set of every entity for each message
        self.wake_gap_s = 0.0
        self._woke_s = 0.0

    # ----- keeping the plan current ----------------------------------------------------------------
    def wake(self) -> None:
        """rclpy calls this when a node creates or destroys an entity: plan again before the next wait."""
        self._replan = True
        super().wake()

    def add_node(self, node: Node) -> bool:
        added = super().add_node(node)
        self._replan = True
        self.wake_gap_s = max(self.wake_gap_s, float(getattr(node, "wake_gap_s", 0.0)))
        return added

    def remove_node(self, node: Node) -> None:
        super().remove_node(node)
        self._replan = True

    def _drop_plan(self) -> None:
        plan, self._plan = self._plan, None
        if plan is not None:
            plan.release()

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop; let go of every handle held, now if no thread is in :meth:`spin_once`, else that thread does as
        it returns (a handle let go while another thread waits on it could be destroyed under that wait)."""
        sigint_gc = private.take_sigint_guard_condition(self)   # so rclpy's shutdown does not destroy it
        if sigint_gc is not None:
            _KEPT_SIGINT_GUARDS.append(sigint_gc)
        stopped = super().shutdown(timeout_sec)      # the guards' destroy waits for the plan to let them go
        if self._spin_lock.acquire(blocking=False):
            try:
                self._drop_plan()
            finally:
                self._spin_lock.release()
        return stopped

    def create_task(self, callback: Any, *args: Any, **kwargs: Any) -> Any:
        task = super().create_task(callback, *args, **kwargs)
        self._replan = True
        return task

    # ----- spinning --------------------------------------------------------------------------------
    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait until something is ready (at most ``timeout_sec``; None = no limit) and run what is ready."""
        with self._spin_lock:
            try:
                self._spin_once_lean(timeout_sec)
            finally:
                if private.executor_is_shutdown(self):
                    self._drop_plan()

    def _spin_once_lean(self, timeout_sec: float | None) -> None:
        if private.executor_is_shutdown(self):
            return
        if self._replan or self._plan is None:
            self._drop_plan()
            self._replan = False
            self._plan = _Plan(self, self.get_nodes(), self.context)
        plan = self._plan
        if private.executor_has_tasks(self) or plan.has_clients:
            self._drop_plan()          # rclpy's own wait holds the handles itself
            self._replan = True
            super().spin_once(timeout_sec)
            return
        now_s = time.monotonic()
        if self.wake_gap_s > 0.0 and now_s < self._woke_s + self.wake_gap_s:
            time.sleep(self._woke_s + self.wake_gap_s - now_s)
            now_s = time.monotonic()
        slow = now_s >= self._next_slow_s
        if slow:
            self._next_slow_s = now_s + SLOW_PERIOD_S
        plan.fill(slow)
        timeout_ns = timeout_sec_to_nsec(timeout_sec)
        if not slow and plan.has_slow:             # end the wait in time for the next wait with everything
            until_slow_ns = max(0, int((self._next_slow_s - now_s) * 1e9))
            timeout_ns = until_slow_ns if timeout_ns < 0 else min(timeout_ns, until_slow_ns)
        private.wait(plan.wait_set, timeout_ns)
        self._woke_s = time.monotonic()
        if private.executor_is_shutdown(self):
            return
        if not self.context.ok():
            raise ExternalShutdownException()
        self._run_ready(plan, slow)

    def _run_ready(self, plan: _Plan, slow: bool) -> None:
        wait_set = plan.wait_set
        guards_ready = private.ready_pointers(wait_set, private.GUARD_CONDITION)
        subs_ready = private.ready_pointers(wait_set, private.SUBSCRIPTION)
        services_ready = private.ready_pointers(wait_set, private.SERVICE)
        # what a callback destroys or creates is planned for the next wait; the rest of this one still runs
        # against this plan, whose handles stay valid while it holds them
        for waitable in (plan.waitables + plan.slow_waitables) if slow else plan.waitables:
            if waitable.is_ready(wait_set):
                self._finish(waitable.execute(waitable.take_data()))
        for pointer in guards_ready:
            gc = plan.guards.get(pointer)
            if gc is not None and gc.callback is not None:
                self._finish(gc.callback())
        for pointer in subs_ready:
            sub = plan.subscriptions.get(pointer)
            if sub is not None:
                # with a wake gap, more than one message may have come since the last wake-up: take them all
                # (at most a reader queue's worth), or a topic faster than the gap would fill its queue; so too
                # for a reader marked drain_each_wake (many writers' samples, all due before the timers run)
                drain = self.wake_gap_s > 0.0 or getattr(sub, DRAIN_EACH_WAKE, False)
                for _ in range(WAKE_GAP_TAKES if drain else 1):
                    if not self._run_subscription(sub):
                        break
        # Every timer is asked whether it is due, not only those the wait found due: a /clock message taken
        # just now makes the sim-time timers due, and they run in this wake-up instead of the next one.
        for tmr in plan.timers.values():
            self._run_timer(plan, tmr)
        for pointer in services_ready:
            srv = plan.services.get(pointer)
            if srv is not None:
                self._run_service(srv)

    def _run_timer(self, plan: _Plan, tmr: Timer) -> None:
        info = private.call_timer(tmr)
        if info is None:
            return
        callback = tmr.callback
        if callback is None:
            return
        name = plan.timer_parameter(tmr, callback)
        if name is None:
            self._finish(callback())
        else:
            self._finish(callback(**{name: TimerInfo(expected_call_time=info["expected_call_time"],
                                                     actual_call_time=info["actual_call_time"],
                                                     clock_type=tmr.clock.clock_type)}))

    def _run_subscription(self, sub: Subscription) -> bool:
        """Take one message of ``sub`` and call its callback; False when there was none."""
        taken = private.take_message(sub)
        if taken is None:
            return False
        if private.takes_message_info(sub):
            self._finish(sub.callback(*taken))
        else:
            self._finish(sub.callback(taken[0]))
        return True

    def _run_service(self, srv: Any) -> None:
        request, header = private.take_request(srv)
        if header is None:
            return
        response = srv.callback(request, srv.srv_type.Response())
        if inspect.iscoroutine(response):
            raise TypeError(f"service {srv.srv_name}: a coroutine callback needs rclpy's executor "
                            f"({EXECUTOR_ENV}=rclpy)")
        srv.send_response(response, header)

    def _finish(self, result: Any) -> None:
        """Run a coroutine a callback returned until it first waits; the rest becomes a task (rclpy's)."""
        if not inspect.iscoroutine(result):
            return
        try:
            result.send(None)
        except StopIteration:
            return
        self.create_task(result)
