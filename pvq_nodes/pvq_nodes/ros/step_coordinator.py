"""The scenario clock's lock-step side: settle the graph, then grant each step's phases and wait for the answers.

Before t = 0 it asks every member for its DDS matches (settle grants) until
:meth:`pvq_nodes.core.lockstep.StepBarrier.start_problems` is empty; if that takes longer than ``wait_s``, it
says what is missing and the process ends with :data:`UNSETTLED_EXIT_CODE` without a step (a run that started
without some member would not be reproducible). Then, step after step: the time goes out on ``/clock``, the device phase is
granted, then the grid phase; the next step is the earliest time any member has work
(:func:`pvq_nodes.core.lockstep.next_step_ns`), never faster than ``max_rtf`` when one is set. A member that
leaves the graph is no longer waited for (logged). Protocol: docs/lockstep.md.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import rclpy
from pvq_msgs.msg import StepAck, StepGrant
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType

from pvq_nodes.core.lockstep import (PHASE_DEVICES, PHASE_ESTIMATE, PHASE_GRID, PHASE_SETTLE, PHASES,
                                     LockstepError, SettleReport, StepBarrier, next_step_ns)

from . import topics
from .convert import NS_PER_S, ns_to_time_msg
from .qos import STEP_ACK_QOS, STEP_QOS

SETTLE_PERIOD_S = 0.05        # settle grants while the graph is not complete
WATCH_PERIOD_S = 1.0          # how often a phase that waits is checked for members that left
WARN_AFTER_S = 5.0            # a phase that waited this long is logged with the members it waits for
END_LINGER_S = 0.2            # wall time between the last step and the exit
#: Exit code of a clock whose graph did not settle within ``wait_s`` (the run fails; nothing was stepped).
UNSETTLED_EXIT_CODE = 3


class StepCoordinator:
    """Drives a lock-step run from the clock node (``node``, with its ``physics`` plane)."""

    def __init__(self, node: Any, *, duration_ns: int, step_ns: int, members: int, observers: int,
                 max_rtf: float, wait_s: float, publish_time: Callable[[int], None]) -> None:
        self._node = node
        self._plane = node.physics
        self._duration_ns = duration_ns
        self._step_ns = step_ns
        self._max_rtf = max_rtf
        self._wait_s = wait_s
        self._publish_time = publish_time
        self.barrier = StepBarrier(members, observers)
        self._wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self._grant_pub = self._plane.publisher(StepGrant, topics.PHYSICS_STEP, STEP_QOS)
        self._plane.node.create_subscription(StepAck, topics.PHYSICS_STEP_ACK, self.on_ack, STEP_ACK_QOS)
        self._created = time.monotonic()
        self._started: float | None = None
        self._granted_at = 0.0
        self._warned_at = 0.0
        self.step = -1
        self.t_ns = 0
        self.finished = False
        self._pending_t_ns: int | None = None
        self.phase_wall_s = {phase: [0.0, 0.0, 0] for phase in PHASES}   # sum, max, count
        self._problems_said = ""
        self._settle_timer = node.create_timer(SETTLE_PERIOD_S, self.on_settle_timer, clock=self._wall)
        self._watch_timer = node.create_timer(WATCH_PERIOD_S, self.on_watch_timer, clock=self._wall)
        self._cap_timer = node.create_timer(1.0, self.on_cap_timer, clock=self._wall, autostart=False)
        self._end_timer = node.create_timer(END_LINGER_S, self.on_end_timer, clock=self._wall, autostart=False)
        node.get_logger().info(
            f"lock-step clock: {duration_ns / NS_PER_S:g} s of sim time on a {step_ns / NS_PER_S:g} s grid, "
            + (f"at most {max_rtf:g}x real time" if max_rtf > 0 else "as fast as the nodes allow")
            + f"; waiting for {members} stepped node(s) and {observers} observer(s) (at most {wait_s:g} s)")

    # ----- before t = 0 -------------------------------------------------------------------------------
    def on_settle_timer(self) -> None:
        problems = self.barrier.start_problems()
        waited = time.monotonic() - self._created
        if not problems:
            self._start()
            return
        if waited >= self._wait_s:
            self._node.get_logger().error(
                f"lock-step: the graph did not settle in {waited:.1f} s, so the run does not start (without every "
                f"member it would not be reproducible): "
                + "; ".join(problems[:5]) + (f" (+{len(problems) - 5} more)" if len(problems) > 5 else ""))
            raise SystemExit(UNSETTLED_EXIT_CODE)
        text = "; ".join(problems[:3])
        if text != self._problems_said and waited > 2.0:
            self._problems_said = text
            self._node.get_logger().info(f"lock-step: settling: {text}")
        self._grant(-1, 0, PHASE_SETTLE)

    def _start(self) -> None:
        self._settle_timer.cancel()
        self._started = time.monotonic()
        nodes = sorted(self.barrier.stepped_nodes)
        self._node.get_logger().info(
            f"lock-step: {len(self.barrier.members)} member process(es), {len(nodes)} stepped node(s), "
            f"observers {self.barrier.observers or 'none'}; settled after {self._started - self._created:.2f} s; "
            f"starting at t = 0")
        self._publish_time(0)
        self._advance_from(0)

    # ----- steps --------------------------------------------------------------------------------------
    def _advance_from(self, now_ns: int) -> None:
        """Go to the step after ``now_ns`` (or end the run after the step at the duration)."""
        if now_ns >= self._duration_ns and self.step >= 0:
            self._finish()
            return
        t_ns = next_step_ns(now_ns, self.barrier.dues_ns(), self._step_ns, self._duration_ns)
        if self._max_rtf > 0 and self._started is not None:
            due_wall = self._started + t_ns / NS_PER_S / self._max_rtf
            wait = due_wall - time.monotonic()
            if wait > 0.0005:
                self._pending_t_ns = t_ns
                self._cap_timer.timer_period_ns = int(wait * 1e9)
                self._cap_timer.reset()
                return
        self._begin_step(t_ns)

    def on_cap_timer(self) -> None:
        self._cap_timer.cancel()
        t_ns, self._pending_t_ns = self._pending_t_ns, None
        if t_ns is not None:
            self._begin_step(t_ns)

    def _begin_step(self, t_ns: int) -> None:
        self.step += 1
        self.t_ns = t_ns
        self._publish_time(t_ns)
        self._grant(self.step, t_ns, PHASE_DEVICES)

    def _grant(self, step: int, t_ns: int, phase: int) -> None:
        if phase != PHASE_SETTLE:
            waiting = self.barrier.grant(step, phase)
            self._granted_at = time.monotonic()
            self._warned_at = self._granted_at
        msg = StepGrant()
        msg.step = step
        msg.time = ns_to_time_msg(t_ns)
        msg.phase = phase
        msg.last = t_ns >= self._duration_ns
        self._grant_pub.publish(msg)
        if phase != PHASE_SETTLE and not waiting:       # nobody works in this phase
            self._phase_done()

    def on_ack(self, msg: StepAck) -> None:
        if msg.step < 0:
            try:
                self.barrier.register(msg.member, list(msg.nodes), list(msg.phases),
                                      SettleReport.from_json(msg.report or "{}", msg.member), int(msg.next_due_ns))
            except LockstepError as exc:
                self._node.get_logger().error(f"lock-step: {exc}", throttle_duration_sec=5.0)
            return
        if self.barrier.answer(msg.member, int(msg.step), int(msg.phase), int(msg.next_due_ns)):
            self._phase_done()

    def _phase_done(self) -> None:
        took = time.monotonic() - self._granted_at
        book = self.phase_wall_s[self.barrier.phase]
        book[0] += took
        book[1] = max(book[1], took)
        book[2] += 1
        following = self.barrier.next_phase(self.barrier.phase)
        if following is not None:
            self._grant(self.step, self.t_ns, following)
        else:
            self._advance_from(self.t_ns)

    def on_watch_timer(self) -> None:
        """A phase that waits: drop members that left the graph; log the ones it waits for."""
        if self._started is None or self.finished or self.barrier.complete:
            return
        now = time.monotonic()
        if now - self._granted_at < WATCH_PERIOD_S:
            return
        present = set(self._plane.node.get_node_names())
        for name in sorted(self.barrier.pending):
            if name not in present:
                self.barrier.remove(name)
                self._node.get_logger().error(f"lock-step: member {name} left the graph at t = "
                                              f"{self.t_ns / NS_PER_S:g} s; no longer waiting for it")
        if self.barrier.complete:
            self._phase_done()
            return
        if now - self._warned_at >= WARN_AFTER_S:
            self._warned_at = now
            self._node.get_logger().warning(
                f"lock-step: step {self.step} (t = {self.t_ns / NS_PER_S:g} s, phase {self.barrier.phase}) has "
                f"waited {now - self._granted_at:.0f} s for {', '.join(sorted(self.barrier.pending))}")

    # ----- the end ------------------------------------------------------------------------------------
    def _finish(self) -> None:
        self.finished = True
        self._watch_timer.cancel()
        wall_s = time.monotonic() - (self._started or self._created)
        steps = self.step + 1
        self._node.get_logger().info(
            f"reached duration {self._duration_ns / NS_PER_S:g} s; ending; lock-step: {steps} steps in "
            f"{wall_s:.3f} s wall ({self._duration_ns / NS_PER_S / max(wall_s, 1e-9):.3g} sim s per wall s, "
            f"{steps / max(wall_s, 1e-9):.1f} steps per wall s); phase wall time: "
            + ", ".join(f"{name} mean {b[0] / max(b[2], 1) * 1e3:.2f} ms max {b[1] * 1e3:.1f} ms"
                        for name, b in (("devices", self.phase_wall_s[PHASE_DEVICES]),
                                        ("estimate", self.phase_wall_s[PHASE_ESTIMATE]),
                                        ("grid", self.phase_wall_s[PHASE_GRID])) if b[2]))
        self._end_timer.reset()

    def on_end_timer(self) -> None:
        self._end_timer.cancel()
        self._publish_time(self._duration_ns)
        rclpy.try_shutdown(context=self._node.context)
