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
from typing import TYPE_CHECKING, Any

import numpy as np

from ..parse import ast
from ..parse.analysis import signals_used
from ..parse.ast import is_formula
from ..parse.format import format_node

if TYPE_CHECKING:
    from .module import Robustness

__all__ = ["Explanation", "explain", "explain_bound", "explain_stamped"]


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
    #: the step is after the trace's last sample: the predicate's value there is a bound over the ranges
    unknown: bool = False
    #: the outermost window on the way down that reads past the last sample: (operator, its step, its last step)
    past_end: tuple[str, int, int] | None = None

    @property
    def counted(self) -> str:
        """The predicate as it counts toward the verdict: ``not (y >= 1.5)`` under a negation."""
        return f"not ({self.predicate})" if self.negated else self.predicate

    def to_json(self) -> dict[str, Any]:
        out = {"predicate": self.predicate, "negated": self.negated, "step": self.step, "value": self.value,
               "signals": dict(self.signals), "inside": list(self.inside), "line": self.line, "column": self.column}
        if self.unknown:
            out["after_end"] = True
        if self.past_end is not None:
            out["past_end"] = {"operator": self.past_end[0], "step": self.past_end[1], "reads_to": self.past_end[2]}
        return out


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
    return _walk(robustness, lambda node, negated: signals[id(node)], samples, t, None, False)


def explain_bound(robustness: Any, trace: Any, t: int = 0, bound: int = 0) -> Explanation | None:
    """The witness of the lower (``bound=0``) or upper (1) bound of the robustness at step ``t`` of a
    whole recorded trace under an end policy (``robustness`` an ``EndRobustness``, standard): the
    predicate and step whose bound it is, which may be after the trace's last sample, and the
    outermost window on the way that reads past the end."""
    if robustness.semantics.name != "standard":
        raise ValueError("explanations follow min and max: they exist for the standard semantics only")
    signals, samples = robustness.node_bounds(trace)
    # under a negation the bound swaps: the lower bound of 'not p' is minus the upper bound of p
    return _walk(robustness, lambda node, negated: signals[id(node)][bound ^ negated], samples, t, len(samples),
                 robustness.end == "truncate")


def explain_stamped(stamped: Any, samples: np.ndarray, t: int = 0, bound: int = 0) -> Explanation | None:
    """``explain_bound`` for a trace with irregular stamps, after ``stamped.at`` (a
    ``StampedRobustness``): windows as the stamps place them. None where the bound is not a real
    sample's value (a window past the last stamp gives it)."""
    signals = stamped.node_bounds()
    return _walk(stamped, lambda node, negated: signals[id(node)][bound ^ negated], samples, t, None, False,
                 stamped.window)


def _walk(robustness: Any, values: Any, samples: np.ndarray, t: int, known: int | None,
          cut: bool, ranges: Any = None) -> Explanation | None:
    """Follow the value at ``t`` down the formula; ``values(node, negated)`` is a node's signal
    (under a negation: the bound that counts). ``known``: the number of real samples, where a whole
    trace's end decides what the windows read (``stlc.compile.ends``); ``cut``: windows cut there.
    ``ranges(node, step)``: a window's first and last sample where stamps place them (then a bound
    no real sample of the window attains has no witness: None)."""
    inside: list[str] = []
    node, step, negated = robustness.spec.formula, t, False
    past_end: tuple[str, int, int] | None = None

    def reaches(lo: int, hi: int | None, length: int) -> int:
        """The last step of a future window at ``step``."""
        if known is None:
            return length - 1 if hi is None else step + hi
        if hi is None:
            return known - 1 if step + lo <= known - 1 else length - 1
        return min(step + hi, known - 1) if cut else step + hi

    def pick(window: np.ndarray, here: float) -> int | None:
        """The first index of ``window`` that attains ``here`` (by stamps: exactly, else None)."""
        if ranges is not None and not np.any(window == here):
            return None
        return _first(window, here)

    def note_end(last: int) -> None:
        nonlocal past_end
        if known is not None and past_end is None and last > known - 1:
            past_end = (_head(node), step, last)

    while True:
        if ranges is not None and step >= len(samples):  # by stamps there is no step after the last sample
            return None
        value = lambda n: values(n, negated)  # noqa: E731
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
            got = np.array([s * float(values(p, negated != (s < 0))[step]) for p, s in zip(parts, signs)])
            k = _first(got, here)
            node, negated = parts[k], negated != (signs[k] < 0)
        elif isinstance(node, ast.Iff):
            pos = lambda n: float(values(n, negated)[step])  # noqa: E731
            neg = lambda n: -float(values(n, not negated)[step])  # noqa: E731
            one = max(neg(node.left), pos(node.right))  # (a -> b) and (b -> a)
            two = max(neg(node.right), pos(node.left))
            if one <= two:
                node, flip = (node.left, True) if neg(node.left) >= pos(node.right) else (node.right, False)
            else:
                node, flip = (node.right, True) if neg(node.right) >= pos(node.left) else (node.left, False)
            negated = negated != flip
        elif isinstance(node, (ast.Always, ast.Eventually)):
            inside.append(_head(node))
            child = value(node.operand)
            lo, hi = node.interval.lo, node.interval.hi
            first, end = ranges(node, step) if ranges is not None else (step + lo, reaches(lo, hi, len(child)))
            note_end(end)
            window = child[first: end + 1]
            k = pick(window, here) if window.size else None
            if k is None:  # an empty window (cut at the trace's end), or a bound from past it: no witness
                return None
            step = first + k
            node = node.operand
        elif isinstance(node, (ast.Historically, ast.Once)):
            inside.append(_head(node))
            child = value(node.operand)
            lo, hi = node.interval.lo, node.interval.hi
            first, last = ranges(node, step) if ranges is not None else (0 if hi is None else max(0, step - hi),
                                                                          step - lo)
            if last < first:
                return None
            k = pick(child[first: last + 1], here)
            if k is None:
                return None
            step = first + k
            node = node.operand
        elif isinstance(node, ast.Next):
            inside.append(_head(node))
            note_end(step + 1)
            if cut and known is not None and step + 1 > known - 1:
                return None  # truncated: 'next' at the last sample is +inf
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
                first, last = ranges(node, step) if ranges is not None else (
                    step + lo, reaches(lo, hi, min(len(left), len(right))))
                note_end(last)
                ends = range(first, last + 1)
                between = lambda tp: left[step:tp]  # noqa: E731
                offset = lambda tp: step  # noqa: E731
            else:
                first, last = ranges(node, step) if ranges is not None else (0 if hi is None else max(0, step - hi),
                                                                              step - lo)
                ends = range(first, last + 1)
                between = lambda tp: left[tp + 1: step + 1]  # noqa: E731
                offset = lambda tp: tp + 1  # noqa: E731
            terms = [min([float(right[tp])] + ([float(between(tp).min())] if len(between(tp)) else [])) for tp in ends]
            if not terms:
                return None
            k = pick(np.array(terms), here)
            if k is None:
                return None
            tp = list(ends)[k]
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
    own = float(values(node, negated)[step])
    return Explanation(format_node(node), step, -own if negated else own, read, tuple(inside),
                       span.line if span else None, span.column if span else None, negated,
                       known is not None and step >= known, past_end)
