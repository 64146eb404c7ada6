"""Reading bags: :func:`read_bag_info` and :func:`read_messages`, for closed bags and for crashed ones.

A closed bag is read with rosbags' ``AnyReader``; one whose writer did not close it record by record
(:func:`pvq_nodes.ros.bag.mcap_scan.scan_mcap`), every complete message up to the truncation point, with
:func:`pvq_nodes.ros.bag.recover.recover_bag` rebuilding its metadata.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Sequence

from .errors import BagError, BagFormatError
from .info import METADATA_FILE, BagInfo, bag_folder, read_metadata
from .mcap_scan import mcap_is_closed, scan_mcap
from .recover import recover_bag
from .typestore import embedded_typestore, make_typestore

if TYPE_CHECKING:  # pragma: no cover - typing only
    from rosbags.typesys.store import Typestore


def read_bag_info(path: str | Path) -> BagInfo:
    """The bag's summary: its ``metadata.yaml`` (rosbag2 versions 1-9), else rebuilt by :func:`recover_bag`.

    :raises BagNotFoundError: no such path.
    :raises BagFormatError: unreadable ``metadata.yaml``, or neither it nor an ``.mcap`` file in the folder.
    :raises BagNotClosedError: no ``metadata.yaml`` and an MCAP file without a single complete record.
    """
    folder = bag_folder(path)
    metafile = folder / METADATA_FILE
    if not metafile.is_file():
        return recover_bag(folder).info
    return read_metadata(folder)


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: the raw CDR bytes, with the bag's typestore able to decode them.

    ``publish_time_ns`` is the MCAP publish time (the DDS source timestamp when the recorder stored it) when
    the bag was read record by record (a recovered bag), None through rosbags' reader (see :func:`scan_mcap`).
    """

    topic: str
    msgtype: str
    timestamp_ns: int
    rawdata: bytes
    publish_time_ns: int | None = None


class EmbeddedReader:
    """The part of ``rosbags.highlevel.AnyReader`` that :func:`read_messages` callers use, for recovered bags:
    ``deserialize(rawdata, msgtype)`` and ``typestore``, with the definitions embedded in the bag."""

    def __init__(self, typestore: Typestore) -> None:
        self.typestore = typestore

    def deserialize(self, rawdata: bytes, msgtype: str) -> object:
        try:
            return self.typestore.deserialize_cdr(rawdata, msgtype)
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for bad data
            raise BagFormatError(f"cannot decode a {msgtype} message: {type(exc).__name__}: {exc}") from exc


def read_messages(path: str | Path, topics: Sequence[str] | None = None, *,
                  scan: bool = False) -> Iterator[tuple[BagMessage, object]]:
    """Yield ``(message, reader)`` for every message of the bag (of ``topics`` when given), in time order.

    ``scan``: read an MCAP bag record by record (:func:`scan_mcap`) even when it is closed, as an unclosed one
    is; rosbags' reader parses every topic's QoS text when it opens a bag, which for the few hundred topics
    of a SimBench run took 3x the whole scan (benchmarks/RESULTS.md, "Real days").

    ``reader.deserialize(raw, msgtype)`` decodes with the definitions embedded in the bag (``reader`` is the
    open ``rosbags.highlevel.AnyReader``, or an :class:`EmbeddedReader` for a bag whose MCAP file was not
    closed: then every complete message up to the truncation point is read, see :func:`recover_bag`).
    Raises :class:`BagError` subclasses naming the bag.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    folder = bag_folder(path)
    info = read_bag_info(folder)  # clear errors for a missing / unreadable bag before rosbags' own
    known = {t.name for t in info.topics}
    if topics is not None:
        missing = [t for t in topics if t not in known]
        if missing:
            raise BagError(f"bag {folder} has no topic {', '.join(missing)} "
                           f"(topics: {', '.join(sorted(known)) or 'none'})")
    mcaps = [folder / name for name in info.files] if info.files else sorted(folder.glob("*.mcap"))
    unclosed = any(not mcap_is_closed(p) for p in mcaps if p.suffix == ".mcap")
    if info.storage_id == "mcap" and (scan or unclosed or not (folder / METADATA_FILE).is_file()):
        yield from _read_unclosed(folder, mcaps, topics)  # rosbags needs both a footer and metadata.yaml
        return
    try:
        with AnyReader([folder], default_typestore=make_typestore()) as reader:
            connections = reader.connections
            if topics is not None:
                connections = [c for c in connections if c.topic in topics]
            for connection, timestamp, rawdata in reader.messages(connections=connections):
                yield BagMessage(connection.topic, connection.msgtype, int(timestamp), bytes(rawdata)), reader
    except AnyReaderError as exc:
        raise BagFormatError(f"bag {folder}: {exc}") from exc


def _read_unclosed(folder: Path, mcaps: Sequence[Path], topics: Sequence[str] | None
                   ) -> Iterator[tuple[BagMessage, EmbeddedReader]]:
    if not mcaps:
        raise BagFormatError(f"bag {folder}: no .mcap file")
    missing = [p.name for p in mcaps if not p.is_file()]
    if missing:
        raise BagFormatError(f"bag {folder}: {', '.join(missing)} listed in {METADATA_FILE} but missing")
    scans = [scan_mcap(p, topics=topics, collect=True) for p in mcaps]
    reader = EmbeddedReader(embedded_typestore(c for s in scans for c in s.channels.values()))
    rows: list[BagMessage] = []
    for scan in scans:
        for message in scan.messages:
            channel = scan.channels[message.channel_id]
            rows.append(BagMessage(channel.topic, channel.msgtype, message.log_time_ns, message.data,
                                   message.publish_time_ns))
    rows.sort(key=lambda m: m.timestamp_ns)  # stable: file order among equal stamps, as rosbags' reader
    for row in rows:
        yield row, reader
