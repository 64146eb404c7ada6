"""A ROS message from YAML, as ``ros2 topic pub`` and ``ros2 service call`` take it: ``{field: value, ...}``.

:func:`message_from_yaml` parses the text (YAML; ``""`` or ``{}`` = every field at its default) and fills a new
message of the class, nested messages from nested mappings, arrays from lists; a field the type does not have,
or a value of the wrong kind, is a :class:`MessageFieldError` that names the field path and the type.
"""

from __future__ import annotations

from typing import Any, Mapping

import yaml

__all__ = ["MessageFieldError", "fill_message", "message_from_yaml"]


class MessageFieldError(ValueError):
    """Values that do not fit the message (the message names the field and what it takes)."""


def _is_message(value: Any) -> bool:
    return hasattr(type(value), "get_fields_and_field_types")


_INT_BITS = {"int8": (True, 8), "uint8": (False, 8), "byte": (False, 8), "char": (False, 8),
             "int16": (True, 16), "uint16": (False, 16), "int32": (True, 32), "uint32": (False, 32),
             "int64": (True, 64), "uint64": (False, 64), "octet": (False, 8)}
_FLOATS = ("float", "double", "float32", "float64")


def _element_type(field_type: str) -> str | None:
    """``double`` of ``sequence<double>``, ``sequence<double, 3>``, ``double[3]``; None for a scalar."""
    if field_type.startswith("sequence<"):
        return field_type[len("sequence<"):].split(",", 1)[0].rstrip(">").strip()
    if field_type.endswith("]") and "[" in field_type:
        return field_type.split("[", 1)[0]
    return None


def _scalar(path: str, field_type: str, value: Any) -> Any:
    base = field_type.split("<", 1)[0] if field_type.startswith("string<") else field_type
    if base in _INT_BITS:
        signed, bits = _INT_BITS[base]
        low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise MessageFieldError(f"{path}: {value!r} does not fit {field_type} (a whole number in {low}..{high})")
        return value
    if base in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageFieldError(f"{path}: {value!r} does not fit {field_type} (a number)")
        return float(value)
    if base == "boolean":
        if not isinstance(value, bool):
            raise MessageFieldError(f"{path}: {value!r} does not fit boolean (true or false)")
        return value
    if base in ("string", "wstring"):
        if not isinstance(value, str):
            raise MessageFieldError(f"{path}: {value!r} does not fit {field_type} (a string; quote it)")
        return value
    return value


def _checked(path: str, field_type: str, value: Any) -> Any:
    """``value`` as the field takes it (floats for float fields), or a :class:`MessageFieldError`."""
    element = _element_type(field_type)
    if element is None:
        return _scalar(path, field_type, value)
    if not isinstance(value, list):
        raise MessageFieldError(f"{path}: {value!r} does not fit {field_type} (a list)")
    return [_scalar(f"{path}[{k}]", element, v) for k, v in enumerate(value)]


def fill_message(msg: Any, values: Mapping[str, Any], where: str = "") -> Any:
    """Set ``msg``'s fields from ``values`` (recursively for nested messages); returns ``msg``.

    :raises MessageFieldError: an unknown field, or a value the field does not take."""
    if not isinstance(values, Mapping):
        raise MessageFieldError(f"{where or type(msg).__name__}: expected a mapping of fields, got "
                                f"{type(values).__name__} {values!r}")
    types = msg.get_fields_and_field_types()
    for name, value in values.items():
        path = f"{where}.{name}" if where else str(name)
        if name not in types:
            raise MessageFieldError(f"{path}: {type(msg).__name__} has no field {name!r} (fields: "
                                    f"{', '.join(types) or 'none'})")
        current = getattr(msg, name)
        if _is_message(current):
            fill_message(current, value, path)
            continue
        if "/" in types[name]:               # a sequence or array of messages
            raise MessageFieldError(f"{path}: arrays of messages ({types[name]}) cannot be given here")
        value = _checked(path, types[name], value)
        try:
            setattr(msg, name, value)
        except (AssertionError, TypeError, ValueError) as exc:
            detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise MessageFieldError(f"{path}: {value!r} does not fit {types[name]} ({detail})") from None
    return msg


def message_from_yaml(msg_class: type, text: str) -> Any:
    """A new ``msg_class`` filled from the YAML ``text``.

    :raises MessageFieldError: text that is not YAML, not a mapping, or does not fit the type."""
    try:
        values = yaml.safe_load(text) if text.strip() else {}
    except yaml.YAMLError as exc:
        raise MessageFieldError(f"values are not YAML: {str(exc).splitlines()[0]}") from None
    return fill_message(msg_class(), values if values is not None else {})
