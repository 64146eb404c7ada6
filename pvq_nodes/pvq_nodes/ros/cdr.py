"""A CDR codec for pvq's flat ROS messages, compiled once per type from its field list.

A :class:`MessageCodec` reads and writes plain little-endian CDR (XCDR1, what rmw_fastrtps sends) with a few
``struct`` calls, for subscriptions taken raw and messages published raw: the bytes are those rclpy would send.
Decoded messages are :class:`Record` objects with the message's attributes. A type with a field kind it does
not compile (wide strings, fixed-size arrays, bounded types) raises :class:`CdrUnsupported` when the codec is
built, so the caller keeps rclpy's conversion. Imports no rclpy. Wire format: docs/msgpath.md ("CDR codec").
"""

from __future__ import annotations

import array
import importlib
import keyword
import re
import struct
from typing import Any, Callable

__all__ = ["CdrError", "CdrUnsupported", "MessageCodec", "Record", "codec_for"]

#: Encapsulation header of plain CDR, little endian (what rmw_fastrtps writes for ROS 2 messages).
CDR_LE_HEADER = b"\x00\x01\x00\x00"

#: rosidl's name of each primitive -> (struct code, size in bytes, array.array typecode or None for a list)
_PRIMITIVES: dict[str, tuple[str, int, str | None]] = {
    "boolean": ("?", 1, None),
    "octet": ("B", 1, "B"),
    "char": ("B", 1, "B"),
    "uint8": ("B", 1, "B"),
    "int8": ("b", 1, "b"),
    "uint16": ("H", 2, "H"),
    "int16": ("h", 2, "h"),
    "uint32": ("I", 4, "I"),
    "int32": ("i", 4, "i"),
    "uint64": ("Q", 8, "Q"),
    "int64": ("q", 8, "q"),
    "float": ("f", 4, "f"),
    "double": ("d", 8, "d"),
}

_SEQUENCE = re.compile(r"sequence<([^,>]+)>")
_NESTED = re.compile(r"([A-Za-z_]\w*)/([A-Za-z_]\w*)")


class CdrError(ValueError):
    """Bytes that are not a plain-CDR message of the codec's type, or a field value that cannot be encoded;
    the message names the type and the field."""


class CdrUnsupported(TypeError):
    """A message type with a field kind this codec does not compile (see the module docstring)."""


class Record:
    """A decoded message: the fields of one type as slots (see :func:`_record_class`)."""

    __slots__ = ()
    _fields: tuple[str, ...] = ()

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(getattr(self, name) == getattr(other, name) for name in self._fields)

    __hash__ = None  # type: ignore[assignment]   (mutable, like a message)

    def __repr__(self) -> str:
        inner = ", ".join(f"{name}={getattr(self, name)!r}" for name in self._fields)
        return f"{type(self).__name__}({inner})"


def _record_class(type_name: str, fields: tuple[str, ...]) -> type[Record]:
    """A :class:`Record` subclass with slots ``fields`` and ``__init__(*fields)``."""
    for name in fields:
        if not name.isidentifier() or keyword.iskeyword(name):
            raise CdrUnsupported(f"{type_name}: field name {name!r} is not an identifier")
    body = "".join(f"    self.{name} = {name}\n" for name in fields) or "    pass\n"
    namespace: dict[str, Any] = {}
    exec(f"def __init__(self, {', '.join(fields)}):\n{body}", namespace)  # noqa: S102 (names checked above)
    return type(type_name.replace("/", "_") + "_record", (Record,),
                {"__slots__": fields, "_fields": fields, "__init__": namespace["__init__"]})


# A compiled type is a list of *segments*, in wire order, over the type's leaves flattened (nested messages in
# place). Each segment reads or writes values of a flat list:
#   ("run", codes, sizes, n)       consecutive primitives; one struct per start offset modulo 8
#   ("string", None, None, 1)      one string
#   ("seq", code, size, typecode)  one sequence of a primitive (typecode None: a list, e.g. of bool)
#   ("seqstr", None, None, 1)      one sequence of strings


class _Run:
    """Consecutive primitive fields: a ``struct.Struct`` (with the alignment padding) per start residue."""

    def __init__(self, codes: list[str], sizes: list[int]) -> None:
        self.count = len(codes)
        self.structs: list[struct.Struct] = []
        for residue in range(8):
            fmt, pos = "<", residue
            for code, size in zip(codes, sizes):
                pad = -pos % size
                fmt += "x" * pad + code
                pos += pad + size
            self.structs.append(struct.Struct(fmt))


def _align(pos: int, size: int) -> int:
    return pos + (-pos % size)


class MessageCodec:
    """Encode and decode one message type (a rosidl-generated class, or anything with its class methods).

    :raises CdrUnsupported: the type has a field kind outside the compiled ones.
    """

    def __init__(self, msg_type: Any) -> None:
        self.msg_type = msg_type
        self.type_name = f"{msg_type.__module__.split('.')[0]}/{msg_type.__name__}"
        self._leaves: list[str] = []          # dotted path of every leaf, in wire order
        self._kinds: list[tuple[Any, ...]] = []
        codes: list[str] = []
        sizes: list[int] = []
        self._segments: list[tuple[str, Any]] = []

        def flush() -> None:
            if codes:
                self._segments.append(("run", _Run(codes[:], sizes[:])))
                codes.clear()
                sizes.clear()

        def walk(cls: Any, prefix: str, depth: int) -> str:
            """Add the leaves of ``cls`` under ``prefix``; return the expression building its record."""
            if depth > 8:
                raise CdrUnsupported(f"{self.type_name}: messages nested more than 8 deep")
            try:
                fields = dict(cls.get_fields_and_field_types())
            except AttributeError:
                raise CdrUnsupported(f"{self.type_name}: {cls!r} is not a ROS message class") from None
            parts = []
            for name, kind in fields.items():
                path = f"{prefix}{name}"
                if kind in _PRIMITIVES:
                    code, size, _ = _PRIMITIVES[kind]
                    codes.append(code)
                    sizes.append(size)
                    parts.append(self._leaf(path, ("prim", kind)))
                elif kind == "string":
                    flush()
                    self._segments.append(("string", path))
                    parts.append(self._leaf(path, ("string",)))
                elif (seq := _SEQUENCE.fullmatch(kind)) is not None:
                    flush()
                    element = seq.group(1)
                    if element == "string":
                        self._segments.append(("seqstr", path))
                    elif element in _PRIMITIVES:
                        self._segments.append(("seq", (element, *_PRIMITIVES[element])))
                    else:
                        raise CdrUnsupported(f"{self.type_name}.{path}: sequence of {element}")
                    parts.append(self._leaf(path, ("seq", element)))
                elif (nested := _NESTED.fullmatch(kind)) is not None:
                    package, type_name = nested.groups()
                    try:
                        inner = getattr(importlib.import_module(f"{package}.msg"), type_name)
                    except (ImportError, AttributeError):
                        raise CdrUnsupported(f"{self.type_name}.{path}: cannot import {kind}") from None
                    parts.append(walk(inner, path + ".", depth + 1))
                else:
                    raise CdrUnsupported(f"{self.type_name}.{path}: field type {kind!r}")
            record = self._records.setdefault(cls, _record_class(f"{cls.__module__.split('.')[0]}/{cls.__name__}",
                                                                 tuple(fields)))
            key = f"_R{id(record)}"
            self._namespace[key] = record
            return f"{key}({', '.join(parts)})"

        self._records: dict[Any, type[Record]] = {}
        self._namespace: dict[str, Any] = {}
        build = walk(msg_type, "", 0)
        flush()
        self.record_type = self._records[msg_type]
        # build(values) -> record, and values(message) -> the leaves in wire order, compiled once
        exec(f"def build(v):\n    return {build}\n", self._namespace)  # noqa: S102 (identifiers checked)
        getters = ", ".join(f"m.{path}" for path in self._leaves)
        exec(f"def values(m):\n    return ({getters}{',' if len(self._leaves) == 1 else ''})\n",  # noqa: S102
             self._namespace)
        self._build: Callable[[list[Any]], Record] = self._namespace["build"]
        self._values: Callable[[Any], tuple[Any, ...]] = self._namespace["values"]

    def _leaf(self, path: str, kind: tuple[Any, ...]) -> str:
        self._leaves.append(path)
        self._kinds.append(kind)
        return f"v[{len(self._leaves) - 1}]"

    # ----- decoding ----------------------------------------------------------------------------------
    def decode(self, data: bytes) -> Record:
        """The message in ``data`` (serialized CDR as taken from DDS) as a :class:`Record`.

        :raises CdrError: not plain little-endian CDR, or shorter than its fields say.
        """
        if data[:4] != CDR_LE_HEADER:
            raise CdrError(f"{self.type_name}: encapsulation {bytes(data[:4]).hex()!r} is not plain little-endian "
                           f"CDR ({CDR_LE_HEADER.hex()})")
        view = memoryview(data)[4:]
        values: list[Any] = []
        pos = 0
        try:
            for kind, info in self._segments:
                if kind == "run":
                    unpacker = info.structs[pos & 7]
                    values.extend(unpacker.unpack_from(view, pos))
                    pos += unpacker.size
                elif kind == "string":
                    text, pos = self._read_string(view, pos)
                    values.append(text)
                elif kind == "seq":
                    _, code, size, typecode = info
                    pos = _align(pos, 4)
                    (count,) = struct.unpack_from("<I", view, pos)
                    pos = _align(pos + 4, size) if count else pos + 4
                    end = pos + count * size
                    if end > len(view):
                        raise struct.error("sequence beyond the end")
                    if typecode is None:
                        values.append(list(struct.unpack_from(f"<{count}{code}", view, pos)))
                    else:
                        values.append(array.array(typecode, view[pos:end].tobytes()))
                    pos = end
                else:  # seqstr
                    pos = _align(pos, 4)
                    (count,) = struct.unpack_from("<I", view, pos)
                    pos += 4
                    if count > len(view):
                        raise struct.error("sequence count beyond the end")
                    texts = []
                    for _ in range(count):
                        text, pos = self._read_string(view, pos)
                        texts.append(text)
                    values.append(texts)
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            raise CdrError(f"{self.type_name}: {len(data)} bytes do not hold the message "
                           f"(field {self._leaves[len(values)] if len(values) < len(self._leaves) else '?'}: "
                           f"{exc})") from None
        return self._build(values)

    @staticmethod
    def _read_string(view: memoryview, pos: int) -> tuple[str, int]:
        pos = _align(pos, 4)
        (length,) = struct.unpack_from("<I", view, pos)
        start = pos + 4
        end = start + length
        if length == 0 or end > len(view) or view[end - 1] != 0:
            raise ValueError(f"string of length {length} without its terminating NUL")
        return view[start:end - 1].tobytes().decode("utf-8"), end

    # ----- encoding ----------------------------------------------------------------------------------
    def new(self) -> Record:
        """A record of this type with every field at its default (0, False, '', empty sequences)."""
        defaults: list[Any] = []
        for kind in self._kinds:
            if kind[0] == "prim":
                defaults.append(False if kind[1] == "boolean" else 0.0 if kind[1] in ("float", "double") else 0)
            elif kind[0] == "string":
                defaults.append("")
            else:
                element = kind[1]
                typecode = _PRIMITIVES[element][2] if element in _PRIMITIVES else None
                defaults.append(array.array(typecode) if typecode else [])
        return self._build(defaults)

    def encode(self, msg: Any) -> bytes:
        """``msg`` (a :class:`Record` of this type or a message with its attributes) as serialized CDR.

        :raises CdrError: a field value that does not fit its type, naming the field.
        """
        try:
            values = self._values(msg)
        except AttributeError as exc:
            raise CdrError(f"{self.type_name}: {type(msg).__name__} lacks a field ({exc})") from None
        out = bytearray(CDR_LE_HEADER)
        index = 0
        try:
            for kind, info in self._segments:
                pos = len(out) - 4
                if kind == "run":
                    out += info.structs[pos & 7].pack(*values[index:index + info.count])
                    index += info.count
                    continue
                value = values[index]
                if kind == "string":
                    self._write_string(out, value)
                elif kind == "seq":
                    _, code, size, _ = info
                    out += bytes(-pos % 4)
                    items = value.tobytes() if isinstance(value, array.array) and value.itemsize == size \
                        else bytes(value) if code == "B" and isinstance(value, (bytes, bytearray, memoryview)) \
                        else struct.pack(f"<{len(value)}{code}", *value)
                    count = len(items) // size
                    out += struct.pack("<I", count)
                    if count:
                        out += bytes(-(len(out) - 4) % size)
                        out += items
                else:  # seqstr
                    out += bytes(-pos % 4)
                    out += struct.pack("<I", len(value))
                    for text in value:
                        self._write_string(out, text)
                index += 1
        except (struct.error, TypeError, ValueError, OverflowError, UnicodeEncodeError):
            raise CdrError(self._bad_field(values)) from None
        return bytes(out)

    @staticmethod
    def _write_string(out: bytearray, text: Any) -> None:
        if not isinstance(text, str):
            raise TypeError("not a str")
        raw = text.encode("utf-8")
        if b"\x00" in raw:
            raise ValueError("NUL inside a string")
        out += bytes(-(len(out) - 4) % 4)
        out += struct.pack("<I", len(raw) + 1)
        out += raw
        out += b"\x00"

    def _bad_field(self, values: tuple[Any, ...]) -> str:
        """The first field whose value does not encode, for :class:`CdrError`."""
        for path, kind, value in zip(self._leaves, self._kinds, values):
            try:
                if kind[0] == "prim":
                    struct.pack("<" + _PRIMITIVES[kind[1]][0], value)
                elif kind[0] == "string":
                    self._write_string(bytearray(4), value)
                elif kind[1] == "string":
                    for text in value:
                        self._write_string(bytearray(4), text)
                else:
                    code = _PRIMITIVES[kind[1]][0]
                    if not isinstance(value, (array.array, bytes, bytearray, memoryview)) or code != "B":
                        struct.pack(f"<{len(value)}{code}", *value)
            except (struct.error, TypeError, ValueError, OverflowError, UnicodeEncodeError) as exc:
                return f"{self.type_name}.{path}: {value!r} does not encode as {kind[-1]} ({exc})"
        return f"{self.type_name}: a field value does not encode"


_CODECS: dict[Any, MessageCodec | None] = {}


def codec_for(msg_type: Any) -> MessageCodec | None:
    """The (cached) codec of ``msg_type``, or None when the type is not supported (:class:`CdrUnsupported`)."""
    if msg_type not in _CODECS:
        try:
            _CODECS[msg_type] = MessageCodec(msg_type)
        except CdrUnsupported:
            _CODECS[msg_type] = None
    return _CODECS[msg_type]
