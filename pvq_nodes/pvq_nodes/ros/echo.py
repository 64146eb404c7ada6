"""Messages as the text ``ros2 topic echo`` prints: block YAML or comma-separated values.

The semantics of rosidl_runtime_py's ``message_to_yaml``/``message_to_csv`` and ros2topic's echo verb
(truncation, ``no_str``/``no_arr``, ``--field``, ``--filter``, ``-i``), for rclpy messages and for the
dataclass messages rosbags deserialises, so that ``pvq bag echo`` prints like ``pvq topic echo``.
The rules, and the one deviation from ros2, are in docs/bag.md.
"""

from __future__ import annotations

import array
import builtins
import math
import sys
from collections import OrderedDict
from dataclasses import dataclass, fields as dataclass_fields, is_dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy
import yaml

DEFAULT_TRUNCATE_LENGTH = 128

# rosbags' .msg primitive names -> the IDL names rosidl_parser reports (what ros2 prints in '<sequence type>')
_MSG_TO_IDL = {
    "bool": "boolean", "byte": "octet", "char": "uint8", "float32": "float", "float64": "double",
    "int8": "int8", "uint8": "uint8", "int16": "int16", "uint16": "uint16", "int32": "int32",
    "uint32": "uint32", "int64": "int64", "uint64": "uint64", "string": "string", "wstring": "wstring",
}


#: The message-info fields ``--csv --include-message-info`` prepends, in rclpy's order.
MESSAGE_INFO_FIELDS = ("source_timestamp", "received_timestamp", "publication_sequence_number",
                       "reception_sequence_number")


class FieldPathError(ValueError):
    """A ``--field`` path names a field the message does not have."""


class FilterError(ValueError):
    """A ``--filter`` expression does not compile, or failed on a message; the text names the expression."""


@dataclass(frozen=True)
class SequenceInfo:
    """What ``no_arr`` prints about a sequence field: its kind, element type name and size bound."""

    kind: str  # 'array' (fixed size), 'bounded' (sequence with a maximum) or 'sequence'
    value_type: str
    size: int = 0

    def describe(self, length: int) -> str:
        if self.kind == "array":
            return f"<array type: {self.value_type}[{self.size}]>"
        if self.kind == "bounded":
            return f"<sequence type: {self.value_type}[{self.size}], length: {length}>"
        return f"<sequence type: {self.value_type}, length: {length}>"


@dataclass(frozen=True)
class EchoOptions:
    """The formatting flags of ``ros2 topic echo``."""

    csv: bool = False
    field: tuple[str, ...] = ()
    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH
    no_arr: bool = False
    no_str: bool = False
    flow_style: bool = False
    include_message_info: bool = False


# ---- message introspection (rclpy messages and rosbags dataclasses) ---------------------------------------

def is_message(value: Any) -> bool:
    """True for an rclpy message instance or a rosbags-deserialised message."""
    if isinstance(value, type):
        return False
    return hasattr(value, "get_fields_and_field_types") or (
        is_dataclass(value) and hasattr(value, "__msgtype__"))


def _rosidl_sequence_info(slot_type: Any) -> SequenceInfo | None:
    from rosidl_parser import definition as idl

    def name_of(value_type: Any) -> str:
        if isinstance(value_type, idl.BasicType):
            return value_type.typename
        if isinstance(value_type, idl.AbstractWString):
            return "wstring"
        if isinstance(value_type, idl.AbstractString):
            return "string"
        if isinstance(value_type, idl.NamespacedType):
            return "/".join(value_type.namespaced_name())
        if isinstance(value_type, idl.NamedType):
            return value_type.name
        return "unknown"

    if isinstance(slot_type, idl.Array):
        return SequenceInfo("array", name_of(slot_type.value_type), int(slot_type.size))
    if isinstance(slot_type, idl.BoundedSequence):
        return SequenceInfo("bounded", name_of(slot_type.value_type), int(slot_type.maximum_size))
    if isinstance(slot_type, idl.UnboundedSequence):
        return SequenceInfo("sequence", name_of(slot_type.value_type))
    return None


def _rosbags_sequence_info(field_def: tuple) -> SequenceInfo | None:
    from rosbags.interfaces import Nodetype

    nodetype, args = field_def
    if nodetype not in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return None
    (sub_type, sub_args), size = args
    if sub_type == Nodetype.BASE:
        name = _MSG_TO_IDL.get(sub_args[0], sub_args[0])
    else:
        name = str(sub_args)  # 'pkg/msg/Type', as rosidl_parser's namespaced name
    if nodetype == Nodetype.ARRAY:
        return SequenceInfo("array", name, int(size))
    return SequenceInfo("bounded", name, int(size)) if size else SequenceInfo("sequence", name)


def message_fields(msg: Any, typestore: Any = None) -> list[tuple[str, Any, SequenceInfo | None]]:
    """``(name, value, sequence info or None)`` of every field of ``msg`` in ``.msg`` order."""
    if hasattr(msg, "get_fields_and_field_types"):
        names = list(msg.get_fields_and_field_types().keys())
        return [(name, getattr(msg, name, None), _rosidl_sequence_info(slot))
                for name, slot in zip(names, msg.SLOT_TYPES)]
    msgtype = getattr(msg, "__msgtype__", None)
    if typestore is not None and msgtype in getattr(typestore, "fielddefs", {}):
        return [(name, getattr(msg, name), _rosbags_sequence_info(field_def))
                for name, field_def in typestore.fielddefs[msgtype][1]]
    # Without the typestore: the dataclass fields minus rosbags' ``__msgtype__`` and the constants (ROS field
    # names are lower case, constant names upper case).
    result = []
    for f in dataclass_fields(msg):
        if f.name.startswith("__") or f.name.isupper():
            continue
        value = getattr(msg, f.name)
        info = SequenceInfo("sequence", "unknown") if isinstance(value, (list, tuple, numpy.ndarray)) else None
        result.append((f.name, value, info))
    return result


# ---- conversion -------------------------------------------------------------------------------------------

def _convert_value(value: Any, *, info: SequenceInfo | None = None, truncate_length: int | None = None,
                   no_arr: bool = False, no_str: bool = False, typestore: Any = None) -> Any:
    if isinstance(value, bytes):
        if truncate_length is not None and len(value) > truncate_length:
            return "".join(chr(c) for c in value[:truncate_length]) + "..."
        return "".join(chr(c) for c in value)
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        container = tuple if isinstance(value, tuple) else list
        if no_arr and info is not None:
            return info.describe(len(value))
        items = list(value)
        suffix: list[str] = []
        if truncate_length is not None and len(items) > truncate_length:
            items = items[:truncate_length]
            suffix = ["..."]
        return container([_convert_value(v, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str,
                                         typestore=typestore) for v in items] + suffix)
    if isinstance(value, dict):
        converted = OrderedDict() if isinstance(value, OrderedDict) else {}
        for key, item in value.items():
            converted[_convert_value(key)] = _convert_value(
                item, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str, typestore=typestore)
        return converted
    if isinstance(value, numpy.generic):
        return value.item()
    if isinstance(value, (bool, float, int)) or value is None:
        return value
    return message_to_ordereddict(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str,
                                  typestore=typestore)


def message_to_ordereddict(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                           no_str: bool = False, typestore: Any = None) -> OrderedDict:
    """``msg`` as an ``OrderedDict`` of plain Python values, in ``.msg`` field order."""
    result: OrderedDict = OrderedDict()
    for name, value, info in message_fields(msg, typestore):
        result[name] = _convert_value(value, info=info, truncate_length=truncate_length, no_arr=no_arr,
                                      no_str=no_str, typestore=typestore)
    return result


class _EchoDumper(yaml.Dumper):
    """PyYAML's default Dumper with an ``OrderedDict`` written as a plain mapping in insertion order."""


def _represent_ordereddict(dumper: yaml.Dumper, data: OrderedDict) -> yaml.nodes.MappingNode:
    items = [(dumper.represent_data(k), dumper.represent_data(v)) for k, v in data.items()]
    return yaml.nodes.MappingNode("tag:yaml.org,2002:map", items)


_EchoDumper.add_representer(OrderedDict, _represent_ordereddict)


def message_to_yaml(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False, flow_style: bool = False, typestore: Any = None) -> str:
    """``msg`` as the YAML text ``ros2 topic echo`` prints (without the ``---`` line)."""
    return yaml.dump(
        message_to_ordereddict(msg, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str,
                               typestore=typestore),
        Dumper=_EchoDumper, allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style)


def message_to_csv(msg: Any, *, truncate_length: int | None = None, no_arr: bool = False,
                   no_str: bool = False, typestore: Any = None) -> str:
    """``msg`` as one line of comma-separated values (what ``ros2 topic echo --csv`` prints)."""

    def to_string(value: Any, info: SequenceInfo | None = None) -> str:
        if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
            if no_arr and info is not None:
                return info.describe(len(value))
            parts: list[str] = []
            for index, item in enumerate(value):
                if truncate_length is not None and index >= truncate_length:
                    parts.append("...")
                    break
                parts.append(to_string(item))
            return ",".join(parts)
        if isinstance(value, (bool, bytes, float, int, str, numpy.generic)):
            if no_str and isinstance(value, str):
                value = f"<string length: <{len(value)}>>"
            elif isinstance(value, (bytes, str)) and truncate_length is not None and len(value) > truncate_length:
                value = value[:truncate_length] + (b"..." if isinstance(value, bytes) else "...")
            return str(value)
        return message_to_csv(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str,
                              typestore=typestore)

    return ",".join(to_string(value, info) for _, value, info in message_fields(msg, typestore))


# ---- the echo verb's per-message text ---------------------------------------------------------------------

def parse_field_path(text: str | None) -> tuple[str, ...]:
    """``'header.stamp'`` -> ``('header', 'stamp')``; empty parts are dropped (as ros2 does)."""
    if text is None:
        return ()
    parts = tuple(p for p in text.split(".") if p)
    if not parts:
        raise FieldPathError(f"invalid field value {text!r}")
    return parts


def select_field(msg: Any, path: Sequence[str]) -> Any:
    """The value at ``path`` inside ``msg``; raises :class:`FieldPathError` naming the path and the gap."""
    value = msg
    for depth, name in enumerate(path):
        known = [n for n, _, _ in message_fields(value)] if is_message(value) else []
        if name not in known:
            where = ".".join(path[:depth]) or "the message"
            what = type(value).__name__
            choices = f" (fields: {', '.join(known)})" if known else f" ({where} is a value of type {what}, not a message)"
            raise FieldPathError(f"invalid field '{'.'.join(path)}': {where} has no field '{name}'{choices}")
        value = getattr(value, name)
    return value


def validate_field_path(msg_class: type, path: Sequence[str]) -> None:
    """Check ``path`` against a default-constructed ``msg_class``; raises :class:`FieldPathError`."""
    if path:
        select_field(msg_class(), path)


def compile_filter(expression: str) -> Callable[[Any], bool]:
    """``--filter``: a predicate ``f(m)`` that evaluates ``expression`` with ``m`` bound to the message.

    The expression sees the Python builtins, ``math`` and ``m``. Raises :class:`FilterError` when it does not
    compile; the predicate raises :class:`FilterError` (naming the expression and the exception) when the
    evaluation fails on a message.
    """
    text = expression.strip()
    if not text:
        raise FilterError("invalid --filter expression '': give a Python expression over m, e.g. 'm.v_pu > 1.0'")
    try:
        code = compile(text, "<--filter>", "eval")
    except SyntaxError as exc:
        where = f" at column {exc.offset}" if exc.offset else " at its end"
        raise FilterError(f"invalid --filter expression {expression!r}: {exc.msg}{where}") from None
    scope = {"__builtins__": builtins, "math": math}

    def predicate(m: Any) -> bool:
        try:
            return bool(eval(code, scope, {"m": m}))  # noqa: S307 - the user's own expression, as ros2 does
        except Exception as exc:  # noqa: BLE001 - any failure of the user's expression is reported as such
            raise FilterError(f"--filter expression {expression!r} failed: {type(exc).__name__}: {exc}") from None

    return predicate


def check_filter(predicate: Callable[[Any], bool], sample: Any) -> None:
    """Evaluate ``predicate`` on a default-constructed ``sample``: a name or field that does not exist
    (NameError, AttributeError) raises :class:`FilterError` before any message arrives; failures that
    depend on the values (a division by zero, an empty sequence) are left for the real messages."""
    try:
        predicate(sample)
    except FilterError as exc:
        if ": NameError:" in str(exc) or ": AttributeError:" in str(exc):
            raise


def message_info_dict(info: Mapping[str, Any]) -> dict[str, Any]:
    """rclpy's message-info dict with the ``publisher_gid`` bytes as a hex string (readable, YAML-safe)."""
    result = dict(info)
    gid = result.get("publisher_gid")
    if isinstance(gid, Mapping):
        gid = dict(gid)
        if isinstance(gid.get("data"), (bytes, bytearray)):
            gid["data"] = bytes(gid["data"]).hex()
        result["publisher_gid"] = gid
    return result


def format_message_info(info: Mapping[str, Any]) -> str:
    """The block ``ros2 topic echo -i`` prints before a message: ``yaml.dump`` of the info, then ``---``."""
    return yaml.dump(message_info_dict(info)) + "---\n"


def format_echo(msg: Any, options: EchoOptions = EchoOptions(), typestore: Any = None,
                info: Mapping[str, Any] | None = None) -> str:
    """The exact text ``ros2 topic echo`` prints for one message, ending with a newline.

    ``info`` (rclpy's message info) is printed when ``options.include_message_info`` is set.
    """
    value = select_field(msg, options.field) if options.field else msg
    show_info = options.include_message_info and info is not None
    if not is_message(value):
        if show_info:
            return (f"---Got new message, message info:---\n{message_info_dict(info)}\n---Message data:---\n"
                    f"{value}\n---\n")
        return f"{value}\n---\n"
    if options.csv:
        text = message_to_csv(value, truncate_length=options.truncate_length, no_arr=options.no_arr,
                              no_str=options.no_str, typestore=typestore)
        if show_info:
            text = ",".join(str(info.get(name)) for name in MESSAGE_INFO_FIELDS) + "," + text
        return text + "\n"
    text = message_to_yaml(value, truncate_length=options.truncate_length, no_arr=options.no_arr,
                           no_str=options.no_str, flow_style=options.flow_style, typestore=typestore) + "---\n"
    return (format_message_info(info) + text) if show_info else text
