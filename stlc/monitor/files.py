"""Specs against files: recorded traces checked offline, CSV streams monitored sample by sample.

``check_file`` is ``stlc check``: the robustness of one spec at one step of every trace in a file
(CSV, or MCAP with one trace per episode), with a verdict per trace. ``monitor_csv`` is ``stlc
monitor``: a CSV stream read one line at a time (the same reader and errors as ``check``), one
``Verdict`` per sample, and an error when the stream ends before the verdict is known. Both
report notes (ignored columns, uneven time stamps, AGM ranges) through a ``warn`` callback.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..bindings import Binding, BindingError, parse_binding
from ..compile import compile as compile_spec
from ..compile.explain import Explanation, explain
from ..errors import StlTraceError, StlWarning, input_error, trace_error
from ..files import json_number
from ..parse.analysis import signals_used
from ..parse.document import load
from ..parse.timing import has_durations, resolve_durations
from ..traces import TIME_COLUMNS, CsvRows, Trace, read_traces
from . import Verdict, monitor

__all__ = ["CheckJob", "TraceResult", "CheckReport", "CheckedTrace", "check_file", "check_signals", "monitor_csv", "verdict_text", "verdict_json"]

Warn = Callable[[str], None]


@dataclass(frozen=True)
class CheckJob:
    """Which spec of ``spec_file`` to evaluate on ``trace_file``, how, and at which step."""

    spec_file: str
    trace_file: str
    spec: str | None = None
    semantics: str = "standard"
    temperature: float = 10.0
    normalize: bool = False
    at: int = 0
    topic: str | None = None
    episode: int | None = None
    bindings: tuple[str, ...] = ()  # ``NAME=TOPIC:FIELD.PATH`` (``--signal``), over the spec file's own
    time: str | None = None  # MCAP: where a sample's time comes from (``topics.TIME_SOURCES``); None: log time
    rate: float | None = None  # MCAP: resample onto a uniform grid of this many samples per second


@dataclass(frozen=True)
class TraceResult:
    label: str | None
    robustness: float
    samples: int
    explanation: Explanation | None = None  # standard semantics: the predicate and step that decide
    time: float | None = None  # the time stamp (s) of the explanation's step, when the trace has them

    @property
    def satisfied(self) -> bool:
        return self.robustness > 0

    def where(self) -> str:
        """The explanation in one line: ``step 5 (t = 2.5 s): y >= 1.5 by -0.12 (y = 1.38), inside ...``."""
        e = self.explanation
        if e is None:
            return ""
        when = f"step {e.step}" + (f" (t = {self.time:.6g} s)" if self.time is not None else "")
        values = ", ".join(f"{n} = {v:.6g}" for n, v in e.signals)
        inside = f", inside {' > '.join(e.inside)}" if e.inside else ""
        at = f" [line {e.line}]" if e.line is not None else ""
        return f"{when}: {e.counted}{at} by {e.value:.6g}" + (f" ({values})" if values else "") + inside

    def json_fields(self) -> dict[str, Any]:
        return {"explanation": None if self.explanation is None else {
            **self.explanation.to_json(), "value": json_number(self.explanation.value), "time": self.time}}


@dataclass(frozen=True)
class CheckReport:
    job: CheckJob
    spec: str
    file: str
    trace: str
    semantics: str  # described: "agm", "smooth (temperature 10)", ...
    horizon: int | None  # None: a future operator reaches to the end of the trace
    results: tuple[TraceResult, ...]

    @property
    def satisfied(self) -> bool:
        return all(r.satisfied for r in self.results)

    def _horizon_text(self) -> str:
        return "to the end of the trace" if self.horizon is None else f"horizon {self.horizon}"

    def text(self) -> str:
        """The verdicts for people: one line for one trace, a table of episodes for several."""
        if len(self.results) == 1:
            r = self.results[0]
            label = f" ({r.label})" if r.label else ""
            line = (f"{self.spec}{label}: {'satisfied' if r.satisfied else 'violated'}, robustness {r.robustness:.6g} "
                    f"at step {self.job.at} ({self.semantics}, {self._horizon_text()}, {r.samples} samples)")
            return line + (f"\n  decided at {r.where()}" if r.explanation is not None else "")
        width = max(len(r.label or "-") for r in self.results)
        lines = [f"{'episode'.ljust(width)}  {'robustness':>12}  verdict" + ("    decided at" if any(
            r.explanation for r in self.results) else "")]
        lines += [f"{(r.label or '-').ljust(width)}  {r.robustness:>12.6g}  {'satisfied' if r.satisfied else 'violated'}"
                  + (f"  {r.where()}" if r.explanation is not None else "") for r in self.results]
        good = sum(r.satisfied for r in self.results)
        lines.append(f"{self.spec}: {good} of {len(self.results)} episodes satisfied ({self.semantics}, "
                     f"{self._horizon_text()})")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        job = self.job
        common = {"spec": self.spec, "file": self.file, "trace": self.trace, "semantics": job.semantics,
                  "horizon": self.horizon, "at": job.at,
                  **({"temperature": job.temperature} if job.semantics == "smooth" else {}),
                  **({"normalized": True} if job.normalize else {})}
        if len(self.results) == 1:
            r = self.results[0]
            return {**common, "robustness": json_number(r.robustness), "satisfied": r.satisfied,
                    "samples": r.samples, **({"episode": r.label} if r.label else {}), **r.json_fields()}
        return {**common, "satisfied": self.satisfied, "episodes": [
            {"episode": r.label, "robustness": json_number(r.robustness), "satisfied": r.satisfied,
             "samples": r.samples, **r.json_fields()} for r in self.results]}


@contextmanager
def _located(source: str, line: int = 0) -> Iterator[None]:
    """A trace error raised without a place (``<trace>``: the evaluation's own) is re-raised at
    ``source`` (and its ``line``)."""
    try:
        yield
    except StlTraceError as error:
        if error.file != "<trace>":
            raise
        raise trace_error(error.message, source, line) from None


def _built(build: Callable[[], Any], spec, warn: Warn) -> Any:
    """``build()`` (a compiled spec or a monitor) with its warnings passed to ``warn``, each once (a
    monitor compiles the spec more than once); an option or spec the semantics refuses is an input
    error naming the option or the spec file."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", StlWarning)
        try:
            built = build()
        except ValueError as exc:  # an infinite temperature; an unbounded 'since' in a stream monitor
            raise input_error(str(exc), "--temperature" if "temperature" in str(exc) else spec.filename) from None
    for message in dict.fromkeys(str(w.message) for w in caught):
        warn(message)
    return built


def _recording_options(job: CheckJob, doc, used: tuple[str, ...]) -> dict[str, Any]:
    """The MCAP reader's bindings, time source and rate: the spec file's ``from`` bindings of the
    signals the spec reads, replaced by ``--signal`` where both bind one signal. For a CSV trace
    the spec's bindings do not apply and the options are an error."""
    cli: dict[str, Binding] = {}
    for text in job.bindings:
        try:
            binding = parse_binding(text)
        except BindingError as exc:
            raise input_error(str(exc), "--signal") from None
        if binding.signal not in doc.signals:
            raise input_error(f"'{text}' binds '{binding.signal}', which is not a signal of {doc.filename} (its "
                              f"signals: {', '.join(doc.signals) or 'none'})", "--signal")
        cli[binding.signal] = binding
    if Path(job.trace_file).suffix.lower() != ".mcap":
        given = [o for o, v in (("--signal", job.bindings), ("--time", job.time)) if v]
        if given:
            raise input_error(f"{' and '.join(given)} apply to MCAP recordings; {job.trace_file} is not one "
                              "(a CSV file's columns are its signals)", given[0])
        return {}  # --rate resamples a CSV trace after reading (``_check``)
    spec_bindings = {n: doc.signal_info[n].source for n in used if doc.signal_info[n].source is not None}
    bindings = {**spec_bindings, **{n: b for n, b in cli.items() if n in used}}
    out: dict[str, Any] = {}
    if bindings:
        out["bindings"] = bindings
    if job.time is not None:
        out["time"] = job.time
    if job.rate is not None:
        out["rate"] = job.rate
    return out


def check_file(job: CheckJob, *, warn: Warn = lambda note: None) -> CheckReport:
    """Evaluate the job's spec on every trace of its file."""
    return _check(job, warn)[0]


@dataclass(frozen=True)
class CheckedTrace:
    """One trace of a check with its robustness signal (every step where the horizon fits)."""

    trace: Trace
    signal: np.ndarray
    result: TraceResult
    reads: tuple[str, ...]  # the signals the spec reads, in declaration order


def check_signals(job: CheckJob, *, warn: Warn = lambda note: None) -> tuple[CheckReport, list[CheckedTrace]]:
    """``check_file``, with each trace and its whole robustness signal (what ``stlc plot`` draws)."""
    return _check(job, warn, signals=True)


def _check(job: CheckJob, warn: Warn, signals: bool = False) -> tuple[CheckReport, list[CheckedTrace]]:
    doc = load(Path(job.spec_file))
    chosen = doc.spec(job.spec)
    used = signals_used(chosen.formula)
    options: dict[str, Any] = {"signals": used}
    if job.topic is not None:
        options["topic"] = job.topic
    if job.episode is not None:
        options["episode"] = job.episode
    options.update(_recording_options(job, doc, used))
    traces = read_traces(job.trace_file, **options)
    if job.rate is not None and "rate" not in options:  # a CSV trace: onto the grid by zero-order hold
        try:
            traces = [t.resampled(job.rate) for t in traces]
        except ValueError as exc:
            raise input_error(f"--rate: {exc}", job.trace_file) from None
    for trace in traces:
        for note in trace.warnings:
            warn(note)
    timed = has_durations(chosen.formula)
    compiled: dict[float | None, Any] = {}

    def robustness_for(trace: Trace, where: str):
        """The compiled spec; with intervals in seconds, in steps of this trace's sampling period."""
        dt = None
        if timed:
            try:
                dt = trace.period()
            except ValueError as exc:
                raise input_error(f"spec '{chosen.name}' has intervals in seconds, but {exc}", where) from None
        if dt not in compiled:
            spec = resolve_durations(chosen, dt) if dt is not None else chosen
            compiled[dt] = _built(lambda: compile_spec(spec, job.semantics, normalize=job.normalize,
                                                       temperature=job.temperature), chosen, warn)
        return compiled[dt]

    results: list[TraceResult] = []
    checked: list[CheckedTrace] = []
    for trace in traces:
        where = f"{trace.source}" + (f" ({trace.label})" if trace.label else "")
        missing = [s for s in used if s not in trace.names]
        if missing:
            raise input_error(f"spec '{chosen.name}' reads signal(s) {', '.join(missing)} that the trace lacks; "
                              f"the trace has: {', '.join(trace.names) or 'no signal columns'}", where)
        for extra in (n for n in trace.names if n not in doc.signals):
            warn(f"{where}: ignoring column '{extra}', which is not a signal of {doc.filename}")
        robustness = robustness_for(trace, where)
        needed = job.at + robustness.horizon + 1
        if trace.samples < needed:
            step = f" at step {job.at}" if job.at else ""
            has = "reads at least" if robustness.unbounded else "has horizon"
            raise input_error(f"spec '{chosen.name}' {has} {robustness.horizon}, so its robustness{step} "
                              f"needs at least {needed} samples; the trace has {trace.samples}", where)
        names = tuple(n for n in doc.signals if n in trace.names)
        with _located(where):  # an undefined predicate: in this trace
            value = float(robustness.at(trace.mapping(names), job.at))
        why = explain(robustness, trace.mapping(names), job.at) if job.semantics == "standard" else None
        stamp = None
        if why is not None and trace.time is not None and why.step < len(trace.time):
            stamp = float(trace.time[why.step] - trace.time[0])
        results.append(TraceResult(trace.label, value, trace.samples, why, stamp))
        if signals:
            series = robustness.signal(trace.mapping(names)).detach().cpu().numpy().reshape(-1)
            checked.append(CheckedTrace(trace, series, results[-1], tuple(n for n in names if n in used)))
    bounded = not any(r.unbounded for r in compiled.values())
    report = CheckReport(job, chosen.name, doc.filename, traces[0].source, robustness.semantics.describe(),
                         max(r.horizon for r in compiled.values()) if bounded else None, tuple(results))
    return report, checked


def verdict_text(verdict: Verdict) -> str:
    """``t: [lower, upper] verdict`` and, in stream mode, the robustness values completed."""
    text = f"{verdict.t}: [{verdict.lower:.6g}, {verdict.upper:.6g}] {verdict.verdict}"
    if verdict.values:
        text += "  " + " ".join(f"rho({k})={v:.6g}" for k, v in verdict.values)
    return text


def verdict_json(verdict: Verdict, stream: bool) -> dict[str, Any]:
    """One JSON line of ``stlc monitor --json``."""
    return {"t": verdict.t, "lower": json_number(verdict.lower), "upper": json_number(verdict.upper),
            "verdict": verdict.verdict, "decided_at": verdict.decided_at,
            **({"values": [[k, json_number(v)] for k, v in verdict.values]} if stream else {})}


def monitor_csv(spec, lines: Iterable[str], source: str, *, semantics: str = "standard", mode: str = "prefix",
                normalize: bool = False, temperature: float = 10.0, dt: float | None = None,
                warn: Warn = lambda note: None) -> Iterator[Verdict]:
    """One ``Verdict`` per CSV row of ``lines`` (header first) for ``spec`` (a checked Spec).

    Raises ``StlTraceFileError`` at the line of a bad row, and when the stream ends before the
    verdict is decided.
    """
    mon = _built(lambda: monitor(spec, semantics, mode, normalize=normalize, temperature=temperature, dt=dt), spec,
                 warn)
    rows = CsvRows(lines, source)
    columns = rows.header()
    used = set(signals_used(spec.formula))
    signals = tuple(s.name for s in spec.signals)
    missing = [s for s in signals if s in used and s not in columns]
    if missing:
        raise trace_error(f"the header lacks signal(s) {', '.join(missing)} that spec '{spec.name}' reads; it has: "
                          f"{', '.join(columns)}", source, rows.header_line)
    for extra in (c for c in columns if c not in signals and c not in TIME_COLUMNS):
        warn(f"{source}: ignoring column '{extra}', which is not a signal")
    index = [columns.index(s) if s in columns else -1 for s in signals]
    verdict = None
    clock = next((columns.index(c) for c in columns if c in TIME_COLUMNS), None) if dt is not None else None
    previous = None
    for line, values in rows:
        if clock is not None:  # intervals in seconds were turned into steps of dt: the stream must keep to it
            now = float(values[clock])
            if previous is not None and abs(now - previous - dt) > 1e-6 * dt:
                raise trace_error(f"column '{columns[clock]}' steps by {now - previous:.9g} s here, not the "
                                  f"sampling period --dt {dt:g} s that the spec's intervals in seconds were "
                                  "turned into steps with", source, line)
            previous = now
        sample = [values[j] if j >= 0 else 0.0 for j in index]  # 0.0: a signal the spec does not read
        with _located(source, line):  # about this sample (an undefined predicate): at its row
            verdict = mon.update(sample)
        yield verdict
    if getattr(mon, "unbounded", False) and verdict is not None and verdict.t >= mon.horizon:
        # The spec reads to the end of the trace: the end of the input decides, as stlc check would.
        verdict = mon.finish()
        yield verdict
    if verdict is None or verdict.verdict == "undecided":
        seen = 0 if verdict is None else verdict.t + 1
        raise trace_error(f"the input ended after {seen} samples with the verdict undecided; spec '{spec.name}' "
                          f"(horizon {mon.horizon}) decides by {mon.horizon + 1} samples", source, 0)
