"""Where a verdict is decided: the predicate and the time step whose value the robustness is.

Under the standard (max/min) semantics the robustness at t is always the value of one predicate
at one step: ``min`` and ``max`` return one of their inputs. ``explain`` follows that value down
the formula from the top: at a conjunction into the operand that attains the minimum, at
``always`` to the step of the window where it is attained, at ``until`` to the term that attains
the maximum and then to its ``right`` side or to the step of ``left`` that bounds it; ties go to
the first operand and the earliest step. The result names the predicate, the step, its value
(the robustness itself: the predicate's own value, negated under an odd number of negations),
the signals it reads with their values there, and the operators and named formulas passed.
(The AGM and smooth semantics blend many values; they have no single witness.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..parse import ast
from ..parse.analysis import signals_used
from ..parse.ast import is_formula
from ..parse.format import format_node
from .module import Robustness

__all__ = ["Explanation", "explain"]


@dataclass(frozen=True)
class Explanation:
    """The predicate (formatted) that attains the robustness at ``step``, and how it was reached."""

    predicate: str
    step: int
    value: float
    signals: tuple[tuple[str, float], ...]  # the signals the predicate reads, at ``step``
    inside: tuple[str, ...]  # the temporal operators and named formulas above it, outermost first
    line: int | None = None  # the predicate's line and column in the spec file
    column: int | None = None
    negated: bool = False  # under an odd number of negations: its own robustness is ``-value``

    @property
    def counted(self) -> str:
        """The predicate as it counts toward the verdict: ``not (y >= 1.5)`` under a negation."""
        return f"not ({self.predicate})" if self.negated else self.predicate

    def to_json(self) -> dict[str, Any]:
        return {"predicate": self.predicate, "negated": self.negated, "step": self.step, "value": self.value,
                "signals": dict(self.signals), "inside": list(self.inside), "line": self.line, "column": self.column}


def _head(node: ast.Node) -> str:
    """An operator as written, without its operands: ``always[0, 20]``, ``until[0, inf)``."""
    word = {ast.Always: "always", ast.Eventually: "eventually", ast.Historically: "historically",
            ast.Once: "once", ast.Until: "until", ast.Since: "since", ast.Next: "next", ast.Prev: "prev"}[type(node)]
    interval = getattr(node, "interval", None)
    if interval is None:
        return word
    if interval.seconds is not None:  # written in seconds: shown so
        lo_s, hi_s = interval.seconds
        return f"{word}[{lo_s:g} s, " + ("inf)" if hi_s is None else f"{hi_s:g} s]")
    hi = "inf)" if interval.hi is None else f"{interval.hi}]"
    return f"{word}[{interval.lo}, {hi}"


def _first(values: np.ndarray, target: float) -> int:
    """The first index where ``values`` equals ``target`` (min and max return an input exactly)."""
    hits = np.flatnonzero(values == target)
    return int(hits[0]) if hits.size else int(np.argmin(np.abs(values - target)))


def explain(robustness: Robustness, trace: Any, t: int = 0) -> Explanation | None:
    """The witness of the robustness at step ``t`` of one trace (``robustness`` must be standard);
    None when it is a constant (``true``, a window that starts before the trace)."""
    if robustness.semantics.name != "standard":
        raise ValueError("explanations follow min and max: they exist for the standard semantics only")
    signals, samples = robustness.node_signals(trace)
    value = lambda node: signals[id(node)]  # noqa: E731
    inside: list[str] = []
    node, step, negated = robustness.spec.formula, t, False
    while True:
        if isinstance(node, ast.Ref):
            if is_formula(node.body):
                inside.append(format_node(node))  # a named formula: 'C', 'box(7, 9, 7, 9)'
            node = node.body
            continue
        if isinstance(node, ast.Predicate):
            break
        if isinstance(node, ast.BoolConst):
            return None
        here = float(value(node)[step])
        if isinstance(node, ast.Not):
            node, negated = node.operand, not negated
        elif isinstance(node, (ast.And, ast.Or, ast.Implies)):
            parts = list(node.operands) if isinstance(node, (ast.And, ast.Or)) else [node.left, node.right]
            signs = [1.0] * len(parts) if not isinstance(node, ast.Implies) else [-1.0, 1.0]
            got = np.array([s * float(value(p)[step]) for p, s in zip(parts, signs)])
            k = _first(got, here)
            node, negated = parts[k], negated != (signs[k] < 0)
        elif isinstance(node, ast.Iff):
            a, b = float(value(node.left)[step]), float(value(node.right)[step])
            one, two = max(-a, b), max(-b, a)  # (a -> b) and (b -> a)
            if one <= two:
                node, flip = (node.left, True) if -a >= b else (node.right, False)
            else:
                node, flip = (node.right, True) if -b >= a else (node.left, False)
            negated = negated != flip
        elif isinstance(node, (ast.Always, ast.Eventually)):
            inside.append(_head(node))
            child = value(node.operand)
            lo, hi = node.interval.lo, node.interval.hi
            end = len(child) - 1 if hi is None else step + hi
            window = child[step + lo: end + 1]
            step = step + lo + _first(window, here)
            node = node.operand
        elif isinstance(node, (ast.Historically, ast.Once)):
            inside.append(_head(node))
            child = value(node.operand)
            lo, hi = node.interval.lo, node.interval.hi
            first = 0 if hi is None else max(0, step - hi)
            if step - lo < first:
                return None
            step = first + _first(child[first: step - lo + 1], here)
            node = node.operand
        elif isinstance(node, ast.Next):
            inside.append(_head(node))
            node, step = node.operand, step + 1
        elif isinstance(node, ast.Prev):
            inside.append(_head(node))
            if step == 0:
                return None
            node, step = node.operand, step - 1
        elif isinstance(node, (ast.Until, ast.Since)):
            inside.append(_head(node))
            left, right = value(node.left), value(node.right)
            lo, hi = node.interval.lo, node.interval.hi
            if isinstance(node, ast.Until):
                last = min(len(left), len(right)) - 1 if hi is None else step + hi
                ends = range(step + lo, last + 1)
                between = lambda tp: left[step:tp]  # noqa: E731
                offset = lambda tp: step  # noqa: E731
            else:
                first = 0 if hi is None else max(0, step - hi)
                ends = range(first, step - lo + 1)
                between = lambda tp: left[tp + 1: step + 1]  # noqa: E731
                offset = lambda tp: tp + 1  # noqa: E731
            terms = [min([float(right[tp])] + ([float(between(tp).min())] if len(between(tp)) else [])) for tp in ends]
            if not terms:
                return None
            tp = list(ends)[_first(np.array(terms), here)]
            if float(right[tp]) == here or not len(between(tp)):
                node, step = node.right, tp
            else:
                node, step = node.left, offset(tp) + _first(between(tp), here)
        else:
            raise TypeError(f"not a resolved formula node: {type(node).__name__}")
    names = signals_used(node)
    index = robustness.signal_index
    read = tuple((n, float(samples[step, index[n]])) for n in names) if step < len(samples) else ()
    span = node.span
    own = float(value(node)[step])
    return Explanation(format_node(node), step, -own if negated else own, read, tuple(inside),
                       span.line if span else None, span.column if span else None, negated)
