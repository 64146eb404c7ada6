"""Message definitions for bags: a ROS 2 Kilted typestore that knows pvq_msgs, and one built from a bag.

Definitions come from the ``.msg`` files installed under ``<ament prefix>/share/<pkg>/msg/`` (found through
``AMENT_PREFIX_PATH``), for pvq_msgs with the source tree's ``msgs_schemas`` as fall-back, so that the store's
``hash_rihs01`` equals the type hash rclpy advertises. :func:`embedded_typestore` uses the definitions a bag embeds.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Iterator, Sequence

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from .errors import BagFormatError, UnknownMessageTypeError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.typesys.store import Typestore

    from .mcap_scan import McapChannel

PVQ_MSGS_PACKAGE = "pvq_msgs"
SOURCE_MSGS_DIR = Path(__file__).resolve().parents[4] / "msgs_schemas" / PVQ_MSGS_PACKAGE / "msg"


def _ament_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    try:  # ament_index_python looks at the same variable; kept as a second opinion when it is installed
        from ament_index_python.packages import get_packages_with_prefixes
        prefixes += [Path(p) for p in get_packages_with_prefixes().values()]
    except Exception:  # noqa: BLE001 - not installed or broken index: the variable is enough
        pass
    unique: list[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


def split_type_name(msgtype: str) -> tuple[str, str, str]:
    """``'pkg/msg/Type'`` -> ``('pkg', 'msg', 'Type')``; raises :class:`UnknownMessageTypeError` otherwise."""
    parts = msgtype.split("/")
    if len(parts) == 2:  # 'pkg/Type' as ros2 accepts it
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise UnknownMessageTypeError(f"invalid message type {msgtype!r}: expected 'package/msg/Type'")
    return parts[0], parts[1], parts[2]


def find_msg_file(msgtype: str) -> Path | None:
    """The installed ``.msg`` file of ``msgtype`` (``<prefix>/share/<pkg>/msg/<Type>.msg``), else None.

    For ``pvq_msgs`` the source tree's ``msgs_schemas/pvq_msgs/msg`` is tried when no installed copy exists.
    """
    package, kind, name = split_type_name(msgtype)
    for prefix in _ament_prefixes():
        candidate = prefix / "share" / package / kind / f"{name}.{kind}"
        if candidate.is_file():
            return candidate
    if package == PVQ_MSGS_PACKAGE and kind == "msg":
        candidate = SOURCE_MSGS_DIR / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def pvq_msg_dir() -> Path:
    """The folder the pvq_msgs ``.msg`` files are read from (installed share dir, else the source tree)."""
    found = find_msg_file(f"{PVQ_MSGS_PACKAGE}/msg/FeederState")
    if found is None:
        raise UnknownMessageTypeError(
            f"no pvq_msgs .msg files: neither <AMENT_PREFIX_PATH>/share/pvq_msgs/msg nor {SOURCE_MSGS_DIR}")
    return found.parent


def _referenced_types(fields: Sequence[tuple[str, tuple]]) -> Iterator[str]:
    for _, (nodetype, args) in fields:
        if nodetype == Nodetype.NAME:
            yield args
        elif nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            sub_nodetype, sub_args = args[0]
            if sub_nodetype == Nodetype.NAME:
                yield sub_args


def ensure_msgtype(typestore: Typestore, msgtype: str, _visiting: frozenset[str] = frozenset()) -> None:
    """Register ``msgtype`` (and the types it uses) into ``typestore`` from installed ``.msg`` files.

    A type the store already knows is left alone. Raises :class:`UnknownMessageTypeError` naming the type
    (and the file, when it failed to parse) if no usable definition exists.
    """
    if msgtype in typestore.fielddefs:
        return
    if msgtype in _visiting:
        raise UnknownMessageTypeError(f"message type {msgtype} refers to itself")
    path = find_msg_file(msgtype)
    if path is None:
        raise UnknownMessageTypeError(
            f"unknown message type {msgtype}: not in the ROS 2 Kilted typestore and no "
            f"share/{split_type_name(msgtype)[0]}/msg/{split_type_name(msgtype)[2]}.msg on AMENT_PREFIX_PATH")
    try:
        types = get_types_from_msg(path.read_text(encoding="utf-8"), msgtype)
    except (TypesysError, OSError, UnicodeDecodeError) as exc:
        raise UnknownMessageTypeError(f"{path}: cannot parse the definition of {msgtype}: {exc}") from exc
    for _, (_, fields) in types.items():
        for dependency in _referenced_types(fields):
            ensure_msgtype(typestore, dependency, _visiting | {msgtype})
    typestore.register(types)


def make_typestore(extra_types: Iterable[str] = ()) -> Typestore:
    """A ROS 2 Kilted typestore with every pvq_msgs message (and ``extra_types``) registered from .msg text."""
    typestore = get_typestore(Stores.ROS2_KILTED)
    for path in sorted(pvq_msg_dir().glob("*.msg")):
        ensure_msgtype(typestore, f"{PVQ_MSGS_PACKAGE}/msg/{path.stem}")
    for msgtype in extra_types:
        ensure_msgtype(typestore, msgtype)
    return typestore


def _types_of_channel(channel: McapChannel) -> dict:
    if channel.schema_encoding == "ros2msg" and channel.schema_data:
        return get_types_from_msg(channel.schema_data, channel.msgtype)
    if channel.schema_encoding in ("ros2idl", "omgidl") and channel.schema_data:
        separator = "=" * 80 + "\n"
        types: dict = {}
        if channel.schema_data.startswith(f"{separator}IDL: "):
            for part in channel.schema_data.split(separator)[1:]:
                types.update(get_types_from_idl(part.split("\n", 1)[1]))
        else:
            types.update(get_types_from_idl(channel.schema_data))
        return types
    return {}


def embedded_typestore(channels: Iterable[McapChannel]) -> Typestore:
    """A typestore of the definitions embedded in the channels' schemas (as rosbags' AnyReader builds it);
    a channel without an embedded definition falls back to :func:`make_typestore`'s.

    :raises BagFormatError: an embedded definition does not parse.
    """
    types: dict = {}
    missing: list[str] = []
    seen: set[tuple[str, str, str]] = set()
    for channel in channels:
        schema = (channel.schema_encoding, channel.msgtype, channel.schema_data)
        if schema in seen:          # hundreds of topics share a dozen types: parse each definition once
            continue
        seen.add(schema)
        try:
            found = _types_of_channel(channel)
        except (TypesysError, ValueError, IndexError) as exc:
            raise BagFormatError(f"the definition of {channel.msgtype} embedded for {channel.topic} does not "
                                 f"parse: {exc}") from exc
        if found:
            types.update(found)
        elif channel.msgtype:
            missing.append(channel.msgtype)
    if missing:
        fallback = make_typestore(missing)
        for msgtype in list(fallback.fielddefs):
            types.setdefault(msgtype, fallback.fielddefs[msgtype])
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(types)
    return typestore


#: first fields whose CDR starts with a stamp (``int32 sec, uint32 nanosec``, right after the encapsulation header)
_LEADING_STAMP_TYPES = ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")


def leads_with_stamp(typestore: Typestore, msgtype: str) -> bool:
    """Whether a ``msgtype`` message starts with a ``std_msgs/Header`` or a ``builtin_interfaces/Time``, so that
    :func:`cdr_leading_stamp_ns` reads its stamp without deserialising it."""
    fields = typestore.fielddefs[msgtype][1]
    return bool(fields) and fields[0][1][0] == Nodetype.NAME and fields[0][1][1] in _LEADING_STAMP_TYPES


def cdr_leading_stamp_ns(data: bytes | memoryview) -> int | None:
    """The stamp that leads a CDR message (see :func:`leads_with_stamp`), ns; None if ``data`` is too short."""
    if len(data) < 12:
        return None
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec
