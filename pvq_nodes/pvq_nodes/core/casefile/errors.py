"""The error a case file raises, and the reading context that makes errors name their file.

Every problem in a file is a :class:`CaseFileError` naming the file, the line and the field.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


class CaseFileError(ValueError):
    """A case file that cannot be read (or a network that cannot be written).

    :ivar path: the file, as given.
    :ivar line: 1-based line number, or ``None`` when the problem is not on one line.
    :ivar field: the field or section concerned (``"bus load MW"``, ``"mpc.branch"``), or ``None``.
    :ivar message: what is wrong, naming the offending value.

    ``str()`` is one line: ``"<path>:<line>: <field>: <message>"`` (parts that are ``None`` are left out).
    """

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None, line: int | None = None,
                 field: str | None = None) -> None:
        self.message = " ".join(str(message).split())
        self.path = os.fspath(path) if path is not None else None
        self.line = line
        self.field = field
        super().__init__(self._format())

    def _format(self) -> str:
        where = self.path if self.path is not None else "<case>"
        if self.line is not None:
            where += f":{self.line}"
        parts = [where]
        if self.field:
            parts.append(self.field)
        parts.append(self.message)
        return ": ".join(parts)

    def __str__(self) -> str:
        return self._format()

    def __reduce__(self):  # keep the attributes through pickling (multiprocessing, pytest-xdist)
        return (self.__class__, (self.message, self.path, self.line, self.field))


def _show(text: str, limit: int = 40) -> str:
    """``text`` quoted for a message, shortened."""
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return repr(text)


@dataclass
class _Context:
    """The file being read, so that helpers can raise errors that name it."""

    path: Path

    def error(self, message: str, line: int | None = None, field_name: str | None = None) -> CaseFileError:
        return CaseFileError(message, self.path, line, field_name)
