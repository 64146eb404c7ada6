"""The one place pvq reaches into rclpy's private API (written against rclpy 9, Kilted): for the LeanExecutor
and the dispatcher's sampled readers (:mod:`pvq_nodes.ros.sampled`).

Everything here is rclpy's implementation, not its API: the C extension's wait set and entity handles, the
private fields of :class:`rclpy.executors.Executor` and of :class:`rclpy.subscription.Subscription`. Nothing
else in pvq_nodes touches them. :func:`check_private_api` names what an rclpy upgrade took away
(tests/ros/test_rclpy_private.py calls it).
"""

from __future__ import annotations

from typing import Any, Iterable

from rclpy.exceptions import InvalidHandle, TimerCancelledError
from rclpy.executors import Executor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription

#: Kinds of :func:`ready_pointers`.
GUARD_CONDITION, SUBSCRIPTION, SERVICE = "guard_condition", "subscription", "service"


class RclpyPrivateApiError(RuntimeError):
    """rclpy no longer has a private name this module relies on."""


# ----- the Executor base class ---------------------------------------------------------------------------
def executor_is_shutdown(executor: Executor) -> bool:
    return executor._is_shutdown


def executor_has_tasks(executor: Executor) -> bool:
    """Whether the executor holds tasks (coroutines that waited, or :meth:`Executor.create_task`'s)."""
    with executor._tasks_lock:
        return bool(executor._tasks)


def executor_guard_conditions(executor: Executor) -> list[Any]:
    """The executor's own guard conditions (its wake-up guard and its SIGINT guard) that still exist."""
    return [gc for gc in (executor._guard, executor._sigint_gc) if gc is not None]


def take_sigint_guard_condition(executor: Executor) -> Any:
    """Take the executor's SIGINT guard condition away from it (None: it has none), so that its shutdown does
    not destroy it; the caller keeps it."""
    with executor._shutdown_lock:                # rclpy's lock around _sigint_gc
        gc, executor._sigint_gc = executor._sigint_gc, None
    return gc


# ----- entities ----------------------------------------------------------------------------------------------
def hold(handle: Any) -> bool:
    """Mark an entity's (or a context's) handle in use, as rclpy does for one wait (False: destroyed already)."""
    try:
        handle.__enter__()
    except InvalidHandle:
        return False
    return True


def let_go(handle: Any) -> None:
    """Undo :func:`hold` (a destroy requested meanwhile completes now)."""
    handle.__exit__(None, None, None)


def pointer(entity: Any) -> int:
    """The address of an entity's handle, as :func:`ready_pointers` names it."""
    return entity.handle.pointer


def takes_message_info(sub: Subscription) -> bool:
    """Whether the subscription's callback takes the ``MessageInfo`` too (rclpy decided when it was set)."""
    return sub._callback_type is not Subscription.CallbackType.MessageOnly


def take_message(sub: Subscription) -> tuple[Any, Any] | None:
    """``(message, message_info)`` of a subscription, None when there was none (or the handle is gone)."""
    try:
        return sub.handle.take_message(sub.msg_type, sub.raw)
    except InvalidHandle:
        return None


def take_message_now(sub: Subscription, raw: bool) -> tuple[Any, Any] | None:
    """``(message, message_info)`` taken from ``sub`` outside any executor wait (its handle held for the take),
    raw CDR bytes when ``raw``; None when there was none (or the handle is gone)."""
    handle = sub.handle
    try:
        with handle:
            return handle.take_message(sub.msg_type, raw)
    except InvalidHandle:
        return None


def take_request(srv: Any) -> tuple[Any, Any]:
    """``(request, header)`` of a service; header None: there was none (or the handle is gone)."""
    try:
        return srv.handle.service_take_request(srv.srv_type.Request)
    except InvalidHandle:
        return None, None


def call_timer(tmr: Any) -> dict[str, int] | None:
    """Start a due timer's call as rclpy does; its ``expected_call_time`` and ``actual_call_time`` (ns), None
    when it is not due, was cancelled or is gone."""
    handle = tmr.handle
    if not handle.is_timer_ready():              # rclpy's check for a timer cancelled meanwhile
        return None
    try:
        return handle.call_timer_with_info()
    except (TimerCancelledError, InvalidHandle):
        return None


# ----- the wait set ------------------------------------------------------------------------------------------
def new_wait_set(*, subscriptions: int, guard_conditions: int, timers: int, clients: int, services: int,
                 events: int, context: Any) -> Any:
    """An rcl wait set with room for that many entities of each kind."""
    return _rclpy.WaitSet(subscriptions, guard_conditions, timers, clients, services, events, context.handle)


def fill_wait_set(wait_set: Any, *, subscriptions: Iterable[Any], services: Iterable[Any], timers: Iterable[Any],
                  guard_conditions: Iterable[Any]) -> None:
    """Empty the wait set and put these entities into it (waitables add themselves: ``add_to_wait_set``)."""
    wait_set.clear_entities()
    for sub in subscriptions:
        wait_set.add_subscription(sub.handle)
    for srv in services:
        wait_set.add_service(srv.handle)
    for tmr in timers:
        wait_set.add_timer(tmr.handle)
    for gc in guard_conditions:
        wait_set.add_guard_condition(gc.handle)


def wait(wait_set: Any, timeout_ns: int) -> None:
    """Wait until an entity is ready or ``timeout_ns`` passed (negative: no limit)."""
    wait_set.wait(timeout_ns)


def ready_pointers(wait_set: Any, kind: str) -> list[int]:
    """The handle addresses (:func:`pointer`) of the entities of ``kind`` the last wait found ready."""
    return wait_set.get_ready_entities(kind)


# ----- the check -------------------------------------------------------------------------------------------
def check_private_api(executor: Executor, node: Node) -> None:
    """Raise :class:`RclpyPrivateApiError` naming every private name above that rclpy no longer has.

    ``node`` must hold a subscription, a timer and a service, and ``executor`` must not be shut down.
    """
    missing: list[str] = []

    def need(owner: Any, what: str, *names: str) -> None:
        missing.extend(f"{what}.{name}" for name in names if not hasattr(owner, name))

    need(_rclpy, "rclpy.impl.implementation_singleton.rclpy_implementation", "WaitSet")
    need(executor, "rclpy.executors.Executor", "_is_shutdown", "_tasks", "_tasks_lock", "_guard", "_sigint_gc",
         "_shutdown_lock")
    need(Subscription, "rclpy.subscription.Subscription", "CallbackType")
    need(getattr(Subscription, "CallbackType", None), "rclpy.subscription.Subscription.CallbackType",
         "MessageOnly")
    sub, tmr, srv = next(iter(node.subscriptions), None), next(iter(node.timers), None), next(iter(node.services),
                                                                                             None)
    if sub is None or tmr is None or srv is None:
        raise ValueError("check_private_api needs a node with a subscription, a timer and a service")
    need(sub, "rclpy.subscription.Subscription", "_callback_type")
    for entity, what, names in ((sub, "Subscription", ("take_message",)), (srv, "Service", ("service_take_request",)),
                                (tmr, "Timer", ("is_timer_ready", "call_timer_with_info"))):
        need(entity.handle, f"rclpy's C handle of a {what} (_rclpy.{what})", "__enter__", "__exit__", "pointer",
             *names)
    wait_set = new_wait_set(subscriptions=1, guard_conditions=0, timers=0, clients=0, services=0, events=0,
                            context=node.context) if hasattr(_rclpy, "WaitSet") else None
    if wait_set is not None:
        need(wait_set, "rclpy's C wait set (_rclpy.WaitSet)", "clear_entities", "add_subscription", "add_service",
             "add_timer", "add_guard_condition", "wait", "get_ready_entities")
    if missing:
        raise RclpyPrivateApiError("rclpy no longer has the private API pvq_nodes.ros.rclpy_private (the "
                                   "LeanExecutor) relies on: " + ", ".join(missing) + "; adapt that module or run "
                                   "with PVQ_EXECUTOR=rclpy")
