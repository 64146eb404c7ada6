"""scenario_clock_node: the simulated time of a run, published on ``/clock`` (physics plane, and a copy on the
SCADA domain for ROS tools).

``pace: realtime``: sim time advances from 0 in steps of ``clock_step_s`` at ``real_time_factor``, computed
from the wall time elapsed, so it does not drift; a hold-up longer than ``max_jump_s`` dilates sim time instead
of jumping it (counted and logged). It waits for ``expected_subscribers`` before t = 0 and logs its largest lag
behind ``real_time_factor`` (docs/realtime-health.md). ``pace: lockstep``: it grants each step's phases on
``/physics/step`` and moves on when every member has answered
(:class:`pvq_nodes.ros.step_coordinator.StepCoordinator`, docs/lockstep.md). Either way it publishes
``/scenario/progress`` and ends with code 0 at ``duration_s``. With a keystore that has the clock's key, every
real-time sim time also goes out as a tagged ``pvq_msgs/TimeBeacon`` on ``/physics/time_beacon``, which the nodes
take their time from (docs/security.md, "Time beacon"). Parameters: docs/architecture.md; details:
docs/msgpath.md ("The scenario clock node").
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from pvq_msgs.msg import TimeBeacon
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from pvq_nodes.core.auth.time_beacon import CLOCK_DEVICE, TimeBeaconSigner

from pvq_nodes.core.lockstep import SETTLE_LIMIT_S
from pvq_nodes.ros import topics
from pvq_nodes.ros.auth_params import declare_keystore
from pvq_nodes.ros.security_events import forget_reporter, security_reporter
from pvq_nodes.ros.convert import NS_PER_S, ns_to_time_msg
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import declare_double, declare_int
from pvq_nodes.ros.physics_plane import declare_plane_parameters, forget_plane, physics_plane
from pvq_nodes.ros.qos import CLOCK_QOS, STATUS_QOS, TIME_BEACON_QOS
from pvq_nodes.ros.step_coordinator import StepCoordinator

NODE_NAME = "scenario_clock"
PROGRESS_PERIOD_NS = 100_000_000       # /scenario/progress every 0.1 s of sim time
MIN_WALL_PERIOD_S = 0.001              # the pacing timer never runs faster than 1 kHz (Python callbacks)
WAIT_POLL_S = 0.02                     # how often the subscriber count is checked before the start
#: Real time: once every expected subscriber is matched, the clock holds t = 0 this long (wall s) before it
#: starts, re-sending t = 0. The count is the writers' side of each match; a reader can take some hundred ms
#: more to match the writer, and meanwhile drops the best-effort samples (a plant that started its telemetry
#: at 0.17 s, 93 of 100 samples recorded). Not in lock-step, whose settle reports are both sides'.
START_GRACE_S = 0.5
END_LINGER_S = 0.2                     # wall time between the last clock sample and the exit


class ScenarioClockNode(Node):
    """Publishes ``/clock`` (rosgraph_msgs/Clock) paced by the wall clock, then ends at ``duration_s``."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        duration_s = declare_double(self, "duration_s", 2.0, "sim time at which the run ends, s",
                                    min_value=0.0, min_exclusive=True, max_value=1e7)
        self._rtf = declare_double(self, "real_time_factor", 1.0, "sim seconds per wall second",
                                   min_value=0.0, min_exclusive=True, max_value=1000.0)
        clock_step_s = declare_double(self, "clock_step_s", 0.005, "sim time between /clock samples, s",
                                      min_value=1e-6, max_value=3600.0)
        self._expected_subscribers = declare_int(
            self, "expected_subscribers", 0,
            "subscriptions of other nodes /clock must have before the clock starts", min_value=0,
            max_value=10000)
        self._wait_s = declare_double(self, "wait_for_subscribers_s", 10.0,
                                      "longest wall-time wait for expected_subscribers, s",
                                      min_value=0.0, max_value=3600.0)
        max_jump_s = declare_double(self, "max_jump_s", 0.05,
                                    "largest sim-time step of one publication when the process falls behind, s "
                                    "(0 = no limit: skip to the wall-paced time)", min_value=0.0, max_value=1e7)
        pace, domain = declare_plane_parameters(self)
        members = declare_int(self, "lockstep_members", 0, "lock-step: stepped ROS nodes to wait for before t = 0",
                              min_value=0, max_value=100000)
        observers = declare_int(self, "lockstep_observers", 0,
                                "lock-step: observers (the recorder) to wait for before t = 0", min_value=0,
                                max_value=1000)
        settle_s = declare_double(self, "lockstep_settle_s", SETTLE_LIMIT_S,
                                  "lock-step: longest wall-time wait for every member before t = 0; the run fails "
                                  "after it, s", min_value=0.0, min_exclusive=True, max_value=3600.0)
        max_rtf = declare_double(self, "max_real_time_factor", 0.0,
                                 "lock-step: never run faster than this many sim seconds per wall second "
                                 "(0 = as fast as the nodes allow)", min_value=0.0, max_value=1e6)
        self._duration_ns = int(round(duration_s * NS_PER_S))
        self._step_ns = int(round(clock_step_s * NS_PER_S))
        self._max_jump_ns = int(round(max_jump_s * NS_PER_S))
        self._dilations = 0
        self._dilated_ns = 0
        self._max_lag_ns = 0
        self._max_lag_at_ns = 0

        self.physics = physics_plane(self, pace, domain, stepped=False)
        self._clock_pub = self.physics.publisher(Clock, topics.CLOCK, CLOCK_QOS)
        self._mirror_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS) if self.physics.separate else None
        self._progress_pub = self.create_publisher(Float64, topics.SCENARIO_PROGRESS, STATUS_QOS)
        reporter = security_reporter(self)
        if self.physics.separate:       # the SCADA copy of /clock: nobody else writes it there
            reporter.guard(topics.CLOCK, [])
        # nor /clock and the beacons on the physics plane (a participant of its domain tampers with the world)
        reporter.guard(topics.CLOCK, [], graph=self.physics.node)
        self._beacon_signer, self._beacon_pub, self._beacon_sequence = None, None, 0
        keystore_path, keystore, _ = declare_keystore(
            self, path_doc="keystore file with the clock's key, absolute path: the sim time also goes out as tagged "
                           "time beacons ('' = none)",
            require_doc="unused by the clock (its beacons are always tagged when it has a keystore)",
            without_keystore="the clock has nothing to tag its beacons with")
        if keystore is not None and CLOCK_DEVICE in keystore and not self.physics.lockstep:
            self._beacon_signer = TimeBeaconSigner(keystore.key(CLOCK_DEVICE))
            self._beacon_pub = self.physics.publisher(TimeBeacon, topics.TIME_BEACON, TIME_BEACON_QOS)
            reporter.guard(topics.TIME_BEACON, [], graph=self.physics.node)
        elif keystore is not None and not self.physics.lockstep:
            self.get_logger().warning(f"keystore {keystore_path} has no key for {CLOCK_DEVICE!r}: no time beacons "
                                      f"(make a new keystore with `pvq keys create`)")
        self._wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self._last_sim_ns = -1
        self._last_progress_k = -1
        self._finished = False
        self.lockstep: StepCoordinator | None = None
        if self.physics.lockstep:
            self.lockstep = StepCoordinator(self, duration_ns=self._duration_ns, step_ns=self._step_ns,
                                          members=members, observers=observers, max_rtf=max_rtf,
                                          wait_s=settle_s, publish_time=self._publish)
            return
        self._created_ns = self._wall.now().nanoseconds
        self._complete_ns: int | None = None          # when every expected subscriber was first matched
        self._start_ns: int | None = None      # wall time of sim t = 0 (moved by each dilation)
        self._origin_ns: int | None = None     # wall time of the start (never moved): the lag's reference
        wall_period_s = max(clock_step_s / self._rtf, MIN_WALL_PERIOD_S)
        self._wait_timer = self.create_timer(WAIT_POLL_S, self.on_wait_timer, clock=self._wall)
        self._pace_timer = self.create_timer(wall_period_s, self.on_pace_timer, clock=self._wall,
                                             autostart=False)
        self._end_timer = self.create_timer(END_LINGER_S, self.on_end_timer, clock=self._wall, autostart=False)
        self.get_logger().info(
            f"clock: {duration_s:g} s of sim time in steps of {clock_step_s:g} s at {self._rtf:g}x real time; "
            f"waiting for {self._expected_subscribers} /clock subscriber(s) (at most {self._wait_s:g} s)")

    # ----- start ------------------------------------------------------------------------------------
    def other_subscribers(self) -> int:
        """Other nodes whose ``/clock`` (or time beacon) subscriptions are matched to a publisher of this node: on
        the physics plane and (a separate domain) the SCADA copy.

        Nodes are counted, not subscriptions: a node may hold more than one (the recorder records ``/clock``
        and its time source subscribes too), and the launcher's ``expected_subscribers`` counts processes.
        This node's own time-source subscription (``use_sim_time``) is not counted. The graph says which nodes
        subscribe; the publisher's matched count says how many of those subscriptions this publisher reaches,
        so a node is counted only once the publisher has matched as many subscriptions as the graph shows."""
        subscribers: set[tuple[str, str, str]] = set()
        unmatched = 0
        planes = [(self.physics.node, self._clock_pub, topics.CLOCK)]
        if self._beacon_pub is not None:       # keyed nodes take their time from the beacons, not /clock
            planes.append((self.physics.node, self._beacon_pub, topics.TIME_BEACON))
        if self._mirror_pub is not None:
            planes.append((self, self._mirror_pub, topics.CLOCK))
        for node, pub, topic in planes:
            me = (node.get_name(), node.get_namespace())
            infos = node.get_subscriptions_info_by_topic(topic)
            own = sum(1 for info in infos if (info.node_name, info.node_namespace) == me)
            others = len(infos) - own
            # a node on both /clock and the beacons (the recorder records /clock and takes its time from the
            # beacons) is one subscriber, counted once: by name on its domain
            domain = "scada" if node is self else "physics"
            subscribers |= {(domain, info.node_name, info.node_namespace) for info in infos
                            if (info.node_name, info.node_namespace) != me}
            unmatched += max(others - (pub.get_subscription_count() - own), 0)
        return max(len(subscribers) - unmatched, 0)

    def on_wait_timer(self) -> None:
        """Before the start: start once enough subscribers have been there for :data:`START_GRACE_S`, or when
        the wait times out."""
        count = self.other_subscribers()
        now_ns = self._wall.now().nanoseconds
        waited_s = (now_ns - self._created_ns) / NS_PER_S
        if count < self._expected_subscribers and waited_s < self._wait_s:
            self._complete_ns = None
            return
        if count >= self._expected_subscribers and waited_s < self._wait_s:
            if self._complete_ns is None:
                self._complete_ns = now_ns
            if (now_ns - self._complete_ns) / NS_PER_S < START_GRACE_S:
                self._publish(0)                # t = 0 again, for the readers still matching
                return
        self._wait_timer.cancel()
        if count < self._expected_subscribers:
            self.get_logger().warning(
                f"only {count} of {self._expected_subscribers} /clock subscriber(s) after {waited_s:.1f} s; "
                f"starting anyway")
        else:
            self.get_logger().info(f"{count} /clock subscriber(s) after {waited_s:.2f} s (t = 0 held {START_GRACE_S:g} s "
                                   f"once all were matched); starting at t = 0")
        self._start_ns = self._origin_ns = self._wall.now().nanoseconds
        self._publish(0)
        self._pace_timer.reset()

    # ----- running ----------------------------------------------------------------------------------
    def on_pace_timer(self) -> None:
        """Publish the sim time that corresponds to the wall time elapsed since the start."""
        if self._start_ns is None or self._finished:
            return
        now_ns = self._wall.now().nanoseconds
        self._note_lag(now_ns)
        elapsed_ns = now_ns - self._start_ns
        k = int(elapsed_ns * self._rtf) // self._step_ns
        sim_ns = min(k * self._step_ns, self._duration_ns)
        limit_ns = max(self._max_jump_ns, self._step_ns)
        if self._max_jump_ns > 0 and self._last_sim_ns >= 0 and sim_ns - self._last_sim_ns > limit_ns:
            capped_ns = self._last_sim_ns + limit_ns // self._step_ns * self._step_ns
            self._dilations += 1
            self._dilated_ns += sim_ns - capped_ns
            if self._dilations == 1:
                self.get_logger().warning(
                    f"the clock was held up {(sim_ns - self._last_sim_ns) / NS_PER_S / self._rtf:.3f} s (wall) at "
                    f"t = {self._last_sim_ns / NS_PER_S:g} s: advancing {limit_ns / NS_PER_S:g} s of sim time "
                    f"and dilating the rest (the host is overloaded; further dilations are counted)")
            # move the origin so that capped_ns is the sim time of now: the skipped wall time is not sim time
            self._start_ns = now_ns - int(capped_ns / self._rtf)
            sim_ns = capped_ns
        if sim_ns > self._last_sim_ns:
            self._publish(sim_ns)
        if sim_ns >= self._duration_ns:
            self._finished = True
            self._pace_timer.cancel()
            dilated = (f"; the clock was held up {self._dilations} time(s), "
                       f"{self._dilated_ns / NS_PER_S:.3f} s of sim time dilated" if self._dilations else "")
            self.get_logger().info(f"reached duration {self._duration_ns / NS_PER_S:g} s; ending{dilated}; "
                                   f"max clock lag {self._max_lag_ns / NS_PER_S:.6f} s of sim time "
                                   f"(before t = {self._max_lag_at_ns / NS_PER_S:g} s)")
            self._end_timer.reset()

    def _note_lag(self, now_ns: int) -> None:
        """Keep the largest lag: how far the sim time on /clock trails ``real_time_factor`` x the wall time
        since the start, less the one clock step the pacing allows (a dilation's lag is never made up)."""
        if self._origin_ns is None or self._last_sim_ns < 0:
            return
        due_ns = min(int((now_ns - self._origin_ns) * self._rtf), self._duration_ns)
        lag_ns = due_ns - self._last_sim_ns - self._step_ns
        if lag_ns > self._max_lag_ns:
            self._max_lag_ns = lag_ns
            self._max_lag_at_ns = self._last_sim_ns + self._step_ns

    @property
    def max_lag_s(self) -> float:
        """The largest lag behind ``real_time_factor`` so far, sim s (see :meth:`_note_lag`)."""
        return self._max_lag_ns / NS_PER_S

    def on_end_timer(self) -> None:
        """After a short linger (so the last samples are delivered), repeat the last clock and stop."""
        self._end_timer.cancel()
        self._publish(self._duration_ns)
        rclpy.try_shutdown(context=self.context)

    def _publish(self, sim_ns: int) -> None:
        msg = Clock(clock=ns_to_time_msg(sim_ns))
        if self._beacon_pub is not None:       # first: the nodes take their time from it
            beacon = TimeBeacon(clock=msg.clock, sequence=self._beacon_sequence)
            beacon.auth_tag = self._beacon_signer.tag(sequence=self._beacon_sequence, sec=msg.clock.sec,
                                                      nanosec=msg.clock.nanosec)
            self._beacon_pub.publish(beacon)
            self._beacon_sequence += 1
        self._clock_pub.publish(msg)
        if self._mirror_pub is not None:
            self._mirror_pub.publish(msg)
        self._last_sim_ns = sim_ns
        progress_k = sim_ns // PROGRESS_PERIOD_NS
        if progress_k > self._last_progress_k or sim_ns >= self._duration_ns:
            self._last_progress_k = progress_k
            self._progress_pub.publish(Float64(data=sim_ns / NS_PER_S))

    def destroy_node(self) -> None:
        forget_plane(self)
        forget_reporter(self)
        super().destroy_node()

    @property
    def finished(self) -> bool:
        """True once ``duration_s`` was published."""
        return self._finished if self.lockstep is None else self.lockstep.finished


def main(args: list[str] | None = None) -> int:
    """Console script ``scenario_clock_node``."""
    return run_node(ScenarioClockNode, args)


if __name__ == "__main__":
    sys.exit(main())
