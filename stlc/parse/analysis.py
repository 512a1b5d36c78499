"""Static facts about resolved formulas: future horizon, past depth, the signals read."""

from __future__ import annotations

import math

from ..nesting import deep
from . import ast

__all__ = ["horizon", "past_depth", "signals_used", "unbounded_future", "unbounded_nodes"]


def _operands(node: ast.Node, values: list) -> list:
    """The children's values, less those of intervals (which are not formulas)."""
    return [v for c, v in zip(ast.children(node), values) if not isinstance(c, ast.Interval)]


def _horizon_step(node: ast.Node, values: list[int]) -> int:
    ops = _operands(node, values)
    deepest = max(ops, default=0)
    if isinstance(node, (ast.Always, ast.Eventually, ast.Until)):
        return _reach(node.interval) + deepest
    if isinstance(node, ast.Next):
        return 1 + deepest
    return deepest


def horizon(node: ast.Node) -> int:
    """The number of future samples needed to evaluate ``node`` at a time t (beyond t itself).

    Predicates need 0; ``G/F[a,b]`` add b; ``until[a,b]`` adds b over the larger side; ``next``
    adds 1; past operators add nothing (they look back, not ahead). An unbounded future operator
    (``G[a, inf)``) adds a: the least it reads; its value at t reads every later sample of the
    trace (``unbounded_future``). Linear in the size of the formula's DAG, at any depth.
    """
    return ast.fold(node, _horizon_step)


def _past_step(node: ast.Node, values: list[float]) -> float:
    deepest = max(_operands(node, values), default=0)
    if isinstance(node, (ast.Historically, ast.Once, ast.Since)):
        hi = node.interval.hi if node.interval is not None else None
        return (math.inf if hi is None else hi) + deepest
    if isinstance(node, ast.Prev):
        return 1 + deepest
    return deepest


def past_depth(node: ast.Node) -> float:
    """The number of past samples needed at time t; ``math.inf`` for an unbounded past operator.

    ``H/O[a,b]`` add b, ``since[a,b]`` adds b over the larger side, ``prev`` adds 1.
    """
    return ast.fold(node, _past_step)


def _lag_step(node: ast.Node, values: list[float]) -> float:
    deepest = max(_operands(node, values), default=0)
    if isinstance(node, (ast.Historically, ast.Once, ast.Since)):
        hi = node.interval.hi if node.interval is not None else None
        lo = node.interval.lo if node.interval is not None else 0
        return (lo if hi is None else hi) + deepest
    if isinstance(node, ast.Prev):
        return 1 + deepest
    return deepest


def past_lag(node: ast.Node) -> int:
    """How many samples after it a sample can still first change the value at ``t`` through past
    operators: ``past_depth``, except that an unbounded ``H/O/since[a, inf)`` adds its ``a`` (its
    window reaches back to the start, so from ``a`` samples on it holds every later one)."""
    return int(ast.fold(node, _lag_step))


def _reach(interval: ast.Interval | None) -> int:
    """How far ahead a future operator must read: its upper bound, or its lower one when unbounded."""
    assert interval is not None, "future operators have an interval after checking"
    return interval.lo if interval.hi is None else interval.hi


def unbounded_nodes(node: ast.Node) -> list[ast.Node]:
    """The future operators of ``node`` without an upper bound (``always p``, ``p until[a, inf) q``)."""
    return [n for n in ast.walk(node) if isinstance(n, (ast.Always, ast.Eventually, ast.Until))
            and n.interval is not None and n.interval.end is None]


def unbounded_future(node: ast.Node) -> bool:
    """Whether the value of ``node`` at t depends on every sample from t to the end of the trace."""
    return bool(unbounded_nodes(node))


def signals_used(node: ast.Node) -> tuple[str, ...]:
    """Names of the signals that ``node`` reads, in order of first use."""
    seen: dict[str, None] = {}
    for n in ast.walk(node):
        if isinstance(n, ast.Signal):
            seen.setdefault(n.name)
    return tuple(seen)


Range = tuple[float, float]


def _mul(a: Range, b: Range) -> Range:
    products = []
    for x in a:
        for y in b:
            p = x * y
            products.append(0.0 if math.isnan(p) else p)  # inf * 0: the bound 0 is attained
    return min(products), max(products)


def _value_range(node: ast.Node, ranges: dict[str, Range]) -> Range:
    """Bounds of a resolved arithmetic expression over the signals' ``ranges`` (interval arithmetic).

    Signals missing from ``ranges`` are unbounded. The bounds are sound, not always tight.
    """
    inf = math.inf
    if isinstance(node, ast.Number):
        return node.value, node.value
    if isinstance(node, ast.Constant):
        return node.value, node.value
    if isinstance(node, ast.Signal):
        return ranges.get(node.name, (-inf, inf))
    if isinstance(node, ast.Ref):
        return _value_range(node.body, ranges)
    if isinstance(node, ast.Neg):
        lo, hi = _value_range(node.operand, ranges)
        return -hi, -lo
    if isinstance(node, ast.BinOp):
        a = _value_range(node.left, ranges)
        b = _value_range(node.right, ranges)
        if node.op == "+":
            return a[0] + b[0], a[1] + b[1]
        if node.op == "-":
            return a[0] - b[1], a[1] - b[0]
        if node.op == "*":
            return _mul(a, b)
        if node.op == "/":
            if b[0] <= 0 <= b[1]:
                return -inf, inf
            return _mul(a, (1 / b[1], 1 / b[0]))
        return _power_range(a, b)
    if isinstance(node, ast.Builtin):
        args = [_value_range(x, ranges) for x in node.args]
        lo, hi = args[0]
        f = node.func
        if f == "abs":
            if lo >= 0:
                return lo, hi
            if hi <= 0:
                return -hi, -lo
            return 0.0, max(-lo, hi)
        if f == "sqrt":
            return math.sqrt(max(lo, 0.0)), math.sqrt(max(hi, 0.0))
        if f == "exp":
            return _safe(math.exp, lo), _safe(math.exp, hi)
        if f == "log":
            return (math.log(lo) if lo > 0 else -inf), (math.log(hi) if hi > 0 else -inf)
        if f in ("sin", "cos"):
            return -1.0, 1.0
        if f == "min":
            return min(r[0] for r in args), min(r[1] for r in args)
        if f == "max":
            return max(r[0] for r in args), max(r[1] for r in args)
        if f == "hypot":
            mags = [_value_range(ast.Builtin("abs", (x,)), ranges) for x in node.args]
            return math.hypot(mags[0][0], mags[1][0]), math.hypot(mags[0][1], mags[1][1])
    return -inf, inf


def _safe(f, v: float) -> float:
    try:
        return f(v)
    except OverflowError:
        return math.inf


def _power_range(base: Range, exponent: Range) -> Range:
    inf = math.inf
    if exponent[0] != exponent[1]:
        return -inf, inf
    p = exponent[0]
    lo, hi = base
    if p == 0:
        return 1.0, 1.0
    if float(p).is_integer():
        n = int(p)
        if n > 0 and n % 2 == 0:
            m_lo = 0.0 if lo <= 0 <= hi else min(abs(lo), abs(hi))
            return _safe(lambda v: v ** n, m_lo), _safe(lambda v: v ** n, max(abs(lo), abs(hi)))
        if n > 0:
            return _safe(lambda v: v ** n, lo) if lo > -inf else -inf, _safe(lambda v: v ** n, hi)
    if lo > 0 and p > 0:
        return lo ** p, _safe(lambda v: v ** p, hi)
    if lo > 0 and p < 0:
        return (hi ** p if hi < inf else 0.0), lo ** p
    return -inf, inf


value_range = deep(_value_range)
