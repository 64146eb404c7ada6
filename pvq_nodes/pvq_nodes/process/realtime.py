"""A node process takes the scheduling policy the launcher asked for: SCHED_FIFO once it is built (left before
its teardown), or SCHED_BATCH from its start.

The launcher puts the priority in the child's environment (:data:`~.contract.RT_PRIORITY_ENV`); the node
process applies it to every thread once it is built, just before it spins, and leaves it before its teardown
(docs/launcher.md, "Real-time priority"). Needs root or CAP_SYS_NICE; refused, the process keeps the default
policy and says so on stderr once. A lock-step run's processes take SCHED_BATCH (:data:`~.contract.SCHED_BATCH_ENV`)
before rclpy starts, so that every DDS thread inherits it (docs/launcher.md, "Scheduling of the run's processes").
"""

from __future__ import annotations

import os
import sys

from .contract import batch_requested, requested_priority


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
    """Apply the priority the launcher asked for (:data:`~.contract.RT_PRIORITY_ENV`); returns it, 0 when none was asked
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


def apply_batch_from_environment(name: str) -> bool:
    """Put every thread of this process under SCHED_BATCH when :data:`~.contract.SCHED_BATCH_ENV` asks for it;
    returns whether it did. Called before rclpy starts: the threads created later inherit the policy. A bad value
    or a refusal leaves the default policy and says so in one line on stderr naming ``name``."""
    try:
        if not batch_requested():
            return False
    except ValueError as exc:
        print(f"{name}: {exc}; running at the default scheduling policy", file=sys.stderr)
        return False
    if not hasattr(os, "SCHED_BATCH") or not _set_every_thread(os.SCHED_BATCH, 0):
        print(f"{name}: SCHED_BATCH refused; running at the default scheduling policy", file=sys.stderr)
        return False
    return True
