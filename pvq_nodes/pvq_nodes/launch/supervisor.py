"""Start, watch and stop the processes of one run. Plain POSIX process handling: this module imports no ROS code.

Every process is started in its own process group (so a Ctrl-C at the terminal reaches the launcher only, and the
launcher decides who is stopped when) with its stdout and stderr in one log file. Stopping is an escalation per
process group, each step with a timeout::

    SIGINT  --(interrupt_timeout_s)-->  SIGTERM  --(terminate_timeout_s)-->  SIGKILL  --> reaped

:meth:`Supervisor.stop_all` stops every process but the ``last`` ones first, then the ``last`` ones (the recorder,
so that the bag holds everything the others published). :meth:`Supervisor.close` does that for whatever still
runs and is idempotent; it is registered with :mod:`atexit`, so nothing is left running when the launcher leaves
through an exception.

Process faults: :meth:`Supervisor.signal_process` sends a scheduled signal (the end is then *expected*),
:meth:`Supervisor.restart` starts the same :class:`ProcessSpec` again with its log appended, and
:meth:`Supervisor.new_deaths` hands out every ended instance once. :class:`EventSchedule` (pure: sim time is
passed in) turns ``faults.events`` into kill and restart actions; :class:`ProcessFaults` executes them and
tells scheduled, tolerated and fatal deaths apart.

A typical launcher::

    with Supervisor(env=launch_environment(domain_id)) as sup:
        sup.start(ProcessSpec("recorder", argv, log_path))
        ...
        while sup.process("scenario_clock").running:
            sup.check_alive(ignore=("scenario_clock",))     # raises ProcessDied
            time.sleep(0.05)
        sup.stop_all(last=("recorder",))
"""

from __future__ import annotations

import atexit
import math
import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

from pvq_nodes.core.fault_events import KILL_SIGNALS
from pvq_nodes.launch.realtime import RT_PRIORITY_ENV, RT_PRIORITY_MAX
from pvq_nodes.ros.dds_profile import use_pvq_profile

__all__ = [
    "DOMAIN_ID_MAX",
    "EVENT_SIGNALS",
    "EventSchedule",
    "EventScheduleError",
    "ManagedProcess",
    "ProcessDied",
    "ProcessFaults",
    "ProcessSpec",
    "ProcessStartError",
    "ScheduledAction",
    "StartupTimeout",
    "StopRequested",
    "Supervisor",
    "SupervisorError",
    "default_domain_id",
    "describe_returncode",
    "launch_environment",
]

#: Largest ROS_DOMAIN_ID whose DDS ports stay valid on Linux (ROS 2 documentation: 0..101 safe, 0..232 valid).
DOMAIN_ID_MAX = 232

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
    """A ROS_DOMAIN_ID in 100..200 derived from the launcher's pid, so that parallel runs do not cross-talk."""
    low, high = DEFAULT_DOMAIN_RANGE
    return low + (os.getpid() if pid is None else pid) % (high - low + 1)


#: Thread-pool sizes of every node process. The OPF's KKT systems and the power flow's matrices are far too
#: small for parallel BLAS or OpenMP: with the defaults (one thread per core), a warm OPF re-solve of the thesis
#: feeder (IPOPT + MUMPS, casadi's bundled OpenBLAS and libgomp) burnt 4.2 ms of CPU in 2.1 ms of wall time, a
#: second thread spin-waiting; with these, 2.0 ms of CPU in 2.0 ms (benchmarks/RESULTS.md, latency). On 2 cores
#: shared by a dozen node processes, that spinning thread is taken from the other nodes.
SINGLE_THREAD_ENV: Mapping[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def launch_environment(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of every node of a run: ``base`` (default: the caller's) plus the run's settings.

    ``ROS_DOMAIN_ID`` is always set to ``domain_id``; ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to
    ``LOCALHOST`` (kept if the caller set it); Python output is unbuffered and ROS console output uncoloured,
    so that the logs are complete and readable while the run goes on. The thread pools of OpenMP and OpenBLAS
    default to one thread (:data:`SINGLE_THREAD_ENV`, kept if the caller set them). Fast DDS reads pvq's
    participant profile (:mod:`pvq_nodes.ros.dds_profile`) unless the caller names a profile file of its own.

    :raises ValueError: ``domain_id`` outside 0..232.
    """
    if not 0 <= int(domain_id) <= DOMAIN_ID_MAX:
        raise ValueError(f"ROS domain id must be within 0..{DOMAIN_ID_MAX}, got {domain_id}")
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    for name, value in SINGLE_THREAD_ENV.items():
        env.setdefault(name, value)
    use_pvq_profile(env)
    return env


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
    rt_priority: int = 0                 # SCHED_FIFO priority 1..99 the node takes once built (launch/realtime.py)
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

    :param env: environment of the processes (default: the launcher's own, see :func:`launch_environment`).
    :param interrupt_timeout_s: how long a process gets to end after SIGINT before SIGTERM.
    :param terminate_timeout_s: how long after SIGTERM before SIGKILL.
    """

    def __init__(self, *, env: Mapping[str, str] | None = None, interrupt_timeout_s: float = 8.0,
                 terminate_timeout_s: float = 4.0) -> None:
        if interrupt_timeout_s < 0 or terminate_timeout_s < 0:
            raise ValueError("stop timeouts must be >= 0")
        self._env = dict(os.environ if env is None else env)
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
                process_group=0, close_fds=True,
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


# ----- scheduled process events ------------------------------------------------------------------------------
#: The signal a pvq node process answers by writing the stack of each of its threads to its log (faulthandler,
#: registered by :func:`pvq_nodes.ros.node_main.serve`; C-level, so it answers even while its main thread is
#: blocked in a call into rcl or DDS). :meth:`Supervisor.stop` sends it to such a process (``dumps_stacks``) that
#: is still running when the SIGINT wait is over, before SIGTERM: a node that does not stop then says where it is.
STACK_DUMP_SIGNAL = signal.SIGUSR1
#: How long :meth:`Supervisor.stop` gives those processes to write their stacks before SIGTERM, s.
STACK_DUMP_WAIT_S = 0.5

#: Signals a scheduled process event may send (``faults.events[].signal``), by name without ``SIG``.
EVENT_SIGNALS = KILL_SIGNALS

#: Sim-time slack when comparing an action's time with the clock (sums such as 0.9 + 0.3 are not exact).
TIME_SLACK_S = 1e-9


class EventScheduleError(ValueError):
    """A process event that cannot be executed (bad field, unknown node, overlapping with another event)."""


@dataclass(frozen=True)
class ScheduledAction:
    """What to do at sim time ``at_s``: ``kind`` ``"kill"`` (send ``signal`` to ``node``) or ``"restart"`` it.

    ``event_index`` is the index of the process event (``faults.events[i]``) the action belongs to.
    """

    at_s: float
    kind: str
    node: str
    signal: str
    event_index: int

    @property
    def signum(self) -> int:
        return int(signal.Signals["SIG" + self.signal])


class EventSchedule:
    """The process events of a run as kill and restart actions in sim-time order. Pure: time is passed in.

    Each event (anything with ``at_s``, ``node``, ``signal`` and ``restart_after_s``, such as
    :class:`pvq_nodes.core.fault_events.ProcessEvent`) becomes a kill at ``at_s`` and, with
    ``restart_after_s``, a restart at ``at_s + restart_after_s``. :meth:`due` hands out every action whose
    time has come, each once, in time order (a restart before a kill at the same time); a restart whose
    kill found nothing to kill is dropped with :meth:`cancel_restart`.

    :param nodes: the node names of the run (``None``: not checked).
    :param protected: nodes that may not be killed (the run cannot go on without them), with the reason.
    :raises EventScheduleError: a bad signal or time, an unknown or protected node, or two events of one
        node that overlap (a kill while it is still down from an earlier one); the message names
        ``faults.events[i]``.
    """

    def __init__(self, events: Sequence[object], *, nodes: Iterable[str] | None = None,
                 protected: Mapping[str, str] | None = None) -> None:
        known = None if nodes is None else list(nodes)
        protected = dict(protected or {})
        self.events = tuple(events)
        actions: list[ScheduledAction] = []
        for index, event in enumerate(self.events):
            where = f"faults.events[{index}]"
            node = str(getattr(event, "node", ""))
            sig = str(getattr(event, "signal", "KILL")).upper().removeprefix("SIG")
            at_s = _event_time(getattr(event, "at_s", None), f"{where}.at_s")
            after = getattr(event, "restart_after_s", None)
            if known is not None and node not in known:
                raise EventScheduleError(f"{where}.node: no node {node!r} in this run; nodes: {', '.join(known)}")
            if node in protected:
                raise EventScheduleError(f"{where}.node: {node} cannot be killed: {protected[node]}")
            if sig not in EVENT_SIGNALS:
                raise EventScheduleError(f"{where}.signal: must be one of {', '.join(EVENT_SIGNALS)}, got {sig!r}")
            actions.append(ScheduledAction(at_s, "kill", node, sig, index))
            if after is not None:
                after_s = _event_time(after, f"{where}.restart_after_s")
                if after_s <= 0:
                    raise EventScheduleError(f"{where}.restart_after_s: must be > 0, got {after_s:g}")
                actions.append(ScheduledAction(round(at_s + after_s, 9), "restart", node, sig, index))
        self._check_overlaps(actions)
        self._pending = sorted(actions, key=lambda a: (a.at_s, a.kind != "restart", a.event_index))

    @staticmethod
    def _check_overlaps(actions: Sequence[ScheduledAction]) -> None:
        """Per node: each kill after the restart of the one before (and none after a kill without restart)."""
        by_node: dict[str, list[ScheduledAction]] = {}
        for action in actions:
            by_node.setdefault(action.node, []).append(action)
        for node, node_actions in by_node.items():
            kills = sorted((a for a in node_actions if a.kind == "kill"), key=lambda a: (a.at_s, a.event_index))
            restarts = {a.event_index: a for a in node_actions if a.kind == "restart"}
            for earlier, later in zip(kills, kills[1:]):
                up_again = restarts.get(earlier.event_index)
                if up_again is None:
                    raise EventScheduleError(
                        f"faults.events[{later.event_index}]: {node} is killed at {earlier.at_s:g} s by "
                        f"faults.events[{earlier.event_index}] and not restarted, so it cannot be killed at "
                        f"{later.at_s:g} s")
                if later.at_s <= up_again.at_s + TIME_SLACK_S:
                    raise EventScheduleError(
                        f"faults.events[{later.event_index}].at_s: {node} is down from {earlier.at_s:g} s to "
                        f"{up_again.at_s:g} s (faults.events[{earlier.event_index}]); a kill at {later.at_s:g} s "
                        f"must come after its restart")

    def due(self, now_s: float) -> list[ScheduledAction]:
        """The actions with ``at_s <= now_s`` not handed out before, in the order to execute them."""
        if now_s is None or not math.isfinite(now_s):
            return []
        count = 0
        while count < len(self._pending) and self._pending[count].at_s <= now_s + TIME_SLACK_S:
            count += 1
        ready, self._pending = self._pending[:count], self._pending[count:]
        return ready

    def cancel_restart(self, event_index: int) -> bool:
        """Drop the pending restart of event ``event_index``; ``True`` if there was one."""
        before = len(self._pending)
        self._pending = [a for a in self._pending if not (a.kind == "restart" and a.event_index == event_index)]
        return len(self._pending) < before

    @property
    def pending(self) -> list[ScheduledAction]:
        """Actions not handed out yet, in time order."""
        return list(self._pending)

    @property
    def next_at_s(self) -> float | None:
        """Time of the next action, ``None`` when none is left."""
        return self._pending[0].at_s if self._pending else None


def _event_time(value: object, where: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise EventScheduleError(f"{where}: must be a number of sim seconds, got {value!r}") from None
    if not math.isfinite(number) or number < 0:
        raise EventScheduleError(f"{where}: must be a finite time >= 0, got {value!r}")
    return number


class ProcessFaults:
    """Executes an :class:`EventSchedule` on a :class:`Supervisor` and watches for deaths during a run.

    Call :meth:`step` often with the current sim time: it sends the signals and restarts that are due and
    looks at every process that has ended since. A death is

    * *scheduled* when the process had been sent its event's signal (or was being stopped): recorded in its
      event only;
    * *tolerated* when ``tolerate(name)`` is true (a field device, the dispatcher): recorded in
      :attr:`deaths`, announced at once through ``say`` and the run goes on;
    * *fatal* otherwise: :class:`ProcessDied` is raised.

    :attr:`records` holds one JSON-ready record per event (what was done, at which sim time and wall time
    since ``t0_monotonic_s``); :meth:`finish` marks what the run's end cut short.

    :param ignore: processes whose end is the caller's business (the scenario clock).
    """

    def __init__(self, supervisor: Supervisor, schedule: EventSchedule, *, tolerate: Callable[[str], bool],
                 say: Callable[[str], None] = lambda _text: None, ignore: Iterable[str] = (),
                 t0_monotonic_s: float | None = None) -> None:
        self._supervisor = supervisor
        self._schedule = schedule
        self._tolerate = tolerate
        self._say = say
        self._ignore = set(ignore)
        self._t0 = time.monotonic() if t0_monotonic_s is None else t0_monotonic_s
        self.records: list[dict[str, object]] = [
            {"node": str(e.node), "signal": str(getattr(e, "signal", "KILL")).upper().removeprefix("SIG"),
             "at_s": float(e.at_s),
             "restart_after_s": None if getattr(e, "restart_after_s", None) is None else float(e.restart_after_s),
             "status": "not reached", "executed_at_s": None, "wall_s": None, "pid": None, "ended": None,
             "exit_code": None, "ended_at_s": None, "restarted_at_s": None, "restart_wall_s": None,
             "new_pid": None}
            for e in schedule.events]
        self.deaths: list[dict[str, object]] = []

    def _wall_s(self) -> float:
        return round(time.monotonic() - self._t0, 3)

    def step(self, now_s: float | None) -> None:
        """Execute the actions due at ``now_s`` (sim seconds; ``None``: time not known yet), then look at deaths.

        :raises ProcessDied: a process whose death the run cannot survive has ended.
        """
        if now_s is not None:
            for action in self._schedule.due(now_s):
                self._execute(action, now_s)
        self.check_deaths(now_s)

    def _execute(self, action: ScheduledAction, now_s: float) -> None:
        record = self.records[action.event_index]
        proc = self._supervisor.process(action.node)
        if action.kind == "kill":
            # a death not seen yet is classified first, so that a crash is not taken for the scheduled kill
            self.check_deaths(now_s)
            record.update(executed_at_s=round(now_s, 6), wall_s=self._wall_s(), pid=proc.pid)
            if self._supervisor.signal_process(action.node, action.signum):
                record["status"] = "down" if record["restart_after_s"] is None else "restart not reached"
                self._supervisor.append_to_log(
                    action.node, f"---- pvq run: SIG{action.signal} sent to pid {proc.pid} at t = {now_s:.3f} s "
                                 f"sim (faults.events[{action.event_index}]) ----")
            else:
                record["status"] = f"skipped: {action.node} had already ended ({describe_returncode(proc.returncode)})"
                self._schedule.cancel_restart(action.event_index)
            return
        if str(record["status"]).startswith("skipped"):  # handed out together with its kill, which found nothing
            return
        marker = (f"---- pvq run: restarted at t = {now_s:.3f} s sim after SIG{action.signal} at "
                  f"{record['at_s']:g} s (faults.events[{action.event_index}]) ----")
        self.check_deaths(now_s)
        try:
            new = self._supervisor.restart(action.node, marker=marker)
        except SupervisorError as exc:
            record["status"] = f"restart failed: {exc}"
            self._say(f"pvq run: {exc}")
            return
        self.check_deaths(now_s)  # the old instance, if restart() had to kill it
        record.update(status="restarted", restarted_at_s=round(now_s, 6), restart_wall_s=self._wall_s(),
                      new_pid=new.pid)

    def check_deaths(self, now_s: float | None) -> None:
        """Classify every process that has ended since the last look (see the class docstring).

        :raises ProcessDied: a fatal death (the first one, in start order).
        """
        fatal: ProcessDied | None = None
        for proc in self._supervisor.new_deaths():
            if proc.name in self._ignore:
                proc.death_reported = False  # the caller looks at it
                continue
            code = proc.returncode
            at_s = None if now_s is None else round(now_s, 6)
            if proc.exit_expected:
                for record in self.records:
                    if record["node"] == proc.name and record["pid"] == proc.pid and record["ended"] is None:
                        record.update(ended=describe_returncode(code), exit_code=code, ended_at_s=at_s)
                continue
            died = ProcessDied(proc.name, code if code is not None else 0, proc.log_tail())
            tolerated = self._tolerate(proc.name)
            self.deaths.append({"node": proc.name, "pid": proc.pid, "how": describe_returncode(code),
                                "exit_code": code, "at_s": at_s, "wall_s": self._wall_s(),
                                "generation": proc.generation, "tolerated": tolerated})
            if tolerated:
                when = "" if at_s is None else f"t = {at_s:.2f} s sim; "
                self._say(f"pvq run: {died} ({when}the run goes on without it)")
            elif fatal is None:
                fatal = died
        if fatal is not None:
            raise fatal

    @property
    def tolerated_deaths(self) -> list[dict[str, object]]:
        return [d for d in self.deaths if d["tolerated"]]

    def finish(self) -> list[dict[str, object]]:
        """The records at the end of the run (``status`` says what was not reached)."""
        return [dict(record) for record in self.records]
