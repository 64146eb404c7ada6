"""The error every scenario reader raises, and the helpers that word its messages.

``str(ScenarioError)`` names the file, the field path and the line, e.g.
``variable_load.yaml: loads[1].schedule[0].at_s: must be within [0, duration_s = 2.0], got -1.0 (line 41)``.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["ScenarioError", "format_number", "one_line"]


class ScenarioError(ValueError):
    """A scenario file (or an override) that cannot be used.

    :ivar path: the scenario file (a :class:`~pathlib.Path`; for an unknown shipped name, that name).
    :ivar field: the field path, e.g. ``"loads[1].schedule[0].at_s"``; ``""`` for the file as a whole.
    :ivar message: what is wrong, naming the offending value.
    :ivar line: 1-based line of the field in the file when known, else ``None``.

    ``str()`` is ``"<file>: <field>: <message>"`` (``"<file>: <message>"`` without a field), followed by
    ``" (line N)"`` when the line is known.
    """

    def __init__(self, path: str | os.PathLike[str], field: str, message: str, line: int | None = None,
                 display: str | None = None) -> None:
        self.path = Path(os.fspath(path))
        self.field = field
        self.message = message
        self.line = line
        self.display = display if display is not None else os.fspath(path)
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [self.display]
        if self.field:
            parts.append(self.field)
        parts.append(self.message)
        text = ": ".join(parts)
        return f"{text} (line {self.line})" if self.line is not None else text

    def __reduce__(self):  # keep the attributes through pickling
        return (self.__class__, (self.path, self.field, self.message, self.line, self.display))


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (a case name may hold a newline; a ScenarioError never does)."""
    return " ".join(str(exc).split())


def format_number(value: float) -> str:
    """A number for a message, as the float the loader uses (``-1`` in the file reads ``-1.0``)."""
    return repr(float(value))
