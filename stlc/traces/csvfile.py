"""CSV traces: one reader for whole files (``stlc check``) and for live streams (``stlc monitor``).

The format: a header row of signal names (and optionally a ``t`` or ``time`` column), then one
row of numbers per step. Blank lines and lines that start with ``#`` are skipped. ``CsvRows``
reads it one physical line at a time, so that a stream is checked and used sample by sample
with exactly the errors a file gets: each names the source, line and column.
"""

from __future__ import annotations

import csv
import math
import os
import re
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import Diagnostic, StlTraceFileError
from .trace import Trace

__all__ = ["TIME_COLUMNS", "TIME_UNITS", "CsvRows", "read_csv", "parse_csv", "open_lines", "time_unit_of"]

#: Column names read as the time stamp rather than as a signal, and the seconds one unit of each is:
#: ``t``/``time`` are seconds, ``t_ms``/``time_ms`` milliseconds, ``_us`` microseconds, ``_ns`` nanoseconds.
TIME_COLUMNS: dict[str, float] = {f"{name}{suffix}": unit for name in ("t", "time") for suffix, unit in (
    ("", 1.0), ("_s", 1.0), ("_ms", 1e-3), ("_us", 1e-6), ("_ns", 1e-9))}


def csv_error(message: str, source: str, line: int = 1, column: int = 1, text: str = "") -> StlTraceFileError:
    return StlTraceFileError(Diagnostic("trace-file", message, source, line, column, text))


#: A number as people write it in a CSV cell: ASCII digits, an optional sign, point and exponent, or
#: inf/nan (refused later as not finite). Python's ``float`` also takes ``1_0`` and non-ASCII digits
#: such as ``٥``: those are not numbers in a trace.
_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf(?:inity)?|nan)", re.IGNORECASE | re.ASCII)


def parse_number(text: str) -> float | None:
    """The value of a CSV cell, or None when it is not a number."""
    return float(text) if _NUMBER.fullmatch(text) else None


def _is_number(text: str) -> bool:
    return parse_number(text) is not None


class CsvRows:
    """The rows of a CSV trace from an iterable of lines: ``header()`` first, then iterate for
    ``(line number, values)`` with ``values`` a float array in header order."""

    def __init__(self, lines: Iterable[str], source: str):
        self.source = source
        self._lines = enumerate(lines, start=1)
        self._header: tuple[str, ...] | None = None
        self.header_line = 0
        self.header_text = ""

    def _next_row(self) -> tuple[int, str, list[str]] | None:
        for number, raw in self._lines:
            if not raw.strip() or raw.lstrip().startswith("#"):
                continue
            try:
                cells = next(csv.reader([raw]))
            except csv.Error as exc:
                raise csv_error(f"not a CSV line ({exc})", self.source, number, 1, raw) from None
            return number, raw, [c.strip() for c in cells]
        return None

    def header(self) -> tuple[str, ...]:
        """The column names, checked: named, distinct, not numbers."""
        if self._header is not None:
            return self._header
        row = self._next_row()
        if row is None:
            raise csv_error("the file is empty; expected a header row of signal names, then one row per step",
                            self.source)
        number, raw, header = row
        self.header_line, self.header_text = number, raw
        if "" in header:
            raise csv_error(f"column {header.index('') + 1} of the header has no name", self.source, number,
                            header.index("") + 1, raw)
        seen: dict[str, int] = {}
        for i, h in enumerate(header):
            if h in seen:
                raise csv_error(f"column '{h}' appears twice in the header (columns {seen[h] + 1} and {i + 1})",
                                self.source, number, i + 1, raw)
            seen[h] = i
        if all(_is_number(h) for h in header):
            raise csv_error("the first row holds numbers; expected a header row of signal names", self.source,
                            number, 1, raw)
        self._header = tuple(header)
        return self._header

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        header = self.header()
        while (row := self._next_row()) is not None:
            number, raw, cells = row
            if len(cells) != len(header):
                raise csv_error(f"row has {len(cells)} cells, the header has {len(header)} columns", self.source,
                                number, 1, raw)
            values = np.empty(len(header), dtype=np.float64)
            for j, cell in enumerate(cells):
                v = parse_number(cell)
                if v is None:
                    message = (f"column '{header[j]}': '{cell}' is not a number" if cell else
                               f"column '{header[j]}': an empty cell where a number was expected")
                    raise csv_error(message, self.source, number, j + 1, raw)
                if not math.isfinite(v):
                    raise csv_error(f"column '{header[j]}': {cell} is not a finite number", self.source, number,
                                    j + 1, raw)
                values[j] = v
            yield number, values


@contextmanager
def open_lines(path: str) -> Iterator[Iterator[str]]:
    """The lines of the file ``path`` (``-``: standard input) as they arrive, decoded as UTF-8; a
    bad byte is an error at its line."""
    source = "<stdin>" if path == "-" else path
    try:
        stream = sys.stdin.buffer if path == "-" else open(path, "rb")
    except OSError as exc:
        raise csv_error(f"cannot read the file: {exc.strerror or exc}", source) from None

    def lines() -> Iterator[str]:
        for number, raw in enumerate(stream, start=1):
            try:
                yield raw.decode("utf-8-sig" if number == 1 else "utf-8")
            except UnicodeDecodeError as exc:
                raise csv_error(f"the file is not valid UTF-8 (byte 0x{raw[exc.start]:02x})", source, number,
                                exc.start + 1) from None

    try:
        yield lines()
    finally:
        if stream is not sys.stdin.buffer:
            stream.close()


def read_csv(path: str | os.PathLike[str], *, topic: str | None = None, episode: int | None = None,
             signals: tuple[str, ...] | None = None, time_unit: str | None = None) -> list[Trace]:
    """One trace from a CSV file (see the module's docstring).

    ``topic`` and ``episode`` belong to multi-channel formats (MCAP) and are refused here;
    ``signals`` is accepted and unused (every column is read)."""
    source = os.fspath(path)
    if topic is not None or episode is not None:
        raise csv_error("a CSV file has no topics or episodes (--topic and --episode are for MCAP files)", source)
    if Path(source).exists() and not Path(source).is_dir() and not Path(source).is_file():
        raise csv_error("is not a regular file (a device, FIFO or socket); expected a trace file "
                        "(stlc monitor reads streams)", source)
    try:
        data = Path(source).read_bytes()
    except FileNotFoundError:
        raise csv_error("no such file", source) from None
    except IsADirectoryError:
        raise csv_error("is a directory, expected a trace file", source) from None
    except OSError as exc:
        raise csv_error(f"cannot read the file: {exc.strerror or exc}", source) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise csv_error(f"the file is not valid UTF-8 (byte 0x{data[exc.start]:02x})", source, line) from None
    return [parse_csv(text, source, time_unit)]


#: Units a time column may be given in (``--time-unit``), in seconds.
TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def time_unit_of(column: str, time_unit: str | None, source: str, line: int, index: int) -> float:
    """Seconds per unit of the time column ``column``: its name's unit (``t_ms``), else ``time_unit``
    (``--time-unit``), else seconds; a name and a ``time_unit`` that disagree are an error."""
    named = TIME_COLUMNS[column]
    if time_unit is None:
        return named
    if time_unit not in TIME_UNITS:
        raise csv_error(f"--time-unit {time_unit!r} is not a unit of time; choose one of {', '.join(TIME_UNITS)}",
                        source, line, index + 1)
    if "_" in column and named != TIME_UNITS[time_unit]:
        raise csv_error(f"column '{column}' names its unit, and --time-unit {time_unit} says another; drop one",
                        source, line, index + 1)
    return TIME_UNITS[time_unit]


def parse_csv(text: str, source: str = "<csv>", time_unit: str | None = None) -> Trace:
    """A trace from CSV ``text`` (see ``read_csv``); a ``t``/``time`` column becomes ``Trace.time``."""
    rows = CsvRows(text.splitlines(), source)
    header = list(rows.header())
    numbered = list(rows)
    if not numbered:
        raise csv_error("the file has a header but no samples", source, rows.header_line, 1, rows.header_text)
    values = np.stack([v for _, v in numbered])
    time_cols = [i for i, h in enumerate(header) if h in TIME_COLUMNS]
    if len(time_cols) > 1:
        raise csv_error(f"the header has two time columns ('{header[time_cols[0]]}' and '{header[time_cols[1]]}'); "
                        "keep one", source, rows.header_line, time_cols[1] + 1)
    notes: list[str] = []
    time = None
    if time_cols:
        j = time_cols[0]
        unit = time_unit_of(header[j], time_unit, source, rows.header_line, j)
        time = values[:, j] * unit if unit != 1.0 else values[:, j].copy()
        steps = np.diff(time)
        if len(steps) and not (steps > 0).all():
            k = int(np.argmax(steps <= 0)) + 1
            line = numbered[k][0]
            raise csv_error(f"column '{header[j]}' must increase strictly, but {values[k, j]:g} follows "
                            f"{values[k - 1, j]:g}",
                            source, line, j + 1, text.splitlines()[line - 1])
        if len(steps) > 1 and (steps.max() - steps.min()) > 1e-6 * max(1.0, abs(steps.mean())):
            notes.append(f"{source}: the time column is not uniformly spaced: intervals in seconds read the stamps as "
                         "they are, intervals in steps count samples")
        values = np.delete(values, j, axis=1)
        header = [h for i, h in enumerate(header) if i != j]
    return Trace(source, tuple(header), values, time, None, tuple(notes))
