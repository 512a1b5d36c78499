"""Every error stlc raises about its user's input, in one family, and where it points.

Each error carries one or more ``Diagnostic``: the file (or signal, trace, option), the 1-based
line and column (0 when a position means nothing, e.g. an output file that exists), the
offending source line and a short machine-readable code, so that the CLI prints
``file.stl:LINE:COL: error: MESSAGE`` with a caret, and tools read the same fields from the
exception. Every stage raises a subclass of ``StlError`` from here; the command line maps all of
them to exit code 2. ``StlWarning`` is the one warning category.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

__all__ = [
    "Span", "Diagnostic", "StlError", "StlSyntaxError", "StlCheckError", "StlFileError", "StlInputError",
    "StlTraceError", "StlTraceFileError", "StlRecordError", "StlSynthError", "StlScenarioError",
    "StlDynamicsError", "StlDatasetError", "StlModelError", "StlWarning", "input_error", "trace_error",
    "source_line_at", "diagnostic_at", "env_flag",
]


@dataclass(frozen=True)
class Span:
    """Where a construct stands in its source: 1-based lines and columns, 0-based offsets."""

    file: str
    line: int
    column: int
    end_line: int
    end_column: int
    start: int = 0
    end: int = 0

    def to_json(self) -> dict[str, object]:
        return {
            "file": self.file,
            "line": self.line,
            "column": self.column,
            "end_line": self.end_line,
            "end_column": self.end_column,
        }


_SHOWN = 120  # characters of a source line shown under a message


def _shown(name: str) -> str:
    """A file name as it can be printed: bytes that are not UTF-8 (kept by the OS as surrogates)
    shown as ``\\xNN`` escapes."""
    return name.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


@dataclass(frozen=True)
class Diagnostic:
    """One message about one place in the source."""

    code: str
    message: str
    file: str
    line: int
    column: int
    source_line: str = ""
    end_column: int | None = None
    notes: tuple[str, ...] = field(default=())

    def format(self) -> str:
        """``file:LINE:COL: error: MESSAGE``, the source line, and a caret under the column."""
        name = _shown(self.file)
        where = f"{name}:{self.line}:{self.column}" if self.line > 0 else name
        head = f"{where}: error: {self.message}"
        lines = [head]
        if self.source_line:
            text = "".join(c if c.isprintable() else "?" for c in self.source_line.rstrip("\n").expandtabs(1))
            column = self.column
            if len(text) > _SHOWN:  # show a window around the column of a very long (or binary) line
                start = max(0, column - 1 - _SHOWN // 2)
                text = ("..." if start else "") + text[start : start + _SHOWN] + "..."
                column = column - start + (3 if start else 0)
            lines.append(f"  {text}")
            width = 1
            if self.end_column is not None and self.end_column > self.column:
                width = min(self.end_column - self.column, max(1, len(text) - column + 1))
            lines.append("  " + " " * (column - 1) + "^" * width)
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)

    def to_json(self) -> dict[str, object]:
        return {
            "code": self.code,
            "message": self.message,
            "file": self.file,
            "line": self.line,
            "column": self.column,
            "end_column": self.end_column,
            "notes": list(self.notes),
        }


class StlError(Exception):
    """Base of every error about user input; ``diagnostics`` holds one or more messages.

    The attributes of the first diagnostic are mirrored on the exception (``file``, ``line``,
    ``column``, ``message``, ``code``, ``source_line``) for convenience.
    """

    def __init__(self, diagnostics: list[Diagnostic] | Diagnostic):
        if isinstance(diagnostics, Diagnostic):
            diagnostics = [diagnostics]
        if not diagnostics:
            raise ValueError("an StlError needs at least one diagnostic")
        self.diagnostics: list[Diagnostic] = list(diagnostics)
        first = self.diagnostics[0]
        self.file = first.file
        self.line = first.line
        self.column = first.column
        self.message = first.message
        self.code = first.code
        self.source_line = first.source_line
        super().__init__(first.format() if len(self.diagnostics) == 1 else self.format())

    def format(self) -> str:
        """All diagnostics, formatted for a terminal, separated by newlines."""
        return "\n".join(d.format() for d in self.diagnostics)


class StlSyntaxError(StlError):
    """The text is not a sentence of the grammar."""


class StlCheckError(StlError):
    """The text parses but is ill-formed: names, types, arities, intervals, recursion."""


class StlFileError(StlError):
    """The file cannot be read: missing, unreadable, not UTF-8, empty."""


class StlInputError(StlError):
    """An option or a path that cannot be used as given (a file that exists without --force, a
    value out of range); the diagnostic names the option or the file, without a position."""


class StlTraceError(StlError):
    """A trace that does not fit the spec: shape, missing signals, non-finite values, too short."""


class StlTraceFileError(StlError):
    """A trace file that cannot be read: missing, empty, malformed rows, bad or non-finite cells."""


class StlRecordError(StlError):
    """A recording that cannot be written as asked (the file exists, bad values)."""


class StlSynthError(StlError):
    """A spec, scenario or option that the synthesizer cannot work with."""


class StlScenarioError(StlError):
    """A scenario file that cannot be used: TOML syntax, unknown keys, wrong types or values."""


class StlDynamicsError(StlError):
    """A dynamics model that cannot be built: shapes, names, bounds."""


class StlDatasetError(StlError):
    """A dataset directory that cannot be used as asked (mismatch, missing files, bad arrays)."""


class StlModelError(StlError):
    """A model file that cannot be loaded."""


class StlWarning(UserWarning):
    """A spec that compiles but may not mean what its author expects (e.g. AGM predicates off [-1, 1])."""


def input_error(message: str, where: str = "stlc", cls: type[StlError] = StlInputError) -> StlError:
    """An error about ``where`` (an option, a file) that has no line and column."""
    return cls(Diagnostic("input", message, where, 0, 0))


def trace_error(message: str, source: str = "<trace>", line: int = 1, column: int = 1) -> StlTraceError:
    """A trace that does not fit the spec, at ``source`` (a file, or ``<trace>``)."""
    return StlTraceError(Diagnostic("trace", message, source, line, column))


def source_line_at(text: str, line: int) -> str:
    """The 1-based ``line`` of ``text`` without its newline, or '' past the end."""
    lines = text.split("\n")  # lines as the parser counts them: \r, \x0c, U+2028 ... do not end one
    return lines[line - 1].rstrip("\r") if 1 <= line <= len(lines) else ""


def diagnostic_at(code: str, message: str, span: Span, text: str, notes: tuple[str, ...] = ()) -> Diagnostic:
    """A diagnostic for ``span`` in source ``text``."""
    end_column = span.end_column if span.end_line == span.line else None
    return Diagnostic(
        code=code,
        message=message,
        file=span.file,
        line=span.line,
        column=span.column,
        source_line=source_line_at(text, span.line),
        end_column=end_column,
        notes=notes,
    )


_OFF, _ON = ("0", "off", "false", "no"), ("1", "on", "true", "yes")


def env_flag(name: str, default: bool = True) -> bool:
    """The on/off switch in environment variable ``name`` (unset or empty: ``default``); anything
    but 1/on/true/yes or 0/off/false/no is an input error naming the variable (exit 2)."""
    text = os.environ.get(name, "").strip().lower()
    if not text:
        return default
    if text in _OFF or text in _ON:
        return text in _ON
    raise input_error(f"{name}={os.environ[name]!r}: expected 1, on, true or yes (on), or 0, off, false or no (off)",
                      name)
