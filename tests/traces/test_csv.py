"""The CSV trace reader: whole files (``read_csv``) and streams line by line (``CsvRows``), with
the same checks and errors located by line and column."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stlc.errors import StlTraceFileError
from stlc.traces import READERS, CsvRows, parse_csv, read_traces
from stlc.traces.csvfile import open_lines


def write(tmp_path: Path, text: str, name: str = "trace.csv") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "the file is empty; expected a header row of signal names, then one row per step"),
        ("x,y\n", "the file has a header but no samples"),
        ("1,2\n3,4\n", "the first row holds numbers; expected a header row of signal names"),
        ("x,y\n1,2\n3\n", "row has 1 cells, the header has 2 columns"),
        ("x,y\n1,2\n3,abc\n", "column 'y': 'abc' is not a number"),
        ("x,y\n1,2\n3,\n", "column 'y': an empty cell where a number was expected"),
        ("x,y\n1,nan\n", "column 'y': nan is not a finite number"),
        ("x,y\n1,inf\n", "column 'y': inf is not a finite number"),
        ("x,x\n1,2\n", "column 'x' appears twice in the header (columns 1 and 2)"),
        ("t,x,y\n0,1,2\n0,1,2\n", "column 't' must increase strictly, but 0 follows 0"),
    ],
)
def test_bad_csv_errors(text: str, message: str) -> None:
    with pytest.raises(StlTraceFileError) as info:
        parse_csv(text, "trace.csv")
    assert info.value.message == message


def test_read_traces_returns_named_columns(tmp_path: Path) -> None:
    (trace,) = read_traces(write(tmp_path, "t,a,b\n0,1,2\n1,3,4\n"))
    assert trace.names == ("a", "b") and trace.samples == 2
    assert trace.time.tolist() == [0.0, 1.0] and trace.column("b").tolist() == [2.0, 4.0]


def test_rows_arrive_one_line_at_a_time_and_agree_with_the_whole_file() -> None:
    text = "x,y\n# a comment\n1,2\n\n3,4\n5,6\n"
    seen = []

    def lines():
        for line in text.splitlines(keepends=True):
            seen.append(line)
            yield line

    rows = CsvRows(lines(), "s.csv")
    assert rows.header() == ("x", "y") and rows.header_line == 1
    first = next(iter(rows))
    assert first[0] == 3 and first[1].tolist() == [1.0, 2.0]
    assert len(seen) == 3  # nothing was read past the first sample
    rest = list(rows)
    assert [n for n, _ in rest] == [5, 6]
    whole = parse_csv(text, "s.csv")
    assert np.array_equal(np.stack([first[1], *[v for _, v in rest]]), whole.values)


def test_a_bad_row_of_a_stream_is_located() -> None:
    rows = CsvRows(iter(["x,y\n", "1,2\n", "3,zz\n"]), "live.csv")
    with pytest.raises(StlTraceFileError) as info:
        list(rows)
    assert (info.value.file, info.value.line, info.value.column) == ("live.csv", 3, 2)


def test_open_lines_reports_bad_utf8_at_its_line(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_bytes(b"x\n1\n\xff\n")
    with open_lines(str(path)) as lines, pytest.raises(StlTraceFileError) as info:
        list(lines)
    assert info.value.line == 3 and "not valid UTF-8 (byte 0xff)" in info.value.message
    with pytest.raises(StlTraceFileError, match="cannot read the file"):
        with open_lines(str(tmp_path / "missing.csv")):
            pass


def test_the_built_in_formats_are_registered_without_importing_anything_else() -> None:
    assert set(READERS) >= {".csv", ".mcap"}


@pytest.mark.parametrize("cell", ["1_0", "\u0665", "0x10", "1e", "--1", "١٢"])
def test_cells_that_python_would_read_are_not_numbers_in_a_trace(cell: str) -> None:
    with pytest.raises(StlTraceFileError, match="is not a number"):
        parse_csv(f"x\n1\n{cell}\n", "t.csv")


def test_ordinary_number_forms_are_read() -> None:
    trace = parse_csv("x\n1e3\n-.5\n+2.\n 7 \n", "t.csv")
    assert trace.values[:, 0].tolist() == [1000.0, -0.5, 2.0, 7.0]


def test_a_device_or_fifo_is_refused_at_once(tmp_path: Path) -> None:
    import os

    link = tmp_path / "zero.csv"
    link.symlink_to("/dev/zero")
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    for path in (link, fifo):
        with pytest.raises(StlTraceFileError, match="is not a regular file"):
            read_traces(path)


def test_a_cell_over_the_csv_field_limit_is_an_error_at_its_line() -> None:
    with pytest.raises(StlTraceFileError) as info:
        parse_csv("x\n" + "1" * 200_000 + "\n", "t.csv")
    assert info.value.line == 2 and "field limit" in info.value.message
