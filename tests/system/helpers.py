"""What the system tests share: running ``pvq``, their ROS_DOMAIN_IDs, a run in the background, the processes of
a run in /proc, a run's scenario file, summary and bag.

A plain module (``from tests.system.helpers import ...``, as tests/system/test_plant_models.py imports): no
fixtures, so that every test file keeps its own constants (run timeouts, domain range).
"""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator, TypeVar

import yaml

from pvq_nodes.core.scenario import shipped_scenarios
from pvq_nodes.launch.domain_lease import first_free_run_domain
from pvq_nodes.ros.bag import read_messages

T = TypeVar("T")

PVQ = Path(sys.executable).parent / "pvq"
PROGRESS_LINE = re.compile(r"t = (\d+\.\d+) / ")
#: How long a finished run's processes may take to go away before they count as left running.
LEFT_RUNNING_WAIT_S = 5.0


# ----- pvq ----------------------------------------------------------------------------------------------------
def pvq_command(*args: str) -> list[str]:
    """``pvq ARGS`` as an argv: the venv's console script, or ``python -m pvq_nodes`` without one."""
    return [str(PVQ), *args] if PVQ.exists() else [sys.executable, "-m", "pvq_nodes", *args]


def run_pvq(*args: str, timeout: float, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run ``pvq ARGS`` to its end; stdout and stderr as text."""
    return subprocess.run(pvq_command(*args), capture_output=True, text=True, timeout=timeout, env=env)


def controller_experiment(out: Path, controllers: str, faults: str, *, domain_id: int,
                          timeout: float) -> tuple[dict[str, Any], dict[tuple[str, str], dict[str, Any]]]:
    """``pvq experiment controllers variable_load`` into ``out``: its experiment.json and its records by
    (controller, fault); the experiment must exit 0."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    done = run_pvq("experiment", "controllers", "variable_load", "--controllers", controllers, "--faults", faults,
                   "--out", str(out), timeout=timeout, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads((out / "experiment.json").read_text())
    return doc, {(r["controller"], r["fault"]): r for r in doc["records"]}


def domain_ids(first: int, count: int, offset: int = 0) -> Callable[[], int]:
    """A picker of ROS_DOMAIN_IDs in ``first .. first + count - 1``: a new one at every call (per pid, and
    ``offset`` apart between test files that share the range, so that parallel runs rarely meet)."""
    calls = itertools.count()

    def domain_id() -> int:
        """A ROS_DOMAIN_ID of its own for this run, in the picker's range: the next whose SCADA and physics
        domains no run on this host leases (another pytest run's included; docs/launcher.md, "Domain leases")."""
        def candidate() -> int:
            return first + (os.getpid() * 7 + offset + next(calls)) % count
        free = first_free_run_domain(candidate() for _ in range(count))
        return candidate() if free is None else free      # all leased: the run names the holder
    return domain_id


# ----- a run in the background --------------------------------------------------------------------------------
class Launched:
    """A ``pvq ARGS`` started in the background, its stderr collected line by line (in ``lines``)."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(pvq_command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def wait_for(self, predicate: Callable[[], T], timeout_s: float, what: str) -> T:
        """Poll ``predicate`` (50 ms) until it is truthy; AssertionError when the run ends or time is up first."""
        deadline = time.monotonic() + timeout_s
        while not (value := predicate()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no {what} (run ended: {self.proc.poll()}); stderr: {''.join(self.lines)}")
            time.sleep(0.05)
        return value

    def wait_for_line(self, text: str, timeout_s: float) -> None:
        """Wait for a stderr line containing ``text``."""
        self.wait_for(lambda: any(text in line for line in self.lines), timeout_s, f"stderr line with {text!r}")

    def wait_for_sim_time(self, t_s: float, timeout_s: float) -> float:
        """Wait for a progress line at ``t_s`` or later (the first ones may be missed while DDS matches); the latest
        sim time seen."""
        def reached() -> list[float]:
            seen = [float(m.group(1)) for line in self.lines if (m := PROGRESS_LINE.search(line))]
            return [max(seen)] if seen and max(seen) >= t_s else []
        [latest_s] = self.wait_for(reached, timeout_s, f"progress line at t >= {t_s} s")
        return latest_s

    def finish(self, timeout_s: float) -> tuple[int, str]:
        """Wait for the end; the exit code and the whole stderr."""
        code = self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=10)
        return code, "".join(self.lines)

    def kill(self) -> None:
        """SIGKILL, if it still runs (for ``finally:``)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


# ----- the processes of a run (/proc) -------------------------------------------------------------------------
def command_lines() -> Iterator[tuple[int, bytes]]:
    """``(pid, raw /proc/<pid>/cmdline)`` of every process but this one that can be read."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            yield int(entry.name), (entry / "cmdline").read_bytes()
        except OSError:
            continue


def processes_mentioning(text: str) -> dict[int, str]:
    """pid -> command line (arguments joined by spaces, one after the last) of every process whose command line
    contains ``text``."""
    found = {}
    for pid, raw in command_lines():
        cmdline = raw.replace(b"\0", b" ").decode(errors="replace")
        if text in cmdline:
            found[pid] = cmdline
    return found


def run_processes(out: Path) -> dict[int, str]:
    """The processes of the run writing to ``out``: their command line names its params file."""
    return processes_mentioning(str(out / "params.yaml"))


def node_pids(out: Path, node: str) -> list[int]:
    """Pids of the processes of the run writing to ``out`` that run node ``node``."""
    params, node_arg = str(out / "params.yaml"), f"__node:={node}"
    found = []
    for pid, raw in command_lines():
        args = [a.decode(errors="replace") for a in raw.split(b"\0")]
        if params in args and node_arg in args:
            found.append(pid)
    return found


def assert_none_left(find: Callable[[], Any], wait_s: float = LEFT_RUNNING_WAIT_S) -> None:
    """``find()`` (the processes of a run) empty within ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while (left := find()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, f"processes left running: {left}"


def assert_nothing_left(out: Path) -> None:
    """No process of the run writing to ``out`` is left running (a few seconds after its end)."""
    assert_none_left(lambda: run_processes(out))


# ----- a run's input and output -------------------------------------------------------------------------------
def scenario_file(tmp_path: Path, name: str, base: str = "variable_load", **changes: Any) -> Path:
    """The shipped scenario ``base`` as ``tmp_path/<name>.yaml`` under the name ``name``, with top-level keys
    replaced or added (``dispatch`` entries are merged into the shipped ones)."""
    data = yaml.safe_load(shipped_scenarios()[base].read_text())
    data["name"] = name
    for key, value in changes.items():
        data[key] = {**data.get("dispatch", {}), **value} if key == "dispatch" else value
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def read_summary(out: Path) -> dict[str, Any]:
    """A run's summary.json."""
    return json.loads((out / "summary.json").read_text())


def read_log(out: Path, node: str) -> str:
    """The log of process ``node`` of a run."""
    return (out / "logs" / f"{node}.log").read_text()


def assert_nodes_ended_cleanly(summary: dict[str, Any], out: Path, *, expected: dict[str, int] | None = None) -> None:
    """Every node process of the run ended with exit code 0 (or the one in ``expected``); a failure names the
    nodes, their exit codes and the tails of their logs (a signal shows as a negative code, e.g. -11 SIGSEGV)."""
    wanted = expected or {}
    wrong = {name: code for name, code in summary["nodes"].items() if code != wanted.get(name, 0)}
    if wrong:
        tails = "".join(f"\n---- {name} (exit code {code}) log tail:\n{read_log(out, name)[-1500:]}"
                        for name, code in wrong.items() if (out / "logs" / f"{name}.log").exists())
        raise AssertionError(f"nodes that did not end as expected: {wrong}{tails}")


def dispatch_at(summary: dict[str, Any], t_s: float, out: Path | None = None) -> dict[str, Any]:
    """The one dispatch of the summary at ``t_s`` (30 ms either side); with ``out``, a failure shows the tails of
    the dispatcher's and the clock's logs."""
    hits = [d for d in summary["dispatches"] if abs(d["t_s"] - t_s) < 0.03]
    if len(hits) != 1:
        logs = ("" if out is None else f"; dispatcher log:\n{read_log(out, 'opf_dispatcher')[-3000:]}"
                f"\nclock log:\n{read_log(out, 'scenario_clock')[-1500:]}")
        raise AssertionError(f"{len(hits)} dispatches at {t_s} s, expected one; dispatched at "
                             f"{[d['t_s'] for d in summary['dispatches']]}{logs}")
    return hits[0]


def messages(bag: Path, topic: str) -> list[Any]:
    """Every message of ``topic`` in the bag, decoded, in time order."""
    return [reader.deserialize(meta.rawdata, meta.msgtype) for meta, reader in read_messages(bag, [topic])]


def injections(bag: Path, bus: int, *, load: bool) -> list[Any]:
    """Every physical injection of the device at ``bus`` in the bag (a meter's draws with ``load``, else a
    plant's), entries of ``/physics/injections``, in time order."""
    return [entry for msg in messages(bag, "/physics/injections") for entry in (msg.loads if load else msg.inverters)
            if entry.bus == bus]
