"""An independent brute-force evaluator written from the definitions, for testing only.

Plain Python floats and loops, one time point at a time: no windows, no scans, no torch. Each
semantics is a pair of n-ary ``conj``/``disj`` functions and the values of ``true``/``false``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

from stlc.parse import ast

Values = Sequence[float]


@dataclass(frozen=True)
class RefSemantics:
    conj: Callable[[Values], float]
    top: float
    bottom: float

    def disj(self, values: Values) -> float:
        return -self.conj([-v for v in values])


def _agm_conj(values: Values, shifted: bool) -> float:
    m = len(values)
    if all(v > 0 for v in values):
        if shifted:  # (prod (1 + r_i))^(1/m) - 1
            return math.exp(math.fsum(math.log(1 + v) for v in values) / m) - 1
        return math.exp(math.fsum(math.log(v) for v in values) / m)  # (prod r_i)^(1/m)
    return math.fsum(min(v, 0.0) for v in values) / m


def _soft_conj(values: Values, tau: float) -> float:
    finite = [v for v in values if v != math.inf]
    if not finite:
        return math.inf
    low = min(finite)
    if low == -math.inf:
        return -math.inf
    return low - math.log(math.fsum(math.exp(-tau * (v - low)) for v in finite)) / tau


STANDARD = RefSemantics(min, math.inf, -math.inf)
AGM = RefSemantics(lambda v: _agm_conj(v, True), 1.0, -1.0)
AGM_UNSHIFTED = RefSemantics(lambda v: _agm_conj(v, False), 1.0, -1.0)


def smooth(tau: float) -> RefSemantics:
    return RefSemantics(lambda v: _soft_conj(v, tau), math.inf, -math.inf)


def reference(name: str, temperature: float = 10.0) -> RefSemantics:
    return {"standard": STANDARD, "agm": AGM, "agm-unshifted": AGM_UNSHIFTED}.get(name) or smooth(temperature)


def expr_value(node: ast.Node, trace: dict[str, Values], t: int) -> float:
    if isinstance(node, (ast.Number, ast.Constant)):
        return node.value
    if isinstance(node, ast.Signal):
        return trace[node.name][t]
    if isinstance(node, ast.Ref):
        return expr_value(node.body, trace, t)
    if isinstance(node, ast.Neg):
        return -expr_value(node.operand, trace, t)
    if isinstance(node, ast.BinOp):
        a, b = expr_value(node.left, trace, t), expr_value(node.right, trace, t)
        if node.op == "+":
            return a + b
        if node.op == "-":
            return a - b
        if node.op == "*":
            return a * b
        if node.op == "/":
            return a / b
        return a ** b
    if isinstance(node, ast.Builtin):
        args = [expr_value(a, trace, t) for a in node.args]
        if node.func == "min":
            return min(args)
        if node.func == "max":
            return max(args)
        if node.func == "hypot":
            return math.hypot(*args)
        return {"abs": abs, "sqrt": math.sqrt, "exp": math.exp, "log": math.log, "sin": math.sin,
                "cos": math.cos}[node.func](args[0])
    raise TypeError(type(node).__name__)


def _ahead(node: ast.Node) -> int:
    """How many samples after t the value at t needs (an unbounded window: its lower bound)."""
    if isinstance(node, ast.Ref):
        return _ahead(node.body)
    inner = max((_ahead(c) for c in ast.children(node) if not isinstance(c, ast.Interval)), default=0)
    if isinstance(node, (ast.Always, ast.Eventually, ast.Until)):
        return inner + (node.interval.lo if node.interval.hi is None else node.interval.hi)
    return inner + 1 if isinstance(node, ast.Next) else inner


def _last(node: ast.Node, trace: dict[str, Values]) -> int:
    """The last time at which ``node`` is defined on ``trace``: what it needs ahead must fit."""
    return len(next(iter(trace.values()))) - 1 - _ahead(node)


def rho(node: ast.Node, trace: dict[str, Values], t: int, sem: RefSemantics, scale=None) -> float:
    """Robustness of ``node`` at time ``t`` (``scale``: optional predicate -> divisor)."""
    r = lambda n, u: rho(n, trace, u, sem, scale)  # noqa: E731
    if isinstance(node, ast.Ref):
        return r(node.body, t)
    if isinstance(node, ast.BoolConst):
        return sem.top if node.value else sem.bottom
    if isinstance(node, ast.Predicate):
        left, right = expr_value(node.left, trace, t), expr_value(node.right, trace, t)
        value = left - right if node.op in (">", ">=") else right - left
        return value / scale(node) if scale is not None else value
    if isinstance(node, ast.Not):
        return -r(node.operand, t)
    if isinstance(node, ast.And):
        return sem.conj([r(o, t) for o in node.operands])
    if isinstance(node, ast.Or):
        return sem.disj([r(o, t) for o in node.operands])
    if isinstance(node, ast.Implies):
        return sem.disj([-r(node.left, t), r(node.right, t)])
    if isinstance(node, ast.Iff):
        a, b = r(node.left, t), r(node.right, t)
        return sem.conj([sem.disj([-a, b]), sem.disj([-b, a])])
    if isinstance(node, (ast.Always, ast.Eventually)):
        # Unbounded: every later time at which the operand is defined (its horizon fits the trace).
        hi = _last(node.operand, trace) - t if node.interval.hi is None else node.interval.hi
        values = [r(node.operand, t + k) for k in range(node.interval.lo, hi + 1)]
        return sem.conj(values) if isinstance(node, ast.Always) else sem.disj(values)
    if isinstance(node, (ast.Historically, ast.Once)):
        hi = t if node.interval.hi is None else node.interval.hi
        times = [t - k for k in range(node.interval.lo, min(hi, t) + 1)]  # the offsets that stay in the trace
        if isinstance(node, ast.Historically):
            return sem.conj([r(node.operand, u) for u in times]) if times else sem.top
        return sem.disj([r(node.operand, u) for u in times]) if times else sem.bottom
    if isinstance(node, ast.Next):
        return r(node.operand, t + 1)
    if isinstance(node, ast.Prev):
        return sem.top if t == 0 else r(node.operand, t - 1)
    if isinstance(node, ast.Until):
        terms = []
        end = (min(_last(node.left, trace), _last(node.right, trace)) if node.interval.hi is None
               else t + node.interval.hi)
        for tp in range(t + node.interval.lo, end + 1):
            right = r(node.right, tp)
            lefts = [r(node.left, u) for u in range(t, tp)]
            terms.append(sem.conj([right, sem.conj(lefts)]) if lefts else right)
        return sem.disj(terms)
    if isinstance(node, ast.Since):
        hi = t if node.interval.hi is None else node.interval.hi
        terms = []
        for tp in range(max(t - hi, 0), t - node.interval.lo + 1):
            right = r(node.right, tp)
            lefts = [r(node.left, u) for u in range(tp + 1, t + 1)]
            terms.append(sem.conj([right, sem.conj(lefts)]) if lefts else right)
        return sem.disj(terms) if terms else sem.bottom
    raise TypeError(type(node).__name__)


def conj(pairs: list[tuple[float, float]]) -> tuple[float, float]:
    """Bounds of a max/min conjunction of bounded values (empty: +inf)."""
    return (min(p[0] for p in pairs), min(p[1] for p in pairs)) if pairs else (math.inf, math.inf)


def disj(pairs: list[tuple[float, float]]) -> tuple[float, float]:
    """Bounds of a max/min disjunction of bounded values (empty: -inf)."""
    return (max(p[0] for p in pairs), max(p[1] for p in pairs)) if pairs else (-math.inf, -math.inf)


def neg(pair: tuple[float, float]) -> tuple[float, float]:
    """Bounds of a negation: [lo, hi] -> [-hi, -lo]."""
    return -pair[1], -pair[0]


#: The Boolean connectives: pointwise on bounds (``boolean``).
BOOLEAN = (ast.Not, ast.And, ast.Or, ast.Implies, ast.Iff)


def boolean(node: ast.Node, at: Callable[[ast.Node], tuple[float, float]]) -> tuple[float, float]:
    """Bounds of a Boolean connective from its operands' bounds at the same time (``at(operand)``)."""
    if isinstance(node, ast.Not):
        return neg(at(node.operand))
    if isinstance(node, ast.And):
        return conj([at(o) for o in node.operands])
    if isinstance(node, ast.Or):
        return disj([at(o) for o in node.operands])
    if isinstance(node, ast.Implies):
        return disj([neg(at(node.left)), at(node.right)])
    a, b = at(node.left), at(node.right)
    return conj([disj([neg(a), b]), disj([neg(b), a])])


def rho_bounds(node: ast.Node, predicate: Callable[[ast.Predicate, int], tuple[float, float]], t: int,
               length: int) -> tuple[float, float]:
    """Lower and upper bounds of the standard robustness of ``node`` at ``t`` on a trace of
    ``length`` samples whose predicate ``p`` at time ``u`` lies in ``predicate(p, u)``: interval
    arithmetic through max/min, one time point at a time (negation swaps the bounds)."""
    r = lambda n, u: rho_bounds(n, predicate, u, length)  # noqa: E731

    if isinstance(node, ast.Ref):
        return r(node.body, t)
    if isinstance(node, ast.BoolConst):
        v = math.inf if node.value else -math.inf
        return v, v
    if isinstance(node, ast.Predicate):
        return predicate(node, t)
    if isinstance(node, BOOLEAN):
        return boolean(node, lambda n: r(n, t))
    if isinstance(node, (ast.Always, ast.Eventually)):
        hi = (length - 1 - _ahead(node.operand) - t) if node.interval.hi is None else node.interval.hi
        pairs = [r(node.operand, t + k) for k in range(node.interval.lo, hi + 1)]
        return conj(pairs) if isinstance(node, ast.Always) else disj(pairs)
    if isinstance(node, (ast.Historically, ast.Once)):
        hi = t if node.interval.hi is None else node.interval.hi
        pairs = [r(node.operand, t - k) for k in range(node.interval.lo, min(hi, t) + 1)]
        return conj(pairs) if isinstance(node, ast.Historically) else disj(pairs)
    if isinstance(node, ast.Next):
        return r(node.operand, t + 1)
    if isinstance(node, ast.Prev):
        return (math.inf, math.inf) if t == 0 else r(node.operand, t - 1)
    if isinstance(node, ast.Until):
        end = (length - 1 - max(_ahead(node.left), _ahead(node.right)) if node.interval.hi is None
               else t + node.interval.hi)
        terms = [conj([r(node.right, s)] + [r(node.left, u) for u in range(t, s)])
                 for s in range(t + node.interval.lo, end + 1)]
        return disj(terms)
    if isinstance(node, ast.Since):
        hi = t if node.interval.hi is None else node.interval.hi
        terms = [conj([r(node.right, s)] + [r(node.left, u) for u in range(s + 1, t + 1)])
                 for s in range(max(t - hi, 0), t - node.interval.lo + 1)]
        return disj(terms)
    raise TypeError(type(node).__name__)


def rho_end(node: ast.Node, predicate: Callable[[ast.Predicate, int], tuple[float, float]], t: int, known: int,
            end: str = "interval", far: int | None = None) -> tuple[float, float]:
    """The standard robustness of ``node`` at ``t`` on a trace whose last real sample is ``known - 1``,
    under an end policy (``stlc.compile.ends``), from the definitions, one time point at a time.
    ``predicate(p, u)`` bounds the predicate at sample ``u`` (a real sample: its value twice).

    ``interval``: bounded windows read on past the last sample; an unbounded future operator at t
    reads to the last sample when its window starts by then, else a long continuation, up to sample
    ``far`` (default ``known + 40``: after the last sample the values repeat, so any longer one gives
    the same). ``truncate``: every window cut at the last sample, an empty one its operator's
    identity."""
    far = known + 40 if far is None else far
    r = lambda n, u: rho_end(n, predicate, u, known, end, far)  # noqa: E731
    inf = math.inf
    last = known - 1

    def reach(lo: int, hi: int | None) -> int:
        """The last step a future window at t reads."""
        if end == "truncate":
            return last if hi is None else min(t + hi, last)
        if hi is None:
            return last if t + lo <= last else far
        return t + hi

    if isinstance(node, ast.Ref):
        return r(node.body, t)
    if isinstance(node, ast.BoolConst):
        v = inf if node.value else -inf
        return v, v
    if isinstance(node, ast.Predicate):
        assert end == "interval" or t < known, "truncate never reads after the last sample"
        return predicate(node, t)
    if isinstance(node, BOOLEAN):
        return boolean(node, lambda n: r(n, t))
    if isinstance(node, (ast.Always, ast.Eventually)):
        lo = node.interval.lo
        pairs = [r(node.operand, u) for u in range(t + lo, reach(lo, node.interval.hi) + 1)]
        return conj(pairs) if isinstance(node, ast.Always) else disj(pairs)
    if isinstance(node, (ast.Historically, ast.Once)):
        hi = t if node.interval.hi is None else node.interval.hi
        pairs = [r(node.operand, t - k) for k in range(node.interval.lo, min(hi, t) + 1)]
        return conj(pairs) if isinstance(node, ast.Historically) else disj(pairs)
    if isinstance(node, ast.Next):
        if end == "truncate" and t + 1 > last:
            return inf, inf
        return r(node.operand, t + 1)
    if isinstance(node, ast.Prev):
        return (inf, inf) if t == 0 else r(node.operand, t - 1)
    if isinstance(node, ast.Until):
        lo = node.interval.lo
        terms = [conj([r(node.right, s)] + [r(node.left, u) for u in range(t, s)])
                 for s in range(t + lo, reach(lo, node.interval.hi) + 1)]
        return disj(terms)
    if isinstance(node, ast.Since):
        hi = t if node.interval.hi is None else node.interval.hi
        terms = [conj([r(node.right, s)] + [r(node.left, u) for u in range(s + 1, t + 1)])
                 for s in range(max(t - hi, 0), t - node.interval.lo + 1)]
        return disj(terms)
    raise TypeError(type(node).__name__)


def static_range(node: ast.Node, bounds: Callable[[ast.Predicate], tuple[float, float]]) -> tuple[float, float]:
    """Bounds of ``node`` at a sample nothing is known of: its predicates' bounds through negations,
    and every temporal operator's identity too (its window may hold no sample)."""
    inf = math.inf
    r = lambda n: static_range(n, bounds)  # noqa: E731
    if isinstance(node, ast.Ref):
        return r(node.body)
    if isinstance(node, ast.Predicate):
        return bounds(node)
    if isinstance(node, ast.BoolConst):
        return (inf, inf) if node.value else (-inf, -inf)
    if isinstance(node, ast.Not):
        lo, hi = r(node.operand)
        return -hi, -lo
    kids = [c for c in ast.children(node) if ast.is_formula(c)]
    pairs = [r(c) for c in kids]
    if isinstance(node, ast.Implies):
        pairs[0] = (-pairs[0][1], -pairs[0][0])
    if isinstance(node, ast.Iff):
        pairs += [(-hi, -lo) for lo, hi in pairs]
    lo, hi = min(p[0] for p in pairs), max(p[1] for p in pairs)
    # a window from its own sample on holds that sample; one that starts later may hold none
    iv = getattr(node, "interval", None)
    empty = isinstance(node, (ast.Prev, ast.Next)) or (
        iv is not None and ((iv.seconds[0] > 0) if iv.seconds is not None else iv.lo > 0))
    if empty and isinstance(node, (ast.Always, ast.Historically, ast.Prev, ast.Next)):
        hi = inf  # an empty window (or prev at 0) is +inf
    if empty and isinstance(node, (ast.Eventually, ast.Once, ast.Until, ast.Since)):
        lo = -inf
    return lo, hi


def rho_stamps(node: ast.Node, predicate: Callable[[ast.Predicate, int], float],
               bounds: Callable[[ast.Predicate], tuple[float, float]], t: int, stamps: Sequence[int],
               end: str = "interval") -> tuple[float, float]:
    """The standard robustness bounds of ``node`` at sample ``t`` of a trace with time stamps
    ``stamps`` (integer nanoseconds), from the definitions: a window in seconds at t holds the
    samples whose stamps lie in [stamps[t] + a, stamps[t] + b] (past: [stamps[t] - b, stamps[t] - a]),
    a window in steps the samples t + a .. t + b; an empty one is its operator's identity. Under
    ``interval`` a future window past the last sample may also hold unknown samples: in seconds any
    number (none included), in steps certainly; each anywhere in the operand's ``static_range``.
    ``truncate``: nothing past the last sample."""
    inf = math.inf
    n = len(stamps)
    r = lambda m, u: rho_stamps(m, predicate, bounds, u, stamps, end)  # noqa: E731

    def members(iv: ast.Interval, future: bool) -> tuple[list[int], bool, bool]:
        """The window's real samples, whether it runs past the last one, and whether the samples
        past it certainly exist (a window in steps)."""
        if iv.seconds is not None:
            a = round(iv.seconds[0] * 1e9)
            b = None if iv.seconds[1] is None else round(iv.seconds[1] * 1e9)
            if future:
                js = [j for j in range(t, n) if stamps[j] >= stamps[t] + a and (b is None or stamps[j] <= stamps[t] + b)]
                return js, b is not None and stamps[t] + b > stamps[-1], False
            js = [j for j in range(0, t + 1) if stamps[j] <= stamps[t] - a and (b is None or stamps[j] >= stamps[t] - b)]
            return js, False, False
        a, b = iv.lo, iv.hi
        if future:
            last = n - 1 if b is None else min(t + b, n - 1)
            return list(range(t + a, last + 1)), b is not None and t + b > n - 1, True
        first = 0 if b is None else max(t - b, 0)
        return list(range(first, t - a + 1)), False, False

    if isinstance(node, ast.Ref):
        return r(node.body, t)
    if isinstance(node, ast.BoolConst):
        v = inf if node.value else -inf
        return v, v
    if isinstance(node, ast.Predicate):
        v = predicate(node, t)
        return v, v
    if isinstance(node, BOOLEAN):
        return boolean(node, lambda n: r(n, t))
    if isinstance(node, ast.Next):
        if t + 1 < n:
            return r(node.operand, t + 1)
        return (inf, inf) if end == "truncate" else static_range(node.operand, bounds)
    if isinstance(node, ast.Prev):
        return (inf, inf) if t == 0 else r(node.operand, t - 1)
    if isinstance(node, (ast.Always, ast.Eventually, ast.Historically, ast.Once)):
        future = isinstance(node, (ast.Always, ast.Eventually))
        js, past_end, certain = members(node.interval, future)
        pairs = [r(node.operand, j) for j in js]
        combine = conj if isinstance(node, (ast.Always, ast.Historically)) else disj
        value = combine(pairs)
        if past_end and end == "interval":
            unknown = static_range(node.operand, bounds)
            with_unknown = combine(pairs + [unknown])
            value = with_unknown if certain else (min(value[0], with_unknown[0]), max(value[1], with_unknown[1]))
        return value
    if isinstance(node, (ast.Until, ast.Since)):
        future = isinstance(node, ast.Until)
        js, past_end, certain = members(node.interval, future)
        terms = []
        for s in js:
            between = range(t, s) if future else range(s + 1, t + 1)
            terms.append(conj([r(node.right, s)] + [r(node.left, u) for u in between]))
        value = disj(terms)
        if past_end and end == "interval":
            value = (value[0], max(value[1], static_range(node.right, bounds)[1]))
        return value
    raise TypeError(type(node).__name__)
