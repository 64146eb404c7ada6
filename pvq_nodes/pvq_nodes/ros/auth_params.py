"""The ``keystore`` and ``require_auth`` parameters, declared one way by every node that authenticates.

The dispatcher signs with the keystore, the inverters and the feeder solver verify with it
(:mod:`pvq_nodes.core.auth`); what they share is reading the two parameters and refusing an unusable keystore or
``require_auth`` without one, each as a :class:`~pvq_nodes.ros.node_main.NodeConfigError` naming the parameter.
"""

from __future__ import annotations

from rclpy.node import Node

from pvq_nodes.core.auth import CommandVerifier, Keystore, KeystoreError, UnknownDeviceError, open_keystore

from .params import config_error, declare_bool, declare_string

__all__ = ["declare_keystore", "declare_verifier"]


def declare_keystore(node: Node, *, path_doc: str, require_doc: str, without_keystore: str
                     ) -> tuple[str, Keystore | None, bool]:
    """Declare ``keystore`` and ``require_auth``; return ``(path, keystore or None, require_auth)``.

    :param path_doc: / :param require_doc: the parameters' descriptions.
    :param without_keystore: why ``require_auth`` without a keystore is refused (the end of its message).
    :raises NodeConfigError: an unusable keystore (``keystore``), or ``require_auth`` true without a keystore.
    """
    path = declare_string(node, "keystore", "", path_doc)
    require = declare_bool(node, "require_auth", False, require_doc)
    try:
        keystore = open_keystore(path)
    except KeystoreError as exc:
        raise config_error(node, "keystore", str(exc)) from None
    if keystore is None and require:
        raise config_error(node, "require_auth", f"is true but no keystore is given (parameter 'keystore'): "
                                                 f"{without_keystore}")
    return path, keystore, require


def declare_verifier(node: Node, device: str, kind: str = "qcmd") -> CommandVerifier | None:
    """The verifier of what ``device`` receives (``kind`` ``qcmd`` or ``setpoint``); None = no keystore, nothing
    is authenticated. With ``require_auth`` false a keystore checks only the tags that are present (transition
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
        return CommandVerifier.for_device(keystore, device, kind=kind, allow_untagged=not require)
    except UnknownDeviceError as exc:
        raise config_error(node, "keystore", str(exc)) from None
