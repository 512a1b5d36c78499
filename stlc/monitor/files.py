"""Specs against files: recorded traces checked offline, CSV streams monitored sample by sample.

``check_file`` is ``stlc check``: the robustness of one spec at one step of every trace in a file
(CSV, or MCAP with one trace per episode), with a verdict per trace. ``monitor_csv`` is ``stlc
monitor``: a CSV stream read one line at a time (the same reader and errors as ``check``), one
``Verdict`` per sample, and an error when the stream ends before the verdict is known. Both
report notes (ignored columns, uneven time stamps, AGM ranges) through a ``warn`` callback.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..bindings import Binding, BindingError, parse_binding
from ..compile import compile as compile_spec
from ..compile.arrays import ArrayRobustness
from ..compile.names import END_POLICIES, INCONCLUSIVE, SATISFIED, VIOLATED, verdict_of
from ..compile.explain import Explanation, explain, explain_bound, explain_stamped
from ..errors import StlTraceError, StlWarning, input_error, trace_error
from ..files import json_number
from ..parse import ast
from ..parse.analysis import signals_used
from ..parse.document import load
from ..parse.timing import has_durations, horizon_seconds, resolve_durations
from ..traces import TIME_COLUMNS, CsvRows, Trace, read_traces
from ..traces.csvfile import time_unit_of
from ..traces.trace import RESAMPLED_LIMIT
from .verdicts import Verdict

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
    end: str = "interval"  # what a window that runs past the last sample reads (``stlc.compile.ends``)
    time_unit: str | None = None  # CSV: the unit of a t/time column (``--time-unit``); None: its name's, else s


@dataclass(frozen=True)
class TraceResult:
    """One trace's answer: the robustness at the job's step, as bounds (equal where they are one
    number), and where it is decided."""

    label: str | None
    lower: float
    upper: float
    samples: int
    explanation: Explanation | None = None  # standard semantics: the predicate and step of the deciding bound
    time: float | None = None  # the time stamp (s) of the explanation's step, when the trace has them
    #: whether every window the value reads fits the trace; else the end policy's bounds
    exact: bool = True
    best: Explanation | None = None  # inconclusive: the upper bound's witness (``explanation`` is the lower's)
    best_time: float | None = None
    step_time: Callable[[int], float | None] | None = field(default=None, repr=False, compare=False)

    @property
    def robustness(self) -> float:
        """The robustness where it is one number, else NaN (``lower`` and ``upper`` bound it)."""
        return self.lower if self.lower == self.upper else math.nan

    @property
    def verdict(self) -> str:
        return verdict_of(self.lower, self.upper)

    @property
    def satisfied(self) -> bool:
        return self.verdict == SATISFIED

    def value_text(self, width: int = 0) -> str:
        """``robustness 0.25`` or ``robustness in [-5, 20]``."""
        if self.lower == self.upper:
            return f"{self.lower:.6g}".rjust(width)
        return f"[{self.lower:.6g}, {self.upper:.6g}]".rjust(width)

    def _when(self, step: int, time: float | None, known: bool = True) -> str:
        stamp = f"t = {time:.6g} s" if time is not None else None
        if known:
            return f"step {step}" + (f" ({stamp})" if stamp else "")
        return f"step {step} (" + (f"{stamp}, " if stamp else "") + "after the trace's end)"

    def _line(self, e: Explanation, time: float | None) -> str:
        values = ", ".join(f"{n} = {v:.6g}" for n, v in e.signals)
        inside = f", inside {' > '.join(e.inside)}" if e.inside else ""
        at = f" [line {e.line}]" if e.line is not None else ""
        return (f"{self._when(e.step, time, not e.unknown)}: {e.counted}{at} by {e.value:.6g}"
                + (f" ({values})" if values else "") + inside)

    def where(self) -> str:
        """The explanation in one line: ``step 5 (t = 2.5 s): y >= 1.5 by -0.12 (y = 1.38), inside ...``."""
        return "" if self.explanation is None else self._line(self.explanation, self.time)

    def tail(self) -> str:
        """What reads past the trace's end, in one line (empty where nothing does on the witnesses' way):
        ``eventually[0 s, 2 s] at step 31 (t = 3.1 s) reads to step 51 (t = 5.1 s); the trace ends at ...``."""
        found = next((e.past_end for e in (self.explanation, self.best) if e is not None and e.past_end), None)
        if found is None:
            return ""
        head, step, last = found
        when = self.step_time or (lambda k: None)
        return (f"{head} at {self._when(step, when(step))} reads to {self._when(last, when(last))}; the trace "
                f"ends at {self._when(self.samples - 1, when(self.samples - 1))}").replace(" (after the trace's end)", "")

    def lines(self) -> list[str]:
        """The indented lines under a verdict: where it is decided, and what reads past the end."""
        out = []
        if self.verdict == INCONCLUSIVE:
            if self.explanation is not None:
                out.append(f"at worst: {self._line(self.explanation, self.time)}")
            if self.best is not None:
                out.append(f"at best: {self._line(self.best, self.best_time)}")
        elif self.explanation is not None:
            out.append(f"decided at {self.where()}")
        if self.tail():
            out.append(self.tail())
        return out

    def json_fields(self) -> dict[str, Any]:
        def described(e: Explanation | None, time: float | None) -> dict[str, Any] | None:
            return None if e is None else {**e.to_json(), "value": json_number(e.value), "time": time}

        out = {"verdict": self.verdict, "satisfied": self.satisfied, "robustness": json_number(self.robustness)
               if self.lower == self.upper else None, "lower": json_number(self.lower),
               "upper": json_number(self.upper), "exact": self.exact, "samples": self.samples,
               "explanation": described(self.explanation, self.time)}
        if self.best is not None:
            out["best"] = described(self.best, self.best_time)
        return out


def _worst(verdicts: Iterable[str]) -> str:
    """A file's verdict from its traces': violated over inconclusive over satisfied."""
    seen = set(verdicts)
    return VIOLATED if VIOLATED in seen else INCONCLUSIVE if INCONCLUSIVE in seen else SATISFIED


@dataclass(frozen=True)
class CheckReport:
    job: CheckJob
    spec: str
    file: str
    trace: str
    semantics: str  # described: "agm", "smooth (temperature 10)", ...
    horizon: int | None  # None: a future operator reaches to the end of the trace
    results: tuple[TraceResult, ...]
    #: the horizon in seconds where some trace's stamps are irregular (its windows read them as they are)
    stamped_horizon: float | None = None

    @property
    def verdict(self) -> str:
        """The worst of the traces' verdicts (what the exit code says)."""
        return _worst(r.verdict for r in self.results)

    @property
    def satisfied(self) -> bool:
        return self.verdict == SATISFIED

    def _horizon_text(self) -> str:
        reach = "to the end of the trace" if self.horizon is None else f"horizon {self.horizon}"
        if self.stamped_horizon is not None:
            reach = (f"horizon {self.stamped_horizon:g} s" if math.isfinite(self.stamped_horizon) and
                     self.horizon is not None else "to the end of the trace") + " on the trace's own time stamps"
        if all(r.exact for r in self.results):
            return reach
        policy = {"interval": "windows past the end bounded over the declared ranges",
                  "truncate": "windows cut at the trace's end"}.get(self.job.end, self.job.end)
        return f"{reach}, {policy}"

    def text(self) -> str:
        """The verdicts for people: one line for one trace, a table of episodes for several."""
        if len(self.results) == 1:
            r = self.results[0]
            label = f" ({r.label})" if r.label else ""
            value = f"robustness {r.value_text()}" if r.lower == r.upper else f"robustness in {r.value_text()}"
            line = (f"{self.spec}{label}: {r.verdict}, {value} at step {self.job.at} ({self.semantics}, "
                    f"{self._horizon_text()}, {r.samples} samples)")
            return "\n  ".join([line, *r.lines()])
        width = max(len(r.label or "-") for r in self.results)
        column = max(12, *(len(r.value_text()) for r in self.results))
        lines = [f"{'episode'.ljust(width)}  {'robustness':>{column}}  {'verdict':<12}" + (
            "  decided at" if any(r.explanation for r in self.results) else "")]
        lines += [(f"{(r.label or '-').ljust(width)}  {r.value_text(column)}  {r.verdict:<12}"
                   + (f"  {r.where()}" if r.explanation is not None else "")).rstrip() for r in self.results]
        counts = {v: sum(r.verdict == v for r in self.results) for v in (SATISFIED, VIOLATED, INCONCLUSIVE)}
        rest = "".join(f", {counts[v]} {v}" for v in (VIOLATED, INCONCLUSIVE) if counts[v])
        lines.append(f"{self.spec}: {counts[SATISFIED]} of {len(self.results)} episodes satisfied{rest} "
                     f"({self.semantics}, {self._horizon_text()})")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        job = self.job
        common = {"spec": self.spec, "file": self.file, "trace": self.trace, "semantics": job.semantics,
                  "horizon": self.horizon, "at": job.at, "end": job.end,
                  **({"temperature": job.temperature} if job.semantics == "smooth" else {}),
                  **({"normalized": True} if job.normalize else {})}
        if len(self.results) == 1:
            r = self.results[0]
            return {**common, **r.json_fields(), **({"episode": r.label} if r.label else {})}
        return {**common, "verdict": self.verdict, "satisfied": self.satisfied, "episodes": [
            {"episode": r.label, **r.json_fields()} for r in self.results]}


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


def _built(build: Callable[[], Any], spec, warn: Warn, option: str | None = None) -> Any:
    """``build()`` (a compiled spec or a monitor) with its warnings passed to ``warn``, each once (a
    monitor compiles the spec more than once); an option or spec the semantics refuses is an input
    error naming the option or the spec file."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", StlWarning)
        try:
            built = build()
        except ValueError as exc:  # an infinite temperature; an unbounded 'since' in a stream monitor; an end policy
            where = "--temperature" if "temperature" in str(exc) else option or spec.filename
            raise input_error(str(exc), where) from None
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
        if binding.signal in cli:
            raise input_error(f"signal '{binding.signal}' is bound twice: --signal {binding.signal}="
                              f"{cli[binding.signal].text()} and --signal {text}; give one binding a signal",
                              "--signal")
        cli[binding.signal] = binding
    if Path(job.trace_file).suffix.lower() != ".mcap":
        given = [o for o, v in (("--signal", job.bindings), ("--time", job.time)) if v]
        if given:
            raise input_error(f"{' and '.join(given)} apply to MCAP recordings; {job.trace_file} is not one "
                              "(a CSV file's columns are its signals)", given[0])
        return {"time_unit": job.time_unit} if job.time_unit is not None else {}  # --rate: after reading
    if job.time_unit is not None:
        raise input_error(f"--time-unit applies to a CSV file's time column; {job.trace_file} is an MCAP recording, "
                          "whose time stamps are nanoseconds", "--time-unit")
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


class _Evaluation:
    """One spec's evaluation of traces as ``stlc check`` does it (and ``stlc monitor``'s final answer):
    the compiled forms by sampling period and end policy, made once each."""

    def __init__(self, chosen, job: CheckJob, warn: Warn):
        self.chosen, self.job, self.warn = chosen, job, warn
        self.timed = has_durations(chosen.formula)
        self.compiled: dict[tuple[Any, str], Any] = {}

    def robustness_for(self, trace: Trace, where: str, end: str):
        """The compiled spec (``end``: 'strict', the plain robustness; else the end policy's bounds)
        and the sampling period it is in steps of (``STAMPED`` for irregular stamps)."""
        chosen, job = self.chosen, self.job
        dt = None
        if self.timed:
            try:
                dt = trace.period()
            except ValueError as exc:
                if trace.time is None or job.semantics != "standard":
                    raise input_error(f"spec '{chosen.name}' has intervals in seconds, but {exc}", where) from None
                dt = STAMPED  # irregular stamps: the windows read them as they are (``stlc.compile.stamps``)
        if (dt, end) not in self.compiled:
            # on irregular stamps the spec in nanosecond steps serves for its predicates (the windows keep
            # their bounds in seconds, which StampedRobustness reads)
            spec = resolve_durations(chosen, 1e-9 if dt is STAMPED else dt) if dt is not None else chosen
            if dt is STAMPED:
                build = lambda: _stamped(spec, job, end)  # noqa: E731
            elif end == "strict" and job.semantics == "standard":  # numpy alone: a check imports no torch
                build = lambda: ArrayRobustness(spec, normalize=job.normalize)  # noqa: E731
            elif end == "strict":
                build = lambda: compile_spec(spec, job.semantics, normalize=job.normalize,  # noqa: E731
                                             temperature=job.temperature)
            else:
                build = lambda: end_robustness(spec, job.semantics, end=end, normalize=job.normalize,  # noqa: E731
                                               temperature=job.temperature)
            self.compiled[(dt, end)] = _built(build, chosen, self.warn, None if end == "strict" else "--end")
        return self.compiled[(dt, end)], dt

    def result(self, trace: Trace, where: str) -> TraceResult:
        """The answer on one trace at the job's step, under its end policy, and where it is decided."""
        chosen, job = self.chosen, self.job
        if job.at >= trace.samples:
            raise input_error(f"--at {job.at} is not a step of the trace, which has {trace.samples} samples "
                              f"(steps 0 to {trace.samples - 1})", where)
        robustness, dt = self.robustness_for(trace, where, "strict")
        x = _matrix(trace, chosen)
        if dt is STAMPED:
            return _stamped_result(self.robustness_for(trace, where, job.end)[0], trace, x, job, chosen, where)
        needed = job.at + robustness.horizon + 1
        whole = not robustness.unbounded and trace.samples >= needed  # every window fits: one exact number
        if job.end == "strict" and trace.samples < needed:
            step = f" at step {job.at}" if job.at else ""
            has = "reads at least" if robustness.unbounded else "has horizon"
            raise input_error(f"spec '{chosen.name}' {has} {robustness.horizon}, so its robustness{step} "
                              f"needs at least {needed} samples; the trace has {trace.samples} (--end strict: only "
                              "whole windows; the default, --end interval, bounds the rest)", where)
        standard = job.semantics == "standard"
        best = None
        if whole or job.end == "strict":
            with _located(where):  # an undefined predicate: in this trace
                lower = upper = float(robustness.at(x, job.at))
            why = explain(robustness, x, job.at) if standard else None
        else:
            robustness, dt = self.robustness_for(trace, where, job.end)
            with _located(where):
                lower, upper = (float(v) for v in robustness.at(x, job.at))
            why = None
            if standard:
                verdict = verdict_of(lower, upper)
                why = explain_bound(robustness, x, job.at, 1 if verdict == VIOLATED else 0)
                if verdict == INCONCLUSIVE:
                    best = explain_bound(robustness, x, job.at, 1)
        step_time = _stamps(trace, dt)
        return TraceResult(trace.label, lower, upper, trace.samples, why, None if why is None else step_time(why.step),
                           whole or job.end == "strict", best, None if best is None else step_time(best.step),
                           step_time)


def _check(job: CheckJob, warn: Warn, signals: bool = False) -> tuple[CheckReport, list[CheckedTrace]]:
    doc = load(Path(job.spec_file))
    chosen = doc.spec(job.spec)
    traces = read_for(job, doc, signals_used(chosen.formula), warn)
    return evaluate_traces(job, doc, chosen, traces, _Evaluation(chosen, job, warn), warn, signals)


def read_for(job: CheckJob, doc, used: tuple[str, ...], warn: Warn) -> list[Trace]:
    """The traces of ``job.trace_file`` with the signals ``used`` (resampled with ``--rate``), their
    reading notes passed to ``warn``."""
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
    return traces


def evaluate_traces(job: CheckJob, doc, chosen, traces: list[Trace], evaluation: _Evaluation, warn: Warn,
                    signals: bool = False) -> tuple[CheckReport, list[CheckedTrace]]:
    """One spec on traces already read: the report (and, with ``signals``, each robustness signal).
    ``evaluation`` may serve many files (its compiled forms are made once)."""
    used = signals_used(chosen.formula)
    if has_durations(chosen.formula):
        _warn_time_unit(traces, chosen, warn)
    check_end(job.end)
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
        results.append(evaluation.result(trace, where))
        if signals:
            plain, dt = evaluation.robustness_for(trace, where, "strict")
            x = _matrix(trace, chosen)
            series = np.asarray(plain.signal(x)).reshape(-1) \
                if dt is not STAMPED and trace.samples > plain.horizon else np.empty(0)
            checked.append(CheckedTrace(trace, series, results[-1], tuple(n for n in doc.signals if n in used)))
    compiled = evaluation.compiled
    plain = [r for (dt, end), r in compiled.items() if end == "strict" and dt is not STAMPED]
    bounded = not any(r.unbounded for (_, end), r in compiled.items() if end == "strict")
    semantics = next(iter(compiled.values())).semantics.describe()
    stamped = any(dt is STAMPED for dt, _ in compiled)
    seconds = horizon_seconds(chosen.formula) if stamped else None
    report = CheckReport(job, chosen.name, doc.filename, traces[0].source, semantics,
                         max((r.horizon for r in plain), default=0) if bounded else None, tuple(results),
                         (math.inf if seconds is None else seconds) if stamped else None)
    return report, checked


def check_end(end: str) -> None:
    """An end policy stlc knows, else the input error naming ``--end``."""
    if end not in END_POLICIES:
        raise input_error(f"unknown end policy '{end}'; choose one of {', '.join(END_POLICIES)}", "--end")


def _warn_time_unit(traces: list[Trace], spec, warn: Warn) -> None:
    """A trace whose time stamps step by more than the spec's longest interval bound in seconds (every
    window at most one sample): likely a time column in other units read as seconds."""
    longest = max((b.seconds for n in ast.walk(spec.formula) if isinstance(n, ast.Interval) and n.in_seconds
                   for b in (n.start, n.end) if isinstance(b, ast.Duration)), default=0.0)
    for trace in traces:
        if trace.time is None or trace.samples < 2 or not longest > 0:
            continue
        step = float(np.median(np.diff(trace.time)))
        if step > longest:
            warn(f"{trace.source}: its time stamps step by {step:g} s, more than the longest interval bound of spec "
                 f"'{spec.name}' ({longest:g} s), so every window in seconds holds at most one sample; is the time "
                 "column in seconds? (a CSV column named t_ms, t_us or t_ns is read in those units)")


#: The sampling period of a trace whose stamps are not uniform: none (its windows read the stamps).
STAMPED = "stamps"


def _stamped(spec, job: CheckJob, end: str):
    """The evaluator of a spec with intervals in seconds on irregular stamps (standard semantics)."""
    from ..compile.stamps import StampedRobustness

    return StampedRobustness(ArrayRobustness(spec, normalize=job.normalize), end)


def _stamped_result(stamped, trace: Trace, x: np.ndarray, job: CheckJob, spec, where: str) -> TraceResult:
    """One trace's answer on its own irregular stamps (no explanation yet: the bounds and the verdict)."""
    stamps = np.round((trace.time - trace.time[0]) * 1e9).astype(np.int64)
    with _located(where):
        lower, upper = stamped.at(x, stamps, job.at)
    whole = stamped.complete(job.at)
    if job.end == "strict" and not whole:
        raise input_error(f"spec '{spec.name}' at step {job.at} reads windows that run past the trace's last stamp "
                          "(--end strict: only whole windows; the default, --end interval, bounds the rest)", where)
    verdict = verdict_of(lower, upper)
    why = explain_stamped(stamped, x, job.at, 1 if verdict == VIOLATED else 0)
    best = explain_stamped(stamped, x, job.at, 1) if verdict == INCONCLUSIVE else None
    step_time = _stamps(trace, None)
    return TraceResult(trace.label, lower, upper, trace.samples, why, None if why is None else step_time(why.step),
                       whole, best, None if best is None else step_time(best.step), step_time)


def end_robustness(spec, semantics: str, *, end: str, normalize: bool = False, temperature: float = 10.0):
    """The bounds of ``spec``'s robustness on whole recorded traces under an end policy
    (``stlc.compile.ends.EndRobustness``, or numpy's ``ArrayRobustness`` under the standard
    semantics; ``ValueError`` for a policy the semantics lacks)."""
    if semantics == "standard":
        return ArrayRobustness(spec, end, normalize=normalize, check_finite=False)
    from ..compile import make_semantics
    from ..compile.ends import EndRobustness

    return EndRobustness(spec, make_semantics(semantics, temperature=temperature), end=end, normalize=normalize,
                         check_finite=False)


def _matrix(trace: Trace, spec) -> np.ndarray:
    """The trace's samples ``(T, n)`` in the spec's signal order (0 for a signal the trace lacks, which
    the spec does not read: checked before); a spec without signals checks any trace."""
    out = np.zeros((trace.samples, len(spec.signals)))
    for j, s in enumerate(spec.signals):
        if s.name in trace.names:
            out[:, j] = trace.column(s.name)
    return out


def _stamps(trace: Trace, dt: float | None) -> Callable[[int], float | None]:
    """A step's time (s) from the trace's start: its stamp, and after the last sample the last
    stamp plus whole sampling periods (when there is one)."""
    if trace.time is None:
        return lambda step: None
    start, count = float(trace.time[0]), trace.samples
    if dt is None:
        try:
            dt = trace.period()
        except ValueError:
            dt = None

    def at(step: int) -> float | None:
        if step < count:
            return float(trace.time[step]) - start
        return None if dt is None else float(trace.time[-1]) - start + (step - count + 1) * dt

    return at


def verdict_text(verdict: Verdict, final: bool = False) -> str:
    """``t: [lower, upper] verdict`` and, in stream mode, the robustness values completed; the line at
    the end of input says so."""
    text = f"{verdict.t}: [{verdict.lower:.6g}, {verdict.upper:.6g}] {verdict.verdict}"
    if verdict.values:
        text += "  " + " ".join(f"rho({k})={v:.6g}" for k, v in verdict.values)
    return text + (" (end of input)" if final else "")


def _bound(value: float) -> float | None:
    """A bound as JSON: a number, or null for an infinite one (a lower null is -inf, an upper null +inf)."""
    return value if math.isfinite(value) else None


def verdict_json(verdict: Verdict, stream: bool, final: bool = False, time: float | None = None) -> dict[str, Any]:
    """One JSON line of ``stlc monitor --json``: the step and its time (s, from the first sample; null
    without a time column), the bounds (null where infinite), the verdict; ``final`` on the line at
    the end of input."""
    return {"step": verdict.t, "time": None if time is None else round(time, 9), "lower": _bound(verdict.lower), "upper": _bound(verdict.upper),
            "verdict": verdict.verdict, "decided_at": verdict.decided_at, "final": final,
            **({"values": [[k, json_number(v)] for k, v in verdict.values]} if stream else {})}


@dataclass(frozen=True)
class MonitorLine:
    """What ``monitor_csv`` yields: the verdict after a sample, or (``final``) at the end of input."""

    verdict: Verdict
    time: float | None  # the sample's time (s) from the first one, when the input has a time column
    final: bool = False


def monitor_csv(spec, lines: Iterable[str], source: str, *, semantics: str = "standard", mode: str = "prefix",
                normalize: bool = False, temperature: float = 10.0, dt: float | None = None,
                end: str = "interval", time_unit: str | None = None, rate: float | None = None,
                warn: Warn = lambda note: None) -> Iterator[MonitorLine]:
    """One ``MonitorLine`` per CSV row of ``lines`` (header first) for ``spec`` (a checked Spec), then
    the final one at the end of input: ``stlc check``'s answer on the same rows under ``end``.

    A spec with intervals in seconds reads the input's time column (the stamped prefix monitor, or
    for stream mode and other semantics its first step as the period), or takes ``dt``. ``rate``:
    the rows resampled onto a grid of that many per second by zero-order hold as they come (as
    ``stlc check --rate``), each grid sample monitored. Raises ``StlTraceFileError`` at the line of
    a bad row.
    """
    rows = CsvRows(lines, source)
    columns = rows.header()
    if rate is not None:
        clock = next((columns.index(c) for c in columns if c in TIME_COLUMNS), None)
        if clock is None:
            raise trace_error("--rate resamples by the time column: the header has none (t or time)", source,
                              rows.header_line)
        if dt is not None:
            raise input_error("--rate and --dt both set the sampling period; give one", "--rate")
        unit = time_unit_of(columns[clock], time_unit, source, rows.header_line, clock)
        rows = _Resampled(rows, clock, unit, rate, source)
        dt = 1.0 / rate
    used = set(signals_used(spec.formula))
    signals = tuple(s.name for s in spec.signals)
    missing = [s for s in signals if s in used and s not in columns]
    if missing:
        raise trace_error(f"the header lacks signal(s) {', '.join(missing)} that spec '{spec.name}' reads; it has: "
                          f"{', '.join(columns)}", source, rows.header_line)
    for extra in (c for c in columns if c not in signals and c not in TIME_COLUMNS):
        warn(f"{source}: ignoring column '{extra}', which is not a signal")
    index = [columns.index(s) if s in columns else -1 for s in signals]
    clock = next((columns.index(c) for c in columns if c in TIME_COLUMNS), None)
    unit = 1.0 if clock is None else time_unit_of(columns[clock], time_unit, source, rows.header_line, clock)
    timed = has_durations(spec.formula)
    if timed and dt is None and clock is not None and semantics == "standard":
        # intervals in seconds on the input's own stamps, even or not, and check's answer at the end
        yield from _monitor_stamped(spec, rows, source, columns, index, clock, unit, end, normalize,
                                    _RangeWatch(spec, used, source, warn) if mode == "prefix" else None, warn,
                                    stream=mode == "stream")
        return
    pending = iter(rows)
    ahead: list[tuple[int, np.ndarray]] = []
    if timed and dt is None:  # the sampling period from the time column's first step
        if clock is None:
            raise trace_error(f"spec '{spec.name}' has intervals in seconds: give the sampling period (--dt SECONDS) "
                              "or a time column (t or time, in seconds)", source, rows.header_line)
        ahead = [row for _, row in zip(range(2), pending)]
        if len(ahead) < 2:
            raise trace_error(f"spec '{spec.name}' has intervals in seconds, and the input has {len(ahead)} row(s): "
                              "its sampling period needs two (or --dt SECONDS)", source, rows.header_line)
        dt = float(ahead[1][1][clock] - ahead[0][1][clock]) * unit
        if not dt > 0:
            raise trace_error(f"column '{columns[clock]}' does not increase here ({dt:g} s): no sampling period",
                              source, ahead[1][0])
    from .online import monitor

    mon = _built(lambda: monitor(spec, semantics, mode, normalize=normalize, temperature=temperature, dt=dt,
                                 **({"end": end} if mode == "prefix" else {})), spec, warn,
                 "--end" if mode == "prefix" else None)
    first_rows: list[list[float]] = []  # stream mode: the rows a trace shorter than the horizon ends with
    watch = _RangeWatch(spec, used, source, warn)
    verdict, start, previous, now = None, None, None, None
    for line, values in itertools.chain(ahead, pending):  # lazily: a live stream is read as it comes
        if clock is not None:
            now = float(values[clock]) * unit
            start = now if start is None else start
            # intervals in seconds were turned into steps of dt: the stream must keep to it
            if timed and previous is not None and not _steady(now - previous, dt, now):
                raise trace_error(f"column '{columns[clock]}' steps by {now - previous:.9g} s here, not the "
                                  f"sampling period {dt:g} s that the spec's intervals in seconds were turned into "
                                  "steps with (--rate HZ resamples the input as it comes; without --dt, prefix mode "
                                  "under the standard semantics reads uneven stamps as they are)", source, line)
            previous = now
        sample = [values[j] if j >= 0 else 0.0 for j in index]  # 0.0: a signal the spec does not read
        if mode == "prefix":
            watch(sample, line)
        if mode == "stream" and len(first_rows) <= mon.horizon:
            first_rows.append(sample)
        with _located(source, line):  # about this sample (an undefined predicate): at its row
            verdict = mon.update(sample)
        yield MonitorLine(verdict, None if now is None else now - start)
    if verdict is None:
        raise trace_error(f"the input ended before its first sample; spec '{spec.name}' needs one", source, 0)
    time = None if now is None else now - start
    if mode == "prefix":
        with _located(source, 0):
            yield MonitorLine(mon.finish(), time, True)
        return
    if verdict.decided_at is None:  # rho(0) is not out: the rows bounded as stlc check bounds them
        if end == "strict":
            raise trace_error(f"the input ended after {verdict.t + 1} samples with rho(0) not yet known; spec "
                              f"'{spec.name}' (horizon {mon.horizon}) needs {mon.horizon + 1} (--end strict)", source, 0)
        ends = _built(lambda: end_robustness(resolve_durations(spec, dt) if timed else spec, semantics, end=end,
                                             normalize=normalize, temperature=temperature), spec, warn, "--end")
        lower, upper = (float(v) for v in ends.at(np.asarray(first_rows, dtype=np.float64), 0))
        verdict = Verdict(verdict.t, lower, upper, verdict_of(lower, upper), verdict.t)
    yield MonitorLine(verdict._replace(values=()), time, True)


class _RangeWatch:
    """Warns once per signal when a sample leaves the signal's declared range: the intervals of a
    prefix monitor bound the continuations within the ranges, and hold the final answer only while
    the samples keep to them too."""

    def __init__(self, spec, used: set[str], source: str, warn: Warn):
        self._checks = [(j, s.name, s.lower, s.upper) for j, s in enumerate(spec.signals)
                        if s.name in used and s.bounded]
        self._warned: set[str] = set()
        self.source, self.warn = source, warn

    def __call__(self, sample: list[float], line: int) -> None:
        for j, name, lo, hi in self._checks:
            v = sample[j]
            if name not in self._warned and not (lo <= v <= hi):
                self._warned.add(name)
                self.warn(f"{self.source}:{line}: signal '{name}' is {v:g}, outside its declared range [{lo:g}, "
                          f"{hi:g}]: the intervals bound continuations within the ranges, so the final answer "
                          "may fall outside those printed before")


class _Resampled:
    """CSV rows onto a uniform grid ``start + k / rate`` (s) by zero-order hold, as they come: a grid
    time gets the last row at or before it, so it is out once a later row (or the end) is in. The
    time column then holds the grid time, in seconds; the rows' line numbers are the source row's."""

    def __init__(self, rows: CsvRows, clock: int, unit: float, rate: float, source: str):
        if not (math.isfinite(rate) and rate > 0):
            raise input_error(f"--rate must be a positive, finite number of samples per second, not {rate:g}", "--rate")
        self.rows, self.clock, self.unit, self.rate, self.source = rows, clock, unit, rate, source
        self.header_line = rows.header_line

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        held, start, k = None, None, 0
        for line, values in self.rows:
            now = float(values[self.clock]) * self.unit
            if start is None:
                start = now
            elif not now > held[1]:
                raise trace_error(f"the time column must increase strictly, but {values[self.clock]:g} follows "
                                  f"{held[1] / self.unit:g}", self.source, line)
            while held is not None and k / self.rate < (now - start) - 1e-9 * max(1.0, now - start):
                yield self._at(held, start, k)
                k += 1
                if k > RESAMPLED_LIMIT:
                    raise input_error(f"--rate {self.rate:g} gives more than the {RESAMPLED_LIMIT:,} samples a "
                                      "resampled trace may have; choose a lower rate", "--rate")
            held = (line, now, values)
        while held is not None and k / self.rate <= (held[1] - start) + 1e-9 * max(1.0, held[1] - start):
            yield self._at(held, start, k)
            k += 1

    def _at(self, held, start: float, k: int) -> tuple[int, np.ndarray]:
        line, _, values = held
        out = values.copy()
        out[self.clock] = (k / self.rate) / self.unit  # from the start: monitor_csv reads it in the column's unit
        return line, out


def _monitor_stamped(spec, rows: CsvRows, source: str, columns, index: list[int], clock: int, unit: float, end: str,
                     normalize: bool, watch: _RangeWatch | None, warn: Warn,
                     stream: bool = False) -> Iterator[MonitorLine]:
    """``monitor_csv`` of a spec with intervals in seconds on its input's time stamps: the stamped
    prefix monitor's interval after each row (``stamped.StampedPrefix``), or in stream mode each
    ``rho(i)`` once its windows are in (``stamped.StampedStream``), then ``stlc check``'s answer on
    every row (the same ``_Evaluation``: the step form where the stamps are uniform)."""
    from .stamped import StampedPrefix, StampedStream

    check_end(end)
    if stream:
        mon = _built(lambda: _StreamVerdicts(StampedStream(spec, normalize=normalize)), spec, warn)
    else:
        mon = _built(lambda: StampedPrefix(spec, normalize=normalize), spec, warn)
    kept: list[list[float]] = []
    times: list[float] = []
    verdict, start, previous = None, None, None
    for line, values in rows:
        now = float(values[clock]) * unit
        start = now if start is None else start
        if previous is not None and not now > previous:
            raise trace_error(f"column '{columns[clock]}' must increase strictly, but {values[clock]:g} follows "
                              f"{previous / unit:g}", source, line)
        previous = now
        sample = [values[j] if j >= 0 else 0.0 for j in index]
        if watch is not None:
            watch(sample, line)
        if not stream or verdict is None or verdict.decided_at is None:  # stream: the rows until rho(0) is out
            kept.append(sample)
            times.append(now)
        with _located(source, line):
            verdict = mon.update(sample, round((now - start) * 1e9))
        yield MonitorLine(verdict, now - start)
    if verdict is None:
        raise trace_error(f"the input ended before its first sample; spec '{spec.name}' needs one", source, 0)
    if stream and verdict.decided_at is not None:  # rho(0) is out: the answer
        yield MonitorLine(verdict._replace(values=()), now - start, True)
        return
    names = tuple(s.name for s in spec.signals)
    trace = Trace(source, names, np.asarray(kept, dtype=np.float64).reshape(len(kept), len(names)),
                  np.asarray(times, dtype=np.float64))
    job = CheckJob("", source, spec.name, "standard", 10.0, normalize, 0, end=end)
    with _located(source, 0):
        answer = _Evaluation(spec, job, warn).result(trace, source)
    decided = verdict.decided_at if verdict.decided_at is not None or answer.verdict == INCONCLUSIVE else verdict.t
    yield MonitorLine(Verdict(verdict.t, answer.lower, answer.upper, answer.verdict, decided), now - start, True)


class _StreamVerdicts:
    """The stamped stream monitor's pairs as ``Verdict`` s: rho(0)'s interval is (-inf, inf) until it
    is out, then rho(0) itself."""

    def __init__(self, stream):
        self.stream = stream
        self.first: float | None = None
        self.decided: int | None = None

    def update(self, sample: list[float], stamp_ns: int) -> Verdict:
        pairs = tuple(self.stream.update(sample, stamp_ns))
        t = self.stream.t
        if pairs and self.first is None:
            self.first, self.decided = pairs[0][1], t
        if self.first is None:
            return Verdict(t, -math.inf, math.inf, "undecided", None, pairs)
        return Verdict(t, self.first, self.first, "satisfied" if self.first > 0 else "violated", self.decided, pairs)


def _steady(step: float, dt: float, now: float) -> bool:
    """Whether a time column's step is the sampling period: within 1e-6 of it, relatively, or within
    the rounding of time stamps of this magnitude (wall-clock seconds keep about 7 digits after the point)."""
    return abs(step - dt) <= 1e-6 * dt + 8 * np.spacing(abs(now))
