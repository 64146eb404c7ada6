"""The ``+PATCH`` suffixes of a scale point: patches of rclpy / pvq_nodes applied in the node processes.

``bench_scale.py --as-node PATCHES -m MODULE ARGS`` applies them, then runs the node module. Each patch measures
one proposed change (or a peer) in the real system before anyone changes pvq_nodes; its docstring is the text
the RESULTS.md section shows for it. The dispatcher internals each patch touches are named in its docstring.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from typing import Any

#: The ``bench-phases`` figures of a dispatch (``+phases``) as they are shown, in cycle order.
PHASE_NAMES = ("read", "inputs", "solve", "commands", "publish", "cycle")


def _patch_nodefault() -> None:
    """Publishers and subscriptions created without ``event_callbacks`` get no default EventHandlers
    (incompatible QoS / type): two waitables fewer each in every wait of rclpy's executor."""
    import rclpy.node
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks

    create_subscription, create_publisher = rclpy.node.Node.create_subscription, rclpy.node.Node.create_publisher

    def subscription(self: Any, *args: Any, **kwargs: Any) -> Any:
        if kwargs.get("event_callbacks") is None:
            kwargs["event_callbacks"] = SubscriptionEventCallbacks(use_default_callbacks=False)
        return create_subscription(self, *args, **kwargs)

    def publisher(self: Any, *args: Any, **kwargs: Any) -> Any:
        if kwargs.get("event_callbacks") is None:
            kwargs["event_callbacks"] = PublisherEventCallbacks(use_default_callbacks=False)
        return create_publisher(self, *args, **kwargs)

    rclpy.node.Node.create_subscription = subscription
    rclpy.node.Node.create_publisher = publisher


def _patch_noparamsvc() -> None:
    """Nodes start without their parameter services (seven services fewer per node in every wait)."""
    import rclpy.node

    init = rclpy.node.Node.__init__

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("start_parameter_services", False)
        init(self, *args, **kwargs)

    rclpy.node.Node.__init__ = __init__


def _patch_rclpyexec() -> None:
    """rclpy's own single-threaded executor instead of pvq's LeanExecutor (``PVQ_EXECUTOR=rclpy``): the peer of
    the executor"""
    from pvq_nodes.ros.lean_executor import EXECUTOR_ENV

    os.environ[EXECUTOR_ENV] = "rclpy"


def _patch_eventsexec() -> None:
    """rclpy's experimental EventsExecutor (C++) instead of pvq's LeanExecutor (``PVQ_EXECUTOR=events``): the
    other peer of the executor"""
    from pvq_nodes.ros.lean_executor import EXECUTOR_ENV

    os.environ[EXECUTOR_ENV] = "events"


def _patch_nopreread() -> None:
    """The dispatcher reads its telemetry at the ticks only (``pre_read_lead_s`` 0 instead of 0.05 s): the peer
    of the read before each tick."""
    import pvq_nodes.ros.params as params

    declare_double = params.declare_double

    def patched(node: Any, name: str, default: float, *args: Any, **kwargs: Any) -> float:
        return declare_double(node, name, 0.0 if name == "pre_read_lead_s" else default, *args, **kwargs)

    params.declare_double = patched   # before the node module's own import of it (runpy runs it afresh)


def _patch_rclpyconv() -> None:
    """The dispatcher converts its telemetry and commands through rclpy's message classes instead of
    :mod:`pvq_nodes.ros.cdr` (the raw take / raw publish of the at-tick reads and the commands): the peer of
    the codec."""
    import pvq_nodes.ros.cdr as cdr
    import pvq_nodes.ros.sampled as sampled

    def no_codec(msg_type: Any) -> None:
        return None

    cdr.codec_for = no_codec          # before the node module's own import of it (runpy runs it afresh)
    sampled.codec_for = no_codec


def _patch_rosbagsconv() -> None:
    """The dispatcher decodes its telemetry and encodes its commands with rosbags' CDR serialiser (a typestore's
    ``deserialize_cdr`` / ``serialize_cdr``) instead of :mod:`pvq_nodes.ros.cdr`: the other peer of the codec.
    Replaces ``codec_for`` in ``pvq_nodes.ros.cdr`` and ``pvq_nodes.ros.sampled`` by one returning a
    ``MessageCodec`` look-alike (``decode``, ``new``, ``encode``)."""
    import pvq_nodes.ros.cdr as cdr
    import pvq_nodes.ros.sampled as sampled

    from .rosbags_codec import rosbags_codec_for

    cdr.codec_for = rosbags_codec_for      # before the node module's own import of it (runpy runs it afresh)
    sampled.codec_for = rosbags_codec_for


def _patch_phases() -> None:
    """Times the dispatcher's cycle by phase and prints one ``bench-phases`` line per dispatch to its log:
    the telemetry read at the tick, building the OPF inputs, the OPF solve, publishing the commands and
    setpoint (wall ms). Measures only; changes nothing the dispatcher does."""
    import rclpy.publisher
    import pvq_nodes.core.dispatch as dispatch
    import pvq_nodes.core.opf as opf
    import pvq_nodes.ros.sampled as sampled

    state: dict[str, Any] = {"read_end": 0.0, "read_ms": 0.0, "t_end": 0.0, "publish_ms": None, "row": None}
    read, build, solve, run = (sampled.SampledInputs.read, dispatch.Dispatcher.build_inputs,
                               opf.OpfProblem.solve, dispatch.Dispatcher.dispatch)
    publish = rclpy.publisher.Publisher.publish

    def timed_read(self: Any) -> Any:
        t = time.perf_counter()
        try:
            return read(self)
        finally:
            state["read_end"] = time.perf_counter()
            state["read_ms"] = (state["read_end"] - t) * 1e3

    def timed(name: str, function: Any) -> Any:
        def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return function(self, *args, **kwargs)
            finally:
                if state["row"] is not None:
                    state["row"][name] = (time.perf_counter() - t) * 1e3
        return wrapper

    def timed_dispatch(self: Any, *args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        tick_read = state["read_ms"] if t - state["read_end"] < 0.002 else 0.0
        state["row"] = {"read": tick_read}
        try:
            return run(self, *args, **kwargs)
        finally:
            state["t_end"] = time.perf_counter()
            state["row"]["dispatch"] = (state["t_end"] - t) * 1e3
            state["publish_ms"] = 0.0

    def timed_publish(self: Any, msg: Any) -> Any:
        t = time.perf_counter()
        try:
            return publish(self, msg)
        finally:
            if state["publish_ms"] is not None:
                if type(msg).__name__ == "DispatcherStatus":
                    row = state["row"]
                    row["publish"] = state["publish_ms"]           # in Publisher.publish
                    row["commands"] = (t - state["t_end"]) * 1e3    # building, signing and publishing
                    row["cycle"] = float(getattr(msg, "cycle_ms", math.nan))
                    print("bench-phases " + json.dumps({k: round(v, 3) for k, v in row.items()}),
                          file=sys.stderr, flush=True)
                    state["publish_ms"] = None
                else:
                    state["publish_ms"] += (time.perf_counter() - t) * 1e3

    sampled.SampledInputs.read = timed_read
    dispatch.Dispatcher.build_inputs = timed("inputs", build)
    opf.OpfProblem.solve = timed("solve", solve)
    dispatch.Dispatcher.dispatch = timed_dispatch
    rclpy.publisher.Publisher.publish = timed_publish


PATCHES = {"nodefault": _patch_nodefault, "noparamsvc": _patch_noparamsvc, "rclpyexec": _patch_rclpyexec,
           "eventsexec": _patch_eventsexec, "nopreread": _patch_nopreread, "rclpyconv": _patch_rclpyconv,
           "rosbagsconv": _patch_rosbagsconv, "phases": _patch_phases}


def as_node(patches: str, argv: list[str]) -> int:
    """``bench_scale.py --as-node PATCHES -m MODULE ARGS``: apply the patches, then run the node module."""
    import runpy

    for name in filter(None, patches.split(",")):
        PATCHES[name]()
    if len(argv) < 2 or argv[0] != "-m":
        print(f"bench_scale --as-node: expected -m MODULE ARGS, got {argv[:2]}", file=sys.stderr)
        return 2
    sys.argv = [argv[1]] + argv[2:]
    runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
    return 0

