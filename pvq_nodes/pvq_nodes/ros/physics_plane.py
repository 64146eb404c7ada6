"""The physics plane of a node process: the simulated world, on a DDS domain of its own.

``/clock``, the lock-step grants, the devices' physical injections and ``/grid/state`` travel here, never over
the SCADA plane (the run's ``ROS_DOMAIN_ID``) that the fault layer and a cut test-host link act on
(docs/planes.md). One :class:`PhysicsPlane` per process and domain, made by the first node that asks
(:func:`physics_plane`): a second rclpy context (``physics_domain_id`` >= 0) with one node, whose entities the
process' executor spins (:func:`open_planes`; never torn down, docs/launcher.md), and which drives the clocks of
the nodes attached to it. With -1 (nodes started by hand, in-process tests) the plane is the first node itself, on the
SCADA domain, and a real-time node keeps its own ``use_sim_time`` clock. With a keystore that has the clock's key
(:meth:`PhysicsPlane.authenticate_time`, on either kind of plane) the nodes' real-time sim time comes from the
clock's tagged beacons on ``/physics/time_beacon`` instead of ``/clock``; a refused beacon is a ``clock_refused``
security event (docs/security.md, "Time beacon"). The process' devices put their injections in the plane's
:class:`InjectionOutbox`, one ``/physics/injections`` writer per process.
"""

from __future__ import annotations

from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from pvq_msgs.msg import PowerInjection, PowerInjections, TimeBeacon
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock

from pvq_nodes.core.auth import Keystore
from pvq_nodes.core.auth.time_beacon import CLOCK_DEVICE, TimeBeaconGate
from pvq_nodes.core.security_events import KIND_CLOCK_REFUSED

from . import topics
from .convert import ns_to_time_msg
from .lean_executor import DRAIN_EACH_WAKE
from .params import declare_int, declare_string
from .qos import CLOCK_QOS, PHYSICS_QOS, TIME_BEACON_QOS, lean_publisher_events, lean_subscription_events
from .security_events import security_reporter

PACES = ("realtime", "lockstep")
SAME_DOMAIN = -1

#: the process' planes: a separate one per domain (key ``(domain, None)``), a same-domain one per rclpy context
_PLANES: dict[tuple[int, int | None], "PhysicsPlane"] = {}


class PhysicsPlane:
    """The physics-plane participant of one process: a node, the time it gives the nodes, shared readers.

    :ivar separate: True when the plane has a DDS domain of its own (then pvq mirrors ``/clock`` and
        ``/grid/state`` onto the SCADA domain for ROS tools).
    """

    def __init__(self, domain_id: int, owner: Node, pace: str) -> None:
        self.domain_id = domain_id
        self.pace = pace
        self.separate = domain_id != SAME_DOMAIN
        if self.separate:
            self.context = Context()
            rclpy.init(args=[], context=self.context, domain_id=domain_id)
            self.node = Node(f"{owner.get_name()}_physics", context=self.context, start_parameter_services=False,
                             enable_rosout=False)
        else:
            self.context = owner.context
            self.node = owner
        self._time = TimeSource()
        self._time.ros_time_is_active = True
        self._time.clock_callback(Clock(clock=ns_to_time_msg(0)))
        self._clock_sub: Subscription | None = None
        self._beacon_sub: Subscription | None = None
        self._beacon_gate: TimeBeaconGate | None = None
        self._reporter: Any = None
        self._driven: list[Node] = []          # nodes whose clock this plane gives (or will, once authenticated)
        self._attached: set[int] = set()
        self._shared: dict[str, tuple[Subscription, list[Callable[[Any], None]]]] = {}
        self.stepper: Any = None            # the process' StepDriver in lock-step (pvq_nodes.ros.lockstep)
        self._outbox: InjectionOutbox | None = None
        self.now_ns = 0
        self.time_warned = False            # a node said that its keystore cannot authenticate the time

    @property
    def lockstep(self) -> bool:
        return self.pace == "lockstep"

    # ----- time ---------------------------------------------------------------------------------------
    def drive_clock(self, node: Node) -> None:
        """Give ``node`` its sim time from this plane: the node's own ``/clock`` subscription (``use_sim_time``,
        on the SCADA domain) is turned off and its clock follows the plane's ``/clock`` (real time; the time
        beacons once :meth:`authenticate_time` was called) or the lock-step grants. A real-time plane on the
        SCADA domain without authenticated time leaves the node's clock as it is."""
        if not self.drives(node):
            self._driven.append(node)
        if self.separate or self.lockstep or self._beacon_gate is not None:
            self._attach(node)

    def authenticate_time(self, keystore: Keystore | None, node: Node) -> bool:
        """From now on take the real-time sim time of this plane's nodes only from time beacons tagged with the
        clock's key of ``keystore`` (``/clock`` is no longer read; refusals are reported as ``node``'s security
        events). No-op in lock-step (the grants give the time), without a keystore, or when it was called before.

        :returns: whether the time is authenticated (False: no keystore, a keystore without the clock's key, or
            lock-step).
        """
        if self._beacon_gate is not None:
            return True
        if self.lockstep or keystore is None or CLOCK_DEVICE not in keystore:
            return False
        self._beacon_gate = TimeBeaconGate(keystore.key(CLOCK_DEVICE))
        self._reporter = security_reporter(node)
        for each in self._driven:
            self._attach(each)
        return True

    def drives(self, node: Node) -> bool:
        """Whether ``node`` was given to :meth:`drive_clock`."""
        return any(n is node for n in self._driven)

    @property
    def time_authenticated(self) -> bool:
        """Whether the sim time comes from authenticated beacons (:meth:`authenticate_time`)."""
        return self._beacon_gate is not None

    def _attach(self, node: Node) -> None:
        if id(node) not in self._attached:
            self._attached.add(id(node))
            if node.get_parameter("use_sim_time").value:
                node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
            self._time.attach_clock(node.get_clock())
        if self.lockstep:
            return
        if self._beacon_gate is not None:
            if self._clock_sub is not None:
                self.node.destroy_subscription(self._clock_sub)
                self._clock_sub = None
            if self._beacon_sub is None:
                self._beacon_sub = self.node.create_subscription(
                    TimeBeacon, topics.TIME_BEACON, self._on_beacon, TIME_BEACON_QOS,
                    event_callbacks=lean_subscription_events())
        elif self._clock_sub is None:
            self._clock_sub = self.node.create_subscription(Clock, topics.CLOCK, self._on_clock, CLOCK_QOS,
                                                            event_callbacks=lean_subscription_events())

    def _on_clock(self, msg: Clock) -> None:
        self.now_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        self._time.clock_callback(msg)

    def _on_beacon(self, msg: TimeBeacon) -> None:
        stamp = msg.clock
        reason = self._beacon_gate.check(msg.auth_tag, sequence=msg.sequence, sec=stamp.sec,
                                         nanosec=stamp.nanosec)
        if reason is not None:
            self._reporter.report(KIND_CLOCK_REFUSED, topics.TIME_BEACON,
                                  f"time beacon t = {stamp.sec + stamp.nanosec * 1e-9:.6g} s, sequence "
                                  f"{msg.sequence} refused: {reason}")
            return
        self._on_clock(Clock(clock=stamp))

    def set_time_ns(self, t_ns: int) -> None:
        """Set every attached clock to sim time ``t_ns`` (lock-step grants)."""
        self.now_ns = int(t_ns)
        self._time.clock_callback(Clock(clock=ns_to_time_msg(int(t_ns))))

    # ----- entities -----------------------------------------------------------------------------------
    def publisher(self, msg_type: Any, topic: str, qos: Any, **kwargs: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos, **kwargs)

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[[Any], None], qos: Any, *,
                  phase: int) -> None:
        """Call ``callback(msg)`` for every message on ``topic``, one DDS reader per process and topic (every
        node of a grouped process shares it, in subscription order). Real time: as messages arrive. Lock-step:
        at the start of ``phase`` of each step (:meth:`pvq_nodes.ros.lockstep.StepDriver.shared_inputs`)."""
        entry = self._shared.get(topic)
        if entry is not None:
            entry[1].append(callback)
            return
        callbacks: list[Callable[[Any], None]] = [callback]

        def fan_out(msg: Any) -> None:
            for each in callbacks:
                each(msg)

        if self.lockstep:
            inputs = self.stepper.shared_inputs(phase)
            sub = inputs.subscribe(topic, msg_type, topic, fan_out, qos)
        else:
            sub = self.node.create_subscription(msg_type, topic, fan_out, qos,
                                                event_callbacks=lean_subscription_events())
            # many writers (the injections) or many readers behind it (a group's grid state): every queued
            # sample is taken before the timers of the same wake-up run
            setattr(sub, DRAIN_EACH_WAKE, True)
        self._shared[topic] = (sub, callbacks)

    def injections(self) -> "InjectionOutbox":
        """The process' :class:`InjectionOutbox` (made, with its writer, by the first device that asks)."""
        if self._outbox is None:
            self._outbox = InjectionOutbox(self)
        return self._outbox

    def flush_injections(self) -> int:
        """Publish the injections the outbox holds (the lock-step driver, before it waits for the
        acknowledgements); returns how many entries went out."""
        return self._outbox.flush() if self._outbox is not None else 0

    def shared_readers(self, topic: str) -> int:
        """How many callbacks the plane's one reader of ``topic`` feeds (0: none)."""
        entry = self._shared.get(topic)
        return len(entry[1]) if entry is not None else 0


class InjectionOutbox:
    """The process' writer of ``/physics/injections`` (``pvq_msgs/PowerInjections``).

    :meth:`put` takes a device's injection of its model step. Real time: published at once, one entry per
    message. Lock-step: held until :meth:`flush`, which the process' step driver calls after its phase's timers
    ran, so a step costs one message per process instead of one per device; entries keep their put order, so a
    reader that applies them in order ends with every device's latest.
    """

    def __init__(self, plane: PhysicsPlane) -> None:
        self._plane = plane
        self._pub = plane.node.create_publisher(PowerInjections, topics.PHYSICS_INJECTIONS, PHYSICS_QOS,
                                                event_callbacks=lean_publisher_events())
        self._inverters: list[PowerInjection] = []
        self._loads: list[PowerInjection] = []

    def put(self, entry: PowerInjection, *, load: bool) -> None:
        """Send ``entry``: a meter's draw (``load``) or a plant's injection."""
        (self._loads if load else self._inverters).append(entry)
        if not self._plane.lockstep:
            self.flush()

    def flush(self) -> int:
        """Publish what :meth:`put` holds in one message, stamped with the time of its entries' step (in
        lock-step all have one); returns the number of entries sent."""
        count = len(self._inverters) + len(self._loads)
        if not count:
            return 0
        msg = PowerInjections()
        msg.header.stamp = (self._loads or self._inverters)[-1].header.stamp
        msg.header.frame_id = self._plane.node.get_name()
        msg.inverters, msg.loads = self._inverters, self._loads
        self._inverters, self._loads = [], []
        self._pub.publish(msg)
        return count


def declare_plane_parameters(node: Node) -> tuple[str, int]:
    """``pace`` and ``physics_domain_id`` of ``node`` (declared once per node)."""
    pace = declare_string(node, "pace", "realtime", "realtime: the clock follows the wall clock; lockstep: it "
                          "waits for every node at every step (docs/lockstep.md)", choices=PACES)
    domain = declare_int(node, "physics_domain_id", SAME_DOMAIN,
                         "DDS domain of the physics plane (-1 = the SCADA domain)", min_value=SAME_DOMAIN,
                         max_value=232)
    return pace, domain


def physics_plane(node: Node, pace: str, domain_id: int, *, stepped: bool = True) -> PhysicsPlane:
    """The process' plane on ``domain_id`` (made now, named after ``node``, if it is the first); in lock-step
    with the process' :class:`~pvq_nodes.ros.lockstep.StepDriver` unless not ``stepped`` (the clock itself).

    :raises ValueError: a plane of this domain exists with another pace (one process, one pace)."""
    key = (domain_id, None if domain_id != SAME_DOMAIN else id(node.context))
    plane = _PLANES.get(key)
    if plane is not None and not plane.context.ok():      # an earlier rclpy session of this process
        _PLANES.pop(key)
        plane = None
    if plane is None:
        plane = _PLANES[key] = PhysicsPlane(domain_id, node, pace)
        if plane.lockstep and stepped:
            from .lockstep import StepDriver          # lockstep imports this module
            plane.stepper = StepDriver(plane)
    elif plane.pace != pace:
        raise ValueError(f"pace {pace!r} differs from the {plane.pace!r} of this process' other nodes")
    return plane


def open_planes() -> list[PhysicsPlane]:
    """Every plane of this process with a node of its own (those nodes go into the process' executor)."""
    return [plane for plane in _PLANES.values() if plane.separate]


def forget_plane(owner: Node) -> None:
    """``owner`` is being destroyed: a plane that is ``owner`` itself is no longer the process' plane."""
    for key, plane in list(_PLANES.items()):
        if plane.node is owner:
            _PLANES.pop(key)


def ns_of(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` in ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
