"""What the reader fuzz tests share (test_casefile.py, test_fuzz_readers.py): a wall-clock limit, so that a reader
that hangs on a mutated input fails its example instead of stalling the run."""

from __future__ import annotations

import contextlib
import signal
from typing import Iterator


class ReaderHang(Exception):
    """A block under :func:`time_limit` ran out of time."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise :class:`ReaderHang` in the block when it runs longer than ``seconds`` of wall time (SIGALRM: the main
    thread only)."""
    def on_alarm(signum, frame):
        raise ReaderHang(f"reader took longer than {seconds} s")
    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
