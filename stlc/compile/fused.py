"""Small inputs: a formula as one generated straight-line numpy function.

For short traces and small batches the torch evaluator's cost is dispatch, not arithmetic (a few
microseconds per operation and per Python step of the formula walk). ``fused_kernel`` writes the
formula once as the source of one Python function of the channels ``s`` ``(batch, n, T)``: one
assignment per node, in the order the torch evaluator runs them, calling numpy versions of the
same kernels (doubling and van Herk windows, the running-minimum ``until``, AGM's sufficient
statistics). ``Robustness`` runs it instead of the torch graph on the CPU, in float64, without
autograd: under the standard semantics at any size (in pieces above ``FUSED_MAX_ELEMENTS``), under
AGM up to ``FUSED_MAX_ELEMENTS`` input elements (measured: ``benchmarks/robustness.py``). Beyond a
plain transcription it divides predicates by positive constants once, after the formula (see
``_Codegen``), computes equal predicates once, and scans the predicate values instead of the
input and the output where that decides both checks (``fused_kernel``).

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
from .arrays import DIRECT_UNTIL_WINDOW, SMALL_WINDOW, _blocks, past_standard, past_window_bounds, shift_right, since_standard
from .arrays import sliding_max, sliding_min, until_standard
from ..nesting import run_generated

__all__ = ["fused_kernel", "run_segmented", "NotFused", "FUSED_MAX_ELEMENTS", "SEGMENT_ELEMENTS", "EXACT_FUNCTIONS"]

#: Inputs up to this many elements (batch x time x channels) run the fused kernel in one call; larger
#: ones in pieces (``run_segmented``) under the standard semantics, and on the torch graph under AGM,
#: whose threads win there (measured in benchmarks/robustness.py).
FUSED_MAX_ELEMENTS = 1 << 18

#: Windows up to this many samples are written out in the kernel (a few lines instead of two calls).
INLINE_WINDOW = 64

#: Formulas generating more lines than this stay on the graph (compiling huge functions costs more
#: than it saves).
MAX_KERNEL_LINES = 4000

#: Built-ins whose numpy and torch results are equal (exact operations): the standard semantics
#: evaluates predicates with others (and ``^``) through torch, so that values stay equal.
EXACT_FUNCTIONS = frozenset({"abs", "min", "max"})

#: ``kernel(s, check=False)``: the robustness signal of channels ``s``; with ``check``, None where a
#: predicate value is not finite (only kernels whose ``checks_finite`` attribute is true take it).
Kernel = Callable[..., np.ndarray | None]
TorchPredicate = Callable[[ast.Predicate, np.ndarray], np.ndarray]


class NotFused(Exception):
    """The formula uses an operator (or semantics) the fused kernels do not cover."""


# ----------------------------------------------------------------------------- numpy kernels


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


class AgmKernels:
    """AGM's conjunction over numpy arrays, from the sufficient statistics the torch version uses."""

    def __init__(self, shifted: bool):
        self.shifted = shifted
        self.top, self.bottom = Agm.top, Agm.bottom

    def stats(self, x: np.ndarray, valid: np.ndarray | None = None, counted: bool = False) -> np.ndarray:
        """What a conjunction sums, stacked on a new first axis so that one window or sum serves
        all: the indicator of ``r <= 0``, ``log(r)`` of the positive values (``log1p(r)`` where
        shifted; 0 elsewhere) and ``min(r, 0)``. With ``counted`` (or ``valid``, which zeroes the
        invalid samples), a first row of ones counts the values; without, the caller knows the
        count (a window's length, a conjunction's arity)."""
        positive = x > 0
        first = int(counted or valid is not None)
        out = np.empty((3 + first, *x.shape), dtype=x.dtype)
        if first:
            out[0] = 1.0
        out[first] = ~positive
        if self.shifted:
            np.log1p(np.where(positive, x, 0.0), out=out[first + 1])
        else:
            np.log(np.where(positive, x, 1.0), out=out[first + 1])
        np.minimum(x, 0.0, out=out[first + 2])
        if valid is not None:
            np.copyto(out, 0.0, where=~valid)
        return out

    def combine(self, n, nonpos, log, neg) -> np.ndarray:
        """The conjunction from the sums of ``stats``; ``n``, the count, may be one number."""
        n = np.asarray(n, dtype=log.dtype)  # a count given as a number keeps the values' precision
        safe_n = np.maximum(n, 1.0)
        mean_log = log / safe_n
        gm = np.expm1(mean_log) if self.shifted else np.exp(mean_log)
        value = np.where(nonpos > 0.5, neg / safe_n, gm)
        return np.where(n > 0.5, value, self.top)

    def conj(self, parts: list[np.ndarray]) -> np.ndarray:
        return self.combine(float(len(parts)), *self.stats(np.stack(parts)).sum(1))

    def disj(self, parts: list[np.ndarray]) -> np.ndarray:
        return -self.conj([-p for p in parts])

    def window(self, x: np.ndarray, w: int, conj: bool) -> np.ndarray:
        if not conj:
            return -self.window(-x, w, True)
        return self.combine(float(w), *sliding_sum(self.stats(x), w))

    def past(self, x: np.ndarray, lo: int, hi: int | None, conj: bool) -> np.ndarray:
        if not conj:
            return -self.past(-x, lo, hi, True)
        length = x.shape[-1]
        lo_, hi_ = past_window_bounds(lo, hi, length)
        if lo_ is None:
            return np.full(x.shape, self.top)
        if hi_ is None:
            return self.combine(*shift_right(self.stats(x, counted=True).cumsum(-1), lo_, 0.0))
        pad = (*x.shape[:-1], hi_)
        valid = np.concatenate([np.zeros(pad, dtype=bool), np.ones(x.shape, dtype=bool)], axis=-1)
        padded = np.concatenate([np.zeros(pad), x], axis=-1)
        return self.combine(*sliding_sum(self.stats(padded, valid), hi_ - lo_ + 1)[..., :length])


# ----------------------------------------------------------------------------- code generation


Chain = tuple[float, ...]


class _Codegen:
    """The kernel's source, one assignment per formula node (shared nodes once).

    Under the standard semantics a value may stay *undivided*: ``(variable, horizon, chain)``
    where the node's values are the variable divided by each positive constant of ``chain`` in
    turn. A correctly rounded division by a positive constant is monotone, so min, max, negation,
    the windows and until of divided values equal the same operations on undivided ones, divided
    afterwards, bit for bit: ``(x - a) / W >= 0`` predicates combined by a formula cost one
    division at the end instead of one per predicate. Children with different chains are divided
    before they meet."""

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
            "np": np, "inf": math.inf, "_pow": np.power, "_full": np.full, "_isfinite": math.isfinite,
            **{f"_{k}": f for k, f in ARRAY_FUNCTIONS.items()},
            "_smin": sliding_min, "_smax": sliding_max, "_until": until_standard, "_since": since_standard,
            "_past": past_standard, "_agm": self.agm, "_output": _output, "_errstate": np.errstate,
            "QUIET_SCAN": QUIET_SCAN, "_vdot": np.vdot,
        }
        self.memo: dict[int, tuple[str, int, Chain]] = {}
        #: Predicates by structure (equal predicates written at two places are computed once).
        self.predicates: dict[tuple, str] = {}
        self.divided: dict[str, str] = {}
        self.names = itertools.count()
        #: Predicate variables that read signals, and whether their values alone decide the input
        #: and output checks (see ``_propagates``).
        self.read_values: list[str] = []
        self.proves_finite = type(semantics) is Standard
        #: Whether no input can make numpy warn (predicates ``x - c``, divisions by at least 1; min,
        #: max and slicing never warn): then no ``np.errstate`` is needed around the kernel.
        self.quiet = type(semantics) is Standard

    def fresh(self, stem: str = "v") -> str:
        return f"{stem}{next(self.names)}"

    def assign(self, text: str) -> str:
        name = self.fresh()
        self.lines.append(f"{name} = {text}")
        return name

    def node(self, node: ast.Node) -> tuple[str, int, Chain]:
        """``(variable, horizon, chain)``: the variable holds ``(batch, T - horizon)`` values, to
        be divided by ``chain``."""
        key = id(node)
        if key not in self.memo:
            self.memo[key] = self._node(node)
        return self.memo[key]

    def value(self, node: ast.Node) -> tuple[str, int]:
        """``(variable, horizon)`` of the node's values themselves (its chain divided out)."""
        v, h, chain = self.node(node)
        return self.divide(v, chain), h

    def divide(self, v: str, chain: Chain) -> str:
        if not chain:
            return v
        key = f"{v}/{chain!r}"
        if key not in self.divided:
            self.divided[key] = self.assign(" / ".join([v, *map(repr, chain)]))
        return self.divided[key]

    def common(self, nodes: list[ast.Node]) -> tuple[list[str], int, Chain]:
        """The children's variables (aligned to the longest horizon) over one shared chain: their own where
        they agree (constants of ``true``/``false`` agree with any), none where they do not."""
        parts = [self.node(o) for o in nodes]
        chains = {c for v, h, c in parts if c is not None}
        chain: Chain = chains.pop() if len(chains) == 1 else ()
        values = [(v if c is None or c == chain else self.divide(v, c), h) for v, h, c in parts]
        h = max(p[1] for p in values)
        return [v if hv == h else f"{v}[:, :n - {h}]" for v, hv in values], h, chain

    def doubling(self, v: str, w: int, op: str) -> str:
        """``windows.doubling_windows`` written out: the same operations without its calls."""
        m, k = v, 1
        while 2 * k <= w:
            m = self.assign(f"{op}({m}[:, :-{k}], {m}[:, {k}:])")
            k *= 2
        if w == 1:
            return self.assign(f"{v}[:, :]")
        return m if w == k else self.assign(f"{op}({m}[:, :-{w - k}], {m}[:, {w - k}:])")

    def conj(self, parts: list[str], disj: bool) -> str:
        if self.agm is not None:
            return f"_agm.{'disj' if disj else 'conj'}([{', '.join(parts)}])"
        out = parts[0]
        for p in parts[1:]:
            out = f"np.{'maximum' if disj else 'minimum'}({out}, {p})"
        return out

    def _node(self, node: ast.Node) -> tuple[str, int, Chain]:
        sem = self.sem
        if isinstance(node, ast.Ref):
            return self.node(node.body)
        if isinstance(node, ast.Predicate):
            return self.predicate(node)
        if isinstance(node, ast.BoolConst):  # +-inf: any chain divides it to itself
            chain = None if math.isinf(sem.top) else ()
            return self.assign(f"_full((B, n), {float(sem.top if node.value else sem.bottom)!r})"), 0, chain
        if isinstance(node, ast.Not):
            v, h, chain = self.node(node.operand)
            return self.assign(f"-{v}"), h, chain
        if isinstance(node, (ast.And, ast.Or)):
            parts, h, chain = self.common(list(node.operands))
            return self.assign(self.conj(parts, isinstance(node, ast.Or))), h, chain
        if isinstance(node, ast.Implies):
            (left, right), h, chain = self.common([node.left, node.right])
            return self.assign(self.conj([f"-{left}", right], disj=True)), h, chain
        if isinstance(node, ast.Iff):
            (a, b), h, chain = self.common([node.left, node.right])
            one = self.assign(self.conj([f"-{a}", b], disj=True))
            two = self.assign(self.conj([f"-{b}", a], disj=True))
            return self.assign(self.conj([one, two], disj=False)), h, chain
        if isinstance(node, (ast.Always, ast.Eventually)):
            v, h, chain = self.node(node.operand)
            lo, hi = node.interval.lo, node.interval.hi
            if hi is None:
                raise NotFused("an unbounded future window")
            conj = isinstance(node, ast.Always)
            shifted = f"{v}[:, {lo}:]" if lo else v
            w = hi - lo + 1
            if self.agm is not None:
                return self.assign(f"_agm.window({shifted}, {w}, {conj})"), h + hi, chain
            if w <= INLINE_WINDOW:
                return self.doubling(shifted, w, "np.minimum" if conj else "np.maximum"), h + hi, chain
            return self.assign(f"{'_smin' if conj else '_smax'}({shifted}, {w})"), h + hi, chain
        if isinstance(node, (ast.Historically, ast.Once)):
            v, h, chain = self.node(node.operand)
            conj = isinstance(node, ast.Historically)
            lo, hi = node.interval.lo, node.interval.hi
            fn = "_agm.past" if self.agm is not None else "_past"
            return self.assign(f"{fn}({v}, {lo}, {hi!r}, {conj})"), h, chain
        if isinstance(node, ast.Next):
            v, h, chain = self.node(node.operand)
            return self.assign(f"{v}[:, 1:]"), h + 1, chain
        if isinstance(node, ast.Prev):
            fill = float(sem.prev_fill())
            v, h, chain = self.node(node.operand)
            if not math.isinf(fill):
                v, chain = self.divide(v, chain), ()
            return self.assign(f"np.concatenate([_full((B, 1), {fill!r}), {v}[:, :-1]], axis=1)"), h, chain
        if isinstance(node, (ast.Until, ast.Since)):
            lo, hi = node.interval.lo, node.interval.hi
            what = "until" if isinstance(node, ast.Until) else "since"
            if self.agm is not None:
                raise NotFused(f"'{what}' under {sem.describe()}")
            if hi is None or hi - lo > DIRECT_UNTIL_WINDOW:
                raise NotFused(f"'{what}' over a window longer than {DIRECT_UNTIL_WINDOW} samples")
            (left, right), h, chain = self.common([node.left, node.right])
            if what == "until":
                return self.assign(f"_until({left}, {right}, {lo}, {hi})"), h + hi, chain
            return self.assign(f"_since({left}, {right}, {lo}, {hi})"), h, chain
        raise NotFused(f"the node {type(node).__name__}")

    def predicate(self, node: ast.Predicate) -> tuple[str, int, Chain]:
        inexact = any(isinstance(n, ast.BinOp) and n.op == "^" or isinstance(n, ast.Builtin)
                      and n.func not in EXACT_FUNCTIONS for n in ast.walk(node))
        if inexact and self.agm is None:  # equal values: torch's own arithmetic for this predicate
            if self.torch_predicate is None:
                raise NotFused("a predicate with '^' or a transcendental function")
            self.proves_finite = self.quiet = False
            name = self.fresh("_tp")
            self.env[name] = lambda s, _node=node, _f=self.torch_predicate: _f(_node, s)
            return self.assign(f"{name}(s)"), 0, ()
        first, second = (node.left, node.right) if node.op in (">=", ">") else (node.right, node.left)
        chain: Chain = ()
        scale = self.scale.get(id(node))
        if self.agm is None and _is_positive_zero(second) and (scale is None or _positive(scale)):
            # first - 0.0 is first, bit for bit; a positive divisor waits (see the class)
            body, divisor = _unwrap(first), None
            if isinstance(body, ast.BinOp) and body.op == "/" and _positive(_constant(body.right)):
                body, divisor = body.left, _constant(body.right)
            key = ("raw", body, divisor, scale)
            chain = tuple(d for d in (divisor, scale) if d is not None)
            parts: list[ast.Node] = [body]
            self.quiet = self.quiet and _quiet(body) and all(1 <= d < math.inf for d in chain)
        else:
            key = ("full", node.left, node.op, node.right, scale)
            parts = [first, second]
            self.quiet = (self.quiet and _quiet(ast.BinOp("-", first, second))
                          and (scale is None or 1 <= scale < math.inf))
        if key in self.predicates:
            return self.predicates[key], 0, chain
        stem = self.fresh("_e")
        sources = []
        for i, part in enumerate(parts):
            setup, text = expression_code(part, self.index, True, f"{stem}{i}")
            self.lines += setup
            sources.append(text)
        text = sources[0] if len(sources) == 1 else f"({sources[0]}) - ({sources[1]})"
        if len(parts) == 2 and scale is not None:
            text = f"({text}) / {scale!r}"
        if not any(isinstance(n, ast.Signal) for n in ast.walk(node)):
            name = self.assign(f"_full((B, n), {text})")
        else:
            if not (_propagates(node.left) and _propagates(node.right)):
                self.proves_finite = False
            if isinstance(parts[0], ast.Signal) and len(parts) == 1:
                text = f"{text} - 0.0"  # a new array (exactly the channel), not a view of the caller's
            name = self.assign(text)
            self.read_values.append(name)
        self.predicates[key] = name
        return name, 0, chain


#: Quiet kernels scan predicate values up to this many by their sum of squares (``np.vdot``: one
#: call, no errstate to enter; OpenBLAS runs dot products under 10000 elements on the calling
#: thread), longer ones by one sum under ``np.errstate`` (measured on ``G[0,10]``).
QUIET_SCAN = 1 << 13

#: ``x - c`` cannot overflow where ``|c|`` is at most this (half an ulp of the largest doubles).
QUIET_CONSTANT = 2.0**969


def _quiet(node: ast.Node) -> bool:
    """Whether ``node`` (an undivided predicate body) makes numpy warn on no input: a signal, its
    negation, or a signal plus or minus a constant too small to overflow (inf - c is inf, NaN - c
    NaN, neither warns)."""
    node = _unwrap(node)
    if isinstance(node, ast.Neg):
        node = _unwrap(node.operand)
    if isinstance(node, ast.Signal):
        return True
    if isinstance(node, ast.BinOp) and node.op in ("+", "-"):
        left, right = _unwrap(node.left), _unwrap(node.right)
        for a, b in ((left, right), (right, left)):
            c = _constant(b)
            if isinstance(a, ast.Signal) and c is not None and abs(c) <= QUIET_CONSTANT:
                return True
    return False


def _unwrap(node: ast.Node) -> ast.Node:
    while isinstance(node, ast.Ref):
        node = node.body
    return node


def _constant(node: ast.Node) -> float | None:
    node = _unwrap(node)
    return float(node.value) if isinstance(node, (ast.Number, ast.Constant)) else None


def _positive(value: float | None) -> bool:
    return value is not None and 0 < value < math.inf


def _is_positive_zero(node: ast.Node) -> bool:
    value = _constant(node)
    return value == 0 and math.copysign(1.0, value) > 0


def _propagates(node: ast.Node) -> bool:
    """Whether a non-finite value of any signal ``node`` reads makes ``node`` non-finite at that
    sample (IEEE: ``+ - *``, negation, ``abs`` and division by a finite non-zero constant keep an
    infinity or a NaN; ``min``, ``max``, ``^`` and a signal in a denominator can hide one)."""
    node = _unwrap(node)
    if isinstance(node, (ast.Signal, ast.Number, ast.Constant)):
        return True
    if isinstance(node, ast.Neg):
        return _propagates(node.operand)
    if isinstance(node, ast.Builtin):
        return node.func == "abs" and all(_propagates(a) for a in node.args)
    if isinstance(node, ast.BinOp):
        if node.op in ("+", "-", "*"):
            return _propagates(node.left) and _propagates(node.right)
        if node.op == "/":
            d = _constant(node.right)
            return _propagates(node.left) and d is not None and math.isfinite(d) and d != 0
    return False


def _output(values: np.ndarray, batch: int, length: int) -> np.ndarray:
    """The result as a fresh, writable ``(batch, length)`` array (torch takes it without a copy)."""
    if values.shape != (batch, length) or not values.flags.writeable or not values.flags.c_contiguous:
        return np.array(np.broadcast_to(values, (batch, length)))
    return values


#: Inputs over this many elements (rows x samples x channels) run in pieces of about this size, so
#: that the kernel's intermediate arrays stay in cache (measured: ``benchmarks/robustness.py --small``).
SEGMENT_ELEMENTS = 1 << 17


def run_segmented(kernel: Kernel, values: np.ndarray, horizon: int, lookback: float, check: bool = False
                  ) -> np.ndarray | None:
    """``kernel`` on ``values`` ``(batch, T, n)`` in pieces of about ``SEGMENT_ELEMENTS``: groups of
    rows, and rows too long for one piece in overlapping time segments, each reading ``lookback``
    samples (the formula's past depth, finite) before the outputs it gives and ``horizon`` after.
    Only for kernels whose values do not depend on where the trace is cut (``kernel.segmentable``:
    min and max are exact, so the values equal one call's, bit for bit). None where a piece's
    ``check`` fails."""
    batch, length, channels = values.shape
    if values.size <= FUSED_MAX_ELEMENTS:
        return kernel(values.transpose(0, 2, 1), check)
    n_out = length - horizon
    out = np.empty((batch, n_out))
    row = length * channels
    if row <= SEGMENT_ELEMENTS or not math.isfinite(lookback):
        rows = max(1, SEGMENT_ELEMENTS // row)
        for i in range(0, batch, rows):
            part = kernel(values[i : i + rows].transpose(0, 2, 1), check)
            if part is None:
                return None
            out[i : i + rows] = part
        return out
    back = int(lookback)
    step = max(SEGMENT_ELEMENTS // channels, 4 * (horizon + back), 1)
    for i in range(batch):
        for a in range(0, n_out, step):
            b, start = min(n_out, a + step), max(0, a - back)
            part = kernel(values[i : i + 1, start : b + horizon].transpose(0, 2, 1), check)
            if part is None:
                return None
            out[i, a:b] = part[0, a - start : b - start]
    return out


@deep
def fused_kernel(formula: ast.Node, semantics: Semantics, index: Mapping[str, int],
                 scale: Mapping[int, float] | None = None, torch_predicate: TorchPredicate | None = None
                 ) -> tuple[Kernel, str]:
    """``(kernel, source)``: ``kernel(s)`` maps float64 channels ``(batch, n, T)`` to the robustness
    signal ``(batch, T - horizon)``. Where ``kernel.checks_finite`` (the standard semantics, predicates
    that keep non-finite inputs non-finite, see ``_propagates``), ``kernel(s, check=True)`` returns None
    unless every predicate value is finite: that one scan stands for the input check (of the channels
    the spec reads) and the output's NaN check, since min, max and the windows make no NaN. ``scale`` divides predicates (by node id); ``torch_predicate``
    evaluates a predicate the standard semantics must not compute in numpy. Raises ``NotFused``."""
    gen = _Codegen(semantics, index, scale or {}, torch_predicate)
    root, h = gen.value(formula)
    if len(gen.lines) > MAX_KERNEL_LINES:
        raise NotFused(f"a formula of more than {MAX_KERNEL_LINES} operations")
    body = "\n".join(f"    {line}" for line in gen.lines)
    check = ""
    # one scan per predicate against one of the input (every channel) and one of the output
    gen.proves_finite = gen.proves_finite and len(gen.read_values) <= max(1, len(gen.index))
    if gen.proves_finite:
        total = "_isfinite(" + (" + ".join(f"{v}.sum()" for v in gen.read_values) or "0.0") + ")"
        if gen.quiet:  # the caller enters no errstate: isfinite never warns; a sum may overflow
            # the sum of squares (BLAS's ddot): one pass, and numpy checks no floating-point flag after
            # vdot, so an overflow only sends the input to the general path (tests hold numpy to it)
            scans = [f"_isfinite(_vdot({v}, {v}))" for v in gen.read_values]
            check = (f"    if check:\n        if B * n <= QUIET_SCAN:\n"
                     f"            if not ({' and '.join(scans) or 'True'}):\n                return None\n"
                     f"        else:\n            with _errstate(all='ignore'):\n"
                     f"                if not {total}:\n                    return None\n")
        else:
            check = f"    if check and not {total}:\n        return None\n"
    source = (f"def _kernel(s, check=False):\n    B, n = s.shape[0], s.shape[2]\n{body}\n{check}"
              f"    return _output({root}, B, n - {h})\n")
    run_generated(source, "<stlc fused kernel>", gen.env)
    kernel = gen.env["_kernel"]
    kernel.checks_finite = gen.proves_finite
    kernel.quiet = gen.quiet and gen.proves_finite
    kernel.segmentable = type(semantics) is Standard
    return kernel, source
