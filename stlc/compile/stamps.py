"""Intervals in seconds on a trace's own time stamps, uniform or not.

At sample i a window ``[a, b]`` in seconds covers the samples whose stamps lie in ``[t_i + a,
t_i + b]`` (past windows: ``[t_i - b, t_i - a]``): on irregular stamps a window may hold any number
of samples, none included (then it is its operator's identity, as an empty window at the ends of
a trace is). ``StampedRobustness`` evaluates a spec that way under the standard semantics: each
window is a range of sample indices, found by two pointers over the stamps (both ends only move
forward), and reduced by a monotone deque, so each operator costs O(T) whatever the window
lengths (``until``/``since`` in seconds: O(T * samples per window)). Windows in steps and ``next``/
``prev`` count samples, as on any trace.

The end of the trace follows the policies of ``stlc.compile.ends``, over real samples only:
``interval`` -- a window in seconds that runs past the last stamp may also hold any number of
unknown samples (none included), each within its operand's bounds over the declared ranges; a
window in steps past the last sample holds unknown samples for certain; unbounded operators read
to the last sample. ``truncate`` -- windows cut at the last sample. ``strict`` -- the value at a step
whose windows do not all fit is refused. On uniform stamps every window that fits gives the step
form's value (tested).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import trace_error
from ..nesting import deep
from ..parse import ast
from .anchored_jit import numba_allowed

__all__ = ["StampedRobustness"]

INF = math.inf


def _future_ranges(stamps: np.ndarray, a: int, b: int | None) -> tuple[np.ndarray, np.ndarray]:
    """For each sample i: the first and last index j >= i with ``stamps[j]`` in ``[stamps[i] + a,
    stamps[i] + b]`` (``b`` None: to the last sample); first > last when there is none."""
    n = stamps.shape[0]
    first = np.empty(n, np.int64)
    last = np.empty(n, np.int64)
    j = k = 0
    for i in range(n):
        if j < i:
            j = i
        while j < n and stamps[j] < stamps[i] + a:
            j += 1
        first[i] = j
        if b is None:
            last[i] = n - 1
            continue
        if k < j:
            k = j
        while k < n and stamps[k] <= stamps[i] + b:
            k += 1
        last[i] = k - 1
    return first, last


def _past_ranges(stamps: np.ndarray, a: int, b: int | None) -> tuple[np.ndarray, np.ndarray]:
    """For each sample i: the first and last index j <= i with ``stamps[j]`` in ``[stamps[i] - b,
    stamps[i] - a]`` (``b`` None: from the first sample)."""
    n = stamps.shape[0]
    first = np.empty(n, np.int64)
    last = np.empty(n, np.int64)
    j = 0
    k = 0
    for i in range(n):
        if b is None:
            first[i] = 0
        else:
            while j < n and stamps[j] < stamps[i] - b:
                j += 1
            first[i] = j
        while k < n and stamps[k] <= stamps[i] - a:
            k += 1
        last[i] = k - 1
    return first, last


def _range_min(values: np.ndarray, first: np.ndarray, last: np.ndarray, empty: float) -> np.ndarray:
    """``min(values[first[i] : last[i] + 1])`` for every i (``empty`` where the range is), where both
    ends never move back: a monotone deque, O(n)."""
    n = first.shape[0]
    out = np.empty(n)
    queue = np.empty(values.shape[0], np.int64)
    head = 0
    tail = 0
    pushed = 0  # the next index to enter the deque
    for i in range(n):
        lo, hi = first[i], last[i]
        if lo > hi:
            out[i] = empty
            continue
        if pushed < lo:
            pushed = lo
            head = tail = 0  # every queued index is before the window
        while pushed <= hi:
            v = values[pushed]
            while tail > head and values[queue[tail - 1]] >= v:
                tail -= 1
            queue[tail] = pushed
            tail += 1
            pushed += 1
        while queue[head] < lo:
            head += 1
        out[i] = values[queue[head]]
    return out


def _until(left: np.ndarray, right: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """``max over j in [first[i], last[i]] of min(right[j], min(left[i : j]))``; -inf where empty."""
    n = first.shape[0]
    out = np.empty(n)
    for i in range(n):
        best, run = -INF, INF
        for j in range(i, last[i] + 1):
            if j >= first[i]:
                term = right[j] if right[j] < run else run
                if term > best:
                    best = term
            if left[j] < run:
                run = left[j]
        out[i] = best
    return out


def _since(left: np.ndarray, right: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """``max over j in [first[i], last[i]] of min(right[j], min(left[j + 1 : i + 1]))``; -inf where empty."""
    n = first.shape[0]
    out = np.empty(n)
    for i in range(n):
        best, run = -INF, INF
        j = i
        while j >= first[i] and j >= 0:
            if j <= last[i]:
                term = right[j] if right[j] < run else run
                if term > best:
                    best = term
            if left[j] < run:
                run = left[j]
            j -= 1
        out[i] = best
    return out


_KERNELS: dict[str, Any] = {}


#: Traces of fewer samples run the kernels above as Python: importing numba (about a second) costs
#: more than their loops do there (``benchmarks/startup.py`` measures a check's start).
JIT_SAMPLES = 20_000


def _kernel(name: str, samples: int):
    """A kernel above for a trace of ``samples`` samples: compiled by numba where it is allowed
    (``STLC_JIT``) and the trace is long enough to pay for it, else the Python function."""
    if samples < JIT_SAMPLES:
        return globals()[f"_{name}"]
    if name not in _KERNELS:
        fn = globals()[f"_{name}"]
        numba = numba_allowed()
        _KERNELS[name] = numba.njit(cache=True, nogil=True)(fn) if numba is not None else fn
    return _KERNELS[name]


class StampedRobustness:
    """Bounds ``(lower, upper)`` of the standard robustness at every sample of one trace ``(T, n)``
    with stamps in integer nanoseconds, a spec whose intervals in seconds read the stamps as they
    are (module docstring). ``at(x, stamps, t)`` is the pair at step t; ``complete(t)`` after it
    says whether every window the value read fits the trace."""

    def __init__(self, robustness: Any, end: str = "interval", open_unbounded: bool = False):
        """``robustness``: the spec's standard ``ArrayRobustness`` or ``Robustness`` (its predicates,
        ranges and scales: ``SpecPredicates``).
        ``open_unbounded``: an unbounded future operator may also read samples still to come (a
        monitor's bounds before the end of its input: they hold the answer whether the input ends
        there or goes on)."""
        if robustness.semantics.name != "standard":
            raise ValueError("time stamps that are not uniformly spaced are read as they are under the standard "
                             f"semantics; {robustness.semantics.name} needs a uniform trace (resample it with --rate HZ)")
        self.base = robustness
        self.spec = robustness.spec
        self.semantics = robustness.semantics
        self.unbounded = robustness.unbounded
        self.signal_index = robustness.signal_index
        self.horizon = robustness.horizon  # in steps of the nanosecond grid the spec was resolved on
        self.end = end
        self.open_unbounded = open_unbounded
        self._ranges: dict[int, tuple[float, float]] = {}

    def at(self, x: np.ndarray, stamps: np.ndarray, t: int = 0) -> tuple[float, float]:
        lower, upper, _ = self.evaluate(x, stamps)
        return float(lower[t]), float(upper[t])

    def evaluate(self, x: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lower and upper bounds at every sample of ``x`` ``(T, n)`` with ``stamps`` (ns), and where
        every window they read fits the trace."""
        self._x = np.ascontiguousarray(np.asarray(x, dtype=np.float64).T)  # (n, T)
        self._stamps = np.asarray(stamps, dtype=np.int64)
        self._n = x.shape[0]
        memo: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._windows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        lower, upper, complete = self._run(memo)
        self._complete = complete
        self._memo = memo
        return lower, upper, complete

    def node_bounds(self) -> dict[int, np.ndarray]:
        """After ``at``: every sub-formula's ``(2, T)`` bounds by ``id(node)`` (what ``explain`` walks)."""
        return {k: np.stack([v[0], v[1]]) for k, v in self._memo.items()}

    def window(self, node: ast.Node, step: int) -> tuple[int, int]:
        """After ``at``: the first and last sample of ``node``'s window at ``step`` (first > last: none)."""
        first, last, _ = self._index_ranges(node)
        return int(first[step]), int(last[step])

    def complete(self, t: int) -> bool:
        return bool(self._complete[t])

    @deep
    def _run(self, memo):
        return self._node(self.spec.formula, memo)

    # -- what an unknown sample's operand can be
    def _range(self, node: ast.Node) -> tuple[float, float]:
        """Bounds of ``node`` at an unknown sample: its predicates' bounds over the ranges, through
        negations; a window may be empty (its identity), so temporal operators add it."""
        key = id(node)
        if key in self._ranges:
            return self._ranges[key]
        if isinstance(node, ast.Ref):
            out = self._range(node.body)
        elif isinstance(node, ast.Predicate):
            out = self.base.scaled_range(node)
        elif isinstance(node, ast.BoolConst):
            out = (INF, INF) if node.value else (-INF, -INF)
        elif isinstance(node, ast.Not):
            lo, hi = self._range(node.operand)
            out = (-hi, -lo)
        else:
            kids = [c for c in ast.children(node) if ast.is_formula(c)]
            parts = [self._range(c) for c in kids]
            if isinstance(node, ast.Implies):
                parts[0] = (-parts[0][1], -parts[0][0])
            if isinstance(node, ast.Iff):
                parts += [(-hi, -lo) for lo, hi in parts]
            lo, hi = min(p[0] for p in parts), max(p[1] for p in parts)
            # a window that starts after its own sample may hold none (its identity); one from 0 holds it
            empty = isinstance(node, (ast.Prev, ast.Next)) or (
                getattr(node, "interval", None) is not None and _starts_later(node.interval))
            if empty and isinstance(node, (ast.Always, ast.Historically, ast.Prev, ast.Next)):
                hi = INF
            if empty and isinstance(node, (ast.Eventually, ast.Once, ast.Until, ast.Since)):
                lo = -INF
            out = (lo, hi)
        self._ranges[key] = out
        return out

    # -- the nodes: (lower, upper, complete) arrays over the T samples
    def _node(self, node: ast.Node, memo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = id(node)
        if key not in memo:
            memo[key] = self._eval(node, memo)
        return memo[key]

    def _eval(self, node: ast.Node, memo):
        f = lambda n: self._node(n, memo)  # noqa: E731
        n = self._n
        every = np.ones(n, dtype=bool)
        if isinstance(node, ast.Ref):
            return f(node.body)
        if isinstance(node, ast.Predicate):
            with np.errstate(all="ignore"):  # 0 / 0 is NaN, reported below
                v = np.array(self.base.predicate_array(node, self._x), dtype=np.float64)
            bad = np.flatnonzero(np.isnan(v))
            if bad.size:
                raise trace_error(f"{self.base._where(node)} is undefined at sample {int(bad[0])} (sqrt or log of a "
                                  "negative number, 0 / 0, a negative base to a fractional power, ...)")
            return v, v, every
        if isinstance(node, ast.BoolConst):
            v = np.full(n, INF if node.value else -INF)
            return v, v, every
        if isinstance(node, ast.Not):
            lo, hi, ok = f(node.operand)
            return -hi, -lo, ok
        if isinstance(node, (ast.And, ast.Or, ast.Implies, ast.Iff)):
            if isinstance(node, ast.Iff):
                a, b = f(node.left), f(node.right)
                na, nb = (-a[1], -a[0], a[2]), (-b[1], -b[0], b[2])
                return _conj([_disj([na, b]), _disj([nb, a])])
            if isinstance(node, ast.Implies):
                a = f(node.left)
                return _disj([(-a[1], -a[0], a[2]), f(node.right)])
            parts = [f(o) for o in node.operands]
            return _conj(parts) if isinstance(node, ast.And) else _disj(parts)
        if isinstance(node, ast.Next):
            lo, hi, ok = f(node.operand)
            tail = (INF, INF) if self.end == "truncate" else self._range(node.operand)
            return (np.append(lo[1:], tail[0]), np.append(hi[1:], tail[1]),
                    np.append(ok[1:], self.end == "truncate"))
        if isinstance(node, ast.Prev):
            lo, hi, ok = f(node.operand)
            return np.insert(lo[:-1], 0, INF), np.insert(hi[:-1], 0, INF), np.insert(ok[:-1], 0, True)
        if isinstance(node, (ast.Always, ast.Eventually, ast.Historically, ast.Once)):
            return self._window(node, f(node.operand))
        if isinstance(node, (ast.Until, ast.Since)):
            return self._until_since(node, f(node.left), f(node.right))
        raise TypeError(f"not a resolved formula node: {type(node).__name__}")

    def _index_ranges(self, node: ast.Node) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sample range each step's window covers, and where a future window runs past the last
        sample (``open``): by stamps for an interval in seconds, by counting otherwise (once per node)."""
        if id(node) not in self._windows:
            self._windows[id(node)] = self._ranges_of(node)
        return self._windows[id(node)]

    def _ranges_of(self, node: ast.Node) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, iv = self._n, node.interval
        future = isinstance(node, (ast.Always, ast.Eventually, ast.Until))
        steps = np.arange(n)
        if iv.seconds is not None:  # written in seconds (resolved or not, the bounds in seconds are kept)
            lo_s, hi_s = iv.seconds
            a = int(round(lo_s * 1e9))
            b = None if hi_s is None else int(round(hi_s * 1e9))
            first, last = _kernel("future_ranges" if future else "past_ranges", n)(self._stamps, a, b)
            if future:
                reach = np.full(n, self.open_unbounded) if b is None else self._stamps + b > self._stamps[-1]
                return first, last, reach
            return first, last, np.zeros(n, dtype=bool)
        a, b = iv.lo, iv.hi
        if future:
            first = steps + a
            last = np.full(n, n - 1) if b is None else np.minimum(steps + b, n - 1)
            reach = np.full(n, self.open_unbounded) if b is None else steps + b > n - 1
            return first, last, reach
        first = np.zeros(n, np.int64) if b is None else np.maximum(steps - b, 0)
        return first, steps - a, np.zeros(n, dtype=bool)

    def _window(self, node: ast.Node, child) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        conj = isinstance(node, (ast.Always, ast.Historically))
        first, last, reach = self._index_ranges(node)
        lo, hi, ok = child
        if conj:
            lower, upper = _kernel("range_min", self._n)(lo, first, last, INF), _kernel("range_min", self._n)(hi, first, last, INF)
        else:
            lower = -_kernel("range_min", self._n)(-lo, first, last, INF)
            upper = -_kernel("range_min", self._n)(-hi, first, last, INF)
        # the operand's completeness over the window (strict reads only complete values)
        fine = _kernel("range_min", self._n)(ok.astype(np.float64), first, last, 1.0) > 0
        if self.end == "interval" and reach.any():
            c_lo, c_hi = self._range(node.operand)
            # samples past the end certainly exist for a window in steps; in seconds, or for an unbounded one
            # (the input may end there), maybe none
            counted = node.interval.seconds is None and node.interval.hi is not None
            if conj:
                lower = np.where(reach, np.minimum(lower, c_lo), lower)
                if counted:
                    upper = np.where(reach, np.minimum(upper, c_hi), upper)
            else:
                upper = np.where(reach, np.maximum(upper, c_hi), upper)
                if counted:
                    lower = np.where(reach, np.maximum(lower, c_lo), lower)
        return lower, upper, fine & ~reach

    def _until_since(self, node: ast.Node, left, right) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        first, last, reach = self._index_ranges(node)
        kernel = _kernel("until" if isinstance(node, ast.Until) else "since", self._n)
        lower, upper = kernel(left[0], right[0], first, last), kernel(left[1], right[1], first, last)
        if self.end == "interval" and reach.any():
            # a term whose right side is an unknown sample: at most the right side's bound there
            upper = np.where(reach, np.maximum(upper, self._range(node.right)[1]), upper)
        # what the value reads: until, both sides from its own sample to the window's end; since, from the
        # window's start to its own sample
        steps = np.arange(self._n)
        if isinstance(node, ast.Until):
            span_first, span_last = np.minimum(first, steps), last
        else:
            span_first, span_last = np.minimum(first, steps), steps
        fine = (_kernel("range_min", self._n)((left[2] & right[2]).astype(np.float64), span_first, span_last, 1.0) > 0)
        return lower, upper, fine & ~reach


def _starts_later(interval: ast.Interval) -> bool:
    """Whether a window starts after the sample it is at (then it may hold no sample)."""
    return (interval.seconds[0] > 0) if interval.seconds is not None else interval.lo > 0


def _conj(parts):
    return (np.minimum.reduce([p[0] for p in parts]), np.minimum.reduce([p[1] for p in parts]),
            np.logical_and.reduce([p[2] for p in parts]))


def _disj(parts):
    return (np.maximum.reduce([p[0] for p in parts]), np.maximum.reduce([p[1] for p in parts]),
            np.logical_and.reduce([p[2] for p in parts]))
