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

from ..compile import compile as compile_spec
from ..compile.ends import verdict_of
from ..compile.stamps import StampedRobustness
from ..parse.analysis import unbounded_future
from ..parse.timing import horizon_seconds, resolve_durations

__all__ = ["StampedPrefix"]


class StampedPrefix:
    """``update(sample, stamp_ns) -> Verdict`` for the samples of one stream in signal order."""

    def __init__(self, spec: Any, normalize: bool = False):
        from . import Verdict

        self._verdict = Verdict
        self.spec = spec
        resolved = resolve_durations(spec, 1e-9)  # the predicates; the windows keep their bounds in seconds
        base = compile_spec(resolved, "standard", normalize=normalize, check_finite=False)
        self._open = StampedRobustness(base, "interval", open_unbounded=True)
        self.unbounded = unbounded_future(spec.formula)
        reach = horizon_seconds(spec.formula)
        #: How far past the first stamp the value at the first sample reads (None: not in seconds alone).
        self._reach_ns = None if reach is None or not math.isfinite(reach) else round(reach * 1e9)
        self._rows: list[list[float]] = []
        self._stamps: list[int] = []
        self._decided: int | None = None
        self._code = 0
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
        self._code = code
        names = {1: "satisfied", -1: "violated", 0: "undecided"}
        verdict = self._verdict(self.t, lower, upper, names[code], self._decided, ())
        if complete:
            self._final = verdict
        return verdict

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples kept and their stamps (ns from the first one): what the end of input checks."""
        return np.asarray(self._rows, dtype=np.float64), np.asarray(self._stamps, dtype=np.int64) - self._stamps[0]
