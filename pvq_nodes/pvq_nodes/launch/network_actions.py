"""The test hosts of a run (network namespaces) from the launcher's side: opened, changed at sim time, closed.

:class:`NetworkActions` executes ``faults.network.actions`` (link down/up, packet loss: on the SCADA domain's DDS
traffic only, :meth:`~.netns.TestHosts.set_link`) on the run's :class:`~.netns.TestHosts` at their sim time and
records each (docs/multi-host.md).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from pvq_nodes.core.fault_events import NetworkAction

from .netns import NetnsError, TestHosts, remove_stale
from .plan import RunPlan
from .process_faults import TIME_SLACK_S
from .supervisor import SupervisorError

__all__ = ["NetworkActions", "TestHostError", "close_test_hosts", "host_table", "open_test_hosts"]


class TestHostError(SupervisorError):
    """The test hosts of a run could not be made, or a network action failed (the run stops)."""

    __test__ = False  # not a pytest test class despite its name


class NetworkActions:
    """Executes ``faults.network.actions`` on the run's :class:`~.netns.TestHosts` at their sim time.

    :attr:`records` holds one JSON-ready record per action: ``index`` (in ``faults.network.actions``, sorted by
    time), ``at_s``, ``host``, ``link``, ``loss_pct`` (as scheduled), ``status`` (``done``, ``not reached``,
    ``skipped: ...`` for a host that does not run, ``failed: ...``), ``executed_at_s`` (the sim time the
    launcher had seen when it executed it) and ``wall_s`` (wall seconds since the launcher started).

    :param log: ``log(node, line)`` appends a marker line to a node's log.
    """

    def __init__(self, hosts: TestHosts, actions: Sequence[NetworkAction], *,
                 log: Callable[[str, str], None] = lambda _node, _line: None,
                 t0_monotonic_s: float | None = None) -> None:
        self._hosts = hosts
        self._actions = tuple(actions)
        self._log = log
        self._t0 = time.monotonic() if t0_monotonic_s is None else t0_monotonic_s
        self.records: list[dict[str, Any]] = []
        self._pending: list[int] = []
        for index, action in enumerate(self._actions):
            runs = action.host in hosts.hosts
            self.records.append({
                "index": index, "at_s": float(action.at_s), "host": action.host, "link": action.link,
                "loss_pct": None if action.loss_pct is None else float(action.loss_pct),
                "status": "not reached" if runs else f"skipped: {action.host} does not run in this run",
                "executed_at_s": None, "wall_s": None})
            if runs:
                self._pending.append(index)

    @staticmethod
    def describe(action: NetworkAction) -> str:
        """``link down``, ``loss 30 %``, ``link up, loss 0 %``."""
        parts = [f"link {action.link}"] if action.link is not None else []
        parts += [f"loss {action.loss_pct:g} %"] if action.loss_pct is not None else []
        return ", ".join(parts)

    def step(self, now_s: float | None) -> None:
        """Execute every action due at ``now_s`` (sim seconds; ``None``: time not known yet), in time order.

        :raises TestHostError: an ``ip``/``nft`` command failed (the record says ``failed: ...``).
        """
        if now_s is None:
            return
        while self._pending and self._actions[self._pending[0]].at_s <= now_s + TIME_SLACK_S:
            index = self._pending.pop(0)
            self._execute(index, now_s)

    def _execute(self, index: int, now_s: float) -> None:
        action, record = self._actions[index], self.records[index]
        record.update(executed_at_s=round(now_s, 6), wall_s=round(time.monotonic() - self._t0, 3))
        try:
            if action.link is not None:
                self._hosts.set_link(action.host, action.link == "up")
            if action.loss_pct is not None:
                self._hosts.set_loss(action.host, action.loss_pct)
        except (NetnsError, ValueError, KeyError) as exc:
            record["status"] = f"failed: {exc}"
            raise TestHostError(f"faults.network.actions[{index}] ({action.host}: {self.describe(action)} at "
                                f"{action.at_s:g} s) failed: {exc}") from None
        record["status"] = "done"
        first, last = self._hosts.scada_ports
        self._log(action.host, f"---- pvq run: {self.describe(action)} on this test host at t = {now_s:.3f} s sim "
                               f"(faults.network.actions[{index}]; SCADA domain {self._hosts.scada_domain_id}: "
                               f"UDP {first}-{last} only) ----")

    def finish(self) -> list[dict[str, Any]]:
        """The records at the end of the run."""
        return [dict(record) for record in self.records]


def open_test_hosts(plan: RunPlan, hosts: TestHosts, say: Callable[[str], None]) -> None:
    """Remove what crashed runs left, create the run's test hosts and mark each host's log with its address.

    :raises TestHostError: an ``ip`` command failed (whatever was made is removed by ``hosts.close()``).
    """
    try:
        remove_stale()
    except NetnsError as exc:  # another run's leftovers do not stop this run
        say(f"pvq run: warning: {exc}")
    try:
        hosts.open()
    except NetnsError as exc:
        raise TestHostError(f"cannot make the test hosts: {exc}") from None
    table = host_table(hosts)
    say(f"pvq run: test hosts on bridge {hosts.bridge} {hosts.address()}/{hosts.subnet.prefixlen}: "
                 + ", ".join(f"{node} {info['address']} ({info['namespace']})" for node, info in table.items()))
    for spec in plan.specs:
        if spec.name in table:
            info = table[spec.name]
            with open(spec.log_path, "ab") as log:
                log.write(f"---- pvq run: test host: network namespace {info['namespace']}, address "
                          f"{info['address']}/{hosts.subnet.prefixlen}, bridge {hosts.address()} ----\n".encode())


def close_test_hosts(hosts: TestHosts) -> str:
    """Remove the test hosts; '' when nothing is left, else the one-line failure."""
    try:
        hosts.close()
        left = hosts.remaining()
    except NetnsError as exc:
        return f"pvq run: {exc}"
    return f"pvq run: test hosts not removed: {', '.join(left)}" if left else ""


def host_table(hosts: TestHosts) -> dict[str, dict[str, str]]:
    """``{node: {"namespace", "address"}}`` of open test hosts ({} before they are open)."""
    if hosts.subnet is None:
        return {}
    return {node: {"namespace": hosts.namespace(node), "address": hosts.address(node)} for node in hosts.hosts}
