"""``stlc check`` on many recordings or specs: rows as a table, JSON lines or a report file."""

from __future__ import annotations

import json
from collections import Counter
from typing import Any, Callable

import click

__all__ = ["check_many"]

_TEXT_COLUMNS = ("file", "episode", "spec", "verdict", "robustness", "decided at")


def _value(row) -> str:
    if row.lower is None:
        return "-"
    return f"{row.lower:.6g}" if row.lower == row.upper else f"[{row.lower:.6g}, {row.upper:.6g}]"


def _decided(row) -> str:
    if row.error is not None:
        return row.error
    if row.predicate is None:
        return ""
    when = f"t = {row.time:.6g} s" if row.time is not None else f"step {row.step}"
    return f"{when}: {row.predicate}"


def _cells(row) -> list[str]:
    return [row.file, row.episode or "-", row.spec, row.verdict, _value(row), _decided(row)]


def check_many(spec_file: str, paths: tuple[str, ...], specs: list[str] | None, options: dict[str, Any], *,
               as_json: bool, report: str | None, force: bool, workers: int, ray: str | None,
               warn: Callable[[str], None]) -> int:
    """Check every recording; show the rows (a table on a terminal, tab-separated lines otherwise, or
    JSON lines), write the report, and return the batch's exit code."""
    from rich.console import Console

    from ..monitor.fleet import ReportWriter, check_files, worst_exit
    from .render import ProgressView

    out = Console(soft_wrap=True)
    table = out.is_terminal and not as_json
    writer = ReportWriter(report, force) if report is not None else None
    rows, files = [], set()
    try:
        with ProgressView("recordings") as bar:
            progress = lambda done, total: bar("checking", done, total)  # noqa: E731
            for row in check_files(spec_file, paths, specs=specs, workers=workers, ray=ray, progress=progress,
                                   exclude=(report,) if report else (), **options):
                if row.file not in files:
                    files.add(row.file)
                    for note in row.warnings:
                        warn(note)
                rows.append(_Small(row))
                if writer is not None:
                    writer.write(row)
                if as_json:
                    click.echo(json.dumps(row.to_json()))
                elif not table:
                    click.echo("\t".join(_cells(row)))
    finally:
        if writer is not None:
            writer.close()
    counts = Counter(r.verdict for r in rows)
    if table:
        from rich.table import Table

        grid = Table(*_TEXT_COLUMNS)
        colour = {"satisfied": "green", "violated": "red", "inconclusive": "yellow", "error": "magenta"}
        for r in rows:
            cells = _cells(r)
            cells[3] = f"[{colour.get(r.verdict, 'white')}]{r.verdict}[/]"
            grid.add_row(*cells)
        out.print(grid)
    if not as_json:
        parts = ", ".join(f"{counts[v]} {v}" for v in ("satisfied", "violated", "inconclusive", "error") if counts[v])
        click.echo(f"{len(files)} recordings, {len(rows)} rows: {parts}" + (f"; report: {report}" if report else ""),
                   err=not table)
    return worst_exit(rows)


class _Small:
    """A row as the summary keeps it: what the table and the exit code read (not its warnings)."""

    __slots__ = ("file", "episode", "spec", "verdict", "lower", "upper", "time", "step", "predicate", "error")

    def __init__(self, row):
        for name in self.__slots__:
            setattr(self, name, getattr(row, name))
