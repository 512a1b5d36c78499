"""``stlc check``, ``stlc monitor``, ``stlc plot``: specs against recorded and live traces."""

from __future__ import annotations

import glob
import json
import math
import os
import sys
from pathlib import Path

import click

from ..compile.names import END_POLICIES, SEMANTICS_NAMES
from ..bindings import TIME_SOURCES
from .render import command


def verdict_exit(verdict: str) -> int:
    """The exit code of a verdict (stlc.cli's table): 0 satisfied, 1 violated, 4 inconclusive."""
    from . import EXIT_INCONCLUSIVE, EXIT_OK, EXIT_VIOLATED

    return {"satisfied": EXIT_OK, "violated": EXIT_VIOLATED}.get(verdict, EXIT_INCONCLUSIVE)


def _warn(note: str) -> None:
    click.echo(f"warning: {note}", err=True)


class _FinitePositive(click.ParamType):
    """A finite number above 0 (click's FloatRange lets inf and nan through: nan compares false)."""

    name = "float"

    def __init__(self, unit: str):
        self.unit = unit

    def convert(self, value, param, ctx):  # type: ignore[no-untyped-def]
        if isinstance(value, float):
            number = value
        else:
            try:
                number = float(value)
            except (TypeError, ValueError):
                self.fail(f"expected a number of {self.unit} above 0, got {value!r}", param, ctx)
        if not (math.isfinite(number) and number > 0):
            self.fail(f"expected a finite number of {self.unit} above 0, got {value!r}", param, ctx)
        return number


RATE = _FinitePositive("samples per second")
SECONDS = _FinitePositive("seconds")


def _end_option(f):
    """--end: what a window that runs past the last sample reads (shared by check, monitor and plot)."""
    return click.option("--end", type=click.Choice(END_POLICIES), default="interval", show_default=True,
                        help="Where a window runs past the trace's last sample: 'interval' bounds the robustness "
                             "over every continuation within the declared ranges (inconclusive, exit 4, when the "
                             "bounds straddle 0); 'truncate' cuts each window there (rtamt's convention); "
                             "'strict' needs whole windows.")(f)


def _time_unit_option(f):
    """--time-unit: the unit of a CSV file's t/time column (shared by check, monitor and plot)."""
    return click.option("--time-unit", type=click.Choice(["s", "ms", "us", "ns"]), default=None,
                        help="CSV: the unit of the t/time column (default: seconds, or the unit its name says: "
                             "t_ms, t_us, t_ns).")(f)


def _semantics_options(f):
    """--semantics, --temperature, --normalize: shared by check and monitor."""
    f = click.option("--normalize", is_flag=True,
                     help="Scale every predicate into [-1, 1] by the declared signal ranges.")(f)
    f = click.option("--temperature", type=_FinitePositive("units"), default=10.0, show_default=True,
                     help="Sharpness of the smooth semantics (larger: closer to standard).")(f)
    return click.option("--semantics", type=click.Choice(SEMANTICS_NAMES), default="standard", show_default=True,
                        help="Quantitative semantics of the robustness.")(f)


@command("check")
@click.argument("spec_file", metavar="SPEC.stl")
@click.argument("paths", metavar="PATH...", nargs=-1, required=True)
@click.option("--spec", "specs", multiple=True, metavar="NAME",
              help="The spec to check (default: the only one); repeatable, or 'all' for every spec of the file.")
@_semantics_options
@click.option("--at", "at", type=click.IntRange(min=0), default=0, show_default=True,
              help="The step at which to evaluate the robustness.")
@click.option("--topic", default=None, metavar="TOPIC", help="MCAP: the topic whose messages carry the signals.")
@click.option("--episode", type=int, default=None, metavar="ID", help="MCAP: check only this episode.")
@click.option("--signal", "bindings", multiple=True, metavar="NAME=TOPIC:FIELD",
              help="MCAP: read signal NAME from FIELD (a dotted path, FIELD[i] for arrays) of TOPIC; repeatable. "
                   "Overrides the spec file's 'signal NAME from \"TOPIC:FIELD\"'.")
@click.option("--time", "time_source", type=click.Choice(TIME_SOURCES), default=None,
              help="MCAP: time stamps from the log time (default), the publish time, or each message's header.")
@click.option("--rate", type=RATE, default=None, metavar="HZ",
              help="Resample the trace onto a uniform grid of HZ samples per second (zero-order hold; CSV: its t column).")
@_end_option
@_time_unit_option
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object (several recordings or specs: one JSON line per row).")
@click.option("--report", default=None, metavar="FILE",
              help="Several recordings: also write every row to FILE (.csv, or .jsonl for JSON lines).")
@click.option("--force", is_flag=True, help="Overwrite an existing --report file.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Several recordings: check them in this many processes.")
@click.option("--ray", "ray_address", default=None, metavar="ADDRESS",
              help="Several recordings: check them on a Ray cluster ('local' starts one here); needs stlc[ray].")
def check_command(spec_file: str, paths: tuple[str, ...], specs: tuple[str, ...], semantics: str, temperature: float,
                  normalize: bool, at: int, topic: str | None, episode: int | None, bindings: tuple[str, ...],
                  time_source: str | None, rate: float | None, end: str, time_unit: str | None, as_json: bool,
                  report: str | None, force: bool, workers: int, ray_address: str | None) -> None:
    """Evaluate the robustness of a spec on recorded traces.

    PATH is a CSV file (a header of signal names and an optional t/time column, then one row per
    step) or an MCAP file: an stlc recording (every finished episode, or --episode ID), or any
    recording with ROS 2, protobuf, ROS 1 or JSON messages. Each signal reads the field its binding
    names, else the one field named like it; signals from topics at different rates are aligned
    by zero-order hold. Several PATHs, directories (searched for .mcap and .csv files) or globs
    check every recording, one row per recording, episode and spec (--spec all: every spec);
    a recording that cannot be read is a row with its error. Exit 0 when satisfied (robustness
    > 0; for several traces: all of them), 1 when violated (any), 4 when inconclusive (a window
    runs past the trace's end and the bounds straddle 0; see --end), 2 for an input error (or a
    row that is one).
    """
    options = dict(semantics=semantics, temperature=temperature, normalize=normalize, at=at, topic=topic,
                   episode=episode, bindings=bindings, time=time_source, rate=rate, end=end, time_unit=time_unit)
    single = (len(paths) == 1 and len(specs) <= 1 and specs != ("all",) and not os.path.isdir(paths[0])
              and report is None and workers == 1 and ray_address is None
              and (os.path.exists(paths[0]) or not glob.has_magic(paths[0])))
    if single:
        from ..monitor.files import CheckJob, check_file

        result = check_file(CheckJob(spec_file, paths[0], specs[0] if specs else None, **options), warn=_warn)
        click.echo(json.dumps(result.to_json()) if as_json else result.text())
        sys.exit(verdict_exit(result.verdict))
    from .fleet import check_many

    sys.exit(check_many(spec_file, paths, list(specs) or None, options, as_json=as_json, report=report, force=force,
                        workers=workers, ray=ray_address, warn=_warn))


@command("monitor")
@click.argument("spec_file", metavar="SPEC.stl")
@click.argument("input_file", metavar="INPUT")
@click.option("--spec", "spec", default=None, metavar="NAME", help="The spec to monitor (default: the only one).")
@_semantics_options
@click.option("--mode", type=click.Choice(["prefix", "stream"]), default="prefix", show_default=True,
              help="prefix: an interval for the robustness at step 0 after every sample; stream: the "
                   "robustness at every step, as soon as it is known.")
@click.option("--dt", type=SECONDS, default=None, metavar="SECONDS",
              help="The stream's sampling period: turns intervals in seconds (always[0, 2s]) into steps "
                   "(default: the first step of the input's t/time column).")
@click.option("--rate", type=RATE, default=None, metavar="HZ",
              help="Resample the input onto a uniform grid of HZ samples per second as it comes (zero-order hold on "
                   "its time column, as stlc check --rate).")
@_end_option
@_time_unit_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object per sample (JSON lines), then a final one.")
def monitor_command(spec_file: str, input_file: str, spec: str | None, semantics: str, temperature: float,
                    normalize: bool, mode: str, dt: float | None, rate: float | None, end: str, time_unit: str | None,
                    as_json: bool) -> None:
    """Monitor a CSV stream (a file, or '-' for standard input; header first) sample by sample.

    Prints one line per sample as it arrives, then one at the end of input: stlc check's answer on
    the same rows. Exit 0 when the spec is satisfied at step 0, 1 when violated, 4 when the input
    ends inconclusive (see --end), 2 for an input error.
    """
    from ..monitor.files import monitor_csv, verdict_json, verdict_text
    from ..parse import load
    from ..traces.csvfile import open_lines

    chosen = load(Path(spec_file)).spec(spec)
    last = None
    with open_lines(input_file) as lines:
        for last in monitor_csv(chosen, lines, "<stdin>" if input_file == "-" else input_file, semantics=semantics,
                                mode=mode, normalize=normalize, temperature=temperature, dt=dt, end=end,
                                time_unit=time_unit, rate=rate, warn=_warn):
            click.echo(json.dumps(verdict_json(last.verdict, mode == "stream", last.final, last.time)) if as_json
                       else verdict_text(last.verdict, last.final))
            sys.stdout.flush()
    sys.exit(verdict_exit(last.verdict.verdict))


@command("plot")
@click.argument("recording", metavar="RECORDING")
@click.option("-o", "--output", required=True, metavar="FIG.png", help="The figure to write (PNG, PDF or SVG).")
@click.option("--episode", "episodes", type=int, multiple=True, metavar="ID", help="Plot only these episodes.")
@click.option("--check", "spec_file", default=None, metavar="SPEC.stl",
              help="Draw the signals this spec reads and its robustness signal under them (any recording or CSV "
                   "trace; with the options of stlc check).")
@click.option("--spec", "spec", default=None, metavar="NAME", help="With --check: the spec (default: the only one).")
@_semantics_options
@click.option("--topic", default=None, metavar="TOPIC", help="With --check, MCAP: the topic of unbound signals.")
@click.option("--signal", "bindings", multiple=True, metavar="NAME=TOPIC:FIELD", help="With --check: as stlc check.")
@click.option("--time", "time_source", type=click.Choice(TIME_SOURCES), default=None, help="With --check: as stlc check.")
@click.option("--rate", type=RATE, default=None, metavar="HZ",
              help="With --check: as stlc check.")
@_end_option
@_time_unit_option
@click.option("--force", is_flag=True, help="Overwrite an existing figure.")
def plot_command(recording: str, output: str, episodes: tuple[int, ...], spec_file: str | None, spec: str | None,
                 semantics: str, temperature: float, normalize: bool, topic: str | None, bindings: tuple[str, ...],
                 time_source: str | None, rate: float | None, end: str, time_unit: str | None, force: bool) -> None:
    """Draw a recording. An stlc recording: its episodes' paths with regions and obstacles, and
    the monitor interval (or the final robustness) over time. With --check SPEC.stl, any
    recording or CSV trace: the signals the spec reads over time, its robustness signal under
    them, and the step that decides the verdict."""
    if spec_file is None:
        from ..record.plot import plot_file

        drawn = plot_file(recording, output, episodes=episodes or None, force=force, warn=_warn)
        click.echo(f"wrote {output} ({drawn} episodes)", err=True)
        return
    from ..monitor.files import CheckJob, check_signals
    from ..record.plot import plot_checked

    if len(episodes) > 1:
        raise click.UsageError("with --check, give at most one --episode")
    job = CheckJob(spec_file, recording, spec, semantics, temperature, normalize, 0, topic,
                   episodes[0] if episodes else None, bindings, time_source, rate, end, time_unit)
    report, checked = check_signals(job, warn=_warn)
    drawn = plot_checked(report, checked, output, force=force)
    click.echo(f"wrote {output} ({drawn} trace{'s' if drawn != 1 else ''})", err=True)


COMMANDS = (check_command, monitor_command, plot_command)
