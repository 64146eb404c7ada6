"""``pvq keys``: the keystore of authenticated commands (one HMAC-SHA256 key per commanded device).

    pvq keys create SCENARIO [--out PATH] [--force] [--operator NAME] [--controller NAME]
                                                      a new key for every device of the scenario
    pvq keys show PATH [--json]                       device names and key fingerprints (never the keys)
    pvq keys check PATH SCENARIO                      every device of the scenario has a key

The devices are ``inverter/bus<N>`` for each plant and ``substation``; ``create`` writes mode 0600 and replaces
no file without ``--force``. Exit codes: 0 success; 1 ``check`` found devices without a key; 2 bad usage,
scenario or keystore.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pvq_nodes.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    keys = subparsers.add_parser("keys", help="keystore of authenticated commands: create, show, check",
                                 description="Per-device HMAC-SHA256 keys with which the dispatcher signs "
                                             "Qcmds and setpoints and the devices verify them.")
    sub = keys.add_subparsers(dest="keys_command", metavar="ACTION", parser_class=type(keys))
    sub.required = True

    create = sub.add_parser("create", help="a new key for every device of a scenario",
                            description="Write a new keystore with a random 256-bit key for every device of "
                                        "SCENARIO (inverter/bus<N> for each plant, meter/bus<N> for each metered "
                                        "load, substation) and each operator, mode 0600.")
    create.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or a scenario YAML path")
    create.add_argument("--out", type=Path, default=None, metavar="PATH",
                        help="keystore file (default: <scenario name>.keys.json in the current folder)")
    create.add_argument("--force", action="store_true", help="replace an existing keystore file")
    create.add_argument("--operator", action="append", default=None, metavar="NAME",
                        help="an operator who may sign breaker requests (keystore entry operator/NAME; repeat "
                             "for more; default: one named 'operator')")
    create.add_argument("--controller", action="append", default=None, metavar="NAME",
                        help="an external controller that signs Qcmds and setpoints (keystore entry "
                             "controller/NAME, NAME its ROS node name; dispatch.mode external; repeat for more)")
    create.set_defaults(func=run_create)

    show = sub.add_parser("show", help="device names and key fingerprints (never the keys)",
                          description="List the devices of a keystore with the fingerprint of each key "
                                      "(first 8 bytes of its SHA-256). The keys themselves are never printed.")
    show.add_argument("path", type=Path, metavar="PATH", help="keystore file")
    show.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    show.set_defaults(func=run_show)

    check = sub.add_parser("check", help="every device of a scenario has a key",
                           description="Check that the keystore has a key for every device of SCENARIO.")
    check.add_argument("path", type=Path, metavar="PATH", help="keystore file")
    check.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or a scenario YAML path")
    check.set_defaults(func=run_check)


def _scenario_devices(spec: str) -> tuple[str, list[str]]:
    """The scenario's name and its devices; a bad scenario is a :class:`CliError`."""
    from pvq_nodes.core.auth import controller_device, device_names
    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    try:
        # the scenario's own security.keystore may be the very file being created: do not read it here
        scenario = load_scenario(spec, read_keystore=False)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    external = scenario.dispatch.external            # dispatch.mode external: its controller signs
    return scenario.name, (device_names(scenario.plant_buses, scenario.meter_buses)
                           + ([controller_device(external)] if external else []))


def _load(path: Path):
    from pvq_nodes.core.auth import KeystoreError, load_keystore
    try:
        return load_keystore(path)
    except KeystoreError as exc:
        raise CliError(str(exc)) from None


def run_create(args: argparse.Namespace) -> int:
    from pvq_nodes.core.auth import KeystoreError, controller_device, create_keystore

    from pvq_nodes.core.auth.operators import DEFAULT_OPERATOR, operator_device

    name, devices = _scenario_devices(args.scenario)
    try:
        devices += [operator_device(op) for op in dict.fromkeys(args.operator or [DEFAULT_OPERATOR])]
    except ValueError as exc:
        raise CliError(f"--operator: {exc}") from None
    try:
        devices += [d for d in dict.fromkeys(controller_device(n) for n in args.controller or []) if d not in devices]
    except ValueError as exc:
        raise CliError(f"--controller: {exc}") from None
    out = args.out if args.out is not None else Path(f"{name}.keys.json")
    if out.exists() and not args.force:
        raise CliError(f"{out}: already exists; refusing to overwrite it (its keys may be in use): remove it "
                       "or pass --force")
    try:
        keystore = create_keystore(out, devices, overwrite=args.force)
    except KeystoreError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {out} (mode 600): {len(devices)} keys for scenario {name!r}")
    for device in devices:
        print(f"  {device:<24} {keystore.fingerprint(device)}")
    return 0


def run_show(args: argparse.Namespace) -> int:
    keystore = _load(args.path)
    if args.json:
        print(json.dumps({"path": str(args.path), "created": keystore.created,
                          "devices": {device: keystore.fingerprint(device) for device in keystore.devices}}))
        return 0
    print(f"{args.path}: {len(keystore.devices)} keys, created {keystore.created}")
    print(f"  {'device':<24} fingerprint (SHA-256, first 8 bytes)")
    for device in keystore.devices:
        print(f"  {device:<24} {keystore.fingerprint(device)}")
    return 0


def run_check(args: argparse.Namespace) -> int:
    keystore = _load(args.path)
    name, devices = _scenario_devices(args.scenario)
    missing = keystore.missing(devices)
    if missing:
        print(f"pvq keys check: {args.path} has no key for {', '.join(missing)} (scenario {name!r} needs "
              f"{', '.join(devices)}); create a keystore for it with `pvq keys create {args.scenario} --force`",
              file=sys.stderr)
        return 1
    from pvq_nodes.core.auth.operators import OPERATOR_PREFIX, operators_of

    extra = sorted(d for d in set(keystore.devices) - set(devices) if not d.startswith(OPERATOR_PREFIX))
    note = f" ({len(extra)} further: {', '.join(extra)})" if extra else ""
    operators = operators_of(keystore)
    print(f"{args.path}: a key for every device of scenario {name!r}: {', '.join(devices)}{note}; operators: "
          f"{', '.join(operators) or 'none (nobody can sign a breaker request)'}")
    return 0
