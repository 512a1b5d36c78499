"""``stlc falsify``: search the scenario's uncertainty for where a controller breaks its spec."""

from __future__ import annotations

import json
import sys

import click

from ..errors import input_error
from .render import ProgressView, command

OPTIMIZER_NAMES = ("boundary", "gradient", "cma", "uniform")  # falsification.optimizers.OPTIMIZERS (tested)
SEMANTICS_NAMES = ("standard", "agm", "agm-unshifted")  # episodes.runner.REPORTEDSEMANTICS_NAMES (tested)


def _table(figures: dict):
    from rich.table import Table

    table = Table(title=f"falsification of {figures['controller']} ({figures['spec']})")
    table.add_column("measure")
    table.add_column("value", justify="right")
    first = figures["first_violation"]
    rows = [("optimizer", figures["optimizer"]), ("simulations", str(figures["simulations"])),
            ("seconds", f"{figures['seconds']:.2f}"),
            ("violations found", str(figures["violations"])),
            ("simulations to the first violation", "-" if first is None else str(first)),
            (f"min robustness ({figures['semantics']})", _value(figures["min_robustness"]))]
    rows += [(f"  within {n} simulations", _value(v)) for n, v in figures["min_robustness_at"].items()]
    rows.append(("searched", ", ".join(figures["dimensions"]) or "(nothing is random)"))
    for name, value in rows:
        table.add_row(name, value)
    return table


def _value(v) -> str:
    return "-" if v is None else v if isinstance(v, str) else f"{v:+.6g}"


@command("falsify")
@click.argument("spec_file", metavar="[SPEC.stl]", required=False)
@click.option("--controller", required=True, metavar="C",
              help="A method (direct, mpc, milp, ...), a trained model (MODEL.pt), or a Python policy "
                   "(module:function or path/to/file.py:function; docs/falsify.md).")
@click.option("--scenario", "scenario_file", default=None, metavar="FILE.toml",
              help="What is uncertain (initial states, obstacles, disturbance), the CBF, the dynamics. Default: "
                   "SPEC.toml beside SPEC; without SPEC, a model's own.")
@click.option("--spec", "spec", default=None, metavar="NAME", help="The spec to falsify (default: the scenario's).")
@click.option("--dynamics", default=None, metavar="NAME", help="Default: the scenario's [dynamics] name.")
@click.option("--guard", is_flag=True, help="With MODEL.pt: the monitor-guarded RNN+CBF (docs/rnn.md).")
@click.option("--optimizer", type=click.Choice(OPTIMIZER_NAMES), default="boundary", show_default=True,
              help="boundary: bisection towards the controller's decision boundaries; gradient: projected Adam "
                   "through the differentiable RNN+CBF loop; cma: CMA-ES; uniform: random draws.")
@click.option("--budget", type=click.IntRange(min=1), default=1000, show_default=True, help="Simulations in all.")
@click.option("--seconds", type=click.FloatRange(min=0, min_open=True), default=None, help="Stop after this long.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--batch", type=click.IntRange(min=1), default=None,
              help="Closed loops per step, simulated as one batch (default 64; the boundary search starts at 4 "
                   "and grows to it, CMA-ES asks its population).")
@click.option("--knots", type=click.IntRange(min=1), default=None,
              help="Disturbance values per disturbed state, held over equal runs of steps (default: one per step).")
@click.option("--semantics", type=click.Choice(SEMANTICS_NAMES), default="standard", show_default=True,
              help="The robustness minimised (a violation is what stlc synth counts: unsafe, or not satisfied).")
@click.option("--keep", type=click.IntRange(min=1), default=5, show_default=True,
              help="The least robust runs written to falsified.mcap.")
@click.option("--stop-at-violation", is_flag=True, help="Stop at the first violation.")
@click.option("--out", "out_dir", default=None, metavar="DIR", help="Default: runs/<spec>-falsify.")
@click.option("--force", is_flag=True, help="Overwrite falsified.mcap / falsify.json in DIR.")
@click.option("--device", default=None, metavar="DEV", help="torch device of the closed loops, e.g. cuda (default: cpu).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
def falsify_command(spec_file: str | None, controller: str, scenario_file: str | None, spec: str | None,
                    dynamics: str | None, guard: bool, optimizer: str, budget: int, seconds: float | None, seed: int,
                    batch: int | None, knots: int | None, semantics: str, keep: int, stop_at_violation: bool,
                    out_dir: str | None, force: bool, device: str | None, as_json: bool) -> None:
    """Search for the initial states, obstacles and disturbances where a controller breaks the spec.

    Simulates the closed loop (controller, CBF filter, dynamics) at points the optimizer chooses
    within the scenario's ranges, minimising the robustness, and writes the least robust runs to
    DIR/falsified.mcap (stlc plot and stlc check read it) and the report to DIR/falsify.json.
    Exit 0 when no violation was found within the budget, 1 when one was, 2 for an input error,
    130 when interrupted (the runs found so far are written first).
    """
    from ..record import Recorder
    from ..synth import FalsifyJob, SynthConfig, falsify

    config = None
    if spec_file is not None:
        config = SynthConfig.from_files(spec_file, scenario_file, spec=spec, dynamics=dynamics)
    elif not controller.endswith(".pt"):
        raise input_error("SPEC.stl is needed (only a model carries its own spec and scenario)", "stlc falsify")
    elif scenario_file or spec or dynamics:
        raise input_error("--scenario, --spec and --dynamics need SPEC.stl", "stlc falsify")
    job = FalsifyJob(controller, config, guard, optimizer, budget, seconds, seed, batch, keep, semantics, knots,
                     stop_at_violation, out_dir, force, device)
    with ProgressView("simulations") as view:
        report = falsify(job, recorder=Recorder, progress=view)
    figures = report.to_json()
    if as_json:
        click.echo(json.dumps(figures))
    else:
        from rich.console import Console

        Console().print(_table(figures))
        worst = figures["worst"][0]
        verdict = "VIOLATED" if worst["violated"] else "not violated"
        click.echo(f"least robust run: simulation {worst['simulation']}, {verdict}, "
                   + ", ".join(f"{k} = {v:.6g}" for k, v in worst["draw"].items()))
        if report.explanation is not None:
            click.echo(f"  decided at {report.explanation['line']}")
        click.echo(f"wrote {report.recording} and {report.report}")
    if report.falsification.stopped == "interrupted":
        from . import EXIT_INTERRUPTED

        click.echo(f"interrupted after {report.falsification.simulations} simulations: what was found so far is in "
                   f"{report.report}", err=True)
        sys.exit(EXIT_INTERRUPTED)
    sys.exit(1 if report.falsified else 0)


COMMANDS = (falsify_command,)
