"""The one error type the project raises for bad input, so callers can catch exactly it."""

from __future__ import annotations


class RetaskError(Exception):
    """Base class: a bad input or a refused operation. ``kind`` is a short machine-readable word."""

    kind = "error"

    def __init__(self, message: str, *, kind: str | None = None):
        super().__init__(message)
        self.message = message
        if kind is not None:
            self.kind = kind

    def to_dict(self) -> dict:
        return {"kind": self.kind, "message": self.message}


class SpecError(RetaskError):
    """A located error in spec text: names the line, the column and what was expected."""

    kind = "spec"

    def __init__(
        self,
        message: str,
        *,
        line: int | None = None,
        column: int | None = None,
        expected: str | None = None,
        source_line: str | None = None,
        source: str = "<spec>",
        kind: str | None = None,
    ):
        super().__init__(message, kind=kind)
        self.line = line
        self.column = column
        self.expected = expected
        self.source_line = source_line
        self.source = source

    def __str__(self) -> str:
        return self.format()

    def format(self) -> str:
        """``FILE:LINE:COL: message`` then the offending line and a caret, then what was expected."""
        where = self.source
        if self.line is not None:
            where += f":{self.line}"
            if self.column is not None:
                where += f":{self.column}"
        out = f"{where}: {self.message}"
        if self.source_line is not None and self.column is not None:
            out += f"\n    {self.source_line}\n    {' ' * (self.column - 1)}^"
        if self.expected:
            out += f"\n  expected {self.expected}"
        return out

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "message": self.message}
        if self.line is not None:
            d["line"] = self.line
        if self.column is not None:
            d["column"] = self.column
        if self.expected:
            d["expected"] = self.expected
        return d
