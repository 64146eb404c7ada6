"""The ROS contract of ``dispatch.mode: external``, done for a Python controller node (docs/controllers.md).

:func:`read_contract` reads and checks a run's ``controller.json``. :class:`ControllerLink` gives a node of the
user's what pvq's own dispatcher has: one Qcmd writer per plant and the setpoint writer with the QoS the devices
request (:data:`~pvq_nodes.ros.qos.COMMAND_WRITER_QOS` with the contract's deadline and lease), the commands
signed with the controller's key of the run's session, and a loud error for every reader that cannot take them. A controller in another language does
the same from the doc; this module is the reference it is tested against.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from pvq_msgs.msg import ReactivePowerCommand, VoltageSetpoint
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node

from pvq_nodes.core.auth import CommandSigner, KeystoreError, open_keystore
from pvq_nodes.core.command_gate import Command, Setpoint

from .command_wire import command_msg, setpoint_msg
from .qos import COMMAND_WRITER_QOS, with_deadline

__all__ = ["ContractError", "ControllerLink", "read_contract"]

_FORMAT = "pvq-controller-contract"
_VERSION = 1


class ContractError(ValueError):
    """A ``controller.json`` that cannot be used; the message names the file and the field."""


def read_contract(path: str | Path) -> dict[str, Any]:
    """The contract of a run (``<run>/controller.json``, written by ``pvq run`` in dispatch mode external).

    :raises ContractError: a file that is missing, not JSON, of another format or version, or without a field
        the link needs.
    """
    where = Path(path)
    try:
        data = json.loads(where.read_text())
    except OSError as exc:
        raise ContractError(f"{where}: cannot read the run's controller contract: {exc.strerror}") from None
    except ValueError as exc:
        raise ContractError(f"{where}: not JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise ContractError(f"{where}: format: not a {_FORMAT} file")
    if data.get("version") != _VERSION:
        raise ContractError(f"{where}: version: {data.get('version')!r}, this pvq reads version {_VERSION}")
    for key in ("controller", "domain_id", "authentication", "timing", "plants", "setpoint"):
        if key not in data:
            raise ContractError(f"{where}: {key}: missing")
    return data


class ControllerLink:
    """The writers of an external controller, bound to one run's contract.

    :param node: the controller's node; its name must be the contract's ``controller`` (the devices guard
        their command topics against other writers) and it should run on sim time (``use_sim_time``: the
        issue times are the run's ``/clock``).
    :param contract: a :func:`read_contract` mapping, or the path of ``controller.json``.
    :raises ContractError: a node of another name, or a keystore that cannot be opened or lacks the key.
    """

    def __init__(self, node: Node, contract: Mapping[str, Any] | str | Path) -> None:
        data = read_contract(contract) if isinstance(contract, (str, Path)) else dict(contract)
        name = str(data["controller"])
        if node.get_name() != name:
            raise ContractError(f"the node is named {node.get_name()!r}, the run expects controller {name!r}")
        self.node = node
        self.contract = data
        self.valid_for_s = float(data["timing"]["command_valid_for_s"])
        qos = data.get("qos") or {}
        deadline_s, lease_s = float(qos.get("deadline_s", 0.0)), float(qos.get("liveliness_lease_s", 0.0))
        self.qos = (with_deadline(COMMAND_WRITER_QOS, deadline_s, lease_s if lease_s > 0.0 else None)
                    if deadline_s > 0.0 else COMMAND_WRITER_QOS)
        self.signer = self._signer(data["authentication"], name)
        self._sequence = 0
        self._unheard: set[str] = set()
        self._pubs = {int(p["bus"]): self._publisher(ReactivePowerCommand, str(p["command"]))
                      for p in data["plants"]}
        self._setpoint_pub = self._publisher(VoltageSetpoint, str(data["setpoint"]))

    @staticmethod
    def _signer(auth: Mapping[str, Any], name: str) -> CommandSigner | None:
        if not auth.get("enabled"):
            return None
        try:
            keystore = open_keystore(str(auth["keystore"]))
            if keystore is None:
                raise ContractError("authentication.keystore: none given, but authentication is enabled")
            return CommandSigner(keystore.for_session(str(auth.get("session") or "")), controller=name)
        except (KeystoreError, KeyError, ValueError) as exc:
            if isinstance(exc, ContractError):
                raise
            raise ContractError(f"authentication: {exc}") from None

    def _publisher(self, msg_type: Any, topic: str) -> Any:
        events = PublisherEventCallbacks(incompatible_qos=lambda event, t=topic: self._on_incompatible(t, event))
        return self.node.create_publisher(msg_type, topic, self.qos, event_callbacks=events)

    def _on_incompatible(self, topic: str, event: Any) -> None:
        """A reader of ``topic`` that requests QoS this writer does not offer: it hears nothing from us."""
        policy = getattr(event.last_policy_kind, "name", str(event.last_policy_kind))
        self._unheard.add(topic)
        self.node.get_logger().error(f"a reader of {topic} cannot take this controller's QoS ({policy}): it "
                                     f"does not hear these commands")

    @property
    def plant_buses(self) -> tuple[int, ...]:
        return tuple(self._pubs)

    @property
    def unheard_topics(self) -> set[str]:
        """Topics on which a reader reported QoS it cannot take from us (an error was logged for each)."""
        return set(self._unheard)

    def send(self, q_mvar: Mapping[int, float], v_substation_pu: float | None = None) -> int:
        """Issue one dispatch now (sim time): a Qcmd to every plant named in ``q_mvar`` (generator convention)
        and, when given, the substation setpoint; all with the next sequence number, which is returned.

        :raises KeyError: a bus that is not a plant of the run.
        """
        now_ns = int(self.node.get_clock().now().nanoseconds)
        self._sequence += 1
        seq = self._sequence
        for bus, q in q_mvar.items():
            pub = self._pubs[int(bus)]
            command = Command(target_bus=int(bus), q_mvar=float(q), sequence=seq, issue_time_ns=now_ns,
                              valid_for_s=self.valid_for_s, dispatch_id=seq, stamp_ns=now_ns)
            pub.publish(command_msg(self.signer.sign_command(command) if self.signer else command))
        if v_substation_pu is not None:
            setpoint = Setpoint(v_pu=float(v_substation_pu), sequence=seq, issue_time_ns=now_ns,
                                valid_for_s=self.valid_for_s, dispatch_id=seq)
            self._setpoint_pub.publish(setpoint_msg(self.signer.sign_setpoint(setpoint) if self.signer
                                                    else setpoint))
        return seq
