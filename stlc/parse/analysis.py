"""Static facts about resolved formulas: future horizon, past depth, the signals read."""

from __future__ import annotations

import math
from functools import lru_cache

from . import ast

__all__ = ["horizon", "past_depth", "signals_used"]


@lru_cache(maxsize=4096)
def horizon(node: ast.Node) -> int:
    """The number of future samples needed to evaluate ``node`` at a time t (beyond t itself).

    Predicates need 0; ``G/F[a,b]`` add b; ``until[a,b]`` adds b over the larger side; ``next``
    adds 1; past operators add nothing (they look back, not ahead).
    """
    if isinstance(node, ast.Ref):
        return horizon(node.body)
    if isinstance(node, (ast.Always, ast.Eventually)):
        return _hi(node.interval) + horizon(node.operand)
    if isinstance(node, ast.Until):
        return _hi(node.interval) + max(horizon(node.left), horizon(node.right))
    if isinstance(node, ast.Next):
        return 1 + horizon(node.operand)
    return max((horizon(c) for c in ast.children(node) if not isinstance(c, ast.Interval)), default=0)


@lru_cache(maxsize=4096)
def past_depth(node: ast.Node) -> float:
    """The number of past samples needed at time t; ``math.inf`` for an unbounded past operator.

    ``H/O[a,b]`` add b, ``since[a,b]`` adds b over the larger side, ``prev`` adds 1.
    """
    if isinstance(node, ast.Ref):
        return past_depth(node.body)
    if isinstance(node, (ast.Historically, ast.Once)):
        hi = node.interval.hi if node.interval is not None else None
        return (math.inf if hi is None else hi) + past_depth(node.operand)
    if isinstance(node, ast.Since):
        hi = node.interval.hi if node.interval is not None else None
        return (math.inf if hi is None else hi) + max(past_depth(node.left), past_depth(node.right))
    if isinstance(node, ast.Prev):
        return 1 + past_depth(node.operand)
    return max((past_depth(c) for c in ast.children(node) if not isinstance(c, ast.Interval)), default=0)


def _hi(interval: ast.Interval | None) -> int:
    assert interval is not None and interval.hi is not None, "future operators are bounded after checking"
    return interval.hi


def signals_used(node: ast.Node) -> tuple[str, ...]:
    """Names of the signals that ``node`` reads, in order of first use."""
    seen: dict[str, None] = {}
    for n in ast.walk(node):
        if isinstance(n, ast.Signal):
            seen.setdefault(n.name)
    return tuple(seen)
