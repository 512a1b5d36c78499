"""Bindings of signals to recorded fields: ``x=/robot/pose:pose.position.x``, and field paths.

The text forms that ``--signal`` and a spec file's ``signal x from "..."`` share, parsed here with
no dependency on the readers, so that the spec checker can refuse a malformed one at its line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["FieldPath", "FieldPathError", "Binding", "BindingError", "parse_source", "parse_binding", "TIME_SOURCES"]

#: Where a recorded sample's time comes from: the MCAP log time, its publish time, or the message header.
TIME_SOURCES = ("log", "publish", "header")


class FieldPathError(ValueError):
    """A field path that is not well formed (the message says what was expected)."""


_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


@dataclass(frozen=True)
class FieldPath:
    """A path to one number in a message: names joined by dots, each optionally indexed, ``a.b[2].c``."""

    text: str
    steps: tuple[str | int, ...]

    @classmethod
    def parse(cls, text: str) -> FieldPath:
        steps: list[str | int] = []
        for part in text.split("."):
            match = _STEP.fullmatch(part)
            if match is None:
                raise FieldPathError(f"'{text}' is not a field path; expected names joined by '.', each optionally "
                                     "followed by [index], as in pose.position.x or ranges[3]")
            steps.append(match.group(1))
            steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
        return cls(text, tuple(steps))

    @property
    def last_name(self) -> str:
        return next(s for s in reversed(self.steps) if isinstance(s, str))


class BindingError(ValueError):
    """A binding that is not well formed (the message says what was expected)."""


@dataclass(frozen=True)
class Binding:
    """Signal ``signal`` reads the number at ``path`` (None: the field named like the signal) on ``topic``."""

    signal: str
    topic: str
    path: FieldPath | None
    origin: str  # where it was given, for errors: "--signal", or the spec file (its ``from`` at line, column)
    line: int = 0
    column: int = 0

    def text(self) -> str:
        return f"{self.topic}:{self.path.text}" if self.path else self.topic


def parse_source(signal: str, text: str, origin: str, line: int = 0, column: int = 0) -> Binding:
    """``TOPIC:FIELD.PATH`` (or ``TOPIC``: the field named like the signal) as ``signal``'s binding."""
    topic, colon, path = text.strip().partition(":")
    if not topic:
        raise BindingError(f"'{text}' names no topic; expected TOPIC:FIELD.PATH, as in /robot/pose:pose.position.x")
    if colon and not path:
        raise BindingError(f"'{text}' names no field after ':'; expected TOPIC:FIELD.PATH")
    try:
        parsed = FieldPath.parse(path) if path else None
    except FieldPathError as exc:
        raise BindingError(str(exc)) from None
    return Binding(signal, topic, parsed, origin, line, column)


def parse_binding(text: str, origin: str = "--signal") -> Binding:
    """``NAME=TOPIC:FIELD.PATH`` (``--signal``)."""
    name, equals, source = text.partition("=")
    name = name.strip()
    if not equals or not name.isidentifier():
        raise BindingError(f"'{text}' is not a binding; expected NAME=TOPIC:FIELD.PATH, as in "
                           "x=/robot/pose:pose.position.x")
    return parse_source(name, source, origin)


