"""Small inputs: a formula as one generated straight-line numpy function.

For short traces and small batches the torch evaluator's cost is dispatch, not arithmetic (a few
microseconds per operation and per Python step of the formula walk). ``fused_kernel`` writes the
formula once as the source of one Python function of the channels ``s`` ``(batch, n, T)``: one
assignment per node, in the order the torch evaluator runs them, calling numpy versions of the
same kernels (doubling and van Herk windows, the running-minimum ``until``, AGM's sufficient
statistics). ``Robustness`` runs it instead of the torch graph on the CPU, in float64, without
autograd, below ``FUSED_MAX_ELEMENTS`` input elements (measured: ``benchmarks/robustness.py``).

Agreement with the torch evaluator: the standard semantics gives equal values (min, max, negation
and the IEEE arithmetic of predicates are exact; predicates that call ``^`` or a transcendental
function run through torch, whose ``sin`` or ``sqrt`` may differ from numpy's in the last bit; only
the sign of a zero result can differ). AGM sums its statistics in another order: within 1e-12.
What is not fused (``smooth``, ``until``/``since`` of AGM, ``until`` windows over
``DIRECT_UNTIL_WINDOW`` samples, unbounded ``since``) raises ``NotFused`` at generation and stays on
the torch graph. The predicate arithmetic is ``expression_code``'s, the generator the stream
monitors use.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..parse import ast
from ..nesting import deep
from .expression import ARRAY_FUNCTIONS, expression_code
from .semantics import Agm, AgmUnshifted, Semantics, Standard
from .windows import DIRECT_UNTIL_WINDOW, DOUBLING_WINDOW, SMALL_WINDOW, past_window_bounds
from .windows import doubling_windows, until_running_min

__all__ = ["fused_kernel", "NotFused", "FUSED_MAX_ELEMENTS", "EXACT_FUNCTIONS"]

#: Inputs up to this many elements (batch x time x channels) run the fused kernel; larger ones the
#: torch graph, whose threads and cache-sized chunks win there (measured in benchmarks/robustness.py).
FUSED_MAX_ELEMENTS = 1 << 18

#: Formulas generating more lines than this stay on the graph (compiling huge functions costs more
#: than it saves).
MAX_KERNEL_LINES = 4000

#: Built-ins whose numpy and torch results are equal (exact operations): the standard semantics
#: evaluates predicates with others (and ``^``) through torch, so that values stay equal.
EXACT_FUNCTIONS = frozenset({"abs", "min", "max"})

Kernel = Callable[[np.ndarray], np.ndarray]
TorchPredicate = Callable[[ast.Predicate, np.ndarray], np.ndarray]


class NotFused(Exception):
    """The formula uses an operator (or semantics) the fused kernels do not cover."""


# ----------------------------------------------------------------------------- numpy kernels


def _blocks(x: np.ndarray, w: int, fill: float) -> np.ndarray:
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
    return doubling_windows(x, w, np.minimum) if w <= DOUBLING_WINDOW else _van_herk(x, w, np.minimum, math.inf)


def sliding_max(x: np.ndarray, w: int) -> np.ndarray:
    """``max(x[..., t : t + w])`` for every full window."""
    if w == 1:
        return x
    return doubling_windows(x, w, np.maximum) if w <= DOUBLING_WINDOW else _van_herk(x, w, np.maximum, -math.inf)


def sliding_sum(x: np.ndarray, w: int) -> np.ndarray:
    """``sum(x[..., t : t + w])``: direct for short windows, blocked prefix sums otherwise."""
    if w == 1:
        return x
    if w <= SMALL_WINDOW:
        return sliding_window_view(x, w, axis=-1).sum(-1)
    n_out = x.shape[-1] - w + 1
    b = _blocks(x, w, 0.0)
    flat = (*x.shape[:-1], b.shape[-2] * w)
    pre = b.cumsum(-1).reshape(flat)
    suf = b[..., ::-1].cumsum(-1)[..., ::-1].reshape(flat)
    head, tail = suf[..., :n_out], pre[..., w - 1 : w - 1 + n_out]
    aligned = (np.arange(n_out) % w) == 0
    return np.where(aligned, head, head + tail)


def shift_right(x: np.ndarray, k: int, fill: float) -> np.ndarray:
    """``x`` delayed by ``k`` samples, the first ``k`` filled with ``fill``; same length."""
    if k == 0:
        return x
    length = x.shape[-1]
    head = np.full((*x.shape[:-1], min(k, length)), fill)
    return np.concatenate([head, x[..., : max(length - k, 0)]], axis=-1)


def until_standard(left: np.ndarray, right: np.ndarray, a: int, b: int) -> np.ndarray:
    """Max-min ``until[a, b]`` by a running minimum (windows up to ``DIRECT_UNTIL_WINDOW``)."""
    n_out = left.shape[-1] - b
    w = b - a
    lft, rgt = left[..., a:], right[..., a:]
    rho = rgt if w == 0 else until_running_min(lft, rgt, w, np.maximum, np.minimum)
    if a == 0:
        return rho
    return np.minimum(sliding_min(left, a)[..., :n_out], rho)


def since_standard(left: np.ndarray, right: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Max-min ``since[lo, hi]``: ``until`` on reversed time, the samples before 0 never counting."""
    length = left.shape[-1]
    if lo > length - 1:
        return np.full(left.shape, -math.inf)
    hi = min(hi, length - 1)
    pad = (*left.shape[:-1], hi)
    lp = np.concatenate([np.full(pad, math.inf), left], axis=-1)[..., ::-1]
    rp = np.concatenate([np.full(pad, -math.inf), right], axis=-1)[..., ::-1]
    return until_standard(lp, rp, lo, hi)[..., ::-1]


def past_standard(x: np.ndarray, lo: int, hi: int | None, conj: bool) -> np.ndarray:
    """``historically``/``once`` over ``[lo, hi]`` (``hi`` None: from the start)."""
    length = x.shape[-1]
    lo_, hi_ = past_window_bounds(lo, hi, length)
    top = math.inf if conj else -math.inf
    if lo_ is None:
        return np.full(x.shape, top)
    op = np.minimum if conj else np.maximum
    if hi_ is None:
        return shift_right(op.accumulate(x, axis=-1), lo_, top)
    padded = np.concatenate([np.full((*x.shape[:-1], hi_), top), x], axis=-1)
    window = sliding_min if conj else sliding_max
    return window(padded, hi_ - lo_ + 1)[..., :length]


class AgmKernels:
    """AGM's conjunction over numpy arrays, from the sufficient statistics the torch version uses."""

    def __init__(self, shifted: bool):
        self.shifted = shifted
        self.top, self.bottom = Agm.top, Agm.bottom

    def stats(self, x: np.ndarray, valid: np.ndarray | None = None):
        positive = x > 0
        one = np.ones_like(x)
        nonpos = (~positive).astype(x.dtype)
        log = np.log1p(np.where(positive, x, 0.0)) if self.shifted else np.log(np.where(positive, x, 1.0))
        neg = np.minimum(x, 0.0)
        if valid is not None:
            one, nonpos, log, neg = (np.where(valid, v, 0.0) for v in (one, nonpos, log, neg))
        return one, nonpos, log, neg

    def combine(self, n, nonpos, log, neg) -> np.ndarray:
        safe_n = np.maximum(n, 1.0)
        mean_log = log / safe_n
        gm = np.expm1(mean_log) if self.shifted else np.exp(mean_log)
        value = np.where(nonpos > 0.5, neg / safe_n, gm)
        return np.where(n > 0.5, value, self.top)

    def conj(self, parts: list[np.ndarray]) -> np.ndarray:
        return self.combine(*(s.sum(0) for s in self.stats(np.stack(parts))))

    def disj(self, parts: list[np.ndarray]) -> np.ndarray:
        return -self.conj([-p for p in parts])

    def window(self, x: np.ndarray, w: int, conj: bool) -> np.ndarray:
        if not conj:
            return -self.window(-x, w, True)
        return self.combine(*(sliding_sum(s, w) for s in self.stats(x)))

    def past(self, x: np.ndarray, lo: int, hi: int | None, conj: bool) -> np.ndarray:
        if not conj:
            return -self.past(-x, lo, hi, True)
        length = x.shape[-1]
        lo_, hi_ = past_window_bounds(lo, hi, length)
        if lo_ is None:
            return np.full(x.shape, self.top)
        if hi_ is None:
            return self.combine(*(shift_right(s.cumsum(-1), lo_, 0.0) for s in self.stats(x)))
        pad = (*x.shape[:-1], hi_)
        valid = np.concatenate([np.zeros(pad, dtype=bool), np.ones(x.shape, dtype=bool)], axis=-1)
        padded = np.concatenate([np.zeros(pad), x], axis=-1)
        return self.combine(*(sliding_sum(s, hi_ - lo_ + 1)[..., :length] for s in self.stats(padded, valid)))


# ----------------------------------------------------------------------------- code generation


class _Codegen:
    """The kernel's source, one assignment per formula node (shared nodes once)."""

    def __init__(self, semantics: Semantics, index: Mapping[str, int], scale: Mapping[int, float],
                 torch_predicate: TorchPredicate | None):
        if type(semantics) is Standard:
            self.agm: AgmKernels | None = None
        elif type(semantics) in (Agm, AgmUnshifted):
            self.agm = AgmKernels(shifted=semantics.shifted)
        else:
            raise NotFused(f"the {semantics.describe()} semantics")
        self.sem = semantics
        self.index, self.scale = dict(index), dict(scale)
        self.torch_predicate = torch_predicate
        self.lines: list[str] = []
        self.env: dict[str, Any] = {
            "np": np, "inf": math.inf, "_pow": np.power, "_full": np.full,
            **{f"_{k}": f for k, f in ARRAY_FUNCTIONS.items()},
            "_smin": sliding_min, "_smax": sliding_max, "_until": until_standard, "_since": since_standard,
            "_past": past_standard, "_agm": self.agm, "_output": _output,
        }
        self.memo: dict[int, tuple[str, int]] = {}
        self.names = itertools.count()

    def fresh(self, stem: str = "v") -> str:
        return f"{stem}{next(self.names)}"

    def assign(self, text: str) -> str:
        name = self.fresh()
        self.lines.append(f"{name} = {text}")
        return name

    def node(self, node: ast.Node) -> tuple[str, int]:
        """``(variable, horizon)``: the variable holds ``(batch, T - horizon)`` values."""
        key = id(node)
        if key not in self.memo:
            self.memo[key] = self._node(node)
        return self.memo[key]

    def aligned(self, parts: list[tuple[str, int]]) -> tuple[list[str], int]:
        h = max(p[1] for p in parts)
        return [v if hv == h else f"{v}[:, :n - {h}]" for v, hv in parts], h

    def conj(self, parts: list[str], disj: bool) -> str:
        if self.agm is not None:
            return f"_agm.{'disj' if disj else 'conj'}([{', '.join(parts)}])"
        out = parts[0]
        for p in parts[1:]:
            out = f"np.{'maximum' if disj else 'minimum'}({out}, {p})"
        return out

    def _node(self, node: ast.Node) -> tuple[str, int]:
        sem = self.sem
        if isinstance(node, ast.Ref):
            return self.node(node.body)
        if isinstance(node, ast.Predicate):
            return self.predicate(node), 0
        if isinstance(node, ast.BoolConst):
            return self.assign(f"_full((B, n), {float(sem.top if node.value else sem.bottom)!r})"), 0
        if isinstance(node, ast.Not):
            v, h = self.node(node.operand)
            return self.assign(f"-{v}"), h
        if isinstance(node, (ast.And, ast.Or)):
            parts, h = self.aligned([self.node(o) for o in node.operands])
            return self.assign(self.conj(parts, isinstance(node, ast.Or))), h
        if isinstance(node, ast.Implies):
            (left, right), h = self.aligned([self.node(node.left), self.node(node.right)])
            return self.assign(self.conj([f"-{left}", right], disj=True)), h
        if isinstance(node, ast.Iff):
            (a, b), h = self.aligned([self.node(node.left), self.node(node.right)])
            one = self.assign(self.conj([f"-{a}", b], disj=True))
            two = self.assign(self.conj([f"-{b}", a], disj=True))
            return self.assign(self.conj([one, two], disj=False)), h
        if isinstance(node, (ast.Always, ast.Eventually)):
            v, h = self.node(node.operand)
            lo, hi = node.interval.lo, node.interval.hi
            if hi is None:
                raise NotFused("an unbounded future window")
            conj = isinstance(node, ast.Always)
            shifted = f"{v}[:, {lo}:]" if lo else v
            w = hi - lo + 1
            if self.agm is not None:
                return self.assign(f"_agm.window({shifted}, {w}, {conj})"), h + hi
            return self.assign(f"{'_smin' if conj else '_smax'}({shifted}, {w})"), h + hi
        if isinstance(node, (ast.Historically, ast.Once)):
            v, h = self.node(node.operand)
            conj = isinstance(node, ast.Historically)
            lo, hi = node.interval.lo, node.interval.hi
            fn = "_agm.past" if self.agm is not None else "_past"
            return self.assign(f"{fn}({v}, {lo}, {hi!r}, {conj})"), h
        if isinstance(node, ast.Next):
            v, h = self.node(node.operand)
            return self.assign(f"{v}[:, 1:]"), h + 1
        if isinstance(node, ast.Prev):
            v, h = self.node(node.operand)
            return self.assign(f"np.concatenate([_full((B, 1), {float(sem.prev_fill())!r}), {v}[:, :-1]], axis=1)"), h
        if isinstance(node, (ast.Until, ast.Since)):
            lo, hi = node.interval.lo, node.interval.hi
            what = "until" if isinstance(node, ast.Until) else "since"
            if self.agm is not None:
                raise NotFused(f"'{what}' under {sem.describe()}")
            if hi is None or hi - lo > DIRECT_UNTIL_WINDOW:
                raise NotFused(f"'{what}' over a window longer than {DIRECT_UNTIL_WINDOW} samples")
            (left, right), h = self.aligned([self.node(node.left), self.node(node.right)])
            if what == "until":
                return self.assign(f"_until({left}, {right}, {lo}, {hi})"), h + hi
            return self.assign(f"_since({left}, {right}, {lo}, {hi})"), h
        raise NotFused(f"the node {type(node).__name__}")

    def predicate(self, node: ast.Predicate) -> str:
        inexact = any(isinstance(n, ast.BinOp) and n.op == "^" or isinstance(n, ast.Builtin)
                      and n.func not in EXACT_FUNCTIONS for n in ast.walk(node))
        if inexact and self.agm is None:  # equal values: torch's own arithmetic for this predicate
            if self.torch_predicate is None:
                raise NotFused("a predicate with '^' or a transcendental function")
            name = self.fresh("_tp")
            self.env[name] = lambda s, _node=node, _f=self.torch_predicate: _f(_node, s)
            return self.assign(f"{name}(s)")
        stem = self.fresh("_e")
        setup_left, left = expression_code(node.left, self.index, True, stem + "l")
        setup_right, right = expression_code(node.right, self.index, True, stem + "r")
        self.lines += setup_left + setup_right
        body = f"({left}) - ({right})" if node.op in (">=", ">") else f"({right}) - ({left})"
        scale = self.scale.get(id(node))
        if scale is not None:
            body = f"({body}) / {scale!r}"
        if not any(isinstance(n, ast.Signal) for n in ast.walk(node)):
            body = f"_full((B, n), {body})"
        return self.assign(body)


def _output(values: np.ndarray, batch: int, length: int) -> np.ndarray:
    """The result as a fresh, writable ``(batch, length)`` array (torch takes it without a copy)."""
    if values.shape != (batch, length) or not values.flags.writeable or not values.flags.c_contiguous:
        return np.array(np.broadcast_to(values, (batch, length)))
    return values


@deep
def fused_kernel(formula: ast.Node, semantics: Semantics, index: Mapping[str, int],
                 scale: Mapping[int, float] | None = None, torch_predicate: TorchPredicate | None = None
                 ) -> tuple[Kernel, str]:
    """``(kernel, source)``: ``kernel(s)`` maps float64 channels ``(batch, n, T)`` to the robustness
    signal ``(batch, T - horizon)``. ``scale`` divides predicates (by node id); ``torch_predicate``
    evaluates a predicate the standard semantics must not compute in numpy. Raises ``NotFused``."""
    gen = _Codegen(semantics, index, scale or {}, torch_predicate)
    root, h = gen.node(formula)
    if len(gen.lines) > MAX_KERNEL_LINES:
        raise NotFused(f"a formula of more than {MAX_KERNEL_LINES} operations")
    body = "\n".join(f"    {line}" for line in gen.lines)
    source = (f"def _kernel(s):\n    B, n = s.shape[0], s.shape[2]\n{body}\n"
              f"    return _output({root}, B, n - {h})\n")
    exec(compile(source, "<stlc fused kernel>", "exec"), gen.env)  # noqa: S102 - our own generated code
    return gen.env["_kernel"], source
