"""One error type for bad input: it always names the file, and the case/row/field when known."""

from __future__ import annotations

from pathlib import Path


def printable(text, *, collapse: bool = True) -> str:
    """``text`` on one line with nothing a terminal or a log would act on.

    Runs of whitespace (newlines, tabs) become one space (``collapse=False``, for an id:
    they are escaped too); any other control or non-printable character (an ESC sequence,
    a bell, a bidi override) is written as a Python escape (``\\x1b``), so a hostile file
    name cannot drive the terminal that prints it nor the table that stores it.  Printable
    non-ASCII text (``µm``) is kept.
    """
    s = " ".join(str(text).split()) if collapse else str(text)
    if s.isprintable():
        return s
    return "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in s)


class CrestInputError(Exception):
    """Bad input.  ``str(err)`` is a single line: ``file: case …: row …: field …: message``."""

    def __init__(self, file, message: str, *, field: str | None = None, case: str | None = None, row: int | None = None):
        self.file = str(file) if file is not None else None
        self.message = printable(message)
        self.field = field
        self.case = case
        self.row = row
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = []
        if self.file:
            parts.append(printable(Path(self.file).as_posix()))
        if self.case is not None:
            parts.append(f"case {self.case!r}")
        if self.row is not None:
            parts.append(f"row {self.row}")
        if self.field is not None:
            parts.append(f"field {self.field!r}")
        parts.append(self.message)
        return ": ".join(parts)
