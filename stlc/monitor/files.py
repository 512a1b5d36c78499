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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..bindings import Binding, BindingError, parse_binding
from ..compile import compile as compile_spec
from ..errors import StlWarning, input_error, trace_error
from ..files import json_number
from ..parse.analysis import signals_used
from ..parse.document import load
from ..traces import TIME_COLUMNS, CsvRows, read_traces
from . import Verdict, monitor

__all__ = ["CheckJob", "TraceResult", "CheckReport", "check_file", "monitor_csv", "verdict_text", "verdict_json"]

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

    @property
    def satisfied(self) -> bool:
        return self.robustness > 0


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
            return (f"{self.spec}{label}: {'satisfied' if r.satisfied else 'violated'}, robustness {r.robustness:.6g} "
                    f"at step {self.job.at} ({self.semantics}, {self._horizon_text()}, {r.samples} samples)")
        width = max(len(r.label or "-") for r in self.results)
        lines = [f"{'episode'.ljust(width)}  {'robustness':>12}  verdict"]
        lines += [f"{(r.label or '-').ljust(width)}  {r.robustness:>12.6g}  {'satisfied' if r.satisfied else 'violated'}"
                  for r in self.results]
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
                    "samples": r.samples, **({"episode": r.label} if r.label else {})}
        return {**common, "satisfied": self.satisfied, "episodes": [
            {"episode": r.label, "robustness": json_number(r.robustness), "satisfied": r.satisfied,
             "samples": r.samples} for r in self.results]}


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
        given = [o for o, v in (("--signal", job.bindings), ("--time", job.time), ("--rate", job.rate)) if v]
        if given:
            raise input_error(f"{' and '.join(given)} apply to MCAP recordings; {job.trace_file} is not one "
                              "(a CSV file's columns are its signals)", given[0])
        return {}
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
    for trace in traces:
        for note in trace.warnings:
            warn(note)
    robustness = _built(lambda: compile_spec(chosen, job.semantics, normalize=job.normalize,
                                             temperature=job.temperature), chosen, warn)
    results = []
    for trace in traces:
        where = f"{trace.source}" + (f" ({trace.label})" if trace.label else "")
        missing = [s for s in used if s not in trace.names]
        if missing:
            raise input_error(f"spec '{chosen.name}' reads signal(s) {', '.join(missing)} that the trace lacks; "
                              f"the trace has: {', '.join(trace.names) or 'no signal columns'}", where)
        for extra in (n for n in trace.names if n not in doc.signals):
            warn(f"{where}: ignoring column '{extra}', which is not a signal of {doc.filename}")
        needed = job.at + robustness.horizon + 1
        if trace.samples < needed:
            step = f" at step {job.at}" if job.at else ""
            has = "reads at least" if robustness.unbounded else "has horizon"
            raise input_error(f"spec '{chosen.name}' {has} {robustness.horizon}, so its robustness{step} "
                              f"needs at least {needed} samples; the trace has {trace.samples}", where)
        names = tuple(n for n in doc.signals if n in trace.names)
        value = float(robustness.at(trace.mapping(names), job.at))
        results.append(TraceResult(trace.label, value, trace.samples))
    return CheckReport(job, chosen.name, doc.filename, traces[0].source, robustness.semantics.describe(),
                       None if robustness.unbounded else robustness.horizon, tuple(results))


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
                normalize: bool = False, temperature: float = 10.0,
                warn: Warn = lambda note: None) -> Iterator[Verdict]:
    """One ``Verdict`` per CSV row of ``lines`` (header first) for ``spec`` (a checked Spec).

    Raises ``StlTraceFileError`` at the line of a bad row, and when the stream ends before the
    verdict is decided.
    """
    mon = _built(lambda: monitor(spec, semantics, mode, normalize=normalize, temperature=temperature), spec, warn)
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
    for _, values in rows:
        sample = [values[j] if j >= 0 else 0.0 for j in index]  # 0.0: a signal the spec does not read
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
