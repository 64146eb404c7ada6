"""Messages from YAML for `pvq topic pub` and `pvq service call` (issue 19): nested messages and arrays filled,
every wrong field named with its path and type."""

from __future__ import annotations

import pytest

from pvq_msgs.msg import FeederState, VoltageSetpoint
from pvq_msgs.srv import OperateBreaker

from pvq_nodes.cli import CliError
from pvq_nodes.cli.service_cmd import service_class
from pvq_nodes.ros.msg_fields import MessageFieldError, message_from_yaml


def test_nested_fields_arrays_and_defaults_are_filled():
    msg = message_from_yaml(VoltageSetpoint, "{v_pu: 1, sequence: 3, issue_time: {sec: 2}, auth_tag: [1, 2]}")
    assert msg.v_pu == 1.0 and isinstance(msg.v_pu, float) and msg.sequence == 3 and msg.issue_time.sec == 2
    assert list(msg.auth_tag) == [1, 2] and msg.valid_for_s == 0.0
    state = message_from_yaml(FeederState, "{bus: [1, 2], v_pu: [1, 0.99], header: {frame_id: x}}")
    assert list(state.v_pu) == [1.0, 0.99] and state.header.frame_id == "x"
    assert message_from_yaml(VoltageSetpoint, "") == VoltageSetpoint()
    request = message_from_yaml(OperateBreaker.Request, "{breaker: BRK4a, action: 1}")
    assert request.breaker == "BRK4a" and request.action == 1


@pytest.mark.parametrize("text, error", [
    ("{nope: 1}", "nope: VoltageSetpoint has no field 'nope' (fields: header, v_pu"),
    ("{sequence: -1}", "sequence: -1 does not fit uint64 (a whole number in 0..18446744073709551615)"),
    ("{v_pu: abc}", "v_pu: 'abc' does not fit double (a number)"),
    ("{auth_tag: [300]}", "auth_tag[0]: 300 does not fit uint8"),
    ("{auth_tag: 3}", "auth_tag: 3 does not fit sequence<uint8> (a list)"),
    ("{header: {frame_id: 3}}", "header.frame_id: 3 does not fit string (a string; quote it)"),
    ("{issue_time: 3}", "issue_time: expected a mapping of fields, got int 3"),
    ("[1, 2]", "VoltageSetpoint: expected a mapping of fields, got list"),
    ("{: x", "values are not YAML"),
])
def test_wrong_values_name_the_field(text, error):
    with pytest.raises(MessageFieldError) as caught:
        message_from_yaml(VoltageSetpoint, text)
    assert str(caught.value).startswith(error), str(caught.value)


def test_service_types_are_imported_or_named():
    assert service_class("pvq_msgs/srv/OperateBreaker") is OperateBreaker
    assert service_class("pvq_msgs/OperateBreaker") is OperateBreaker
    with pytest.raises(CliError, match="cannot be imported"):
        service_class("pvq_msgs/srv/Nope")
    with pytest.raises(CliError, match="expected 'package/srv/Type'"):
        service_class("pvq_msgs/msg/FeederState")
