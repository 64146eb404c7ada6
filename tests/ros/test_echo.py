"""``pvq topic ...`` / ``pvq node list`` and the echo formatter.

Oracles: hand-written YAML/CSV text of what ``ros2 topic echo`` prints (rosidl_runtime_py semantics), PyYAML
parsing of the output back to the published values, and the same bytes decoded by rosbags (an independent
CDR implementation) formatting identically. The subprocess tests run real publisher and ``pvq`` processes
over DDS in the test's own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import importlib
import math
import re
import signal

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pvq_nodes.ros.echo import (EchoOptions, FieldPathError, FilterError, check_filter, compile_filter,
                                format_echo, message_to_csv, message_to_yaml, parse_field_path,
                                validate_field_path)

pytestmark = pytest.mark.ros

msg = pytest.importorskip("pvq_msgs.msg")

# ---- sample messages (every field given) and the text ros2 topic echo prints for them ----------------------

SAMPLES: dict[str, dict] = {
    "InverterTelemetry": {
        "header": {"stamp": {"sec": 12, "nanosec": 500000000}, "frame_id": "bus3"}, "sequence": 4294967295,
        "bus": 3, "p_mw": 0.45, "q_mvar": -0.125, "q_cmd_mvar": -0.125, "s_rating_mva": 0.5,
        "q_available_mvar": 0.2, "v_pu": 1.0125, "irradiance_w_m2": 1000.0, "temperature_c": 25.0,
        "control_mode": 3, "command_age_s": -1.0, "link_state": 2, "commands_rejected": 7,
        "commands_clipped": 2, "last_rejection": "stale: issue time 1.5 s", "q_cmd_received_mvar": -0.75,
        "command_latency_ms": 0.375, "auth_tag": [1, 2],
    },
    "LoadMeterTelemetry": {
        "header": {"stamp": {"sec": 1, "nanosec": 20000000}, "frame_id": "meter_bus4"}, "sequence": 51,
        "bus": 4, "p_mw": 3.0, "q_mvar": 1.7, "v_pu": 0.9875,
        "breaker_names": ["BRK4a", "BRK4b"], "breaker_closed": [True, False], "auth_tag": [],
    },
    "ReactivePowerCommand": {
        "header": {"stamp": {"sec": 2, "nanosec": 250000000}, "frame_id": ""},
        "target_bus": 5, "q_mvar": 0.3, "sequence": 18446744073709551615,
        "issue_time": {"sec": 2, "nanosec": 250000000}, "valid_for_s": 1.0, "dispatch_id": 9,
        "auth_tag": [0, 127, 255],
    },
    "VoltageSetpoint": {
        "header": {"stamp": {"sec": 3, "nanosec": 0}, "frame_id": "substation"},
        "v_pu": 1.03, "sequence": 4, "issue_time": {"sec": 3, "nanosec": 0}, "valid_for_s": 0.0,
        "dispatch_id": 4, "auth_tag": [],
    },
    "FeederState": {
        "header": {"stamp": {"sec": 4, "nanosec": 5}, "frame_id": "feeder"},
        "converged": True, "iterations": 4, "solve_ms": 1e-05, "bus": [1, 2, 3],
        "v_pu": [1.03, 1.0, 0.97], "angle_deg": [0.0, -0.5, -1.25], "p_injection_mw": [4.0, -3.0, 0.45],
        "q_injection_mvar": [2.5e-06, -1.7, float("inf")], "v_substation_pu": 1.03, "p_substation_mw": 4.0,
        "q_substation_mvar": 1e16, "losses_kw": 123456789.0, "losses_kvar": -0.0, "setpoints_rejected": 2,
        "last_rejection": "replay",
    },
    "DispatcherStatus": {
        "header": {"stamp": {"sec": 5, "nanosec": 0}, "frame_id": ""},
        "dispatch_id": 20, "enabled": True, "solver_status": "Solve_Succeeded", "success": False,
        "iterations": 11, "solve_ms": 12.5, "cycle_ms": 14.0, "objective_losses_kw": 87.25,
        "v_substation_pu": 1.02, "opf_bus": [1, 2], "opf_v_pu": [1.02, 0.99], "inverter_bus": [3, 5],
        "inverter_p_mw": [0.45, 0.4],
        "inverter_input_age_s": [0.02, -1.0], "inverter_link_state": [0, 2], "inverter_available": [True, False],
        "q_cmd_mvar": [0.2, -0.1], "load_bus": [4], "load_p_mw": [3.0], "load_q_mvar": [1.7],
        "load_input_age_s": [0.04], "load_link_state": [1], "missing_inputs": ["inverter/bus5", "yes"],
        "unavailable_inputs": ["meter/bus4"], "estimate_id": 7, "alarm": 2, "alarm_text": "stale: meter/bus4",
        "refusal_input": ["meter/bus4"], "refusal_kind": ["forged"], "refusal_count": [3],
    },
}

EXPECTED_YAML = {
    "InverterTelemetry": """\
header:
  stamp:
    sec: 12
    nanosec: 500000000
  frame_id: bus3
sequence: 4294967295
bus: 3
p_mw: 0.45
q_mvar: -0.125
q_cmd_mvar: -0.125
s_rating_mva: 0.5
q_available_mvar: 0.2
v_pu: 1.0125
irradiance_w_m2: 1000.0
temperature_c: 25.0
control_mode: 3
command_age_s: -1.0
link_state: 2
commands_rejected: 7
commands_clipped: 2
last_rejection: 'stale: issue time 1.5 s'
q_cmd_received_mvar: -0.75
command_latency_ms: 0.375
auth_tag:
- 1
- 2
---
""",
    "LoadMeterTelemetry": """\
header:
  stamp:
    sec: 1
    nanosec: 20000000
  frame_id: meter_bus4
sequence: 51
bus: 4
p_mw: 3.0
q_mvar: 1.7
v_pu: 0.9875
breaker_names:
- BRK4a
- BRK4b
breaker_closed:
- true
- false
auth_tag: []
---
""",
    "ReactivePowerCommand": """\
header:
  stamp:
    sec: 2
    nanosec: 250000000
  frame_id: ''
target_bus: 5
q_mvar: 0.3
sequence: 18446744073709551615
issue_time:
  sec: 2
  nanosec: 250000000
valid_for_s: 1.0
dispatch_id: 9
auth_tag:
- 0
- 127
- 255
---
""",
    "VoltageSetpoint": """\
header:
  stamp:
    sec: 3
    nanosec: 0
  frame_id: substation
v_pu: 1.03
sequence: 4
issue_time:
  sec: 3
  nanosec: 0
valid_for_s: 0.0
dispatch_id: 4
auth_tag: []
---
""",
    "FeederState": """\
header:
  stamp:
    sec: 4
    nanosec: 5
  frame_id: feeder
converged: true
iterations: 4
solve_ms: 1.0e-05
bus:
- 1
- 2
- 3
v_pu:
- 1.03
- 1.0
- 0.97
angle_deg:
- 0.0
- -0.5
- -1.25
p_injection_mw:
- 4.0
- -3.0
- 0.45
q_injection_mvar:
- 2.5e-06
- -1.7
- .inf
v_substation_pu: 1.03
p_substation_mw: 4.0
q_substation_mvar: 1.0e+16
losses_kw: 123456789.0
losses_kvar: -0.0
setpoints_rejected: 2
last_rejection: replay
---
""",
    "DispatcherStatus": """\
header:
  stamp:
    sec: 5
    nanosec: 0
  frame_id: ''
dispatch_id: 20
enabled: true
solver_status: Solve_Succeeded
success: false
iterations: 11
solve_ms: 12.5
cycle_ms: 14.0
objective_losses_kw: 87.25
v_substation_pu: 1.02
opf_bus:
- 1
- 2
opf_v_pu:
- 1.02
- 0.99
inverter_bus:
- 3
- 5
inverter_p_mw:
- 0.45
- 0.4
inverter_input_age_s:
- 0.02
- -1.0
inverter_link_state:
- 0
- 2
inverter_available:
- true
- false
q_cmd_mvar:
- 0.2
- -0.1
load_bus:
- 4
load_p_mw:
- 3.0
load_q_mvar:
- 1.7
load_input_age_s:
- 0.04
load_link_state:
- 1
missing_inputs:
- inverter/bus5
- 'yes'
unavailable_inputs:
- meter/bus4
estimate_id: 7
alarm: 2
alarm_text: 'stale: meter/bus4'
refusal_input:
- meter/bus4
refusal_kind:
- forged
refusal_count:
- 3
---
""",
}

FEEDER_CSV = ("4,5,feeder,True,4,1e-05,1,2,3,1.03,1.0,0.97,0.0,-0.5,-1.25,4.0,-3.0,0.45,2.5e-06,-1.7,inf,"
              "1.03,4.0,1e+16,123456789.0,-0.0,2,replay\n")


def fill(message, values: dict):
    """Set the fields of an rclpy message from a nested dict."""
    for key, value in values.items():
        if isinstance(value, dict):
            fill(getattr(message, key), value)
        else:
            setattr(message, key, value)
    return message


def sample(type_name: str):
    return fill(getattr(msg, type_name)(), SAMPLES[type_name])


# ---- formatting against hand-written text ------------------------------------------------------------------

@pytest.mark.parametrize("type_name", sorted(SAMPLES))
def test_yaml_of_every_pvq_message_equals_the_hand_written_text(type_name: str) -> None:
    assert format_echo(sample(type_name)) == EXPECTED_YAML[type_name]


@pytest.mark.parametrize("type_name", sorted(SAMPLES))
def test_yaml_parses_back_to_the_published_values(type_name: str) -> None:
    parsed = yaml.safe_load(format_echo(sample(type_name)).removesuffix("---\n"))
    assert parsed == SAMPLES[type_name]
    assert list(parsed) == list(getattr(msg, type_name).get_fields_and_field_types())  # .msg order


def test_csv_is_the_flattened_values_in_field_order() -> None:
    assert format_echo(sample("FeederState"), EchoOptions(csv=True)) == FEEDER_CSV
    assert format_echo(sample("LoadMeterTelemetry"), EchoOptions(csv=True)) == \
        "1,20000000,meter_bus4,51,4,3.0,1.7,0.9875,BRK4a,BRK4b,True,False,\n"       # its empty auth_tag last


def test_no_arr_and_no_str_abbreviate_like_rosidl_runtime_py() -> None:
    text = format_echo(sample("DispatcherStatus"), EchoOptions(no_arr=True, no_str=True))
    assert "inverter_bus: '<sequence type: uint32, length: 2>'\n" in text
    assert "inverter_p_mw: '<sequence type: double, length: 2>'\n" in text
    assert "missing_inputs: '<sequence type: string, length: 2>'\n" in text
    assert "solver_status: '<string length: <15>>'\n" in text
    assert "  frame_id: '<string length: <0>>'\n" in text  # nested strings too
    assert "iterations: 11\n" in text
    csv_text = format_echo(sample("ReactivePowerCommand"), EchoOptions(csv=True, no_arr=True))
    assert csv_text.endswith(",9,<sequence type: uint8, length: 3>\n")


def test_long_strings_and_sequences_are_truncated_unless_full_length() -> None:
    status = sample("DispatcherStatus")
    status.alarm_text = "x" * 200
    status.load_p_mw = [float(k) for k in range(130)]
    text = format_echo(status)
    assert f"alarm_text: {'x' * 128}...\n" in text
    parsed = yaml.safe_load(text.removesuffix("---\n"))
    assert parsed["load_p_mw"] == [float(k) for k in range(128)] + ["..."]
    full = yaml.safe_load(format_echo(status, EchoOptions(truncate_length=None)).removesuffix("---\n"))
    assert full["alarm_text"] == "x" * 200 and len(full["load_p_mw"]) == 130
    csv_text = format_echo(status, EchoOptions(csv=True, truncate_length=3))
    assert ",0.0,1.0,2.0,...," in csv_text and ",xxx...,met...," in csv_text


def test_field_selection_prints_a_sub_message_or_a_value() -> None:
    state = sample("FeederState")
    assert format_echo(state, EchoOptions(field=parse_field_path("header.stamp"))) == "sec: 4\nnanosec: 5\n---\n"
    assert format_echo(state, EchoOptions(field=("losses_kw",))) == "123456789.0\n---\n"
    assert format_echo(state, EchoOptions(field=("v_pu",))) == "array('d', [1.03, 1.0, 0.97])\n---\n"
    assert format_echo(state, EchoOptions(field=("header",), csv=True)) == "4,5,feeder\n"
    with pytest.raises(FieldPathError, match=r"invalid field 'header\.nothing'.*fields: stamp, frame_id"):
        validate_field_path(msg.FeederState, ("header", "nothing"))
    with pytest.raises(FieldPathError, match="v_pu is a value of type"):
        validate_field_path(msg.FeederState, ("v_pu", "x"))
    with pytest.raises(FieldPathError):
        parse_field_path("..")


def test_flow_style_writes_sequences_inline() -> None:
    text = format_echo(sample("FeederState"), EchoOptions(flow_style=True))
    assert "bus: [1, 2, 3]\n" in text and "q_injection_mvar: [2.5e-06, -1.7, .inf]\n" in text
    assert text.startswith("header:\n  stamp:\n    sec: 4\n")  # mappings stay in block style, as in ros2


@pytest.mark.parametrize("type_name", sorted(SAMPLES))
def test_rosbags_decoding_of_the_same_bytes_formats_identically(type_name: str) -> None:
    from rclpy.serialization import serialize_message

    from pvq_nodes.ros.bag import make_typestore

    typestore = make_typestore()
    original = sample(type_name)
    decoded = typestore.deserialize_cdr(serialize_message(original), f"pvq_msgs/msg/{type_name}")
    for options in (EchoOptions(), EchoOptions(csv=True), EchoOptions(no_arr=True, no_str=True),
                    EchoOptions(field=("header",))):
        assert format_echo(decoded, options, typestore=typestore) == format_echo(original, options)


# ---- --filter and --include-message-info ---------------------------------------------------------------------

INFO = {"source_timestamp": 1_700_000_000_123_456_789, "received_timestamp": 1_700_000_000_124_000_000,
        "publication_sequence_number": 42, "reception_sequence_number": None,
        "publisher_gid": {"implementation_identifier": "rmw_fastrtps_cpp", "data": b"\x01\x0f\xff"}}


def test_filter_keeps_the_messages_for_which_the_expression_is_true() -> None:
    state = sample("FeederState")
    assert compile_filter("m.converged and max(m.v_pu) > 1.0")(state) is True
    assert compile_filter("m.losses_kw < 1")(state) is False
    assert compile_filter("math.isinf(m.q_injection_mvar[2])")(state) is True  # math and builtins available
    assert compile_filter("m > 1e8")(123456789.0) is True  # after --field: m is the selected value
    with pytest.raises(FilterError, match=r"invalid --filter expression 'm\.v_pu >': invalid syntax at its end"):
        compile_filter("m.v_pu >")
    with pytest.raises(FilterError, match=r"'m\.v_pu > > 1': invalid syntax at column 10"):
        compile_filter("m.v_pu > > 1")
    with pytest.raises(FilterError, match="invalid --filter expression ''"):
        compile_filter("  ")
    dividing = compile_filter("1 / (m.iterations - 4) > 0")
    with pytest.raises(FilterError, match=r"'1 / \(m\.iterations - 4\) > 0' failed: ZeroDivisionError"):
        dividing(state)
    check_filter(dividing, msg.FeederState())  # value-dependent failures are left for real messages
    with pytest.raises(FilterError, match=r"failed: AttributeError: .*'nope'"):
        check_filter(compile_filter("m.nope > 1"), msg.FeederState())
    with pytest.raises(FilterError, match="failed: NameError: name 'x' is not defined"):
        check_filter(compile_filter("x > 1"), msg.FeederState())


def test_message_info_is_printed_before_the_message_like_ros2() -> None:
    state = sample("FeederState")
    with_info = EchoOptions(include_message_info=True)
    assert format_echo(state, with_info) == EXPECTED_YAML["FeederState"]  # no info given: as without -i
    text = format_echo(state, with_info, info=INFO)
    head, body = text.split("---\n", 1)
    assert body == EXPECTED_YAML["FeederState"]
    assert head == ("publication_sequence_number: 42\n"
                    "publisher_gid:\n  data: 010fff\n  implementation_identifier: rmw_fastrtps_cpp\n"
                    "received_timestamp: 1700000000124000000\n"
                    "reception_sequence_number: null\n"
                    "source_timestamp: 1700000000123456789\n")  # yaml.dump: keys sorted, as ros2 prints it
    assert format_echo(state, EchoOptions(csv=True, include_message_info=True), info=INFO) == \
        "1700000000123456789,1700000000124000000,42,None," + FEEDER_CSV
    value = format_echo(state, EchoOptions(field=("losses_kw",), include_message_info=True), info=INFO)
    assert value.startswith("---Got new message, message info:---\n{'source_timestamp': 1700000000123456789, ")
    assert value.endswith("'data': '010fff'}}\n---Message data:---\n123456789.0\n---\n")
    assert INFO["publisher_gid"]["data"] == b"\x01\x0f\xff"  # the caller's dict is not changed


# ---- hypothesis: random values survive the YAML round trip -------------------------------------------------

_INT_RANGES = {"uint8": (0, 255), "uint16": (0, 2**16 - 1), "uint32": (0, 2**32 - 1), "uint64": (0, 2**64 - 1),
               "int8": (-128, 127), "int16": (-2**15, 2**15 - 1), "int32": (-2**31, 2**31 - 1),
               "int64": (-2**63, 2**63 - 1)}
# Excluded: surrogates (not UTF-8), NUL, and the Unicode line breaks NEL/LS/PS, which PyYAML's emitter writes
# raw under allow_unicode=True and its reader then folds to a space -- as in ros2's own output.
_TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00\x85\u2028\u2029"),
                max_size=12)


def _strategy_for(type_text: str):
    sequence = re.fullmatch(r"sequence<(.+)>", type_text)
    if sequence:
        return st.lists(_strategy_for(sequence.group(1)), max_size=6)
    if type_text in _INT_RANGES:
        low, high = _INT_RANGES[type_text]
        return st.integers(low, high)
    if type_text in ("double", "float"):
        return st.floats(allow_nan=False, width=64 if type_text == "double" else 32)
    if type_text == "boolean":
        return st.booleans()
    if type_text == "string":
        return _TEXT
    package, name = type_text.split("/")
    cls = getattr(importlib.import_module(f"{package}.msg"), name)
    return _message_strategy(cls)


def _message_strategy(cls):
    return st.fixed_dictionaries({name: _strategy_for(kind)
                                  for name, kind in cls.get_fields_and_field_types().items()})


@pytest.mark.parametrize("type_name", sorted(SAMPLES))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_field_values_round_trip_through_the_yaml(type_name: str, data) -> None:
    cls = getattr(msg, type_name)
    values = data.draw(_message_strategy(cls))
    message = fill(cls(), values)
    text = message_to_yaml(message)
    assert yaml.safe_load(text) == values
    numeric_csv = message_to_csv(message, no_str=True)
    assert numeric_csv.count("\n") == 0


# ---- the hz statistics -----------------------------------------------------------------------------------

def test_rate_monitor_reports_like_ros2_topic_hz() -> None:
    from pvq_nodes.cli.topic_cmd import RateMonitor

    monitor = RateMonitor(window_size=4)
    t_ns = 1_000_000_000
    monitor.on_message(t_ns)
    assert monitor.report() is None  # one message: no interval yet
    intervals_ns = [100_000_000, 300_000_000, 100_000_000, 300_000_000, 200_000_000, 400_000_000]
    reports = []
    for dt in intervals_ns:
        t_ns += dt
        monitor.on_message(t_ns)
        reports.append(monitor.report())
    # the first interval arms the report; it prints once a second of message time has passed (at 2.4 s)
    printed = [r for r in reports if r]
    assert len(printed) == 1
    window = intervals_ns[-4:]
    mean = sum(window) / 4
    std = math.sqrt(sum((x - mean) ** 2 for x in window) / 4)
    assert printed[0] == (f"average rate: {1e9 / mean:.3f}\n\tmin: {min(window) * 1e-9:.3f}s "
                          f"max: {max(window) * 1e-9:.3f}s std dev: {std * 1e-9:.5f}s window: 4\n")


# ---- real processes over DDS -----------------------------------------------------------------------------

def _spec(type_name: str, topic: str, qos: str, **extra) -> dict:
    return {"topic": topic, "type": f"pvq_msgs/msg/{type_name}", "qos": qos,
            "messages": [SAMPLES[type_name]], "period_s": 0.05, **extra}


def _one_message(stdout: str) -> dict:
    assert stdout.endswith("---\n") and stdout.count("---\n") == 1, stdout
    return yaml.safe_load(stdout.removesuffix("---\n"))


def test_topic_echo_once_prints_the_published_message(processes, probe) -> None:
    processes.publisher(_spec("FeederState", "/test/grid/state", "STATE_QOS"), name="feeder_pub")
    processes.publisher(_spec("DispatcherStatus", "/test/status", "STATUS_QOS", mode="once"), name="status_pub")
    probe.wait_for_topic("/test/grid/state")
    probe.wait_for_topic("/test/status")

    result = processes.run_pvq("topic", "echo", "/test/grid/state", "--once", "--timeout", "20")
    assert result.returncode == 0, result.stderr
    assert result.stdout == EXPECTED_YAML["FeederState"]
    assert _one_message(result.stdout) == SAMPLES["FeederState"]

    # transient-local publisher that published once: echo adapts its durability and still gets it
    result = processes.run_pvq("topic", "echo", "test/status", "pvq_msgs/msg/DispatcherStatus", "--once",
                               "--timeout", "20")
    assert result.returncode == 0, result.stderr
    assert _one_message(result.stdout) == SAMPLES["DispatcherStatus"]


def test_topic_echo_csv_field_no_arr_and_count(processes, probe) -> None:
    processes.publisher(_spec("FeederState", "/test/grid/state", "STATE_QOS"), name="feeder_pub")
    probe.wait_for_topic("/test/grid/state")

    csv_run = processes.run_pvq("topic", "echo", "/test/grid/state", "--csv", "--once", "--timeout", "20")
    assert csv_run.returncode == 0, csv_run.stderr
    assert csv_run.stdout == FEEDER_CSV

    field_run = processes.run_pvq("topic", "echo", "/test/grid/state", "--field", "header", "--once",
                                  "--timeout", "20")
    assert field_run.returncode == 0, field_run.stderr
    assert _one_message(field_run.stdout) == SAMPLES["FeederState"]["header"]

    value_run = processes.run_pvq("topic", "echo", "/test/grid/state", "--field", "v_pu", "--once",
                                  "--timeout", "20")
    assert value_run.stdout == "array('d', [1.03, 1.0, 0.97])\n---\n"

    no_arr = processes.run_pvq("topic", "echo", "/test/grid/state", "--no-arr", "--once", "--timeout", "20")
    parsed = _one_message(no_arr.stdout)
    assert parsed["bus"] == "<sequence type: uint32, length: 3>"
    assert parsed["v_pu"] == "<sequence type: double, length: 3>"
    assert parsed["losses_kw"] == 123456789.0

    counted = processes.run_pvq("topic", "echo", "/test/grid/state", "-n", "3", "--timeout", "20")
    assert counted.returncode == 0, counted.stderr
    assert counted.stdout == EXPECTED_YAML["FeederState"] * 3


def test_topic_echo_filter_and_message_info(processes, probe) -> None:
    import time

    processes.publisher(_spec("InverterTelemetry", "/test/inverter/bus3/telemetry", "TELEMETRY_QOS",
                              mode="counter", counter_field="commands_rejected", period_s=0.02), name="inv")
    processes.publisher(_spec("FeederState", "/test/grid/state", "STATE_QOS"), name="feeder_pub")
    probe.wait_for_topic("/test/inverter/bus3/telemetry")
    probe.wait_for_topic("/test/grid/state")

    filtered = processes.run_pvq("topic", "echo", "/test/inverter/bus3/telemetry", "--field", "commands_rejected",
                                 "--filter", "m % 3 == 0", "-n", "4", "--timeout", "20")
    assert filtered.returncode == 0, filtered.stderr
    counters = [int(chunk) for chunk in filtered.stdout.split("\n---\n") if chunk.strip()]
    assert len(counters) == 4 and all(c % 3 == 0 for c in counters) and counters == sorted(set(counters))

    whole = processes.run_pvq("topic", "echo", "/test/inverter/bus3/telemetry", "--once", "--timeout", "20",
                              "--filter", "m.bus == 3 and m.commands_rejected > 5")
    assert whole.returncode == 0, whole.stderr
    assert _one_message(whole.stdout)["commands_rejected"] > 5

    before_ns = time.time_ns()
    shown = processes.run_pvq("topic", "echo", "/test/grid/state", "-i", "--once", "--timeout", "20")
    assert shown.returncode == 0, shown.stderr
    info_text, message_text = shown.stdout.split("---\n", 1)
    info = yaml.safe_load(info_text)
    assert list(info) == sorted(info) and {"source_timestamp", "received_timestamp",
                                           "publication_sequence_number", "reception_sequence_number"} <= set(info)
    assert before_ns - 60 * 10**9 < info["source_timestamp"] <= info["received_timestamp"] <= time.time_ns()
    assert isinstance(info["publication_sequence_number"], int) and info["publication_sequence_number"] >= 1
    assert message_text == EXPECTED_YAML["FeederState"]

    csv_shown = processes.run_pvq("topic", "echo", "/test/grid/state", "-i", "--csv", "--once", "--timeout", "20")
    assert csv_shown.returncode == 0, csv_shown.stderr
    source, received, publication, _reception, rest = csv_shown.stdout.split(",", 4)
    assert int(source) <= int(received) and int(publication) >= 1 and rest == FEEDER_CSV


def test_a_bad_filter_is_a_one_line_cli_error(processes, probe) -> None:
    syntax = processes.run_pvq("topic", "echo", "/x", "pvq_msgs/msg/FeederState", "--filter", "m.v_pu >")
    assert syntax.returncode == 2
    assert syntax.stderr == "pvq: error: invalid --filter expression 'm.v_pu >': invalid syntax at its end\n"
    unknown = processes.run_pvq("topic", "echo", "/x", "pvq_msgs/msg/FeederState", "--filter", "m.nope > 1",
                                "--discovery-timeout", "0")
    assert unknown.returncode == 2 and len(unknown.stderr.splitlines()) == 1
    assert unknown.stderr.startswith("pvq: error: --filter expression 'm.nope > 1' failed: AttributeError:")

    processes.publisher(_spec("FeederState", "/test/grid/state", "STATE_QOS"), name="feeder_pub")
    probe.wait_for_topic("/test/grid/state")
    failing = processes.run_pvq("topic", "echo", "/test/grid/state", "--filter", "1 / (m.iterations - 4) > 0",
                                "--timeout", "20")
    assert failing.returncode == 2 and failing.stdout == ""
    assert failing.stderr == ("pvq: error: --filter expression '1 / (m.iterations - 4) > 0' failed: "
                              "ZeroDivisionError: division by zero (on a message of /test/grid/state)\n")


def test_topic_echo_of_a_best_effort_counter(processes, probe) -> None:
    processes.publisher(_spec("InverterTelemetry", "/test/inverter/bus3/telemetry", "TELEMETRY_QOS",
                              mode="counter", counter_field="commands_rejected", period_s=0.02), name="inv")
    probe.wait_for_topic("/test/inverter/bus3/telemetry")
    result = processes.run_pvq("topic", "echo", "/test/inverter/bus3/telemetry", "--field",
                               "commands_rejected", "-n", "5", "--timeout", "20")
    assert result.returncode == 0, result.stderr
    counters = [int(chunk) for chunk in result.stdout.split("\n---\n") if chunk.strip()]
    assert len(counters) == 5 and counters == sorted(counters) and len(set(counters)) == 5


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_echo_and_hz_end_cleanly_on_a_signal_even_as_background_jobs(processes, probe, wait_until,
                                                                     signum) -> None:
    processes.publisher(_spec("FeederState", "/test/grid/state", "STATE_QOS", period_s=0.02), name="pub")
    probe.wait_for_topic("/test/grid/state")
    echo = processes.pvq("topic", "echo", "/test/grid/state", "--field", "iterations", name="echo",
                         ignore_sigint=True)
    hz = processes.pvq("topic", "hz", "/test/grid/state", name="hz", ignore_sigint=True)
    wait_until(lambda: echo.stdout.count("---\n") >= 3, 30, "three echoed messages")
    wait_until(lambda: "average rate: " in hz.stdout, 30, "a rate report")
    for process in (echo, hz):
        process.signal(signum)
        assert process.wait(10) == 0, process.stderr
        assert process.stderr == ""
    assert echo.stdout.endswith("---\n") and set(echo.stdout.split("\n---\n")[:-1]) == {"4"}


def test_topic_list_and_node_list_show_the_publisher(processes, probe, wait_until) -> None:
    processes.publisher(_spec("VoltageSetpoint", "/test/substation/v_setpoint", "COMMAND_QOS",
                              node="setpoint_pub"), name="setpoint_pub")
    probe.wait_for_topic("/test/substation/v_setpoint")
    entry = "/test/substation/v_setpoint [pvq_msgs/msg/VoltageSetpoint]"

    # each run is a fresh participant: its discovery occasionally takes longer than --spin-time, so the
    # (complete, real) command is repeated until the topic shows, within a timeout
    def list_with_types():
        run = processes.run_pvq("topic", "list", "-t", "--spin-time", "1.0")
        assert run.returncode == 0, run.stderr
        return run.stdout.splitlines() if entry in run.stdout.splitlines() else None

    lines = wait_until(list_with_types, 60, "pvq topic list -t to show the publisher's topic")
    assert lines == sorted(lines)
    assert all(re.fullmatch(r"/\S+ \[[a-z_]+/msg/\w+\]", line) for line in lines), lines

    def plain_list():
        run = processes.run_pvq("topic", "list", "--spin-time", "1.0")
        return run.stdout if "/test/substation/v_setpoint" in run.stdout.splitlines() else None

    assert "[" not in wait_until(plain_list, 60, "pvq topic list to show the publisher's topic")

    def node_list():
        run = processes.run_pvq("node", "list", "--spin-time", "1.0")
        assert run.returncode == 0, run.stderr
        return run.stdout.splitlines() if "/setpoint_pub" in run.stdout.splitlines() else None

    names = wait_until(node_list, 60, "pvq node list to show /setpoint_pub")
    assert names == sorted(names)
    assert not [n for n in names if "_pvq" in n]  # neither the probe (hidden) nor the query node


def test_topic_hz_measures_the_publication_rate(processes, probe) -> None:
    processes.publisher(_spec("FeederState", "/test/grid/state", "STATE_QOS", period_s=0.05), name="pub")
    probe.wait_for_topic("/test/grid/state")
    result = processes.run_pvq("topic", "hz", "/test/grid/state", "--timeout", "3.5")
    assert result.returncode == 0, result.stderr
    rates = [float(r) for r in re.findall(r"^average rate: ([0-9.]+)$", result.stdout, flags=re.M)]
    assert rates, result.stdout
    assert 14.0 < rates[-1] < 26.0  # a 20 Hz timer
    assert re.search(r"\n\tmin: [0-9.]+s max: [0-9.]+s std dev: [0-9.]+s window: \d+\n", result.stdout)


def test_errors_are_one_line_with_the_right_exit_code(processes, probe) -> None:
    missing = processes.run_pvq("topic", "echo", "/no/such/topic", "--discovery-timeout", "1")
    assert missing.returncode == 1
    [line] = missing.stderr.strip().splitlines()
    assert line.startswith(f"pvq: error: topic /no/such/topic not found within 1 s (ROS_DOMAIN_ID="
                           f"{processes.env['ROS_DOMAIN_ID']}); `pvq topic list` shows the topics on this domain"), line

    bad_type = processes.run_pvq("topic", "echo", "/x", "pvq_msgs/msg/NoSuchType")
    assert bad_type.returncode == 2
    assert bad_type.stderr.startswith("pvq: error: message type pvq_msgs/msg/NoSuchType cannot be imported")

    bad_field = processes.run_pvq("topic", "echo", "/x", "pvq_msgs/msg/FeederState", "--field", "header.nope")
    assert bad_field.returncode == 2
    assert "invalid field 'header.nope'" in bad_field.stderr and len(bad_field.stderr.splitlines()) == 1

    silent = processes.run_pvq("topic", "echo", "/nobody", "pvq_msgs/msg/FeederState", "--timeout", "0.5",
                               "--discovery-timeout", "0")
    assert silent.returncode == 1
    assert silent.stderr.strip() == "pvq: error: no message received on /nobody within 0.5 s"

    bad_number = processes.run_pvq("topic", "echo", "/x", "--timeout", "-3")
    assert bad_number.returncode == 2 and "must be a positive number" in bad_number.stderr

    no_bag = processes.run_pvq("bag", "info", "/no/such/bag")
    assert no_bag.returncode == 2
    assert no_bag.stderr.strip() == "pvq: error: bag /no/such/bag does not exist"


@pytest.mark.parametrize("extra, durability", [
    (["--once"], "TRANSIENT_LOCAL"), (["--times", "3"], "TRANSIENT_LOCAL"), ([], "VOLATILE"),
    (["--once", "--qos-durability", "volatile"], "VOLATILE"),
    (["--once", "--qos-profile", "sensor_data"], "VOLATILE"),          # best effort: no history to ask for
    (["--once", "--qos-depth", "3"], "TRANSIENT_LOCAL")])
def test_a_counted_pub_offers_its_history_to_a_reader_that_matches_late(extra, durability):
    from pvq_nodes.cli import build_parser
    from pvq_nodes.cli.topic_cmd import pub_qos

    args = build_parser().parse_args(["topic", "pub", *extra, "/test/note", "std_msgs/msg/Float64", "{data: 1}"])
    qos = pub_qos(args, counted=args.once or args.times is not None)
    assert qos.durability.name == durability
