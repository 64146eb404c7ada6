"""The dispatcher's log names, for an input it never received, how many writers of its topic DDS discovery
shows it: 0 = the device is not discovered, 1 or more = discovered yet nothing delivered (issue 15: a restarted
dispatcher that never heard one inverter; the note tells the two apart).

A real opf_dispatcher_node process and the rig of ``test_dispatcher_links``: Bus3's telemetry writer exists
but never publishes, and the dispatcher also monitors a Bus2 meter that has no writer at all.
"""

from __future__ import annotations

import re

import pytest

pytest.importorskip("rclpy")

from tests.ros.test_dispatcher_links import RUN_TIMEOUT_S, dispatcher_and_rig  # noqa: E402

pytestmark = pytest.mark.ros

NOTE = re.compile(r"publishers in the DDS graph: ([^)]*)\)")


def test_missing_inputs_are_logged_with_their_discovered_writers(processes, ros_domain, tmp_path):
    with dispatcher_and_rig(processes, ros_domain, tmp_path, monitored_loads=[4, 6, 2]) as (dispatcher, rig):
        rig.silence(3)

        def noted() -> bool:
            return NOTE.search(dispatcher.stderr) is not None

        rig.run_until(noted, RUN_TIMEOUT_S, "a dispatch that notes its missing inputs", dispatcher)
        counts = dict(item.rsplit(" ", 1) for item in NOTE.search(dispatcher.stderr).group(1).split(", "))
    assert counts == {"/inverter/bus3/telemetry": "1", "/meter/bus2/telemetry": "0"}, counts
