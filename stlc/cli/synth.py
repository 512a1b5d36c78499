"""``stlc synth``, ``stlc dataset``, ``stlc train``, ``stlc eval``: the synthesis API, rendered."""

from __future__ import annotations

import json
import sys

import click

from ..errors import input_error
from ..synth.config import BUILT_IN_DYNAMICS, DAGGER_POOL, DAGGER_ROUNDS, DAGGER_SIZE, VALIDATION_DRAWS
from .falsify import OPTIMIZER_NAMES
from .render import ProgressView, command, episodes_table, eval_table


def _methods() -> tuple[str, ...]:
    from ..synth.methods import METHODS  # no torch: the registry names its modules lazily

    return tuple(METHODS)


def _config(spec_file: str, scenario_file: str | None, spec: str | None, dynamics: str | None,
            method: str | None, device: str | None = None):
    from ..synth import SynthConfig

    return SynthConfig.from_files(spec_file, scenario_file, spec=spec, dynamics=dynamics, method=method,
                                  device=device)


def _problem_options(f):
    """--scenario, --spec, --dynamics: what to synthesize for (``SynthConfig.from_files``)."""
    for option in reversed([
        click.option("--scenario", "scenario_file", default=None, metavar="FILE.toml",
                     help="Initial states, obstacles, barriers, weights, solver effort. Default: SPEC.toml beside it."),
        click.option("--spec", "spec", default=None, metavar="NAME",
                     help="The spec to synthesize for (default: the scenario's, or the only one)."),
        click.option("--dynamics", default=None, metavar="NAME",
                     help=f"{', '.join(BUILT_IN_DYNAMICS)} (matrices in the scenario), or a registered model. "
                          "Default: the scenario's [dynamics] name."),
    ]):
        f = option(f)
    return f


def _plot_evaluation(report, out: str) -> None:
    """The first 30 test episodes, beside the recording (a figure is a courtesy: never an error)."""
    from ..record.plot import plot_file

    try:
        plot_file(report.recording, f"{out}/rnn_episodes.png", episodes=tuple(range(min(report.figures["tests"], 30))),
                  force=True)
    except Exception:  # noqa: BLE001
        pass


def _show_evaluation(report, out: str, as_json: bool, footer: str) -> None:
    """An ``EvalReport`` or a ``PipelineReport``: the figure, the table or JSON, the exit code."""
    from rich.console import Console

    _plot_evaluation(getattr(report, "evaluation", report), out)
    figures = report.to_json()
    if as_json:
        click.echo(json.dumps(figures))
    else:
        Console().print(eval_table(figures))
        click.echo(footer)
    sys.exit(0 if report.success else 1)


@command("synth")
@click.argument("spec_file", metavar="SPEC.stl")
@_problem_options
@click.option("--method", type=click.Choice(["rnn", *_methods()]), default=None,
              help="rnn: the whole pipeline (dataset, training, evaluation); direct: Pb. 2.A episodes; mpc: Pb. 2.B; "
                   "milp: exact plans of the standard robustness (linear models, affine predicates). Default: the "
                   "scenario's method, else rnn.")
@click.option("--reference", type=click.Choice(_methods()), default=None,
              help="rnn: the solver that makes the dataset (default: the scenario's reference, else direct).")
@click.option("--time-limit", "time_limit", type=click.FloatRange(min=0, min_open=True), default=None,
              metavar="SECONDS", help="Each gradient solve, margin stage and MILP seed stops here with its best "
                                      "plan so far (the scenario's [solver] time_limit; the summary counts the "
                                      "cuts).")
@click.option("--trajectories", type=click.IntRange(min=2), default=500, show_default=True,
              help="rnn: satisfying trajectories in the dataset.")
@click.option("--epochs", type=click.IntRange(min=1), default=300, show_default=True, help="rnn: training epochs.")
@click.option("--dagger-rounds", type=click.IntRange(min=0), default=DAGGER_ROUNDS, show_default=True,
              help="rnn: DAgger rounds after imitation (0: the paper's plain imitation).")
@click.option("--tests", type=click.IntRange(min=1), default=1000, show_default=True,
              help="rnn: random tests with unseen obstacles.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="rnn: worker processes for the dataset and the DAgger labels. Default: the thread budget "
                   "(--threads / STLC_THREADS, else the free cores), at most 2.")
@click.option("--episodes", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Episode i draws from seed (S, i).")
@click.option("--batch", type=click.IntRange(min=1), default=32, show_default=True,
              help="Episodes solved in lockstep as one tensor program (timings are then per episode, amortised).")
@click.option("--out", "out_dir", default=None, metavar="DIR",
              help="Where episodes.mcap and summary.json go. Default: runs/<spec>-<method>.")
@click.option("--force", is_flag=True, help="Overwrite an existing episodes.mcap / summary.json in DIR.")
@click.option("--device", default=None, metavar="DEV", help="torch device, e.g. cuda (default: cpu).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
def synth_command(spec_file: str, dynamics: str | None, method: str | None, reference: str | None,
                  time_limit: float | None, trajectories: int, epochs: int, dagger_rounds: int, tests: int,
                  workers: int | None, scenario_file: str | None, spec: str | None, episodes: int, seed: int,
                  batch: int, out_dir: str | None, force: bool, device: str | None, as_json: bool) -> None:
    """Synthesize a controller: the RNN+CBF pipeline (default), or episodes of one method.

    --method rnn: make a dataset of satisfying trajectories with the direct solution, train the
    LSTM, test it (and the direct solution) on random tests with unseen obstacles; DIR gets
    dataset/, model.pt, rnn_episodes.mcap, report.json and plots. Exit 0 when every test is safe
    and satisfying, 1 when some is not.

    --method direct|mpc|milp: run EPISODES episodes, record each to DIR/episodes.mcap, write
    DIR/summary.json (milp: with each episode's certificate, the solver's bound and gap). Exit 0 when every episode is safe and satisfying, 1 when some is not.
    Exit 2 for an input error.
    """
    import dataclasses

    from ..record import Recorder
    from ..synth import EpisodesJob, PipelineJob, run_episodes, run_pipeline

    config = _config(spec_file, scenario_file, spec, dynamics, None, device)
    if time_limit is not None:
        config = config.with_time_limit(time_limit)
    if method is None:  # the scenario's choice: its method, or the pipeline (its method given by the file)
        method = config.scenario().method or "rnn"
        run_method = None if method != "rnn" else reference
    else:
        run_method = reference if method == "rnn" else method
    config = dataclasses.replace(config, method=run_method)
    if method == "rnn":
        from ..threads import thread_budget

        workers = workers or min(2, thread_budget())
        job = PipelineJob(config, out_dir, trajectories, epochs, dagger_rounds, tests, workers, seed, force)
        with ProgressView("") as view:
            report = run_pipeline(job, recorder=Recorder, progress=view, log=view.say)
        ds, tr = report.dataset, report.training
        _show_evaluation(report, str(job.out_dir()), as_json,
                         f"dataset {ds.dataset.size} trajectories in {ds.seconds:.1f} s; training "
                         f"{tr.fit['train_seconds']:.1f} s\n* direct-solution timings are per episode, amortised "
                         f"over batches; RNN timings are latencies. Wrote {job.out_dir()}")
        return
    job = EpisodesJob(config, episodes, seed, batch, out_dir, force)
    with ProgressView("steps") as view:
        try:
            report = run_episodes(job, recorder=Recorder, progress=view)
        except KeyboardInterrupt:
            view.say(f"interrupted: the finished episodes are in {job.out_dir(method) / 'episodes.mcap'}")
            raise
    if as_json:
        click.echo(json.dumps(report.to_json()))
    else:
        from rich.console import Console

        Console().print(episodes_table(report))
        if batch > 1:
            click.echo(f"timings are per episode, amortised over batches of {batch}; --batch 1 gives latencies")
        click.echo(f"wrote {report.recording} and {report.summary_path}")
    sys.exit(0 if report.success else 1)


@command("dataset")
@click.argument("spec_file", metavar="SPEC.stl")
@_problem_options
@click.option("--method", type=click.Choice(_methods()), default=None, help="Reference solver (default: the scenario's).")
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
    from ..synth import DatasetJob, ImportJob, import_dataset, make_dataset

    config = _config(spec_file, scenario_file, spec, dynamics, method)
    if import_npy:
        try:
            scale = tuple(float(v) for v in control_scale.split(",")) if control_scale else None
        except ValueError:
            raise input_error(f"{control_scale}: expected numbers separated by commas, e.g. 0.5,0.1666667",
                              "--control-scale") from None
        report = import_dataset(ImportJob(config, import_npy[0], import_npy[1], out_dir, scale))
    else:
        with ProgressView("satisfying trajectories") as view:
            report = make_dataset(DatasetJob(config, out_dir, trajectories, seed, batch, workers, ray), progress=view)
    for note in report.warnings:
        click.echo(f"warning: {note}", err=True)
    click.echo(json.dumps(report.to_json()) if as_json else report.text())


@command("train")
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
@click.option("--dagger-rounds", type=click.IntRange(min=0), default=DAGGER_ROUNDS, show_default=True,
              help="Rounds of DAgger: the expert labels the states the RNN visits (0: plain imitation, as the paper).")
@click.option("--dagger-size", type=click.IntRange(min=1), default=DAGGER_SIZE, show_default=True,
              help="Trajectories the expert labels per DAgger round: those of the pool where the RNN did worst.")
@click.option("--dagger-pool", type=click.IntRange(min=1), default=DAGGER_POOL, show_default=True,
              help="New draws the RNN runs from per DAgger round (at least --dagger-size).")
@click.option("--validation-draws", type=click.IntRange(min=0), default=VALIDATION_DRAWS, show_default=True,
              help="Held-out draws on which each stage's RNN+CBF runs; the stage that succeeds most often is kept "
                   "(0: the last stage).")
@click.option("--falsify", "falsify_rounds", type=click.IntRange(min=0), default=0, show_default=True,
              help="Rounds of counterexample-guided training after DAgger: falsify the RNN+CBF (stlc falsify), "
                   "have the expert label the runs found, train on (docs/falsify.md).")
@click.option("--falsify-budget", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Simulations of each round's falsification.")
@click.option("--falsify-size", type=click.IntRange(min=1), default=100, show_default=True,
              help="The least robust runs found (violations first) the expert labels per round.")
@click.option("--falsify-optimizer", type=click.Choice(OPTIMIZER_NAMES),
              default="boundary", show_default=True)
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Processes for labelling.")
@click.option("--force", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def train_command(dataset_dir: str, model_file: str | None, epochs: int, hidden: int, layers: int, dropout: float,
                  learning_rate: float, batch: int, validation: float, seed: int, consistent: bool, dagger_rounds: int,
                  dagger_size: int, dagger_pool: int, validation_draws: int, falsify_rounds: int, falsify_budget: int,
                  falsify_size: int, falsify_optimizer: str, workers: int, force: bool, as_json: bool) -> None:
    """Train the LSTM policy on a dataset's reference controls (MSE over whole sequences)."""
    from ..synth import TrainConfig, TrainJob, train_model

    network = TrainConfig(epochs=epochs, hidden=hidden, layers=layers, dropout=dropout, learning_rate=learning_rate,
                          batch=batch, validation=validation, seed=seed)
    job = TrainJob(dataset_dir, model_file, network, consistent, dagger_rounds, dagger_size, workers, force,
                   validation_draws, dagger_pool, falsify_rounds=falsify_rounds, falsify_budget=falsify_budget,
                   falsify_size=falsify_size, falsify_optimizer=falsify_optimizer)
    with ProgressView("epochs") as view:
        report = train_model(job, progress=view)
    click.echo(json.dumps(report.to_json()) if as_json else report.text())


@command("eval")
@click.argument("model_file", metavar="MODEL.pt")
@click.option("--tests", type=click.IntRange(min=1), default=1000, show_default=True)
@click.option("--seed", type=int, default=1, show_default=True, help="Seed of the tests (use one the dataset did not).")
@click.option("--direct/--no-direct", default=True, show_default=True, help="Also run the direct solution on the tests.")
@click.option("--guard/--no-guard", default=True, show_default=True,
              help="Also run the monitor-guarded RNN+CBF (hands steps to the planner when its look-ahead fails); "
                   "the exit code is then its result.")
@click.option("--out", "out_dir", default=None, metavar="DIR", help="Default: the model's folder.")
@click.option("--force", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def eval_command(model_file: str, tests: int, seed: int, direct: bool, guard: bool, out_dir: str | None, force: bool,
                 as_json: bool) -> None:
    """Test the RNN+CBF controller on random tests with obstacles it never saw (and the direct solution)."""
    from ..record import Recorder
    from ..synth import EvalJob, evaluate_model

    job = EvalJob(model_file, out_dir, tests, seed, direct, force, guard)
    with ProgressView("tests") as view:
        report = evaluate_model(job, recorder=Recorder, progress=view)
    _show_evaluation(report, str(job.out_dir()), as_json,
                     "* direct-solution timings are per episode, amortised over batches; RNN timings are latencies "
                     f"(one test at a time). Wrote {report.report} and {report.recording}")


COMMANDS = (synth_command, dataset_command, train_command, eval_command)
