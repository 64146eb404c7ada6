"""QoS profiles of the pvq graph, every policy spelled out.

* Telemetry is a periodic measurement: the newest sample matters, an old one is worth little, so it is
  best-effort with a short queue. (A RELIABLE link hides loss by retransmitting; SCADA telemetry over a lossy
  link should show the loss.) Its deadline is set per link by the subscriber from the telemetry period.
  A reader that polls at its own instants (``POLLED_TELEMETRY_QOS``) keeps only the newest sample: a poll
  reads the present value, as a SCADA master reads an outstation's registers.
* Commands and setpoints are sparse and each one matters: reliable, transient-local so that a late-joining
  (or restarted) inverter gets the last command in force. Readers keep 5 (a burst -- e.g. a rogue's -- is
  seen and counted, not overwritten in the queue); the dispatcher's writers keep 1 (``COMMAND_WRITER_QOS``),
  so a late joiner gets only the command in force, not a replay of older, expired ones.
* Feeder state is the physics coupling between processes of the emulation, not a SCADA link: reliable.
* Status is for people and recorders: reliable, transient-local depth 1 so `topic echo` sees the latest.
* Link state reports (the fault layer's) are events: reliable, keep-last 20 so a burst of changes of several
  links is not collapsed, volatile (a late joiner gets the next periodic report, within 1 s of sim time).
"""

from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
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

COMMAND_WRITER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
    liveliness=LivelinessPolicy.AUTOMATIC,
)

STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

LINK_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=20,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)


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
