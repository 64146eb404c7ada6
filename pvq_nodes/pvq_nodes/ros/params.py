"""Declare node parameters with a description and a range, read them back, and reject bad values.

Every pvq node declares its parameters here, so each has a ``ParameterDescriptor`` (type, description, range
for numbers) and a bad value stops the node at start-up with a
:class:`~pvq_nodes.ros.node_main.NodeConfigError` naming the node, the parameter, the rule and the value
(``inverter_bus3: error: parameter 's_rating_mva': must be > 0 and <= 1000, got -1.0``). An unset array reads as
its default. How: docs/msgpath.md ("Node parameters").
"""

from __future__ import annotations

import json
import math
from typing import Any, Callable, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterUninitializedException)
from rclpy.node import Node
from rclpy.parameter import Parameter

from pvq_nodes.core.estimation import EstimationSpec
from pvq_nodes.core.profiles import Profile

from .node_main import NodeConfigError

__all__ = [
    "profile_from_params",
    "config_error",
    "declare_bool",
    "declare_bool_array",
    "declare_double",
    "declare_double_array",
    "declare_int",
    "declare_int_array",
    "declare_string",
    "declare_string_array",
    "require_same_length",
]

_INT64_MAX = 2 ** 63 - 1


def config_error(node: Node, name: str, detail: str) -> NodeConfigError:
    """A :class:`NodeConfigError` about parameter ``name`` of ``node`` (tagged with the node's name)."""
    return NodeConfigError(f"parameter {name!r}: {detail}", node_name=node.get_name())


# ----- rules ------------------------------------------------------------------------------------------
def _range_text(min_value: float | None, max_value: float | None, min_exclusive: bool,
                max_exclusive: bool) -> str:
    parts = []
    if min_value is not None:
        parts.append(f"{'>' if min_exclusive else '>='} {min_value:g}")
    if max_value is not None:
        parts.append(f"{'<' if max_exclusive else '<='} {max_value:g}")
    return " and ".join(parts)


def _check_range(node: Node, name: str, value: float, min_value: float | None, max_value: float | None,
                 min_exclusive: bool, max_exclusive: bool, what: str = "") -> None:
    where = f"{what} " if what else ""
    if isinstance(value, float) and not math.isfinite(value):
        raise config_error(node, name, f"{where}must be a finite number, got {value}")
    low_bad = min_value is not None and (value <= min_value if min_exclusive else value < min_value)
    high_bad = max_value is not None and (value >= max_value if max_exclusive else value > max_value)
    if low_bad or high_bad:
        rule = _range_text(min_value, max_value, min_exclusive, max_exclusive)
        raise config_error(node, name, f"{where}must be {rule}, got {value!r}")


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a double"
    if isinstance(value, str):
        return "a string"
    return f"a {type(value).__name__}"


def _as_float(node: Node, name: str, value: Any, what: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        where = f"{what} " if what else ""
        raise config_error(node, name, f"{where}must be a number, got {_type_name(value)} {value!r}")
    return float(value)


def _as_int(node: Node, name: str, value: Any, what: str = "") -> int:
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        where = f"{what} " if what else ""
        raise config_error(node, name, f"{where}must be an integer, got {_type_name(value)} {value!r}")
    return int(value)


# ----- the declaration ------------------------------------------------------------------------------
def _declare(node: Node, name: str, default: Any, kind: Parameter.Type, descriptor: ParameterDescriptor,
             check: Callable[[Any], Any]) -> Any:
    """Declare loosely, check with ``check`` (returns the value to keep), then apply the strict descriptor.

    :param default: value when the params file does not set the parameter (for arrays: a list).
    :param kind: the parameter's final type.
    """
    loose = ParameterDescriptor(description=descriptor.description, dynamic_typing=True)
    try:
        parameter = node.declare_parameter(name, default, loose)
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise config_error(node, name, str(exc)) from None
    try:
        raw = parameter.value
    except ParameterUninitializedException:
        raw = default
    if raw is None:
        raw = default
    if not isinstance(raw, (str, bytes)) and hasattr(raw, "__len__") and not isinstance(raw, list):
        raw = list(raw)                       # array.array from rclpy
    value = check(raw)
    descriptor.type = int(kind)
    descriptor.dynamic_typing = False
    try:
        node.set_descriptor(name, descriptor, alternative_value=Parameter(name, kind, value).get_parameter_value())
    except InvalidParameterValueException as exc:      # a rule here missed something rclpy enforces
        raise config_error(node, name, str(exc)) from None
    return value


def _number_descriptor(description: str, integer: bool, min_value: float | None,
                       max_value: float | None) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description)
    if min_value is None and max_value is None:
        return descriptor
    if integer:
        low = int(min_value) if min_value is not None else -_INT64_MAX
        high = int(max_value) if max_value is not None else _INT64_MAX
        descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=0)]
    else:
        low_f = float(min_value) if min_value is not None else -math.inf
        high_f = float(max_value) if max_value is not None else math.inf
        descriptor.floating_point_range = [FloatingPointRange(from_value=low_f, to_value=high_f, step=0.0)]
    return descriptor


def declare_double(node: Node, name: str, default: float, description: str, *,
                   min_value: float | None = None, max_value: float | None = None,
                   min_exclusive: bool = False, max_exclusive: bool = False,
                   allow_nan: bool = False) -> float:
    """Declare a double parameter with a range and return its value (an integer in the file is accepted).

    :param default: value when the params file does not set it.
    :param min_value: lower bound (inclusive unless ``min_exclusive``), written into the descriptor's range.
    :param max_value: upper bound (inclusive unless ``max_exclusive``).
    :param allow_nan: accept NaN (used as "not given: take it from the case file"); the descriptor then
        states the range in ``additional_constraints`` instead, as rclpy's range check refuses NaN.
    :raises NodeConfigError: not a number, out of range, or not finite.
    """
    if allow_nan:
        descriptor = ParameterDescriptor(description=description)
        rule = _range_text(min_value, max_value, min_exclusive, max_exclusive)
        descriptor.additional_constraints = f"NaN or {rule}" if rule else "any number or NaN"
    else:
        descriptor = _number_descriptor(description, False, min_value, max_value)

    def check(raw: Any) -> float:
        value = _as_float(node, name, raw)
        if not (allow_nan and math.isnan(value)):
            _check_range(node, name, value, min_value, max_value, min_exclusive, max_exclusive)
        return value

    return float(_declare(node, name, float(default), Parameter.Type.DOUBLE, descriptor, check))


def declare_int(node: Node, name: str, default: int, description: str, *,
                min_value: int | None = None, max_value: int | None = None) -> int:
    """Declare an integer parameter with a range and return its value.

    :raises NodeConfigError: not an integer, or out of range.
    """
    descriptor = _number_descriptor(description, True, min_value, max_value)

    def check(raw: Any) -> int:
        value = _as_int(node, name, raw)
        _check_range(node, name, value, min_value, max_value, False, False)
        return value

    return int(_declare(node, name, int(default), Parameter.Type.INTEGER, descriptor, check))


def declare_bool(node: Node, name: str, default: bool, description: str) -> bool:
    """Declare a boolean parameter and return its value.

    :raises NodeConfigError: not a boolean.
    """
    def check(raw: Any) -> bool:
        if not isinstance(raw, bool):
            raise config_error(node, name, f"must be true or false, got {_type_name(raw)} {raw!r}")
        return raw

    return bool(_declare(node, name, bool(default), Parameter.Type.BOOL,
                         ParameterDescriptor(description=description), check))


def declare_string(node: Node, name: str, default: str, description: str, *,
                   choices: Sequence[str] | None = None, allow_empty: bool = True) -> str:
    """Declare a string parameter and return its value.

    :param choices: the accepted values (written into the descriptor's ``additional_constraints``).
    :raises NodeConfigError: not a string, a value outside ``choices``, or empty when ``allow_empty`` is false.
    """
    descriptor = ParameterDescriptor(description=description)
    if choices:
        descriptor.additional_constraints = "one of: " + ", ".join(choices)

    def check(raw: Any) -> str:
        if not isinstance(raw, str):
            raise config_error(node, name, f"must be a string, got {_type_name(raw)} {raw!r}")
        if choices and raw not in choices:
            raise config_error(node, name, f"must be one of {list(choices)}, got {raw!r}")
        if not allow_empty and not raw:
            raise config_error(node, name, "must be set (got an empty string)")
        return raw

    return str(_declare(node, name, str(default), Parameter.Type.STRING, descriptor, check))


def _array_descriptor(description: str, constraints: str) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description)
    if constraints:
        descriptor.additional_constraints = constraints
    return descriptor


def _as_list(node: Node, name: str, raw: Any) -> list[Any]:
    if not isinstance(raw, list):
        raise config_error(node, name, f"must be a list, got {_type_name(raw)} {raw!r}")
    return raw


def declare_double_array(node: Node, name: str, description: str, *, default: Sequence[float] = (),
                         min_value: float | None = None, max_value: float | None = None,
                         min_exclusive: bool = False, max_exclusive: bool = False) -> list[float]:
    """Declare a double[] parameter; every element is checked against the range (integers accepted).

    :raises NodeConfigError: not a list of numbers, or an element out of range / not finite (with its index).
    """
    rule = _range_text(min_value, max_value, min_exclusive, max_exclusive)

    def check(raw: Any) -> list[float]:
        values = [_as_float(node, name, v, f"element [{k}]") for k, v in enumerate(_as_list(node, name, raw))]
        for k, value in enumerate(values):
            _check_range(node, name, value, min_value, max_value, min_exclusive, max_exclusive,
                         what=f"element [{k}]")
        return values

    descriptor = _array_descriptor(description, f"each element {rule}" if rule else "")
    return list(_declare(node, name, [float(v) for v in default], Parameter.Type.DOUBLE_ARRAY, descriptor, check))


def declare_int_array(node: Node, name: str, description: str, *, default: Sequence[int] = (),
                      min_value: int | None = None, max_value: int | None = None,
                      unique: bool = False) -> list[int]:
    """Declare an integer[] parameter; every element is checked against the range.

    :param unique: refuse repeated elements.
    :raises NodeConfigError: not a list of integers, an element out of range, or a repeat.
    """
    rule = _range_text(min_value, max_value, False, False)

    def check(raw: Any) -> list[int]:
        values = [_as_int(node, name, v, f"element [{k}]") for k, v in enumerate(_as_list(node, name, raw))]
        seen: set[int] = set()
        for k, value in enumerate(values):
            _check_range(node, name, value, min_value, max_value, False, False, what=f"element [{k}]")
            if unique and value in seen:
                raise config_error(node, name, f"element [{k}] repeats {value}")
            seen.add(value)
        return values

    parts = (f"each element {rule}" if rule else "", "no repeats" if unique else "")
    constraints = ", ".join(part for part in parts if part)
    descriptor = _array_descriptor(description, constraints)
    return list(_declare(node, name, [int(v) for v in default], Parameter.Type.INTEGER_ARRAY, descriptor, check))


def declare_string_array(node: Node, name: str, description: str, *,
                         default: Sequence[str] = ()) -> list[str]:
    """Declare a string[] parameter.

    :raises NodeConfigError: not a list of strings.
    """
    def check(raw: Any) -> list[str]:
        values = _as_list(node, name, raw)
        for k, value in enumerate(values):
            if not isinstance(value, str):
                raise config_error(node, name,
                                   f"element [{k}] must be a string, got {_type_name(value)} {value!r}")
        return list(values)

    return list(_declare(node, name, [str(v) for v in default], Parameter.Type.STRING_ARRAY,
                         ParameterDescriptor(description=description), check))


def declare_bool_array(node: Node, name: str, description: str, *,
                       default: Sequence[bool] = ()) -> list[bool]:
    """Declare a bool[] parameter.

    :raises NodeConfigError: not a list of booleans.
    """
    def check(raw: Any) -> list[bool]:
        values = _as_list(node, name, raw)
        for k, value in enumerate(values):
            if not isinstance(value, bool):
                raise config_error(node, name, f"element [{k}] must be true or false, got {value!r}")
        return list(values)

    return list(_declare(node, name, [bool(v) for v in default], Parameter.Type.BOOL_ARRAY,
                         ParameterDescriptor(description=description), check))


def require_same_length(node: Node, reference: str, lengths: dict[str, int]) -> None:
    """Check that array parameters that go together have the length of ``reference``.

    :param reference: the parameter whose length the others must match (a key of ``lengths``).
    :param lengths: parameter name -> length.
    :raises NodeConfigError: naming the first parameter whose length differs.
    """
    expected = lengths[reference]
    for name, length in lengths.items():
        if length != expected:
            raise config_error(node, name, f"has {length} element(s) but {reference!r} has {expected}; "
                                           f"they must have the same length")


def profile_from_params(node: Node, name_t: str, t_s: list[float], name_v: str, values: list[float]) -> Profile:
    """A profile from a ``*_t_s`` / value parameter pair; one value and at most one time = a constant."""
    if len(values) == 1 and len(t_s) <= 1:
        return Profile.constant(values[0])
    if not values:
        raise config_error(node, name_v, "needs at least one value")
    require_same_length(node, name_v, {name_v: len(values), name_t: len(t_s)})
    try:
        return Profile(tuple(t_s), tuple(values))
    except ValueError as exc:
        raise config_error(node, name_t, str(exc)) from None


def declare_measurement_noise(node: Node) -> EstimationSpec | None:
    """The ``measurement_noise`` parameter of a meter or plant: the JSON of the scenario's
    :class:`~pvq_nodes.core.estimation.EstimationSpec` when it draws its own measurement error
    (``estimation.noise_at: devices``), else '' (exact telemetry). Returns the spec or None.

    :raises NodeConfigError: not a valid spec."""
    text = declare_string(node, "measurement_noise", "", "JSON of the estimation spec whose sigmas this device's "
                          "telemetry errors are drawn with ('' = exact telemetry)")
    if not text.strip():
        return None
    try:
        return EstimationSpec.from_dict(json.loads(text))
    except (ValueError, TypeError) as exc:
        raise config_error(node, "measurement_noise", f"is not a valid estimation spec: {exc}") from None


def declare_meter_allowance(node: Node, metered: Sequence[int]) -> dict[int, float]:
    """``meter_allowance_bus`` / ``meter_allowance_s`` of the dispatcher or the estimator: the meters that report
    less often than the base telemetry period, each with how much longer (sim s) its sample stays fresh and its
    silence is not a loss (its period less the base one). Returns ``{bus: s}``.

    :raises NodeConfigError: arrays of different lengths, or a bus that is not one of ``metered``."""
    buses = declare_int_array(node, "meter_allowance_bus", "meters reporting slower than the base period",
                              min_value=1, unique=True)
    extra_s = declare_double_array(node, "meter_allowance_s", "per meter_allowance_bus: its report period less "
                                   "the base telemetry period, sim s", min_value=0.0, max_value=86400.0)
    require_same_length(node, "meter_allowance_bus",
                        {"meter_allowance_bus": len(buses), "meter_allowance_s": len(extra_s)})
    for k, bus in enumerate(buses):
        if bus not in metered:
            raise config_error(node, "meter_allowance_bus", f"element [{k}] = {bus} is not a metered load "
                                                            f"({list(metered)})")
    return dict(zip(buses, extra_s))
