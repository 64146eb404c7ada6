"""The process supervisor and process faults (pvq_nodes.launch.supervisor, process_faults) with real children."""

from __future__ import annotations

import os
import signal
import sys
import textwrap
import time
from pathlib import Path

import pytest

from pvq_nodes.launch.supervisor import (DEFAULT_DOMAIN_RANGE, ProcessDied, ProcessSpec, ProcessStartError,
                                         StartupTimeout, StopRequested, Supervisor, default_domain_id,
                                         describe_returncode)
from pvq_nodes.process.contract import STACK_DUMP_SIGNAL, launch_environment

# A child that logs "ready", then on SIGINT logs the wall time it got it and exits 0 (like a ROS node).
POLITE = """
import signal, sys, time
def on_int(signum, frame):
    print(f"SIGINT at {time.time():.6f}", flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, on_int)
print("ready", flush=True)
while True:
    time.sleep(0.01)
"""

# A child that ignores SIGINT (and SIGTERM too if asked).
STUBBORN = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
if "term" in sys.argv[1:]:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
print("ready", flush=True)
while True:
    time.sleep(0.01)
"""


def spec(tmp_path: Path, name: str, script: str, *args: str) -> ProcessSpec:
    return ProcessSpec(name, (sys.executable, "-c", textwrap.dedent(script), *args), tmp_path / "logs" / f"{name}.log")


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def sup():
    supervisor = Supervisor(env=launch_environment(150), interrupt_timeout_s=3.0, terminate_timeout_s=2.0)
    yield supervisor
    supervisor.close()
    assert all(not p.running for p in supervisor.processes.values())


def test_describe_returncode():
    assert describe_returncode(0) == "exit code 0"
    assert describe_returncode(3) == "exit code 3"
    assert describe_returncode(-9) == "signal 9 (SIGKILL)"
    assert describe_returncode(-2) == "signal 2 (SIGINT)"
    assert describe_returncode(None) == "running"


def test_default_domain_id_is_in_range_and_follows_the_pid():
    low, high = DEFAULT_DOMAIN_RANGE
    ids = {default_domain_id(pid) for pid in range(1000, 1300)}
    assert min(ids) == low and max(ids) == high
    assert default_domain_id(1234) != default_domain_id(1235)
    assert low <= default_domain_id() <= high


def test_launch_environment_sets_domain_and_keeps_callers_discovery_range():
    env = launch_environment(123, base={"PATH": "/bin", "ROS_DOMAIN_ID": "7"})
    assert env["ROS_DOMAIN_ID"] == "123"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["PATH"] == "/bin"
    kept = launch_environment(5, base={"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert kept["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    with pytest.raises(ValueError, match="0..232"):
        launch_environment(233)


def test_launch_environment_keeps_thread_pools_at_one_unless_the_caller_set_them():
    env = launch_environment(5, base={"PATH": "/bin"})
    assert env["OMP_NUM_THREADS"] == "1" and env["OPENBLAS_NUM_THREADS"] == "1"
    assert launch_environment(5, base={"OMP_NUM_THREADS": "4"})["OMP_NUM_THREADS"] == "4"


def test_realtime_priority_is_asked_for_in_the_environment_taken_by_every_thread_and_left(sup, tmp_path):
    spec_rt = ProcessSpec("fifo", (sys.executable, "-c", "pass"), tmp_path / "fifo.log", rt_priority=7)
    assert spec_rt.environment({"PATH": "/bin"})["PVQ_RT_PRIORITY"] == "7"
    assert "PVQ_RT_PRIORITY" not in ProcessSpec("plain", ("x",), tmp_path / "p.log").environment({})
    with pytest.raises(ValueError, match="0..99"):
        ProcessSpec("bad", ("x",), tmp_path / "bad.log", rt_priority=100)
    if os.geteuid() != 0:
        pytest.skip("SCHED_FIFO needs root (or CAP_SYS_NICE)")
    # a thread that exists before the priority is applied (like the DDS threads) and one created after it
    script = textwrap.dedent("""
        import os, sys, threading
        from pvq_nodes.process.realtime import apply_from_environment, leave_realtime
        early = threading.Event(); stop = threading.Event()
        threading.Thread(target=lambda: (early.set(), stop.wait(30)), daemon=True).start(); early.wait()
        print('before', os.sched_getscheduler(0) == os.SCHED_FIFO)
        print('applied', apply_from_environment('fifo'))
        threading.Thread(target=lambda: stop.wait(30), daemon=True).start()
        tids = os.listdir('/proc/self/task')
        print('threads', len(tids), all(os.sched_getscheduler(int(t)) == os.SCHED_FIFO for t in tids),
              {os.sched_getparam(int(t)).sched_priority for t in tids})
        print('left', leave_realtime(), all(os.sched_getscheduler(int(t)) == os.SCHED_OTHER for t in tids),
              'again', leave_realtime())
        sys.stdout.flush(); stop.set()
    """)
    sup.start(ProcessSpec("fifo", (sys.executable, "-c", script), tmp_path / "fifo.log", rt_priority=7))
    assert sup.wait_for_exit("fifo", 20) == 0, (tmp_path / "fifo.log").read_text()
    assert (tmp_path / "fifo.log").read_text().split() == ["before", "False", "applied", "7", "threads", "3",
                                                           "True", "{7}", "left", "True", "True", "again", "False"]


def test_a_bad_or_refused_priority_is_named_and_the_node_runs_on(sup, tmp_path):
    script = "from pvq_nodes.process.realtime import apply_from_environment; print(apply_from_environment('n'))"
    bad = ProcessSpec("badrt", (sys.executable, "-c", script), tmp_path / "badrt.log",
                      extra_env={"PVQ_RT_PRIORITY": "high"})
    sup.start(bad)
    assert sup.wait_for_exit("badrt", 20) == 0
    text = (tmp_path / "badrt.log").read_text()
    assert "PVQ_RT_PRIORITY must be an integer in 0..99, got 'high'" in text and text.split()[-1] == "0"


def test_a_lock_step_process_runs_under_sched_batch_and_so_do_the_threads_it_starts(sup, tmp_path):
    with pytest.raises(ValueError, match="batch and rt_priority exclude each other"):
        ProcessSpec("both", ("x",), tmp_path / "both.log", batch=True, rt_priority=5)
    script = textwrap.dedent("""
        import os, threading
        from pvq_nodes.process.realtime import apply_batch_from_environment
        print('before', os.sched_getscheduler(0) == os.SCHED_BATCH)
        print('applied', apply_batch_from_environment('b'))
        stop = threading.Event()
        threading.Thread(target=lambda: stop.wait(30), daemon=True).start()   # like the DDS threads, made later
        tids = os.listdir('/proc/self/task')
        print('threads', len(tids), all(os.sched_getscheduler(int(t)) == os.SCHED_BATCH for t in tids), flush=True)
        stop.set()
    """)
    sup.start(ProcessSpec("batch", (sys.executable, "-c", script), tmp_path / "batch.log", batch=True))
    assert sup.wait_for_exit("batch", 20) == 0, (tmp_path / "batch.log").read_text()
    assert (tmp_path / "batch.log").read_text().split() == ["before", "False", "applied", "True", "threads", "2",
                                                            "True"]
    bad = ProcessSpec("badbatch", (sys.executable, "-c", script), tmp_path / "badbatch.log",
                      extra_env={"PVQ_SCHED_BATCH": "yes"})
    sup.start(bad)
    assert sup.wait_for_exit("badbatch", 20) == 0
    text = (tmp_path / "badbatch.log").read_text()
    assert "b: PVQ_SCHED_BATCH must be 0 or 1, got 'yes'; running at the default scheduling policy" in text
    assert "applied False" in text


def test_child_gets_environment_own_process_group_and_log(sup, tmp_path):
    script = "import os; print('domain', os.environ['ROS_DOMAIN_ID'], os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'])"
    proc = sup.start(spec(tmp_path, "envcheck", script))
    assert sup.wait_for_exit("envcheck", 20) == 0
    assert (tmp_path / "logs" / "envcheck.log").read_text().strip() == "domain 150 LOCALHOST"
    polite = sup.start(spec(tmp_path, "polite", POLITE))
    sup.wait_for_log("polite", r"^ready$", 20)
    assert os.getpgid(polite.pid) == polite.pid != os.getpgid(0)
    assert sup.pid("polite") == polite.pid
    assert proc.returncode == 0


def test_duplicate_name_and_bad_executable_are_refused(sup, tmp_path):
    sup.start(spec(tmp_path, "a", "pass"))
    with pytest.raises(ProcessStartError, match="already started"):
        sup.start(spec(tmp_path, "a", "pass"))
    with pytest.raises(ProcessStartError, match="no-such-program"):
        sup.start(ProcessSpec("b", ("/nonexistent/no-such-program",), tmp_path / "b.log"))


def test_death_is_reported_with_exit_code_and_log_tail(sup, tmp_path):
    sup.start(spec(tmp_path, "ok", POLITE))
    sup.start(spec(tmp_path, "crasher", "import sys; print('line one'); print('boom: bad parameter', flush=True); sys.exit(3)"))
    sup.wait_for_exit("crasher", 20)
    with pytest.raises(ProcessDied) as info:
        sup.check_alive()
    err = info.value
    assert err.name == "crasher" and err.returncode == 3
    assert str(err).startswith("node crasher died (exit code 3); last log lines: ")
    assert "boom: bad parameter" in str(err)
    sup.check_alive(ignore=("crasher",))  # the other one still runs


def test_sigkill_is_reported_as_a_signal(sup, tmp_path):
    victim = sup.start(spec(tmp_path, "victim", POLITE))
    sup.wait_for_log("victim", "ready", 20)
    os.kill(victim.pid, signal.SIGKILL)
    with pytest.raises(ProcessDied, match=r"node victim died \(signal 9 \(SIGKILL\)\)"):
        sup.wait_until(lambda: False, 20, "never")


def test_wait_for_log_times_out_with_a_message(sup, tmp_path):
    sup.start(spec(tmp_path, "quiet", POLITE))
    with pytest.raises(StartupTimeout, match="quiet to log 'never printed'"):
        sup.wait_for_log("quiet", "never printed", 1.0)


def test_wait_for_log_raises_when_the_process_dies_first(sup, tmp_path):
    sup.start(spec(tmp_path, "early", "import sys; sys.exit(4)"))
    with pytest.raises(ProcessDied, match="exit code 4"):
        sup.wait_for_log("early", "ready", 20)


def test_stop_escalates_sigint_sigterm_sigkill(sup, tmp_path):
    for name, script, args in (("polite", POLITE, ()), ("no_int", STUBBORN, ()), ("no_term", STUBBORN, ("term",))):
        sup.start(spec(tmp_path, name, script, *args))
    for name in ("polite", "no_int", "no_term"):
        sup.wait_for_log(name, "ready", 20)
    t0 = time.monotonic()
    codes = sup.stop(["polite", "no_int", "no_term"], interrupt_timeout_s=1.0, terminate_timeout_s=1.0)
    elapsed = time.monotonic() - t0
    assert codes == {"polite": 0, "no_int": -signal.SIGTERM, "no_term": -signal.SIGKILL}
    assert sup.process("polite").signals_sent == ["SIGINT"]
    assert sup.process("no_int").signals_sent == ["SIGINT", "SIGTERM"]
    assert sup.process("no_term").signals_sent == ["SIGINT", "SIGTERM", "SIGKILL"]
    assert 1.9 < elapsed < 10


# A child that, like a pvq node (node_main.serve), writes its stacks on STACK_DUMP_SIGNAL, and then hangs in its
# teardown after SIGINT.
HANGS_IN_TEARDOWN = """
import faulthandler, signal, sys, time
from pvq_nodes.process.contract import STACK_DUMP_SIGNAL
faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)
def stuck_in_teardown():
    while True:
        time.sleep(0.01)
try:
    print("ready", flush=True)
    while True:
        time.sleep(0.01)
except KeyboardInterrupt:
    stuck_in_teardown()
"""


def test_a_node_still_running_after_sigint_writes_its_stacks_before_sigterm(sup, tmp_path):
    node = ProcessSpec("hangs", (sys.executable, "-c", HANGS_IN_TEARDOWN), tmp_path / "logs" / "hangs.log",
                       dumps_stacks=True)
    sup.start(node)
    sup.start(spec(tmp_path, "other", STUBBORN))              # not a node: never sent the stack-dump signal
    for name in ("hangs", "other"):
        sup.wait_for_log(name, "ready", 20)
    codes = sup.stop(["hangs", "other"], interrupt_timeout_s=1.0, terminate_timeout_s=2.0)
    assert codes == {"hangs": -signal.SIGTERM, "other": -signal.SIGTERM}
    assert sup.process("hangs").signals_sent == ["SIGINT", STACK_DUMP_SIGNAL.name, "SIGTERM"]
    assert sup.process("other").signals_sent == ["SIGINT", "SIGTERM"]
    log = (tmp_path / "logs" / "hangs.log").read_text()
    marker = log.index("---- pvq run: still running 1 s after SIGINT; the stacks of its threads follow")
    assert "stuck_in_teardown" in log[marker:], log[-2000:]


def test_stop_all_stops_the_recorder_last(sup, tmp_path):
    names = ("recorder", "inverter_bus3", "feeder_solver")
    for name in names:
        sup.start(spec(tmp_path, name, POLITE))
    for name in names:
        sup.wait_for_log(name, "ready", 20)
    codes = sup.stop_all(last=("recorder",))
    assert codes == {name: 0 for name in names}
    got = {name: float(sup.wait_for_log(name, r"SIGINT at (\S+)", 1).group(1)) for name in names}
    assert got["recorder"] > got["inverter_bus3"] and got["recorder"] > got["feeder_solver"]
    # the recorder got its SIGINT only after the others had ended
    recorder = sup.process("recorder")
    for name in ("inverter_bus3", "feeder_solver"):
        assert sup.process(name).ended_monotonic_s is not None
    assert recorder.signals_sent == ["SIGINT"]


def test_stopping_kills_the_whole_process_group(sup, tmp_path):
    parent = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
print("grandchild", child.pid, flush=True)
time.sleep(600)
"""
    sup.start(spec(tmp_path, "parent", parent))
    grandchild = int(sup.wait_for_log("parent", r"grandchild (\d+)", 20).group(1))
    assert pid_alive(grandchild)
    sup.stop(["parent"], interrupt_timeout_s=1.0, terminate_timeout_s=1.0)
    deadline = time.monotonic() + 5
    while pid_alive(grandchild) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pid_alive(grandchild)


def test_exception_inside_with_leaves_nothing_running(tmp_path):
    pids = []
    with pytest.raises(RuntimeError, match="launcher bug"):
        with Supervisor(interrupt_timeout_s=2.0) as supervisor:
            for name in ("a", "b"):
                pids.append(supervisor.start(spec(tmp_path, name, STUBBORN, "term")).pid)
            supervisor.wait_for_log("b", "ready", 20)
            raise RuntimeError("launcher bug")
    assert not any(pid_alive(pid) for pid in pids)
    assert all(p.returncode is not None for p in supervisor.processes.values())
    supervisor.close()  # idempotent
    with pytest.raises(ProcessStartError, match="closed"):
        supervisor.start(spec(tmp_path, "late", "pass"))


def test_launcher_signal_becomes_a_stop_request(sup, tmp_path):
    sup.start(spec(tmp_path, "polite", POLITE))
    sup.wait_for_log("polite", "ready", 20)
    sup.install_signal_handlers()
    try:
        os.kill(os.getpid(), signal.SIGINT)
        with pytest.raises(StopRequested, match="SIGINT"):
            sup.wait_until(lambda: False, 10, "the end")
        assert sup.stop_signal == signal.SIGINT
    finally:
        sup.restore_signal_handlers()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert sup.stop(["polite"]) == {"polite": 0}


# ----- scheduled process events (EventSchedule, ProcessFaults) -----------------------------------------------
def test_process_spec_prefix_and_extra_environment_reach_the_child(sup, tmp_path):
    script = "import os, sys; print('env', os.environ['PVQ_EXTRA'], os.environ['ROS_DOMAIN_ID'], sys.argv[1:])"
    prefixed = ProcessSpec("wrapped", ("-c", script, "x"), tmp_path / "wrapped.log", argv_prefix=(sys.executable,),
                           extra_env={"PVQ_EXTRA": "netns-h5"})
    assert prefixed.command == (sys.executable, "-c", script, "x")
    sup.start(prefixed)
    assert sup.wait_for_exit("wrapped", 20) == 0
    assert (tmp_path / "wrapped.log").read_text().strip() == "env netns-h5 150 ['x']"


def event(at_s, node, sig="KILL", restart_after_s=None):
    from pvq_nodes.core.fault_events import ProcessEvent
    return ProcessEvent(at_s=at_s, node=node, signal=sig, restart_after_s=restart_after_s)


def test_event_schedule_hands_out_kills_and_restarts_once_in_time_order():
    from pvq_nodes.launch.process_faults import EventSchedule

    schedule = EventSchedule([event(0.9, "opf_dispatcher", restart_after_s=0.3), event(0.5, "inverter_bus3", "TERM"),
                              event(1.2, "meter_bus4", "INT", 0.1)])
    assert schedule.next_at_s == 0.5
    assert schedule.due(0.4) == []
    first = schedule.due(0.5)
    assert [(a.kind, a.node, a.signal, a.signum) for a in first] == [("kill", "inverter_bus3", "TERM", signal.SIGTERM)]
    assert schedule.due(0.5) == []  # each action once
    assert [(a.kind, a.node) for a in schedule.due(1.0)] == [("kill", "opf_dispatcher")]
    # 0.9 + 0.3 is not exactly 1.2 in binary: still due at 1.2; a restart before a kill at the same time
    assert [(a.kind, a.node, a.at_s) for a in schedule.due(1.2)] == [("restart", "opf_dispatcher", 1.2),
                                                                     ("kill", "meter_bus4", 1.2)]
    assert schedule.due(float("nan")) == [] and schedule.due(None) == []
    assert [a.kind for a in schedule.pending] == ["restart"]
    assert schedule.cancel_restart(2) and not schedule.cancel_restart(2)
    assert schedule.pending == [] and schedule.next_at_s is None


def test_event_schedule_late_clock_catches_up_with_everything_due():
    from pvq_nodes.launch.process_faults import EventSchedule

    schedule = EventSchedule([event(0.2, "a", restart_after_s=0.1), event(0.5, "a")])
    assert [(a.kind, a.at_s) for a in schedule.due(10.0)] == [("kill", 0.2), ("restart", 0.3), ("kill", 0.5)]


@pytest.mark.parametrize("events, message", [
    ([event(1.0, "inverter_bus9")], r"faults.events\[0\].node: no node 'inverter_bus9' in this run"),
    ([event(1.0, "scenario_clock")], r"faults.events\[0\].node: scenario_clock cannot be killed: sim time"),
    ([event(1.0, "feeder_solver", "STOP")], r"faults.events\[0\].signal: must be one of KILL, TERM, INT, got 'STOP'"),
    ([event(-1.0, "feeder_solver")], r"faults.events\[0\].at_s: must be a finite time >= 0, got -1"),
    ([event(1.0, "feeder_solver", restart_after_s=0.0)], r"faults.events\[0\].restart_after_s: must be > 0"),
    ([event(1.0, "feeder_solver"), event(1.5, "feeder_solver", restart_after_s=1)],
     r"faults.events\[1\]: feeder_solver is killed at 1 s by faults.events\[0\] and not restarted"),
    ([event(1.0, "feeder_solver", restart_after_s=0.5), event(1.4, "feeder_solver")],
     r"faults.events\[1\].at_s: feeder_solver is down from 1 s to 1.5 s"),
])
def test_event_schedule_refuses_events_it_cannot_execute(events, message):
    from pvq_nodes.launch.process_faults import EventSchedule, EventScheduleError

    with pytest.raises(EventScheduleError, match=message):
        EventSchedule(events, nodes=["feeder_solver", "scenario_clock"],
                      protected={"scenario_clock": "sim time would start again"})


def wait_for(condition, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def faults_for(sup, events, said):
    from pvq_nodes.launch.plan import survivable_death
    from pvq_nodes.launch.process_faults import EventSchedule, ProcessFaults

    return ProcessFaults(sup, EventSchedule(events, nodes=list(sup.processes)), tolerate=survivable_death,
                         say=said.append, ignore=("scenario_clock",))


def test_scheduled_kill_and_restart_is_no_failure_and_appends_to_the_log(sup, tmp_path):
    sup.start(spec(tmp_path, "opf_dispatcher", POLITE))
    sup.wait_for_log("opf_dispatcher", "ready", 20)
    first_pid = sup.pid("opf_dispatcher")
    said: list[str] = []
    faults = faults_for(sup, [event(0.9, "opf_dispatcher", "KILL", 0.3)], said)
    faults.step(0.5)
    assert faults.records[0]["status"] == "not reached" and sup.process("opf_dispatcher").running
    faults.step(0.905)
    record = faults.records[0]
    assert record["executed_at_s"] == 0.905 and record["pid"] == first_pid and record["wall_s"] >= 0
    wait_for(lambda: not sup.process("opf_dispatcher").running)
    faults.step(1.0)  # the death is the scheduled one: recorded in the event, not a failure
    assert record["ended"] == "signal 9 (SIGKILL)" and record["exit_code"] == -9 and record["ended_at_s"] == 1.0
    assert faults.deaths == [] and said == []
    faults.step(1.2)
    assert record["status"] == "restarted" and record["restarted_at_s"] == 1.2
    new = sup.process("opf_dispatcher")
    assert new.pid == record["new_pid"] != first_pid and new.generation == 1
    assert [p.pid for p in sup.history] == [first_pid]
    wait_for(lambda: new.log_text().count("ready") == 2)
    log = new.log_text()
    assert "---- pvq run: SIGKILL sent to pid" in log and "at t = 0.905 s sim" in log
    assert log.index("SIGKILL sent") < log.index("restarted at t = 1.200 s sim after SIGKILL at 0.9 s") \
        < log.rindex("ready")
    faults.step(2.0)
    assert faults.deaths == [] and sup.stop(["opf_dispatcher"]) == {"opf_dispatcher": 0}


def test_restart_kills_an_instance_that_ignored_its_signal(sup, tmp_path):
    sup.start(spec(tmp_path, "meter_bus4", STUBBORN, "term"))
    sup.wait_for_log("meter_bus4", "ready", 20)
    faults = faults_for(sup, [event(1.0, "meter_bus4", "TERM", 0.5)], [])
    faults.step(1.0)
    assert sup.process("meter_bus4").running  # SIGTERM ignored
    faults.step(1.5)
    record = faults.records[0]
    assert record["status"] == "restarted" and record["ended"] == "signal 9 (SIGKILL)"
    assert sup.history[0].signals_sent == ["SIGTERM", "SIGKILL"] and faults.deaths == []


def test_unscheduled_deaths_of_any_node_but_the_clock_are_announced_and_tolerated(sup, tmp_path):
    names = ("inverter_bus5", "feeder_solver", "recorder", "scenario_clock", "not_a_pvq_node")
    for name in names:
        sup.start(spec(tmp_path, name, POLITE))
    for name in names:
        sup.wait_for_log(name, "ready", 20)
    said: list[str] = []
    faults = faults_for(sup, [event(1.5, "inverter_bus5", restart_after_s=0.2)], said)
    victim = sup.pid("inverter_bus5")
    os.kill(victim, signal.SIGKILL)
    wait_for(lambda: not sup.process("inverter_bus5").running)
    faults.step(0.7)
    assert len(said) == 1 and said[0].startswith("pvq run: node inverter_bus5 died (signal 9 (SIGKILL)); last log")
    assert said[0].endswith("(t = 0.70 s sim; the run goes on without it)")
    assert faults.deaths == [{"node": "inverter_bus5", "pid": victim, "how": "signal 9 (SIGKILL)", "exit_code": -9,
                              "at_s": 0.7, "wall_s": faults.deaths[0]["wall_s"], "generation": 0,
                              "tolerated": True}]
    faults.step(1.8)  # its scheduled kill finds nothing to kill: no restart either
    assert faults.records[0]["status"].startswith("skipped: inverter_bus5 had already ended (signal 9")
    assert faults.records[0]["restarted_at_s"] is None and sup.history == []
    os.kill(sup.pid("scenario_clock"), signal.SIGKILL)  # the caller's business
    os.kill(sup.pid("feeder_solver"), signal.SIGKILL)
    os.kill(sup.pid("recorder"), signal.SIGKILL)
    wait_for(lambda: not any(sup.process(n).running for n in ("feeder_solver", "recorder", "scenario_clock")))
    faults.step(1.9)  # the grid's solver and the recorder: the run goes on without them
    assert [d["node"] for d in faults.deaths] == ["inverter_bus5", "feeder_solver", "recorder"]
    assert all(d["tolerated"] for d in faults.deaths) and len(said) == 3
    assert said[1].startswith("pvq run: node feeder_solver died (signal 9 (SIGKILL))")
    os.kill(sup.pid("not_a_pvq_node"), signal.SIGKILL)  # a process the run does not know how to do without
    wait_for(lambda: not sup.process("not_a_pvq_node").running)
    with pytest.raises(ProcessDied, match=r"node not_a_pvq_node died \(signal 9 \(SIGKILL\)\)"):
        faults.step(2.0)
    assert not faults.deaths[-1]["tolerated"] and len(said) == 3


# ----- summaries of runs without a dispatcher and with a restarted one ---------------------------------------
def dispatch_sample(t_s, dispatch_id):
    from pvq_nodes.report.summary import DispatchSample
    return DispatchSample(t_s=t_s, dispatch_id=dispatch_id, enabled=True, status="Solve_Succeeded", success=True,
                          solve_ms=10.0, v_substation_pu=1.02, inverter_bus=(3,), inverter_p_mw=(0.01,),
                          q_cmd_mvar=(0.4,), load_bus=(4,), load_p_mw=(3.0,), load_q_mvar=(1.7,))


def grid_sample(t_s, q_mvar):
    from pvq_nodes.report.summary import GridSample
    return GridSample(t_s=t_s, converged=True, bus=(1, 2), v_pu=(1.0, 0.98), v_substation_pu=1.0,
                      p_substation_mw=5.0, q_substation_mvar=q_mvar, losses_kw=360.0)


def test_summary_without_dispatcher_has_no_dispatches_and_the_other_numbers():
    from pvq_nodes.report.summary import RunSeries, format_summary, summarize

    series = RunSeries(grid=[grid_sample(0.0, 2.0), grid_sample(1.0, 4.0)])
    summary = summarize(series, scenario="local", network="thesis", duration_s=1.0, rtf=1.0,
                        extra={"dispatch_mode": "local"})
    assert summary["dispatches"] == []
    assert summary["energy_losses_kwh"] == pytest.approx(0.1)
    assert summary["utility_q_mvar"]["mean"] == pytest.approx(3.0)
    assert "dispatches: 0 (dispatch mode local: no dispatcher" in format_summary(summary)


def test_summary_keeps_every_dispatch_of_a_restarted_dispatcher_in_time_order():
    from pvq_nodes.report.summary import RunSeries, format_summary, summarize

    # as recorded: the restarted instance's ids start again at 1; bag order is not time order
    series = RunSeries(grid=[grid_sample(0.0, 2.0), grid_sample(2.0, 2.0)],
                       dispatches=[dispatch_sample(0.25, 1), dispatch_sample(1.5, 1), dispatch_sample(0.5, 2),
                                   dispatch_sample(1.75, 2)]).sort()
    events = [{"node": "opf_dispatcher", "signal": "KILL", "at_s": 0.9, "executed_at_s": 0.905, "wall_s": 3.2,
               "ended": "signal 9 (SIGKILL)", "restarted_at_s": 1.2, "restart_wall_s": 3.8, "status": "restarted"}]
    summary = summarize(series, scenario="s", network="thesis", duration_s=2.0, rtf=0.5,
                        extra={"process_events": events, "node_deaths": []})
    assert [(d["t_s"], d["dispatch_id"]) for d in summary["dispatches"]] == [(0.25, 1), (0.5, 2), (1.5, 1), (1.75, 2)]
    text = format_summary(summary)
    assert "dispatches: 4 (the dispatcher was restarted: its dispatch ids start again at 1)" in text
    assert "opf_dispatcher: SIGKILL at 0.9 sent at 0.905 (wall 3.20), ended by signal 9 (SIGKILL), restarted at " \
           "1.200 (wall 3.80) -- restarted" in text
