"""The ``stlc`` command line.

Exit codes (stable, documented in README.md):
  0  success (for ``check``: the specification is satisfied)
  1  checked and violated (``check``), or not in canonical form (``fmt --check``)
  2  error in the user's input: syntax, names, types, files, options
  3  internal error of stlc (a bug: please report it)
  130 interrupted (Ctrl-C)

Commands import only what they need, so ``stlc fmt`` and ``stlc parse`` start without torch.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import traceback
from dataclasses import fields
from pathlib import Path
from typing import Any, NoReturn

import click

from . import __version__
from .parse import Document, StlError, ast, format_module, format_node, horizon, load, loads, past_depth
from .parse.analysis import signals_used
from .parse.document import read_source
from .parse.errors import Diagnostic
from .parse.parser import parse_module

EXIT_OK = 0
EXIT_VIOLATED = 1
EXIT_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130


class InputError(Exception):
    """A problem with the user's input that is not in a spec file (an option, a missing file)."""


def _fail(errors: list[Diagnostic], as_json: bool) -> NoReturn:
    for d in errors:
        click.echo(d.format(), err=True)
    if as_json:
        click.echo(json.dumps({"ok": False, "errors": [d.to_json() for d in errors]}))
    sys.exit(EXIT_INPUT)


class _Group(click.Group):
    """A click group that turns every exception into a message and a documented exit code."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except StlError as exc:
            _fail(exc.diagnostics, False)
        except InputError as exc:
            click.echo(f"stlc: error: {exc}", err=True)
            sys.exit(EXIT_INPUT)
        except (click.exceptions.Exit, click.ClickException, click.Abort, SystemExit):
            raise
        except KeyboardInterrupt:
            click.echo("stlc: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except BrokenPipeError:
            sys.stderr.close()
            sys.exit(EXIT_OK)
        except Exception as exc:  # a bug in stlc, never the user's fault
            if os.environ.get("STLC_DEBUG"):
                traceback.print_exc()
            click.echo(
                f"stlc: internal error: {type(exc).__name__}: {exc}\n"
                "This is a bug in stlc; set STLC_DEBUG=1 to see the traceback.",
                err=True,
            )
            sys.exit(EXIT_INTERNAL)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="stlc")
def main() -> None:
    """stlc: Signal Temporal Logic specifications, robustness, monitoring and synthesis.

    Exit codes: 0 ok, 1 checked and violated (or not formatted, for fmt --check),
    2 error in the input, 3 internal error.
    """


# ----------------------------------------------------------------------------- fmt


def _read_text(path: str) -> tuple[str, str]:
    if path == "-":
        data = sys.stdin.buffer.read()
        try:
            return data.decode("utf-8"), "<stdin>"
        except UnicodeDecodeError as exc:
            raise InputError(f"<stdin>: not valid UTF-8 (byte {exc.start})") from None
    return read_source(path), path


def _canonical(text: str, filename: str) -> str:
    module = parse_module(text, filename)
    result = format_module(module)
    again = parse_module(result, filename)
    if again != module or [c.text for c in again.comments] != [c.text for c in module.comments]:
        raise RuntimeError(f"the formatter changed the meaning of {filename}; nothing was written")
    return result


def _write_atomically(path: str, text: str) -> None:
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.chmod(tmp, target.stat().st_mode & 0o7777)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@main.command("fmt")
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
    unformatted = []
    errors: list[Diagnostic] = []
    for path in files:
        try:
            text, name = _read_text(path)
            result = _canonical(text, name)
        except StlError as exc:
            errors.extend(exc.diagnostics)
            continue
        if check:
            if result != text:
                unformatted.append(name)
                click.echo(f"{name}: not in canonical form", err=True)
        elif write:
            if result != text:
                _write_atomically(path, result)
                click.echo(f"reformatted {name}", err=True)
        else:
            click.echo(result, nl=False)
    if errors:
        _fail(errors, False)
    if unformatted:
        sys.exit(EXIT_VIOLATED)


# ----------------------------------------------------------------------------- parse


def node_to_json(node: Any) -> Any:
    """A node as JSON: its ``type``, its fields (children nested) and its ``span``."""
    if isinstance(node, ast.Node):
        out: dict[str, Any] = {"type": type(node).__name__}
        for f in fields(node):
            if f.name == "span":
                continue
            out[f.name] = node_to_json(getattr(node, f.name))
        if isinstance(node, ast.Interval) and isinstance(node.start, ast.Number):
            out["lo"], out["hi"] = node.lo, node.hi
        if node.span is not None:
            out["span"] = node.span.to_json()
        return out
    if isinstance(node, tuple):
        return [node_to_json(v) for v in node]
    if isinstance(node, float) and math.isinf(node):
        return None
    return node


def _tree_lines(node: ast.Node, depth: int = 0) -> list[str]:
    pad = "  " * depth
    name = type(node).__name__
    if isinstance(node, ast.Interval):
        return []
    if isinstance(node, (ast.Always, ast.Eventually, ast.Historically, ast.Once, ast.Until, ast.Since)):
        iv = node.interval
        label = f"{name} [{iv.lo}, {'inf' if iv.hi is None else iv.hi}]" if iv is not None else name
    elif isinstance(node, ast.Predicate):
        label = f"Predicate {format_node(node)}"
    elif isinstance(node, ast.Ref):
        label = f"Ref {format_node(node)}"
    elif isinstance(node, ast.BoolConst):
        label = f"BoolConst {format_node(node)}"
    else:
        label = name
    lines = [pad + label]
    if isinstance(node, ast.Predicate):
        return lines
    for child in ast.children(node):
        lines.extend(_tree_lines(child, depth + 1))
    return lines


def _load_document(file: str) -> Document:
    """A checked document from a path, or from standard input for '-'."""
    if file == "-":
        text, name = _read_text(file)
        return loads(text, name)
    return load(Path(file))


def _specs_of(doc: Document, spec: str | None) -> list[str]:
    if spec is None:
        return list(doc.specs)
    doc.spec(spec)  # raises with the list of names when unknown
    return [spec]


@main.command("parse")
@click.argument("file")
@click.option("--spec", "spec", default=None, metavar="NAME", help="Show only this spec.")
@click.option("--raw", is_flag=True, help="Show the tree as parsed, before names are resolved and checked.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON: node types, children and spans.")
def parse_command(file: str, spec: str | None, raw: bool, as_json: bool) -> None:
    """Parse and check FILE ('-' for standard input); print the checked syntax tree of its specs."""
    if raw:
        text, name = _read_text(file)
        module = parse_module(text, name)
        if as_json:
            click.echo(json.dumps(node_to_json(module), indent=2))
        else:
            for stmt in module.statements:
                click.echo("\n".join(_tree_lines(stmt)))
        return
    try:
        doc = _load_document(file)
        names = _specs_of(doc, spec)
    except StlError as exc:
        _fail(exc.diagnostics, as_json)
    if as_json:
        payload = {
            "file": doc.filename,
            "signals": doc.signals,
            "specs": {
                n: {"horizon": horizon(doc.specs[n].formula), "formula": node_to_json(doc.specs[n].formula)}
                for n in names
            },
        }
        click.echo(json.dumps(payload, indent=2))
        return
    for n in names:
        s = doc.specs[n]
        click.echo(f"spec {n} (line {s.span.line if s.span else '?'}, horizon {horizon(s.formula)})")
        click.echo("\n".join(_tree_lines(s.formula, 1)))


# ----------------------------------------------------------------------------- info


def _num(v: float | None) -> str:
    if v is None:
        return "-"
    return str(int(v)) if float(v).is_integer() else repr(v)


def _depth(v: float) -> int | None:
    return None if math.isinf(v) else int(v)


@main.command("info")
@click.argument("file")
@click.option("--spec", "spec", default=None, metavar="NAME", help="Show only this spec.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def info_command(file: str, spec: str | None, as_json: bool) -> None:
    """Summarise FILE ('-' for standard input): signals and ranges, constants, definitions, specs and
    their horizons."""
    try:
        doc = _load_document(file)
        names = _specs_of(doc, spec)
    except StlError as exc:
        _fail(exc.diagnostics, as_json)
    specs = []
    for n in names:
        f = doc.specs[n].formula
        pd = past_depth(f)
        specs.append({"name": n, "horizon": horizon(f), "past_depth": _depth(pd),
                      "signals": list(signals_used(f)), "formula": format_node(f),
                      "line": doc.specs[n].span.line if doc.specs[n].span else None})
    if as_json:
        click.echo(json.dumps({
            "file": doc.filename,
            "signals": [{"name": s.name, "lower": s.lower, "upper": s.upper} for s in doc.signal_info.values()],
            "constants": doc.constants,
            "definitions": [{"name": d.name, "params": list(d.params), "kind": d.kind}
                            for d in doc.definitions.values()],
            "specs": specs,
        }, indent=2))
        return
    out = [doc.filename]
    out.append(f"signals ({len(doc.signals)}, in channel order):")
    w = max((len(s) for s in doc.signals), default=0)
    for s in doc.signal_info.values():
        rng = f"[{_num(s.lower)}, {_num(s.upper)}]" if s.bounded else "unbounded"
        out.append(f"  {s.name.ljust(w)}  {rng}")
    if doc.constants:
        out.append("constants:")
        for k, v in doc.constants.items():
            out.append(f"  {k} = {_num(v)}")
    if doc.definitions:
        out.append("definitions:")
        heads = [d.name + (f"({', '.join(d.params)})" if d.params else "") for d in doc.definitions.values()]
        w = max(len(h) for h in heads)
        for head, d in zip(heads, doc.definitions.values()):
            out.append(f"  {head.ljust(w)}  {d.kind}")
    out.append("specs:")
    for s in specs:
        pd = "unbounded" if s["past_depth"] is None else s["past_depth"]
        out.append(f"  {s['name']}: horizon {s['horizon']}, past depth {pd}, reads {', '.join(s['signals']) or '-'}")
        out.append(f"    {s['formula']}")
    click.echo("\n".join(out))


# ----------------------------------------------------------------------------- check

SEMANTICS_NAMES = ("standard", "agm", "agm-unshifted", "smooth")


def _json_number(v: float) -> float | str:
    """JSON has no infinities: they travel as the strings "inf" and "-inf"."""
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")


@main.command("check")
@click.argument("spec_file", metavar="SPEC.stl")
@click.argument("trace_file", metavar="TRACE")
@click.option("--spec", "spec", default=None, metavar="NAME", help="The spec to check (default: the only one).")
@click.option("--semantics", type=click.Choice(SEMANTICS_NAMES), default="standard", show_default=True,
              help="Quantitative semantics of the robustness.")
@click.option("--temperature", type=click.FloatRange(min=0, min_open=True), default=10.0, show_default=True,
              help="Sharpness of the smooth semantics (larger: closer to standard).")
@click.option("--normalize", is_flag=True, help="Scale every predicate into [-1, 1] by the declared signal ranges.")
@click.option("--at", "at", type=click.IntRange(min=0), default=0, show_default=True,
              help="The step at which to evaluate the robustness.")
@click.option("--topic", default=None, metavar="TOPIC", help="MCAP: the topic whose messages carry the signals.")
@click.option("--episode", type=int, default=None, metavar="ID", help="MCAP: check only this episode.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def check_command(spec_file: str, trace_file: str, spec: str | None, semantics: str, temperature: float,
                  normalize: bool, at: int, topic: str | None, episode: int | None, as_json: bool) -> None:
    """Evaluate the robustness of a spec on recorded traces.

    TRACE is a CSV file (a header of signal names and an optional t/time column, then one row per
    step) or an MCAP file (JSON messages whose fields carry the signals; every finished episode,
    or --episode ID). Exit 0 when satisfied (robustness > 0; for several episodes: all of them),
    1 when violated, 2 for an input error.
    """
    import warnings

    from . import record  # noqa: F401 - registers the MCAP reader
    from .compile import StlWarning, compile as compile_spec
    from .traces import read_traces

    try:
        doc = load(Path(spec_file))
        chosen = doc.spec(spec)
        used = signals_used(chosen.formula)
        options = {"signals": used}
        if topic is not None:
            options["topic"] = topic
        if episode is not None:
            options["episode"] = episode
        traces = read_traces(trace_file, **options)
    except StlError as exc:
        _fail(exc.diagnostics, as_json)
    for trace in traces:
        for note in trace.warnings:
            click.echo(f"warning: {note}", err=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", StlWarning)
        try:
            robustness = compile_spec(chosen, semantics, normalize=normalize, temperature=temperature)
        except StlError as exc:
            _fail(exc.diagnostics, as_json)
        except ValueError as exc:  # an option the semantics refuses, e.g. an infinite temperature
            raise InputError(str(exc)) from None
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    results = []
    for trace in traces:
        where = f"{trace.source}" + (f" ({trace.label})" if trace.label else "")
        missing = [s for s in used if s not in trace.names]
        if missing:
            raise InputError(f"{where}: spec '{chosen.name}' reads signal(s) {', '.join(missing)} that the "
                             f"trace lacks; the trace has: {', '.join(trace.names) or 'no signal columns'}")
        for extra in (n for n in trace.names if n not in doc.signals):
            click.echo(f"warning: {where}: ignoring column '{extra}', which is not a signal of "
                       f"{doc.filename}", err=True)
        needed = at + robustness.horizon + 1
        if trace.samples < needed:
            step = f" at step {at}" if at else ""
            raise InputError(f"{where}: spec '{chosen.name}' has horizon {robustness.horizon}, so its "
                             f"robustness{step} needs at least {needed} samples; the trace has {trace.samples}")
        names = tuple(n for n in doc.signals if n in trace.names)
        value = float(robustness.at(trace.mapping(names), at))
        results.append((trace, value))
    satisfied = all(v > 0 for _, v in results)
    common = {"spec": chosen.name, "file": doc.filename, "trace": traces[0].source, "semantics": semantics,
              "horizon": robustness.horizon, "at": at,
              **({"temperature": temperature} if semantics == "smooth" else {}),
              **({"normalized": True} if normalize else {})}
    if len(results) == 1:
        trace, value = results[0]
        if as_json:
            click.echo(json.dumps({**common, "robustness": _json_number(value), "satisfied": value > 0,
                                   "samples": trace.samples, **({"episode": trace.label} if trace.label else {})}))
        else:
            verdict = "satisfied" if value > 0 else "violated"
            label = f" ({trace.label})" if trace.label else ""
            click.echo(f"{chosen.name}{label}: {verdict}, robustness {value:.6g} at step {at} "
                       f"({robustness.semantics.describe()}, horizon {robustness.horizon}, {trace.samples} samples)")
    elif as_json:
        click.echo(json.dumps({**common, "satisfied": satisfied, "episodes": [
            {"episode": t.label, "robustness": _json_number(v), "satisfied": v > 0, "samples": t.samples}
            for t, v in results]}))
    else:
        width = max(len(t.label or "-") for t, _ in results)
        click.echo(f"{'episode'.ljust(width)}  {'robustness':>12}  verdict")
        for t, v in results:
            click.echo(f"{(t.label or '-').ljust(width)}  {v:>12.6g}  {'satisfied' if v > 0 else 'violated'}")
        good = sum(v > 0 for _, v in results)
        click.echo(f"{chosen.name}: {good} of {len(results)} episodes satisfied "
                   f"({robustness.semantics.describe()}, horizon {robustness.horizon})")
    sys.exit(EXIT_OK if satisfied else EXIT_VIOLATED)


# ----------------------------------------------------------------------------- monitor


def _bound_text(v: float) -> str:
    return f"{v:.6g}"


@main.command("monitor")
@click.argument("spec_file", metavar="SPEC.stl")
@click.argument("input_file", metavar="INPUT")
@click.option("--spec", "spec", default=None, metavar="NAME", help="The spec to monitor (default: the only one).")
@click.option("--semantics", type=click.Choice(SEMANTICS_NAMES), default="standard", show_default=True)
@click.option("--temperature", type=click.FloatRange(min=0, min_open=True), default=10.0, show_default=True,
              help="Sharpness of the smooth semantics.")
@click.option("--normalize", is_flag=True, help="Scale every predicate into [-1, 1] by the declared signal ranges.")
@click.option("--mode", type=click.Choice(["prefix", "stream"]), default="prefix", show_default=True,
              help="prefix: an interval for the robustness at step 0 after every sample; stream: the "
                   "robustness at every step, as soon as it is known.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object per sample (JSON lines).")
def monitor_command(spec_file: str, input_file: str, spec: str | None, semantics: str, temperature: float,
                    normalize: bool, mode: str, as_json: bool) -> None:
    """Monitor a CSV stream (a file, or '-' for standard input; header first) sample by sample.

    Prints one line per sample as it arrives. Exit 0 when the spec is satisfied at step 0, 1 when
    violated, 2 for an input error or an input that ends before the verdict is known.
    """
    import csv

    from .monitor import monitor
    from .traces import TIME_COLUMNS

    try:
        doc = load(Path(spec_file))
        chosen = doc.spec(spec)
    except StlError as exc:
        _fail(exc.diagnostics, as_json)
    try:
        mon = monitor(chosen, semantics, mode, normalize=normalize, temperature=temperature)
    except StlError as exc:
        _fail(exc.diagnostics, as_json)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    name = "<stdin>" if input_file == "-" else input_file
    try:
        stream = sys.stdin if input_file == "-" else open(input_file, encoding="utf-8", newline="")
    except OSError as exc:
        raise InputError(f"{name}: cannot read the file: {exc.strerror or exc}") from None
    columns: list[str] | None = None
    index: list[int] = []
    verdict = None
    used = set(signals_used(chosen.formula))

    def fail(line: int, message: str) -> NoReturn:
        click.echo(f"{name}:{line}:1: error: {message}", err=True)
        sys.exit(EXIT_INPUT)

    with stream:
        for number, line in enumerate(stream, start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                cells = [c.strip() for c in next(csv.reader([line]))]
            except csv.Error as exc:
                fail(number, f"not a CSV line ({exc})")
            if columns is None:
                columns = cells
                missing = [s for s in doc.signals if s in used and s not in columns]
                if missing:
                    fail(number, f"the header lacks signal(s) {', '.join(missing)} that spec '{chosen.name}' "
                                 f"reads; it has: {', '.join(columns)}")
                for extra in (c for c in columns if c not in doc.signals and c not in TIME_COLUMNS):
                    click.echo(f"warning: {name}: ignoring column '{extra}', which is not a signal", err=True)
                index = [columns.index(s) if s in columns else -1 for s in doc.signals]
                continue
            if len(cells) != len(columns):
                fail(number, f"row has {len(cells)} cells, the header has {len(columns)} columns")
            sample = []
            for sig, j in zip(doc.signals, index):
                if j < 0:
                    sample.append(0.0)  # a signal the spec does not read
                    continue
                try:
                    v = float(cells[j])
                except ValueError:
                    fail(number, f"column '{sig}': '{cells[j]}' is not a number")
                if not math.isfinite(v):
                    fail(number, f"column '{sig}': {cells[j]} is not a finite number")
                sample.append(v)
            verdict = mon.update(sample)
            if as_json:
                click.echo(json.dumps({
                    "t": verdict.t, "lower": _json_number(verdict.lower), "upper": _json_number(verdict.upper),
                    "verdict": verdict.verdict, "decided_at": verdict.decided_at,
                    **({"values": [[k, _json_number(v)] for k, v in verdict.values]} if mode == "stream" else {}),
                }))
            else:
                text = f"{verdict.t}: [{_bound_text(verdict.lower)}, {_bound_text(verdict.upper)}] {verdict.verdict}"
                if verdict.values:
                    text += "  " + " ".join(f"rho({k})={v:.6g}" for k, v in verdict.values)
                click.echo(text)
            sys.stdout.flush()
    if columns is None:
        raise InputError(f"{name}: the input is empty; expected a header row of signal names")
    if verdict is None or verdict.verdict == "undecided":
        seen = 0 if verdict is None else verdict.t + 1
        raise InputError(f"{name}: the input ended after {seen} samples with the verdict undecided; spec "
                         f"'{chosen.name}' (horizon {mon.horizon}) decides by {mon.horizon + 1} samples")
    sys.exit(EXIT_OK if verdict.verdict == "satisfied" else EXIT_VIOLATED)


# ----------------------------------------------------------------------------- plot


@main.command("plot")
@click.argument("recording", metavar="EPISODES.mcap")
@click.option("-o", "--output", required=True, metavar="FIG.png", help="The figure to write (PNG, PDF or SVG).")
@click.option("--episode", "episodes", type=int, multiple=True, metavar="ID", help="Plot only these episodes.")
@click.option("--force", is_flag=True, help="Overwrite an existing figure.")
def plot_command(recording: str, output: str, episodes: tuple[int, ...], force: bool) -> None:
    """Draw the episodes of a recording: paths with regions and obstacles, and the monitor
    interval (or the final robustness) over time."""
    from .record import read_recording
    from .record.plot import plot_recording

    if Path(output).exists() and not force:
        raise InputError(f"{output} exists; pass --force to overwrite it")
    rec = read_recording(recording)
    for note in rec.warnings:
        click.echo(f"warning: {note}", err=True)
    drawn = plot_recording(rec, Path(output), episodes=episodes or None)
    click.echo(f"wrote {output} ({drawn} episodes)", err=True)


# ----------------------------------------------------------------------------- synth


def _default_scenario(spec_file: str) -> str | None:
    candidate = Path(spec_file).with_suffix(".toml")
    return str(candidate) if candidate.is_file() else None


@main.command("synth")
@click.argument("spec_file", metavar="SPEC.stl")
@click.option("--dynamics", default=None, metavar="NAME",
              help="unicycle, single-integrator, double-integrator, linear (matrices in the scenario), or a "
                   "registered model. Default: the scenario's [dynamics] name.")
@click.option("--method", type=click.Choice(["rnn", "direct", "mpc"]), default="rnn", show_default=True,
              help="rnn: the whole pipeline (dataset, training, evaluation); direct: Pb. 2.A episodes; mpc: Pb. 2.B.")
@click.option("--reference", type=click.Choice(["direct", "mpc"]), default=None,
              help="rnn: the solver that makes the dataset (default: the scenario's method).")
@click.option("--trajectories", type=click.IntRange(min=2), default=500, show_default=True,
              help="rnn: satisfying trajectories in the dataset.")
@click.option("--epochs", type=click.IntRange(min=1), default=300, show_default=True, help="rnn: training epochs.")
@click.option("--dagger-rounds", type=click.IntRange(min=0), default=5, show_default=True,
              help="rnn: DAgger rounds after imitation (0: the paper's plain imitation).")
@click.option("--tests", type=click.IntRange(min=1), default=1000, show_default=True,
              help="rnn: random tests with unseen obstacles.")
@click.option("--workers", type=click.IntRange(min=1), default=max(1, min(2, os.cpu_count() or 1)), show_default=True,
              help="rnn: worker processes for the dataset and the DAgger labels.")
@click.option("--scenario", "scenario_file", default=None, metavar="FILE.toml",
              help="Initial states, obstacles, barriers, weights, solver effort. Default: SPEC.toml beside the spec.")
@click.option("--spec", "spec", default=None, metavar="NAME", help="The spec to synthesize for (default: the scenario's, "
              "or the only one).")
@click.option("--episodes", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Episode i draws from seed (S, i).")
@click.option("--batch", type=click.IntRange(min=1), default=32, show_default=True,
              help="Episodes solved in lockstep as one tensor program (timings are then per episode, amortised).")
@click.option("--out", "out_dir", default=None, metavar="DIR",
              help="Where episodes.mcap and summary.json go. Default: runs/<spec>-<method>.")
@click.option("--force", is_flag=True, help="Overwrite an existing episodes.mcap / summary.json in DIR.")
@click.option("--device", default=None, metavar="DEV", help="torch device, e.g. cuda (default: cpu).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
def synth_command(spec_file: str, dynamics: str | None, method: str, reference: str | None, trajectories: int,
                  epochs: int, dagger_rounds: int, tests: int, workers: int, scenario_file: str | None,
                  spec: str | None, episodes: int, seed: int, batch: int, out_dir: str | None, force: bool,
                  device: str | None, as_json: bool) -> None:
    """Synthesize a controller: the RNN+CBF pipeline (default), or direct-solution episodes.

    --method rnn: make a dataset of satisfying trajectories with the direct solution, train the
    LSTM, test it (and the direct solution) on random tests with unseen obstacles; DIR gets
    dataset/, model.pt, rnn_episodes.mcap, report.json and plots. Exit 0 when every test is safe
    and satisfying, 1 when some is not.

    --method direct|mpc: run EPISODES episodes, record each to DIR/episodes.mcap, write
    DIR/summary.json. Exit 0 when every episode is safe and satisfying, 1 when some is not.
    Exit 2 for an input error.
    """
    import dataclasses

    if method == "rnn":
        _synth_rnn(spec_file, scenario_file, spec, dynamics, reference, trajectories, epochs, dagger_rounds, tests,
                   workers, seed, out_dir, force, as_json)
        return

    import torch
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .record import Recorder
    from .synth.dynamics import StlDynamicsError
    from .synth.runner import Synthesizer
    from .synth.scenario import Scenario, load_scenario

    torch.set_num_threads(1)  # measured: one thread is faster for these small, overhead-bound problems
    doc = load(Path(spec_file))
    scenario_file = scenario_file or _default_scenario(spec_file)
    scenario = load_scenario(scenario_file) if scenario_file else Scenario(path="<no scenario>",
                                                                          name=Path(spec_file).stem)
    if spec is not None:
        scenario = dataclasses.replace(scenario, spec=spec)
    if device is not None:
        try:
            torch.device(device)
        except RuntimeError:
            raise InputError(f"--device {device}: not a torch device (e.g. cpu, cuda, cuda:1)") from None
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise InputError(f"--device {device}: CUDA is not available on this machine")
    try:
        synth = Synthesizer(doc, scenario, dynamics=dynamics, method=method, device=device)
    except StlDynamicsError as exc:
        raise InputError(f"{scenario.path}: {exc}") from None
    chosen = synth.spec.name
    out = Path(out_dir) if out_dir else Path("runs") / f"{Path(spec_file).stem}-{synth.method}"
    mcap_path, summary_path = out / "episodes.mcap", out / "summary.json"

    existing = [str(p) for p in (mcap_path, summary_path) if p.exists()]
    if existing and not force:
        raise InputError(f"{', '.join(existing)} exist(s); pass --force to overwrite, or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(mcap_path, state=synth.dynamics.state_names, control=synth.dynamics.control_names,
                        spec_text=doc.text, spec_name=chosen, scenario=scenario.as_json(), force=force)
    err = Console(stderr=True)
    columns = [TextColumn(f"{chosen} {synth.method}"), BarColumn(), MofNCompleteColumn(), TextColumn("steps"),
               TimeElapsedColumn(), TimeRemainingColumn()]
    try:
        with recorder, Progress(*columns, console=err, transient=True, disable=not err.is_terminal) as bar:
            task = bar.add_task("episodes", total=episodes * synth.K)
            results, summary = synth.run(episodes, seed=seed, batch=batch, recorder=recorder,
                                         on_step=lambda n: bar.advance(task, n))
    except KeyboardInterrupt:
        err.print(f"interrupted: the finished episodes are in {mcap_path}")
        raise
    report = {
        "spec": chosen, "file": doc.filename, "scenario": scenario.path, "method": synth.method,
        "dynamics": synth.dynamics.name, "semantics": scenario.semantics, "seed": seed, "episodes": episodes,
        "batch": batch, "horizon": synth.K,
        "success_rate": summary.success_rate, "satisfied_rate": summary.satisfied_rate,
        "safe_rate": summary.safe_rate, "safety_violations": summary.safety_violations,
        "steps_without_safe_control": summary.unsafe_steps, "rescue_solves": summary.rescues,
        "mean_robustness_successful": {k: _json_number(v) if not math.isnan(v) else None
                                       for k, v in summary.mean_robustness_successful.items()},
        "median_reference_solve_seconds": summary.median_reference_solve_seconds,
        "median_cbf_solve_seconds": summary.median_cbf_solve_seconds,
        "median_episode_seconds": summary.median_episode_seconds,
        "total_seconds": summary.total_seconds,
        "failed_episodes": [r.index for r in results if not r.success],
        "recording": str(mcap_path), "summary": str(summary_path),
    }
    tmp = summary_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, summary_path)
    if as_json:
        click.echo(json.dumps(report))
    else:
        from rich.table import Table

        table = Table(title=f"{chosen}: {synth.method} solution, {episodes} episodes "
                            f"({synth.dynamics.name}, {scenario.semantics}, seed {seed})")
        table.add_column("measure")
        table.add_column("value", justify="right")
        rows = [
            ("success rate (safe and satisfying)", f"{summary.success_rate:.1%}"),
            ("satisfying / safe", f"{summary.satisfied_rate:.1%} / {summary.safe_rate:.1%}"),
            ("episodes with a safety violation", str(summary.safety_violations)),
            ("steps with no safe control", str(summary.unsafe_steps)),
            *[(f"mean robustness of successes ({k})", f"{v:.4f}") for k, v in summary.mean_robustness_successful.items()],
            ("median reference solve", f"{summary.median_reference_solve_seconds * 1e3:.2f} ms"),
            ("median CBF solve", f"{summary.median_cbf_solve_seconds * 1e3:.3f} ms"),
            ("median episode", f"{summary.median_episode_seconds:.3f} s"),
            ("total", f"{summary.total_seconds:.1f} s"),
        ]
        for name, value in rows:
            table.add_row(name, value)
        Console().print(table)
        if batch > 1:
            click.echo(f"timings are per episode, amortised over batches of {batch}; --batch 1 gives latencies")
        click.echo(f"wrote {mcap_path} and {summary_path}")
    sys.exit(EXIT_OK if summary.success_rate == 1.0 else EXIT_VIOLATED)


# ----------------------------------------------------------------------------- the RNN stage


def _synth_rnn(spec_file: str, scenario_file: str | None, spec: str | None, dynamics: str | None,
               reference: str | None, trajectories: int, epochs: int, dagger_rounds: int, tests: int, workers: int,
               seed: int, out_dir: str | None, force: bool, as_json: bool) -> None:
    """dataset -> train -> eval, in one directory."""
    import torch
    from rich.console import Console

    torch.set_num_threads(1)
    config = _synth_config(spec_file, scenario_file, spec, dynamics, reference)
    out = Path(out_dir) if out_dir else Path("runs") / f"{Path(spec_file).stem}-rnn"
    model_path = out / "model.pt"
    if (out / "report.json").exists() and not force:
        raise InputError(f"{out / 'report.json'} exists; pass --force to overwrite, or choose another --out")
    err = Console(stderr=True)
    err.print(f"[1/3] dataset: {trajectories} satisfying trajectories -> {out / 'dataset'}")
    data = _run_dataset(config, out / "dataset", trajectories, seed, 50, workers, None)
    ds = _dataset_report(data, out / "dataset")
    err.print(f"      {data.size} from {data.episodes_run} episodes in {ds['dataset_seconds']:.1f} s")
    err.print(f"[2/3] training: {epochs} epochs, {dagger_rounds} DAgger rounds -> {model_path}")
    tr = _run_train(str(out / "dataset"), model_path, {"epochs": epochs, "seed": seed}, True,
                    dagger_rounds=dagger_rounds, workers=workers)
    err.print(f"      {tr['train_seconds']:.1f} s")
    err.print(f"[3/3] evaluation: {tests} random tests (seed {seed + 1}) -> {out}")
    ev = _run_eval(str(model_path), out, tests, seed + 1, True, True)
    report = {**{f"dataset_{k}" if not k.startswith("dataset") else k: v for k, v in ds.items()},
              **{f"train_{k}" if not k.startswith("train") else k: v for k, v in tr.items()}, **ev}
    tmp = (out / "report.json").with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, out / "report.json")
    if as_json:
        click.echo(json.dumps(report))
    else:
        Console().print(_table(report))
        click.echo(f"dataset {data.size} trajectories in {ds['dataset_seconds']:.1f} s; training {tr['train_seconds']:.1f} s")
        click.echo(f"* direct-solution timings are per episode, amortised over batches; RNN timings are latencies. "
                   f"Wrote {out}")
    sys.exit(EXIT_OK if report["rnn_success_rate"] == 1.0 else EXIT_VIOLATED)





def _synth_config(spec_file: str, scenario_file: str | None, spec: str | None, dynamics: str | None,
                  method: str | None) -> dict[str, Any]:
    """What a worker needs to rebuild the synthesizer: texts, not objects."""
    doc = load(Path(spec_file))
    scenario_file = scenario_file or _default_scenario(spec_file)
    scenario_text = read_source(scenario_file) if scenario_file else None
    if scenario_file:
        from .synth.scenario import load_scenario

        scenario = load_scenario(scenario_file)
        spec = spec or scenario.spec
    return {"spec_text": doc.text, "spec_file": doc.filename, "spec_name": doc.spec(spec).name,
            "scenario_text": scenario_text, "scenario_path": scenario_file, "dynamics": dynamics, "method": method}


def _synthesizer_of(config: dict[str, Any]):
    from .synth.dataset import _make_synthesizer
    from .synth.dynamics import StlDynamicsError

    try:
        return _make_synthesizer(config)
    except StlDynamicsError as exc:
        raise InputError(f"{config['scenario_path'] or config['spec_file']}: {exc}") from None


def _progress(label: str, total: int, unit: str):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    err = Console(stderr=True)
    return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn(unit), TimeElapsedColumn(),
                    TextColumn("ETA"), TimeRemainingColumn(), console=err, transient=True, disable=not err.is_terminal)


def _run_dataset(config: dict[str, Any], out: Path, trajectories: int, seed: int, batch: int, workers: int,
                 ray: str | None) -> "Any":
    from .synth.dataset import generate_dataset

    _synthesizer_of(config)  # input errors before any worker starts
    t0 = __import__("time").perf_counter()
    with _progress("dataset", trajectories, "satisfying trajectories") as bar:
        task = bar.add_task("dataset", total=trajectories)
        data = generate_dataset(config, out, target=trajectories, seed=seed, batch=batch, workers=workers,
                                ray_address=ray, progress=lambda ok, n: bar.update(task, completed=min(ok, trajectories)))
    data.meta["wall_seconds"] = __import__("time").perf_counter() - t0
    return data


def _dataset_report(data, out: Path) -> dict[str, Any]:
    return {"dataset": str(out), "trajectories": data.size, "episodes_run": data.episodes_run,
            "satisfying_fraction": data.size / max(data.episodes_run, 1),
            "dataset_seconds": data.meta.get("wall_seconds"),
            "dataset_controller_seconds": data.seconds,
            **{f"mean_robustness_{k.replace('-', '_')}": float(v.mean()) for k, v in data.robustness.items()}}


@main.command("dataset")
@click.argument("spec_file", metavar="SPEC.stl")
@click.option("--scenario", "scenario_file", default=None, metavar="FILE.toml", help="Default: SPEC.toml beside the spec.")
@click.option("--spec", default=None, metavar="NAME")
@click.option("--dynamics", default=None, metavar="NAME")
@click.option("--method", type=click.Choice(["direct", "mpc"]), default=None, help="Reference solver (default: the scenario's).")
@click.option("--trajectories", type=click.IntRange(min=1), default=500, show_default=True,
              help="Satisfying trajectories to keep.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--batch", type=click.IntRange(min=1), default=50, show_default=True, help="Episodes per shard (lockstep).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Local worker processes.")
@click.option("--ray", "ray", default=None, metavar="ADDRESS", help="Run shards on a Ray cluster ('local' starts one).")
@click.option("--import-npy", "import_npy", nargs=2, default=None, metavar="Q.npy U.npy",
              help="Import trajectories made elsewhere: states (M, n, K+1) and reference controls (M, m, K).")
@click.option("--control-scale", default=None, metavar="A,B",
              help="With --import-npy: factors for the controls (the authors' case study 1: 0.5,0.1666667).")
@click.option("--out", "out_dir", required=True, metavar="DIR", help="The dataset directory (resumed if it exists).")
@click.option("--json", "as_json", is_flag=True)
def dataset_command(spec_file: str, scenario_file: str | None, spec: str | None, dynamics: str | None,
                    method: str | None, trajectories: int, seed: int, batch: int, workers: int, ray: str | None,
                    import_npy: tuple[str, str] | None, control_scale: str | None, out_dir: str, as_json: bool) -> None:
    """Generate (or import) a dataset of satisfying trajectories for the RNN.

    Runs direct-solution episodes until TRAJECTORIES are safe and satisfying; shards of --batch
    episodes run on --workers processes (or --ray); an interrupted run resumes in the same --out.
    Format: docs/rnn.md.
    """
    import numpy as np

    config = _synth_config(spec_file, scenario_file, spec, dynamics, method)
    out = Path(out_dir)
    if import_npy:
        from .synth.dataset import import_arrays
        from .synth.pipeline import authors_arrays

        synth = _synthesizer_of(config)
        arrays = []
        for name in import_npy:
            try:
                arrays.append(np.load(name))
            except (OSError, ValueError) as exc:
                raise InputError(f"{name}: cannot read a .npy array: {exc}") from None
        try:
            scale = tuple(float(v) for v in control_scale.split(",")) if control_scale else (1.0,) * synth.dynamics.m
        except ValueError:
            raise InputError(f"--control-scale {control_scale}: expected numbers separated by commas, "
                             f"e.g. 0.5,0.1666667") from None
        try:
            states, reference, rob = authors_arrays(arrays[0], arrays[1], scale, synth)
        except ValueError as exc:
            raise InputError(f"{import_npy[0]}, {import_npy[1]}: {exc}") from None
        lo, hi = np.array(synth.dynamics.u_low), np.array(synth.dynamics.u_high)
        outside = int(((reference < lo - 1e-9) | (reference > hi + 1e-9)).any(axis=(1, 2)).sum())
        if outside:
            click.echo(f"warning: {outside} imported trajectories have controls outside the box; they are kept",
                       err=True)
        meta = {"imported_from": [str(Path(n).resolve()) for n in import_npy], "control_scale": list(scale),
                **{k: config[k] for k in ("spec_text", "spec_name", "spec_file", "scenario_text", "scenario_path")},
                "dynamics": synth.dynamics.name, "method": "imported", "seed": None, "horizon": synth.K,
                "semantics": synth.scenario.semantics, "state_names": list(synth.dynamics.state_names),
                "control_names": list(synth.dynamics.control_names), "u_low": list(synth.dynamics.u_low),
                "u_high": list(synth.dynamics.u_high)}
        data = import_arrays(states, reference, meta, out, rob)
    else:
        data = _run_dataset(config, out, trajectories, seed, batch, workers, ray)
    report = _dataset_report(data, out)
    if as_json:
        click.echo(json.dumps(report))
    else:
        click.echo(f"{out}: {data.size} satisfying trajectories from {data.episodes_run} episodes"
                   + (f" in {report['dataset_seconds']:.1f} s" if report.get("dataset_seconds") else "")
                   + f"; mean robustness agm {report['mean_robustness_agm']:.4f}, "
                   f"agm-unshifted {report['mean_robustness_agm_unshifted']:.4f}")


def _run_train(dataset_dir: str, model_path: Path, config_kwargs: dict[str, Any], force: bool, *,
               consistent: bool = True, dagger_rounds: int = 5, dagger_size: int = 500, workers: int = 1) -> dict[str, Any]:
    from .synth.dataset import load_dataset
    from .synth.pipeline import fit_policy
    from .synth.rnn import TrainConfig, save_policy

    if model_path.exists() and not force:
        raise InputError(f"{model_path} exists; pass --force to overwrite it")
    data = load_dataset(dataset_dir)
    if data.size < 2:
        raise InputError(f"{dataset_dir}: {data.size} trajectory; training needs at least 2")
    cfg = TrainConfig(**config_kwargs)
    meta = data.meta
    worker_config = {"spec_text": meta["spec_text"], "spec_file": meta["spec_file"], "spec_name": meta["spec_name"],
                     "scenario_text": meta["scenario_text"], "scenario_path": meta["scenario_path"],
                     "dynamics": meta["dynamics"], "method": meta["method"] if meta["method"] in ("direct", "mpc") else None}
    synth = _synthesizer_of(worker_config)
    info = {"spec_text": meta["spec_text"], "spec_name": meta["spec_name"], "spec_file": meta["spec_file"],
            "scenario_text": meta["scenario_text"], "scenario_path": meta["scenario_path"],
            "dynamics": meta["dynamics"], "state_names": meta["state_names"], "control_names": meta["control_names"],
            "dataset": str(Path(dataset_dir).resolve()), "dataset_size": data.size, "train": dict(cfg.__dict__)}
    per_round = max(1, cfg.epochs // 3)  # DAgger rounds continue from the current weights
    total = cfg.epochs + dagger_rounds * per_round
    with _progress("training", total, "epochs") as bar:
        task = bar.add_task("train", total=total)
        done = {"offset": 0}

        def on_stage(kind: str, r: int) -> None:
            done["offset"] = 0 if r == 0 else cfg.epochs + (r - 1) * per_round
            bar.update(task, description="DAgger: labelling" if kind == "dagger" else "imitation")

        def on_epoch(e: int, tl: float, vl: float) -> None:
            bar.update(task, completed=done["offset"] + e)

        policy, fit = fit_policy(data, synth, cfg, consistent=consistent, dagger_rounds=dagger_rounds,
                                 dagger_size=dagger_size, dagger_epochs=per_round, workers=workers,
                                 worker_config=worker_config, on_stage=on_stage, on_epoch=on_epoch,
                                 checkpoint=lambda pol, stages: save_policy(
                                     pol, model_path.with_suffix(".checkpoint.pt"), {**info, "stages": list(stages)}))
    info.update({"fit": fit, "train_seconds": fit["train_seconds"]})
    save_policy(policy, model_path, info)
    return {"model": str(model_path), "train_seconds": fit["train_seconds"], "epochs": cfg.epochs,
            "dataset_size": data.size, "consistent_size": fit["consistent_size"], "final_size": fit["final_size"],
            "dagger_rounds": dagger_rounds, "stages": fit["stages"],
            "validation_loss": fit["stages"][-1]["validation_loss"]}


@main.command("train")
@click.argument("dataset_dir", metavar="DATASET")
@click.option("--out", "model_file", default=None, metavar="MODEL.pt", help="Default: DATASET/../model.pt.")
@click.option("--epochs", type=click.IntRange(min=1), default=300, show_default=True)
@click.option("--hidden", type=click.IntRange(min=1), default=64, show_default=True)
@click.option("--layers", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--dropout", type=click.FloatRange(0, 1, max_open=True), default=0.5, show_default=True)
@click.option("--lr", "learning_rate", type=click.FloatRange(min=0, min_open=True), default=0.01, show_default=True)
@click.option("--batch", type=click.IntRange(min=1), default=128, show_default=True)
@click.option("--validation", type=click.FloatRange(0, 1, max_open=True), default=0.1, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--consistent/--no-consistent", default=True, show_default=True,
              help="Drop demonstrations whose choice of alternative disagrees with their neighbours'.")
@click.option("--dagger-rounds", type=click.IntRange(min=0), default=5, show_default=True,
              help="Rounds of DAgger: the expert labels the states the RNN visits (0: plain imitation, as the paper).")
@click.option("--dagger-size", type=click.IntRange(min=1), default=500, show_default=True,
              help="Trajectories run and labelled per DAgger round.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Processes for labelling.")
@click.option("--force", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def train_command(dataset_dir: str, model_file: str | None, epochs: int, hidden: int, layers: int, dropout: float,
                  learning_rate: float, batch: int, validation: float, seed: int, consistent: bool, dagger_rounds: int,
                  dagger_size: int, workers: int, force: bool, as_json: bool) -> None:
    """Train the LSTM policy on a dataset's reference controls (MSE over whole sequences)."""
    import torch

    torch.set_num_threads(1)
    model_path = Path(model_file) if model_file else Path(dataset_dir).resolve().parent / "model.pt"
    report = _run_train(dataset_dir, model_path, dict(epochs=epochs, hidden=hidden, layers=layers, dropout=dropout,
                                                      learning_rate=learning_rate, batch=batch,
                                                      validation=validation, seed=seed), force,
                        consistent=consistent, dagger_rounds=dagger_rounds, dagger_size=dagger_size, workers=workers)
    if as_json:
        click.echo(json.dumps(report))
    else:
        for st in report["stages"]:
            click.echo(f"  {st['stage']}: {st['trajectories']} trajectories, {st['seconds']:.1f} s, validation MSE "
                       f"{st['validation_loss']:.3g}" + (f", RNN success on new draws {st['rnn_success_on_new_draws']:.1%}"
                                                         if "rnn_success_on_new_draws" in st else ""))
        click.echo(f"wrote {model_path}: {report['train_seconds']:.1f} s in all")


def _run_eval(model_path: str, out: Path, tests: int, seed: int, direct: bool, force: bool) -> dict[str, Any]:
    from .record import Recorder, read_recording
    from .record.plot import plot_recording
    from .synth.dataset import load_dataset
    from .synth.pipeline import evaluate
    from .synth.rnn import load_policy

    policy, info = load_policy(model_path)
    mcap_path, report_path = out / "rnn_episodes.mcap", out / "report.json"
    existing = [str(p) for p in (mcap_path, report_path) if p.exists()]
    if existing and not force:
        raise InputError(f"{', '.join(existing)} exist(s); pass --force to overwrite, or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    config = {k: info[k] for k in ("spec_text", "spec_file", "spec_name", "scenario_text", "scenario_path")}
    config.update({"dynamics": info["dynamics"], "method": None})
    synth = _synthesizer_of(config)
    if tuple(info["state_names"]) != synth.dynamics.state_names:
        raise InputError(f"{model_path}: the model's states {info['state_names']} are not the dynamics' "
                         f"{list(synth.dynamics.state_names)}")
    dataset = None
    try:
        dataset = load_dataset(info["dataset"])
    except Exception:  # noqa: BLE001 - the dataset may have moved: its figures are then left out
        dataset = None
    total = tests * (2 if direct else 1)
    with _progress("evaluation", total, "tests") as bar:
        task = bar.add_task("eval", total=total)
        counts = {"rnn": 0, "direct": 0}

        def on_progress(kind: str, n: int) -> None:
            if kind == "rnn":
                counts["rnn"] = n
            else:
                counts["direct"] += n / synth.K
            bar.update(task, completed=counts["rnn"] + counts["direct"])

        report, rnn, _ = evaluate(policy, synth, tests=tests, seed=seed, direct=direct, dataset=dataset,
                                  on_progress=on_progress)
    doc_text = info["spec_text"]
    with Recorder(mcap_path, state=synth.dynamics.state_names, control=synth.dynamics.control_names,
                  spec_text=doc_text, spec_name=info["spec_name"], scenario=synth.scenario.as_json(),
                  force=force) as rec:
        for r in rnn:
            synth.record(rec, r)
    try:
        plot_recording(read_recording(mcap_path), out / "rnn_episodes.png", episodes=list(range(min(tests, 30))))
    except Exception:  # noqa: BLE001
        pass
    report.update({"model": str(model_path), "recording": str(mcap_path), "report": str(report_path),
                   "spec": info["spec_name"], "dynamics": info["dynamics"]})
    tmp = report_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, report_path)
    return report


def _table(report: dict[str, Any]) -> "Any":
    from rich.table import Table

    table = Table(title=f"{report.get('spec', '')}: RNN+CBF vs direct solution on {report['tests']} random tests")
    table.add_column("")
    table.add_column("direct solution", justify="right")
    table.add_column("RNN solution", justify="right")
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    num = lambda v, f=".4f": "-" if v is None else format(v, f)  # noqa: E731
    table.add_row("success rate (safe and satisfying)", pct(report.get("direct_success_rate")), pct(report["rnn_success_rate"]))
    table.add_row("safety violations", str(report.get("direct_safety_violations", "-")), str(report["rnn_safety_violations"]))
    table.add_row("mean robustness, agm-unshifted (paper's)", num(report.get("direct_mean_robustness_agm_unshifted")),
                  num(report["rnn_mean_robustness_agm_unshifted"]))
    table.add_row("mean robustness, agm", num(report.get("direct_mean_robustness_agm")), num(report["rnn_mean_robustness_agm"]))
    if "dataset_mean_robustness_agm_unshifted" in report:
        table.add_row("dataset mean robustness (agm-unshifted / agm)",
                      f"{report['dataset_mean_robustness_agm_unshifted']:.4f} / {report['dataset_mean_robustness_agm']:.4f}", "")
    table.add_row("one step (reference solve / RNN)", num(report.get("direct_reference_solve_median_seconds_batched"), ".2e") + " s*",
                  f"{report['rnn_step_median_seconds']:.2e} s")
    table.add_row("whole trajectory with the CBF", num(report.get("direct_episode_median_seconds_batched"), ".3f") + " s*",
                  f"{report['rnn_trajectory_median_seconds']:.4f} s")
    return table


@main.command("eval")
@click.argument("model_file", metavar="MODEL.pt")
@click.option("--tests", type=click.IntRange(min=1), default=1000, show_default=True)
@click.option("--seed", type=int, default=1, show_default=True, help="Seed of the tests (use one the dataset did not).")
@click.option("--direct/--no-direct", default=True, show_default=True, help="Also run the direct solution on the tests.")
@click.option("--out", "out_dir", default=None, metavar="DIR", help="Default: the model's folder.")
@click.option("--force", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def eval_command(model_file: str, tests: int, seed: int, direct: bool, out_dir: str | None, force: bool,
                 as_json: bool) -> None:
    """Test the RNN+CBF controller on random tests with obstacles it never saw (and the direct solution)."""
    from rich.console import Console

    out = Path(out_dir) if out_dir else Path(model_file).resolve().parent
    report = _run_eval(model_file, out, tests, seed, direct, force)
    if as_json:
        click.echo(json.dumps(report))
    else:
        Console().print(_table(report))
        click.echo("* direct-solution timings are per episode, amortised over batches; RNN timings are latencies "
                   f"(one test at a time). Wrote {report['report']} and {report['recording']}")
    sys.exit(EXIT_OK if report["rnn_success_rate"] == 1.0 else EXIT_VIOLATED)


if __name__ == "__main__":  # pragma: no cover
    main()
