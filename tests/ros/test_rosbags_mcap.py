"""pvq_nodes.ros.bag.rosbags_mcap: the rosbags internals the bag writer uses are there, and do what it needs.

Fails on a rosbags upgrade that renamed or removed one, with a message naming each missing name; the publish
times and the flush are checked with the ``mcap`` package's reader, independent of pvq's own scanner.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("mcap")

from pvq_nodes.ros.bag import BagWriter, make_typestore  # noqa: E402
from pvq_nodes.ros.bag import rosbags_mcap  # noqa: E402

T0_NS = 1_700_000_000_000_000_000


def test_every_rosbags_internal_the_writer_uses_is_there(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag", make_typestore()) as writer:
        assert rosbags_mcap.missing_internals(writer._writer) == []      # names what an upgrade took away


def test_the_check_names_what_is_missing() -> None:
    class Bare:
        """A writer without any of rosbags' Writer attributes."""

    missing = rosbags_mcap.missing_internals(Bare())
    assert "Writer.counts" in missing and any("not rosbags' McapWriter" in name for name in missing)


def test_publish_times_and_flushes_as_an_independent_reader_sees_them(tmp_path: Path) -> None:
    from rclpy.serialization import serialize_message

    from pvq_msgs.msg import VoltageSetpoint

    bag = tmp_path / "bag"
    writer = BagWriter(bag, make_typestore()).open()
    try:
        writer.add_topic("/substation/v_setpoint", "pvq_msgs/msg/VoltageSetpoint")
        for k in range(10):
            writer.write("/substation/v_setpoint", T0_NS + k * 1000, serialize_message(VoltageSetpoint(sequence=k)),
                         publish_time_ns=T0_NS + k * 1000 - 7 - k)
        writer.flush()
        flushed = (bag / "bag.mcap").read_bytes()     # the file as a SIGKILL would leave it: no summary yet
    finally:
        writer.close()
    for data in (flushed, (bag / "bag.mcap").read_bytes()):
        assert [log - publish for log, publish in _message_times(data)] == [7 + k for k in range(10)]


def _message_times(data: bytes) -> list[tuple[int, int]]:
    """(log_time, publish_time) of every message the ``mcap`` package reads from ``data`` before it ends."""
    import io

    from mcap.exceptions import EndOfFile
    from mcap.records import DataEnd, Message
    from mcap.stream_reader import StreamReader

    times = []
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Message):
                times.append((record.log_time, record.publish_time))
            elif isinstance(record, DataEnd):
                break
    except EndOfFile:           # a file without its summary (as a SIGKILL leaves it) ends after the last chunk
        pass
    return times
