"""Intervals in seconds (``always[0, 2s]``): turned into steps once the sampling period is known.

The rule: at sample t, a window ``[a, b]`` in seconds covers the samples whose time stamps lie in
``[t + a, t + b]``. On a trace sampled every ``dt`` seconds those are the steps ``k`` with
``a <= k dt <= b``: from ``ceil(a / dt)`` to ``floor(b / dt)`` (with a relative tolerance of
1e-9, so that ``0.3s`` at ``dt = 0.1`` is 3 steps, not 2). ``resolve_durations`` rewrites a spec's
intervals that way; the result is an ordinary spec in steps, so every stage (offline robustness,
monitors, synthesis) handles it unchanged, and a spec written in steps for the same ``dt`` gives
the same values. A window that holds no sample at that period is an error.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace

from . import ast
from .check import Spec
from ..errors import Diagnostic, StlInputError

__all__ = ["has_durations", "resolve_durations", "horizon_seconds", "past_seconds", "TOLERANCE"]

#: Relative tolerance of the step count of a bound (``b / dt`` within this of an integer is that integer).
TOLERANCE = 1e-9


def has_durations(node: ast.Node) -> bool:
    """Whether any interval of ``node`` is in seconds."""
    return any(isinstance(n, ast.Interval) and n.in_seconds for n in ast.walk(node))


#: The most steps a bound may become (as for numbers in the language: integers stay exact).
MAX_STEPS = 2**53


def _steps(interval: ast.Interval, dt: float, filename: str) -> ast.Interval:
    span = interval.span
    for bound in (interval.start, interval.end):
        if isinstance(bound, ast.Duration) and not bound.seconds / dt <= MAX_STEPS:
            raise StlInputError(Diagnostic(
                "interval", f"the bound {bound.text} is {bound.seconds / dt:g} sampling periods of {dt:g} s: more "
                f"steps than stlc counts exactly (2^53); is the sampling period right?", filename,
                span.line if span else 1, span.column if span else 1))
    lo_s = interval.start.seconds if isinstance(interval.start, ast.Duration) else 0.0
    lo = math.ceil(lo_s / dt * (1 - TOLERANCE))  # relative: 1us at a period of 10^4 s is not step 0
    end = None
    if interval.end is not None:
        hi_s = interval.end.seconds
        hi = math.floor(hi_s / dt * (1 + TOLERANCE))
        if hi < lo:
            raise StlInputError(Diagnostic(
                "interval", f"the interval [{interval.start.text or lo_s}, {interval.end.text}] holds no sample at a "
                f"sampling period of {dt:g} s (its bounds are {lo_s / dt:g} and {hi_s / dt:g} periods)",
                filename, span.line if span else 1, span.column if span else 1))
        end = ast.Number(float(hi), str(hi))
    hi_s = None if interval.end is None else interval.end.seconds
    return ast.Interval(ast.Number(float(lo), str(lo)), end, seconds=(lo_s, hi_s), span=interval.span)


def _rebuild(node: ast.Node, kids: list[ast.Node]) -> ast.Node:
    """``node`` with its children (in ``ast.children`` order) replaced by ``kids``."""
    it = iter(kids)
    changes = {}
    for f in fields(node):
        if f.name == "span":
            continue
        value = getattr(node, f.name)
        if isinstance(value, ast.Node):
            new = next(it)
            if new is not value:
                changes[f.name] = new
        elif isinstance(value, tuple) and any(isinstance(v, ast.Node) for v in value):
            items = tuple(next(it) if isinstance(v, ast.Node) else v for v in value)
            if any(a is not b for a, b in zip(items, value)):
                changes[f.name] = items
    return replace(node, **changes) if changes else node


def resolve_durations(spec: Spec, dt: float) -> Spec:
    """``spec`` with every interval in seconds turned into steps of ``dt`` seconds (the module
    docstring gives the rule); ``spec`` itself when it has none."""
    if not has_durations(spec.formula):
        return spec
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"the sampling period must be a positive number of seconds, not {dt!r}")

    def combine(node: ast.Node, kids: list[ast.Node]) -> ast.Node:
        if isinstance(node, ast.Interval):
            return _steps(node, float(dt), spec.filename) if node.in_seconds else node
        return _rebuild(node, kids)

    return replace(spec, formula=ast.fold(spec.formula, combine))


def _reach_seconds(node: ast.Node, future: bool) -> float | None:
    """How far ahead (``future``) or back a spec reads, in seconds, when all the operators that
    decide it are in seconds (a ``[0, 0]`` window in steps counts 0); None when it depends on the
    sampling period; ``inf`` for an unbounded one."""
    ops = (ast.Always, ast.Eventually, ast.Until) if future else (ast.Historically, ast.Once, ast.Since)
    step = ast.Next if future else ast.Prev

    def combine(n: ast.Node, values: list) -> float | None:
        inner = [v for c, v in zip(ast.children(n), values) if not isinstance(c, ast.Interval)]
        if any(v is None for v in inner) or isinstance(n, step):
            return None
        deepest = max(inner, default=0.0)
        if isinstance(n, ops):
            iv = n.interval
            if iv.end is None and not future:
                return math.inf
            if not iv.in_seconds:
                return deepest if iv.lo == 0 and iv.hi == 0 else None
            bound = iv.start if iv.end is None else iv.end
            return deepest + bound.seconds
        return deepest
    return ast.fold(node, combine)


def horizon_seconds(node: ast.Node) -> float | None:
    """The horizon in seconds (an unbounded future operator adds its lower bound), or None when it
    depends on the sampling period (intervals in steps, ``next``)."""
    return _reach_seconds(node, True)


def past_seconds(node: ast.Node) -> float | None:
    """The past depth in seconds (``inf`` for an unbounded past operator), or None as for the horizon."""
    return _reach_seconds(node, False)
