"""Real-time (SCHED_FIFO) priority of a node process, asked for by the launcher and taken by the node itself.

The launcher (:class:`~pvq_nodes.launch.supervisor.ProcessSpec` ``rt_priority``) puts the priority in the
child's environment (:data:`RT_PRIORITY_ENV`); the node process applies it once it is built, just before it
spins (:func:`apply_from_environment`, called by :mod:`pvq_nodes.ros.node_main` and the group node). Not at
start: a process that imports casadi, pandas and pvlib and builds its models under SCHED_FIFO keeps the other
processes off its CPU for seconds -- measured: the recorder then missed a device's topic for 30 s. Every
thread of the process is raised (the executor and the DDS threads created at start-up); threads created later
inherit the policy. Linux throttles real-time threads to 95 % of each CPU (``sched_rt_runtime_us``), so a
runaway node cannot lock the host up. Needs root or CAP_SYS_NICE; refused, the process keeps the default policy
and says so on stderr once.
"""

from __future__ import annotations

import os
import sys
from typing import Mapping

#: Environment variable carrying the SCHED_FIFO priority (1..99) a node process should take once built.
RT_PRIORITY_ENV = "PVQ_RT_PRIORITY"

#: Highest SCHED_FIFO priority (Linux).
RT_PRIORITY_MAX = 99


def requested_priority(env: Mapping[str, str] | None = None) -> int:
    """The priority :data:`RT_PRIORITY_ENV` asks for (0: none).

    :raises ValueError: not an integer in 0..99 (the message names the variable and the value)."""
    text = (os.environ if env is None else env).get(RT_PRIORITY_ENV, "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{RT_PRIORITY_ENV} must be an integer in 0..{RT_PRIORITY_MAX}, got {text!r}") from None
    if not 0 <= value <= RT_PRIORITY_MAX:
        raise ValueError(f"{RT_PRIORITY_ENV} must be within 0..{RT_PRIORITY_MAX}, got {value}")
    return value


def _set_every_thread(policy: int, priority: int) -> bool:
    try:
        threads = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    try:
        for tid in threads:
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(int(priority)))
            except ProcessLookupError:
                continue                              # a thread that ended meanwhile
    except (OSError, AttributeError):          # PermissionError: not root; AttributeError: no sched_* here
        return False
    return True


def apply_to_process(priority: int) -> bool:
    """Put every thread of this process under SCHED_FIFO at ``priority``; ``False`` where that was refused."""
    return _set_every_thread(os.SCHED_FIFO, priority)


def leave_realtime() -> bool:
    """Put every thread of this process back under the default policy if it runs under SCHED_FIFO; returns
    whether it did.

    Called by a node process when it stops spinning, before its nodes and its DDS participant are torn down:
    teardown (and a peer's discovery, which the participant answers while it ends) is no real-time work, and at
    real-time priority it would keep the launcher and the other nodes off the CPU while they stop as well."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return False
    except (OSError, AttributeError):
        return False
    return _set_every_thread(os.SCHED_OTHER, 0)


def apply_from_environment(name: str) -> int:
    """Apply the priority the launcher asked for (:data:`RT_PRIORITY_ENV`); returns it, 0 when none was asked
    for or it was refused (then one line on stderr names ``name`` and the reason)."""
    try:
        priority = requested_priority()
    except ValueError as exc:
        print(f"{name}: {exc}; running at the default scheduling policy", file=sys.stderr)
        return 0
    if priority and not apply_to_process(priority):
        print(f"{name}: SCHED_FIFO priority {priority} refused (needs root or CAP_SYS_NICE); running at the "
              f"default scheduling policy", file=sys.stderr)
        return 0
    return priority
