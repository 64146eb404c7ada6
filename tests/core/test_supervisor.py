"""The ROS-free process supervisor, with real child processes (small Python scripts)."""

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
                                         describe_returncode, launch_environment)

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


# ----- the run plan (ROS-free part of pvq_nodes.launch.runner) ------------------------------------------------
def test_plan_orders_processes_and_counts_clock_subscribers(tmp_path):
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.runner import node_module, plan_run

    plan = plan_run(load_scenario("variable_load"), tmp_path / "run", domain_id=177, python="/venv/python",
                    base_env={"PATH": "/bin"})
    assert plan.node_names == ["recorder", "inverter_bus3", "inverter_bus5", "meter_bus2", "meter_bus4",
                               "meter_bus6", "feeder_solver", "opf_dispatcher", "scenario_clock"]
    assert plan.expected_subscribers == 8  # every node but the clock follows /clock
    params = str(tmp_path / "run" / "params.yaml")
    inverter = plan.specs[1]
    assert inverter.argv == ("/venv/python", "-m", "pvq_nodes.nodes.inverter_node", "--ros-args", "-r",
                             "__node:=inverter_bus3", "--params-file", params)
    assert inverter.log_path == tmp_path / "run" / "logs" / "inverter_bus3.log"
    assert plan.specs[-1].argv[-2:] == ("-p", "expected_subscribers:=8")
    assert plan.env["ROS_DOMAIN_ID"] == "177" and plan.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert plan.env["PATH"] == "/bin"
    assert plan.bag_dir == tmp_path / "run" / "bag"
    assert "/inverter/bus5/q_cmd" in plan.recorder_topics and "/meter/bus6/telemetry" in plan.recorder_topics
    assert "/clock" not in plan.recorder_topics  # its publisher starts last
    assert node_module("meter_bus12") == "pvq_nodes.nodes.load_meter_node"
    assert not (tmp_path / "run").exists()  # planning writes nothing


def test_prepare_writes_params_and_refuses_an_existing_bag(tmp_path):
    from pvq_nodes.core.scenario import load_scenario, read_params_file
    from pvq_nodes.launch.runner import RunError, node_module, plan_run, prepare

    plan = plan_run(load_scenario("constant_q"), tmp_path / "run", domain_id=150)
    prepare(plan)
    params = read_params_file(plan.params_path)
    assert params["recorder"]["ros__parameters"]["output_dir"] == str(plan.bag_dir)
    assert set(params) == set(plan.node_names)
    assert plan.logs_dir.is_dir()
    plan.bag_dir.mkdir()
    with pytest.raises(RunError, match="already holds a bag"):
        prepare(plan)
    with pytest.raises(RunError, match="no node executable for node name 'weather_station'"):
        node_module("weather_station")


def test_default_out_dir_is_timestamped_and_unique(tmp_path):
    from datetime import datetime

    from pvq_nodes.launch.runner import default_out_dir

    now = datetime(2026, 3, 1, 14, 5, 9)
    first = default_out_dir("variable_load", root=tmp_path, now=now)
    assert first == tmp_path / "variable_load-20260301-140509"
    first.mkdir()
    assert default_out_dir("variable_load", root=tmp_path, now=now) == tmp_path / "variable_load-20260301-140509-2"
