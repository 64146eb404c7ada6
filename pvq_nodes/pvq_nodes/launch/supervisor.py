"""Start, watch and stop the processes of one run: plain POSIX process handling, no ROS code.

Each process runs in its own process group with its output in one log file; stopping escalates per group
SIGINT -> SIGTERM -> SIGKILL, each step with a timeout, and every child is reaped (docs/launcher.md,
"Supervision"). :meth:`Supervisor.close` (also at exit) stops whatever still runs.
"""

from __future__ import annotations

import atexit
import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

from pvq_nodes.process.contract import (LAUNCHER_PID_ENV, RT_PRIORITY_ENV, RT_PRIORITY_MAX, SCHED_BATCH_ENV,
                                        STACK_DUMP_SIGNAL, STACK_DUMP_WAIT_S)

from .domain_lease import first_free_run_domain

__all__ = [
    "ManagedProcess",
    "ProcessDied",
    "ProcessSpec",
    "ProcessStartError",
    "StartupTimeout",
    "StopRequested",
    "Supervisor",
    "SupervisorError",
    "default_domain_id",
    "describe_returncode",
]

#: Range of the default, pid-derived domain ids, kept away from the ids people pick by hand (0, 1, 42, ...).
DEFAULT_DOMAIN_RANGE = (100, 200)

#: Lines of a log quoted when a process died.
LOG_TAIL_LINES = 8


class SupervisorError(Exception):
    """Base class of the supervisor's errors."""


class ProcessStartError(SupervisorError):
    """A process could not be started (no such executable, log directory not writable, duplicate name)."""


class ProcessDied(SupervisorError):
    """A supervised process ended while it was supposed to run.

    :ivar name: the process name (the ROS node name).
    :ivar returncode: ``Popen.returncode`` (negative = killed by that signal).
    :ivar log_tail: the last lines of its log.
    """

    def __init__(self, name: str, returncode: int, log_tail: Sequence[str]) -> None:
        self.name = name
        self.returncode = returncode
        self.log_tail = tuple(log_tail)
        tail = " | ".join(line.strip() for line in self.log_tail if line.strip()) or "(log empty)"
        super().__init__(f"node {name} died ({describe_returncode(returncode)}); last log lines: {tail}")


class StartupTimeout(SupervisorError):
    """A process did not become ready (its log line, a graph condition) within the time allowed."""


class StopRequested(SupervisorError):
    """The launcher received SIGINT or SIGTERM; the run is being stopped.

    :ivar signum: the signal received.
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"stopped by {signal.Signals(signum).name}")


def describe_returncode(returncode: int | None) -> str:
    """``"exit code 1"``, ``"signal 9 (SIGKILL)"`` or ``"running"`` for a ``Popen.returncode``."""
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = "unknown signal"
        return f"signal {-returncode} ({name})"
    return f"exit code {returncode}"


def default_domain_id(pid: int | None = None) -> int:
    """A ROS_DOMAIN_ID in 100..200 for a run, so that parallel runs do not cross-talk: the one derived from the
    launcher's pid, or the next after it (wrapping) whose SCADA and physics domains no other run leases
    (:mod:`.domain_lease`). When all are leased, the pid's: the run's own claim then names the holder."""
    low, high = DEFAULT_DOMAIN_RANGE
    span = high - low + 1
    first = (os.getpid() if pid is None else pid) % span
    free = first_free_run_domain(low + (first + step) % span for step in range(span))
    return low + first if free is None else free


@dataclass(frozen=True)
class ProcessSpec:
    """What to run: ``argv`` under ``name``, its stdout and stderr appended to ``log_path``.

    ``env`` (optional) replaces the supervisor's environment for this process; ``extra_env`` is then laid over
    it (e.g. the settings of a network namespace's DDS transport); ``cwd`` is its working directory.
    ``argv_prefix`` goes before ``argv`` (e.g. ``("ip", "netns", "exec", "h5")``, which execs ``argv`` in
    that namespace under the same pid): :attr:`command` is what is executed.
    """

    name: str
    argv: tuple[str, ...]
    log_path: Path
    env: Mapping[str, str] | None = None
    cwd: Path | None = None
    argv_prefix: tuple[str, ...] = ()
    extra_env: Mapping[str, str] | None = None
    nodes: tuple[str, ...] = ()          # the ROS nodes the process hosts (empty: one, called ``name``)
    nice: int = 0                        # scheduling niceness (negative = more CPU share; needs root, else kept 0)
    rt_priority: int = 0                 # SCHED_FIFO priority 1..99 the node takes once built (process/realtime.py)
    batch: bool = False                  # runs under SCHED_BATCH from its start (a lock-step run's node processes)
    dumps_stacks: bool = False           # answers STACK_DUMP_SIGNAL with its threads' stacks (pvq node processes)

    @property
    def ros_nodes(self) -> tuple[str, ...]:
        """The ROS node names this process hosts (``(name,)`` unless it is a group process)."""
        return self.nodes or (self.name,)

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("ProcessSpec.name must not be empty")
        if not self.argv:
            raise ValueError(f"ProcessSpec {self.name!r}: argv must not be empty")
        object.__setattr__(self, "argv", tuple(str(a) for a in self.argv))
        object.__setattr__(self, "argv_prefix", tuple(str(a) for a in self.argv_prefix))
        object.__setattr__(self, "log_path", Path(self.log_path))
        if not 0 <= int(self.rt_priority) <= RT_PRIORITY_MAX:
            raise ValueError(f"ProcessSpec {self.name!r}: rt_priority must be within 0..{RT_PRIORITY_MAX}, "
                             f"got {self.rt_priority}")
        if self.batch and self.rt_priority:
            raise ValueError(f"ProcessSpec {self.name!r}: batch and rt_priority exclude each other")

    @property
    def command(self) -> tuple[str, ...]:
        """The command line executed: ``argv_prefix + argv``."""
        return self.argv_prefix + self.argv

    def environment(self, default: Mapping[str, str]) -> dict[str, str]:
        """The process's environment: ``env`` (else ``default``) with ``extra_env`` laid over it."""
        env = dict(default if self.env is None else self.env)
        env.update(self.extra_env or {})
        if self.rt_priority:
            env[RT_PRIORITY_ENV] = str(int(self.rt_priority))
        if self.batch:
            env[SCHED_BATCH_ENV] = "1"
        if self.dumps_stacks:        # a pvq node process: it ends with this launcher (process/contract.py)
            env[LAUNCHER_PID_ENV] = str(os.getpid())
        return env


@dataclass
class ManagedProcess:
    """One started process. ``returncode`` is ``None`` while it runs (negative = ended by that signal)."""

    spec: ProcessSpec
    popen: subprocess.Popen
    started_monotonic_s: float
    ended_monotonic_s: float | None = None
    signals_sent: list[str] = field(default_factory=list)
    #: Set when the supervisor was told to end it (a scheduled kill, :meth:`Supervisor.stop`): its end is expected.
    exit_expected: bool = False
    #: Set once :meth:`Supervisor.new_deaths` has returned it.
    death_reported: bool = False
    #: 0 for the first start of its name, 1 for the first restart, ...
    generation: int = 0

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        code = self.popen.poll()
        if code is not None and self.ended_monotonic_s is None:
            self.ended_monotonic_s = time.monotonic()
        return code

    @property
    def running(self) -> bool:
        return self.returncode is None

    def log_tail(self, lines: int = LOG_TAIL_LINES) -> list[str]:
        """The last ``lines`` non-empty lines of the log (read from the file, which the process writes)."""
        try:
            with open(self.spec.log_path, "rb") as handle:
                handle.seek(0, os.SEEK_END)
                size = handle.tell()
                handle.seek(max(0, size - 64 * 1024))
                text = handle.read().decode("utf-8", errors="replace")
        except OSError:
            return []
        return [line for line in text.splitlines() if line.strip()][-lines:]

    def log_text(self) -> str:
        """The whole log so far ('' if it cannot be read)."""
        try:
            return self.spec.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def send_signal(self, signum: int) -> bool:
        """Send ``signum`` to the process group; ``False`` if the process has already ended (nothing sent).

        A reaped pid is never signalled (it could have been reused).
        """
        if self.popen.poll() is not None:
            return False
        try:
            os.killpg(self.popen.pid, signum)
        except ProcessLookupError:
            return False
        except PermissionError:  # the group is gone and the id taken by someone else's group: signal the pid
            try:
                self.popen.send_signal(signum)
            except ProcessLookupError:
                return False
        self.signals_sent.append(signal.Signals(signum).name)
        return True


class Supervisor:
    """Starts processes in their own process groups, watches them and stops them in order.

    :param env: environment of the processes (default: the launcher's own; see
        :func:`~pvq_nodes.process.contract.launch_environment`).
    :param interrupt_timeout_s: how long a process gets to end after SIGINT before SIGTERM.
    :param terminate_timeout_s: how long after SIGTERM before SIGKILL.
    :param pass_fds: descriptors every process inherits (the run's domain leases, :mod:`.domain_lease`).
    """

    def __init__(self, *, env: Mapping[str, str] | None = None, interrupt_timeout_s: float = 8.0,
                 terminate_timeout_s: float = 4.0, pass_fds: Sequence[int] = ()) -> None:
        if interrupt_timeout_s < 0 or terminate_timeout_s < 0:
            raise ValueError("stop timeouts must be >= 0")
        self._env = dict(os.environ if env is None else env)
        self._pass_fds = tuple(pass_fds)
        self.interrupt_timeout_s = float(interrupt_timeout_s)
        self.terminate_timeout_s = float(terminate_timeout_s)
        self._processes: dict[str, ManagedProcess] = {}
        self._history: list[ManagedProcess] = []
        self._closed = False
        self._stop_signal: int | None = None
        self._force = False
        self._previous_handlers: dict[int, object] = {}
        atexit.register(self.close)

    # ----- starting -----------------------------------------------------------------------------------
    def start(self, spec: ProcessSpec) -> ManagedProcess:
        """Start ``spec`` now, in a new process group, output appended to ``spec.log_path``.

        :raises ProcessStartError: the name is taken, the supervisor is closed, or the process cannot start.
        """
        if self._closed:
            raise ProcessStartError(f"cannot start {spec.name}: the supervisor is closed")
        if spec.name in self._processes:
            raise ProcessStartError(f"cannot start {spec.name}: a process of that name was already started "
                                    f"(use restart)")
        proc = self._spawn(spec)
        self._processes[spec.name] = proc
        return proc

    def _spawn(self, spec: ProcessSpec, generation: int = 0) -> ManagedProcess:
        try:
            spec.log_path.parent.mkdir(parents=True, exist_ok=True)
            log = open(spec.log_path, "ab", buffering=0)
        except OSError as exc:
            raise ProcessStartError(f"cannot start {spec.name}: log file {spec.log_path}: {exc}") from None
        try:
            popen = subprocess.Popen(
                list(spec.command), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                env=spec.environment(self._env), cwd=None if spec.cwd is None else str(spec.cwd),
                process_group=0, close_fds=True, pass_fds=self._pass_fds,
            )
        except OSError as exc:
            raise ProcessStartError(f"cannot start {spec.name} ({spec.command[0]}): {exc}") from None
        finally:
            log.close()  # the child holds its own copy of the descriptor
        if spec.nice:
            try:
                os.setpriority(os.PRIO_PROCESS, popen.pid, spec.nice)
            except OSError:
                pass  # not root: a negative niceness is refused; the process runs at the default priority
        return ManagedProcess(spec=spec, popen=popen, started_monotonic_s=time.monotonic(), generation=generation)

    def restart(self, name: str, *, marker: str | None = None, kill_timeout_s: float = 5.0) -> ManagedProcess:
        """Start the process ``name`` again with the same :class:`ProcessSpec`, its log appended.

        A still running instance is killed (SIGKILL, reaped within ``kill_timeout_s``) first. ``marker`` is
        written to the log as a line of its own before the new instance starts. The ended instance stays
        in :attr:`history`.

        :raises KeyError: no process of that name was started.
        :raises ProcessStartError: the supervisor is closed, the old instance cannot be reaped, or the new
            one cannot start.
        """
        old = self.process(name)
        if self._closed:
            raise ProcessStartError(f"cannot restart {name}: the supervisor is closed")
        if old.running:
            old.exit_expected = True
            old.send_signal(signal.SIGKILL)
            try:
                old.popen.wait(timeout=kill_timeout_s)
            except subprocess.TimeoutExpired:
                raise ProcessStartError(f"cannot restart {name}: pid {old.pid} did not end within "
                                        f"{kill_timeout_s:g} s of SIGKILL") from None
        if marker:
            self.append_to_log(name, marker)
        proc = self._spawn(old.spec, generation=old.generation + 1)
        self._history.append(old)
        self._processes[name] = proc
        return proc

    def append_to_log(self, name: str, line: str) -> None:
        """Append ``line`` to the log of ``name`` (O_APPEND: safe beside the writing process; errors ignored)."""
        try:
            with open(self.process(name).spec.log_path, "ab") as handle:
                handle.write((line.rstrip("\n") + "\n").encode("utf-8"))
        except OSError:
            pass

    # ----- looking at processes -----------------------------------------------------------------------
    @property
    def processes(self) -> dict[str, ManagedProcess]:
        """Every process started, by name, in start order."""
        return dict(self._processes)

    def process(self, name: str) -> ManagedProcess:
        """The process started under ``name``.

        :raises KeyError: no such process (the message lists the names).
        """
        try:
            return self._processes[name]
        except KeyError:
            raise KeyError(f"no process named {name!r} (started: {', '.join(self._processes) or 'none'})") from None

    @property
    def history(self) -> list[ManagedProcess]:
        """Instances replaced by :meth:`restart`, oldest first."""
        return list(self._history)

    def pid(self, name: str) -> int:
        """The pid (= process group id) of the process ``name``."""
        return self.process(name).pid

    def returncodes(self) -> dict[str, int | None]:
        """``{name: returncode}`` of every process (``None`` = still running)."""
        return {name: proc.returncode for name, proc in self._processes.items()}

    def check_alive(self, ignore: Iterable[str] = ()) -> None:
        """Raise :class:`ProcessDied` for the first process (start order) that has ended, except ``ignore``.

        Also raises :class:`StopRequested` when a stop signal was received (see :meth:`install_signal_handlers`).
        """
        self.raise_if_stop_requested()
        skip = set(ignore)
        for name, proc in self._processes.items():
            if name in skip:
                continue
            code = proc.returncode
            if code is not None:
                raise ProcessDied(name, code, proc.log_tail())

    def signal_process(self, name: str, signum: int, *, expected: bool = True) -> bool:
        """Send ``signum`` to the process group of ``name`` (a scheduled kill); ``False`` if it had ended.

        :param expected: mark its end as expected (:attr:`ManagedProcess.exit_expected`), so that the caller
            can tell it from a crash.
        """
        proc = self.process(name)
        sent = proc.send_signal(signum)
        if sent and expected:
            proc.exit_expected = True
        return sent

    def new_deaths(self) -> list[ManagedProcess]:
        """Every instance (restarted ones included) that has ended since the last call, each returned once.

        Unlike :meth:`check_alive` this raises nothing: the caller decides which death ends the run.
        """
        found = []
        for proc in [*self._history, *self._processes.values()]:
            if not proc.death_reported and proc.returncode is not None:
                proc.death_reported = True
                found.append(proc)
        return found

    def wait_until(self, condition: Callable[[], bool], timeout_s: float, what: str, *,
                   ignore: Iterable[str] = (), poll_s: float = 0.05,
                   between: Callable[[float], None] | None = None) -> None:
        """Wait until ``condition()`` is true, checking the processes (:meth:`check_alive`) all the while.

        :param between: called with the time to wait between checks instead of sleeping (e.g. a ROS spin).
        :raises StartupTimeout: not true within ``timeout_s`` (the message says ``what`` was waited for).
        :raises ProcessDied: a process (not in ``ignore``) ended meanwhile.
        """
        deadline = time.monotonic() + timeout_s
        ignore = tuple(ignore)
        while True:
            if condition():
                return
            self.check_alive(ignore=ignore)
            if time.monotonic() >= deadline:
                raise StartupTimeout(f"timed out after {timeout_s:g} s waiting for {what}")
            if between is None:
                time.sleep(poll_s)
            else:
                between(poll_s)

    def wait_for_log(self, name: str, pattern: str | re.Pattern, timeout_s: float) -> re.Match:
        """Wait until the log of ``name`` matches ``pattern`` (``re.search``, multi-line); return the match.

        Only ``name`` itself is watched: a match in the log of a process that has ended is still returned.

        :raises StartupTimeout: no match within ``timeout_s``.
        :raises ProcessDied: ``name`` ended without logging a match.
        :raises StopRequested: the launcher received a stop signal meanwhile.
        """
        regex = re.compile(pattern, re.MULTILINE) if isinstance(pattern, str) else pattern
        proc = self.process(name)
        found: list[re.Match] = []

        def matched() -> bool:
            hit = regex.search(proc.log_text())
            if hit:
                found.append(hit)
            return hit is not None

        others = [other for other in self._processes if other != name]
        self.wait_until(matched, timeout_s, f"{name} to log {regex.pattern!r}", ignore=others)
        return found[0]

    def wait_for_exit(self, name: str, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s`` for ``name`` to end; its returncode, or ``None`` if it still runs."""
        proc = self.process(name)
        try:
            proc.popen.wait(timeout=max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            return None
        return proc.returncode

    # ----- stopping -----------------------------------------------------------------------------------
    def stop(self, names: Iterable[str], *, interrupt_timeout_s: float | None = None,
             terminate_timeout_s: float | None = None) -> dict[str, int]:
        """Stop ``names`` together: SIGINT, then SIGTERM, then SIGKILL to those still running; reap all.

        Processes that already ended are only reaped. Returns ``{name: returncode}``.
        After a second stop signal to the launcher (see :meth:`install_signal_handlers`) the waits are cut
        short and the processes killed.
        """
        procs = [self.process(name) for name in names]
        t_int = self.interrupt_timeout_s if interrupt_timeout_s is None else interrupt_timeout_s
        t_term = self.terminate_timeout_s if terminate_timeout_s is None else terminate_timeout_s
        for signum, timeout_s in ((signal.SIGINT, t_int), (signal.SIGTERM, t_term), (signal.SIGKILL, 30.0)):
            alive = [p for p in procs if p.running]
            if not alive:
                break
            if self._force and signum != signal.SIGKILL:
                continue
            if signum == signal.SIGTERM:
                self._ask_for_stacks([p for p in alive if p.spec.dumps_stacks], t_int)
            for proc in alive:
                proc.exit_expected = True
                proc.send_signal(signum)
            self._wait_all(alive, timeout_s, interruptible=signum != signal.SIGKILL)
        return {proc.name: proc.popen.wait() for proc in procs}

    def _ask_for_stacks(self, procs: Sequence[ManagedProcess], after_s: float) -> None:
        """Have ``procs`` (still running ``after_s`` after SIGINT) write their threads' stacks to their logs."""
        asked = []
        for proc in procs:
            self.append_to_log(proc.name, f"---- pvq run: still running {after_s:g} s after SIGINT; the stacks of "
                                          f"its threads follow (SIG{STACK_DUMP_SIGNAL.name[3:]}), then SIGTERM ----")
            if proc.send_signal(STACK_DUMP_SIGNAL):
                asked.append(proc)
        if asked:
            self._wait_all(asked, STACK_DUMP_WAIT_S, interruptible=True)

    def _wait_all(self, procs: Sequence[ManagedProcess], timeout_s: float, *, interruptible: bool) -> None:
        deadline = time.monotonic() + timeout_s
        while any(p.running for p in procs):
            if time.monotonic() >= deadline or (interruptible and self._force):
                return
            time.sleep(0.02)

    def stop_all(self, *, last: Iterable[str] = ()) -> dict[str, int]:
        """Stop every process but ``last`` (together), then the ``last`` ones in the given order; reap all."""
        last = [name for name in last if name in self._processes]
        first = [name for name in self._processes if name not in last]
        codes = self.stop(first) if first else {}
        for name in last:
            codes.update(self.stop([name]))
        return {name: codes[name] for name in self._processes}

    def kill_all(self) -> None:
        """SIGKILL every process still running and reap it (the emergency exit)."""
        for proc in self._processes.values():
            proc.send_signal(signal.SIGKILL)
        for proc in self._processes.values():
            try:
                proc.popen.wait(timeout=30.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - a process in uninterruptible sleep
                pass

    def close(self, *, last: Iterable[str] = ("recorder",)) -> None:
        """Stop whatever still runs (:meth:`stop_all`, ``last`` at the end) and refuse new starts. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if any(p.running for p in self._processes.values()):
                self.stop_all(last=last)
        finally:
            self.kill_all()
            self.restore_signal_handlers()
            atexit.unregister(self.close)

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ----- the launcher's own signals -----------------------------------------------------------------
    def install_signal_handlers(self, signums: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        """Turn SIGINT/SIGTERM to the launcher into a stop request (:class:`StopRequested` from the checks).

        A second signal while stopping cuts the SIGINT/SIGTERM waits short (processes are killed).
        Only possible from the main thread; :meth:`close` restores the previous handlers.
        """
        for signum in signums:
            self._previous_handlers[signum] = signal.signal(signum, self._on_signal)

    def restore_signal_handlers(self) -> None:
        """Put back the handlers replaced by :meth:`install_signal_handlers`."""
        while self._previous_handlers:
            signum, handler = self._previous_handlers.popitem()
            try:
                signal.signal(signum, handler)  # type: ignore[arg-type]
            except (ValueError, TypeError):  # not the main thread / handler not restorable
                pass

    def _on_signal(self, signum: int, _frame: object) -> None:
        if self._stop_signal is None:
            self._stop_signal = signum
        else:
            self._force = True

    @property
    def stop_signal(self) -> int | None:
        """The first stop signal received by the launcher, ``None`` if none."""
        return self._stop_signal

    def request_stop(self, signum: int = signal.SIGINT) -> None:
        """Act as if the launcher had received ``signum`` (for callers with their own signal handling)."""
        self._on_signal(signum, None)

    def raise_if_stop_requested(self) -> None:
        """:raises StopRequested: a stop signal was received."""
        if self._stop_signal is not None:
            raise StopRequested(self._stop_signal)
