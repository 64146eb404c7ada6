"""Reader of the ``security`` section: authenticated commands with the scenario's keystore, with a keystore
made for each run (no ``security.keystore``), or none (``authenticate: false``).

A keystore path is relative to the scenario file; when read, it must hold a key for every device of the run
and for every operator of ``security.operators`` (who may operate the breakers of which meters).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

from ..auth import KeystoreError, controller_device, device_names, load_keystore
from ..auth.operators import operator_device
from .errors import one_line
from .fields import FieldReader
from .model import PlantSpec, SecuritySpec

__all__ = ["read_security"]

_SECURITY_KEYS = ("keystore", "require_auth", "authenticate", "operators")


def read_security(value: Any, path: Path, name: str, plants: Sequence[PlantSpec], ctx: FieldReader,
                  read_keystore: bool, meter_buses: Sequence[int] = (), controller: str = "") -> SecuritySpec:
    """The ``security`` section (see :class:`SecuritySpec`): the keystore path is relative to the scenario
    file unless absolute; the file must hold a key for every device of the run (and for the external
    ``controller``, ``controller/<name>``, in dispatch mode external). Without a keystore the run
    authenticates with a per-run one unless ``authenticate: false``."""
    at = ("security",)
    raw = ctx.mapping(value if value is not None else {}, at, _SECURITY_KEYS)
    authenticate = True
    if "authenticate" in raw:
        authenticate = ctx.boolean(raw["authenticate"], at + ("authenticate",))
    keystore: Path | None = None
    if raw.get("keystore") is not None:
        spec = ctx.string(raw["keystore"], at + ("keystore",))
        if not spec.strip():
            raise ctx.error(at + ("keystore",), "must name a keystore file (omit it for a keystore made for each "
                                                "run; security.authenticate: false for no authentication)")
        if spec.strip().lower() in ("none", "off", "false", "no"):
            raise ctx.error(at + ("keystore",), f"{spec!r} is taken as a file name; for no authentication write "
                                                "security.authenticate: false")
        if not authenticate:
            raise ctx.error(at + ("authenticate",), "false, but security.keystore names a keystore: remove one of "
                                                    "the two")
        candidate = Path(os.path.expanduser(spec))
        keystore = (candidate if candidate.is_absolute() else path.resolve().parent / candidate).resolve()
    if "require_auth" in raw:
        require_auth = ctx.boolean(raw["require_auth"], at + ("require_auth",))
        if require_auth and not authenticate:
            raise ctx.error(at + ("require_auth",), "true, but security.authenticate is false: nothing would sign "
                                                    "the commands")
        if not require_auth and authenticate and keystore is None:
            raise ctx.error(at + ("require_auth",), "false (transition mode) needs security.keystore (or pvq run "
                                                    "--keys FILE): the keystore made for each run always requires "
                                                    "tags; for no authentication write security.authenticate: false")
    else:
        require_auth = authenticate
    operators = _read_operators(raw.get("operators"), at + ("operators",), meter_buses, ctx)
    if operators is not None and not authenticate:
        raise ctx.error(at + ("operators",), "given, but security.authenticate is false: no request is signed, so "
                                             "no operator can be told apart")
    if keystore is not None and read_keystore:
        try:
            store = load_keystore(keystore)
        except KeystoreError as exc:
            raise ctx.error(at + ("keystore",), one_line(exc)) from None
        devices = device_names((p.bus for p in plants), meter_buses)
        devices += [operator_device(op) for op, _ in operators or ()]
        devices += [controller_device(controller)] if controller else []
        missing = store.missing(devices)
        if missing:
            option = f" --controller {controller}" if controller else ""
            raise ctx.error(at + ("keystore",), f"{keystore} has no key for {', '.join(missing)} (the run needs "
                                                f"{', '.join(devices)}); create one with `pvq keys create {name} "
                                                f"--out {keystore}{option}`")
    return SecuritySpec(keystore=keystore, require_auth=require_auth, authenticate=authenticate,
                        operators=operators)


def _read_operators(value: Any, at: tuple, meter_buses: Sequence[int],
                    ctx: FieldReader) -> tuple[tuple[str, tuple[int, ...]], ...] | None:
    """``operators: {alice: [4, 6], bob: [6]}``: who may operate the breakers of which meters (by bus); None
    when absent (every operator of the keystore may operate every breaker)."""
    if value is None:
        return None
    if not isinstance(value, dict) or not value:
        raise ctx.error(at, "must map operator names to the buses of the meters they may operate, e.g. "
                            "{alice: [4, 6]}")
    out = []
    for name, buses in value.items():
        where = at + (str(name),)
        try:
            operator_device(str(name))
        except ValueError as exc:
            raise ctx.error(where, str(exc)) from None
        entries = ctx.sequence(buses, where, "meter buses")
        numbers = []
        for k, bus in enumerate(entries):
            number = ctx.integer(bus, where + (k,))
            if number not in meter_buses:
                raise ctx.error(where + (k,), f"bus {number} has no load meter (meters at: "
                                              f"{', '.join(map(str, meter_buses)) or 'none'})")
            numbers.append(number)
        out.append((str(name), tuple(numbers)))
    return tuple(out)
