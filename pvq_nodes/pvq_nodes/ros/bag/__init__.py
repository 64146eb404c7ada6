"""rosbag2 bags without rosbag2: write, inspect, recover and read MCAP bags through the pure-Python rosbags.

The package's public API is re-exported here; docs/bag.md describes what a crash leaves and how it is read.
"""

from .errors import (BagError, BagExistsError, BagFormatError, BagNotClosedError, BagNotFoundError,
                     UnknownMessageTypeError)
from .info import METADATA_FILE, BagInfo, TopicSummary, bag_folder, format_bag_info
from .mcap_scan import McapChannel, McapMessage, McapScan, mcap_is_closed, scan_mcap
from .reader import BagMessage, EmbeddedReader, read_bag_info, read_messages
from .recover import RecoveredBag, recover_bag
from .typestore import (cdr_leading_stamp_ns, embedded_typestore, ensure_msgtype, find_msg_file, leads_with_stamp,
                        make_typestore, pvq_msg_dir)
from .writer import BagWriter, being_written, qos_to_bag

__all__ = [
    "BagError", "BagExistsError", "BagFormatError", "BagInfo", "BagMessage", "BagNotClosedError",
    "BagNotFoundError", "BagWriter", "EmbeddedReader", "METADATA_FILE", "McapChannel", "McapMessage", "McapScan",
    "RecoveredBag", "TopicSummary", "UnknownMessageTypeError", "bag_folder", "being_written", "cdr_leading_stamp_ns",
    "embedded_typestore", "ensure_msgtype", "find_msg_file", "format_bag_info", "leads_with_stamp", "make_typestore",
    "mcap_is_closed", "pvq_msg_dir", "qos_to_bag", "read_bag_info", "read_messages", "recover_bag", "scan_mcap",
]
