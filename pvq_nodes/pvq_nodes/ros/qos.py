"""QoS profiles of the pvq graph, every policy spelled out.

Telemetry: best-effort, short queue (polled readers keep the newest sample only); commands and setpoints:
reliable, transient-local (readers keep 5, the dispatcher's writers 1); feeder state and status: reliable;
link-state reports: reliable, keep-last 20, transient-local; security events: reliable, transient-local, keep-last
100; the physics plane and the lock-step grants: reliable, volatile (in lock-step every pvq writer and reader
is reliable). The reasons: docs/msgpath.md ("QoS profiles").
"""

from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)

#: The time beacons: best effort as /clock, but a few deep, so that a burst of refused fakes between two
#: genuine beacons does not push the genuine one out of the reader's queue.
TIME_BEACON_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=8,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)

TELEMETRY_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
    liveliness=LivelinessPolicy.AUTOMATIC,
)

POLLED_TELEMETRY_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
    liveliness=LivelinessPolicy.AUTOMATIC,
)

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
    liveliness=LivelinessPolicy.AUTOMATIC,
)

#: the distributed controller's agent messages: every round's message to every peer, kept until read
AGENT_EXCHANGE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=64,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
    liveliness=LivelinessPolicy.AUTOMATIC,
)

COMMAND_WRITER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
    liveliness=LivelinessPolicy.AUTOMATIC,
)

STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

#: security events: reliable, and kept for late joiners (a `pvq topic echo` started after the first ones)
SECURITY_EVENTS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: link-state reports: kept for a reader matched late (a node's first report goes out at its first tick, maybe
#: before the writer has matched a reader that already sees it; a late `pvq topic echo` gets the states too)
LINK_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=20,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: The physics plane's ``/physics/injections``: every device process writes it, in real time once per device and
#: model step, so the queue holds many devices' steps (a keyless topic's depth counts every writer's samples).
PHYSICS_INJECTIONS_DEPTH = 1000
PHYSICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=PHYSICS_INJECTIONS_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

STEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

STEP_ACK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)


def reliable(profile: QoSProfile) -> QoSProfile:
    """A reliable copy of ``profile`` (lock-step: every writer waits for its readers' acknowledgements)."""
    copy = QoSProfile(history=profile.history, depth=profile.depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=profile.durability, liveliness=profile.liveliness)
    copy.deadline = profile.deadline
    copy.liveliness_lease_duration = profile.liveliness_lease_duration
    return copy


def with_deadline(profile: QoSProfile, deadline_s: float, lease_s: float | None = None) -> QoSProfile:
    """A copy of ``profile`` with a deadline (and optionally a liveliness lease) for link supervision."""
    copy = QoSProfile(
        history=profile.history, depth=profile.depth, reliability=profile.reliability,
        durability=profile.durability, liveliness=profile.liveliness,
    )
    copy.deadline = Duration(seconds=deadline_s)
    if lease_s is not None:
        copy.liveliness_lease_duration = Duration(seconds=lease_s)
    return copy


def lean_subscription_events(**callbacks: object) -> SubscriptionEventCallbacks:
    """Event callbacks of a high-rate subscription: only those given, none of rclpy's defaults.

    By default rclpy gives every subscription and publisher two event handlers (warnings on an incompatible QoS
    and an incompatible type), and its executor rebuilds its wait set over every handler on every wake-up: with
    a hundred telemetry topics in one process that was most of its CPU (benchmarks/RESULTS.md, scale). pvq's
    own writers and readers take their QoS from this module, so those warnings cannot fire between them; the
    command and link-supervision paths keep the defaults."""
    return SubscriptionEventCallbacks(use_default_callbacks=False, **callbacks)  # type: ignore[arg-type]


def lean_publisher_events(**callbacks: object) -> PublisherEventCallbacks:
    """:func:`lean_subscription_events` for a high-rate publisher."""
    return PublisherEventCallbacks(use_default_callbacks=False, **callbacks)  # type: ignore[arg-type]
