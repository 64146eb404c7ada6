"""Tests of the case-file readers and writers (IEEE Common Data Format, MATPOWER v2) and the shipped cases.

Oracles: the thesis' tables 4.1-4.3 (typed in here), pandapower's ``case33bw`` (lines in ohm, loads in MW),
PYPOWER's ``case14`` against the IEEE 14-bus Common Data Format file (public test-case data, embedded below).
"""

from __future__ import annotations

import copy
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pvq_nodes.core.casefile import (CaseFileError, read_case, read_cdf, read_matpower, shipped_cases, write_cdf,
                                     write_matpower)
from pvq_nodes.core.casefile.errors import _Context
from pvq_nodes.core.casefile.text import _build_network
from pvq_nodes.core.network import Branch, Bus, BusKind, Generator, Network, NetworkError, radial_feeder
from tests.core.fuzz_helpers import time_limit

THESIS_Z_BASE_OHM = 12.47 ** 2 / 1.0           # 155.5009 ohm


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _content(network: Network) -> tuple:
    """Everything but the name and source: what a round trip must keep."""
    return (network.s_base_mva, network.buses, network.branches, network.generators)


def _expect_error(path: Path, reader, line: int | None, field: str | None, *words: str) -> CaseFileError:
    """Read ``path``, expect a CaseFileError at ``line``/``field`` whose message contains ``words``."""
    with pytest.raises(CaseFileError) as info:
        reader(path)
    err = info.value
    text = str(err)
    assert "\n" not in text
    assert err.path == str(path)
    assert err.line == line, text
    assert err.field == field, text
    prefix = f"{path}:{line}: " if line is not None else f"{path}: "
    if field is not None:
        prefix += f"{field}: "
    assert text.startswith(prefix), text
    for word in words:
        assert word in err.message, text
    return err


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


# A small, valid CDF file in the thesis' layout; the rejection tests break one thing in it at a time.
# Line numbers:   1 title, 2 BUS DATA, 3-5 buses, 6 -999, 7 BRANCH DATA, 8-9 branches, 10 -999,
#                 11 GENERATOR DATA, 12 header, 13-14 generators, 15 -999, 16 END OF DATA
CDF_GOOD = """\
 01/01/13 TEST                   1.0 2013 S small test
BUS DATA FOLLOWS
   1 Sub           1  1  3 1.0 0.0 0.0 0.0 0.0 0.0 12.47 1.0 9.0 -9.0 0.0 0.0 0
   2 Load          1  1  0 1.0 0.0 1.0 0.5 0.0 0.0 12.47 0.0 0.0 0.0 0.0 0.0 0
   3 PV            1  1  2 1.0 0.0 0.0 0.0 0.0 0.1 12.47 1.0 0.2 -0.2 0.0 0.0 0
-999
BRANCH DATA FOLLOWS
   1    2  1  1 1 0 1.0E-03 5.0E-04 0.0 0
   2    3  1  1 1 0 1.0E-03 5.0E-04 0.0 0
-999
GENERATOR DATA FOLLOWS
(Bus Pmax Pmin Qmax Qmin S a b c)
   1 9 -9 9 -9 0 0 0 0
   3 0.2 0 0.2 -0.2 200000 0 0 0
-999
END OF DATA
"""

# Line numbers: 1 function, 2 version, 3 baseMVA, 4 bus=[, 5-7 buses, 8 ];, 9 gen=[, 10-11 gens, 12 ];,
#               13 branch=[, 14-15 branches, 16 ];
MP_GOOD = """\
function mpc = small
mpc.version = '2';
mpc.baseMVA = 10;
mpc.bus = [
  1 3 0   0   0 0 1 1 0 12.66 1 1.05 0.95;
  2 1 1.0 0.5 0 0 1 1 0 12.66 1 1.1  0.9;
  3 1 0.5 0.2 0 0 1 1 0 12.66 1 1.1  0.9;
];
mpc.gen = [
  1 0 0 5 -5 1 100 1 5 0;
  3 0 0 0.3 -0.3 1 100 1 0.3 0;
];
mpc.branch = [
  1 2 0.01 0.005 0 0 0 0 0 0 1 -360 360;
  2 3 0.01 0.005 0 0 0 0 0 0 1 -360 360;
];
"""


def _replace_line(text: str, line: int, new: str | None) -> str:
    lines = text.split("\n")
    if new is None:
        del lines[line - 1]
    else:
        lines[line - 1] = new
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# the shipped thesis feeder: tables 4.1-4.3 of the thesis
# ------------------------------------------------------------------------------------------------
def test_shipped_cases_are_listed_and_readable_by_name() -> None:
    cases = shipped_cases()
    assert {"thesis", "case33bw"} <= set(cases)
    assert cases["thesis"].suffix == ".cf" and cases["case33bw"].suffix == ".m"
    assert _content(read_case("thesis")) == _content(read_cdf(cases["thesis"]))
    assert _content(read_case(cases["case33bw"])) == _content(read_matpower(cases["case33bw"]))
    assert read_case("thesis").name == "thesis"
    assert read_case("thesis").source == str(cases["thesis"])


def test_thesis_bus_data_matches_table_4_1() -> None:
    net = read_case("thesis")
    assert net.s_base_mva == 1.0
    assert [b.name for b in net.buses] == [f"Bus{k}" for k in range(1, 7)]
    assert [b.number for b in net.buses] == [1, 2, 3, 4, 5, 6]
    assert [b.kind for b in net.buses] == [BusKind.SLACK, BusKind.PQ, BusKind.PV, BusKind.PQ, BusKind.PV,
                                           BusKind.PQ]
    for bus in net.buses:
        assert bus.base_kv == 12.47                      # 12470 V
        assert bus.v_pu == 1.0 and bus.angle_deg == 0.0
        assert (bus.v_min_pu, bus.v_max_pu) == (0.95, 1.05)
        assert bus.g_shunt_mw == 0.0 and bus.b_shunt_mvar == 0.0
    loads = {b.number: (b.p_load_mw, b.q_load_mvar) for b in net.buses}
    assert loads == {1: (0.0, 0.0), 2: (5.0, 1.7), 3: (0.0, 0.0), 4: (3.0, 1.0), 5: (0.0, 0.0), 6: (3.0, 1.7)}
    assert net.slack_bus.number == 1


def test_thesis_branch_data_matches_table_4_2_in_ohm() -> None:
    net = read_case("thesis")
    assert [(br.from_bus, br.to_bus) for br in net.branches] == [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)]
    for br in net.branches:
        assert br.r_pu * THESIS_Z_BASE_OHM == pytest.approx(0.1, abs=1e-12)
        assert br.x_pu * THESIS_Z_BASE_OHM == pytest.approx(0.05, abs=1e-12)
        assert br.b_pu == 0.0 and br.rate_mva == 0.0
        assert br.tap_ratio == 1.0 and br.shift_deg == 0.0
    assert THESIS_Z_BASE_OHM == pytest.approx(155.5009, abs=1e-9)


def test_thesis_generator_data_matches_table_4_3() -> None:
    net = read_case("thesis")
    sub = net.substation
    assert sub is not None and sub.bus == 1
    assert (sub.p_max_mw, sub.p_min_mw, sub.q_max_mvar, sub.q_min_mvar, sub.s_rating_mva) == (20, -20, 20, -20, 0)
    assert net.inverter_buses == [3, 5]
    for inv in net.inverters:
        assert (inv.p_max_mw, inv.p_min_mw, inv.q_max_mvar, inv.q_min_mvar) == (0.5, -0.5, 0.5, -0.5)
        assert inv.s_rating_mva == 0.5                   # 500000 VA on the 1e6 VA base
        assert inv.q_mvar == 0.4 and inv.p_mw == 0.0     # table 4.1's starting Mvar
    assert len(net.generators) == 3


# ------------------------------------------------------------------------------------------------
# the shipped Baran & Wu feeder against pandapower's case33bw
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pp_case33bw():
    pn = pytest.importorskip("pandapower.networks")
    return pn.case33bw()


def test_case33bw_totals() -> None:
    net = read_case("case33bw")
    assert net.n_bus == 33
    assert len(net.branches) == 32                      # the five open tie switches are dropped
    assert net.s_base_mva == 10.0
    assert sum(b.p_load_mw for b in net.buses) == pytest.approx(3.715, abs=1e-12)
    assert sum(b.q_load_mvar for b in net.buses) == pytest.approx(2.3, abs=1e-12)
    assert all(b.base_kv == 12.66 for b in net.buses)
    assert all(br.rate_mva == 0.0 for br in net.branches)
    assert net.slack_bus.number == 1
    assert (net.slack_bus.v_min_pu, net.slack_bus.v_max_pu) == (1.0, 1.0)
    assert all((b.v_min_pu, b.v_max_pu) == (0.9, 1.1) for b in net.buses[1:])
    assert net.inverters == () and net.substation is not None
    assert (net.substation.q_max_mvar, net.substation.q_min_mvar, net.substation.p_max_mw) == (10, -10, 10)


def test_case33bw_matches_pandapower_lines_and_loads(pp_case33bw) -> None:
    pnet = pp_case33bw
    net = read_case("case33bw")
    z_base = 12.66 ** 2 / float(pnet.sn_mva)
    lines = pnet.line[pnet.line.in_service]
    assert len(lines) == len(net.branches)
    by_ends = {(br.from_bus, br.to_bus): br for br in net.branches}
    for _, line in lines.iterrows():
        br = by_ends[(int(line.from_bus) + 1, int(line.to_bus) + 1)]
        assert br.r_pu == pytest.approx(line.r_ohm_per_km * line.length_km / z_base, abs=1e-12)
        assert br.x_pu == pytest.approx(line.x_ohm_per_km * line.length_km / z_base, abs=1e-12)
        assert br.b_pu == 0.0
    expected = {int(b) + 1: (0.0, 0.0) for b in pnet.bus.index}
    for _, load in pnet.load.iterrows():
        p, q = expected[int(load.bus) + 1]
        expected[int(load.bus) + 1] = (p + load.p_mw, q + load.q_mvar)
    for bus in net.buses:
        assert (bus.p_load_mw, bus.q_load_mvar) == pytest.approx(expected[bus.number], abs=1e-12)


def test_case33bw_admittance_matrix_equals_pandapowers(pp_case33bw) -> None:
    pp = pytest.importorskip("pandapower")
    pnet = copy.deepcopy(pp_case33bw)
    pp.runpp(pnet)
    y_pp = pnet._ppc["internal"]["Ybus"].toarray()
    y_ours = read_case("case33bw").ybus().toarray()
    assert np.max(np.abs(y_ours - y_pp)) <= 1e-9 * np.max(np.abs(y_pp))


# ------------------------------------------------------------------------------------------------
# a standard (column-layout) IEEE CDF file against PYPOWER's case14, which was made from it
# ------------------------------------------------------------------------------------------------
IEEE14_CDF = """\
 08/19/93 UW ARCHIVE           100.0  1962 W IEEE 14 Bus Test Case
BUS DATA FOLLOWS                            14 ITEMS
   1 Bus 1     HV  1  1  3 1.060    0.0      0.0      0.0    232.4   -16.9     0.0  1.060     0.0     0.0   0.0    0.0        0
   2 Bus 2     HV  1  1  2 1.045  -4.98     21.7     12.7     40.0    42.4     0.0  1.045    50.0   -40.0   0.0    0.0        0
   3 Bus 3     HV  1  1  2 1.010 -12.72     94.2     19.0      0.0    23.4     0.0  1.010    40.0     0.0   0.0    0.0        0
   4 Bus 4     HV  1  1  0 1.019 -10.33     47.8     -3.9      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
   5 Bus 5     HV  1  1  0 1.020  -8.78      7.6      1.6      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
   6 Bus 6     LV  1  1  2 1.070 -14.22     11.2      7.5      0.0    12.2     0.0  1.070    24.0    -6.0   0.0    0.0        0
   7 Bus 7     ZV  1  1  0 1.062 -13.37      0.0      0.0      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
   8 Bus 8     TV  1  1  2 1.090 -13.36      0.0      0.0      0.0    17.4     0.0  1.090    24.0    -6.0   0.0    0.0        0
   9 Bus 9     LV  1  1  0 1.056 -14.94     29.5     16.6      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.19       0
  10 Bus 10    LV  1  1  0 1.051 -15.10      9.0      5.8      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
  11 Bus 11    LV  1  1  0 1.057 -14.79      3.5      1.8      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
  12 Bus 12    LV  1  1  0 1.055 -15.07      6.1      1.6      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
  13 Bus 13    LV  1  1  0 1.050 -15.16     13.5      5.8      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
  14 Bus 14    LV  1  1  0 1.036 -16.04     14.9      5.0      0.0     0.0     0.0  0.0       0.0     0.0   0.0    0.0        0
-999 
BRANCH DATA FOLLOWS                         20 ITEMS
   1    2  1  1 1 0  0.01938   0.05917     0.0528     0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   1    5  1  1 1 0  0.05403   0.22304     0.0492     0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   2    3  1  1 1 0  0.04699   0.19797     0.0438     0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   2    4  1  1 1 0  0.05811   0.17632     0.0340     0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   2    5  1  1 1 0  0.05695   0.17388     0.0346     0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   3    4  1  1 1 0  0.06701   0.17103     0.0128     0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   4    5  1  1 1 0  0.01335   0.04211     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   4    7  1  1 1 2  0.0       0.20912     0.0        0     0     0    0 0  0.978     0.0 0.0    0.0     0.0    0.0   0.0
   4    9  1  1 1 2  0.0       0.55618     0.0        0     0     0    0 0  0.969     0.0 0.0    0.0     0.0    0.0   0.0
   5    6  1  1 1 2  0.0       0.25202     0.0        0     0     0    0 0  0.932     0.0 0.0    0.0     0.0    0.0   0.0
   6   11  1  1 1 0  0.09498   0.19890     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   6   12  1  1 1 0  0.12291   0.25581     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   6   13  1  1 1 0  0.06615   0.13027     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   7    8  1  1 1 0  0.0       0.17615     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   7    9  1  1 1 0  0.0       0.11001     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   9   10  1  1 1 0  0.03181   0.08450     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
   9   14  1  1 1 0  0.12711   0.27038     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
  10   11  1  1 1 0  0.08205   0.19207     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
  12   13  1  1 1 0  0.22092   0.19988     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
  13   14  1  1 1 0  0.17093   0.34802     0.0        0     0     0    0 0  0.0       0.0 0.0    0.0     0.0    0.0   0.0
-999
LOSS ZONES FOLLOWS                     1 ITEMS
  1 IEEE 14 BUS
-99
INTERCHANGE DATA FOLLOWS                 1 ITEMS
 1    2 Bus 2     HV    0.0  999.99  IEEE14  IEEE 14 Bus Test Case
-9
TIE LINES FOLLOWS                     0 ITEMS
-999
END OF DATA
"""


def test_standard_cdf_ieee14_matches_pypower_case14(tmp_path: Path) -> None:
    case14 = pytest.importorskip("pypower.case14").case14
    ppc = case14()
    net = read_cdf(_write(tmp_path, "ieee14.txt", IEEE14_CDF))
    assert net.s_base_mva == ppc["baseMVA"] == 100.0
    assert [b.name for b in net.buses][:3] == ["Bus 1     HV", "Bus 2     HV", "Bus 3     HV"]
    kinds = {1: BusKind.PQ, 2: BusKind.PV, 3: BusKind.SLACK}
    for bus, row in zip(net.buses, ppc["bus"]):
        assert bus.number == int(row[0]) and bus.kind == kinds[int(row[1])]
        assert (bus.p_load_mw, bus.q_load_mvar) == pytest.approx((row[2], row[3]), abs=1e-12)
        assert (bus.g_shunt_mw, bus.b_shunt_mvar) == pytest.approx((row[4], row[5]), abs=1e-12)  # pu * 100 MVA
        assert bus.v_pu == pytest.approx(row[7], abs=1e-12)
        assert bus.angle_deg == pytest.approx(row[8], abs=1e-12)
    assert net.buses[8].b_shunt_mvar == pytest.approx(19.0, abs=1e-12)
    assert len(net.branches) == len(ppc["branch"])
    for br, row in zip(net.branches, ppc["branch"]):
        assert (br.from_bus, br.to_bus) == (int(row[0]), int(row[1]))
        assert (br.r_pu, br.x_pu, br.b_pu) == pytest.approx((row[2], row[3], row[4]), abs=1e-12)
        assert br.tap_ratio == pytest.approx(row[8] if row[8] else 1.0, abs=1e-12)
    # Generators come from the type 2/3 bus lines: PYPOWER's gens sit at the same buses with the same Q limits
    # (except the slack, whose 0/0 limits in the CDF mean "unlimited").
    assert [g.bus for g in net.generators] == [int(b) for b in ppc["gen"][:, 0]]
    for gen, row in zip(net.generators[1:], ppc["gen"][1:]):
        assert (gen.q_max_mvar, gen.q_min_mvar) == (row[3], row[4])
        assert (gen.p_mw, gen.q_mvar) == pytest.approx((row[1], row[2]), abs=1e-12)
    assert net.substation.q_max_mvar == math.inf and net.substation.q_min_mvar == -math.inf


def test_matpower_reader_matches_pypower_case14_arrays(tmp_path: Path) -> None:
    """A MATPOWER file typed out from PYPOWER's arrays (21-column gens, gencost) reads back as those arrays."""
    case14 = pytest.importorskip("pypower.case14").case14
    ppc = case14()

    def matrix(name: str, rows: np.ndarray) -> str:
        body = "\n".join("\t" + "\t".join(repr(float(v)) for v in row) + ";" for row in rows)
        return f"mpc.{name} = [\n{body}\n];\n"

    text = ("function mpc = case14\n%% typed out by the test\nmpc.version = '2';\n"
            f"mpc.baseMVA = {ppc['baseMVA']};\n" + matrix("bus", ppc["bus"]) + matrix("gen", ppc["gen"])
            + matrix("branch", ppc["branch"]) + matrix("gencost", ppc["gencost"]))
    net = read_matpower(_write(tmp_path, "case14.m", text))
    for bus, row in zip(net.buses, ppc["bus"]):
        assert (bus.p_load_mw, bus.q_load_mvar, bus.g_shunt_mw, bus.b_shunt_mvar) == tuple(row[2:6])
        assert (bus.v_max_pu, bus.v_min_pu, bus.base_kv) == (row[11], row[12], row[9])
    vg = {int(row[0]): row[5] for row in ppc["gen"]}
    assert all(bus.v_pu == vg[bus.number] for bus in net.buses if bus.number in vg)
    for br, row in zip(net.branches, ppc["branch"]):
        assert (br.r_pu, br.x_pu, br.b_pu, br.rate_mva) == tuple(row[2:6])
        assert br.tap_ratio == (row[8] if row[8] else 1.0)
    for gen, row in zip(net.generators, ppc["gen"]):
        assert (gen.p_mw, gen.q_mvar, gen.q_max_mvar, gen.q_min_mvar, gen.p_max_mw, gen.p_min_mw) == (
            row[1], row[2], row[3], row[4], row[8], row[9])
        assert gen.s_rating_mva == (0.0 if gen.bus == 1 else row[8])     # an inverter's rating is its PMAX


# ------------------------------------------------------------------------------------------------
# round trips
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["thesis", "case33bw"])
def test_round_trip_matpower_shipped(tmp_path: Path, case: str) -> None:
    net = read_case(case)
    back = read_matpower(write_matpower(net, tmp_path / f"{case}_copy.m"))
    assert back.name == f"{case}_copy"
    assert _content(back) == _content(net)
    if case == "case33bw":
        first = (tmp_path / f"{case}_copy.m").read_text().split("\n")
        again = write_matpower(back, tmp_path / "again.m").read_text().split("\n")
        assert again[0] == "function mpc = again" and again[2:] == first[2:]      # writing is deterministic


@pytest.mark.parametrize("case", ["thesis", "case33bw"])
def test_round_trip_cdf_shipped(tmp_path: Path, case: str) -> None:
    net = read_case(case)
    back = read_cdf(write_cdf(net, tmp_path / f"{case}_copy.cf"))
    # CDF has no voltage limits: they come back as the 0.95 / 1.05 pu defaults.
    expected = replace(net, buses=tuple(replace(b, v_min_pu=0.95, v_max_pu=1.05) for b in net.buses))
    assert _content(back) == _content(expected)


@pytest.mark.parametrize("writer,reader,suffix", [(write_cdf, read_cdf, ".cdf"),
                                                  (write_matpower, read_matpower, ".m")])
def test_round_trip_radial_feeder_50(tmp_path: Path, writer, reader, suffix: str) -> None:
    net = radial_feeder(50)
    path = writer(net, tmp_path / f"radial50{suffix}")
    back = reader(path)
    assert _content(back) == _content(net)
    assert _content(read_case(path)) == _content(net)          # dispatch on the extension


def test_round_trip_keeps_shunts_taps_and_ratings(tmp_path: Path) -> None:
    buses = (Bus(1, "Sub", BusKind.SLACK, 69.0, v_pu=1.02, v_min_pu=1.0, v_max_pu=1.05),
             Bus(2, "Mid bus", BusKind.PV, 12.47, v_pu=1.01, angle_deg=-2.5, p_load_mw=0.3, q_load_mvar=-0.1,
                 g_shunt_mw=0.02, b_shunt_mvar=0.6),
             Bus(10001, "FarEnd", BusKind.PQ, 12.47, p_load_mw=0.25, q_load_mvar=0.05, v_min_pu=0.9,
                 v_max_pu=1.1))
    branches = (Branch(1, 2, 0.001, 0.08, rate_mva=10.0, tap_ratio=1.025, shift_deg=1.5),
                Branch(2, 10001, 0.0123456789, 0.00987654321, b_pu=1e-5, rate_mva=3.5))
    gens = (Generator(1, math.inf, -math.inf, 50.0, -50.0, p_mw=0.1),
            Generator(2, 0.75, 0.0, 0.7, -0.7, s_rating_mva=0.75, p_mw=0.4, q_mvar=0.05),
            Generator(10001, 0.123456789, 0.0, 0.1, -0.1, s_rating_mva=0.123456789))
    net = Network("mixed", 2.0, buses, branches, gens)
    mp = read_matpower(write_matpower(net, tmp_path / "mixed.m"))
    assert mp.branches == net.branches and mp.generators == net.generators
    assert [replace(b, name=n.name) for b, n in zip(mp.buses, net.buses)] == list(net.buses)
    cdf = read_cdf(write_cdf(net, tmp_path / "mixed.cf"))
    assert cdf.branches == net.branches and cdf.generators == net.generators
    for got, want in zip(cdf.buses, net.buses):
        assert got.name == want.name
        assert (got.g_shunt_mw, got.b_shunt_mvar) == pytest.approx((want.g_shunt_mw, want.b_shunt_mvar),
                                                                    rel=1e-15)
        assert replace(got, g_shunt_mw=want.g_shunt_mw, b_shunt_mvar=want.b_shunt_mvar, v_min_pu=want.v_min_pu,
                       v_max_pu=want.v_max_pu) == want


def test_writer_rejects_unwritable_names(tmp_path: Path) -> None:
    net = Network("n", 1.0, (Bus(1, "s", BusKind.SLACK, 1.0), Bus(2, "a name that is long", BusKind.PQ, 1.0)),
                  (Branch(1, 2, 0.1, 0.1),), ())
    with pytest.raises(CaseFileError, match="bus name"):
        write_cdf(net, tmp_path / "x.cf")
    nan_load = net.with_loads({2: (math.nan, 0.0)})
    for writer, name in ((write_cdf, "nan.cf"), (write_matpower, "nan.m")):
        with pytest.raises(CaseFileError, match="NaN") as info:
            writer(replace(nan_load, buses=(nan_load.buses[0], replace(nan_load.buses[1], name="b"))),
                   tmp_path / name)
        assert info.value.path == str(tmp_path / name)
    infinite = replace(net, buses=(net.buses[0], replace(net.buses[1], name="b")),
                       generators=(Generator(2, 1.0, 0.0, 1.0, -1.0, s_rating_mva=math.inf),))
    with pytest.raises(CaseFileError, match="finite ratings"):
        write_cdf(infinite, tmp_path / "inf.cf")


# ------------------------------------------------------------------------------------------------
# dispatch and the CDF layout variants
# ------------------------------------------------------------------------------------------------
def test_read_case_unknown_name_lists_shipped_cases() -> None:
    with pytest.raises(CaseFileError) as info:
        read_case("no_such_case")
    assert "no_such_case" in str(info.value)
    assert "case33bw" in str(info.value) and "thesis" in str(info.value)


def test_read_case_rejects_unknown_extension_and_directories(tmp_path: Path) -> None:
    path = _write(tmp_path, "feeder.json", "{}")
    with pytest.raises(CaseFileError, match=r"extension '\.json'"):
        read_case(path)
    with pytest.raises(CaseFileError, match="not a regular file"):
        read_case(tmp_path)
    with pytest.raises(CaseFileError, match="not a regular file"):
        read_cdf(tmp_path)
    with pytest.raises(CaseFileError, match="no such file"):
        read_matpower(tmp_path / "missing.m")


def test_cdf_whitespace_layout_and_generators_from_bus_lines(tmp_path: Path) -> None:
    """The thesis-style whitespace layout (name as one token) and a file without a generator section."""
    title = f"{' whitespace-separated case':<31s}{'2.0':>6s}"
    text = title + """
BUS DATA FOLLOWS
1 Source 1 1 3 1.02 0 0 0 0 0 12.47 1.02 0 0 0 0
2 Load 1 1 1 1.0 0 1.5 0.5 0 0 12.47 0 0 0 0.01 0.02
3 Gen 1 1 2 1.0 0 0.2 0 0.6 0.1 12.47 1.0 0.4 -0.3 0 0
4 Feed 1 1 0 1.0 0 0.5 0.1 0.2 0.05 12.47 0 0 0 0 0
-999
BRANCH DATA FOLLOWS
1 2 1 1 1 0 0.01 0.02 0 0
2 3 1 1 1 0 0.01 0.02 0 5
3 4 1 1 1 0 0.01 0.02 0 5
-999
END OF DATA
"""
    net = read_cdf(_write(tmp_path, "ws.cf", text))
    assert net.s_base_mva == 2.0
    assert [b.name for b in net.buses] == ["Source", "Load", "Gen", "Feed"]
    assert net.buses[1].kind == BusKind.PQ                          # type 1 is a PQ bus
    assert (net.buses[1].g_shunt_mw, net.buses[1].b_shunt_mvar) == (0.02, 0.04)    # pu * 2 MVA
    # generation on a bus without a generator is netted against its load
    assert (net.buses[3].p_load_mw, net.buses[3].q_load_mvar) == pytest.approx((0.3, 0.05), abs=1e-15)
    sub, gen = net.generators
    assert sub.bus == 1 and sub.q_max_mvar == math.inf and sub.q_min_mvar == -math.inf
    assert sub.p_max_mw == math.inf and sub.p_min_mw == -math.inf
    assert gen.bus == 3 and (gen.q_max_mvar, gen.q_min_mvar, gen.s_rating_mva) == (0.4, -0.3, 0.0)
    assert (gen.p_mw, gen.q_mvar, gen.p_max_mw, gen.p_min_mw) == (0.6, 0.1, 0.6, 0.6)
    assert net.branches[1].rate_mva == 5.0


def test_matpower_drops_isolated_buses_and_out_of_service_elements(tmp_path: Path) -> None:
    text = """\
function mpc = drops
mpc.version = '2';
mpc.baseMVA = 100;  % comment
mpc.bus = [ 1 3 0 0 0 0 1 1.03 0 12.66 1 1.05 0.95; 2 1 1 0.5 0 0 1 1 0 12.66 1 1.1 0.9
  3 4 0 0 0 0 1 1 0 12.66 1 1.1 0.9;   % isolated
  4 2 0.5 0.2 0 0 1 1 0 12.66 1 1.1 0.9 ...
  ;
];
mpc.gen = [
  1, 0, 0, 5, -5, 1.01, 100, 1, 5, 0;
  3  0 0 1 -1 1 100 1 1 0;  % at the isolated bus
  4  0.1 0 1 -1 1.02 100 0 1 0;  % out of service
  4  0.1 0.05 0.4 -0.4 1.02 100 1 0.4 0;
];
mpc.branch = [
  1 2 0.01 0.02 0 0 0 0 0 0 1 -360 360;
  2 3 0.01 0.02 0 0 0 0 0 0 1 -360 360;
  2 4 0.01 0.02 0 0 0 0 0 0 0 -360 360;
  1 4 0.01 0.02 0 0 0 0 1.02 0 1 -360 360;
];
mpc.gencost = [ 2 0 0 3 0 1 0; 2 0 0 3 0 1 0; 2 0 0 3 0 1 0; 2 0 0 3 0 1 0 ];
mpc.bus_name = { 'one'; 'two; three'; 'isolated'; 'Bus ''4''' };
"""
    net = read_matpower(_write(tmp_path, "drops.m", text))
    assert net.bus_numbers == [1, 2, 4]
    assert [b.name for b in net.buses] == ["one", "two; three", "Bus '4'"]    # MATPOWER's mpc.bus_name
    assert [(br.from_bus, br.to_bus) for br in net.branches] == [(1, 2), (1, 4)]
    assert net.branches[1].tap_ratio == 1.02
    assert [g.bus for g in net.generators] == [1, 4]
    inv = net.inverters[0]
    assert (inv.s_rating_mva, inv.p_mw, inv.q_mvar) == (0.4, 0.1, 0.05)
    assert net.buses[0].v_pu == 1.01            # VG of the generator at a reference bus
    assert net.buses[2].v_pu == 1.02            # ... and at a PV bus (the in-service one)
    assert net.buses[1].v_pu == 1.0


def test_matpower_rejects_files_that_convert_with_code(tmp_path: Path) -> None:
    """MATPOWER's own case33bw.m converts ohm and kW with code at its end; reading it as is would be wrong."""
    text = MP_GOOD + "Vbase = mpc.bus(1, BASE_KV) * 1e3;\nmpc.branch(:, [3 4]) = mpc.branch(:, [3 4]) / 16;\n"
    _expect_error(_write(tmp_path, "code.m", text), read_matpower, 17, None, "unsupported statement",
                  "Vbase")
    text = MP_GOOD + "mpc.branch(:, [3 4]) = mpc.branch(:, [3 4]) / 16;\n"
    _expect_error(_write(tmp_path, "code2.m", text), read_matpower, 17, None, "unsupported statement",
                  "does not run MATLAB code")


# ------------------------------------------------------------------------------------------------
# rejections: every one names the file, the line and the field
# ------------------------------------------------------------------------------------------------
def test_good_fixtures_read(tmp_path: Path) -> None:
    cdf = read_cdf(_write(tmp_path, "good.cf", CDF_GOOD))
    assert cdf.inverters[0].s_rating_mva == 0.2 and cdf.inverters[0].q_mvar == 0.1
    mp = read_matpower(_write(tmp_path, "good.m", MP_GOOD))
    assert mp.inverters[0].s_rating_mva == 0.3


CDF_BAD = [
    # (id, line to replace, new text (None deletes), expected line, field, words in message)
    ("non-numeric", 4, "   2 Load          1  1  0 1.0 0.0 abc 0.5 0.0 0.0 12.47 0.0 0.0 0.0 0.0 0.0 0",
     4, "bus load MW", ["'abc'", "not a number"]),
    ("non-numeric-branch", 8, "   1    2  1  1 1 0 1.0E-03 x5 0.0 0", 8, "branch X (pu)", ["'x5'"]),
    ("non-numeric-gen", 14, "   3 0.2 0 0.2 -0.2 2e5VA 0 0 0", 14, "generator S (VA)", ["'2e5VA'"]),
    ("not-integer-bus", 5, "   X PV            1  1  2 1.0 0.0 0.0 0.0 0.0 0.1 12.47 1.0 0.2 -0.2 0.0 0.0 0",
     5, "bus number", ["'X'", "not an integer"]),
    ("nan", 4, "   2 Load          1  1  0 1.0 0.0 nan 0.5 0.0 0.0 12.47 0.0 0.0 0.0 0.0 0.0 0",
     4, "bus load MW", ["'nan'"]),
    ("infinite", 8, "   1    2  1  1 1 0 1e999 5.0E-04 0.0 0", 8, "branch R (pu)", ["not a finite number"]),
    ("no-slack", 3, "   1 Sub           1  1  0 1.0 0.0 0.0 0.0 0.0 0.0 12.47 1.0 9.0 -9.0 0.0 0.0 0",
     2, "bus type", ["no slack"]),
    ("two-slacks", 5, "   3 PV            1  1  3 1.0 0.0 0.0 0.0 0.0 0.1 12.47 1.0 0.2 -0.2 0.0 0.0 0",
     5, "bus type", ["second slack", "line 3"]),
    ("bad-type", 4, "   2 Load          1  1  7 1.0 0.0 1.0 0.5 0.0 0.0 12.47 0.0 0.0 0.0 0.0 0.0 0",
     4, "bus type", ["bus type 7"]),
    ("duplicate-bus", 5, "   2 PV            1  1  2 1.0 0.0 0.0 0.0 0.0 0.1 12.47 1.0 0.2 -0.2 0.0 0.0 0",
     5, "bus number", ["duplicate bus 2", "line 4"]),
    ("unknown-branch-bus", 9, "   2    7  1  1 1 0 1.0E-03 5.0E-04 0.0 0", 9, "branch to bus", ["unknown bus 7"]),
    ("unknown-gen-bus", 14, "   8 0.2 0 0.2 -0.2 200000 0 0 0", 14, "generator bus", ["unknown bus 8"]),
    ("second-inverter", 13, "   3 9 -9 9 -9 0 0 0 0", 14, "generator bus", ["second generator at bus 3"]),
    ("zero-impedance", 9, "   2    3  1  1 1 0 0.0 0.0 0.0 0", 9, "branch R (pu), X (pu)", ["zero impedance"]),
    ("self-loop", 9, "   2    2  1  1 1 0 1.0E-03 5.0E-04 0.0 0", 9, "branch to bus", ["itself"]),
    ("bus-columns", 4, "   2 Load          1  1  0 1.0 0.0 1.0 0.5 0.0 0.0 12.47 0.0", 4, "bus data",
     ["11 values", "expected 15 or 16"]),
    ("branch-columns", 8, "   1    2  1  1 1 0 1.0E-03 5.0E-04", 8, "branch data", ["8 values"]),
    ("gen-columns", 13, "   1 9 -9 9", 13, "generator data", ["4 values"]),
    ("q-limits", 14, "   3 0.2 0 -0.2 0.2 200000 0 0 0", 14, "generator Qmax Mvar", ["below"]),
    ("negative-s", 14, "   3 0.2 0 0.2 -0.2 -5 0 0 0", 14, "generator S (VA)", ["negative"]),
    ("no-base", 1, " 01/01/13 TEST                         2013 S small test", 1, "MVA base", ["columns 32-37"]),
    ("text-base", 1, " 01/01/13 TEST                  ONE   2013 S small test", 1, "MVA base", ["'ONE'"]),
    ("zero-base", 1, " 01/01/13 TEST                   0.0 2013 S small test", 1, "MVA base", ["positive"]),
    ("negative-base", 1, " 01/01/13 TEST                  -1.0 2013 S small test", 1, "MVA base",
     ["positive"]),
    ("unterminated-bus", 6, None, 6, "BUS DATA", ["line 2", "not terminated by -999", "BRANCH DATA"]),
    ("unterminated-gen", 15, None, 15, "GENERATOR DATA", ["line 11", "not terminated by -999"]),
    ("no-end", 16, None, 15, "END OF DATA", ["END OF DATA"]),
    ("stray-line", 10, "-999\n   this is not data", 11, None, ["outside any section"]),
    ("negative-voltage", 4, "   2 Load          1  1  0 -1.0 0.0 1.0 0.5 0.0 0.0 12.47 0.0 0.0 0.0 0.0 0.0 0",
     4, "bus final voltage (pu)", ["positive"]),
]


@pytest.mark.parametrize("case_id,line,new,err_line,field,words", CDF_BAD, ids=[c[0] for c in CDF_BAD])
def test_cdf_rejections(tmp_path: Path, case_id: str, line: int, new: str | None, err_line: int,
                        field: str | None, words: list[str]) -> None:
    path = _write(tmp_path, f"{case_id}.cf", _replace_line(CDF_GOOD, line, new))
    _expect_error(path, read_cdf, err_line, field, *words)


def test_cdf_missing_sections(tmp_path: Path) -> None:
    lines = CDF_GOOD.split("\n")
    no_bus = "\n".join(lines[:1] + lines[6:])                     # title, then BRANCH DATA ...
    _expect_error(_write(tmp_path, "nobus.cf", no_bus), read_cdf, 11, "BUS DATA", "no 'BUS DATA FOLLOWS'")
    no_branch = "\n".join(lines[:6] + lines[10:])
    _expect_error(_write(tmp_path, "nobranch.cf", no_branch), read_cdf, 12, "BRANCH DATA",
                  "no 'BRANCH DATA FOLLOWS'")
    twice = "\n".join(lines[:6] + lines[1:6] + lines[6:])
    _expect_error(_write(tmp_path, "twice.cf", twice), read_cdf, 7, "BUS DATA", "second BUS DATA", "line 2")
    _expect_error(_write(tmp_path, "empty.cf", "\n\n"), read_cdf, 2, None, "empty")
    _expect_error(_write(tmp_path, "header.cf", "BUS DATA FOLLOWS\n-999\n"), read_cdf, 1, "title card",
                  "title card")


def test_cdf_unterminated_at_end_of_file(tmp_path: Path) -> None:
    text = "\n".join(CDF_GOOD.split("\n")[:9])                       # stops inside BRANCH DATA
    _expect_error(_write(tmp_path, "trunc.cf", text), read_cdf, 7, "BRANCH DATA", "end of file reached")


@pytest.mark.parametrize("reader,suffix", [(read_cdf, ".cf"), (read_matpower, ".m")])
def test_rejects_files_that_are_not_text(tmp_path: Path, reader, suffix: str) -> None:
    good = (CDF_GOOD if suffix == ".cf" else MP_GOOD).encode()
    nul = good.replace(b"\n", b"\n\x00", 3)
    _expect_error(_write(tmp_path, "nul" + suffix, nul), reader, 2, None, "not a text file", "NUL")
    latin = good.replace(b"\n", b"\n\xe9\xff", 2)
    _expect_error(_write(tmp_path, "bytes" + suffix, latin), reader, 2, None, "not a text file", "0xe9")
    ctrl = good.replace(b"\n", b"\n  \x07", 1)
    _expect_error(_write(tmp_path, "ctrl" + suffix, ctrl), reader, 2, None, "control character 0x07",
                  "column 3")
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(256))
    with pytest.raises(CaseFileError, match="not a text file"):
        reader(_write(tmp_path, "img" + suffix, png))


MP_BAD = [
    ("non-numeric", 6, "  2 1 1.0 abc 0 0 1 1 0 12.66 1 1.1  0.9;", 6, "mpc.bus QD", ["'abc'", "not a number"]),
    ("non-numeric-branch", 15, "  2 3 0.01 0.005 0 0 0 0 0 0 on -360 360;", 15, "mpc.branch BR_STATUS",
     ["'on'"]),
    ("non-numeric-gen", 11, "  3 0 0 0.3 -0.3 1 100 1 0.3e 0;", 11, "mpc.gen PMAX", ["'0.3e'"]),
    ("nan", 14, "  1 2 NaN 0.005 0 0 0 0 0 0 1 -360 360;", 14, "mpc.branch BR_R", ["'NaN'"]),
    ("no-baseMVA", 3, None, 15, "mpc.baseMVA", ["no 'mpc.baseMVA"]),
    ("text-baseMVA", 3, "mpc.baseMVA = ten;", 3, "mpc.baseMVA", ["'ten'"]),
    ("zero-baseMVA", 3, "mpc.baseMVA = 0;", 3, "mpc.baseMVA", ["positive"]),
    ("negative-baseMVA", 3, "mpc.baseMVA = -10;", 3, "mpc.baseMVA", ["positive"]),
    ("no-slack", 5, "  1 2 0   0   0 0 1 1 0 12.66 1 1.05 0.95;", 4, "mpc.bus BUS_TYPE", ["no reference bus"]),
    ("two-slacks", 7, "  3 3 0.5 0.2 0 0 1 1 0 12.66 1 1.1  0.9;", 7, "mpc.bus BUS_TYPE",
     ["second reference bus", "line 5"]),
    ("duplicate-bus", 7, "  2 1 0.5 0.2 0 0 1 1 0 12.66 1 1.1  0.9;", 7, "mpc.bus BUS_I",
     ["duplicate bus 2", "line 6"]),
    ("fractional-bus", 7, "  3.5 1 0.5 0.2 0 0 1 1 0 12.66 1 1.1  0.9;", 7, "mpc.bus BUS_I", ["not an integer"]),
    ("bad-type", 7, "  3 5 0.5 0.2 0 0 1 1 0 12.66 1 1.1  0.9;", 7, "mpc.bus BUS_TYPE", ["bus type 5"]),
    ("unknown-branch-bus", 15, "  2 9 0.01 0.005 0 0 0 0 0 0 1 -360 360;", 15, "mpc.branch T_BUS",
     ["unknown bus 9"]),
    ("unknown-gen-bus", 11, "  8 0 0 0.3 -0.3 1 100 1 0.3 0;", 11, "mpc.gen GEN_BUS", ["unknown bus 8"]),
    ("second-inverter", 10, "  3 0 0 5 -5 1 100 1 5 0;", 11, "mpc.gen GEN_BUS", ["second in-service"]),
    ("zero-impedance", 15, "  2 3 0 0 0 0 0 0 0 0 1 -360 360;", 15, "mpc.branch BR_R, BR_X", ["zero impedance"]),
    ("short-row", 6, "  2 1 1.0 0.5 0 0 1 1 0 12.66 1 1.1;", 6, "mpc.bus", ["12 columns", "first row has 13"]),
    ("short-matrix", 14, "  1 2 0.01 0.005 0 0 0 0 0 0;", 14, "mpc.branch", ["10 columns"]),
    ("short-gen", 10, "  1 0 0 5 -5 1 100 1 5;", 10, "mpc.gen", ["9 columns"]),
    ("unterminated", 8, "", 9, "mpc.bus", ["opened at line 4", "not closed", "mpc.gen"]),
    ("unterminated-eof", 16, "", 13, "mpc.branch", ["not closed", "end of file"]),
    ("no-bus", 4, "mpc.bus_x = [", 16, "mpc.bus", ["no 'mpc.bus = [ ... ];'"]),
    ("no-branch", 13, "mpc.branch_x = [", 16, "mpc.branch", ["no 'mpc.branch"]),
    ("bus-not-matrix", 4, "mpc.bus = zeros(3, 13); mpc.old = [", 4, "mpc.bus", ["matrix literal"]),
    ("version-1", 2, "mpc.version = '1';", 2, "mpc.version", ["'1'", "only '2'"]),
    ("function-v1", 1, "function [baseMVA, bus, gen, branch] = small", 1, "function", ["version 2"]),
    ("vmax-below-vmin", 6, "  2 1 1.0 0.5 0 0 1 1 0 12.66 1 0.9  1.1;", 6, "mpc.bus VMAX", ["below"]),
    ("nested", 6, "  2 1 1.0 0.5 0 0 1 1 0 12.66 1 [1.1] 0.9;", 6, "mpc.bus", ["nested"]),
    ("second-definition", 16, "];\nmpc.baseMVA = 100;", 17, "mpc.baseMVA", ["second definition", "line 3"]),
]


@pytest.mark.parametrize("case_id,line,new,err_line,field,words", MP_BAD, ids=[c[0] for c in MP_BAD])
def test_matpower_rejections(tmp_path: Path, case_id: str, line: int, new: str | None, err_line: int,
                             field: str | None, words: list[str]) -> None:
    path = _write(tmp_path, f"{case_id}.m", _replace_line(MP_GOOD, line, new))
    _expect_error(path, read_matpower, err_line, field, *words)


def test_network_errors_become_case_file_errors(tmp_path: Path) -> None:
    """Anything the Network constructor rejects reaches the caller as a CaseFileError naming the file."""
    ctx = _Context(tmp_path / "x.cf")
    bus = Bus(1, "a", BusKind.SLACK, 1.0)
    with pytest.raises(CaseFileError) as info:
        _build_network(ctx, "x", 1.0, [bus, bus], [], [])
    assert str(info.value) == f"{tmp_path / 'x.cf'}: duplicate bus 1"
    assert isinstance(info.value.__cause__, NetworkError)


def test_error_string_format() -> None:
    err = CaseFileError("bad\nvalue", "f.cf", 3, "bus type")
    assert str(err) == "f.cf:3: bus type: bad value"
    assert (err.path, err.line, err.field, err.message) == ("f.cf", 3, "bus type", "bad value")
    assert str(CaseFileError("gone", "f.m")) == "f.m: gone"
    assert isinstance(err, ValueError)
    import pickle
    copy = pickle.loads(pickle.dumps(err))
    assert (copy.path, copy.line, copy.field, str(copy)) == ("f.cf", 3, "bus type", str(err))


# ------------------------------------------------------------------------------------------------
# fuzz: mutated shipped files give a network or a CaseFileError, quickly
# ------------------------------------------------------------------------------------------------
_SHIPPED_BYTES = {name: path.read_bytes() for name, path in shipped_cases().items()
                  if name in ("thesis", "case33bw")}
_JUNK = ["abc", "-999", "-9", "nan", "inf", "-inf", "1e999", "", "0", "-1", "3", "4", "99999", "1.5", "[", "]",
         "];", ";", "%", "...", "'", "{", "BUS DATA FOLLOWS", "END OF DATA", "GENERATOR DATA FOLLOWS", "\x00",
         "\xff", "mpc.bus = [", "function", "0x10", "1_0", "\t", "(", "1e-400"]


@st.composite
def _mutated(draw) -> tuple[str, bytes]:
    name = draw(st.sampled_from(sorted(_SHIPPED_BYTES)))
    data = _SHIPPED_BYTES[name]
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["flip", "truncate", "delete_line", "duplicate_line", "token"]))
        if kind == "flip" and data:
            k = draw(st.integers(0, len(data) - 1))
            data = data[:k] + bytes([draw(st.integers(0, 255))]) + data[k + 1:]
        elif kind == "truncate":
            data = data[:draw(st.integers(0, len(data)))]
        elif kind in ("delete_line", "duplicate_line"):
            lines = data.split(b"\n")
            k = draw(st.integers(0, len(lines) - 1))
            lines[k:k + 1] = [] if kind == "delete_line" else [lines[k], lines[k]]
            data = b"\n".join(lines)
        else:
            tokens = data.split(b" ")
            k = draw(st.integers(0, len(tokens) - 1))
            junk = draw(st.one_of(st.sampled_from(_JUNK), st.text(max_size=6)))
            tokens[k] = junk.encode("utf-8", "surrogatepass")
            data = b" ".join(tokens)
    return name, data


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutated())
def test_fuzz_mutated_shipped_files(sample: tuple[str, bytes]) -> None:
    name, data = sample
    suffix = shipped_cases()[name].suffix
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"mutated{suffix}"
        path.write_bytes(data)
        try:
            with time_limit(5.0):
                net = read_case(path)
        except CaseFileError as err:
            text = str(err)
            assert text.startswith(str(path)) and "\n" not in text
        else:
            assert isinstance(net, Network) and net.n_bus >= 1
