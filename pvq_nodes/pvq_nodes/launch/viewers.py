"""Live viewers beside a run: ``pvq run --hmi [HOST:]PORT`` and ``--foxglove [HOST:]PORT``.

:func:`viewers` starts each asked-for viewer as its own process (``python -m pvq_nodes hmi`` / ``foxglove``) on
the run's domain before the run starts, so it sees the graph come up, and ends it (SIGINT, then SIGKILL) when
the run is over (or, through ``PVQ_LAUNCHER_PID``, when this process dies). A viewer is an ordinary
subscriber: it holds no writer back, and if it fails the run goes on. Its lines go to stderr beside the run's.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from typing import Iterator, Sequence

from pvq_nodes.core.scenario import Scenario
from pvq_nodes.process.contract import LAUNCHER_PID_ENV, launch_environment

__all__ = ["viewer_commands", "viewers"]

STOP_TIMEOUT_S = 10.0


def viewer_commands(scenario: Scenario, *, hmi: tuple[str, int] | None = None,
                    foxglove: tuple[str, int] | None = None, python: str | None = None) -> list[list[str]]:
    """The argv of each viewer asked for."""
    exe = python or sys.executable
    commands = []
    if hmi is not None:
        commands.append([exe, "-m", "pvq_nodes", "hmi", "--listen", f"{hmi[0]}:{hmi[1]}",
                         "--network", str(scenario.network_path), "--duration", repr(float(scenario.duration_s))])
    if foxglove is not None:
        commands.append([exe, "-m", "pvq_nodes", "foxglove", "--host", foxglove[0], "--port", str(foxglove[1])])
    return commands


@contextlib.contextmanager
def viewers(commands: Sequence[Sequence[str]], domain_id: int) -> Iterator[list[subprocess.Popen]]:
    """Run ``commands`` on ``domain_id`` for the duration of the ``with`` block."""
    env = launch_environment(domain_id)
    env[LAUNCHER_PID_ENV] = str(os.getpid())       # a viewer ends with this process, even a SIGKILLed one
    procs = [subprocess.Popen(list(argv), env=env, stdin=subprocess.DEVNULL) for argv in commands]
    try:
        yield procs
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs:
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
