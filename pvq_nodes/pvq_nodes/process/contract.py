"""The contract between the launcher and a node process: environment, signals, priorities and time limits.

The launcher (:mod:`pvq_nodes.launch`) sets these up, the node process (:mod:`pvq_nodes.ros.node_main`) honours
them. Stdlib only: the launcher imports no ROS code, and no node code imports the launcher.
"""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path
from typing import Mapping, MutableMapping

# ----- the launcher's end ------------------------------------------------------------------------------------
#: Environment variable carrying the launcher's pid: a node process ends with it (:func:`end_with_launcher`).
LAUNCHER_PID_ENV = "PVQ_LAUNCHER_PID"
_PR_SET_PDEATHSIG = 1


def end_with_launcher(env: Mapping[str, str] | None = None) -> bool:
    """Have the kernel send this process SIGTERM when the launcher that started it ends, however it ends (a
    SIGKILLed ``pvq run`` leaves no node running, so none goes on writing into a later run's domain); SIGTERM
    at once if it has ended already. Only for a process started by the launcher named in
    :data:`LAUNCHER_PID_ENV` (its parent, or a wrapper such as ``ip netns exec`` that lives as long as it);
    True when armed. Linux ``prctl(PR_SET_PDEATHSIG)``."""
    text = (os.environ if env is None else env).get(LAUNCHER_PID_ENV, "").strip()
    if not text.isdigit():
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    try:
        os.kill(int(text), 0)
    except ProcessLookupError:             # the launcher ended before the prctl
        os.kill(os.getpid(), signal.SIGTERM)
    except OSError:
        pass
    return True


# ----- real-time priority ------------------------------------------------------------------------------------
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


# ----- batch scheduling --------------------------------------------------------------------------------------
#: Environment variable asking a node process to run under SCHED_BATCH from its start ("1"; a lock-step run's).
SCHED_BATCH_ENV = "PVQ_SCHED_BATCH"


def batch_requested(env: Mapping[str, str] | None = None) -> bool:
    """Whether :data:`SCHED_BATCH_ENV` asks for SCHED_BATCH (``"1"``; empty or ``"0"``: no).

    :raises ValueError: any other value (the message names the variable and the value)."""
    text = (os.environ if env is None else env).get(SCHED_BATCH_ENV, "").strip()
    if text not in ("", "0", "1"):
        raise ValueError(f"{SCHED_BATCH_ENV} must be 0 or 1, got {text!r}")
    return text == "1"


# ----- stack dumps and teardown ------------------------------------------------------------------------------
#: The signal a pvq node process answers by writing the stack of each of its threads to its log (faulthandler,
#: registered by :func:`pvq_nodes.ros.node_main.serve`; C-level, so it answers even while its main thread is
#: blocked in a call into rcl or DDS). :meth:`~pvq_nodes.launch.supervisor.Supervisor.stop` sends it to such a
#: process (``dumps_stacks``) that is still running when the SIGINT wait is over, before SIGTERM.
STACK_DUMP_SIGNAL = signal.SIGUSR1
#: How long the launcher gives a process to write its stacks after :data:`STACK_DUMP_SIGNAL`, s.
STACK_DUMP_WAIT_S = 0.5


# ----- DDS profile -------------------------------------------------------------------------------------------
#: The variable Fast DDS reads once, when the process creates its first participant.
PROFILES_FILE_VAR = "FASTDDS_DEFAULT_PROFILES_FILE"
#: The Fast DDS participant profile every pvq process starts with.
PROFILE_PATH = Path(__file__).resolve().parent.parent / "data" / "dds" / "pvq_participant.xml"
#: The profile of a lock-step run's processes: the same participant, and reliable writers that heartbeat every
#: 1 ms while samples are unacknowledged (readers answer at once), so that waiting for acknowledgements is
#: short. Real-time runs keep Fast DDS's timing: a reader that stops answering would make every writer to it
#: heartbeat at 1 kHz for as long as it does (docs/lockstep.md, "Transport"). The launcher writes each lock-step
#: run a copy with the period :func:`lockstep_heartbeat_ns` gives for its size (:func:`lockstep_profile_text`).
LOCKSTEP_PROFILE_PATH = PROFILE_PATH.with_name("pvq_lockstep.xml")
#: The run folder's copy of the lock-step profile, with the run's heartbeat period.
LOCKSTEP_PROFILE_NAME = "dds_lockstep.xml"
#: Heartbeat period per field device and its bounds (docs/lockstep.md, "Costs"): every writer with unacknowledged
#: samples heartbeats to every reader, so a short period that makes the thesis feeder's acknowledgements quick
#: floods a grid of hundreds of devices (1-MV-rural, 184 devices, 30 one-minute steps: device phase 2,053 ms at
#: 0.25 ms, 352 ms at 2 ms, 178-285 ms at 5 ms, 114-149 ms at 10 ms; the thesis feeder's 7.1-10.6 ms at 0.25-2 ms,
#: 23 ms at 20 ms, where acknowledgements wait for the periodic heartbeat).
HEARTBEAT_NS_PER_DEVICE = 50_000
HEARTBEAT_NS_RANGE = (1_000_000, 20_000_000)
_HEARTBEAT_RE = re.compile(r"(<heartbeat_period><sec>0</sec><nanosec>)\d+(</nanosec></heartbeat_period>)")


def lockstep_heartbeat_ns(n_devices: int) -> int:
    """The lock-step heartbeat period for a run of ``n_devices`` field devices, ns."""
    low, high = HEARTBEAT_NS_RANGE
    return int(min(max(n_devices * HEARTBEAT_NS_PER_DEVICE, low), high))


def lockstep_profile_text(heartbeat_ns: int) -> str:
    """The lock-step profile (:data:`LOCKSTEP_PROFILE_PATH`) with writers heartbeating every ``heartbeat_ns``."""
    text = LOCKSTEP_PROFILE_PATH.read_text(encoding="utf-8")
    out, n = _HEARTBEAT_RE.subn(lambda m: f"{m.group(1)}{int(heartbeat_ns)}{m.group(2)}", text)
    if n != 1:
        raise RuntimeError(f"{LOCKSTEP_PROFILE_PATH}: expected one heartbeat_period, found {n}")
    return out


def use_pvq_profile(environ: MutableMapping[str, str] | None = None) -> str:
    """Name pvq's profile in ``environ`` (default: this process' environment) unless one is named already.

    Returns the profile file in force. ``os.environ`` is what Fast DDS reads (``getenv``) when this process
    creates its first participant, so call this before the first ``rclpy.init``; a mapping that is passed is
    the environment of processes still to start. A profile the user named is kept.
    """
    env = os.environ if environ is None else environ
    current = env.get(PROFILES_FILE_VAR)
    if current:
        return current
    env[PROFILES_FILE_VAR] = str(PROFILE_PATH)
    return str(PROFILE_PATH)


# ----- the process environment -------------------------------------------------------------------------------
#: Largest ROS_DOMAIN_ID whose DDS ports stay valid on Linux (ROS 2 documentation: 0..101 safe, 0..232 valid).
DOMAIN_ID_MAX = 232


def domain_id_env_problem(env: Mapping[str, str]) -> str:
    """Why ``env``'s ``ROS_DOMAIN_ID`` cannot be used, in one sentence (``""``: unset, empty or valid)."""
    text = env.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return ""
    if not text.isdigit() or not 0 <= int(text) <= DOMAIN_ID_MAX:
        return (f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']!r} is not a ROS domain id: it must be an integer within "
                f"0..{DOMAIN_ID_MAX} (0..101 is safe on every host), or unset for 0")
    return ""

# ----- the physics plane -------------------------------------------------------------------------------------
#: The physics plane (``/clock``, lock-step grants, the devices' physical coupling and ``/grid/state``) runs on a
#: DDS domain of its own, so that the SCADA plane's faults (the fault layer, a cut test-host link) never touch it
#: (docs/planes.md). Its id is the SCADA domain's plus this offset, modulo :data:`PHYSICS_DOMAIN_COUNT`: always
#: one of 0..99, whose DDS ports lie below Linux' ephemeral port range (docs/multi-host.md: above 101 another
#: socket can take a participant's well-known port; one lock-step run in about twelve then lost a member's
#: physics participant), never the SCADA id itself and never one of the launcher's default SCADA ids 100..200;
#: one-to-one over 100..199 (-> 50..99, 0..49; 200 shares 100's), so default runs rarely share a physics plane.
PHYSICS_DOMAIN_OFFSET = 50
PHYSICS_DOMAIN_COUNT = 100


def physics_domain_id(scada_domain_id: int) -> int:
    """The physics plane's ROS domain id of a run whose SCADA plane is on ``scada_domain_id``.

    :raises ValueError: ``scada_domain_id`` outside 0..232."""
    if not 0 <= int(scada_domain_id) <= DOMAIN_ID_MAX:
        raise ValueError(f"ROS domain id must be within 0..{DOMAIN_ID_MAX}, got {scada_domain_id}")
    return (int(scada_domain_id) + PHYSICS_DOMAIN_OFFSET) % PHYSICS_DOMAIN_COUNT

#: Thread-pool sizes of every node process: the OPF's and the power flow's matrices are far too small for
#: parallel BLAS or OpenMP, whose idle threads spin on the CPU the other nodes need (benchmarks/RESULTS.md,
#: latency).
SINGLE_THREAD_ENV: Mapping[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def launch_environment(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of every node of a run: ``base`` (default: the caller's) plus the run's settings.

    ``ROS_DOMAIN_ID`` is always set to ``domain_id``; ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to
    ``LOCALHOST`` (kept if the caller set it); Python output is unbuffered and ROS console output uncoloured,
    so that the logs are complete and readable while the run goes on. The thread pools of OpenMP and OpenBLAS
    default to one thread (:data:`SINGLE_THREAD_ENV`, kept if the caller set them). Fast DDS reads pvq's
    participant profile (:func:`use_pvq_profile`) unless the caller names a profile file of its own.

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
