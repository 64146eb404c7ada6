"""The errors of the bag helpers: one base class, :class:`BagError`, whose message names the bag or type."""

from __future__ import annotations


class BagError(Exception):
    """Base class of the bag helpers' errors; the message names the bag or the type concerned."""


class UnknownMessageTypeError(BagError):
    """No definition could be found for a message type (not in the typestore, no installed .msg file)."""


class BagExistsError(BagError):
    """The output folder of a new bag exists already; bags are never overwritten."""


class BagNotFoundError(BagError):
    """The bag folder (or file) does not exist."""


class BagNotClosedError(BagError):
    """The bag folder has no ``metadata.yaml`` and its MCAP file holds nothing that can be recovered."""


class BagFormatError(BagError):
    """``metadata.yaml`` is not a rosbag2 metadata file."""
