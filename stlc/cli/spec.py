"""``stlc fmt``, ``stlc parse``, ``stlc info``: specification files, without torch."""

from __future__ import annotations

import json
import sys

import click

from ..errors import StlError
from ..files import write_atomic
from ..parse import horizon, load_input, read_source
from ..parse.analysis import unbounded_future
from ..parse.timing import has_durations
from ..parse.format import format_text
from ..parse.tree import document_summary, json_text, node_to_json, summary_text, tree_lines
from .render import command


@command("fmt")
@click.argument("files", nargs=-1, required=True, metavar="FILE...")
@click.option("--check", is_flag=True, help="Exit 1 if a file is not in canonical form; change nothing.")
@click.option("--write", is_flag=True, help="Rewrite the files in place (atomically) when they change.")
def fmt_command(files: tuple[str, ...], check: bool, write: bool) -> None:
    """Print FILE in canonical form (comments kept); '-' reads standard input.

    The result parses back to the same tree, and formatting twice changes nothing.
    """
    if check and write:
        raise click.UsageError("--check and --write exclude each other")
    if len(files) > 1 and not (check or write):
        raise click.UsageError("several files need --check or --write")
    if write and "-" in files:
        raise click.UsageError("--write cannot rewrite standard input")
    unformatted, errors = [], []
    for path in files:
        name = "<stdin>" if path == "-" else path
        try:
            text = read_source(path)
            result = format_text(text, name)
        except StlError as exc:
            errors.extend(exc.diagnostics)
            continue
        if check and result != text:
            unformatted.append(name)
            click.echo(f"{name}: not in canonical form", err=True)
        elif write and result != text:
            write_atomic(path, result)
            click.echo(f"reformatted {name}", err=True)
        elif not (check or write):
            click.echo(result, nl=False)
    if errors:
        raise StlError(errors)
    if unformatted:
        sys.exit(1)


def _steps_horizon(formula) -> int | None:
    """The horizon in steps; None when unbounded or in seconds (``stlc info`` shows seconds)."""
    if unbounded_future(formula) or has_durations(formula):
        return None
    return horizon(formula)


@command("parse")
@click.argument("file")
@click.option("--spec", "spec", default=None, metavar="NAME", help="Show only this spec.")
@click.option("--raw", is_flag=True, help="Show the tree as parsed, before names are resolved and checked.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON: node types, children and spans.")
def parse_command(file: str, spec: str | None, raw: bool, as_json: bool) -> None:
    """Parse and check FILE ('-' for standard input); print the checked syntax tree of its specs."""
    if raw:
        from ..parse.parser import parse_module

        module = parse_module(read_source(file), "<stdin>" if file == "-" else file)
        if as_json:
            click.echo(json_text(node_to_json(module)))
        else:
            for stmt in module.statements:
                click.echo("\n".join(tree_lines(stmt)))
        return
    doc = load_input(file)
    names = list(doc.specs) if spec is None else [doc.spec(spec).name]
    if as_json:
        click.echo(json_text({"file": doc.filename, "signals": doc.signals, "specs": {
            n: {"horizon": _steps_horizon(doc.specs[n].formula), "formula": node_to_json(doc.specs[n].formula)}
            for n in names}}))
        return
    for n in names:
        s = doc.specs[n]
        reach = _steps_horizon(s.formula)
        reach = ("unbounded" if unbounded_future(s.formula) else "in seconds (stlc info)") if reach is None else reach
        click.echo(f"spec {n} (line {s.span.line if s.span else '?'}, horizon {reach})")
        click.echo("\n".join(tree_lines(s.formula, 1)))


@command("info")
@click.argument("file")
@click.option("--spec", "spec", default=None, metavar="NAME", help="Show only this spec.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def info_command(file: str, spec: str | None, as_json: bool) -> None:
    """Summarise FILE ('-' for standard input): signals and ranges, constants, definitions, specs and
    their horizons."""
    doc = load_input(file)
    summary = document_summary(doc, None if spec is None else [doc.spec(spec).name])
    click.echo(json.dumps(summary, indent=2) if as_json else summary_text(summary))


COMMANDS = (fmt_command, parse_command, info_command)
