"""Keystore files: one random key per device that receives authenticated commands, and session keys.

A keystore is a JSON file (mode 0600, refused when group or others may read it) with one 256-bit key per device,
``inverter/bus<N>`` and ``substation`` (the link names of :mod:`pvq_nodes.core.faults`). A run's tags are made
with session keys derived from these (:func:`session_key`), so a tag of another run fails. No key material
appears in any message or ``repr``. No ROS.
"""

from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import hmac
import json
import os
import re
import secrets
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterable, Mapping

__all__ = [
    "ALGORITHM",
    "KEYSTORE_FORMAT",
    "KEYSTORE_VERSION",
    "KEY_BYTES",
    "MIN_KEY_BYTES",
    "SESSION_DOMAIN",
    "SESSION_ID_HEX_DIGITS",
    "SUBSTATION_DEVICE",
    "CLOCK_DEVICE",
    "CONTROLLER_PREFIX",
    "Keystore",
    "KeystoreError",
    "UnknownDeviceError",
    "controller_device",
    "create_keystore",
    "device_names",
    "inverter_device",
    "load_keystore",
    "new_session_id",
    "open_keystore",
    "parse_session_id",
    "session_key",
]

KEYSTORE_FORMAT = "pvq-keystore"
KEYSTORE_VERSION = 1
ALGORITHM = "HMAC-SHA256"
KEY_BYTES = 32                    # length of the keys create_keystore makes (256 bits)
MIN_KEY_BYTES = 32                # shorter keys in a keystore file are refused
SUBSTATION_DEVICE = "substation"
CLOCK_DEVICE = "clock"            # the scenario clock: tags the time beacons (pvq_nodes.core.auth.time_beacon)
#: prefix of an external controller's key (``dispatch.mode: external``): it signs every Qcmd and setpoint
CONTROLLER_PREFIX = "controller/"

#: prefix of the session-key derivation (:func:`session_key`); names the derivation's version
SESSION_DOMAIN = b"pvq-session-v1"
#: length of a session id: 128 random bits in hex (:func:`new_session_id`, ``secrets.token_hex(16)``)
SESSION_ID_HEX_DIGITS = 32

_DEVICE_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_./\-]{0,63}")
_CONTROLLER_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,52}")     # a ROS node name, and within _DEVICE_RE
_TOP_KEYS = ("format", "version", "algorithm", "created", "devices")
_MAX_KEYSTORE_BYTES = 1024 * 1024


# ================================================================================================
# device names
# ================================================================================================
def inverter_device(bus: int) -> str:
    """``inverter/bus<N>``: the keystore device (and fault-layer link) name of the plant at bus ``N``."""
    return f"inverter/bus{int(bus)}"


def meter_device(bus: int) -> str:
    """``meter/bus<N>``: the keystore device (and fault-layer link) name of the load meter at bus ``N``."""
    return f"meter/bus{int(bus)}"


def controller_device(name: str) -> str:
    """``controller/<name>``: the keystore entry of external controller ``name`` (also its ROS node's name).

    :raises ValueError: a name that is not a ROS node name (a letter, then letters, digits or ``_``; at most 53).
    """
    if not isinstance(name, str) or not _CONTROLLER_RE.fullmatch(name):
        raise ValueError(f"controller name {name!r}: a ROS node name (a letter, then letters, digits or '_', at "
                         f"most 53 characters)")
    return CONTROLLER_PREFIX + name


def device_names(plant_buses: Iterable[int], meter_buses: Iterable[int] = ()) -> list[str]:
    """Every device with a key: one inverter per plant bus (commands in, telemetry out), one meter per metered
    load bus (telemetry out), the substation (setpoints in), then the clock (time beacons out)."""
    return ([inverter_device(bus) for bus in plant_buses] + [meter_device(bus) for bus in meter_buses]
            + [SUBSTATION_DEVICE, CLOCK_DEVICE])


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


def _check_key(key: Any) -> bytes:
    if not isinstance(key, (bytes, bytearray, memoryview)):
        raise TypeError(f"key must be bytes, got {type(key).__name__}")
    key = bytes(key)
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"key is {len(key)} bytes, at least {MIN_KEY_BYTES} required")
    return key
