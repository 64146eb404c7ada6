"""The launcher's view of the ROS graph during a run: who has joined, what the recorder subscribes to, sim time.

A hidden rclpy node (:class:`GraphWatcher`) that runs in a child process of the launcher
(:class:`RemoteGraphWatcher`, news as JSON lines on a pipe), so that the launcher itself holds no DDS
participant (docs/launcher.md, "The graph watcher"). rclpy is imported in the child only.
"""

from __future__ import annotations

import faulthandler
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Mapping, NoReturn, Sequence

from pvq_nodes.core.names import NODE_RECORDER
from pvq_nodes.process.contract import STACK_DUMP_SIGNAL, STACK_DUMP_WAIT_S, use_pvq_profile
from pvq_nodes.process.leave import leave_process
from pvq_nodes.ros import topics

from .network_actions import TestHostError
from .supervisor import ProcessDied

__all__ = [
    "GRAPH_WATCHER_CLOSE_S",
    "GRAPH_WATCHER_NAME",
    "GraphWatcher",
    "RemoteGraphWatcher",
    "WatchedTime",
    "graph_watcher_main",
]


class WatchedTime:
    """The sim time and progress a graph watcher has seen (shared by the in-process and the child watcher)."""

    def __init__(self) -> None:
        self.progress_s: float | None = None
        self._progress_wall_s = 0.0
        self.first_progress: tuple[float, float] | None = None  # (sim s, monotonic s)
        self.clock_s: float | None = None

    def _book_progress(self, t_s: float, wall_s: float) -> None:
        self.progress_s = t_s
        self._progress_wall_s = wall_s
        if self.first_progress is None:
            self.first_progress = (t_s, wall_s)

    def _book_clock(self, t_s: float) -> None:
        self.clock_s = t_s if self.clock_s is None else max(self.clock_s, t_s)

    @property
    def sim_time_s(self) -> float | None:
        """The latest sim time seen on /clock or /scenario/progress (``None`` before either)."""
        seen = [t for t in (self.clock_s, self.progress_s) if t is not None]
        return max(seen) if seen else None

    def measured_rtf(self) -> float | None:
        """Sim seconds per wall second between the first and the latest progress message (None: too early)."""
        if self.first_progress is None or self.progress_s is None:
            return None
        sim0, wall0 = self.first_progress
        wall = self._progress_wall_s - wall0
        return (self.progress_s - sim0) / wall if wall > 0.5 else None


class GraphWatcher(WatchedTime):
    """A hidden rclpy node in a context of its own: graph checks, ``/scenario/progress`` and, with
    ``watch_clock``, ``/clock`` (sim time to the clock step). Not a sim-time node itself."""

    #: At most this many further ready callbacks are taken per :meth:`spin` (``/clock`` comes at 1 / clock_step).
    SPIN_BATCH = 50

    def __init__(self, domain_id: int, *, watch_clock: bool = False) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64

        super().__init__()
        use_pvq_profile()
        self._context = Context()
        rclpy.init(args=[], context=self._context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(f"_pvq_launcher_{os.getpid()}", context=self._context, start_parameter_services=False,
                         enable_rosout=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)  # compatible with any publisher
        self.node.create_subscription(Float64, topics.SCENARIO_PROGRESS, self.on_progress, qos)
        self._messages = 0
        if watch_clock:
            from rosgraph_msgs.msg import Clock

            from pvq_nodes.ros.qos import CLOCK_QOS
            self.node.create_subscription(Clock, topics.CLOCK, self.on_clock, CLOCK_QOS)

    def on_progress(self, msg: Any) -> None:
        self._messages += 1
        self._book_progress(float(msg.data), time.monotonic())

    def on_clock(self, msg: Any) -> None:
        self._messages += 1
        self._book_clock(float(msg.clock.sec) + float(msg.clock.nanosec) * 1e-9)

    def spin(self, timeout_s: float) -> None:
        """Take the callbacks that are ready (waiting up to ``timeout_s`` for the first)."""
        self._executor.spin_once(timeout_sec=timeout_s)
        for _ in range(self.SPIN_BATCH):
            before = self._messages
            self._executor.spin_once(timeout_sec=0.0)
            if self._messages == before:
                return

    def node_names(self) -> set[str]:
        return {name for name, _ns in self.node.get_node_names_and_namespaces()}

    def subscribed_topics(self, node_name: str) -> set[str]:
        try:
            return {t for t, _types in self.node.get_subscriber_names_and_types_by_node(node_name, "/")}
        except Exception:  # noqa: BLE001 - the node left the graph between the two calls
            return set()

    def published_topics(self, node_name: str) -> set[str]:
        try:
            return {t for t, _types in self.node.get_publisher_names_and_types_by_node(node_name, "/")}
        except Exception:  # noqa: BLE001 - the node left the graph, or has not joined it yet
            return set()

    def close(self) -> None:
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._context.try_shutdown()


#: Name of the child process of :class:`RemoteGraphWatcher` in messages, and its log file ``logs/<name>.log``.
GRAPH_WATCHER_NAME = "launcher_graph_watcher"
#: How often the child watcher looks at the ROS graph (node names, the recorder's subscriptions).
GRAPH_POLL_S = 0.1
#: How long the child watcher has to end after its pipe closed before its stacks are asked and it is killed.
GRAPH_WATCHER_CLOSE_S = 5.0


class RemoteGraphWatcher(WatchedTime):
    """:class:`GraphWatcher` in a child process, read through a pipe of JSON lines. Every run watches through
    one, so that the launcher itself holds no DDS participant: the child leaves without a DDS teardown (one
    can block for good inside Fast DDS, see :mod:`pvq_nodes.process.leave`), and anything else that keeps it
    alive is ended by :meth:`close`'s SIGKILL. It is also a fresh interpreter whose participant is its first, made after the
    test hosts exist, so it reaches their bridge.

    Same interface as :class:`GraphWatcher` as far as the run uses it; :meth:`subscribed_topics` knows the
    nodes named in ``subscriptions_of`` only, :meth:`published_topics` those in ``publications_of``. The child ends when its stdin closes (:meth:`close`, or the
    launcher's death) and ignores SIGINT (it is in a process group of its own anyway).
    """

    def __init__(self, domain_id: int, *, watch_clock: bool, env: Mapping[str, str], log_path: Path,
                 subscriptions_of: Sequence[str] = (NODE_RECORDER,), publications_of: Sequence[str] = (),
                 python: str | None = None) -> None:
        super().__init__()
        code = (f"import sys; from pvq_nodes.launch.graph_watcher import graph_watcher_main; "
                f"sys.exit(graph_watcher_main({int(domain_id)}, {bool(watch_clock)}, {list(subscriptions_of)!r}, "
                f"{list(publications_of)!r}))")
        self._log_path = Path(log_path)
        self._log_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(self._log_path, "ab") as log:
                self._proc = subprocess.Popen([python or sys.executable, "-c", code], stdin=subprocess.PIPE,
                                              stdout=subprocess.PIPE, stderr=log, env=dict(env), process_group=0,
                                              close_fds=True)
        except OSError as exc:
            raise TestHostError(f"cannot start the launcher's graph watcher ({self._log_path}): {exc}") from None
        self._lock = threading.Lock()
        self._news = threading.Event()
        self._nodes: set[str] = set()
        self._subscriptions: dict[str, set[str]] = {}
        self._publications: dict[str, set[str]] = {}
        self._closing = False
        self._reader = threading.Thread(target=self._read, name="pvq-graph-watcher", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._proc.stdout is not None
        for raw in self._proc.stdout:
            try:
                update = json.loads(raw)
            except ValueError:
                continue
            with self._lock:
                if "clock" in update:
                    self._book_clock(float(update["clock"]))
                if "progress" in update:
                    self._book_progress(float(update["progress"]), float(update["progress_wall_s"]))
                if "nodes" in update:
                    self._nodes = set(update["nodes"])
                if "subscriptions" in update:
                    self._subscriptions = {k: set(v) for k, v in update["subscriptions"].items()}
                if "publications" in update:
                    self._publications = {k: set(v) for k, v in update["publications"].items()}
            self._news.set()
        self._news.set()

    def spin(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for news from the child.

        :raises ProcessDied: the child has ended (its log's last lines are quoted).
        """
        self._news.wait(timeout_s)
        self._news.clear()
        code = self._proc.poll()
        if code is not None and not self._closing:
            try:
                tail = [ln for ln in self._log_path.read_text(errors="replace").splitlines() if ln.strip()][-8:]
            except OSError:
                tail = []
            raise ProcessDied(GRAPH_WATCHER_NAME, code, tail)

    def node_names(self) -> set[str]:
        with self._lock:
            return set(self._nodes)

    def subscribed_topics(self, node_name: str) -> set[str]:
        with self._lock:
            return set(self._subscriptions.get(node_name, ()))

    def published_topics(self, node_name: str) -> set[str]:
        with self._lock:
            return set(self._publications.get(node_name, ()))

    def close(self) -> None:
        """End the child (stdin closed; SIGKILL after 5 s) and reap it."""
        self._closing = True
        try:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=GRAPH_WATCHER_CLOSE_S)
        except subprocess.TimeoutExpired:  # its DDS teardown hangs: its stacks to its log, then SIGKILL
            try:
                with open(self._log_path, "ab") as log:
                    log.write(f"---- pvq run: the graph watcher did not end {GRAPH_WATCHER_CLOSE_S:g} s after "
                              f"its pipe closed; its threads follow, then SIGKILL ----\n".encode())
                self._proc.send_signal(STACK_DUMP_SIGNAL)
                self._proc.wait(timeout=STACK_DUMP_WAIT_S)
            except (OSError, subprocess.TimeoutExpired):
                pass
            self._proc.kill()
            self._proc.wait(timeout=30.0)
        self._reader.join(timeout=5.0)


def graph_watcher_main(domain_id: int, watch_clock: bool, subscriptions_of: Sequence[str],
                       publications_of: Sequence[str] = ()) -> NoReturn:
    """The child of :class:`RemoteGraphWatcher`: a :class:`GraphWatcher`, its news as JSON lines on stdout
    (``clock``; ``progress`` with ``progress_wall_s``, the monotonic time it arrived, a clock shared by the
    processes of one machine; ``nodes``; ``subscriptions``; ``publications``), each only when it changed; ends
    at EOF on stdin."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)  # asked by close() if it hangs
    watcher = GraphWatcher(domain_id, watch_clock=watch_clock)
    sent: dict[str, Any] = {}
    next_graph_s = 0.0
    try:
        while True:
            watcher.spin(0.01)
            news: dict[str, Any] = {}
            if watcher.clock_s is not None and watcher.clock_s != sent.get("clock"):
                news["clock"] = watcher.clock_s
            if watcher.progress_s is not None and watcher.progress_s != sent.get("progress"):
                news["progress"], news["progress_wall_s"] = watcher.progress_s, watcher._progress_wall_s
            if time.monotonic() >= next_graph_s:
                next_graph_s = time.monotonic() + GRAPH_POLL_S
                nodes = sorted(watcher.node_names())
                if nodes != sent.get("nodes"):
                    news["nodes"] = nodes
                subscriptions = {name: sorted(watcher.subscribed_topics(name)) for name in subscriptions_of}
                if subscriptions != sent.get("subscriptions"):
                    news["subscriptions"] = subscriptions
                publications = {name: sorted(watcher.published_topics(name)) for name in publications_of}
                if publications != sent.get("publications", {}):
                    news["publications"] = publications
            if news:
                sent.update(news)
                sys.stdout.write(json.dumps(news) + "\n")
                sys.stdout.flush()
            readable, _, _ = select.select([sys.stdin], [], [], 0.0)
            if readable and not os.read(sys.stdin.fileno(), 4096):
                break     # EOF: the launcher closed the pipe or ended
    except BrokenPipeError:
        pass
    leave_process(0)      # no DDS teardown: its removals could deadlock a node (docs/launcher.md)
