"""Scale (issue 7): a generated 200-bus feeder with 50 plants and 10 meters in grouped processes, a real run.

``pvq scenario generate synthetic:200`` writes the feeder and the scenario (telemetry 10 Hz, power flow 10 Hz,
dispatch 4 Hz, 5 s of sim time at RTF 1); the scenario gets ``processes: {mode: grouped, devices_per_process:
30}`` (60 field devices in two ``group_node`` processes) and ``pvq run`` runs it. The run must end with exit code
0, the bag must hold every device's telemetry, every dispatch tick from 0.25 s to 5 s must be in it with one
Qcmd per plant (50), and the dispatcher must not have superseded a tick. The figures for more devices and
larger feeders are benchmarks/bench_scale.py's (benchmarks/RESULTS.md).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.network import radial_feeder
from pvq_nodes.ros import topics
from pvq_nodes.ros.bag import read_messages
from tests.system.helpers import assert_nodes_ended_cleanly, domain_ids, read_summary, run_pvq

pytestmark = [pytest.mark.slow, pytest.mark.ros]

N_BUS = 200
PLANTS = 50
METERS = 10
DEVICES_PER_PROCESS = 30
DURATION_S = 5.0
DISPATCH_PERIOD_S = 0.25
TELEMETRY_PERIOD_S = 0.1
RUN_TIMEOUT_S = 600
#: telemetry samples of each device in 5 s at 10 Hz: 50; fewer than this means the device fell far behind
MIN_SAMPLES = 25

#: A ROS_DOMAIN_ID of its own per run (201..232 as the other system tests, offset so that they rarely meet).
domain_id = domain_ids(201, 32, offset=17)


@pytest.fixture(scope="module")
def scale_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Generate the scenario, run it once for the module's tests; the paths, the process result and summary."""
    folder = tmp_path_factory.mktemp("scale")
    scenario = folder / "scale200.yaml"
    # the synthetic feeder's own inverter capacity (20 x 0.125 MVA) shared out among the 50 plants
    s_mva = sum(g.s_rating_mva for g in radial_feeder(N_BUS).inverters) / PLANTS
    generated = run_pvq(
        "scenario", "generate", f"synthetic:{N_BUS}", "--plants", f"count:{PLANTS}", "--meters", f"count:{METERS}",
        "--s-inverter-mva", repr(s_mva), "--telemetry-period", str(TELEMETRY_PERIOD_S), "--solver-period",
        str(TELEMETRY_PERIOD_S), "--dispatch-period", str(DISPATCH_PERIOD_S), "--duration", str(DURATION_S),
        "--rtf", "1", "--out", str(scenario), timeout=120)
    assert generated.returncode == 0, generated.stderr[-3000:]
    data = yaml.safe_load(scenario.read_text())
    data["processes"] = {"mode": "grouped", "devices_per_process": DEVICES_PER_PROCESS}
    scenario.write_text(yaml.safe_dump(data, sort_keys=False))
    out = folder / "run"
    done = run_pvq("run", str(scenario), "--out", str(out), "--no-plots", "--domain-id", str(domain_id()),
                   timeout=RUN_TIMEOUT_S)
    return {"data": data, "out": out, "done": done,
            "summary": read_summary(out) if (out / "summary.json").exists() else None}


def test_the_run_ends_cleanly_in_two_group_processes(scale_run: dict):
    done = scale_run["done"]
    assert done.returncode == 0, done.stderr[-3000:]
    summary = scale_run["summary"]
    assert summary["exit_code"] == 0
    assert set(summary["nodes"]) == {"recorder", "devices1", "devices2", "feeder_solver", "opf_dispatcher",
                                     "scenario_clock"}
    assert_nodes_ended_cleanly(summary, scale_run["out"])


def test_every_device_telemetry_is_in_the_bag(scale_run: dict):
    summary = scale_run["summary"]
    plants = [str(p["bus"]) for p in scale_run["data"]["plants"]]
    meters = [str(m["bus"]) for m in scale_run["data"]["loads"]]
    assert (len(plants), len(meters)) == (PLANTS, METERS)
    assert sorted(summary["inverters"]) == sorted(plants)
    assert sorted(summary["meters"]) == sorted(meters)
    thin = {bus: rec["samples"] for bus, rec in {**summary["inverters"], **summary["meters"]}.items()
            if rec["samples"] < MIN_SAMPLES}
    assert not thin, f"devices with fewer than {MIN_SAMPLES} telemetry samples in 5 s: {thin}"


def test_a_dispatch_every_quarter_second_with_a_command_per_plant(scale_run: dict):
    out: Path = scale_run["out"]
    plants = [p["bus"] for p in scale_run["data"]["plants"]]
    ticks_ns = []
    commands_per_dispatch: Counter[int] = Counter()
    commanded_buses: dict[int, set[int]] = {}
    wanted = [topics.DISPATCHER_STATUS] + [topics.inverter_command(bus) for bus in plants]
    for message, reader in read_messages(out / "bag", topics=wanted):
        msg = reader.deserialize(message.rawdata, message.msgtype)
        if message.topic == topics.DISPATCHER_STATUS:
            ticks_ns.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
            assert len(msg.q_cmd_mvar) == PLANTS
        else:
            commands_per_dispatch[int(msg.dispatch_id)] += 1
            commanded_buses.setdefault(int(msg.dispatch_id), set()).add(int(msg.target_bus))
    expected_ns = [round(k * DISPATCH_PERIOD_S * 1e9) for k in range(1, round(DURATION_S / DISPATCH_PERIOD_S) + 1)]
    # the last tick (at duration_s) may race the end of the run; every earlier one must be there
    assert sorted(ticks_ns)[:len(expected_ns) - 1] == expected_ns[:-1], sorted(ticks_ns)
    assert len(commands_per_dispatch) >= len(expected_ns) - 1
    short = {d: n for d, n in commands_per_dispatch.items() if n != PLANTS}
    assert not short, f"dispatches without exactly {PLANTS} Qcmd: {short}"
    assert all(buses == set(plants) for buses in commanded_buses.values())


def test_the_dispatcher_superseded_no_tick(scale_run: dict):
    log = (scale_run["out"] / "logs" / "opf_dispatcher.log").read_text()
    assert "dispatch 1 at 0.25 s" in log
    superseded = [line for line in log.splitlines() if "superseded" in line]
    assert not superseded, superseded[:5]
