"""The typed abstract syntax of stlc specifications.

Every construct is a frozen dataclass with its source ``span``. Equality is structural and
ignores spans (and the literal text of numbers), so ``parse(fmt(tree)) == tree`` can be tested.

The parser produces *raw* trees, where every identifier is a ``Name`` or a ``Call``. The checker
produces *resolved* trees, where identifiers have become ``Signal``, ``Constant``, ``Builtin`` or
``Ref`` (a definition, expanded in ``Ref.body`` but keeping its name for display), and every
interval bound is an integer ``Number``. The compiler only ever sees resolved trees.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Callable, Iterator, TypeVar, Union

from ..errors import Span

T = TypeVar("T")

__all__ = [
    "Node", "Number", "Name", "Call", "Neg", "BinOp", "Signal", "Constant", "Builtin", "Ref",
    "BoolConst", "Predicate", "Not", "And", "Or", "Implies", "Iff", "Interval",
    "Always", "Eventually", "Next", "Historically", "Once", "Prev", "Until", "Since",
    "SignalDecl", "ConstDecl", "DefDecl", "SpecDecl", "Comment", "Module",
    "children", "walk", "is_formula", "Temporal", "UNARY_TEMPORAL", "BINARY_TEMPORAL",
    "ARITH_OPS", "COMPARISONS", "BUILTINS",
]

#: Arithmetic operators of ``BinOp``.
ARITH_OPS = ("+", "-", "*", "/", "^")
#: Comparison operators of ``Predicate``.
COMPARISONS = (">=", ">", "<=", "<")
#: Built-in functions and their arities (``None``: one or more arguments).
BUILTINS: dict[str, int | None] = {
    "abs": 1, "sqrt": 1, "exp": 1, "log": 1, "sin": 1, "cos": 1,
    "min": None, "max": None, "hypot": 2,
}


@dataclass(frozen=True)
class Node:
    """Base class: a construct and where it came from."""

    span: Span | None = field(default=None, compare=False, repr=False, kw_only=True)


# ----------------------------------------------------------------------------- expressions


@dataclass(frozen=True)
class Number(Node):
    """A numeric literal; ``text`` keeps its spelling for the formatter."""

    value: float
    text: str | None = field(default=None, compare=False)


#: Seconds per unit of a duration literal (``2s``, ``500ms``).
TIME_UNITS = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0}


@dataclass(frozen=True)
class Duration(Node):
    """A length of time in seconds (``2s``, ``500ms``): an interval bound that a sampling period
    turns into steps (``parse.timing``); ``text`` keeps its spelling."""

    seconds: float
    text: str | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Name(Node):
    """An identifier before resolution: a signal, constant, parameter or definition."""

    name: str


@dataclass(frozen=True)
class Call(Node):
    """``name(args)`` before resolution: a definition with parameters or a built-in function."""

    name: str
    args: tuple[Node, ...]


@dataclass(frozen=True)
class Neg(Node):
    """Unary minus."""

    operand: Node


@dataclass(frozen=True)
class BinOp(Node):
    """``left op right`` with ``op`` one of ``+ - * / ^``."""

    op: str
    left: Node
    right: Node


@dataclass(frozen=True)
class Signal(Node):
    """A resolved reference to a declared signal."""

    name: str


@dataclass(frozen=True)
class Constant(Node):
    """A resolved reference to a named constant, with its value."""

    name: str
    value: float


@dataclass(frozen=True)
class Builtin(Node):
    """A resolved call of a built-in function such as ``abs`` or ``hypot``."""

    func: str
    args: tuple[Node, ...]


@dataclass(frozen=True)
class Ref(Node):
    """A resolved use of a definition: its name and arguments for display, its expansion in ``body``.

    ``body`` is a formula or an arithmetic expression, whichever the definition is. ``Ref`` is one
    node: ``A and B`` where ``A`` is itself a conjunction stays a two-operand ``And``.
    """

    name: str
    args: tuple[Node, ...]
    body: Node


# ----------------------------------------------------------------------------- formulas


@dataclass(frozen=True)
class BoolConst(Node):
    """``true`` or ``false``."""

    value: bool


@dataclass(frozen=True)
class Predicate(Node):
    """``left op right`` with ``op`` one of ``>= > <= <``."""

    left: Node
    op: str
    right: Node


@dataclass(frozen=True)
class Not(Node):
    operand: Node


@dataclass(frozen=True)
class And(Node):
    """An n-ary conjunction: a chain ``a and b and c`` is one node of three operands."""

    operands: tuple[Node, ...]


@dataclass(frozen=True)
class Or(Node):
    """An n-ary disjunction."""

    operands: tuple[Node, ...]


@dataclass(frozen=True)
class Implies(Node):
    left: Node
    right: Node


@dataclass(frozen=True)
class Iff(Node):
    left: Node
    right: Node


@dataclass(frozen=True)
class Interval(Node):
    """``[start, end]`` in integer steps; ``end is None`` means unbounded (past operators only).

    In raw trees the bounds are arithmetic expressions; after checking they are integer ``Number``s.
    """

    start: Node
    end: Node | None
    #: For an interval written in seconds and resolved into steps: its bounds in seconds, for display.
    seconds: tuple[float, float | None] | None = field(default=None, compare=False)

    @property
    def lo(self) -> int:
        """The resolved lower bound."""
        if isinstance(self.start, Duration):
            raise UnresolvedDuration(self)
        assert isinstance(self.start, Number), "interval is not resolved"
        return int(self.start.value)

    @property
    def hi(self) -> int | None:
        """The resolved upper bound, or ``None`` when unbounded."""
        if self.end is None:
            return None
        if isinstance(self.end, Duration):
            raise UnresolvedDuration(self)
        assert isinstance(self.end, Number), "interval is not resolved"
        return int(self.end.value)

    @property
    def in_seconds(self) -> bool:
        return isinstance(self.start, Duration) or isinstance(self.end, Duration)


class UnresolvedDuration(ValueError):
    """An interval in seconds read as steps before a sampling period was given (``parse.timing``)."""

    def __init__(self, interval: "Interval"):
        span = interval.span
        where = f" (line {span.line}, column {span.column})" if span is not None else ""
        super().__init__(f"the interval{where} is in seconds: it has a number of steps only for a sampling period; "
                         "resolve the spec with stlc.parse.timing.resolve_durations(spec, dt), or compile it with dt=")


@dataclass(frozen=True)
class Always(Node):
    interval: Interval | None
    operand: Node


@dataclass(frozen=True)
class Eventually(Node):
    interval: Interval | None
    operand: Node


@dataclass(frozen=True)
class Next(Node):
    operand: Node


@dataclass(frozen=True)
class Historically(Node):
    interval: Interval | None
    operand: Node


@dataclass(frozen=True)
class Once(Node):
    interval: Interval | None
    operand: Node


@dataclass(frozen=True)
class Prev(Node):
    operand: Node


@dataclass(frozen=True)
class Until(Node):
    interval: Interval | None
    left: Node
    right: Node


@dataclass(frozen=True)
class Since(Node):
    interval: Interval | None
    left: Node
    right: Node


Temporal = Union[Always, Eventually, Historically, Once]
UNARY_TEMPORAL = (Always, Eventually, Historically, Once)
BINARY_TEMPORAL = (Until, Since)

_FORMULA_TYPES = (
    BoolConst, Predicate, Not, And, Or, Implies, Iff,
    Always, Eventually, Next, Historically, Once, Prev, Until, Since,
)


def is_formula(node: Node) -> bool:
    """True for formula nodes (a ``Ref`` is a formula when its body is)."""
    if isinstance(node, Ref):
        return is_formula(node.body)
    return isinstance(node, _FORMULA_TYPES)


# ----------------------------------------------------------------------------- statements


@dataclass(frozen=True)
class SignalDecl(Node):
    """``signal x, y in [lo, hi] from "TOPIC:FIELD"``; ``bounds`` is ``None`` when no range is given,
    ``source`` (the text between the quotes) when the recording's field is not named."""

    names: tuple[str, ...]
    bounds: tuple[Node, Node] | None = None
    source: str | None = None
    source_span: Span | None = field(default=None, compare=False)


@dataclass(frozen=True)
class ConstDecl(Node):
    name: str
    value: Node


@dataclass(frozen=True)
class DefDecl(Node):
    """``def name(params) = body``; the body is a formula or an arithmetic expression."""

    name: str
    params: tuple[str, ...]
    body: Node


@dataclass(frozen=True)
class SpecDecl(Node):
    name: str
    formula: Node


@dataclass(frozen=True)
class Comment(Node):
    """A ``# ...`` comment, kept by the formatter."""

    text: str


@dataclass(frozen=True)
class Module(Node):
    """A whole file: its statements in order, and its comments (not part of equality)."""

    statements: tuple[Node, ...]
    comments: tuple[Comment, ...] = field(default=(), compare=False)


# ----------------------------------------------------------------------------- traversal


def children(node: Node) -> Iterator[Node]:
    """The direct sub-nodes of ``node``, in field order."""
    for f in fields(node):
        if f.name == "span":
            continue
        value = getattr(node, f.name)
        if isinstance(value, Node):
            yield value
        elif isinstance(value, tuple):
            for item in value:
                if isinstance(item, Node):
                    yield item


def walk(node: Node) -> Iterator[Node]:
    """``node`` and all its distinct descendants, depth first, parents before children.

    A resolved formula is a DAG (a definition used twice is one node): each node object is visited
    once, so that the cost grows with the text, not with the expansion. Iterative: any depth.
    """
    seen: set[int] = set()
    stack = [node]
    while stack:
        current = stack.pop()
        if id(current) in seen:
            continue
        seen.add(id(current))
        yield current
        stack.extend(reversed(list(children(current))))


def fold(node: Node, combine: Callable[[Node, list[T]], T]) -> T:
    """``combine(n, [values of n's children])`` for every distinct node, children first; the value
    of ``node``. Iterative and memoised by node identity (DAGs cost their size, any depth)."""
    values: dict[int, T] = {}
    stack: list[tuple[Node, bool]] = [(node, False)]
    while stack:
        current, ready = stack.pop()
        if id(current) in values:
            continue
        kids = list(children(current))
        if ready:
            values[id(current)] = combine(current, [values[id(c)] for c in kids])
        else:
            stack.append((current, True))
            stack.extend((c, False) for c in reversed(kids) if id(c) not in values)
    return values[id(node)]
