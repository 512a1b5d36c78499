"""The standard (max/min) robustness in numpy alone: what ``stlc check`` evaluates.

``ArrayRobustness`` computes the robustness signal of every sub-formula of a checked spec over a
recorded trace ``(T, n)`` (or traces ``(batch, T, n)``) with numpy kernels only, so that a check
under the standard semantics never imports torch (whose import alone is most of a short check's
time). It gives the values of ``stlc.compile.Robustness`` (min and max are exact: the same
numbers, whatever the algorithm; predicates are the same arithmetic, and the transcendental
built-ins numpy's own) and of ``EndRobustness`` under each end policy (``stlc.compile.ends``):

``strict``  each node's signal is ``(T - horizon(node),)``: only whole windows;
``interval`` the trace is followed by unknown samples, where each predicate lies within its bounds
            over the declared ranges, and the bounds flow through the formula (negation swaps them);
``truncate`` windows cut at the last sample, an empty window its operator's identity.

Values flow as arrays ``(k, ..., L)``: ``k = 1`` (one value) under ``strict``, ``k = 2`` (lower,
upper) under the others. Every window kernel costs O(L log w) or less, whatever its length.
The kernels at the top are shared with the fused kernels (``fused.py``) and, for the generic
ones, with the torch kernels (``windows.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import Diagnostic, StlError, trace_error
from ..nesting import deep
from ..parse import ast
from ..parse.analysis import horizon, past_depth, past_lag, signals_used, unbounded_future, value_range
from ..parse.format import format_node
from .expression import ARRAY_FUNCTIONS

__all__ = ["ArrayRobustness", "STANDARD", "SpecPredicates", "array_expression", "sliding_min", "sliding_max",
           "until_standard", "since_standard", "past_standard"]

INF = math.inf

#: Windows up to this length use ``unfold`` / ``sliding_window_view`` directly.
SMALL_WINDOW = 8
#: Min/max windows up to this length use doubling (ceil(log2 w) elementwise passes, the fastest
#: here); longer ones the van Herk block scan (a constant number of passes, whatever ``w``).
DOUBLING_WINDOW = 4096
#: ``until`` over windows up to this length uses a running minimum (O(T w), few passes).
DIRECT_UNTIL_WINDOW = 32


# ----------------------------------------------------------------------------- generic window code
def doubling_windows(x, w: int, op):
    """Sparse-table windows: after the loop ``m[i]`` reduces ``x[i : i + k]``, ``k`` the largest
    power of two not above ``w``; two overlapping such windows cover ``x[i : i + w]``. Slicing and
    ``op`` only, so the same code serves torch tensors (``op`` = ``torch.minimum``) and numpy arrays."""
    n_out = x.shape[-1] - w + 1
    m, k = x, 1
    while 2 * k <= w:
        m = op(m[..., :-k], m[..., k:])
        k *= 2
    return op(m[..., :n_out], m[..., w - k : w - k + n_out])


def until_running_min(left, right, w: int, maximum, minimum):
    """``until`` over ``[0, w]``, ``w >= 1``, by a running minimum of ``left``: 2w + 1 elementwise
    passes. ``maximum``/``minimum`` are torch's or numpy's, so tensors and arrays share the code."""
    n_out = left.shape[-1] - w
    best = right[..., :n_out]
    reach = left[..., :n_out]
    for k in range(1, w + 1):
        best = maximum(best, minimum(right[..., k : k + n_out], reach))
        if k < w:
            reach = minimum(reach, left[..., k : k + n_out])
    return best


def past_window_bounds(lo: int, hi: int | None, length: int) -> tuple[int | None, int | None]:
    """A past window ``[lo, hi]`` cut to a signal of ``length`` samples: at sample t only t
    samples lie behind, so a longer window is the same window cut (and costs the trace, not the
    bound). ``(None, None)`` when even ``lo`` reaches before the start at every sample."""
    if lo > length - 1:
        return None, None
    return lo, (None if hi is None else min(hi, length - 1))


# ----------------------------------------------------------------------------- numpy kernels
def _blocks(x: np.ndarray, w: int, fill: float) -> np.ndarray:
    """``x`` padded with ``fill`` to whole blocks of ``w`` and viewed as ``(..., nb, w)``."""
    length = x.shape[-1]
    nb = max(1, math.ceil(length / w))
    pad = nb * w - length
    if pad:
        x = np.concatenate([x, np.full((*x.shape[:-1], pad), fill)], axis=-1)
    return x.reshape(*x.shape[:-1], nb, w)


def _van_herk(x: np.ndarray, w: int, op, fill: float) -> np.ndarray:
    n_out = x.shape[-1] - w + 1
    b = _blocks(x, w, fill)
    flat = (*x.shape[:-1], b.shape[-2] * w)
    pre = op.accumulate(b, axis=-1).reshape(flat)
    suf = op.accumulate(b[..., ::-1], axis=-1)[..., ::-1].reshape(flat)
    return op(suf[..., :n_out], pre[..., w - 1 : w - 1 + n_out])


def sliding_min(x: np.ndarray, w: int) -> np.ndarray:
    """``min(x[..., t : t + w])`` for every full window (the torch kernel's algorithm)."""
    if w == 1:
        return x
    return doubling_windows(x, w, np.minimum) if w <= DOUBLING_WINDOW else _van_herk(x, w, np.minimum, INF)


def sliding_max(x: np.ndarray, w: int) -> np.ndarray:
    """``max(x[..., t : t + w])`` for every full window."""
    if w == 1:
        return x
    return doubling_windows(x, w, np.maximum) if w <= DOUBLING_WINDOW else _van_herk(x, w, np.maximum, -INF)


def shift_right(x: np.ndarray, k: int, fill: float) -> np.ndarray:
    """``x`` delayed by ``k`` samples, the first ``k`` filled with ``fill``; same length."""
    if k == 0:
        return x
    length = x.shape[-1]
    head = np.full((*x.shape[:-1], min(k, length)), fill)
    return np.concatenate([head, x[..., : max(length - k, 0)]], axis=-1)


def _suffix_clamp_lower(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Position ``p`` holds the clamp ``f_p(v) = min(max(v, lo_p), hi_p)`` (``lo_p <= hi_p``); the
    result at ``p`` is the lower bound of ``f_p o ... o f_{n-1}`` (its value at ``v = -inf``), by a
    doubling scan: ``ceil(log2 n)`` vectorized steps."""
    n = lo.shape[-1]
    k = 1
    while k < n:
        l1, h1 = lo[..., :-k], hi[..., :-k]
        new_lo = np.minimum(np.maximum(lo[..., k:], l1), h1)
        new_hi = np.minimum(np.maximum(hi[..., k:], l1), h1)
        lo = np.concatenate([new_lo, lo[..., n - k:]], axis=-1)
        hi = np.concatenate([new_hi, hi[..., n - k:]], axis=-1)
        k *= 2
    return lo


def _until_window(left: np.ndarray, right: np.ndarray, w: int) -> np.ndarray:
    """``max over t' in [t, t + w] of min(right[t'], min(left[t .. t' - 1]))`` for t in [0, L - w):
    a running minimum for short windows, else O(L log w) by blocks of ``w + 1`` samples: the part of
    the window in the block of t is a suffix composition of clamps, the part in the next block a
    prefix maximum of ``min(right, exclusive prefix min of left)``."""
    if w == 0:
        return right
    if w <= DIRECT_UNTIL_WINDOW:
        return until_running_min(left, right, w, np.maximum, np.minimum)
    n_out = left.shape[-1] - w
    size = w + 1
    lb, rb = _blocks(left, size, INF), _blocks(right, size, -INF)
    flat = (*left.shape[:-1], lb.shape[-2] * size)
    inner = _suffix_clamp_lower(rb, np.maximum(rb, lb)).reshape(flat)
    suffix_min = np.minimum.accumulate(lb[..., ::-1], axis=-1)[..., ::-1].reshape(flat)
    exclusive = np.concatenate([np.full((*lb.shape[:-1], 1), INF), np.minimum.accumulate(lb[..., :-1], axis=-1)], -1)
    reach = np.maximum.accumulate(np.minimum(rb, exclusive), axis=-1).reshape(flat)
    head = inner[..., :n_out]
    later = np.minimum(suffix_min[..., :n_out], reach[..., w : w + n_out])
    return np.where(np.arange(n_out) % size == 0, head, np.maximum(head, later))


def until_standard(left: np.ndarray, right: np.ndarray, a: int, b: int) -> np.ndarray:
    """Max-min ``until[a, b]``: ``(..., L - b)``."""
    n_out = left.shape[-1] - b
    rho = _until_window(left[..., a:], right[..., a:], b - a)
    if a == 0:
        return rho
    return np.minimum(sliding_min(left, a)[..., :n_out], rho)


def until_unbounded(left: np.ndarray, right: np.ndarray, a: int) -> np.ndarray:
    """Max-min ``until[a, inf)`` to the end of a finite signal: ``(..., L - a)``; the term of t
    from t + a on is a suffix composition of the clamps ``v -> max(right, min(left, v))``."""
    n_out = left.shape[-1] - a
    rho = _suffix_clamp_lower(right[..., a:], np.maximum(right[..., a:], left[..., a:]))
    if a == 0:
        return rho
    return np.minimum(sliding_min(left, a)[..., :n_out], rho)


def since_standard(left: np.ndarray, right: np.ndarray, lo: int, hi: int | None) -> np.ndarray:
    """Max-min ``since[lo, hi]`` (``hi`` None: from the start): ``until`` on reversed time, the
    samples before 0 never counting; same length as its operands."""
    length = left.shape[-1]
    if lo > length - 1:
        return np.full(left.shape, -INF)
    hi = length - 1 if hi is None else min(hi, length - 1)
    pad = (*left.shape[:-1], hi)
    lp = np.concatenate([np.full(pad, INF), left], axis=-1)[..., ::-1]
    rp = np.concatenate([np.full(pad, -INF), right], axis=-1)[..., ::-1]
    return until_standard(lp, rp, lo, hi)[..., ::-1]


def past_standard(x: np.ndarray, lo: int, hi: int | None, conj: bool) -> np.ndarray:
    """``historically``/``once`` over ``[lo, hi]`` (``hi`` None: from the start)."""
    length = x.shape[-1]
    lo_, hi_ = past_window_bounds(lo, hi, length)
    top = INF if conj else -INF
    if lo_ is None:
        return np.full(x.shape, top)
    op = np.minimum if conj else np.maximum
    if hi_ is None:
        return shift_right(op.accumulate(x, axis=-1), lo_, top)
    padded = np.concatenate([np.full((*x.shape[:-1], hi_), top), x], axis=-1)
    window = sliding_min if conj else sliding_max
    return window(padded, hi_ - lo_ + 1)[..., :length]


# ----------------------------------------------------------------------------- expressions
_ARITHMETIC = {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "^": np.power}


def array_expression(node: ast.Node, signal: Callable[[str], np.ndarray]) -> Any:
    """A resolved arithmetic expression on numpy arrays (``signal(name)`` gives a leaf); a number
    where it reads no signal. Call under ``np.errstate(all="ignore")``: 0 / 0 is NaN, as in torch."""
    if isinstance(node, (ast.Number, ast.Constant)):
        return np.float64(node.value)
    if isinstance(node, ast.Signal):
        return signal(node.name)
    if isinstance(node, ast.Ref):
        return array_expression(node.body, signal)
    if isinstance(node, ast.Neg):
        return np.negative(array_expression(node.operand, signal))
    if isinstance(node, ast.BinOp):
        op = _ARITHMETIC.get(node.op, np.power)
        return op(array_expression(node.left, signal), array_expression(node.right, signal))
    if isinstance(node, ast.Builtin):
        args = [array_expression(a, signal) for a in node.args]
        fn = ARRAY_FUNCTIONS[node.func]
        if node.func in ("min", "max"):
            out = args[0]
            for a in args[1:]:
                out = fn(out, a)
            return out
        return fn(*args)
    raise TypeError(f"not a resolved arithmetic expression node: {type(node).__name__}")


# ----------------------------------------------------------------------------- what both evaluators share
class SpecPredicates:
    """A spec's predicates, channels and ranges, as both evaluators (this one and the torch
    ``Robustness``) read them: ``_read_spec`` sets the attributes."""

    def _read_spec(self, spec: Any) -> None:
        self.spec = spec
        self.horizon = horizon(spec.formula)
        #: Whether a future operator reaches to the end of the trace (``always p``): then the value at
        #: t reads every later sample, and ``horizon`` is only the least number it needs.
        self.unbounded = unbounded_future(spec.formula)
        self.past_depth = past_depth(spec.formula)
        self.signal_names: tuple[str, ...] = tuple(s.name for s in spec.signals)
        self.used: tuple[str, ...] = signals_used(spec.formula)
        self.signal_index = {s.name: s.index for s in spec.signals}
        self._ranges = {s.name: (s.lower, s.upper) for s in spec.signals if s.bounded}
        self.warnings: list[str] = []
        self.predicate_scale: dict[int, float] = {}

    def predicates(self) -> list[ast.Predicate]:
        """The spec's predicates, each once (shared definitions are one node)."""
        seen: dict[int, ast.Predicate] = {}
        for n in ast.walk(self.spec.formula):
            if isinstance(n, ast.Predicate):
                seen.setdefault(id(n), n)
        return list(seen.values())

    def _where(self, node: ast.Node) -> str:
        span = node.span
        place = f"{span.file}:{span.line}:{span.column}: " if span is not None else ""
        return f"{place}predicate '{format_node(node)}'"

    def predicate_range(self, p: ast.Predicate) -> tuple[float, float]:
        """The predicate's value range over the declared signal ranges (before normalisation)."""
        lo_l, hi_l = value_range(p.left, self._ranges)
        lo_r, hi_r = value_range(p.right, self._ranges)
        if p.op in (">=", ">"):
            return lo_l - hi_r, hi_l - lo_r
        return lo_r - hi_l, hi_r - lo_l

    def scaled_range(self, p: ast.Predicate) -> tuple[float, float]:
        """``predicate_range`` after normalisation (what the predicate's values lie in)."""
        lo, hi = self.predicate_range(p)
        scale = self.predicate_scale.get(id(p))
        return (lo / scale, hi / scale) if scale is not None else (lo, hi)

    def _normalise(self) -> None:
        for p in self.predicates():
            lo, hi = self.predicate_range(p)
            if not (math.isfinite(lo) and math.isfinite(hi)):
                unbounded = [s for s in signals_used(p) if s not in self._ranges]
                why = (f"signal '{unbounded[0]}' has no declared range" if unbounded
                       else "its value is unbounded over the declared ranges")
                raise StlError(Diagnostic(
                    "normalise", f"cannot normalise predicate '{format_node(p)}': {why}",
                    p.span.file if p.span else self.spec.filename, p.span.line if p.span else 1,
                    p.span.column if p.span else 1))
            scale = max(abs(lo), abs(hi))
            if scale > 0:
                self.predicate_scale[id(p)] = scale

    def predicate_array(self, node: ast.Predicate, channels: np.ndarray) -> np.ndarray:
        """The predicate's values at every sample of ``channels`` ``(n, ..., T)``, by numpy (a
        read-only broadcast view; call under ``np.errstate(all="ignore")``)."""
        index = self.signal_index
        left = array_expression(node.left, lambda name: channels[index[name]])
        right = array_expression(node.right, lambda name: channels[index[name]])
        value = np.subtract(left, right) if node.op in (">=", ">") else np.subtract(right, left)
        scale = self.predicate_scale.get(id(node))
        if scale is not None:
            value = value / scale
        return np.broadcast_to(value, channels.shape[1:])

    def undefined_text(self, p: ast.Predicate, sample: int) -> str:
        return (f"{self._where(p)} is undefined at sample {sample} (sqrt or log of a negative number, 0 / 0, a "
                "negative base to a fractional power, ...)")


class _Standard:
    """The standard semantics' name and constants, as the torch ``Semantics`` objects give them."""

    name = "standard"
    top = INF
    bottom = -INF

    def describe(self) -> str:
        return self.name


STANDARD = _Standard()

#: The operators that read later samples.
FUTURE_OPERATORS = (ast.Always, ast.Eventually, ast.Until, ast.Next)


def future_operands(node: ast.Node) -> tuple[ast.Node, ...]:
    """A future operator's operands: ``(left, right)`` of ``until``, else ``(operand,)``."""
    return (node.left, node.right) if isinstance(node, ast.Until) else (node.operand,)


# ----------------------------------------------------------------------------- the evaluator
class ArrayRobustness(SpecPredicates):
    """The standard robustness of one checked spec under one end policy, in numpy.

    ``at(x, t)``: a float (``strict``), or ``(lower, upper)``; ``signal(x)``: every step's value
    (``strict``: ``(T - horizon,)``), or ``(2, T')`` bounds; ``node_signals`` / ``node_bounds``:
    every sub-formula's, for ``explain``. ``x`` is one trace ``(T, n)`` in the spec's signal order
    (or ``(batch, T, n)``: then results gain a batch axis after the bounds one).
    """

    def __init__(self, spec: Any, end: str = "strict", *, normalize: bool = False, check_finite: bool = True):
        if end not in ("strict", "interval", "truncate"):
            raise ValueError(f"unknown end policy {end!r}; choose 'interval', 'truncate' or 'strict'")
        self._read_spec(spec)
        self.semantics = STANDARD
        self.end = end
        self.check_finite = check_finite
        if normalize:
            self._normalise()
        #: Unknown samples after the last one (``ends.EndRobustness.pad``): enough for every window to
        #: read only unknown ones at the end, so that the bounds exist at every real step.
        self.pad = 0 if end == "strict" else self.horizon + 1 + past_lag(spec.formula)
        self._known = 0

    # -- inputs
    def _as_array(self, trace: Any) -> np.ndarray:
        """``trace`` as float64 ``(batch, T, n)``, checked: the channel count, finite used signals."""
        x = np.asarray(trace, dtype=np.float64)
        if x.ndim not in (2, 3):
            raise trace_error(f"a trace has shape (batch, time, n) or (time, n), got {x.shape}")
        if x.shape[-1] != len(self.signal_names):
            raise trace_error(f"the trace has {x.shape[-1]} channels but the spec declares "
                              f"{len(self.signal_names)} signals ({', '.join(self.signal_names)})")
        x = x.reshape(-1, *x.shape[-2:])
        if self.check_finite and self.used:
            part = x[..., [self.signal_index[s] for s in self.used]]
            with np.errstate(all="ignore"):
                finite = math.isfinite(part.sum()) or bool(np.isfinite(part).all())
            if not finite:
                b, t, c = (int(v) for v in np.argwhere(~np.isfinite(part))[0])
                raise trace_error(f"signal '{self.used[c]}' is {part[b, t, c]} at sample {t}"
                                  + (f" of trace {b}" if x.shape[0] > 1 else ""))
        return x

    def _need(self, samples: int, needed: int, what: str) -> None:
        if samples < needed:
            raise trace_error(f"{what} needs at least {needed} samples (horizon {self.horizon}), "
                              f"the trace has {samples}")

    # -- public evaluation
    def signal(self, trace: Any) -> np.ndarray:
        """Every step's value: ``strict``, ``(T - horizon,)`` (batched: ``(batch, T - horizon)``);
        else ``(2, T')`` bounds of steps 0 .. T' - 1 >= T - 1 (batched: ``(2, batch, T')``)."""
        x = self._as_array(trace)
        if self.end == "strict":
            self._need(x.shape[1], self.horizon + 1, "the robustness signal")
        out, _ = self._run(x)
        out = out[0] if self.end == "strict" else out
        return out[..., 0, :] if np.ndim(trace) == 2 else out

    def at(self, trace: Any, t: int = 0) -> Any:
        """The value at step ``t`` (``strict``: a float; else ``(lower, upper)``)."""
        x = self._as_array(trace)
        if not 0 <= t:
            raise trace_error(f"time {t} is negative")
        if self.end == "strict":
            self._need(x.shape[1], t + self.horizon + 1, f"the robustness at time {t}")
        elif t >= x.shape[1]:
            raise trace_error(f"step {t} is not a step of the trace, which has {x.shape[1]} samples")
        out, _ = self._run(x)
        value = out[..., t]  # (k, batch)
        if np.ndim(trace) == 2:
            value = value[:, 0]
            return float(value[0]) if self.end == "strict" else (float(value[0]), float(value[1]))
        return value[0] if self.end == "strict" else value

    def node_signals(self, trace: Any) -> tuple[dict[int, np.ndarray], np.ndarray]:
        """Every sub-formula's signal of one trace by ``id(node)`` (``strict``), and the trace
        ``(T, n)``: what ``explain`` walks."""
        x = self._as_array(trace)[:1]
        if self.end == "strict":
            self._need(x.shape[1], self.horizon + 1, "the robustness signal")
        _, memo = self._run(x)
        return {k: v[0, 0] for k, v in memo.items()}, x[0]

    def node_bounds(self, trace: Any) -> tuple[dict[int, np.ndarray], np.ndarray]:
        """``node_signals`` for bounds: every sub-formula's ``(2, T')``."""
        x = self._as_array(trace)[:1]
        _, memo = self._run(x)
        return {k: v[:, 0] for k, v in memo.items()}, x[0]

    def _run(self, x: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """The root's values ``(k, batch, L)`` and every node's, checked for undefined predicates."""
        self._known = x.shape[1]
        channels = np.ascontiguousarray(x.transpose(2, 0, 1))  # (n, batch, T): each signal contiguous in time
        memo: dict[int, np.ndarray] = {}
        self._undefined: tuple[int, ast.Predicate] | None = None
        with np.errstate(all="ignore"):
            out = self._evaluate(channels, memo)
        if self.end == "strict":
            if self._undefined is not None and np.isnan(out).any():
                t = int(np.argwhere(np.isnan(out[0]))[0][-1])
                raise trace_error(f"the robustness at time {t}" + (" of a trace" if x.shape[0] > 1 else "")
                                  + f" is undefined (NaN): {self.undefined_text(self._undefined[1], self._undefined[0])}")
        elif self._undefined is not None:
            raise trace_error(f"sample {self._undefined[0]}: the robustness is undefined (NaN): "
                              f"{self.undefined_text(self._undefined[1], self._undefined[0])}")
        return out, memo

    @deep
    def _evaluate(self, channels: np.ndarray, memo: dict[int, np.ndarray]) -> np.ndarray:
        return self._node(self.spec.formula, channels, memo)

    # -- nodes: (k, batch, L) arrays
    def _node(self, node: ast.Node, x: np.ndarray, memo: dict[int, np.ndarray]) -> np.ndarray:
        key = id(node)
        if key not in memo:
            memo[key] = self._values(node, x, memo)
        return memo[key]

    def _predicate(self, node: ast.Predicate, x: np.ndarray) -> np.ndarray:
        value = self.predicate_array(node, x)
        nan = np.isnan(value)
        if nan.any():
            t = int(np.argwhere(nan)[:, -1].min())
            if self._undefined is None or t < self._undefined[0]:
                self._undefined = (t, node)
        if self.end == "strict":
            return value[None]
        lo, hi = self.scaled_range(node)
        tail = (*value.shape[:-1], self.pad)
        return np.stack([np.concatenate([value, np.full(tail, lo)], -1), np.concatenate([value, np.full(tail, hi)], -1)])

    def _full(self, value: float, x: np.ndarray) -> np.ndarray:
        k = 1 if self.end == "strict" else 2
        return np.full((k, *x.shape[1:-1], x.shape[-1] + self.pad), value)

    def _values(self, node: ast.Node, x: np.ndarray, memo) -> np.ndarray:
        f = lambda n: self._node(n, x, memo)  # noqa: E731
        if isinstance(node, ast.Ref):
            return f(node.body)
        if isinstance(node, ast.Predicate):
            return self._predicate(node, x)
        if isinstance(node, ast.BoolConst):
            return self._full(INF if node.value else -INF, x)
        if isinstance(node, ast.Not):
            return _negate(f(node.operand))
        if isinstance(node, (ast.And, ast.Or)):
            parts = [f(o) for o in node.operands]
            return _combine(parts, np.minimum if isinstance(node, ast.And) else np.maximum)
        if isinstance(node, ast.Implies):
            return _combine([_negate(f(node.left)), f(node.right)], np.maximum)
        if isinstance(node, ast.Iff):
            a, b = f(node.left), f(node.right)
            return _combine([_combine([_negate(a), b], np.maximum), _combine([_negate(b), a], np.maximum)], np.minimum)
        if isinstance(node, FUTURE_OPERATORS):
            operands = [f(o) for o in future_operands(node)]
            return self._future(node, operands)
        if isinstance(node, (ast.Historically, ast.Once)):
            return past_standard(f(node.operand), node.interval.lo, node.interval.hi, isinstance(node, ast.Historically))
        if isinstance(node, ast.Prev):
            return shift_right(f(node.operand), 1, INF)
        if isinstance(node, ast.Since):
            left, right = _align(f(node.left), f(node.right))
            return since_standard(left, right, node.interval.lo, node.interval.hi)
        raise TypeError(f"not a resolved formula node: {type(node).__name__}")

    def _future(self, node: ast.Node, operands: list[np.ndarray]) -> np.ndarray:
        """A future operator, where its windows run past the trace's end as the end policy says
        (``ends.EndRobustness._formula_uncached``, the same rule)."""
        unbounded = not isinstance(node, ast.Next) and node.interval.hi is None
        if self.end == "strict" or (self.end == "interval" and not unbounded):
            return _future_values(node, operands)
        fills = (INF, -INF) if isinstance(node, ast.Until) else (-INF,) if isinstance(node, ast.Eventually) else (INF,)
        cut = _future_values(node, [self._cut(v, fill) for v, fill in zip(operands, fills)])
        if self.end == "truncate":
            return cut
        whole = _future_values(node, operands)
        n = max(0, self._known - node.interval.lo)
        return np.concatenate([cut[..., :n], whole[..., n:]], axis=-1)

    def _cut(self, values: np.ndarray, fill: float) -> np.ndarray:
        """``values`` with every step from the first unknown sample on replaced by ``fill``."""
        if values.shape[-1] <= self._known:
            return values
        out = values.copy()
        out[..., self._known:] = fill
        return out


def _negate(values: np.ndarray) -> np.ndarray:
    """``not``: minus the values, the bounds swapped (``[lo, hi] -> [-hi, -lo]``)."""
    return -values[::-1]


def _align(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = min(a.shape[-1], b.shape[-1])
    return a[..., :n], b[..., :n]


def _combine(parts: list[np.ndarray], op) -> np.ndarray:
    """The n-ary conjunction (``np.minimum``) or disjunction of ``parts``, cut to the shortest."""
    length = min(p.shape[-1] for p in parts)
    out = parts[0][..., :length]
    for p in parts[1:]:
        out = op(out, p[..., :length])
    return out


def _future_values(node: ast.Node, operands: list[np.ndarray]) -> np.ndarray:
    """A future operator on its operands' values (the torch ``Robustness.future_values``)."""
    if isinstance(node, ast.Next):
        return operands[0][..., 1:]
    lo, hi = node.interval.lo, node.interval.hi
    if isinstance(node, ast.Until):
        left, right = _align(*operands)
        return until_unbounded(left, right, lo) if hi is None else until_standard(left, right, lo, hi)
    shifted = operands[0][..., lo:]
    conj = isinstance(node, ast.Always)
    if hi is None:  # to the end of the trace
        op = np.minimum if conj else np.maximum
        return op.accumulate(shifted[..., ::-1], axis=-1)[..., ::-1]
    w = hi - lo + 1
    return sliding_min(shifted, w) if conj else sliding_max(shifted, w)

