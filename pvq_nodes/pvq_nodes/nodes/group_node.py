"""group_node: several pvq nodes in one process, one executor, one ``/clock`` and one ``/grid/state`` subscription.

Usage (the launcher builds this command for the scenario option ``processes``)::

    python -m pvq_nodes.nodes.group_node --nodes inverter_bus3,inverter_bus5,meter_bus4 [--lean] \\
        --ros-args --params-file params.yaml

Every node keeps its class, name, topics and parameters; with ``--lean`` (``processes.device_services: false``,
the default) the device nodes have no parameter or type-description services and no ``/rosout`` writer. Exit
codes as :func:`pvq_nodes.ros.node_main.run_node` (2 on a configuration error of any node, printed as
``<node>: error: ...``); a node that raises in a callback ends the whole group. Why and how the subscriptions
and timers are shared: docs/rclpy.md.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from rclpy.time_source import TimeSource
from rclpy.timer import Timer

from pvq_nodes.core.names import NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK
from pvq_nodes.ros import topics
from pvq_nodes.process.contract import use_pvq_profile
from pvq_nodes.process.realtime import apply_batch_from_environment
from pvq_nodes.ros.node_main import NodeConfigError, destroy_nodes, serve

EXIT_OK = 0
EXIT_CONFIG = 2

_INVERTER = re.compile(r"inverter_bus\d+")
_METER = re.compile(r"meter_bus\d+")
_SINGLE_NODES = {
    NODE_FEEDER_SOLVER: ("feeder_solver_node", "FeederSolverNode"),
    NODE_OPF_DISPATCHER: ("opf_dispatcher_node", "OpfDispatcherNode"),
    NODE_RECORDER: ("recorder_node", "RecorderNode"),
    NODE_SCENARIO_CLOCK: ("scenario_clock_node", "ScenarioClockNode"),
}


#: rclpy's options of a device node in a lean group: its own topics, and no services or /rosout writer (each
#: node's six parameter services and type-description service are 14 endpoints that every participant of the
#: domain discovers; 184 device nodes made them some 2,600)
LEAN_DEVICE_OPTIONS: dict[str, object] = {"start_parameter_services": False, "enable_rosout": False}
LEAN_DEVICE_OVERRIDES = (("start_type_description_service", False),)


def node_class(name: str) -> Callable[..., Node]:
    """The node class that runs the node called ``name`` (``inverter_bus<N>``, ``meter_bus<N>``, ...).

    :raises ValueError: a name no pvq node has.
    """
    if _INVERTER.fullmatch(name):
        module, cls = "inverter_node", "InverterNode"
    elif _METER.fullmatch(name):
        module, cls = "load_meter_node", "LoadMeterNode"
    elif name in _SINGLE_NODES:
        module, cls = _SINGLE_NODES[name]
    else:
        raise ValueError(f"no pvq node is called {name!r} (inverter_bus<N>, meter_bus<N>, "
                         f"{', '.join(sorted(_SINGLE_NODES))})")
    return getattr(importlib.import_module(f"pvq_nodes.nodes.{module}"), cls)


def parse_node_list(text: str) -> list[str]:
    """``"a,b,c"`` -> ``["a", "b", "c"]``; every name known and none repeated.

    :raises ValueError: empty list, unknown or repeated name.
    """
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise ValueError("--nodes needs at least one node name")
    seen: set[str] = set()
    for name in names:
        node_class(name)
        if name in seen:
            raise ValueError(f"--nodes names {name!r} twice")
        seen.add(name)
    return names


def _is_time_source_feed(sub: Subscription) -> bool:
    """Whether ``sub`` is a :class:`TimeSource`'s ``/clock`` subscription (not, say, a recorder's)."""
    return getattr(sub.callback, "__func__", None) is TimeSource.clock_callback


def share_clock(nodes: list[Node]) -> TimeSource:
    """Drive every node's clock from one :class:`TimeSource` on the first node; returns it.

    rclpy's public time-source API only: the shared source subscribes to ``/clock`` when the first node uses sim
    time and sets every attached clock per message; the nodes' own time sources' ``/clock`` subscriptions are
    destroyed (a node's other ``/clock`` subscriptions, such as a recorder's, stay).
    """
    shared = TimeSource(node=nodes[0])
    for node in nodes:
        shared.attach_clock(node.get_clock())
        for sub in [s for s in node.subscriptions if _is_time_source_feed(s) and s.callback.__self__ is not shared]:
            node.destroy_subscription(sub)
    return shared


def call_each(callbacks: Sequence[Callable[..., None]]) -> Callable[..., None]:
    """One callback that calls every one of ``callbacks`` with its arguments, in order (rclpy sees a
    message-only subscription callback and a timer callback without ``TimerInfo``)."""
    chain = tuple(callbacks)

    def call(*args: object) -> None:
        for callback in chain:
            callback(*args)

    return call


def share_grid_state(nodes: list[Node]) -> int:
    """Feed every node's ``/grid/state`` callback from one subscription; returns how many nodes it feeds.

    The first node's subscription is kept and its callback replaced by one that calls every node's own callback
    with the same message, in build order; the other nodes' subscriptions are destroyed. Every device still
    reads its bus voltage from every state (same QoS, same messages), but the process takes and deserialises
    each state once instead of once per device (at 1,000 buses a 36 kB message, 10 times a second).
    """
    feeds = [(node, sub) for node in nodes for sub in node.subscriptions if sub.topic_name == topics.GRID_STATE]
    if len(feeds) < 2:
        return len(feeds)
    shared = call_each([sub.callback for _, sub in feeds])    # the devices' callbacks take the message only
    for node, sub in feeds[1:]:
        node.destroy_subscription(sub)
    feeds[0][1].callback = shared
    return len(feeds)


def share_telemetry_timers(nodes: list[Node]) -> int:
    """Drive the telemetry of every device with the same period from one timer; returns the timers dropped.

    A device's ``telemetry_timer`` (inverters and meters) runs on sim time from its creation. A group is built
    before the clock starts (sim time 0), so its devices' timers of one period fire at the same instants anyway;
    a group restarted mid-run ticks on its first device's phase. The first such timer is kept and calls every
    device's own callback, in build order; the others are destroyed. Per tick, rclpy's executor then
    takes, checks (``inspect.signature`` of the callback, every time) and runs one timer instead of one per
    device.
    """
    by_period: dict[int, list[tuple[Node, Timer]]] = {}
    for node in nodes:
        timer = getattr(node, "telemetry_timer", None)
        if isinstance(timer, Timer):
            by_period.setdefault(timer.timer_period_ns, []).append((node, timer))
    dropped = 0
    for timers in by_period.values():
        if len(timers) < 2:
            continue
        shared = call_each([timer.callback for _, timer in timers])
        host_timer = timers[0][1]
        for node, timer in timers[1:]:
            node.destroy_timer(timer)
            node.telemetry_timer = host_timer
            dropped += 1
        host_timer.callback = shared
    return dropped


def build_group(names: list[str], *, lean: bool = False) -> list[Node]:
    """Build every node of ``names`` (in the current rclpy context; with ``lean`` the devices with
    :data:`LEAN_DEVICE_OPTIONS`), share one clock (:func:`share_clock`), one ``/grid/state`` subscription
    (:func:`share_grid_state`) and one telemetry timer per period (:func:`share_telemetry_timers`).

    :raises NodeConfigError: a node's parameters are invalid (the nodes built so far are destroyed).
    """
    nodes: list[Node] = []
    try:
        for name in names:
            try:
                options: dict[str, object] = {}
                if lean and (_INVERTER.fullmatch(name) or _METER.fullmatch(name)):
                    options = {**LEAN_DEVICE_OPTIONS,
                               "parameter_overrides": [Parameter(k, value=v) for k, v in LEAN_DEVICE_OVERRIDES]}
                node = node_class(name)(cli_args=["--ros-args", "-r", f"__node:={name}"], **options)
            except NodeConfigError as exc:
                if exc.node_name is None:
                    exc.node_name = name
                raise
            nodes.append(node)
        if len(nodes) > 1 and any(node.get_parameter("use_sim_time").value for node in nodes):
            share_clock(nodes)      # (pvq's device nodes take their time from the physics plane instead)
        fed = share_grid_state(nodes)
        plane = getattr(nodes[0], "physics", None) if nodes else None
        if plane is not None:                      # pvq's devices share the physics plane's reader instead
            fed = max(fed, plane.shared_readers(topics.GRID_STATE))
        dropped = share_telemetry_timers(nodes)
        if nodes:
            nodes[0].get_logger().info(f"group of {len(nodes)} nodes: one /clock subscription, one /grid/state "
                                       f"subscription for {fed} devices, {dropped} telemetry timers merged")
    except BaseException:
        destroy_group(nodes)
        raise
    return nodes


#: Close and destroy every node of a group, last built first.
destroy_group = destroy_nodes


def main(args: list[str] | None = None) -> int:
    """Console script ``group_node``."""
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog="group_node", description="several pvq nodes in one process")
    parser.add_argument("--nodes", required=True, help="comma-separated node names, e.g. inverter_bus3,meter_bus4")
    parser.add_argument("--lean", action="store_true",
                        help="device nodes without parameter and type-description services or a /rosout writer")
    ros_args = rclpy.utilities.remove_ros_args(argv)
    options = parser.parse_args(ros_args[1:])
    try:
        names = parse_node_list(options.nodes)
    except ValueError as exc:
        print(f"group_node: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    apply_batch_from_environment("group_node")
    use_pvq_profile()
    try:
        rclpy.init(args=argv)
    except RuntimeError as exc:                 # rcl cannot parse the params file or the --ros-args
        print(f"group_node: error: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return EXIT_CONFIG
    return serve(lambda: build_group(names, lean=options.lean), process_name="group_node", what="group_node")


if __name__ == "__main__":
    sys.exit(main())
