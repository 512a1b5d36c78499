"""What the commands show: progress bars, tables and one-line summaries (rich, on a terminal)."""

from __future__ import annotations

from typing import Any

import click

__all__ = ["command", "ProgressView", "episodes_table", "eval_table"]


class _Command(click.Command):
    """Notes whether ``--json`` was asked, so that errors are printed as JSON too."""

    def invoke(self, ctx: click.Context) -> Any:
        ctx.meta["stlc.json"] = bool(ctx.params.get("as_json"))
        return super().invoke(ctx)


def command(name: str):
    """``click.command`` for stlc's commands."""
    return click.command(name, cls=_Command)


class ProgressView:
    """A progress bar on standard error for the library's ``progress(what, done, total)`` calls;
    hidden when standard error is not a terminal."""

    def __init__(self, unit: str):
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self.console = Console(stderr=True)
        self._bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                             TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=self.console,
                             transient=True, disable=not self.console.is_terminal)
        self._task = None

    def __enter__(self) -> "ProgressView":
        self._bar.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._bar.__exit__(*exc)

    def __call__(self, what: str, done: float, total: float) -> None:
        if self._task is None:
            self._task = self._bar.add_task(what, total=total)
        self._bar.update(self._task, description=what, completed=done, total=total)

    def say(self, line: str) -> None:
        self.console.print(line, highlight=False)


def _rows_table(title: str, rows: list[tuple[str, str]]):
    from rich.table import Table

    table = Table(title=title)
    table.add_column("measure")
    table.add_column("value", justify="right")
    for name, value in rows:
        table.add_row(name, value)
    return table


def _certificate_rows(results: list) -> list[tuple[str, str]]:
    """Method milp: how many solves the solver proved optimal, and the worst certified gap."""
    certs = [r.certificate for r in results if r.certificate is not None]
    if not certs:
        return []
    import numpy as np

    optimal = sum(c["status"] == "optimal" for c in certs)
    gaps = [c["gap"] for c in certs if isinstance(c["gap"], (int, float))]
    bounds = [c["bound"] for c in certs if isinstance(c["bound"], (int, float))]
    return [("MILP solves proved optimal", f"{optimal} of {len(certs)}"),
            ("largest certified gap (bound - achieved)", f"{max(gaps):.3g}" if gaps else "-"),
            ("median bound on the best robustness", f"{float(np.median(bounds)):.4f}" if bounds else "-")]


def episodes_table(report: Any):
    """``stlc synth --method direct|mpc|milp``'s table from an ``EpisodesReport``."""
    s, job = report.summary, report.job
    rows = [
        ("success rate (safe and satisfying)", f"{s.success_rate:.1%}"),
        ("satisfying / safe", f"{s.satisfied_rate:.1%} / {s.safe_rate:.1%}"),
        ("episodes with a safety violation", str(s.safety_violations)),
        ("steps with no safe control", str(s.unsafe_steps)),
        *[(f"mean robustness of successes ({k})", f"{v:.4f}") for k, v in s.mean_robustness_successful.items()],
        ("median reference solve", f"{s.median_reference_solve_seconds * 1e3:.2f} ms"),
        ("median CBF solve", f"{s.median_cbf_solve_seconds * 1e3:.3f} ms"),
        ("median episode", f"{s.median_episode_seconds:.3f} s"),
        ("total", f"{s.total_seconds:.1f} s"),
        *([("solves cut short by solver.time_limit", str(s.time_limited_solves))] if s.time_limited_solves else []),
        *_certificate_rows(report.results),
    ]
    return _rows_table(f"{report.spec}: {report.method} solution, {job.episodes} episodes "
                       f"({report.dynamics}, {report.semantics}, seed {job.seed})", rows)


def eval_table(report: dict[str, Any]):
    """The RNN+CBF (and the guarded RNN+CBF) against the direct solution, from an evaluation's JSON."""
    from rich.table import Table

    guarded = "guarded_success_rate" in report
    title = "RNN+CBF" + (", guarded RNN+CBF" if guarded else "")
    table = Table(title=f"{report.get('spec', '')}: {title} vs direct solution on {report['tests']} random tests")
    columns = [("", "left"), ("direct solution", "right"), ("RNN solution", "right")]
    for name, justify in columns + ([("guarded RNN", "right")] if guarded else []):
        table.add_column(name, justify=justify)

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f} %"

    def num(v: float | None, f: str = ".4f") -> str:
        return "-" if v is None else format(v, f)

    get = report.get

    def row(name: str, direct: str, rnn: str, keeper: str = "") -> None:
        table.add_row(name, direct, rnn, *([keeper] if guarded else []))

    row("success rate (safe and satisfying)", pct(get("direct_success_rate")), pct(report["rnn_success_rate"]),
        pct(get("guarded_success_rate")))
    row("safety violations", str(get("direct_safety_violations", "-")), str(report["rnn_safety_violations"]),
        str(get("guarded_safety_violations", "-")))
    row("mean robustness, agm-unshifted (paper's)", num(get("direct_mean_robustness_agm_unshifted")),
        num(report["rnn_mean_robustness_agm_unshifted"]), num(get("guarded_mean_robustness_agm_unshifted")))
    row("mean robustness, agm", num(get("direct_mean_robustness_agm")), num(report["rnn_mean_robustness_agm"]),
        num(get("guarded_mean_robustness_agm")))
    if "dataset_mean_robustness_agm_unshifted" in report:
        row("dataset mean robustness (agm-unshifted / agm)",
            f"{report['dataset_mean_robustness_agm_unshifted']:.4f} / {report['dataset_mean_robustness_agm']:.4f}", "")
    if guarded:
        row("tests with a hand-over (steps)", "", "",
            f"{report['guarded_handover_tests']} ({report['guarded_handover_steps']})")
    row("one step (reference solve / RNN)", num(get("direct_reference_solve_median_seconds_batched"), ".2e") + " s*",
        f"{report['rnn_step_median_seconds']:.2e} s")
    row("whole trajectory with the CBF", num(get("direct_episode_median_seconds_batched"), ".3f") + " s*",
        f"{report['rnn_trajectory_median_seconds']:.4f} s", num(get("guarded_trajectory_median_seconds"), ".4f") + " s")
    return table
