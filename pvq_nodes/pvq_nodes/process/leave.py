"""Ending a process that holds DDS participants without tearing them down (stdlib only).

:func:`leave_process` flushes Python's and C's output streams and calls ``os._exit``: no rcl/DDS entity is
destroyed and no interpreter finalisation runs. Every pvq process with a participant ends this way once its work
is done (node processes, the launcher's graph watcher, a ``pvq`` command that opened a query node): a graceful
Fast DDS 3.2 teardown can deadlock, in the process itself and in its peers (docs/launcher.md, "Leaving without
DDS teardown"). Peers forget a participant that left like this when its lease ends, as after a crash.
"""

from __future__ import annotations

import ctypes
import os
import sys
from typing import NoReturn


def flush_output() -> None:
    """Flush ``sys.stdout``, ``sys.stderr`` and every C stdio stream (rcutils' console output)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):      # closed or a broken pipe: nothing more can be written anyway
            pass
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def leave_process(code: int) -> NoReturn:
    """End the process now with exit code ``code``, its output flushed, without any DDS teardown."""
    flush_output()
    os._exit(code)


#: ``keep``: this process will end with :func:`leave_process` (the ``pvq`` command), so a tool's participant may
#: be left alive instead of destroyed; ``kept``: one was.
_PARTICIPANTS = {"keep": False, "kept": False}


def keep_participants_to_the_end() -> None:
    """Announce that the process will end with :func:`leave_process` once a participant was kept (see
    :func:`pvq_nodes.ros.graph.query_node`): a tool's exit (``pvq topic echo`` stopped by Ctrl-C) then sends
    the running nodes no endpoint removals, which can deadlock them."""
    _PARTICIPANTS["keep"] = True


def keeping_participants() -> bool:
    """Whether a participant may be left alive for the process' end (:func:`keep_participants_to_the_end`)."""
    return _PARTICIPANTS["keep"]


def note_participant_kept() -> None:
    """A participant was left alive: the process must end with :func:`leave_process`."""
    _PARTICIPANTS["kept"] = True


def participants_kept() -> bool:
    """Whether a participant was left alive (:func:`note_participant_kept`)."""
    return _PARTICIPANTS["kept"]
