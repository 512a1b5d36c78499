"""Many recordings and many specs in one call: ``stlc check SPEC.stl PATH...`` and ``check_files``.

A PATH is a file, a directory (searched recursively for ``.mcap`` and ``.csv`` files) or a glob
(``runs/**/*.mcap``). Each recording is read once for all the specs (the union of the signals they
read) and gives one ``CheckRow`` per (recording, episode, spec): the verdict under the end policy,
the robustness bounds, where it is decided, the samples and duration, and the recording's damage
warnings. A recording that cannot be read, or a spec it cannot answer, is a row with its error
(verdict ``error``), never the end of the batch. Rows come back in the order of the recordings,
however many processes (``workers``) or Ray tasks (``ray``) check them; each process parses the
spec file once and keeps each spec's compiled forms for every recording it checks, and at most a
few recordings per process are in flight, so memory stays flat in the number of files.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from ..errors import StlError, input_error
from ..files import json_number
from ..parse.analysis import signals_used
from ..parse.document import load
from .files import CheckJob, _Evaluation, _recording_options, check_end, evaluate_traces, read_for

__all__ = ["CheckRow", "check_files", "expand_paths", "worst_exit", "ERROR", "RECORDING_SUFFIXES", "ReportWriter"]

#: The verdict of a row whose recording (or spec, on it) could not be checked.
ERROR = "error"
#: How the error of a row that stlc itself failed on begins (exit 3: a bug).
INTERNAL = "internal error"
#: What a directory is searched for.
RECORDING_SUFFIXES = (".mcap", ".csv")
#: Recordings in flight per worker process: enough to keep it busy, few enough to keep memory flat.
IN_FLIGHT_PER_WORKER = 2


@dataclass(frozen=True)
class CheckRow:
    """One spec on one episode of one recording (``episode`` None: the file is one trace)."""

    file: str
    spec: str
    episode: str | None
    verdict: str  # satisfied, violated, inconclusive, or error
    lower: float | None = None  # the robustness bounds (equal where it is one number)
    upper: float | None = None
    step: int | None = None  # where the verdict is decided (standard semantics): the step ...
    time: float | None = None  # ... its time (s from the recording's start) ...
    predicate: str | None = None  # ... and the predicate, as it counts (``not (...)`` under a negation)
    samples: int | None = None
    duration: float | None = None  # s from the first sample to the last, where the trace has stamps
    warnings: tuple[str, ...] = ()  # the recording's notes (damage, skipped messages), once per recording
    error: str | None = None  # verdict 'error': why, with the file and place

    @property
    def robustness(self) -> float | None:
        """The robustness where it is one number (None where bounds straddle it, or on error)."""
        return self.lower if self.lower is not None and self.lower == self.upper else None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["warnings"] = list(self.warnings)
        for key in ("lower", "upper", "time", "duration"):
            out[key] = json_number(out[key]) if out[key] is not None else None
        out["robustness"] = json_number(self.robustness) if self.robustness is not None else None
        return out


#: The columns of a report, in order (``write_report``).
COLUMNS = tuple(f.name for f in fields(CheckRow))


def expand_paths(paths: Iterable[str]) -> list[str]:
    """The recordings ``paths`` name, in order: a file as given, a directory's ``.mcap`` and ``.csv``
    files (recursively, sorted), a glob's matches (sorted; ``**`` crosses directories). A path that
    names nothing is kept: its row says so."""
    out: list[str] = []
    for path in paths:
        if os.path.isdir(path):
            found = sorted(str(p) for p in Path(path).rglob("*") if p.suffix.lower() in RECORDING_SUFFIXES
                           and p.is_file())
            out.extend(found)
        elif not os.path.exists(path) and glob.has_magic(path):
            out.extend(sorted(p for p in glob.glob(path, recursive=True) if os.path.isfile(p)))
        else:
            out.append(path)
    return list(dict.fromkeys(out))


def spec_names(spec_file: str, specs: Sequence[str] | None) -> tuple[str, ...]:
    """The specs to check: the named ones, every one (``["all"]``), or the file's only one; the spec
    file's own errors are the caller's (exit 2 before any recording is read)."""
    doc = load(Path(spec_file))
    if specs is None or list(specs) == []:
        return (doc.spec().name,)
    if list(specs) == ["all"]:
        return tuple(doc.specs)
    for name in specs:
        doc.spec(name)  # an unknown name: the document's error, with the names it has
    return tuple(dict.fromkeys(specs))


def _message(error: StlError) -> str:
    return "; ".join(d.format().splitlines()[0] for d in error.diagnostics)


class _Checker:
    """What one process keeps between recordings: the spec file, parsed once, and each spec's
    compiled forms (``_Evaluation``)."""

    def __init__(self, job: CheckJob, names: tuple[str, ...]):
        self.job, self.names = job, names
        self.doc = load(Path(job.spec_file))
        self.notes: list[str] = []
        warn = self.notes.append
        self.chosen = {n: self.doc.spec(n) for n in names}
        self.evaluations = {n: _Evaluation(self.chosen[n], job, warn) for n in names}
        self.used = {n: signals_used(self.chosen[n].formula) for n in names}
        check_end(job.end)
        # the bindings as an MCAP recording takes them: a --signal that does not parse, or binds no signal
        _recording_options(replace(job, trace_file="bindings.mcap", time_unit=None), self.doc, self.doc.signals)

    def rows(self, path: str) -> list[CheckRow]:
        """Every row of one recording; an error of stlc itself on it (a bug) is a row too, so that the
        batch goes on (its message says to report it, and the exit code is 3)."""
        try:
            return self._rows(path)
        except Exception as exc:  # noqa: BLE001 - one recording's failure is its row, not the batch's end
            return [CheckRow(path, name, None, ERROR, error=f"{INTERNAL}: {type(exc).__name__}: {exc} (a bug in stlc: "
                             "please report it)") for name in self.names]

    def _rows(self, path: str) -> list[CheckRow]:
        self.notes.clear()
        job = replace(self.job, trace_file=path)
        union = tuple(dict.fromkeys(s for n in self.names for s in self.used[n]))
        try:
            shared = read_for(job, self.doc, union, self.notes.append)
        except StlError as error:
            if len(self.names) == 1:
                return [CheckRow(path, self.names[0], None, ERROR, error=_message(error), warnings=self._notes())]
            shared = None  # a signal one spec reads may be what the file lacks: each spec on its own
        out: list[CheckRow] = []
        for name in self.names:
            try:
                traces = shared if shared is not None else read_for(job, self.doc, self.used[name], self.notes.append)
                report, _ = evaluate_traces(job, self.doc, self.chosen[name], traces, self.evaluations[name],
                                            self.notes.append)
            except StlError as error:
                out.append(CheckRow(path, name, None, ERROR, error=_message(error)))
                continue
            for trace, r in zip(traces, report.results):
                e = r.explanation
                duration = None if trace.time is None or trace.samples < 1 else float(trace.time[-1] - trace.time[0])
                out.append(CheckRow(path, name, r.label, r.verdict, r.lower, r.upper, None if e is None else e.step,
                                    r.time, None if e is None else e.counted, r.samples, duration))
        notes = self._notes()
        return [replace(row, warnings=notes) for row in out]

    def _notes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.notes))


_CHECKER: _Checker | None = None  # a worker process's checker (``_init_worker``)


def _init_worker(job: CheckJob, names: tuple[str, ...]) -> None:
    global _CHECKER
    _CHECKER = _Checker(job, names)


def _rows_in_worker(path: str) -> list[CheckRow]:
    assert _CHECKER is not None, "the worker was not initialised"
    return _CHECKER.rows(path)


def check_files(spec_file: str, paths: Iterable[str], *, specs: Sequence[str] | None = None, workers: int = 1,
                ray: str | None = None, progress: Callable[[int, int], None] | None = None,
                exclude: Iterable[str] = (), **options: Any) -> Iterator[CheckRow]:
    """Check every recording ``paths`` name (``expand_paths``) against the specs (``specs``: names,
    ``["all"]``, or None for the file's only one): the rows in order, as they are ready.

    ``options`` are ``CheckJob``'s (``semantics``, ``end``, ``bindings``, ``rate``, ...), the same for
    every recording. ``workers``: processes on this machine; ``ray``: a Ray cluster's address, or
    ``"local"`` (then ``workers`` is the number of tasks in flight, default: its CPUs).
    ``progress(done, total)`` is called after each recording; ``exclude``: files that are not
    recordings whatever their names (the report being written). The spec file's own errors, and
    options that are wrong for every recording, raise ``StlError`` before any recording is read.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise input_error(f"--workers must be a positive number of processes, not {workers!r}", "--workers")
    names = spec_names(spec_file, specs)
    job = CheckJob(spec_file, "", **options)
    skip = {os.path.realpath(p) for p in exclude}
    files = [f for f in expand_paths(paths) if os.path.realpath(f) not in skip]
    if not files:
        raise input_error("no recordings: the paths name no .mcap or .csv file", ", ".join(paths) or "PATH")
    checker = _Checker(job, names)  # the options every recording shares (a bad --signal) fail here, once
    total = len(files)
    if ray is not None:
        stream = _on_ray(job, names, files, ray, workers)
    elif workers == 1 or total == 1:
        stream = (checker.rows(path) for path in files)
    else:
        stream = _in_processes(job, names, files, workers)
    for done, rows in enumerate(stream, 1):
        yield from rows
        if progress is not None:
            progress(done, total)


def _in_processes(job: CheckJob, names: tuple[str, ...], files: list[str], workers: int) -> Iterator[list[CheckRow]]:
    """The recordings' rows from ``workers`` processes, in order, with a bounded number in flight."""
    import concurrent.futures as cf
    import multiprocessing

    context = multiprocessing.get_context("spawn")  # a clean interpreter: no threads or state forked from ours
    with cf.ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker, initargs=(job, names)) as pool:
        yield from _ordered(lambda path: pool.submit(_rows_in_worker, path), lambda fut: fut.result(), files,
                            workers * IN_FLIGHT_PER_WORKER)


def _ordered(submit: Callable[[str], Any], result: Callable[[Any], list[CheckRow]], files: list[str],
             in_flight: int) -> Iterator[list[CheckRow]]:
    """``result`` of each submitted file in the files' order, keeping at most ``in_flight`` submitted."""
    pending: list[Any] = []
    queue = iter(files)
    for path in queue:
        pending.append(submit(path))
        if len(pending) >= in_flight:
            break
    while pending:
        rows = result(pending.pop(0))
        nxt = next(queue, None)
        if nxt is not None:
            pending.append(submit(nxt))
        yield rows


def _on_ray(job: CheckJob, names: tuple[str, ...], files: list[str], address: str,
            workers: int) -> Iterator[list[CheckRow]]:
    """The recordings' rows from Ray actors (one checker each, warm across its recordings), in order;
    the recordings are read where the actors run (a shared file system), handed out largest first
    so that the long ones start early, and their rows come back in the files' order."""
    try:
        import ray
    except ImportError:
        raise input_error("--ray needs Ray: pip install 'stlc[ray]' (or pip install -e '.[ray]' in a checkout)",
                          "--ray") from None
    ray.init(address=None if address in ("", "local") else address, ignore_reinit_error=True, log_to_driver=False,
             logging_level="ERROR")

    @ray.remote(num_cpus=1)
    class Worker:
        def __init__(self, job: CheckJob, names: tuple[str, ...]):
            self.checker = _Checker(job, names)

        def rows(self, path: str) -> list[CheckRow]:
            return self.checker.rows(path)

    n = workers if workers > 1 else max(1, int(ray.available_resources().get("CPU", 1)))
    actors = [Worker.remote(job, names) for _ in range(min(n, len(files)))]
    order = sorted(range(len(files)), key=lambda i: -_size(files[i]))  # largest first: the shards balance
    idle = list(actors)
    busy: dict[Any, tuple[int, Any]] = {}
    queue = iter(order)
    ready_rows: dict[int, list[CheckRow]] = {}
    following = 0
    try:
        while following < len(files):
            while idle:
                i = next(queue, None)
                if i is None:
                    break
                actor = idle.pop()
                busy[actor.rows.remote(os.path.abspath(files[i]))] = (i, actor)  # the same file on every node
            done, _ = ray.wait(list(busy), num_returns=1)
            for ref in done:
                i, actor = busy.pop(ref)
                ready_rows[i] = [replace(row, file=files[i]) for row in ray.get(ref)]  # the path as given
                idle.append(actor)
            while following in ready_rows:
                yield ready_rows.pop(following)
                following += 1
    finally:
        for ref in busy:
            ray.cancel(ref)


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0


def worst_exit(rows: Iterable[CheckRow]) -> int:
    """The exit code of a batch: 3 if stlc failed on a recording (a bug), 2 if a row is an error, else
    1 if one is violated, else 4 if one is inconclusive, else 0."""
    rows = list(rows)
    if any(row.error is not None and row.error.startswith(INTERNAL) for row in rows):
        return 3
    seen = {row.verdict for row in rows}
    for verdict, code in ((ERROR, 2), ("violated", 1), ("inconclusive", 4)):
        if verdict in seen:
            return code
    return 0


class ReportWriter:
    """Rows to a report file as they come: CSV (``.csv``) or JSON lines (``.jsonl``)."""

    SUFFIXES = (".csv", ".jsonl")

    def __init__(self, path: str, force: bool = False):
        suffix = Path(path).suffix.lower()
        if suffix not in self.SUFFIXES:
            raise input_error(f"a report is a .csv or .jsonl file, not '{suffix or path}'", "--report")
        if os.path.exists(path) and not force:
            raise input_error("exists; pass --force to overwrite it", path)
        self.path, self.jsonl = path, suffix == ".jsonl"
        self._file: Any = None  # opened at the first row: a directory being checked does not list it

    def _open(self) -> None:
        self._file = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - closed by close()
        if not self.jsonl:
            import csv

            self._csv = csv.writer(self._file)
            self._csv.writerow(COLUMNS + ("robustness",))

    def write(self, row: CheckRow) -> None:
        if self._file is None:
            self._open()
        if self.jsonl:
            import json

            self._file.write(json.dumps(row.to_json()) + "\n")
            return
        values = [getattr(row, c) for c in COLUMNS]
        values[COLUMNS.index("warnings")] = " | ".join(row.warnings)
        self._csv.writerow(["" if v is None else v for v in values] + ["" if row.robustness is None else row.robustness])

    def close(self) -> None:
        if self._file is None:
            self._open()
        self._file.close()
