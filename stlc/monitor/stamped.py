"""A prefix monitor of one stream whose samples carry their own time stamps, even or not.

After each sample the interval is ``stlc.compile.stamps``' bounds of the robustness at the first
sample on the samples so far, with every window that runs past the last stamp open to samples
still to come (any number, none included, each within its operand's bounds) and unbounded future
operators open too: so each interval holds the answer whether the input ends there or goes on.
Once the last stamp is past the spec's horizon in seconds (a bounded spec), the value is final.
Each sample re-evaluates the samples kept (for a bounded spec, those within its horizon; for an
unbounded one, all of them), as the torch prefix monitor does for unbounded specs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..compile.arrays import ArrayRobustness
from ..compile.stamps import StampedRobustness
from ..parse.analysis import unbounded_future
from ..parse.timing import horizon_seconds, resolve_durations
from .verdicts import Verdict

__all__ = ["StampedPrefix", "StampedStream"]


class StampedPrefix:
    """``update(sample, stamp_ns) -> Verdict`` for the samples of one stream in signal order."""

    def __init__(self, spec: Any, normalize: bool = False):
        self._verdict = Verdict
        self.spec = spec
        resolved = resolve_durations(spec, 1e-9)  # the predicates; the windows keep their bounds in seconds
        base = ArrayRobustness(resolved, normalize=normalize, check_finite=False)
        self._open = StampedRobustness(base, "interval", open_unbounded=True)
        self.unbounded = unbounded_future(spec.formula)
        reach = horizon_seconds(spec.formula)
        #: How far past the first stamp the value at the first sample reads (None: not in seconds alone).
        self._reach_ns = None if reach is None or not math.isfinite(reach) else round(reach * 1e9)
        self._rows: list[list[float]] = []
        self._stamps: list[int] = []
        self._decided: int | None = None
        self._final: Any = None
        self.t = -1

    def update(self, sample: list[float], stamp_ns: int):
        """The next sample and its stamp (integer nanoseconds, increasing): the new interval."""
        self.t += 1
        if self._final is not None:
            return self._final._replace(t=self.t)
        self._rows.append(sample)
        self._stamps.append(stamp_ns)
        lower, upper = self._open.at(np.asarray(self._rows, dtype=np.float64),
                                     np.asarray(self._stamps, dtype=np.int64) - self._stamps[0], 0)
        complete = (not self.unbounded and self._reach_ns is not None
                    and self._stamps[-1] - self._stamps[0] >= self._reach_ns and self._open.complete(0))
        code = (1 if lower > 0 else -1) if complete else (1 if lower > 0 else -1 if upper < 0 else 0)
        if code and self._decided is None:
            self._decided = self.t
        names = {1: "satisfied", -1: "violated", 0: "undecided"}
        verdict = self._verdict(self.t, lower, upper, names[code], self._decided, ())
        if complete:
            self._final = verdict
        return verdict

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples kept and their stamps (ns from the first one): what the end of input checks."""
        return np.asarray(self._rows, dtype=np.float64), np.asarray(self._stamps, dtype=np.int64) - self._stamps[0]


class StampedStream:
    """Stream mode on a stream's own stamps: ``rho(i)`` of every sample i, each emitted once no window
    it reads can still change (the newest stamp is past them all), in order. The samples kept are
    those still pending and what their past windows read back (in seconds and in steps); each new
    sample re-evaluates them once something can be emitted: O(samples within the horizon) per sample.
    """

    def __init__(self, spec: Any, normalize: bool = False):
        from ..errors import input_error
        from ..parse.analysis import past_depth
        from ..parse.timing import past_seconds

        if unbounded_future(spec.formula):
            raise input_error(f"spec '{spec.name}' has a future operator without an upper bound: stream mode emits "
                              "rho(t) once every window it reads is complete; use prefix mode (--mode prefix)",
                              spec.filename)
        back_s = past_seconds(spec.formula)
        resolved = resolve_durations(spec, 1e-9)
        if math.isinf(past_depth(resolved.formula)) or (back_s is not None and math.isinf(back_s)):
            raise input_error(f"spec '{spec.name}' has a past operator without a bound: stream mode keeps only "
                              "what its windows read; use prefix mode (--mode prefix)", spec.filename)
        self.spec = spec
        self._eval = StampedRobustness(ArrayRobustness(resolved, normalize=normalize, check_finite=False),
                                       "interval")
        #: how far back the pending samples' windows read: seconds (every past window in seconds at most
        #: this) and samples (windows in steps: the past depth counted on the nanosecond grid bounds both)
        self._back_ns = round((back_s or 0.0) * 1e9)
        #: past windows in seconds whose reach depends on windows in steps: every sample is kept
        self._keep_all = back_s is None and any(n.interval.seconds is not None for n in _past_windows(resolved.formula))
        self._back_steps = sum(n.interval.hi or 0 for n in _past_step_windows(resolved.formula)) + \
            sum(1 for _ in _prevs(resolved.formula))
        self._rows: list[list[float]] = []
        self._stamps: list[int] = []
        self._base = 0  # the global index of the first sample kept
        self._pending = 0  # the next sample whose rho is to come
        self.t = -1

    def update(self, sample: list[float], stamp_ns: int) -> list[tuple[int, float]]:
        """The next sample and its stamp (ns): the ``(step, rho)`` pairs this sample completes."""
        self.t += 1
        self._rows.append(sample)
        self._stamps.append(stamp_ns)
        rows, stamps = np.asarray(self._rows, dtype=np.float64), np.asarray(self._stamps, dtype=np.int64)
        lower, _, complete = self._eval.evaluate(rows, stamps - stamps[0])
        out = []
        k = self._pending - self._base
        while k < len(self._rows) and complete[k]:
            out.append((self._pending, float(lower[k])))
            self._pending += 1
            k += 1
        self._drop()
        return out

    def _drop(self) -> None:
        """Forget the samples no pending value reads any more."""
        if self._pending == self._base or self._keep_all:
            return
        first = self._pending - self._base  # the first pending sample, in the kept list
        if first >= len(self._stamps):
            first = len(self._stamps) - 1  # every value is out: the last sample is the next one's past
        by_seconds = first
        while by_seconds > 0 and self._stamps[by_seconds - 1] >= self._stamps[first] - self._back_ns:
            by_seconds -= 1
        keep_from = min(max(0, first - self._back_steps), by_seconds)
        if keep_from > 0 and self._pending > 0:
            del self._rows[:keep_from], self._stamps[:keep_from]
            self._base += keep_from


def _past_windows(node):
    """The past windows of a resolved formula."""
    from ..parse import ast

    return [n for n in ast.walk(node) if isinstance(n, (ast.Historically, ast.Once, ast.Since))]


def _past_step_windows(node):
    """The past windows in steps (their upper bounds count how far back they read)."""
    return [n for n in _past_windows(node) if n.interval.seconds is None]


def _prevs(node):
    from ..parse import ast

    return [n for n in ast.walk(node) if isinstance(n, ast.Prev)]
