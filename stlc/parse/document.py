"""Reading a specification file into a checked ``Document``: the public entry point of parsing."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from . import ast
from .analysis import horizon, past_depth
from .check import CheckedModule, Definition, SignalInfo, Spec, check_module
from ..errors import Diagnostic, StlError, StlFileError

__all__ = ["Document", "load", "loads", "read_source", "load_input", "STDIN"]

#: The path that means standard input to ``read_source`` and ``load_input``.
STDIN = "-"


def read_source(path: str | os.PathLike[str]) -> str:
    """The text of a specification file (``-``: standard input), or ``StlFileError`` naming the
    file and the problem."""
    name = os.fspath(path)
    if name == STDIN:
        return decode_source(sys.stdin.buffer.read(), "<stdin>")
    try:
        data = Path(name).read_bytes()
    except FileNotFoundError:
        raise StlFileError(Diagnostic("file", "no such file", name, 1, 1)) from None
    except IsADirectoryError:
        raise StlFileError(Diagnostic("file", "is a directory, expected a .stl file", name, 1, 1)) from None
    except OSError as exc:
        raise StlFileError(Diagnostic("file", f"cannot read the file: {exc.strerror or exc}", name, 1, 1)) from None
    return decode_source(data, name)


def decode_source(data: bytes, name: str) -> str:
    """UTF-8 ``data`` as text (a leading BOM dropped), or an error at the first bad byte."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        line_bytes = data.split(b"\n")[line - 1]
        raise StlFileError(
            Diagnostic("encoding", f"the file is not valid UTF-8: byte 0x{data[exc.start]:02x} cannot be decoded",
                       name, line, column, line_bytes.decode("utf-8", errors="replace"))
        ) from None
    return text[1:] if text.startswith("\ufeff") else text


@dataclass(frozen=True)
class Document:
    """A checked specification file: its signals, constants, definitions and specs."""

    filename: str
    text: str
    module: ast.Module
    checked: CheckedModule

    @property
    def signals(self) -> tuple[str, ...]:
        """Signal names in declaration order: the channel order of a ``(batch, time, n)`` tensor."""
        return tuple(self.checked.signals)

    @property
    def signal_info(self) -> dict[str, SignalInfo]:
        return self.checked.signals

    @property
    def constants(self) -> dict[str, float]:
        return self.checked.constants

    @property
    def definitions(self) -> dict[str, Definition]:
        return self.checked.definitions

    @property
    def specs(self) -> dict[str, Spec]:
        return self.checked.specs

    def spec(self, name: str | None = None) -> Spec:
        """The spec called ``name``; with no name, the only spec of the file.

        Raises ``StlError`` when the name is unknown or, without a name, when the file has
        several specs (the message lists them) or none.
        """
        if name is None:
            if len(self.specs) == 1:
                return next(iter(self.specs.values()))
            if not self.specs:
                raise StlError(Diagnostic("no-spec", "the file has no 'spec' statement", self.filename, 1, 1))
            names = ", ".join(self.specs)
            raise StlError(Diagnostic("spec-choice", f"the file has several specs ({names}); choose one by name",
                                      self.filename, 1, 1))
        if name not in self.specs:
            names = ", ".join(self.specs) or "none"
            raise StlError(Diagnostic("unknown-spec", f"no spec named '{name}' (the file has: {names})",
                                      self.filename, 1, 1))
        return self.specs[name]

    def expression(self, name: str) -> ast.Node:
        """The resolved body of the parameterless expression definition ``name`` (e.g. a barrier)."""
        definition = self.definitions.get(name)
        span = definition.span if definition is not None else None
        where = (span.file, span.line, span.column) if span is not None else (self.filename, 1, 1)
        if definition is None:
            names = ", ".join(n for n, d in self.definitions.items() if d.kind == "expression" and not d.params)
            raise StlError(Diagnostic("unknown-name", f"no definition named '{name}' (expression definitions of "
                                      f"the file: {names or 'none'})", self.filename, 1, 1))
        if definition.kind != "expression":
            raise StlError(Diagnostic("type", f"'{name}' is a formula; expected an arithmetic expression over the "
                                      "signals", *where))
        if definition.params:
            raise StlError(Diagnostic("arity", f"'{name}' takes parameters; expected a definition without "
                                      "parameters", *where))
        return self.checked.resolved[name]

    def horizon(self, name: str | None = None) -> int:
        return horizon(self.spec(name).formula)

    def past_depth(self, name: str | None = None) -> float:
        return past_depth(self.spec(name).formula)


def loads(text: str, filename: str = "<string>") -> Document:
    """Parse and check specification ``text``; raises ``StlError`` subclasses on bad input. A
    leading byte-order mark is dropped, as from files and standard input."""
    text = text[1:] if text.startswith("\ufeff") else text
    from .cache import cached

    return cached(filename, text, lambda: _parse_and_check(text, filename))


def _parse_and_check(text: str, filename: str) -> Document:
    from .parser import parse_module  # lark is imported here, on a miss of the cache only

    module = parse_module(text, filename)
    if not module.statements:
        raise StlFileError(
            Diagnostic("empty", "the file has no statements; expected 'signal', 'const', 'def' or 'spec'",
                       filename, 1, 1)
        )
    checked = check_module(module, text, filename)
    return Document(filename, text, module, checked)


def load_input(path: str) -> Document:
    """A ``Document`` from the file ``path``, or from standard input for ``-``."""
    if path == STDIN:
        return loads(read_source(STDIN), "<stdin>")
    return load(Path(path))


def load(source: str | os.PathLike[str]) -> Document:
    """A ``Document`` from a path, or from specification text.

    A ``pathlib.Path`` (or any path-like object) is always read as a file. A string is read as a
    file when it names one or ends in ``.stl``; otherwise it is the specification text itself.
    """
    if isinstance(source, os.PathLike):
        path = os.fspath(source)
        return loads(read_source(path), path)
    if "\n" not in source and (source.endswith(".stl") or os.path.isfile(source)):
        return loads(read_source(source), source)
    return loads(source)
