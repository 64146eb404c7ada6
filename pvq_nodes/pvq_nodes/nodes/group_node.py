"""group_node: several pvq nodes in one process, one executor, one ``/clock`` and one ``/grid/state`` subscription.

A feeder with hundreds of field devices cannot afford a Python process per device on a 2-core machine: each
process costs ~60 MB and its own ``/clock`` subscription, and a sim-time node receives every clock tick (200 per
sim second at the default 5 ms step). This executable builds the nodes named on its command line in one rclpy
context (one DDS participant), spins them in one executor, and drives all their clocks from a single ``/clock``
subscription. Topics, parameters and behaviour of every node are unchanged: each node is the same class with
the same name and reads its parameters from the same params file.

Usage (the launcher builds this command for the scenario option ``processes``)::

    python -m pvq_nodes.nodes.group_node --nodes inverter_bus3,inverter_bus5,meter_bus4 \\
        --ros-args --params-file params.yaml

Exit codes as :func:`pvq_nodes.ros.node_main.run_node`: 0 at a normal end, 2 on a configuration error of any
node (printed as ``<node>: error: ...``; no node of the group is left running). A node of the group that raises
in a callback ends the whole process, as it would end its own: a group shares its fate, which is why the
dispatcher, the feeder solver, the clock and the recorder are never grouped with field devices by the launcher.

Shared clock: every node's :class:`rclpy.time_source.TimeSource` subscribes to ``/clock`` when
``use_sim_time`` is true. After building each node but the first, its time source is detached from it (its
``/clock`` subscription destroyed) and its clock is attached to the first node's time source, so one callback
per tick sets the time of every clock of the process (rclpy's documented ``TimeSource.attach_clock``; the node
attribute ``_time_source`` is private rclpy API, checked by tests/ros/test_group_node.py).

Shared feeder state and telemetry timers: likewise one ``/grid/state`` subscription per group feeds every
device's callback (:func:`share_grid_state`), and one timer per telemetry period calls every device's telemetry
callback (:func:`share_telemetry_timers`).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.node import Node
from rclpy.timer import Timer

from pvq_nodes.core.scenario import NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK
from pvq_nodes.ros import topics
from pvq_nodes.ros.dds_profile import use_pvq_profile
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


def share_clock(host: Node, guest: Node) -> None:
    """Drive ``guest``'s clock from ``host``'s ``/clock`` subscription and drop ``guest``'s own."""
    guest_source = guest._time_source          # private rclpy API; see the module docstring
    guest_source.detach_node()
    host._time_source.attach_clock(guest.get_clock())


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


def build_group(names: list[str]) -> list[Node]:
    """Build every node of ``names`` (in the current rclpy context), share the first one's clock, one
    ``/grid/state`` subscription (:func:`share_grid_state`) and one telemetry timer per period
    (:func:`share_telemetry_timers`).

    :raises NodeConfigError: a node's parameters are invalid (the nodes built so far are destroyed).
    """
    nodes: list[Node] = []
    try:
        for name in names:
            try:
                node = node_class(name)(cli_args=["--ros-args", "-r", f"__node:={name}"])
            except NodeConfigError as exc:
                if exc.node_name is None:
                    exc.node_name = name
                raise
            if nodes:
                share_clock(nodes[0], node)
            nodes.append(node)
        fed = share_grid_state(nodes)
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
    ros_args = rclpy.utilities.remove_ros_args(argv)
    options = parser.parse_args(ros_args[1:])
    try:
        names = parse_node_list(options.nodes)
    except ValueError as exc:
        print(f"group_node: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    use_pvq_profile()
    try:
        rclpy.init(args=argv)
    except RuntimeError as exc:                 # rcl cannot parse the params file or the --ros-args
        print(f"group_node: error: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return EXIT_CONFIG
    return serve(lambda: build_group(names), process_name="group_node", what="group_node")


if __name__ == "__main__":
    sys.exit(main())
