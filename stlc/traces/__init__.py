"""Reading recorded traces (signal samples over time) from files, with precise errors.

A reader turns a file into one or more ``Trace`` objects (several for files that hold many
episodes). ``read_traces`` picks the reader by file suffix from ``READERS``, which lists the
built-in formats explicitly: CSV (``csvfile``) and MCAP (``mcap``: stlc's own recordings and
any file with JSON channels). Other formats are added with ``register_reader``.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import StlTraceFileError
from .csvfile import TIME_COLUMNS, CsvRows, csv_error, parse_csv, read_csv
from .trace import Trace

__all__ = ["Trace", "StlTraceFileError", "read_traces", "read_csv", "parse_csv", "CsvRows", "register_reader",
           "READERS", "TIME_COLUMNS", "Recording", "read_recording", "read_mcap_traces"]

Reader = Callable[..., list[Trace]]

def _read_mcap(path: str, **options: Any) -> list[Trace]:
    from .mcap import read_mcap_traces

    return read_mcap_traces(path, **options)


#: File suffix -> reader ``reader(path, *, topic, episode, signals) -> list[Trace]``.
READERS: dict[str, Reader] = {".csv": read_csv, ".mcap": _read_mcap}


def __getattr__(name: str) -> Any:
    """The MCAP reader (``Recording``, ``read_recording``, ``read_mcap_traces``) loads the mcap
    library on first use: a CSV check does without it."""
    if name in ("Recording", "read_recording", "read_mcap_traces"):
        return getattr(importlib.import_module(".mcap", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        raise csv_error(f"unknown trace format '{suffix or source}'; known formats: {known}", source)
    return reader(source, **options)
