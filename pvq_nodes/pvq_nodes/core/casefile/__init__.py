"""Feeder case files: IEEE Common Data Format and MATPOWER version 2, read into and written from a Network.

:func:`read_case` takes a shipped case name (:func:`shipped_cases`) or a path and reads it in the format of
its extension; every problem in a file raises :class:`CaseFileError` naming the file, line and field. The
writers export a :class:`~pvq_nodes.core.network.Network` so that reading the file back gives the same
network. Units follow :mod:`pvq_nodes.core.network` (MW / Mvar, impedances in per unit on the MVA base).
"""

from .cases import read_case, shipped_cases
from .cdf import CDF_SUFFIXES, read_cdf, write_cdf
from .errors import CaseFileError
from .matpower import MATPOWER_SUFFIXES, read_matpower, write_matpower

__all__ = [
    "CDF_SUFFIXES",
    "MATPOWER_SUFFIXES",
    "CaseFileError",
    "read_case",
    "read_cdf",
    "read_matpower",
    "shipped_cases",
    "write_cdf",
    "write_matpower",
]
