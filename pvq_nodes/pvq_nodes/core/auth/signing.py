"""The sender's signer and the receiver's verifier of core commands and setpoints.

:class:`CommandSigner` (the dispatcher) tags a :class:`~pvq_nodes.core.command_gate.Command` with the key of
its target inverter and a :class:`~pvq_nodes.core.command_gate.Setpoint` with the substation's.
:class:`CommandVerifier` (a device) answers only "was this made by the holder of our key, unchanged?": ``None``
or a reason starting with ``"unauthenticated:"`` or ``"forged:"``; ordering, expiry and replay are the gates'
(:mod:`pvq_nodes.core.command_gate`). Neither ever sees a ROS message. No ROS.
"""

from __future__ import annotations

from typing import Any

from ..command_gate import Command, Setpoint
from .keystore import SUBSTATION_DEVICE, Keystore, _check_key, controller_device, inverter_device, parse_session_id
from .tags import (TAG_BYTES, _tag_bytes, command_fields, command_tag, curve_fields, curve_tag, setpoint_fields,
                   setpoint_tag, verify_command, verify_curve, verify_setpoint)

__all__ = ["REASON_MISMATCH", "REASON_MISMATCH_SESSION", "REASON_NO_TAG", "CommandSigner", "CommandVerifier"]

#: Refusal reasons of :class:`CommandVerifier`; each starts with its category and a colon.
REASON_NO_TAG = "unauthenticated: no auth_tag"
REASON_MISMATCH = "forged: HMAC mismatch"
#: :data:`REASON_MISMATCH` of a verifier with a session key: a genuine tag of another run fails the same way
REASON_MISMATCH_SESSION = REASON_MISMATCH + " (or signed for another run/session)"


class CommandSigner:
    """The dispatcher's side: tags for every device of a keystore.

    A command for bus ``N`` is tagged with the key of ``inverter/bus<N>``, a setpoint with the key of
    ``substation``; a device without a key is an :class:`~pvq_nodes.core.auth.keystore.UnknownDeviceError`.
    Give it the keystore of the run's session (:meth:`Keystore.for_session`) to make tags that verify only in
    that run. ``controller``: the signer of external controller ``controller/<name>``
    (:func:`~pvq_nodes.core.auth.keystore.controller_device`), which tags everything with that one key.
    """

    def __init__(self, keystore: Keystore, controller: str = "") -> None:
        self._keystore = keystore
        self._controller = controller_device(controller) if controller else ""
        if self._controller:
            keystore.key(self._controller)          # UnknownDeviceError now rather than at the first command

    @property
    def keystore(self) -> Keystore:
        return self._keystore

    def command_tag(self, command: Command) -> bytes:
        """The tag of ``command`` (its ``auth_tag`` is not looked at)."""
        device = self._controller or inverter_device(command.target_bus)
        return command_tag(self._keystore.key(device), **command_fields(command))

    def setpoint_tag(self, setpoint: Setpoint) -> bytes:
        """The tag of ``setpoint`` (its ``auth_tag`` is not looked at)."""
        return setpoint_tag(self._keystore.key(self._controller or SUBSTATION_DEVICE), **setpoint_fields(setpoint))

    def sign_command(self, command: Command) -> Command:
        """``command`` with its ``auth_tag`` set."""
        return command.with_auth_tag(self.command_tag(command))

    def sign_curve(self, curve: Any) -> Any:
        """A :class:`~pvq_nodes.core.volt_var_curve.CurveUpdate` with its ``auth_tag`` set (the target inverter's
        key, as its commands)."""
        device = self._controller or inverter_device(curve.target_bus)
        return curve.with_auth_tag(curve_tag(self._keystore.key(device), **curve_fields(curve)))

    def sign_setpoint(self, setpoint: Setpoint) -> Setpoint:
        """``setpoint`` with its ``auth_tag`` set."""
        return setpoint.with_auth_tag(self.setpoint_tag(setpoint))


class CommandVerifier:
    """A receiving device's authentication hook: is this command made by the holder of our key, unchanged?

    :param key: the device's key (:meth:`Keystore.key`), or ``None``: authentication not required, every
        command passes (a tag, if present, is not looked at).
    :param kind: ``"qcmd"`` (inverters: :meth:`check_command`) or ``"setpoint"`` (the feeder solver's
        substation regulator: :meth:`check_setpoint`).
    :param allow_untagged: transition mode (``require_auth: false`` with a keystore): a command without a tag
        passes, one with a tag must verify. Ignored without a key.
    :param session: the session id ``key`` belongs to (``""`` = a long-term key); the key is used as given, the
        id only makes a mismatch say it may be a tag of another run (:data:`REASON_MISMATCH_SESSION`).
    """

    def __init__(self, key: bytes | None, *, kind: str = "qcmd", allow_untagged: bool = False,
                 session: str = "") -> None:
        if kind not in ("qcmd", "setpoint"):
            raise ValueError(f"kind must be 'qcmd' or 'setpoint', got {kind!r}")
        parse_session_id(session)
        self._session = session
        self._key = None if key is None else _check_key(key)
        self._kind = kind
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

    def check_command(self, command: Command) -> str | None:
        """``None`` when ``command`` may go on to the gate, else the refusal reason (:data:`REASON_NO_TAG`,
        :data:`REASON_MISMATCH`, ``"forged: auth_tag is N bytes, expected 32"`` or ``"forged: auth_tag is not a
        byte string (T)"``): the ``verifier`` hook of :class:`~pvq_nodes.core.command_gate.CommandGate`.

        :raises TypeError: a verifier of setpoints (``kind="setpoint"``).
        """
        if self._kind != "qcmd":
            raise TypeError("this verifier checks setpoints (kind 'setpoint'), not commands")
        return self._check(command.auth_tag, verify_command, command_fields(command))

    def check_curve(self, curve: Any) -> str | None:
        """:meth:`check_command` of a Volt-VAR curve (an inverter's verifier checks both, with the same key): the
        ``verifier`` hook of :class:`~pvq_nodes.core.volt_var_curve.CurveGate`.

        :raises TypeError: a verifier of setpoints.
        """
        if self._kind != "qcmd":
            raise TypeError("this verifier checks setpoints (kind 'setpoint'), not curves")
        return self._check(curve.auth_tag, verify_curve, curve_fields(curve))

    def check_setpoint(self, setpoint: Setpoint) -> str | None:
        """:meth:`check_command` of a ``Setpoint``: the ``verifier`` hook of
        :class:`~pvq_nodes.core.command_gate.SetpointGate`.

        :raises TypeError: a verifier of commands (``kind="qcmd"``).
        """
        if self._kind != "setpoint":
            raise TypeError("this verifier checks commands (kind 'qcmd'), not setpoints")
        return self._check(setpoint.auth_tag, verify_setpoint, setpoint_fields(setpoint))

    def _check(self, raw: Any, verify: Any, fields: dict[str, Any]) -> str | None:
        if self._key is None:
            return None
        if raw is None or (not isinstance(raw, (int, float)) and hasattr(raw, "__len__") and len(raw) == 0):
            return None if self._allow_untagged else REASON_NO_TAG
        tag = _tag_bytes(raw)
        if tag is None:
            return f"forged: auth_tag is not a byte string ({type(raw).__name__})"
        if len(tag) != TAG_BYTES:
            return f"forged: auth_tag is {len(tag)} bytes, expected {TAG_BYTES}"
        if verify(self._key, tag, **fields):
            return None
        return REASON_MISMATCH_SESSION if self._session else REASON_MISMATCH
