"""Fuzzing the case-file and scenario readers: every bad input is a one-line error naming the file, never a
traceback of another exception type and never a hang; whatever is accepted is usable.

``test_casefile.py`` already fuzzes byte flips, truncation, line deletion/duplication and token replacement of
the two shipped case files; ``test_scenario.py`` fuzzes dict-level mutations of the shipped scenarios, random
top-level structures, raw YAML token soup and overrides. This file adds what those leave out:

* case files: generated feeders of random size in both formats; field-aware mutations (one column of one row of
  one section set to an extreme or malformed number); MATPOWER syntax mutations (comments, continuations,
  separators, brackets, quotes, CRLF); CDF structure mutations (section order, terminators, headers, column
  layout); case names and paths. An accepted file must give a consistent network that the writer of the same
  format round-trips.
* scenarios: near-valid documents drawn from the scenario grammar (every section, with the ``fallback`` and
  ``faults`` sections); deep mutations of a full-featured document; line-level mutations of the shipped YAML
  text; fault presets; scenario names and paths. An accepted scenario must give node parameters, a summary and
  a params file that reads back to the same parameters.

Every example runs under a wall-clock alarm (a hang fails the test) and every test has a bounded example count
and a deadline, so the file runs in well under 30 s.
"""

from __future__ import annotations

import copy
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, find, given, settings
from hypothesis import strategies as st

from pvq_nodes.core.casefile import (CaseFileError, read_case, read_cdf, read_matpower, shipped_cases, write_cdf,
                                     write_matpower)
from pvq_nodes.core.network import BusKind, Network, radial_feeder
from pvq_nodes.core.scenario import (ScenarioError, load_fault_preset, load_scenario, scenario_summary_text,
                                     shipped_fault_presets, shipped_scenarios)
from pvq_nodes.launch.node_params import node_parameters, read_params_file, write_params_file
from tests.core.fuzz_helpers import time_limit
from tests.core.scenario_helpers import MUTATIONS, mutate

HANG_LIMIT_S = 5.0          # one read; the readers take milliseconds on these inputs
# PVQ_FUZZ_SCALE=20 multiplies every example count, for a deeper search by hand (the default keeps CI fast).
_SCALE = max(1, int(os.environ.get("PVQ_FUZZ_SCALE", "1")))
_SETTINGS = dict(deadline=3000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                       HealthCheck.data_too_large])


# ================================================================================================
# helpers
# ================================================================================================
def _check_case_error(err: CaseFileError, path: Path) -> None:
    text = str(err)
    assert "\n" not in text and text.startswith(f"{path}"), text
    assert err.message and "Traceback" not in text
    assert len(text) < 1000, text


def _check_network(net: Network) -> None:
    """What an accepted case file must give: a network the solvers can use."""
    assert isinstance(net, Network) and net.n_bus >= 1
    assert sum(1 for bus in net.buses if bus.kind is BusKind.SLACK) == 1
    numbers = [bus.number for bus in net.buses]
    assert len(set(numbers)) == len(numbers)
    for bus in net.buses:
        assert all(math.isfinite(v) for v in (bus.base_kv, bus.p_load_mw, bus.q_load_mvar, bus.v_min_pu,
                                               bus.v_max_pu, bus.g_shunt_mw, bus.b_shunt_mvar)), bus
    for branch in net.branches:
        assert branch.from_bus in numbers and branch.to_bus in numbers


def _content(net: Network) -> tuple:
    return (net.s_base_mva, net.buses, net.branches, net.generators)


def _read_mutated(data: bytes, suffix: str) -> Network | None:
    """Read ``data`` as a case file; a CaseFileError is checked and gives ``None``. An accepted network must
    round-trip through the writer of its own format."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"fuzz{suffix}"
        path.write_bytes(data)
        try:
            with time_limit(HANG_LIMIT_S):
                net = read_case(path)
        except CaseFileError as err:
            _check_case_error(err, path)
            return None
        _check_network(net)
        writer, reader = (write_matpower, read_matpower) if suffix == ".m" else (write_cdf, read_cdf)
        again = Path(tmp) / f"again{suffix}"
        try:
            with time_limit(HANG_LIMIT_S):
                writer(net, again)
        except CaseFileError as err:          # e.g. a name or value the format cannot hold: said so, clearly
            _check_case_error(err, again)
            return net
        with time_limit(HANG_LIMIT_S):
            assert _content(reader(again)) == _content(net)
        return net


# ================================================================================================
# case files: generated feeders, field-aware mutations, syntax mutations
# ================================================================================================
_SHIPPED_CASES = {name: (path.read_bytes(), path.suffix) for name, path in shipped_cases().items()}


@st.composite
def _generated_case(draw) -> tuple[bytes, str]:
    """A random radial feeder written by the package's own writer, in either format."""
    net = radial_feeder(draw(st.integers(2, 30)), seed=draw(st.integers(0, 2 ** 16)),
                        inverter_share=draw(st.sampled_from([0.0, 0.1, 0.5, 1.0])),
                        base_kv=draw(st.sampled_from([0.4, 12.47, 33.0])),
                        s_base_mva=draw(st.sampled_from([1.0, 10.0, 100.0])))
    suffix = draw(st.sampled_from([".m", ".cf"]))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"gen{suffix}"
        (write_matpower if suffix == ".m" else write_cdf)(net, out)
        return out.read_bytes(), suffix


_base_case = st.one_of(st.sampled_from(sorted(_SHIPPED_CASES)).map(lambda n: _SHIPPED_CASES[n]), _generated_case())

_NUMBER_JUNK = ["0", "-0", "-1", "1", "2", "3", "-999", "-9", "1.5", "1e308", "-1e308", "1e309", "1e-320", "5e-324",
                "2147483648", "9223372036854775808", "18446744073709551616", "1" + "0" * 400, "nan", "NaN", "inf",
                "-Inf", "Infinity", "1e", "+", "-", ".", "--1", "+-1", "0x1F", "1,5", "1_000", "\u0661",
                "\uff11", "1.2.3", "1e+", "e5", "0.0.", "1d3", "1D3", "true", "i", "1i", "1+2i", "[]", "''", "\t",
                "%", "...", ";", "-999 ", "1;", "]", "["]


def _data_rows(lines: list[str], suffix: str) -> list[int]:
    """Indices of the lines that hold numbers of a section (MATPOWER matrix rows, CDF section rows)."""
    rows = []
    inside = False
    for k, line in enumerate(lines):
        text = line.strip()
        if suffix == ".m":
            if text.startswith("mpc.") and "[" in text:
                inside = True
                continue
            if text.startswith("]"):
                inside = False
            elif inside and text and not text.startswith("%"):
                rows.append(k)
        else:
            if "FOLLOWS" in text:
                inside = True
                continue
            if text.startswith("-999") or text.startswith("END OF DATA"):
                inside = False
            elif inside and text and text[0].isdigit():
                rows.append(k)
    return rows


def _case_lines(draw: Any, suffix: str) -> list[str]:
    """The lines of a shipped or a generated case file of the format ``suffix`` (".m" or ".cf")."""
    candidates = [v for v in _SHIPPED_CASES.values() if v[1] == suffix]
    data, _ = draw(st.one_of(st.sampled_from(candidates), _generated_case().filter(lambda c: c[1] == suffix)))
    return data.decode("utf-8").split("\n")


def _joined(lines: list[str]) -> bytes:
    """Mutated lines as the bytes of a case file."""
    return "\n".join(lines).encode("utf-8", "surrogatepass")


@st.composite
def _field_mutated(draw) -> tuple[bytes, str]:
    """One column of one data row (repeated 1-3 times) replaced by an extreme or malformed number."""
    data, suffix = draw(_base_case)
    lines = data.decode("utf-8").split("\n")
    rows = _data_rows(lines, suffix)
    assert rows, "the base case has data rows"
    for _ in range(draw(st.integers(1, 3))):
        k = draw(st.sampled_from(rows))
        line = lines[k]
        separator = "\t" if "\t" in line else " "
        tokens = line.split(separator)
        positions = [i for i, tok in enumerate(tokens) if tok.strip()]
        i = draw(st.sampled_from(positions))
        tokens[i] = draw(st.one_of(st.sampled_from(_NUMBER_JUNK),
                                   st.floats(allow_nan=False).map(repr),
                                   st.integers(-2 ** 70, 2 ** 70).map(str)))
        lines[k] = separator.join(tokens)
    return _joined(lines), suffix


_MATLAB_SNIPPETS = ["% comment", "%{", "%}", "...", " ... % continued", ";", ";;", ",", ", ,", "[", "]", "];",
                    "[[1 2]]", "'", "\"", "'it''s'", "mpc.bus = [", "mpc.gen = [];", "mpc.branch(:, 3) = 0;",
                    "mpc.baseMVA = 100;", "mpc.version = '2';", "mpc.areas = [1 1];", "function mpc = x",
                    "end", "for k = 1:3", "x = [1 2 3];", "mpc.bus(2, :) = [];", "\r", "\t", "  ", "#", "{", "}",
                    "mpc.gencost = [2 0 0 3 0 1 0];", "mpc.bus_name = {'a'; 'b'};", "1 2 3;", "\x00", "\u00a0"]


@st.composite
def _matpower_syntax_mutated(draw) -> tuple[bytes, str]:
    """MATPOWER text with MATLAB syntax inserted, lines split or joined, separators swapped, CRLF endings."""
    lines = _case_lines(draw, ".m")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["insert", "append", "join", "split", "separator", "crlf", "swap"]))
        k = draw(st.integers(0, len(lines) - 1))
        if op == "insert":
            lines.insert(k, draw(st.sampled_from(_MATLAB_SNIPPETS)))
        elif op == "append":
            lines[k] += draw(st.sampled_from(_MATLAB_SNIPPETS))
        elif op == "join" and k + 1 < len(lines):
            lines[k:k + 2] = [lines[k] + draw(st.sampled_from([" ", "", "; ", " ... "])) + lines[k + 1]]
        elif op == "split" and lines[k]:
            cut = draw(st.integers(0, len(lines[k])))
            lines[k:k + 1] = [lines[k][:cut] + draw(st.sampled_from(["", " ..."])), lines[k][cut:]]
        elif op == "separator":
            old, new = draw(st.sampled_from([("\t", ","), ("\t", " "), (" ", ","), (";", ""), (";", "\n"),
                                             ("];", "]"), ("= [", "=["), ("=", "==")]))
            lines[k] = lines[k].replace(old, new)
        elif op == "crlf":
            lines = [line + "\r" for line in lines]
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[j] = lines[j], lines[k]
    return _joined(lines), ".m"


_CDF_LINES = ["BUS DATA FOLLOWS", "BRANCH DATA FOLLOWS", "GENERATOR DATA FOLLOWS", "LOSS ZONES FOLLOWS",
              "INTERCHANGE DATA FOLLOWS", "TIE LINES FOLLOWS", "-999", "-99", "-9", "END OF DATA", "", " ",
              "(Bus Pmax Pmin Qmax Qmin S a b c)", "   7 Bus7          1  1  0 1.0 0.0 1.0 0.5 0.0 0.0 12.47",
              "   1    7  1  1 1 0 1.0E-03 5.0E-04 0.0 0", "   9 0.2 0 0.2 -0.2 200000 0 0 0",
              " 01/01/13 TITLE                   1.0 2013 S title", "\t", "\x0c"]


@st.composite
def _cdf_structure_mutated(draw) -> tuple[bytes, str]:
    """CDF text with sections reordered or repeated, terminators moved, rows shifted out of their columns."""
    lines = _case_lines(draw, ".cf")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["insert", "move", "indent", "squeeze", "crlf", "pad", "swap_sections"]))
        k = draw(st.integers(0, len(lines) - 1))
        if op == "insert":
            lines.insert(k, draw(st.sampled_from(_CDF_LINES)))
        elif op == "move":
            line = lines.pop(k)
            lines.insert(draw(st.integers(0, len(lines))), line)
        elif op == "indent":
            lines[k] = draw(st.sampled_from(["", " ", "  ", "\t"])) + lines[k].lstrip()
        elif op == "squeeze":
            lines[k] = " ".join(lines[k].split())
        elif op == "crlf":
            lines = [line + "\r" for line in lines]
        elif op == "pad":
            lines[k] = lines[k] + " " * draw(st.integers(1, 300)) + draw(st.sampled_from(["", "x", "0", "-999"]))
        else:
            heads = [i for i, line in enumerate(lines) if "FOLLOWS" in line]
            if len(heads) >= 2:
                a, b = draw(st.sampled_from(heads)), draw(st.sampled_from(heads))
                lines[a], lines[b] = lines[b], lines[a]
    return _joined(lines), ".cf"


@settings(max_examples=40 * _SCALE, **_SETTINGS)
@given(_generated_case())
def test_generated_feeders_read_back(case):
    data, suffix = case
    assert _read_mutated(data, suffix) is not None


@settings(max_examples=120 * _SCALE, **_SETTINGS)
@given(_field_mutated())
def test_fuzz_field_values_of_case_files(case):
    _read_mutated(*case)


@settings(max_examples=100 * _SCALE, **_SETTINGS)
@given(_matpower_syntax_mutated())
def test_fuzz_matpower_syntax(case):
    _read_mutated(*case)


@settings(max_examples=100 * _SCALE, **_SETTINGS)
@given(_cdf_structure_mutated())
def test_fuzz_cdf_structure(case):
    _read_mutated(*case)


@settings(max_examples=60 * _SCALE, **_SETTINGS)
@given(st.binary(max_size=400), st.sampled_from([".m", ".cf", ".cdf", ".txt"]))
def test_fuzz_case_file_bytes(data, suffix):
    _read_mutated(data, suffix)


_name_text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=120).filter(
    lambda s: not s.startswith(("/", "~")))


@settings(max_examples=60 * _SCALE, **_SETTINGS)
@given(_name_text)
def test_fuzz_case_names(name):
    """Any name or relative path: a shipped case, or a CaseFileError naming what was given."""
    try:
        with time_limit(HANG_LIMIT_S):
            net = read_case(name)
    except CaseFileError as err:
        assert err.message and "\n" not in err.message      # the path is shown as given, even with a newline
    else:
        _check_network(net)


def test_cdf_shunt_that_overflows_in_mw_is_refused_naming_the_field():
    """Found by the fuzzer: a shunt G of 1e308 pu is a finite number, but times the 10 MVA base it is not."""
    case = (b"          pvq write_cdf          10.0        radial2\n"
            b"BUS DATA FOLLOWS                            2 ITEMS\n"
            b"   1 Bus1         1 1 3 1 0 0 0 0 0 0.4 1 100 -100 1e308 0 0\n"
            b"   2 Bus2         1 1 0 1 0 0.0171 0.0056 0 0 0.4 0 0.5 -0.5 0 0 0\n-999\n"
            b"BRANCH DATA FOLLOWS                         1 ITEMS\n"
            b"   1    2 1 1 1 0 3.76 3.01 0.0 0 0 0 0 0 0 0\n-999\n"
            b"GENERATOR DATA FOLLOWS                      2 ITEMS\n"
            b"(Bus  Pmax_MW  Pmin_MW  Qmax_Mvar  Qmin_Mvar  S_VA  a  b  c)\n"
            b"   1 100 -100 100 -100 0 0 0 0\n   2 0.5 0 0.5 -0.5 500000 0 0 0\n-999\nEND OF DATA\n")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "overflow.cf"
        path.write_bytes(case)
        with pytest.raises(CaseFileError, match=r"overflow\.cf:3: bus shunt G \(pu\): 1e308 pu on the 10 MVA base"):
            read_case(path)
    assert _read_mutated(case.replace(b"1e308", b"1e300"), ".cf") is not None


def test_case_name_longer_than_the_file_system_allows():
    with pytest.raises(CaseFileError, match="too long"):
        read_case("x" * 300 + ".m")


# ================================================================================================
# scenarios
# ================================================================================================
# A document with every section, valid for the thesis feeder (its values follow docs/architecture.md).
FULL_SCENARIO: dict[str, Any] = {
    "name": "fuzz_full",
    "description": "every section",
    "network": "thesis",
    "duration_s": 2.0,
    "real_time_factor": 1.0,
    "clock_step_s": 0.005,
    "telemetry_period_s": 0.02,
    "solver_period_s": 0.02,
    "v_substation_pu": 1.0,
    "dispatch": {"enabled": True, "mode": "opf", "period_s": 0.25, "first_at_s": 0.25, "monitored_loads": [4, 6],
                 "command_valid_for_s": 1.0, "staleness_limit_s": 1.0, "telemetry_deadline_s": 0.1},
    "fallback": {"mode": "volt_var", "reversion_timeout_s": 0.75, "ramp_time_s": 0.1, "power_factor": 0.95,
                 "pf_absorbing": False, "volt_var": {"v_pu": [0.92, 0.98, 1.02, 1.08], "q_pct": [44, 0, 0, -44]},
                 "command_deadline_s": 0.375, "liveliness_lease_s": 1.0},
    "plants": [
        {"bus": 3, "s_rating_mva": 0.5, "p_rated_mw": 0.4, "model": "reduced", "response_time_s": 0.02,
         "irradiance_w_m2": {"t_s": [0, 1.0], "value": [1000, 200]}, "temperature_c": 25, "fallback": {"mode": "hold"}},
        {"bus": 5, "s_rating_mva": 0.5, "irradiance_w_m2": 800,
         "fallback": {"mode": "fixed_pf", "power_factor": 0.9, "pf_absorbing": True}},
    ],
    "loads": [
        {"bus": 2},
        {"bus": 4, "branches": [{"breaker": "BRK4a", "p_mw": 3.0, "q_mvar": 1.7, "closed": True},
                                {"breaker": "BRK4b", "p_mw": 1.0, "q_mvar": 0.0, "closed": False}],
         "schedule": [{"at_s": 1.1, "breaker": "BRK4a", "action": "open"},
                      {"at_s": 1.1, "breaker": "BRK4b", "action": "close"}]},
        {"bus": 6, "branches": [{"breaker": "BRK6a", "p_mw": 3.0, "q_mvar": 1.7, "closed": True}]},
    ],
    "faults": {
        "seed": 1,
        "links": [{"link": "inverter/bus5", "direction": "both", "outages": [{"from_s": 0.6, "to_s": 1.2}],
                   "loss_pct": 10, "latency_s": 0.01, "jitter_s": 0.005, "from_s": 0, "to_s": 2.0},
                  {"link": "meter/bus4", "direction": "uplink", "loss_pct": 5},
                  {"link": "substation", "direction": "downlink", "latency_s": 0.02}],
        "events": [{"at_s": 1.0, "kill": "opf_dispatcher", "signal": "KILL", "restart_after_s": 0.25}],
    },
}

_SCENARIO_KEYS = sorted({"name", "description", "network", "duration_s", "real_time_factor", "clock_step_s",
                         "telemetry_period_s", "solver_period_s", "v_substation_pu", "dispatch", "plants", "loads",
                         "fallback", "faults", "enabled", "mode", "period_s", "first_at_s", "monitored_loads",
                         "command_valid_for_s", "staleness_limit_s", "telemetry_deadline_s", "bus", "s_rating_mva",
                         "p_rated_mw", "model", "response_time_s", "irradiance_w_m2", "temperature_c",
                         "reversion_timeout_s", "ramp_time_s", "power_factor", "pf_absorbing", "volt_var", "v_pu",
                         "q_pct", "command_deadline_s", "liveliness_lease_s", "branches", "schedule", "breaker",
                         "p_mw", "q_mvar", "closed", "at_s", "action", "seed", "links", "events", "network",
                         "link", "direction", "outages", "loss_pct", "latency_s", "jitter_s", "from_s", "to_s",
                         "kill", "signal", "restart_after_s", "hosts", "actions", "host", "t_s", "value"})
_WORDS = ["thesis", "case33bw", "opf", "zero", "local", "hold", "unity", "volt_var", "fixed_pf", "reduced",
          "detailed", "open", "close", "BRK4a", "BRK6b", "inverter/bus3", "inverter/bus5", "inverter/bus9",
          "meter/bus4", "meter/bus3", "substation", "all", "uplink", "downlink", "both", "sideways",
          "opf_dispatcher", "inverter_bus5", "meter_bus4", "feeder_solver", "scenario_clock", "recorder", "KILL",
          "TERM", "INT", "HUP", "down", "up", "1e-3", "-1", "", "yes", "~", ".inf", "-.nan"]
_scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(-10 ** 20, 10 ** 20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 2, 3, 4, 5, 6, 0.0, 0.005, 0.02, 0.25, 0.5, 0.75, 0.95, 1.0, 1.2, 2.0, 100, -0.5, 1e9]),
    st.sampled_from(_WORDS),
    st.text(max_size=8),
)
_keys = st.one_of(st.sampled_from(_SCENARIO_KEYS), st.text(max_size=6))
_values = st.recursive(_scalars, lambda children: st.one_of(st.lists(children, max_size=4),
                                                            st.dictionaries(_keys, children, max_size=4)),
                       max_leaves=10)


def _check_scenario_error(err: ScenarioError, path: Path) -> None:
    text = str(err)
    assert text.startswith(f"{path}: "), text
    # (a newline can only come from a value quoted in the message, e.g. a network name "0\n")
    assert err.message and len(text) < 2000, text


def _load_checked(directory: Path, text: str, overrides: dict | None = None) -> bool:
    """Load ``text`` as a scenario file: a checked ScenarioError gives False; an accepted scenario must give node
    parameters, a summary, and a params file that reads back to the same parameters (True)."""
    path = directory / "fuzz.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        with time_limit(HANG_LIMIT_S):
            scenario = load_scenario(path, overrides=overrides)
    except ScenarioError as err:
        _check_scenario_error(err, path)
        return False
    with time_limit(HANG_LIMIT_S):
        params = node_parameters(scenario)
        assert params and scenario_summary_text(scenario)
        out = write_params_file(scenario, directory / "params.yaml")
        assert read_params_file(out) == params
        assert yaml.safe_load(out.read_text(encoding="utf-8")) == params
    return True


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_readers")


def test_the_full_featured_base_document_loads(fuzz_dir):
    """Guard: the mutations below start from a valid document, so they reach every section's validation."""
    assert _load_checked(fuzz_dir, yaml.safe_dump(FULL_SCENARIO, sort_keys=False))


#: The mutations of a document: those of test_scenario.py and copies of list elements (a second plant, link, ...).
_MUTATIONS = (*MUTATIONS, "duplicate")


@settings(max_examples=100 * _SCALE, **_SETTINGS)
@given(data=st.data())
def test_fuzz_deep_mutations_of_a_full_scenario(fuzz_dir, data):
    """Mutations anywhere in a document with every section (fallback, faults, per-plant fallback, ...)."""
    doc = mutate(copy.deepcopy(FULL_SCENARIO), data, _values, _keys, ops=_MUTATIONS)
    _load_checked(fuzz_dir, yaml.safe_dump(doc, sort_keys=False, allow_unicode=True))


def _near(valid: list[Any], edge: list[Any] = ()) -> st.SearchStrategy:
    """Mostly one of ``valid``; one time in 30 one of ``edge`` (boundary or invalid values of the field) and
    one in 30 an arbitrary value. A document with a dozen fields then often gets through the early checks
    and into the validation of every section, while each field is still tried with bad values."""
    edge = list(edge)

    def pick(k: int) -> st.SearchStrategy:   # k = 0 (what hypothesis shrinks towards) is a valid value
        if k == 29:
            return _scalars
        if k == 28 and edge:
            return st.sampled_from(edge)
        return st.sampled_from(valid)
    return st.integers(0, 29).flatmap(pick)


_times = _near([0.0, 0.1, 0.25, 0.6, 1.0, 1.1, 1.9], [2.0, 2.5, -0.1, 1e-9])
_FALLBACK_FIELDS = {
    "mode": _near(["hold", "unity", "volt_var", "fixed_pf"], ["off", "HOLD"]),
    "reversion_timeout_s": _near([0.25, 0.75, 1.5], [0.0, -1.0]),
    "ramp_time_s": _near([0.0, 0.1, 1.0], [-0.1]),
    "power_factor": _near([0.8, 0.95, 1.0], [0.0, 1.1, -0.9]),
    "pf_absorbing": _near([True, False], ["true"]),
    "volt_var": st.fixed_dictionaries({}, optional={
        "v_pu": _near([[0.92, 0.98, 1.02, 1.08], [0.9, 0.95, 1.05, 1.1]], [[1.0, 0.9, 1.1, 1.2], [0.9, 1.0], []]),
        "q_pct": _near([[44, 0, 0, -44], [60, 0, 0, -60], [0, 0, 0, 0]], [[44, 0], [200, 0, 0, -200]])}),
}
_fallback_section = st.fixed_dictionaries({}, optional=_FALLBACK_FIELDS | {
    "command_deadline_s": _near([0.5, 0.375], [0.0, 0.1]),
    "liveliness_lease_s": _near([0.5, 1.0], [0.0]),
})
# per plant: the same keys but those of the QoS (top-level only, docs/architecture.md)
_plant_fallback = st.fixed_dictionaries({}, optional=_FALLBACK_FIELDS)
_link = st.fixed_dictionaries({"link": _near(["inverter/bus3", "inverter/bus5", "meter/bus4", "meter/bus6",
                                              "substation", "all"], ["inverter/bus4", "meter/bus9", "meter"])},
                              optional={
    "direction": _near(["uplink", "downlink", "both"], ["sideways"]),
    "outages": st.lists(st.fixed_dictionaries({"from_s": _times, "to_s": _times}), max_size=3),
    "loss_pct": _near([0, 10, 100], [101, -1]),
    "latency_s": _near([0, 0.01, 0.5], [-0.01]),
    "jitter_s": _near([0, 0.005], [-1]),
    "from_s": _times,
    "to_s": _times,
})
_event = st.fixed_dictionaries({"at_s": _times,
                                "kill": _near(["opf_dispatcher", "inverter_bus5", "meter_bus4", "feeder_solver"],
                                              ["scenario_clock", "recorder", "inverter_bus9"])},
                               optional={"signal": _near(["KILL", "TERM", "INT"], ["HUP", "kill"]),
                                         "restart_after_s": _near([0.1, 0.3], [0.0, 5.0, -1])})
_network_faults = st.fixed_dictionaries({}, optional={
    "hosts": _near([["inverter_bus5"], ["inverter_bus3", "meter_bus4"]], [[], ["nobody"], ["inverter_bus5"] * 2]),
    "actions": st.lists(st.fixed_dictionaries({"at_s": _times,
                                               "host": _near(["inverter_bus5", "inverter_bus3"], ["meter_bus6"])},
                                              optional={"link": _near(["down", "up"], ["sideways"]),
                                                        "loss_pct": _near([0, 30, 100], [101])}), max_size=3)})
_faults_section = st.fixed_dictionaries({}, optional={
    "seed": _near([0, 1, 12345], [-1, 2 ** 64]),
    "links": st.lists(_link, max_size=3),
    "events": st.lists(_event, max_size=2),
    "network": _network_faults,
})


def _profile(values: list[list[float]]) -> st.SearchStrategy:
    """``{t_s, value}`` profiles with the given value rows, and malformed ones."""
    good = [{"t_s": [0, 1, 2][:len(v)], "value": v} for v in values]
    return _near(good, [{"t_s": [1, 0], "value": [1, 2]}, {"t_s": [0, 1], "value": [1]}, {"t_s": [], "value": []},
                        {"t_s": [0, 1], "value": [-100, 5000]}, {"t_s": [0], "value": [5], "x": 1}])


_plant = st.fixed_dictionaries({"bus": _near([3, 5], [2, 7, 99]),
                                "irradiance_w_m2": st.one_of(_near([0, 1, 800, 1000], [3000, -1]),
                                                             _profile([[900, 100], [0, 500, 1000]]))},
                               optional={"s_rating_mva": _near([0.5, 0.6], [0.0, -0.5]),
                                         "p_rated_mw": _near([0.4, 0.5], [0.0, 0.6]),
                                         "model": _near(["reduced", "detailed"], ["fast"]),
                                         "response_time_s": _near([0.02, 0.05], [0.0]),
                                         "temperature_c": st.one_of(_near([25, 40], [-70, 150]),
                                                                    _profile([[20, 30], [0, 25, 45]])),
                                         "fallback": _plant_fallback})
_branch = st.fixed_dictionaries({"breaker": _near(["BRK1", "BRK2"], ["1e3", "a b", ""]),
                                 "p_mw": _near([1.0, 3.0], [-1.0]), "q_mvar": _near([0.0, 1.7, -1.2])},
                                optional={"closed": _near([True, False], ["open"])})
_load = st.fixed_dictionaries({"bus": _near([2, 4, 6], [3, 1, 99])}, optional={
    "branches": st.lists(_branch, max_size=3),
    "schedule": st.lists(st.fixed_dictionaries({"at_s": _times, "breaker": _near(["BRK1", "BRK2"], ["BRK9"]),
                                                "action": _near(["open", "close"], ["toggle"])}), max_size=3)})
_dispatch = st.fixed_dictionaries({}, optional={
    "mode": _near(["opf", "zero", "local"], ["manual"]),
    "period_s": _near([0.25, 0.1], [0.0, 5.0]),
    "first_at_s": _times,
    "monitored_loads": _near([[4, 6], [], [2]], [[3], [4, 4]]),
    "command_valid_for_s": _near([1.0, 0.5], [0.0]),
    "staleness_limit_s": _near([1.0, 0.5], [0.01]),
    "telemetry_deadline_s": _near([0.1, 0.2], [0.0]),
})
_scenario_doc = st.fixed_dictionaries(
    {"network": _near(["thesis"], ["case33bw", "nope", "thesis.cf"]), "duration_s": _near([2.0, 1.0], [0.0, -1]),
     "plants": st.lists(_plant, min_size=1, max_size=2, unique_by=lambda plant: repr(plant["bus"]))},
    optional={"name": _near(["fuzz", "fuzz-2"], ["a b", ""]), "real_time_factor": _near([1.0, 10.0], [0.0]),
              "clock_step_s": _near([0.005, 0.01], [0.0, 1.0]), "telemetry_period_s": _near([0.02, 0.05], [0.0]),
              "solver_period_s": _near([0.02, 0.05], [0.0]), "v_substation_pu": _near([1.0, 1.05], [0.5, 1.3]),
              "dispatch": _dispatch, "loads": st.lists(_load, max_size=3), "fallback": _fallback_section,
              "faults": _faults_section})


def test_the_grammar_shrinks_to_a_valid_scenario(fuzz_dir):
    """Guard: the simplest document of the grammar (what failures shrink towards) is a valid scenario, so the
    "valid" choices above are valid and a failing example is reported close to a working file."""
    simplest = find(_scenario_doc, lambda doc: True, settings=settings(database=None))
    assert _load_checked(fuzz_dir, yaml.safe_dump(simplest, sort_keys=False)), simplest


@settings(max_examples=120 * _SCALE, **_SETTINGS)
@given(doc=_scenario_doc)
def test_fuzz_scenarios_from_the_grammar(fuzz_dir, doc):
    """Near-valid documents with every section: each is accepted or refused with a clear error."""
    _load_checked(fuzz_dir, yaml.safe_dump(doc, sort_keys=False, allow_unicode=True))


_SHIPPED_SCENARIO_TEXT = {name: path.read_text(encoding="utf-8") for name, path in shipped_scenarios().items()}
_YAML_SNIPPETS = ["  ", "\t", "- ", ": ", ":", "#", "&a ", "*a", "<<: *a", "!!str ", "!!binary ",
                  "!!python/name:os.system",
                  "!!timestamp ", "? ", "|", ">-", "'", '"', "[", "]", "{", "}", ",", "---", "...", "%TAG ! x",
                  "\ufeff", "\x85", "\u2028", "0x1F", "0o17", "1_000", ".NaN", "-.inf", "~", "null", "on", "off",
                  "2001-12-14", "12:30:00", "=", "\r"]


@st.composite
def _yaml_text_mutated(draw) -> str:
    """The text of a shipped scenario (or the full-featured one) with lines deleted, duplicated, swapped,
    re-indented, cut, or with YAML syntax inserted."""
    text = draw(st.one_of(st.sampled_from(sorted(_SHIPPED_SCENARIO_TEXT)).map(_SHIPPED_SCENARIO_TEXT.get),
                          st.just(yaml.safe_dump(FULL_SCENARIO, sort_keys=False))))
    lines = text.split("\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["delete", "duplicate", "swap", "indent", "dedent", "cut", "insert", "append"]))
        k = draw(st.integers(0, len(lines) - 1))
        if op == "delete":
            del lines[k]
        elif op == "duplicate":
            lines.insert(k, lines[k])
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[j] = lines[j], lines[k]
        elif op == "indent":
            lines[k] = draw(st.sampled_from([" ", "  ", "    ", "\t"])) + lines[k]
        elif op == "dedent":
            lines[k] = lines[k].lstrip()
        elif op == "cut":
            cut = draw(st.integers(0, len(lines[k])))
            lines[k] = lines[k][:cut]
        elif op == "insert":
            lines.insert(k, draw(st.sampled_from(_YAML_SNIPPETS)) + draw(st.sampled_from(["", "x", " 1", " [1, 2]"])))
        else:
            pos = draw(st.integers(0, len(lines[k])))
            lines[k] = lines[k][:pos] + draw(st.sampled_from(_YAML_SNIPPETS)) + lines[k][pos:]
        if not lines:
            lines = [""]
    return "\n".join(lines)


@settings(max_examples=100 * _SCALE, **_SETTINGS)
@given(text=_yaml_text_mutated())
def test_fuzz_scenario_yaml_text(fuzz_dir, text):
    _load_checked(fuzz_dir, text)


_PRESET_TEXT = {name: path.read_text(encoding="utf-8") for name, path in shipped_fault_presets().items()}


@settings(max_examples=80 * _SCALE, **_SETTINGS)
@given(base=st.sampled_from(sorted(_PRESET_TEXT)), data=st.data())
def test_fuzz_fault_presets(fuzz_dir, base, data):
    """Mutated fault presets: refused with a clear error, or a ``faults`` section that a scenario then accepts
    or refuses (naming the field) when applied as an override."""
    doc = yaml.safe_load(_PRESET_TEXT[base])
    doc = mutate(doc, data, _values, _keys, n_max=2, ops=_MUTATIONS)
    path = fuzz_dir / "preset.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True), encoding="utf-8")
    try:
        with time_limit(HANG_LIMIT_S):
            faults = load_fault_preset(path)
    except ScenarioError as err:
        _check_scenario_error(err, path)
        return
    assert set(faults) == {"seed", "links", "events", "network"}
    scenario_path = fuzz_dir / "with_preset.yaml"
    scenario_path.write_text(_SHIPPED_SCENARIO_TEXT["variable_load"], encoding="utf-8")
    try:
        with time_limit(HANG_LIMIT_S):
            load_scenario(scenario_path, overrides={"faults": faults})
    except ScenarioError as err:
        _check_scenario_error(err, scenario_path)


@settings(max_examples=60 * _SCALE, **_SETTINGS)
@given(_name_text)
def test_fuzz_scenario_and_preset_names(name):
    for reader in (load_scenario, load_fault_preset):
        try:
            with time_limit(HANG_LIMIT_S):
                reader(name)
        except ScenarioError as err:
            assert err.message and isinstance(str(err), str)


def test_scenario_name_longer_than_the_file_system_allows():
    for reader in (load_scenario, load_fault_preset):
        with pytest.raises(ScenarioError, match="too long"):
            reader("x" * 300)
        with pytest.raises(ScenarioError, match="too long"):
            reader("x" * 300 + ".yaml")
