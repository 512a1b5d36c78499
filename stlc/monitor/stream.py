"""Stream monitoring: the robustness signal ``rho(phi, t)``, emitted as soon as it is determined.

The formula becomes a graph of incremental operators. Each operator receives its children's
values for times 0, 1, 2, ... in order and emits its own in order: a predicate at once, ``next`` one
sample later, a future window ``[a, b]`` ``b`` samples later, past operators at once. Windows
aggregate with a streaming van Herk scheme (the suffix aggregates of the previous block of ``w``
values combined with the running aggregate of the current block): O(1) amortised merges per
sample, whatever ``w``, and memory of one window. ``until`` and bounded ``since`` cost O(w) per
value. Memory is bounded by the horizon and the past depth, not by the stream's length.

Values are Python floats for one stream (fast scalar arithmetic) or numpy arrays ``(B,)`` for B
streams stepped together, through the two ``Ops`` backends below.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable

import numpy as np

from ..compile.expression import ARRAY_FUNCTIONS, FLOAT_FUNCTIONS, expression_code, float_div, float_pow
from ..compile.monoids import MinMonoid
from ..parse import ast
from ..nesting import run_generated

__all__ = ["StreamGraph", "FLOAT_OPS", "ARRAY_OPS", "SlidingAggregate", "SHORT_WINDOW"]


# ----------------------------------------------------------------------------- arithmetic backends


class _FloatOps:
    minimum = staticmethod(min)
    maximum = staticmethod(max)

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def gt0(v):
        return v > 0

    @staticmethod
    def log1p_pos(v):
        return math.log1p(v) if v > 0 else 0.0

    @staticmethod
    def log_pos(v):
        return math.log(v) if v > 0 else 0.0

    @staticmethod
    def logaddexp(a, b):
        if a == -math.inf:
            return b
        if b == -math.inf:
            return a
        if a == math.inf or b == math.inf:
            return math.inf
        hi, lo = (a, b) if a > b else (b, a)
        return hi + math.log1p(math.exp(lo - hi))

    expm1 = staticmethod(math.expm1)
    exp = staticmethod(math.exp)

    @staticmethod
    def clamp_neg(v):
        return v if v < 0 else 0.0

    @staticmethod
    def indicator(cond):
        return 1.0 if cond else 0.0

    @staticmethod
    def const(v, like):
        return v

    functions = FLOAT_FUNCTIONS


class _ArrayOps:
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    where = staticmethod(np.where)

    @staticmethod
    def gt0(v):
        return v > 0

    @staticmethod
    def log1p_pos(v):
        return np.log1p(np.where(v > 0, v, 0.0))

    @staticmethod
    def log_pos(v):
        return np.log(np.where(v > 0, v, 1.0))

    logaddexp = staticmethod(np.logaddexp)
    expm1 = staticmethod(np.expm1)
    exp = staticmethod(np.exp)

    @staticmethod
    def clamp_neg(v):
        return np.minimum(v, 0.0)

    @staticmethod
    def indicator(cond):
        return cond.astype(np.float64)

    @staticmethod
    def const(v, like):
        return np.full(like, v, dtype=np.float64)

    functions = ARRAY_FUNCTIONS


FLOAT_OPS = _FloatOps()
ARRAY_OPS = _ArrayOps()


class SlidingAggregate:
    """Aggregate of the last ``min(seen, w)`` pushed statistics, O(1) amortised merges per push."""

    __slots__ = ("w", "merge", "block", "prefix", "suffix")

    def __init__(self, w: int, merge: Callable[[Any, Any], Any]):
        self.w = w
        self.merge = merge
        self.block: list = []
        self.prefix = None
        self.suffix: list | None = None

    def push(self, s):
        block = self.block
        block.append(s)
        self.prefix = s if self.prefix is None else self.merge(self.prefix, s)
        i = len(block)
        if self.suffix is None or i == self.w:
            result = self.prefix
        else:
            result = self.merge(self.suffix[i], self.prefix)
        if i == self.w:
            merge, acc = self.merge, None
            suffix = [None] * i
            for j in range(i - 1, -1, -1):
                acc = block[j] if acc is None else merge(block[j], acc)
                suffix[j] = acc
            self.suffix, self.block, self.prefix = suffix, [], None
        return result


# ----------------------------------------------------------------------------- operators


class _Node:
    """An incremental operator: ``step()`` returns its new values, in time order."""

    def __init__(self, graph: "StreamGraph"):
        self.graph = graph
        self.tick = -1  # the sample whose values ``last`` holds
        self.last: list = []


class _Predicate(_Node):
    def __init__(self, graph, fn):
        super().__init__(graph)
        self.fn = fn

    def step(self):
        value = self.fn(self.graph.sample)
        undefined = self.graph.undefined  # checked at the sample itself: AGM's and smooth's operators may hide a NaN
        if undefined is not None:
            if self.graph.batch is None:
                if value != value:
                    raise undefined(self.graph.tick, None)
            else:
                nan = np.isnan(value)
                if nan.any():  # a predicate without signals is one number for every stream
                    raise undefined(self.graph.tick, int(np.flatnonzero(np.broadcast_to(nan, (self.graph.batch,)))[0]))
        return [value]


class _Constant(_Node):
    def __init__(self, graph, value):
        super().__init__(graph)
        self.value = value

    def step(self):
        return [self.graph.ops.const(self.value, self.graph.batch)]


class _Unary(_Node):
    def __init__(self, graph, child, fn):
        super().__init__(graph)
        self.child, self.fn = child, fn

    def step(self):
        return [self.fn(v) for v in self.graph.values(self.child)]


class _Aligned(_Node):
    """Combines children whose values arrive with different delays, time by time."""

    def __init__(self, graph, children, combine):
        super().__init__(graph)
        self.children = children
        self.combine = combine
        self.queues = [deque() for _ in children]

    def step(self):
        values = self.graph.values
        for q, c in zip(self.queues, self.children):
            q.extend(values(c))
        out = []
        queues = self.queues
        while all(queues):
            out.append(self.combine([q.popleft() for q in queues]))
        return out


class _Next(_Node):
    def __init__(self, graph, child):
        super().__init__(graph)
        self.child, self.skipped = child, False

    def step(self):
        values = self.graph.values(self.child)
        if not self.skipped and values:
            self.skipped = True
            values = values[1:]
        return values


class _Prev(_Node):
    def __init__(self, graph, child):
        super().__init__(graph)
        self.child, self.previous = child, None

    def step(self):
        out = []
        for v in self.graph.values(self.child):
            top = self.graph.ops.const(self.graph.sem.top, self.graph.batch)
            out.append(top if self.previous is None else self.previous)
            self.previous = v
        return out


def _window_algebra(graph: "StreamGraph", disj: bool):
    """``(stat, merge, finish)`` of a conjunction window, or of a disjunction one as its dual."""
    sem = graph.sem
    if isinstance(sem, MinMonoid):  # no statistics: min or max directly
        ops = graph.ops
        return (lambda v: v), (ops.maximum if disj else ops.minimum), (lambda s: s)
    if disj:
        return (lambda v: sem.stat(-v)), sem.merge, (lambda s: -sem.finish(s))
    return sem.stat, sem.merge, sem.finish


#: Windows of one stream under ``standard`` up to this length take min/max of a deque (in C).
SHORT_WINDOW = 32


class _FutureWindow(_Node):
    """``always``/``eventually[a, b]``: the value at t when the child's value at t + b arrives."""

    def __init__(self, graph, child, a, b, disj):
        super().__init__(graph)
        self.child, self.b = child, b
        w = b - a + 1
        self.short = None
        if graph.batch is None and isinstance(graph.sem, MinMonoid) and w <= SHORT_WINDOW:
            self.short = deque(maxlen=w)
            self.reduce = max if disj else min
            self.step = self._step_short
        self.stat, merge, self.finish = _window_algebra(graph, disj)
        self.push = SlidingAggregate(w, merge).push
        self.seen = 0

    def _step_short(self):
        out = []
        window, reduce = self.short, self.reduce
        for v in self.graph.values(self.child):
            window.append(v)
            if self.seen >= self.b:
                out.append(reduce(window))
            self.seen += 1
        return out

    def step(self):
        out = []
        for v in self.graph.values(self.child):
            result = self.push(self.stat(v))
            if self.seen >= self.b:
                out.append(self.finish(result))
            self.seen += 1
        return out


class _PastWindow(_Node):
    """``historically``/``once[a, b]``: the value at t from the child's values at t-b .. t-a."""

    def __init__(self, graph, child, a, b, disj):
        super().__init__(graph)
        self.child, self.a = child, a
        self.stat, self.merge, self.finish = _window_algebra(graph, disj)
        self.empty = graph.sem.bottom if disj else graph.sem.top
        self.delay: deque = deque()
        self.agg = SlidingAggregate(b - a + 1, self.merge) if b is not None else None
        self.running = None

    def step(self):
        out = []
        for v in self.graph.values(self.child):
            self.delay.append(v)
            if len(self.delay) <= self.a:  # no sample in the window yet
                out.append(self.graph.ops.const(self.empty, self.graph.batch))
                continue
            s = self.stat(self.delay.popleft())
            if self.agg is not None:
                result = self.agg.push(s)
            else:
                self.running = s if self.running is None else self.merge(self.running, s)
                result = self.running
            out.append(self.finish(result))
        return out


class _Until(_Node):
    """``l until[a, b] r``: the value at t once l and r are known up to t + b (O(b) per value)."""

    def __init__(self, graph, left, right, a, b):
        super().__init__(graph)
        self.left, self.right, self.a, self.b = left, right, a, b
        self.lq: deque = deque()
        self.rq: deque = deque()

    def step(self):
        self.lq.extend(self.graph.values(self.left))
        self.rq.extend(self.graph.values(self.right))
        out = []
        sem = self.graph.sem
        if isinstance(sem, MinMonoid):  # max over k of min(r(t+k), min l(t .. t+k-1))
            ops = self.graph.ops
            lo, hi = ops.minimum, ops.maximum
            while len(self.lq) > self.b and len(self.rq) > self.b:
                lq, rq = self.lq, self.rq
                best, reach = None, None
                for k in range(self.b + 1):
                    if k >= self.a:
                        term = rq[k] if reach is None else lo(rq[k], reach)
                        best = term if best is None else hi(best, term)
                    reach = lq[k] if reach is None else lo(reach, lq[k])
                out.append(best)
                lq.popleft()
                rq.popleft()
            return out
        while len(self.lq) > self.b and len(self.rq) > self.b:
            terms, acc = [], None
            for k in range(self.b + 1):
                if k >= self.a:
                    r = self.rq[k]
                    terms.append(r if acc is None else sem.conj([r, sem.finish(acc)]))
                s = sem.stat(self.lq[k])
                acc = s if acc is None else sem.merge(acc, s)
            out.append(sem.disj(terms))
            self.lq.popleft()
            self.rq.popleft()
        return out


class _Since(_Node):
    """``l since[a, b] r`` at t from the last b + 1 values (O(b)); unbounded: the max/min recursion."""

    def __init__(self, graph, left, right, a, b):
        super().__init__(graph)
        self.left, self.right, self.a, self.b = left, right, a, b
        self.queues = (deque(), deque())
        # bounded: the last b + 1 values; unbounded: the last a + 1 (for the term of t - a)
        self.lh: deque = deque(maxlen=(a if b is None else b) + 1)
        self.rh: deque = deque(maxlen=(a if b is None else b) + 1)
        self.state = None

    def step(self):
        lq, rq = self.queues
        lq.extend(self.graph.values(self.left))
        rq.extend(self.graph.values(self.right))
        sem, ops, out = self.graph.sem, self.graph.ops, []
        while lq and rq:
            lv, rv = lq.popleft(), rq.popleft()
            if self.b is None:
                # standard only: S(t) = max(min(l(t), S(t - 1)), min(r(t - a), l over (t - a, t])),
                # the second term once t >= a (for a = 0: max(r(t), min(l(t), S(t - 1))))
                self.lh.append(lv)
                self.rh.append(rv)
                carried = None if self.state is None else ops.minimum(lv, self.state)
                if len(self.rh) == self.a + 1:
                    term = self.rh[0]
                    for j in range(1, self.a + 1):
                        term = ops.minimum(term, self.lh[j])
                    carried = term if carried is None else ops.maximum(carried, term)
                self.state = carried
                out.append(ops.const(sem.bottom, self.graph.batch) if carried is None else carried)
                continue
            self.lh.append(lv)
            self.rh.append(rv)
            n = len(self.rh)
            terms, acc = [], None
            for j in range(n - 1, -1, -1):  # t' = t - (n - 1 - j), newest first
                offset = n - 1 - j
                if offset >= self.a:
                    r = self.rh[j]
                    terms.append(r if acc is None else sem.conj([r, sem.finish(acc)]))
                s = sem.stat(self.lh[j])
                acc = s if acc is None else sem.merge(acc, s)
            out.append(sem.disj(terms) if terms else ops.const(sem.bottom, self.graph.batch))
        return out


# ----------------------------------------------------------------------------- the graph


class StreamGraph:
    """The incremental operator graph of one resolved formula."""

    def __init__(self, formula: ast.Node, index: dict[str, int], semantics: str, *, batch: int | None = None,
                 scale: dict[int, float] | None = None, temperature: float = 10.0,
                 undefined: Callable[[int, int | None], Exception] | None = None):
        #: ``undefined(sample, stream)``: the error to raise when a predicate is NaN at that sample (of that
        #: stream of a batch; None: no check)
        self.undefined = undefined
        self.ops = FLOAT_OPS if batch is None else ARRAY_OPS
        self.batch = batch
        from ..compile.semantics import make_semantics  # torch: the stream faces of AGM and smooth

        self.sem = make_semantics(semantics, temperature=temperature).monoid(self.ops)
        self.index = index
        self.scale = scale or {}
        self.semantics = semantics
        self._cache: dict[int, _Node] = {}
        self._order: list[_Node] = []  # every node after its children
        self.root = self._build(formula)
        self.sample: Any = None
        self.tick = -1

    def values(self, node: _Node) -> list:
        """The values ``node`` emits at the current sample (computed once per sample)."""
        if node.tick != self.tick:
            node.last = node.step()
            node.tick = self.tick
        return node.last

    def push(self, sample) -> list:
        """Feed one sample (a sequence of floats, or an array ``(B, n)``); the new root values."""
        self.sample = sample
        self.tick += 1
        values = self.values
        for node in self._order:  # children first, so that no step recurses: any depth
            values(node)
        return self.root.last

    def _build(self, node: ast.Node) -> _Node:
        key = id(node)
        if key not in self._cache:
            self._cache[key] = self._make(node)
            self._order.append(self._cache[key])
        return self._cache[key]

    def _make(self, node: ast.Node) -> _Node:
        sem = self.sem
        b = self._build
        if isinstance(node, ast.Ref):
            return b(node.body)
        if isinstance(node, ast.Predicate):
            batched = self.batch is not None
            setup_left, left = expression_code(node.left, self.index, batched, "_l")
            setup_right, right = expression_code(node.right, self.index, batched, "_r")
            body = f"({left}) - ({right})" if node.op in (">=", ">") else f"({right}) - ({left})"
            scale = self.scale.get(id(node))
            if scale is not None:
                body = f"({body}) / {scale!r}"
            if self.batch is not None and not any(isinstance(n, ast.Signal) for n in ast.walk(node)):
                body = f"_full({self.batch}, {body})"
            # One generated function per predicate: the arithmetic of a sample in a single call.
            namespace = self._namespace()
            source = "\n    ".join(["def _predicate(s):", *setup_left, *setup_right, f"return {body}"])
            run_generated(source, "<stlc stream predicate>", namespace)
            return _Predicate(self, namespace["_predicate"])
        if isinstance(node, ast.BoolConst):
            return _Constant(self, sem.top if node.value else sem.bottom)
        if isinstance(node, ast.Not):
            return _Unary(self, b(node.operand), lambda v: -v)
        if isinstance(node, ast.And):
            return _Aligned(self, [b(o) for o in node.operands], sem.conj)
        if isinstance(node, ast.Or):
            return _Aligned(self, [b(o) for o in node.operands], sem.disj)
        if isinstance(node, ast.Implies):
            return _Aligned(self, [b(node.left), b(node.right)], lambda v: sem.disj([-v[0], v[1]]))
        if isinstance(node, ast.Iff):
            return _Aligned(self, [b(node.left), b(node.right)],
                            lambda v: sem.conj([sem.disj([-v[0], v[1]]), sem.disj([-v[1], v[0]])]))
        if isinstance(node, (ast.Always, ast.Eventually)):
            return _FutureWindow(self, b(node.operand), node.interval.lo, node.interval.hi,
                                 isinstance(node, ast.Eventually))
        if isinstance(node, (ast.Historically, ast.Once)):
            return _PastWindow(self, b(node.operand), node.interval.lo, node.interval.hi, isinstance(node, ast.Once))
        if isinstance(node, ast.Next):
            return _Next(self, b(node.operand))
        if isinstance(node, ast.Prev):
            return _Prev(self, b(node.operand))
        if isinstance(node, ast.Until):
            return _Until(self, b(node.left), b(node.right), node.interval.lo, node.interval.hi)
        if isinstance(node, ast.Since):
            if node.interval.hi is None and self.semantics != "standard":
                raise ValueError(f"an unbounded 'since' under {self.semantics} depends on the whole history; "
                                 "give it an interval for stream monitoring")
            return _Since(self, b(node.left), b(node.right), node.interval.lo, node.interval.hi)
        raise TypeError(f"not a resolved formula node: {type(node).__name__}")

    def _namespace(self) -> dict[str, Any]:
        names = {f"_{k}": f for k, f in self.ops.functions.items()}
        names["_full"] = lambda n, v: np.full(n, v, dtype=np.float64)
        names["_pow"] = float_pow if self.batch is None else np.power
        names["_div"] = float_div  # float code's division by a signal (array code divides with /)
        names["inf"] = math.inf  # what repr() writes for an infinite value, should one arise
        return {"__builtins__": {}, **names}
