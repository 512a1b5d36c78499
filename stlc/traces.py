"""Reading recorded traces (signal samples over time) from files, with precise errors.

A reader turns a file into one or more ``Trace`` objects (several for files that hold many
episodes). Readers are chosen by file suffix from ``READERS``; the CSV reader is built in, and
other formats (MCAP) register theirs with ``register_reader``.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .parse.errors import Diagnostic, StlError

__all__ = ["Trace", "StlTraceFileError", "read_traces", "read_csv", "register_reader", "READERS", "TIME_COLUMNS"]

#: Column names read as the time stamp rather than as a signal.
TIME_COLUMNS = ("t", "time")


class StlTraceFileError(StlError):
    """A trace file that cannot be read: missing, empty, malformed rows, bad or non-finite cells."""


@dataclass(frozen=True)
class Trace:
    """Samples of named signals: ``values[k, j]`` is signal ``names[j]`` at step ``k``."""

    source: str
    names: tuple[str, ...]
    values: np.ndarray
    time: np.ndarray | None = None
    label: str | None = None
    warnings: tuple[str, ...] = field(default=())

    @property
    def samples(self) -> int:
        return int(self.values.shape[0])

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]

    def mapping(self, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """``name -> (samples,)`` for ``names`` (default: all columns)."""
        return {n: self.column(n) for n in (names or self.names)}


def _error(message: str, source: str, line: int = 1, column: int = 1, text: str = "") -> StlTraceFileError:
    return StlTraceFileError(Diagnostic("trace-file", message, source, line, column, text))


def read_csv(path: str | os.PathLike[str], *, topic: str | None = None, episode: int | None = None,
             signals: tuple[str, ...] | None = None) -> list[Trace]:
    """One trace from a CSV file: a header row of signal names (and optionally ``t``/``time``),
    then one row per step. Blank lines and lines starting with ``#`` are skipped.

    ``topic`` and ``episode`` belong to multi-channel formats (MCAP) and are refused here;
    ``signals`` is accepted and unused (every column is read)."""
    source = os.fspath(path)
    if topic is not None or episode is not None:
        raise _error("a CSV file has no topics or episodes (--topic and --episode are for MCAP files)", source)
    try:
        data = Path(source).read_bytes()
    except FileNotFoundError:
        raise _error("no such file", source) from None
    except IsADirectoryError:
        raise _error("is a directory, expected a trace file", source) from None
    except OSError as exc:
        raise _error(f"cannot read the file: {exc.strerror or exc}", source) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise _error(f"the file is not valid UTF-8 (byte 0x{data[exc.start]:02x})", source, line) from None
    return [parse_csv(text, source)]


def parse_csv(text: str, source: str = "<csv>") -> Trace:
    """A trace from CSV ``text`` (see ``read_csv``)."""
    lines = text.splitlines()
    rows: list[tuple[int, list[str]]] = []
    for number, cells in enumerate(csv.reader(io.StringIO(text)), start=1):
        raw = lines[number - 1] if number - 1 < len(lines) else ""
        if not cells or all(not c.strip() for c in cells) or raw.lstrip().startswith("#"):
            continue
        rows.append((number, [c.strip() for c in cells]))
    if not rows:
        raise _error("the file is empty; expected a header row of signal names, then one row per step", source)
    header_line, header = rows[0]
    if any(h == "" for h in header):
        col = header.index("") + 1
        raise _error(f"column {col} of the header has no name", source, header_line, col, lines[header_line - 1])
    seen: dict[str, int] = {}
    for i, h in enumerate(header):
        if h in seen:
            raise _error(f"column '{h}' appears twice in the header (columns {seen[h] + 1} and {i + 1})",
                         source, header_line, i + 1, lines[header_line - 1])
        seen[h] = i
    if all(_is_number(h) for h in header):
        raise _error("the first row holds numbers; expected a header row of signal names", source, header_line, 1,
                     lines[header_line - 1])
    if len(rows) == 1:
        raise _error("the file has a header but no samples", source, header_line, 1, lines[header_line - 1])
    values = np.empty((len(rows) - 1, len(header)), dtype=np.float64)
    for k, (number, cells) in enumerate(rows[1:]):
        if len(cells) != len(header):
            raise _error(f"row has {len(cells)} cells, the header has {len(header)} columns", source, number, 1,
                         lines[number - 1])
        for j, cell in enumerate(cells):
            try:
                v = float(cell)
            except ValueError:
                shown = cell if cell else "an empty cell"
                raise _error(f"column '{header[j]}': '{shown}' is not a number" if cell else
                             f"column '{header[j]}': {shown} where a number was expected",
                             source, number, j + 1, lines[number - 1]) from None
            if not math.isfinite(v):
                raise _error(f"column '{header[j]}': {cell} is not a finite number", source, number, j + 1,
                             lines[number - 1])
            values[k, j] = v
    time_cols = [i for i, h in enumerate(header) if h in TIME_COLUMNS]
    if len(time_cols) > 1:
        raise _error("the header has both 't' and 'time'; keep one time column", source, header_line, time_cols[1] + 1)
    notes: list[str] = []
    time = None
    if time_cols:
        j = time_cols[0]
        time = values[:, j].copy()
        steps = np.diff(time)
        if len(steps) and not (steps > 0).all():
            k = int(np.argmax(steps <= 0)) + 1
            raise _error(f"column '{header[j]}' must increase strictly, but {time[k]:g} follows {time[k - 1]:g}",
                         source, rows[k + 1][0], j + 1, lines[rows[k + 1][0] - 1])
        if len(steps) > 1 and (steps.max() - steps.min()) > 1e-6 * max(1.0, abs(steps.mean())):
            notes.append(f"{source}: the time column is not uniformly spaced; samples are read as consecutive steps")
        values = np.delete(values, j, axis=1)
        header = [h for i, h in enumerate(header) if i != j]
    return Trace(source, tuple(header), values, time, None, tuple(notes))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


Reader = Callable[..., list[Trace]]
READERS: dict[str, Reader] = {".csv": read_csv}


def register_reader(suffix: str, reader: Reader) -> None:
    """Make ``read_traces`` use ``reader(path, **options)`` for files ending in ``suffix``."""
    READERS[suffix.lower()] = reader


def read_traces(path: str | os.PathLike[str], **options) -> list[Trace]:
    """The traces in ``path``, read by the reader registered for its suffix."""
    source = os.fspath(path)
    suffix = Path(source).suffix.lower()
    reader = READERS.get(suffix)
    if reader is None:
        known = ", ".join(sorted(READERS))
        raise _error(f"unknown trace format '{suffix or source}'; known formats: {known}", source)
    return reader(source, **options)
