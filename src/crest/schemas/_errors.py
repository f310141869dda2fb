"""One error type for bad input: it always names the file, and the case/row/field when known."""

from __future__ import annotations

from pathlib import Path


class CrestInputError(Exception):
    """Bad input.  ``str(err)`` is a single line: ``file: case …: row …: field …: message``."""

    def __init__(self, file, message: str, *, field: str | None = None, case: str | None = None, row: int | None = None):
        self.file = str(file) if file is not None else None
        self.message = " ".join(str(message).split())
        self.field = field
        self.case = case
        self.row = row
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = []
        if self.file:
            parts.append(Path(self.file).as_posix())
        if self.case is not None:
            parts.append(f"case {self.case!r}")
        if self.row is not None:
            parts.append(f"row {self.row}")
        if self.field is not None:
            parts.append(f"field {self.field!r}")
        parts.append(self.message)
        return ": ".join(parts)
