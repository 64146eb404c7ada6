"""Authenticated commands at the application layer: per-device keys and HMAC-SHA256 tags, without ROS.

DDS Security is not available in the ROS 2 wheels used here, so commands are authenticated the way DNP3 Secure
Authentication does it for SCADA: the sender computes an HMAC over the command's content with a key that only
it and the receiving device hold, and the device refuses what does not carry a valid tag.

Pieces:

* **Keystore** (:func:`create_keystore`, :func:`load_keystore`, :class:`Keystore`): a JSON file with one random
  256-bit key per device (``inverter/bus<N>``, ``substation``: the link names of :mod:`pvq_nodes.core.faults`),
  written atomically with mode 0600 and refused on load when group or others may access it::

      {"format": "pvq-keystore", "version": 1, "algorithm": "HMAC-SHA256", "created": "2026-01-01T12:00:00+00:00",
       "devices": {"inverter/bus3": "<64 hex digits>", "inverter/bus5": "...", "substation": "..."}}

* **Canonical bytes** (:func:`command_bytes`, :func:`setpoint_bytes`): the fixed byte layout a tag covers,
  all integers and IEEE 754 doubles big-endian, no padding (``struct`` format ``!``)::

      Qcmd      b"pvq-qcmd-v1" | target_bus u32 | q_mvar f64 | sequence u64 | issue_sec i64
                               | issue_nanosec u32 | valid_for_s f64 | dispatch_id u64          (59 bytes)
      setpoint  b"pvq-vset-v1" | v_pu f64 | sequence u64 | issue_sec i64 | issue_nanosec u32
                               | valid_for_s f64 | dispatch_id u64                               (55 bytes)

  The domain prefixes keep a Qcmd tag from verifying as a setpoint's and name the layout version. ``issue_sec``
  / ``issue_nanosec`` are the message's ``issue_time`` (``builtin_interfaces/Time``); the header stamp is not
  covered (it is only the publish time). Doubles are packed bit for bit (so ``-0.0`` and ``0.0`` differ), except
  that every NaN is packed as the one quiet NaN ``0x7ff8000000000000``: a tag over a NaN verifies for a NaN of
  any payload and for nothing else (never for a number), and the receiver then refuses the command as
  non-finite rather than as forged.

* **Tags** (:func:`command_tag`, :func:`setpoint_tag`, :func:`verify_command`, :func:`verify_setpoint`):
  HMAC-SHA256 over the canonical bytes, 32 bytes, compared with :func:`hmac.compare_digest`.

* **Session keys** (:func:`session_key`, :meth:`Keystore.for_session`): sim time restarts at 0 every run and the
  keystore's keys are long-lived, so a tag made with a device key in one run would verify in the next one (a
  command recorded at t = 100 s, replayed at t = 0.3 s, would be authentic and newer than anything yet
  accepted). As DNP3-SA does, tags are therefore made with a key of the run, not the long-term key::

      session_key = HMAC-SHA256(device_key, b"pvq-session-v1" | bytes.fromhex(session_id))

  ``session_id`` is :data:`SESSION_ID_HEX_DIGITS` hex digits, drawn afresh for each run by the launcher
  (:func:`new_session_id`) and given to every node of that run (parameter ``auth_session``), so a tag of another
  run fails verification as forged. An empty session id means the long-term key itself (nodes started by
  hand); such tags are valid in every run with the same keystore, and only the gate's ordering and its
  "from the future" check (:mod:`pvq_nodes.core.fallback`) stand between them and a replay.

* **The receiver's hook** (:class:`CommandVerifier`): ``check(fields)`` answers ``None`` (authentic, or
  authentication not required) or a refusal reason starting with ``"unauthenticated:"`` or ``"forged:"``;
  ``check_command(command)`` does the same for the inverter's core ``Command`` and is the ``verifier`` hook
  of :class:`pvq_nodes.core.fallback.CommandGate` (``check_setpoint``: of the ``SetpointGate``).
  ``allow_untagged=True`` is the transition mode (a device with a key but ``require_auth: false``): a tag that
  is present must verify, an absent one passes.

Division of work with :mod:`pvq_nodes.core.fallback`: the verifier answers only "was this made by the holder of
the device's key, unchanged?". Whether the command is for this bus, finite, expired, from the future, a replay or
out of order (by ``(issue_time, sequence)``) is decided by the inverter's ``CommandGate`` (the feeder solver's
``SetpointGate`` for setpoints), on authentic commands only, so a forged command can never advance the gate's
last-accepted ``(issue_time, sequence)``. Because the sequence and issue time are covered by the tag, a replayed
or reordered command is authentic yet refused by the gate.

This module imports no ROS code.
"""

from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import hmac
import json
import math
import operator
import os
import re
import secrets
import stat
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterable, Mapping

__all__ = [
    "ALGORITHM",
    "COMMAND_FIELDS",
    "KEYSTORE_FORMAT",
    "KEYSTORE_VERSION",
    "KEY_BYTES",
    "MIN_KEY_BYTES",
    "REASON_MISMATCH",
    "REASON_NO_TAG",
    "SETPOINT_FIELDS",
    "REASON_MISMATCH_SESSION",
    "SESSION_DOMAIN",
    "SESSION_ID_HEX_DIGITS",
    "SUBSTATION_DEVICE",
    "TAG_BYTES",
    "CommandSigner",
    "CommandVerifier",
    "Keystore",
    "KeystoreError",
    "UnknownDeviceError",
    "command_bytes",
    "command_fields_of",
    "core_command_fields",
    "command_tag",
    "core_setpoint_fields",
    "create_keystore",
    "device_names",
    "inverter_device",
    "load_keystore",
    "new_session_id",
    "open_keystore",
    "parse_session_id",
    "session_key",
    "setpoint_bytes",
    "setpoint_fields_of",
    "setpoint_tag",
    "verify_command",
    "verify_setpoint",
]

KEYSTORE_FORMAT = "pvq-keystore"
KEYSTORE_VERSION = 1
ALGORITHM = "HMAC-SHA256"
KEY_BYTES = 32                    # length of the keys create_keystore makes (256 bits)
MIN_KEY_BYTES = 32                # shorter keys in a keystore file are refused
TAG_BYTES = 32                    # HMAC-SHA256 output
SUBSTATION_DEVICE = "substation"

#: prefix of the session-key derivation (:func:`session_key`); names the derivation's version
SESSION_DOMAIN = b"pvq-session-v1"
#: length of a session id: 128 random bits in hex (:func:`new_session_id`, ``secrets.token_hex(16)``)
SESSION_ID_HEX_DIGITS = 32

_QCMD_DOMAIN = b"pvq-qcmd-v1"
_VSET_DOMAIN = b"pvq-vset-v1"
_QCMD_STRUCT = struct.Struct("!IdQqIdQ")
_VSET_STRUCT = struct.Struct("!dQqIdQ")
_CANONICAL_NAN = struct.unpack("!d", bytes.fromhex("7ff8000000000000"))[0]
_NS_PER_S = 1_000_000_000

#: Field names of a Qcmd as :func:`command_tag` takes them (``issue_time`` split into seconds and nanoseconds).
COMMAND_FIELDS = ("target_bus", "q_mvar", "sequence", "issue_sec", "issue_nanosec", "valid_for_s", "dispatch_id")
#: Field names of a substation voltage setpoint.
SETPOINT_FIELDS = ("v_pu", "sequence", "issue_sec", "issue_nanosec", "valid_for_s", "dispatch_id")

_DEVICE_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_./\-]{0,63}")
_TOP_KEYS = ("format", "version", "algorithm", "created", "devices")
_MAX_KEYSTORE_BYTES = 1024 * 1024


# ================================================================================================
# device names
# ================================================================================================
def inverter_device(bus: int) -> str:
    """``inverter/bus<N>``: the keystore device (and fault-layer link) name of the plant at bus ``N``."""
    return f"inverter/bus{int(bus)}"


def device_names(plant_buses: Iterable[int]) -> list[str]:
    """Every device that receives authenticated commands: one inverter per plant bus, then the substation."""
    return [inverter_device(bus) for bus in plant_buses] + [SUBSTATION_DEVICE]


# ================================================================================================
# keystore
# ================================================================================================
class KeystoreError(ValueError):
    """A keystore file that cannot be written or used.

    :ivar path: the file, as given.
    :ivar field: the field concerned (``"version"``, ``"devices.inverter/bus3"``), ``""`` for the whole file.
    :ivar message: what is wrong. Never contains key material.

    ``str()`` is ``"<path>: <field>: <message>"`` (``"<path>: <message>"`` without a field).
    """

    def __init__(self, path: str | os.PathLike[str], field: str, message: str) -> None:
        self.path = os.fspath(path)
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        return ": ".join(part for part in (self.path, self.field, self.message) if part)

    def __reduce__(self):  # keep the attributes through pickling
        return (self.__class__, (self.path, self.field, self.message))


class UnknownDeviceError(KeyError):
    """No key for a device; the message names the device and the devices the keystore has."""

    def __str__(self) -> str:  # KeyError would show the repr of the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class Keystore:
    """The keys of a keystore file, by device name. ``repr`` never shows the keys.

    :ivar session: ``""``: the file's long-term keys (as :func:`load_keystore` gives them); else the session id
        whose keys these are (:meth:`for_session`).
    """

    path: Path
    created: str
    keys: Mapping[str, bytes] = field(repr=False)
    session: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "keys", MappingProxyType(dict(self.keys)))

    @property
    def devices(self) -> tuple[str, ...]:
        """The device names, sorted."""
        return tuple(sorted(self.keys))

    def __contains__(self, device: object) -> bool:
        return device in self.keys

    def key(self, device: str) -> bytes:
        """The key of ``device``; :class:`UnknownDeviceError` (a ``KeyError``) naming the devices present."""
        try:
            return self.keys[device]
        except (KeyError, TypeError):
            present = ", ".join(self.devices) or "(none)"
            raise UnknownDeviceError(f"keystore {os.fspath(self.path)} has no key for device {device!r}; "
                                     f"devices: {present}") from None

    def fingerprint(self, device: str) -> str:
        """First 8 bytes of the SHA-256 of the device's key, in hex: tells keys apart without showing them."""
        return hashlib.sha256(self.key(device)).digest()[:8].hex()

    def missing(self, devices: Iterable[str]) -> list[str]:
        """The devices of ``devices`` this keystore has no key for, in the given order."""
        return [device for device in devices if device not in self.keys]

    def for_session(self, session_id: str) -> "Keystore":
        """The keys of run ``session_id`` (:func:`session_key` of every device key); ``""`` = this keystore.

        :raises ValueError: a malformed session id (:func:`parse_session_id`), or a keystore that is already
            bound to a session (deriving twice would give keys no other node uses).
        """
        session_bytes = parse_session_id(session_id)
        if not session_bytes:
            return self
        if self.session:
            raise ValueError(f"keystore {os.fspath(self.path)} is already bound to session {self.session!r}")
        return Keystore(path=self.path, created=self.created, session=session_id.lower(),
                        keys={device: _session_key(key, session_bytes) for device, key in self.keys.items()})


def new_session_id() -> str:
    """A fresh random session id (:data:`SESSION_ID_HEX_DIGITS` hex digits): one per run, from the launcher."""
    return secrets.token_hex(SESSION_ID_HEX_DIGITS // 2)


def parse_session_id(session_id: str) -> bytes:
    """The bytes of a session id: ``""`` (no session: the long-term keys) or exactly
    :data:`SESSION_ID_HEX_DIGITS` hex digits.

    :raises ValueError: anything else, saying what is wrong (never a silent truncation: two nodes that read one
        id differently would refuse each other's every command as forged).
    """
    if not isinstance(session_id, str):
        raise ValueError(f"session id must be a string of hex digits, got {type(session_id).__name__}")
    if session_id == "":
        return b""
    if len(session_id) != SESSION_ID_HEX_DIGITS or any(ch not in "0123456789abcdefABCDEF" for ch in session_id):
        raise ValueError(f"session id must be {SESSION_ID_HEX_DIGITS} hex digits (\"\" = none), got "
                         f"{_short(session_id)}")
    return bytes.fromhex(session_id)


def session_key(device_key: bytes, session_id: str) -> bytes:
    """``HMAC-SHA256(device_key, SESSION_DOMAIN + bytes.fromhex(session_id))``: the key a device's tags are made
    with in run ``session_id``; ``""`` = ``device_key`` itself (no session).

    :raises ValueError: a malformed session id or a key shorter than :data:`MIN_KEY_BYTES`.
    :raises TypeError: a key that is not bytes.
    """
    session_bytes = parse_session_id(session_id)
    key = _check_key(device_key)
    return _session_key(key, session_bytes) if session_bytes else key


def _session_key(device_key: bytes, session_bytes: bytes) -> bytes:
    return hmac.new(device_key, SESSION_DOMAIN + session_bytes, hashlib.sha256).digest()


def _now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def create_keystore(path: str | os.PathLike[str], device_names: Iterable[str], *,
                    overwrite: bool = False) -> Keystore:
    """Write a new keystore with a fresh random key (:data:`KEY_BYTES`) for each device and return it.

    The file is written to a temporary file in the same folder with mode 0600, flushed to disk and then moved into
    place, so a reader never sees a partial file and the keys are never readable by others.

    :param device_names: e.g. :func:`device_names` of the scenario's plant buses; at least one, no repeats.
    :param overwrite: replace an existing file; without it an existing file is an error (and is left as it was).
    :raises KeystoreError: bad device names, an existing file without ``overwrite``, or a write that failed.
    """
    display = os.fspath(path)
    target = Path(display)
    names = list(device_names)
    if not names:
        raise KeystoreError(display, "devices", "no devices given; a keystore needs at least one")
    seen: set[str] = set()
    for name in names:
        if not isinstance(name, str) or not _DEVICE_RE.fullmatch(name):
            raise KeystoreError(display, "devices", f"bad device name {name!r} (letters, digits and _ . / -, "
                                                    "at most 64 characters)")
        if name in seen:
            raise KeystoreError(display, "devices", f"device {name!r} given twice")
        seen.add(name)
    if target.is_dir():
        raise KeystoreError(display, "", "is a folder; give a file path for the keystore")
    if not overwrite and (target.exists() or target.is_symlink()):
        raise KeystoreError(display, "", "already exists; refusing to overwrite it (its keys may be in use): "
                                         "remove it or pass overwrite (pvq keys create --force)")
    keys = {name: secrets.token_bytes(KEY_BYTES) for name in names}
    created = _now_iso()
    document = {"format": KEYSTORE_FORMAT, "version": KEYSTORE_VERSION, "algorithm": ALGORITHM,
                "created": created, "devices": {name: keys[name].hex() for name in names}}
    _write_private(target, display, (json.dumps(document, indent=2) + "\n").encode("utf-8"), overwrite)
    return Keystore(path=target, created=created, keys=keys)


def _write_private(target: Path, display: str, data: bytes, overwrite: bool) -> None:
    """Write ``data`` to ``target`` atomically with mode 0600 (temporary file + rename, or + link when
    ``overwrite`` is false, so that a file appearing meanwhile is not replaced)."""
    folder = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise KeystoreError(display, "", f"cannot write in {os.fspath(folder)}: {exc.strerror or exc}") from None
    tmp = Path(tmp_name)
    try:
        try:
            os.fchmod(fd, 0o600)
            with os.fdopen(fd, "wb") as out:
                out.write(data)
                out.flush()
                os.fsync(out.fileno())
        except OSError as exc:
            raise KeystoreError(display, "", f"cannot write: {exc.strerror or exc}") from None
        if overwrite:
            try:
                os.replace(tmp, target)
            except OSError as exc:
                raise KeystoreError(display, "", f"cannot write: {exc.strerror or exc}") from None
        else:
            try:
                os.link(tmp, target)
            except FileExistsError:
                raise KeystoreError(display, "", "already exists; refusing to overwrite it") from None
            except OSError as exc:
                if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                    raise KeystoreError(display, "", f"cannot write: {exc.strerror or exc}") from None
                # a file system without hard links: check again and rename
                if target.exists():
                    raise KeystoreError(display, "", "already exists; refusing to overwrite it") from None
                try:
                    os.replace(tmp, target)
                except OSError as exc2:
                    raise KeystoreError(display, "", f"cannot write: {exc2.strerror or exc2}") from None
        _fsync_folder(folder)
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _reject_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


class _DuplicateKey(Exception):
    pass


def load_keystore(path: str | os.PathLike[str]) -> Keystore:
    """Read and check a keystore file.

    :raises KeystoreError: naming the file and the field: missing or not a regular file, accessible by group or
        others (the message says to ``chmod 600``), too large, not UTF-8, not JSON, not a ``pvq-keystore``,
        another version or algorithm, a bad ``created`` time, no devices, a bad device name, a key that is not
        hexadecimal or shorter than :data:`MIN_KEY_BYTES`. No message contains key material.
    """
    display = os.fspath(path)
    target = Path(display)

    def error(field_name: str, message: str) -> KeystoreError:
        return KeystoreError(display, field_name, message)

    try:
        info = target.stat()
    except FileNotFoundError:
        raise error("", "no such file; create one with `pvq keys create SCENARIO`") from None
    except OSError as exc:
        raise error("", f"cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise error("", "not a regular file")
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077:
        raise error("", f"permissions {mode:04o} let group or others access the keys; "
                        f"run `chmod 600 {display}`")
    if info.st_size > _MAX_KEYSTORE_BYTES:
        raise error("", f"file is {info.st_size} bytes, larger than the {_MAX_KEYSTORE_BYTES} bytes accepted "
                        "for a keystore")
    try:
        raw = target.read_bytes()
    except OSError as exc:
        raise error("", f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error("", f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        data = json.loads(text, object_pairs_hook=_reject_duplicates)
    except _DuplicateKey as exc:
        raise error("", f"not a valid keystore: duplicate key {exc.args[0]!r}") from None
    except json.JSONDecodeError as exc:
        raise error("", f"not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise error("", "not JSON (nested too deeply)") from None

    if not isinstance(data, dict):
        raise error("", f"must be a JSON object with keys {', '.join(_TOP_KEYS)}, got {type(data).__name__}")
    missing = [key for key in _TOP_KEYS if key not in data]
    if missing:
        raise error(missing[0], f"missing (a keystore has {', '.join(_TOP_KEYS)})")
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise error(unknown[0], f"unknown key (a keystore has {', '.join(_TOP_KEYS)})")
    if data["format"] != KEYSTORE_FORMAT:
        raise error("format", f"must be {KEYSTORE_FORMAT!r}, got {_short(data['format'])}")
    version = data["version"]
    if isinstance(version, bool) or version != KEYSTORE_VERSION:
        raise error("version", f"version {_short(version)} is not supported (this pvq reads version "
                               f"{KEYSTORE_VERSION})")
    if data["algorithm"] != ALGORITHM:
        raise error("algorithm", f"must be {ALGORITHM!r}, got {_short(data['algorithm'])}")
    created = data["created"]
    if not isinstance(created, str):
        raise error("created", f"must be an ISO 8601 time string, got {_short(created)}")
    try:
        _dt.datetime.fromisoformat(created)
    except ValueError:
        raise error("created", f"not an ISO 8601 time: {_short(created)}") from None
    devices = data["devices"]
    if not isinstance(devices, dict):
        raise error("devices", f"must be an object of device name -> hex key, got {type(devices).__name__}")
    if not devices:
        raise error("devices", "no devices; create the keystore with `pvq keys create SCENARIO`")
    keys: dict[str, bytes] = {}
    for name, value in devices.items():
        where = f"devices.{name}"
        if not _DEVICE_RE.fullmatch(name):
            raise error("devices", f"bad device name {_short(name)} (letters, digits and _ . / -, at most 64 "
                                   "characters)")
        if not isinstance(value, str):
            raise error(where, f"key must be a string of hex digits, got {type(value).__name__}")
        bad = next((k for k, ch in enumerate(value) if ch not in "0123456789abcdefABCDEF"), None)
        if bad is not None:
            raise error(where, f"key is not hexadecimal (character {bad + 1} of {len(value)})")
        if len(value) % 2:
            raise error(where, f"key has an odd number of hex digits ({len(value)})")
        key = bytes.fromhex(value)
        if len(key) < MIN_KEY_BYTES:
            raise error(where, f"key is {len(key)} bytes, too short: at least {MIN_KEY_BYTES} bytes "
                               f"({2 * MIN_KEY_BYTES} hex digits) required")
        keys[name] = key
    return Keystore(path=target, created=created, keys=keys)


def open_keystore(path: str | os.PathLike[str] | None) -> Keystore | None:
    """A node's ``keystore`` parameter: ``None`` or ``""`` (blank) = no keystore (commands unauthenticated),
    else :func:`load_keystore` of ``path``.

    :raises KeystoreError: as :func:`load_keystore`.
    """
    if path is None or not os.fspath(path).strip():
        return None
    return load_keystore(path)


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


# ================================================================================================
# canonical bytes and tags
# ================================================================================================
def _unsigned(name: str, value: Any, bits: int) -> int:
    number = _integer(name, value)
    if not 0 <= number < (1 << bits):
        raise ValueError(f"{name} = {number} does not fit in an unsigned {bits}-bit integer")
    return number


def _signed(name: str, value: Any, bits: int) -> int:
    number = _integer(name, value)
    if not -(1 << (bits - 1)) <= number < (1 << (bits - 1)):
        raise ValueError(f"{name} = {number} does not fit in a signed {bits}-bit integer")
    return number


def _integer(name: str, value: Any) -> int:
    try:
        return operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {_short(value)}") from None


def _double(name: str, value: Any) -> float:
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a number, got {_short(value)}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {_short(value)}") from None
    return _CANONICAL_NAN if math.isnan(number) else number


def command_bytes(*, target_bus: int, q_mvar: float, sequence: int, issue_sec: int, issue_nanosec: int,
                  valid_for_s: float, dispatch_id: int) -> bytes:
    """The canonical bytes of a Qcmd (layout in the module docstring).

    :raises ValueError: a field that is not a number of its type or does not fit its width.
    """
    return _QCMD_DOMAIN + _QCMD_STRUCT.pack(
        _unsigned("target_bus", target_bus, 32), _double("q_mvar", q_mvar),
        _unsigned("sequence", sequence, 64), _signed("issue_sec", issue_sec, 64),
        _unsigned("issue_nanosec", issue_nanosec, 32), _double("valid_for_s", valid_for_s),
        _unsigned("dispatch_id", dispatch_id, 64))


def setpoint_bytes(*, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int, valid_for_s: float,
                   dispatch_id: int) -> bytes:
    """The canonical bytes of a substation voltage setpoint (layout in the module docstring).

    :raises ValueError: a field that is not a number of its type or does not fit its width.
    """
    return _VSET_DOMAIN + _VSET_STRUCT.pack(
        _double("v_pu", v_pu), _unsigned("sequence", sequence, 64), _signed("issue_sec", issue_sec, 64),
        _unsigned("issue_nanosec", issue_nanosec, 32), _double("valid_for_s", valid_for_s),
        _unsigned("dispatch_id", dispatch_id, 64))


def _check_key(key: Any) -> bytes:
    if not isinstance(key, (bytes, bytearray, memoryview)):
        raise TypeError(f"key must be bytes, got {type(key).__name__}")
    key = bytes(key)
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"key is {len(key)} bytes, at least {MIN_KEY_BYTES} required")
    return key


def _hmac(key: Any, message: bytes) -> bytes:
    return hmac.new(_check_key(key), message, hashlib.sha256).digest()


def command_tag(key: bytes, *, target_bus: int, q_mvar: float, sequence: int, issue_sec: int,
                issue_nanosec: int, valid_for_s: float, dispatch_id: int) -> bytes:
    """HMAC-SHA256 (32 bytes) of a Qcmd's canonical bytes with the target inverter's key.

    :raises ValueError: a key shorter than :data:`MIN_KEY_BYTES`, or a field that cannot be packed.
    :raises TypeError: a key that is not bytes.
    """
    return _hmac(key, command_bytes(target_bus=target_bus, q_mvar=q_mvar, sequence=sequence,
                                    issue_sec=issue_sec, issue_nanosec=issue_nanosec,
                                    valid_for_s=valid_for_s, dispatch_id=dispatch_id))


def setpoint_tag(key: bytes, *, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int,
                 valid_for_s: float, dispatch_id: int) -> bytes:
    """HMAC-SHA256 (32 bytes) of a voltage setpoint's canonical bytes with the substation's key."""
    return _hmac(key, setpoint_bytes(v_pu=v_pu, sequence=sequence, issue_sec=issue_sec,
                                     issue_nanosec=issue_nanosec, valid_for_s=valid_for_s,
                                     dispatch_id=dispatch_id))


def _tag_bytes(tag: Any) -> bytes | None:
    """``tag`` as bytes when it is a byte string or a sequence of byte values (rclpy gives ``uint8[]`` as
    ``array.array('B')``), else ``None``. An ``int`` is not a tag (``bytes(5)`` would be five zeros)."""
    if isinstance(tag, (bytes, bytearray, memoryview)):
        return bytes(tag)
    if tag is None or isinstance(tag, (int, float, str)):
        return None
    try:
        return bytes(tag)
    except (TypeError, ValueError, OverflowError):
        return None


def _verify(key: bytes, tag: Any, canonical: Any) -> bool:
    key = _check_key(key)
    received = _tag_bytes(tag)
    if received is None or len(received) != TAG_BYTES:
        return False
    try:
        message = canonical()
    except ValueError:  # a value no sender could have signed
        return False
    return hmac.compare_digest(hmac.new(key, message, hashlib.sha256).digest(), received)


def verify_command(key: bytes, tag: Any, *, target_bus: int, q_mvar: float, sequence: int, issue_sec: int,
                   issue_nanosec: int, valid_for_s: float, dispatch_id: int) -> bool:
    """True when ``tag`` is the HMAC of these Qcmd fields with ``key`` (constant-time comparison).

    False, never an exception, for a tag of the wrong length or type and for field values that cannot be packed.
    """
    return _verify(key, tag, lambda: command_bytes(
        target_bus=target_bus, q_mvar=q_mvar, sequence=sequence, issue_sec=issue_sec,
        issue_nanosec=issue_nanosec, valid_for_s=valid_for_s, dispatch_id=dispatch_id))


def verify_setpoint(key: bytes, tag: Any, *, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int,
                    valid_for_s: float, dispatch_id: int) -> bool:
    """True when ``tag`` is the HMAC of these setpoint fields with ``key`` (constant-time comparison)."""
    return _verify(key, tag, lambda: setpoint_bytes(
        v_pu=v_pu, sequence=sequence, issue_sec=issue_sec, issue_nanosec=issue_nanosec,
        valid_for_s=valid_for_s, dispatch_id=dispatch_id))


# ================================================================================================
# message fields (duck-typed: any object with the message's attributes; no ROS import)
# ================================================================================================
def command_fields_of(msg: Any) -> dict[str, Any]:
    """The fields of a ``pvq_msgs/ReactivePowerCommand`` (or anything with its attributes) as
    :class:`CommandVerifier` takes them: :data:`COMMAND_FIELDS` plus ``auth_tag``."""
    return {"target_bus": msg.target_bus, "q_mvar": msg.q_mvar, "sequence": msg.sequence,
            "issue_sec": msg.issue_time.sec, "issue_nanosec": msg.issue_time.nanosec,
            "valid_for_s": msg.valid_for_s, "dispatch_id": msg.dispatch_id, "auth_tag": msg.auth_tag}


def core_command_fields(command: Any) -> dict[str, Any]:
    """The fields of the inverter's core ``pvq_nodes.core.fallback.Command`` (``issue_time_ns`` integer
    nanoseconds, split back into the message's seconds and nanoseconds) as :class:`CommandVerifier` takes them.
    """
    issue_sec, issue_nanosec = divmod(int(command.issue_time_ns), _NS_PER_S)
    return {"target_bus": command.target_bus, "q_mvar": command.q_mvar, "sequence": command.sequence,
            "issue_sec": issue_sec, "issue_nanosec": issue_nanosec, "valid_for_s": command.valid_for_s,
            "dispatch_id": command.dispatch_id, "auth_tag": command.auth_tag}


def core_setpoint_fields(setpoint: Any) -> dict[str, Any]:
    """The fields of the feeder solver's core ``pvq_nodes.core.fallback.Setpoint`` (``issue_time_ns`` split
    back into seconds and nanoseconds) as :class:`CommandVerifier` takes them."""
    issue_sec, issue_nanosec = divmod(int(setpoint.issue_time_ns), _NS_PER_S)
    return {"v_pu": setpoint.v_pu, "sequence": setpoint.sequence, "issue_sec": issue_sec,
            "issue_nanosec": issue_nanosec, "valid_for_s": setpoint.valid_for_s,
            "dispatch_id": setpoint.dispatch_id, "auth_tag": setpoint.auth_tag}


def setpoint_fields_of(msg: Any) -> dict[str, Any]:
    """The fields of a ``pvq_msgs/VoltageSetpoint``: :data:`SETPOINT_FIELDS` plus ``auth_tag``."""
    return {"v_pu": msg.v_pu, "sequence": msg.sequence, "issue_sec": msg.issue_time.sec,
            "issue_nanosec": msg.issue_time.nanosec, "valid_for_s": msg.valid_for_s,
            "dispatch_id": msg.dispatch_id, "auth_tag": msg.auth_tag}


# ================================================================================================
# sender and receiver
# ================================================================================================
class CommandSigner:
    """The dispatcher's side: tags for every device of a keystore.

    ``command_tag(target_bus=3, ...)`` uses the key of ``inverter/bus3``, ``setpoint_tag(...)`` the key of
    ``substation``; a device without a key is an :class:`UnknownDeviceError`. ``sign_command(msg)`` /
    ``sign_setpoint(msg)`` fill in ``auth_tag`` of a message built with every other field set. Give it the
    keystore of the run's session (:meth:`Keystore.for_session`) to make tags that verify only in that run.
    """

    def __init__(self, keystore: Keystore) -> None:
        self._keystore = keystore

    @property
    def keystore(self) -> Keystore:
        return self._keystore

    def command_tag(self, *, target_bus: int, q_mvar: float, sequence: int, issue_sec: int, issue_nanosec: int,
                    valid_for_s: float, dispatch_id: int) -> bytes:
        return command_tag(self._keystore.key(inverter_device(target_bus)), target_bus=target_bus, q_mvar=q_mvar,
                           sequence=sequence, issue_sec=issue_sec, issue_nanosec=issue_nanosec,
                           valid_for_s=valid_for_s, dispatch_id=dispatch_id)

    def setpoint_tag(self, *, v_pu: float, sequence: int, issue_sec: int, issue_nanosec: int, valid_for_s: float,
                     dispatch_id: int) -> bytes:
        return setpoint_tag(self._keystore.key(SUBSTATION_DEVICE), v_pu=v_pu, sequence=sequence,
                            issue_sec=issue_sec, issue_nanosec=issue_nanosec, valid_for_s=valid_for_s,
                            dispatch_id=dispatch_id)

    def sign_command(self, msg: Any) -> None:
        """Set ``msg.auth_tag`` of a ``ReactivePowerCommand`` (or anything with its attributes) from its fields;
        call it last, after every other field is set."""
        fields = command_fields_of(msg)
        del fields["auth_tag"]
        msg.auth_tag = self.command_tag(**fields)

    def sign_setpoint(self, msg: Any) -> None:
        """Set ``msg.auth_tag`` of a ``VoltageSetpoint`` from its fields; call it last."""
        fields = setpoint_fields_of(msg)
        del fields["auth_tag"]
        msg.auth_tag = self.setpoint_tag(**fields)


#: Refusal reasons of :meth:`CommandVerifier.check`; each starts with its category and a colon.
REASON_NO_TAG = "unauthenticated: no auth_tag"
REASON_MISMATCH = "forged: HMAC mismatch"
#: :data:`REASON_MISMATCH` of a verifier with a session key: a genuine tag of another run fails the same way
REASON_MISMATCH_SESSION = REASON_MISMATCH + " (or signed for another run/session)"


class CommandVerifier:
    """A receiving device's authentication hook: is this command made by the holder of our key, unchanged?

    :param key: the device's key (:meth:`Keystore.key`), or ``None``: authentication not required, every
        command passes (a tag, if present, is not looked at).
    :param kind: ``"qcmd"`` (inverters; fields :data:`COMMAND_FIELDS`) or ``"setpoint"`` (the feeder solver's
        substation regulator; fields :data:`SETPOINT_FIELDS`).
    :param allow_untagged: transition mode (``require_auth: false`` with a keystore): a command without a tag
        passes, one with a tag must verify. Ignored without a key.
    :param session: the session id ``key`` belongs to (``""`` = a long-term key); the key is used as given, the
        id only makes a mismatch say it may be a tag of another run (:data:`REASON_MISMATCH_SESSION`).

    Ordering, replay, expiry and issue times ahead of the receiver's clock are not checked here but by the
    inverter's ``CommandGate`` and the feeder solver's ``SetpointGate`` (:mod:`pvq_nodes.core.fallback`), on
    what this hook lets through.
    """

    def __init__(self, key: bytes | None, *, kind: str = "qcmd", allow_untagged: bool = False,
                 session: str = "") -> None:
        if kind not in ("qcmd", "setpoint"):
            raise ValueError(f"kind must be 'qcmd' or 'setpoint', got {kind!r}")
        parse_session_id(session)
        self._session = session
        self._key = None if key is None else _check_key(key)
        self._kind = kind
        self._fields = COMMAND_FIELDS if kind == "qcmd" else SETPOINT_FIELDS
        self._allow_untagged = bool(allow_untagged)

    @classmethod
    def for_device(cls, keystore: Keystore | None, device: str, *, kind: str = "qcmd",
                   allow_untagged: bool = False) -> "CommandVerifier":
        """The verifier of ``device`` (``inverter/bus<N>`` or ``substation``); ``keystore=None`` = not required.
        A keystore bound to a session (:meth:`Keystore.for_session`) verifies that session's tags only.

        :raises UnknownDeviceError: the keystore has no key for ``device``.
        """
        if keystore is None:
            return cls(None, kind=kind, allow_untagged=allow_untagged)
        return cls(keystore.key(device), kind=kind, allow_untagged=allow_untagged, session=keystore.session)

    @property
    def required(self) -> bool:
        """True when commands must carry a valid tag (a key, and not the transition mode)."""
        return self._key is not None and not self._allow_untagged

    @property
    def verifies(self) -> bool:
        """True when tags are checked at all (a key is held; in transition mode only tags that are present)."""
        return self._key is not None

    @property
    def kind(self) -> str:
        return self._kind

    @property
    def session(self) -> str:
        """The session id of the key (``""`` = the long-term key)."""
        return self._session

    def check(self, fields: Mapping[str, Any]) -> str | None:
        """``None`` when the command may go on to the gate, else the refusal reason
        (:data:`REASON_NO_TAG`, :data:`REASON_MISMATCH`, ``"forged: auth_tag is N bytes, expected 32"`` or
        ``"forged: auth_tag is not a byte string (T)"``).

        :param fields: :func:`command_fields_of` / :func:`setpoint_fields_of` of the message (the field names
            of :data:`COMMAND_FIELDS` / :data:`SETPOINT_FIELDS` plus ``auth_tag``).
        :raises KeyError: a field is missing from ``fields`` (a programming error of the caller).
        """
        if self._key is None:
            return None
        values = {name: fields[name] for name in self._fields}
        raw = fields.get("auth_tag")
        if raw is None or (not isinstance(raw, (int, float)) and hasattr(raw, "__len__") and len(raw) == 0):
            return None if self._allow_untagged else REASON_NO_TAG
        tag = _tag_bytes(raw)
        if tag is None:
            return f"forged: auth_tag is not a byte string ({type(raw).__name__})"
        if len(tag) != TAG_BYTES:
            return f"forged: auth_tag is {len(tag)} bytes, expected {TAG_BYTES}"
        verify = verify_command if self._kind == "qcmd" else verify_setpoint
        if verify(self._key, tag, **values):
            return None
        return REASON_MISMATCH_SESSION if self._session else REASON_MISMATCH

    def check_command(self, command: Any) -> str | None:
        """:meth:`check` of the inverter's core ``Command`` (:func:`core_command_fields`): the ``verifier``
        hook of :class:`pvq_nodes.core.fallback.CommandGate`."""
        return self.check(core_command_fields(command))

    def check_setpoint(self, setpoint: Any) -> str | None:
        """:meth:`check` of the feeder solver's core ``Setpoint`` (:func:`core_setpoint_fields`): the
        ``verifier`` hook of :class:`pvq_nodes.core.fallback.SetpointGate`."""
        return self.check(core_setpoint_fields(setpoint))
