"""``pvq pf`` / ``pvq opf``: the command-line contract, checked against the independent oracles.

Runs the real ``pvq`` command of the venv in a subprocess, so the entry point, argument parsing, JSON output and
exit codes are what users get.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pvq_nodes.core.casefile import read_case
from tests.oracles.pandapower_net import run_pandapower_pf, to_pandapower
from tests.oracles.pypower_case import run_opf as pypower_opf

PVQ = [sys.executable, "-m", "pvq_nodes"]


def pvq(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*PVQ, *args], capture_output=True, text=True, timeout=120)


def pvq_json(*args: str) -> dict:
    proc = pvq(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


PF_CASES = [
    ("thesis", ["--pv", "3=0.4", "--q", "5=0.2", "--load", "6=3,-1.2", "--vs", "1.02"],
     {3: 0.4}, {5: 0.2}, {6: (3.0, -1.2)}, 1.02),
    ("thesis", ["--pv", "3=0.45", "--pv", "5=0.1", "--q", "3=-0.1", "--q", "5=0.48"],
     {3: 0.45, 5: 0.1}, {3: -0.1, 5: 0.48}, {}, None),
    ("case33bw", ["--load", "18=0.2,0.1", "--vs", "1.03"], {}, {}, {18: (0.2, 0.1)}, 1.03),
]


@pytest.mark.parametrize("case, argv, p_inv, q_inv, loads, vs", PF_CASES)
def test_pf_json_matches_pandapower(case, argv, p_inv, q_inv, loads, vs):
    report = pvq_json("pf", case, *argv)
    network = read_case(case)
    net = run_pandapower_pf(to_pandapower(network, p_inv_mw=p_inv, q_inv_mvar=q_inv, loads=loads,
                                          v_slack_pu=vs))
    assert report["status"] == "converged"
    for k, bus in enumerate(network.buses):
        assert report["v_pu"][str(bus.number)] == pytest.approx(net.res_bus.vm_pu.iloc[k], abs=1e-8)
        assert report["angle_deg"][str(bus.number)] == pytest.approx(net.res_bus.va_degree.iloc[k], abs=1e-6)
    assert report["p_substation_mw"] == pytest.approx(net.res_ext_grid.p_mw.sum(), abs=1e-7)
    assert report["q_substation_mvar"] == pytest.approx(net.res_ext_grid.q_mvar.sum(), abs=1e-7)
    losses_kw = (net.res_line.pl_mw.sum() + (net.res_impedance.pl_mw.sum() if len(net.impedance) else 0.0)
                 + (net.res_trafo.pl_mw.sum() if len(net.trafo) else 0.0)) * 1e3
    assert report["losses_kw"] == pytest.approx(losses_kw, abs=1e-4)
    for key in ("v_substation_pu", "q_mvar", "iterations", "solve_ms"):
        assert key in report


OPF_CASES = [
    ("thesis", [], {}, {}),
    ("thesis", ["--pv", "3=0.45", "--pv", "5=0.05"], {3: 0.45, 5: 0.05}, {}),
    ("thesis", ["--load", "4=3,1.7", "--load", "6=3,-1.2"], {}, {4: (3.0, 1.7), 6: (3.0, -1.2)}),
    ("thesis", ["--load", "4=1,0", "--load", "6=3,-1.2"], {}, {4: (1.0, 0.0), 6: (3.0, -1.2)}),
]


@pytest.mark.parametrize("case, argv, p_inv, loads", OPF_CASES)
def test_opf_json_matches_pypower(case, argv, p_inv, loads):
    report = pvq_json("opf", case, *argv)
    network = read_case(case)
    oracle = pypower_opf(network, p_inv_mw={b: p_inv.get(b, 0.0) for b in network.inverter_buses}, loads=loads)
    assert oracle.success
    assert report["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert report["losses_kw"] == pytest.approx(oracle.losses_mw * 1e3, abs=1e-3)  # 1e-6 MW
    for bus, q in oracle.q_inv_mvar.items():
        assert report["q_mvar"][str(bus)] == pytest.approx(q, abs=1e-6)
    assert report["v_substation_pu"] == pytest.approx(oracle.v_pu[network.slack_bus.number], abs=1e-6)


def test_opf_thesis_gives_both_inverters_full_support_at_night():
    """Thesis section 5.4: with irradiance ~0 and the case-file loads, both inverters supply 0.5 Mvar."""
    report = pvq_json("opf", "thesis")
    assert report["q_mvar"]["3"] == pytest.approx(0.5, abs=1e-5)
    assert report["q_mvar"]["5"] == pytest.approx(0.5, abs=1e-5)


def test_table_output_is_readable():
    proc = pvq("pf", "thesis", "--pv", "3=0.4")
    assert proc.returncode == 0, proc.stderr
    assert "Power flow of thesis: converged" in proc.stdout
    assert "losses:" in proc.stdout and "Bus6" in proc.stdout


@pytest.mark.parametrize("argv, needle", [
    (["pf", "nosuch"], "shipped cases: case33bw, thesis"),
    (["pf", "thesis", "--pv", "4=1"], "bus 4 has no inverter"),
    (["pf", "thesis", "--pv", "9=1"], "has no bus 9"),
    (["pf", "thesis", "--pv", "x=1"], "'x' is not a bus number"),
    (["pf", "thesis", "--pv", "3=abc"], "'abc' is not a number"),
    (["pf", "thesis", "--pv", "3=nan"], "not a finite number"),
    (["pf", "thesis", "--load", "4=3"], "expected BUS=P_MW,Q_MVAR"),
    (["pf", "thesis", "--pv", "3=0.1", "--pv", "3=0.2"], "given twice"),
    (["pf", "thesis", "--vs", "3"], "--vs 3.0"),
    (["opf", "thesis", "--q", "3=0.1"], "unrecognized arguments"),
    (["opf", "thesis", "--pv", "3=0.7"], "3"),
])
def test_bad_arguments_give_one_line_and_exit_2(argv, needle):
    proc = pvq(*argv)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pvq: error:"), proc.stderr
    assert needle in lines[0]


def test_unconverged_power_flow_is_an_explicit_failure():
    report_proc = pvq("pf", "thesis", "--load", "6=2000,900", "--json")
    assert report_proc.returncode == 1
    report = json.loads(report_proc.stdout)
    assert report["status"] == "not_converged" and report["error"]


def test_infeasible_opf_reports_ipopt_status():
    proc = pvq("opf", "thesis", "--load", "6=60,30", "--json")
    assert proc.returncode == 1
    report = json.loads(proc.stdout)
    assert report["status"] not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert report["error"]
