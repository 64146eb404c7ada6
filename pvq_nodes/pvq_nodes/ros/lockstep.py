"""Lock-step pacing inside a node process: grants in, work in phase order, acknowledgements out.

:class:`PacedNode` is the base of every stepped pvq node: in real time it is a plain rclpy node whose sim-time
timers follow the physics plane's ``/clock``; in lock-step (``pace: lockstep``) its sim-time timers are
:class:`SteppedTimer` objects that the process' :class:`StepDriver` fires when the scenario clock grants their
phase, after the inputs of that phase were read. The driver then publishes the phase's physical injections (one
message per process), waits until every reader has acknowledged what the process published
(``wait_for_all_acked``) and answers the grant with its next due time. Protocol and in-step order:
docs/lockstep.md.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any, Callable, Iterator

from pvq_msgs.msg import StepAck, StepGrant
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy

from pvq_nodes.core.lockstep import NO_DUE, PHASE_SETTLE, PHASES, SettleReport

from . import topics
from .physics_plane import PhysicsPlane, declare_plane_parameters, forget_plane, ns_of, physics_plane
from .qos import STEP_ACK_QOS, STEP_QOS
from .sampled import SampledInputs
from .security_events import forget_reporter

ACK_WAIT_S = 1.0                  # one wait_for_all_acked call
ACK_GIVE_UP_S = 30.0              # a reader that has not acknowledged after this long is given up on (logged)
_UNCOUNTED_TOPICS = {topics.PHYSICS_STEP, topics.PHYSICS_STEP_ACK, "/parameter_events", "/rosout"}


class SteppedTimer:
    """A sim-time timer fired by the :class:`StepDriver` (the part of rclpy's ``Timer`` API pvq uses).

    Like an rclpy timer on a ROS clock it first fires one period after it was created (or reset), then every
    period; fired late, it keeps its phase and fires once."""

    def __init__(self, node: Node, period_ns: int, callback: Callable[[], Any], phase: int,
                 autostart: bool = True) -> None:
        self._node = node
        self._period_ns = max(1, int(period_ns))
        self.callback = callback
        self.phase = phase
        self._canceled = not autostart
        self._next_ns = self._now_ns() + self._period_ns

    def _now_ns(self) -> int:
        return self._node.get_clock().now().nanoseconds

    @property
    def timer_period_ns(self) -> int:
        return self._period_ns

    @timer_period_ns.setter
    def timer_period_ns(self, value: int) -> None:
        self._period_ns = max(1, int(value))

    def cancel(self) -> None:
        self._canceled = True

    def is_canceled(self) -> bool:
        return self._canceled

    def reset(self) -> None:
        self._canceled = False
        self._next_ns = self._now_ns() + self._period_ns

    def time_until_next_call(self) -> int | None:
        return None if self._canceled else self._next_ns - self._now_ns()

    @property
    def next_call_ns(self) -> int:
        return NO_DUE if self._canceled else self._next_ns

    def fire_if_due(self, now_ns: int) -> bool:
        """Call the callback once if it is due at ``now_ns``; True if it was."""
        if self._canceled or self._next_ns > now_ns:
            return False
        self._next_ns += self._period_ns
        if self._next_ns <= now_ns:
            self._next_ns += (now_ns - self._next_ns) // self._period_ns * self._period_ns + self._period_ns
        self.callback()
        return True


class _Stepped:
    """One node of the process, as the driver steps it."""

    def __init__(self, node: Node, phases: tuple[int, ...]) -> None:
        self.node = node
        self.phases = phases
        self.timers: list[SteppedTimer] = []
        self.inputs: dict[int, SampledInputs] = {}


class StepDriver:
    """The lock-step side of one process: answers the clock's grants for every stepped node in it."""

    def __init__(self, plane: PhysicsPlane) -> None:
        self._plane = plane
        self._nodes: list[_Stepped] = []
        self._shared: dict[int, SampledInputs] = {}
        self._observers: list[Callable[[], tuple[bool, str]]] = []
        self._ack_pub = plane.node.create_publisher(StepAck, topics.PHYSICS_STEP_ACK, STEP_ACK_QOS)
        plane.node.create_subscription(StepGrant, topics.PHYSICS_STEP, self.on_grant, STEP_QOS)
        self.last_step = -1

    # ----- set-up -------------------------------------------------------------------------------------
    def add_node(self, node: Node, phases: tuple[int, ...]) -> _Stepped:
        """Step ``node`` in ``phases`` (empty: an observer, e.g. the recorder, that only reports its matches)."""
        unknown = [p for p in phases if p not in PHASES]
        if unknown:
            raise ValueError(f"unknown lock-step phase(s) {unknown}")
        stepped = _Stepped(node, tuple(phases))
        self._nodes.append(stepped)
        return stepped

    def add_readiness(self, check: Callable[[], tuple[bool, str]]) -> None:
        """An observer's readiness for the start: ``check()`` says (ready, what it still waits for)."""
        self._observers.append(check)

    def inputs(self, stepped: _Stepped, phase: int) -> SampledInputs:
        """The subscriptions of ``stepped``'s node read at the start of ``phase`` (create them in its group)."""
        if phase not in stepped.inputs:
            stepped.inputs[phase] = SampledInputs(stepped.node)
        return stepped.inputs[phase]

    def shared_inputs(self, phase: int) -> SampledInputs:
        """The plane's shared subscriptions read at the start of ``phase``, before any node's own."""
        if phase not in self._shared:
            self._shared[phase] = SampledInputs(self._plane.node)
        return self._shared[phase]

    def create_timer(self, stepped: _Stepped, period_ns: int, callback: Callable[[], Any], phase: int,
                     autostart: bool = True) -> SteppedTimer:
        timer = SteppedTimer(stepped.node, period_ns, callback, phase, autostart)
        stepped.timers.append(timer)
        return timer

    # ----- the grants ---------------------------------------------------------------------------------
    def on_grant(self, msg: StepGrant) -> None:
        t_ns = ns_of(msg.time)
        if msg.phase == PHASE_SETTLE:
            self._answer(msg, report=self.settle_report().to_json())
            return
        self._plane.set_time_ns(t_ns)
        self.last_step = int(msg.step)
        working = [s for s in self._nodes if msg.phase in s.phases]
        if not working:
            return
        shared = self._shared.get(msg.phase)
        if shared is not None:
            shared.read()
        for stepped in working:
            inputs = stepped.inputs.get(msg.phase)
            if inputs is not None:
                inputs.read()
            fired = True
            while fired:             # a callback may have re-armed a timer for this very instant
                fired = False
                for timer in list(stepped.timers):
                    if timer.phase == msg.phase and timer.fire_if_due(t_ns):
                        fired = True
        self._plane.flush_injections()
        self.wait_for_readers()
        self._answer(msg)

    def next_due_ns(self) -> int:
        dues = [t.next_call_ns for s in self._nodes for t in s.timers if t.next_call_ns != NO_DUE]
        return min(dues) if dues else NO_DUE

    def wait_for_readers(self) -> None:
        """Block until every reliable reader has acknowledged every sample this process published (a reader
        that has not after :data:`ACK_GIVE_UP_S` is logged and given up on: a crashed process)."""
        started = time.monotonic()
        for pub in self._publishers():
            while not pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S)):
                waited = time.monotonic() - started
                logger = self._plane.node.get_logger()
                if waited >= ACK_GIVE_UP_S:
                    logger.error(f"lock-step: a reader of {pub.topic_name} has not acknowledged for "
                                 f"{waited:.0f} s; going on without it")
                    break
                logger.warning(f"lock-step: waiting for the readers of {pub.topic_name} ({waited:.0f} s; "
                               f"{pub.get_subscription_count()} matched)", throttle_duration_sec=5.0)

    def _publishers(self) -> list[Any]:
        nodes = [self._plane.node] + [s.node for s in self._nodes]
        return [pub for node in dict.fromkeys(nodes) for pub in node.publishers
                if pub is not self._ack_pub and pub.topic_name not in _UNCOUNTED_TOPICS]

    def _answer(self, grant: StepGrant, report: str = "") -> None:
        ack = StepAck()
        ack.member = self._plane.node.get_name()
        ack.nodes = [s.node.get_name() for s in self._nodes if s.phases]
        ack.phases = sorted({p for s in self._nodes for p in s.phases})
        ack.step = int(grant.step)
        ack.phase = int(grant.phase)
        ack.next_due_ns = self.next_due_ns()
        ack.report = report
        self._ack_pub.publish(ack)

    def settle_report(self) -> SettleReport:
        """This process' reliable endpoints per topic and the smallest matched count of each kind."""
        writers: dict[str, tuple[int, int]] = {}
        readers: dict[str, tuple[int, int]] = {}
        nodes = dict.fromkeys([self._plane.node] + [s.node for s in self._nodes])
        for node in nodes:
            # the same name may be on both domains (/grid/state and its copy)
            plane = "" if not self._plane.separate else "physics:" if node is self._plane.node else "scada:"
            for pub in node.publishers:
                if pub.topic_name in _UNCOUNTED_TOPICS or pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                    continue
                _book(writers, plane + pub.topic_name, pub.get_subscription_count())
            for sub in node.subscriptions:
                if sub.topic_name in _UNCOUNTED_TOPICS or sub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                    continue
                _book(readers, plane + sub.topic_name, sub.get_publisher_count())
        waiting = [what for ready, what in (check() for check in self._observers) if not ready]
        return SettleReport(writers, readers, ready=not waiting, waiting_for="; ".join(waiting))


def _book(table: dict[str, tuple[int, int]], topic: str, matched: int) -> None:
    count, low = table.get(topic, (0, matched))
    table[topic] = (count + 1, min(low, matched))


class PacedNode(Node):
    """A pvq node whose sim time comes from the physics plane, stepped in lock-step when ``pace`` says so.

    ``phases``: the lock-step phases the node works in; its sim-time timers fire in :attr:`timer_phase`
    (the first of them unless :meth:`in_phase` says otherwise)."""

    def __init__(self, node_name: str, *, phases: tuple[int, ...], **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.pace, domain = declare_plane_parameters(self)
        self.physics = physics_plane(self, self.pace, domain)
        self.physics.drive_clock(self)
        self.stepped = self.physics.stepper.add_node(self, phases) if self.physics.lockstep else None
        self.timer_phase = phases[0] if phases else PHASES[0]

    @property
    def lockstep(self) -> bool:
        return self.stepped is not None

    @contextlib.contextmanager
    def in_phase(self, phase: int) -> Iterator[None]:
        """Timers created inside fire in ``phase``."""
        before, self.timer_phase = self.timer_phase, phase
        try:
            yield
        finally:
            self.timer_phase = before

    def create_timer(self, timer_period_sec: float, callback: Callable[..., Any], callback_group: Any = None,
                     clock: Any = None, autostart: bool = True) -> Any:
        """rclpy's ``create_timer``; in lock-step a :class:`SteppedTimer` for a timer on the node's clock."""
        if self.stepped is None or (clock is not None and clock is not self.get_clock()):
            return super().create_timer(timer_period_sec, callback, callback_group=callback_group, clock=clock,
                                        autostart=autostart)
        return self.physics.stepper.create_timer(self.stepped, round(timer_period_sec * 1e9), callback,
                                                 self.timer_phase, autostart)

    def destroy_node(self) -> None:
        forget_plane(self)
        forget_reporter(self)
        super().destroy_node()

    def destroy_timer(self, timer: Any) -> bool:
        if isinstance(timer, SteppedTimer):
            timer.cancel()
            if self.stepped is not None and timer in self.stepped.timers:
                self.stepped.timers.remove(timer)
            return True
        return super().destroy_timer(timer)

    def known_time_s(self) -> float | None:
        """The node's sim time, s; None while it has none yet (sim time before the first /clock is 0: a node
        restarted mid-run would otherwise take every genuine sample as from the future until its clock arrives,
        seen in dispatcher_restart runs)."""
        now_ns = self.get_clock().now().nanoseconds
        return now_ns / 1e9 if now_ns > 0 else None

    def phase_inputs(self, phase: int) -> SampledInputs | None:
        """Lock-step: the node's subscriptions read at the start of ``phase`` (None in real time)."""
        return None if self.stepped is None else self.physics.stepper.inputs(self.stepped, phase)
