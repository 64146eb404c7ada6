"""Process faults over real DDS: ``pvq run`` with a scheduled dispatcher kill and restart, an unscheduled death of
an inverter, and a run without dispatcher (``dispatch.mode: local``). Checked from exit code, stderr, bag and
summary.json.

Each run has its own tmp folder and ROS_DOMAIN_ID. The scenarios are variable_load (thesis 5.3) at its own
real-time factor (0.5), with the fault keys added in a copy written to tmp.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.scenario import load_scenario
from pvq_nodes.report import load_series

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent
PVQ = BIN / "pvq"
RUN_TIMEOUT_S = 400
VARIABLE_LOAD = load_scenario("variable_load").source
PROGRESS_LINE = re.compile(r"t = (\d+\.\d+) / ")
_domains = itertools.count()


def domain_id() -> int:
    """A ROS_DOMAIN_ID of its own per run (201..232, as tests/system/test_run.py; offset so they rarely meet)."""
    return 201 + (os.getpid() * 7 + 16 + next(_domains)) % 32


def pvq_command(*args: str) -> list[str]:
    return [str(PVQ), *args] if PVQ.exists() else [sys.executable, "-m", "pvq_nodes", *args]


def scenario_file(tmp_path: Path, name: str, **changes) -> Path:
    """variable_load.yaml with top-level keys replaced or added (``dispatch`` entries are merged)."""
    data = yaml.safe_load(VARIABLE_LOAD.read_text())
    data["name"] = name
    for key, value in changes.items():
        if key == "dispatch":
            data["dispatch"] = {**data.get("dispatch", {}), **value}
        else:
            data[key] = value
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def node_pids(out: Path, node: str) -> list[int]:
    """Pids of the processes of this run (their command line names its params file) running node ``node``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in cmdline]
        if str(out / "params.yaml") in args and f"__node:={node}" in args:
            found.append(int(entry.name))
    return found


def assert_nothing_left(out: Path) -> None:
    marker = str(out / "params.yaml").encode()
    deadline = time.monotonic() + 5
    while (left := [e.name for e in Path("/proc").iterdir() if e.name.isdigit() and marker in _cmdline(e)]) \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, f"processes left running: {left}"


def _cmdline(entry: Path) -> bytes:
    try:
        return (entry / "cmdline").read_bytes()
    except OSError:
        return b""


class Launched:
    """A ``pvq run`` in the background, its stderr collected line by line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(pvq_command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def wait_for_line(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(text in line for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no stderr line with {text!r}; got: {''.join(self.lines)}")
            time.sleep(0.05)

    def wait_for_sim_time(self, t_s: float, timeout_s: float) -> float:
        """Wait for a progress line at ``t_s`` or later (the first ones may be missed while DDS matches)."""
        deadline = time.monotonic() + timeout_s
        while True:
            seen = [float(m.group(1)) for line in self.lines if (m := PROGRESS_LINE.search(line))]
            if seen and max(seen) >= t_s:
                return max(seen)
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no progress line at t >= {t_s} s; got: {''.join(self.lines)}")
            time.sleep(0.05)

    def finish(self, timeout_s: float = RUN_TIMEOUT_S) -> tuple[int, str]:
        code = self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=10)
        return code, "".join(self.lines)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def test_dispatcher_killed_and_restarted_on_schedule_is_no_failure(tmp_path):
    # 4 s of sim time, so that the restarted dispatcher (start-up and DDS matching take seconds of wall time)
    # dispatches well before the end
    path = scenario_file(tmp_path, "dispatcher_restart", duration_s=4.0, faults={"events": [
        {"at_s": 0.9, "kill": "opf_dispatcher", "signal": "KILL", "restart_after_s": 0.3}]})
    out = tmp_path / "run"
    done = subprocess.run(pvq_command("run", str(path), "--out", str(out), "--domain-id", str(domain_id()),
                                      "--no-plots"), capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert "died" not in done.stderr

    summary = json.loads((out / "summary.json").read_text())
    [event] = summary["process_events"]
    assert event["node"] == "opf_dispatcher" and event["signal"] == "KILL" and event["status"] == "restarted"
    # executed at the first sim time the launcher sees at or after the scheduled one (late on a loaded machine)
    assert 0.9 <= event["executed_at_s"] <= event["restarted_at_s"] < 3.0 and event["restarted_at_s"] >= 1.2
    assert event["ended"] == "signal 9 (SIGKILL)" and event["new_pid"] != event["pid"]
    assert 0 < event["wall_s"] < event["restart_wall_s"]
    assert summary["node_deaths"] == [] and summary["exit_code"] == 0
    assert summary["nodes"]["opf_dispatcher"] == 0  # the restarted instance, stopped at the end

    series = load_series(out / "bag")
    killed_s, restarted_s = event["executed_at_s"], event["restarted_at_s"]
    before = [d for d in series.dispatches if d.t_s < killed_s]
    after = [d for d in series.dispatches if d.t_s > restarted_s]
    assert [round(d.t_s, 2) for d in before][:3] == [0.25, 0.5, 0.75]
    assert after, "no DispatcherStatus from the restarted dispatcher"
    assert not [d for d in series.dispatches if killed_s < d.t_s <= restarted_s]  # the gap
    # the new instance counts from 1 again: at most one id per period since its restart (the first ones may be
    # missed by the recorder while DDS matches the new publisher)
    for d in after:
        assert d.dispatch_id <= (d.t_s - restarted_s) / 0.25 + 1 + 1e-6, (d.t_s, d.dispatch_id)
    assert len(summary["dispatches"]) == len(series.dispatches)
    assert [d["t_s"] for d in summary["dispatches"]] == sorted(d["t_s"] for d in summary["dispatches"])
    assert series.grid[-1].t_s > 3.9  # the rest of the system ran on throughout

    log = (out / "logs" / "opf_dispatcher.log").read_text()
    assert log.count("OPF built") == 2
    assert log.index("---- pvq run: SIGKILL sent") < log.index("---- pvq run: restarted at t = ") \
        < log.rindex("OPF built")
    assert "restarted at" in (out / "summary.txt").read_text()
    assert_nothing_left(out)


def test_unscheduled_inverter_death_is_reported_and_the_run_goes_on_to_its_end(tmp_path):
    out = tmp_path / "killed"
    run = Launched("run", "variable_load", "--out", str(out), "--domain-id", str(domain_id()), "--no-plots")
    try:
        killed_after_s = run.wait_for_sim_time(0.5, RUN_TIMEOUT_S)
        assert killed_after_s < 1.4, "the run went too far before the kill to test anything"
        victims = node_pids(out, "inverter_bus5")
        assert len(victims) == 1
        os.kill(victims[0], signal.SIGKILL)
        run.wait_for_line("pvq run: node inverter_bus5 died (signal 9 (SIGKILL)); last log lines:", 60)
        assert run.proc.poll() is None  # announced at once, and the run goes on
        code, stderr = run.finish()
    finally:
        run.kill()
    assert code == 1, stderr
    assert "the run goes on without it" in stderr
    assert "t = 2.00 / 2.00 s sim" in stderr  # to its end
    assert "pvq run: node inverter_bus5 died during the run (signal 9 (SIGKILL) at t = " in stderr

    series = load_series(out / "bag")  # closed by the recorder: readable
    assert series.grid[-1].t_s > 1.9
    assert series.inverters[3][-1].t_s > 1.9
    assert all(series.meters[bus][-1].t_s > 1.9 for bus in (2, 4, 6))
    assert 0.5 <= series.inverters[5][-1].t_s < 1.5  # bus 5 telemetry ends at the kill
    assert [d for d in series.dispatches if d.t_s > 1.5]  # the dispatcher went on too

    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_code"] == 1 and "inverter_bus5 died during the run" in summary["result"]
    [death] = summary["node_deaths"]
    assert death["node"] == "inverter_bus5" and death["how"] == "signal 9 (SIGKILL)" and death["tolerated"]
    assert 0.5 <= death["at_s"] < 1.5
    assert summary["nodes"]["inverter_bus5"] == -9
    others = {name: c for name, c in summary["nodes"].items() if name != "inverter_bus5"}
    assert all(c == 0 for c in others.values()), f"other nodes did not end cleanly: {others}"
    assert_nothing_left(out)


def test_local_mode_runs_without_dispatcher(tmp_path):
    path = scenario_file(tmp_path, "local_only", duration_s=1.2, dispatch={"mode": "local"})
    out = tmp_path / "local"
    done = subprocess.run(pvq_command("run", str(path), "--out", str(out), "--domain-id", str(domain_id()),
                                      "--no-plots"), capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert "does not record" not in done.stderr  # no wait for the dispatcher's topics
    summary = json.loads((out / "summary.json").read_text())
    assert "opf_dispatcher" not in summary["nodes"] and all(c == 0 for c in summary["nodes"].values())
    assert not (out / "logs" / "opf_dispatcher.log").exists()
    assert summary["dispatch_mode"] == "local" and summary["dispatches"] == []
    assert summary["energy_losses_kwh"] > 0 and summary["utility_q_mvar"]["mean"] is not None
    series = load_series(out / "bag")
    assert not series.dispatches and "/dispatcher/status" not in series.message_counts
    assert series.grid[-1].t_s > 1.1 and sorted(series.inverters) == [3, 5]
    assert "dispatch mode local" in (out / "summary.txt").read_text()
    assert_nothing_left(out)
