"""The ``keystore``, ``require_auth`` and ``auth_session`` parameters, declared one way by every node that
authenticates.

The dispatcher signs commands and verifies telemetry with the keystore (:func:`declare_dispatcher_auth`), the
inverters and the feeder solver verify commands with it, the inverters and meters sign their telemetry
(:mod:`pvq_nodes.core.auth`); an unusable keystore, ``require_auth`` without one or a malformed session id is a
:class:`~pvq_nodes.ros.node_main.NodeConfigError` naming the parameter. ``auth_session`` (one per run, from
``pvq run``) binds the keystore to the run's session keys; ``""`` = the long-term keys. A node on a physics
plane (``node.physics``) that opens a keystore with the clock's key takes its real-time sim time from the clock's
authenticated beacons from then on (:meth:`pvq_nodes.ros.physics_plane.PhysicsPlane.authenticate_time`).
"""

from __future__ import annotations

from typing import NamedTuple

from rclpy.node import Node

from pvq_nodes.core.auth import (CONTROLLER_PREFIX, SESSION_ID_HEX_DIGITS, CommandSigner, CommandVerifier, Keystore, KeystoreError,
                                 TelemetrySigner, TelemetryVerifier, UnknownDeviceError, controller_device,
                                 device_names, inverter_device, meter_device, open_keystore)
from pvq_nodes.core.auth.exchange import ExchangeSigner, ExchangeVerifier
from pvq_nodes.core.auth.operators import BreakerAuthority

from pvq_nodes.core.auth.keystore import SUBSTATION_DEVICE
from pvq_nodes.core.auth.time_beacon import CLOCK_DEVICE
from pvq_nodes.core.names import NODE_OPF_DISPATCHER

from . import topics
from .params import config_error, declare_bool, declare_string

__all__ = ["AgentAuth", "SubstationAgentAuth", "declare_agent_auth", "declare_commander", "declare_device_auth",
           "declare_dispatcher_auth", "declare_estimator_auth", "declare_keystore", "declare_meter_auth",
           "declare_substation_agent_auth", "declare_verifier"]


class AgentAuth(NamedTuple):
    """A distributed controller agent's signers and verifiers (:func:`declare_agent_auth`)."""

    commands: CommandSigner
    messages: ExchangeSigner
    peers: ExchangeVerifier
    telemetry: TelemetryVerifier


class SubstationAgentAuth(NamedTuple):
    """The substation agent's signer of setpoints and verifier of the plants' messages."""

    commands: CommandSigner
    peers: ExchangeVerifier


def declare_commander(node: Node) -> tuple[str, str]:
    """Declare ``command_writer`` and ``command_key``: who commands this device. Returns ``(the node name its
    commands come from, the keystore entry that verifies them or "" for the device's own key)``; in dispatch
    mode external ``(NAME, "controller/NAME")`` (docs/controllers.md, "External controllers").

    :raises NodeConfigError: a ``command_key`` that is not ``controller/<node name>``.
    """
    writer = declare_string(node, "command_writer", NODE_OPF_DISPATCHER,
                            "node name of the only expected command writer (others are security events)")
    key = declare_string(node, "command_key", "", "keystore entry whose key verifies the commands ('' = this "
                                                  "device's own; controller/NAME in dispatch mode external)")
    if key:
        try:
            if controller_device(key.removeprefix(CONTROLLER_PREFIX)) != key:
                raise ValueError(f"must be {CONTROLLER_PREFIX}<node name>, got {key!r}")
        except ValueError as exc:
            raise config_error(node, "command_key", str(exc)) from None
    return writer, key


def declare_keystore(node: Node, *, path_doc: str, require_doc: str, without_keystore: str
                     ) -> tuple[str, Keystore | None, bool]:
    """Declare ``keystore``, ``require_auth`` and ``auth_session``; return ``(path, keystore or None,
    require_auth)``, the keystore holding the keys of the session (the long-term keys without one).

    :param path_doc: / :param require_doc: the parameters' descriptions.
    :param without_keystore: why ``require_auth`` without a keystore is refused (the end of its message).
    :raises NodeConfigError: an unusable keystore (``keystore``), ``require_auth`` true without a keystore, or
        a session id that is malformed or given without a keystore (``auth_session``).
    """
    path = declare_string(node, "keystore", "", path_doc)
    require = declare_bool(node, "require_auth", False, require_doc)
    session = declare_string(node, "auth_session", "",
                             f"session id of the run ({SESSION_ID_HEX_DIGITS} hex digits; tags are made with keys "
                             "derived from it, so tags of other runs fail; '' = the long-term keys)")
    try:
        keystore = open_keystore(path)
    except KeystoreError as exc:
        raise config_error(node, "keystore", str(exc)) from None
    if keystore is None and require:
        raise config_error(node, "require_auth", f"is true but no keystore is given (parameter 'keystore'): "
                                                 f"{without_keystore}")
    if session:
        if keystore is None:
            raise config_error(node, "auth_session", "is set but no keystore is given (parameter 'keystore'): "
                                                     "a session id needs the keys to derive the session keys from")
        try:
            keystore = keystore.for_session(session)
        except ValueError as exc:
            raise config_error(node, "auth_session", str(exc)) from None
    _authenticate_time(node, path, keystore)
    return path, keystore, require


def _authenticate_time(node: Node, path: str, keystore: Keystore | None) -> None:
    """With a keystore, the node's plane takes its time from the clock's beacons; said once per plane."""
    plane = getattr(node, "physics", None)
    if plane is None or not plane.drives(node) or keystore is None or plane.lockstep or plane.time_authenticated:
        return
    if plane.authenticate_time(keystore, node):
        node.get_logger().info(f"sim time from the clock's authenticated beacons ({topics.TIME_BEACON}); "
                               f"/clock is not read")
    elif not plane.time_warned:
        plane.time_warned = True
        node.get_logger().warning(f"keystore {path} has no key for {CLOCK_DEVICE!r} (made before the time beacon): "
                                  f"sim time is taken from /clock, unauthenticated; make a new keystore with "
                                  f"`pvq keys create`")


def declare_device_auth(node: Node, device: str, *, commands: bool, command_key: str = ""
                        ) -> tuple[CommandVerifier | None, TelemetrySigner | None]:
    """A field device's authentication: the verifier of the commands it receives (``commands``: an inverter;
    None for a meter; with the key of ``command_key`` when given, else the device's own) and the signer of its
    telemetry; both None without a keystore.

    :raises NodeConfigError: as :func:`declare_verifier`.
    """
    what = "commands and telemetry" if commands else "telemetry"
    _path, keystore, require = declare_keystore(
        node, path_doc=f"keystore file of authenticated {what}, absolute path ('' = none: nothing is "
                       f"authenticated)",
        require_doc="with a keystore: refuse untagged commands (false = transition mode: only tags that are "
                    "present are checked); the telemetry is signed whenever a keystore is given",
        without_keystore="nothing to check the tags with")
    if keystore is None:
        return None, None
    try:
        verifier = (CommandVerifier.for_device(keystore, command_key or device, kind="qcmd",
                                               allow_untagged=not require) if commands else None)
        return verifier, TelemetrySigner(keystore.key(device))
    except UnknownDeviceError as exc:
        raise config_error(node, "keystore", f"{exc} (a keystore made before telemetry was signed lacks the "
                                             f"meters: make a new one with `pvq keys create`)") from None


def declare_estimator_auth(node: Node, plant_buses: list[int], load_buses: list[int]) -> TelemetryVerifier | None:
    """The state estimator's check of the telemetry it estimates from, as the dispatcher's (None = no keystore:
    taken as it comes; ``require_auth`` false = untagged telemetry passes).

    :raises NodeConfigError: as :func:`declare_dispatcher_auth`.
    """
    held = _keystore_holding(
        node, [inverter_device(b) for b in plant_buses] + [meter_device(b) for b in load_buses],
        path_doc="keystore file with the key of every telemetry source, absolute path ('' = none: telemetry "
                 "is not verified)",
        require_doc="refuse untagged telemetry (needs a keystore)", without_keystore="nothing to verify tags with")
    if held is None:
        return None
    keystore, require = held
    return TelemetryVerifier.for_sources(keystore, plant_buses, load_buses, allow_untagged=not require)


def _keystore_holding(node: Node, devices: list[str], *, path_doc: str, require_doc: str,
                      without_keystore: str) -> tuple[Keystore, bool] | None:
    """:func:`declare_keystore`, and the check that it holds a key for each of ``devices``: ``(keystore,
    require_auth)``, or None without a keystore.

    :raises NodeConfigError: as :func:`declare_keystore`, or a device without a key (``keystore``).
    """
    path, keystore, require = declare_keystore(node, path_doc=path_doc, require_doc=require_doc,
                                               without_keystore=without_keystore)
    if keystore is None:
        return None
    missing = keystore.missing(devices)
    if missing:
        raise config_error(node, "keystore", f"{path} has no key for {', '.join(missing)} (make a new one with "
                                             f"`pvq keys create`)")
    return keystore, require


def declare_meter_auth(node: Node, device: str) -> tuple[TelemetrySigner | None, BreakerAuthority, bool]:
    """A load meter's authentication: the signer of its telemetry (None without a keystore), the check of the
    breaker requests it serves (with the keystore's operators; checks nothing without one) and whether
    untagged requests are refused (``require_auth``).

    :raises NodeConfigError: as :func:`declare_verifier`.
    """
    _path, keystore, require = declare_keystore(
        node, path_doc="keystore file of authenticated telemetry and breaker requests, absolute path ('' = "
                       "none: nothing is authenticated)",
        require_doc="with a keystore: refuse breaker requests not signed by an operator of the keystore (false "
                    "= transition mode: only tags that are present are checked); the telemetry is signed "
                    "whenever a keystore is given",
        without_keystore="nothing to check the tags with")
    if keystore is None:
        return None, BreakerAuthority(None), False
    try:
        return TelemetrySigner(keystore.key(device)), BreakerAuthority.for_keystore(keystore), require
    except UnknownDeviceError as exc:
        raise config_error(node, "keystore", f"{exc} (a keystore made before telemetry was signed lacks the "
                                             f"meters: make a new one with `pvq keys create`)") from None


def declare_verifier(node: Node, device: str, kind: str = "qcmd", command_key: str = "") -> CommandVerifier | None:
    """The verifier of what ``device`` receives (``kind`` ``qcmd`` or ``setpoint``; with the key of
    ``command_key`` when given, else the device's own); None = no keystore, nothing is authenticated. With ``require_auth`` false a keystore checks only the tags that are present (transition
    mode).

    :raises NodeConfigError: an unusable keystore or one without the device's key (``keystore``), or
        ``require_auth`` true without a keystore (``require_auth``).
    """
    what = "setpoints" if kind == "setpoint" else "commands"
    _path, keystore, require = declare_keystore(
        node, path_doc=f"keystore file of authenticated {what}, absolute path ('' = none: {what} are not "
                       f"authenticated)",
        require_doc=f"with a keystore: refuse untagged {what} (false = transition mode: only tags that are "
                    f"present are checked)",
        without_keystore="nothing to check the tags with")
    if keystore is None:
        return None
    try:
        return CommandVerifier.for_device(keystore, command_key or device, kind=kind, allow_untagged=not require)
    except UnknownDeviceError as exc:
        raise config_error(node, "keystore", str(exc)) from None


def declare_dispatcher_auth(node: Node, plant_buses: list[int], load_buses: list[int]
                            ) -> tuple[CommandSigner | None, TelemetryVerifier | None]:
    """The ``keystore`` and ``require_auth`` parameters as the signer of every command and the verifier of
    every plant's and monitored load's telemetry (both None = no keystore: commands go out unauthenticated,
    telemetry is taken as it comes). ``require_auth`` false = transition mode: untagged telemetry passes.

    :raises NodeConfigError: an unusable keystore, one without the key of a plant, a monitored meter or the
        substation (``keystore``), or ``require_auth`` true without a keystore (``require_auth``).
    """
    path, keystore, require = declare_keystore(
        node, path_doc="keystore file with the key of every commanded device and telemetry source, absolute path "
                       "('' = none: commands are not signed, telemetry is not verified)",
        require_doc="the devices refuse untagged commands and the dispatcher untagged telemetry (needs a "
                    "keystore; the dispatcher signs whenever it has one)",
        without_keystore="the devices would refuse every command")
    if keystore is None:
        return None, None
    devices = device_names(plant_buses, load_buses)
    missing = keystore.missing(devices)
    if missing:
        raise config_error(node, "keystore", f"{path} has no key for {', '.join(missing)} (needed: "
                                             f"{', '.join(devices)}; has: {', '.join(keystore.devices)}; "
                                             f"make a new one with `pvq keys create`)")
    return CommandSigner(keystore), TelemetryVerifier.for_sources(keystore, plant_buses, load_buses,
                                                                  allow_untagged=not require)


def declare_agent_auth(node: Node, bus: int, plant_buses: list[int], area_meters: list[int]) -> "AgentAuth | None":
    """A distributed controller agent's keys (None = no keystore: nothing signed or verified): it signs its
    plant's commands and its own messages with its plant's key, verifies its peers' messages with theirs and its
    area meters' telemetry with the meters'. ``require_auth`` false = untagged messages and telemetry pass.

    :raises NodeConfigError: as :func:`declare_dispatcher_auth`.
    """
    held = _keystore_holding(
        node, [inverter_device(b) for b in plant_buses] + [meter_device(b) for b in area_meters],
        path_doc="keystore file with the keys of every plant and of the area's meters, absolute path ('' = none: "
                 "nothing is signed or verified)",
        require_doc="refuse untagged agent messages and telemetry (needs a keystore)",
        without_keystore="the inverter would refuse every command")
    if held is None:
        return None
    keystore, require = held
    peers = {b: keystore.key(inverter_device(b)) for b in plant_buses if b != bus}
    return AgentAuth(CommandSigner(keystore), ExchangeSigner(keystore.key(inverter_device(bus))),
                     ExchangeVerifier(peers, allow_untagged=not require),
                     TelemetryVerifier.for_sources(keystore, [bus], area_meters, allow_untagged=not require))


def declare_substation_agent_auth(node: Node, plant_buses: list[int]) -> SubstationAgentAuth | None:
    """The substation agent's keys (None = no keystore): it signs the setpoint with the substation's key and
    verifies the plants' messages with theirs.

    :raises NodeConfigError: as :func:`declare_dispatcher_auth`.
    """
    held = _keystore_holding(
        node, [inverter_device(b) for b in plant_buses] + [SUBSTATION_DEVICE],
        path_doc="keystore file with the keys of every plant and of the substation, absolute path ('' = none: "
                 "nothing is signed or verified)",
        require_doc="refuse untagged agent messages (needs a keystore)",
        without_keystore="the feeder would refuse every setpoint")
    if held is None:
        return None
    keystore, require = held
    return SubstationAgentAuth(CommandSigner(keystore), ExchangeVerifier(
        {b: keystore.key(inverter_device(b)) for b in plant_buses}, allow_untagged=not require))
