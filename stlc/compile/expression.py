"""Arithmetic expressions of the spec language as batched torch functions of a state vector.

The synthesizer's barrier functions are written in the spec language (``def b = 1 - (x-2)^2 - ...``);
``Expression`` evaluates such a resolved expression on states ``(..., n)`` whose last dimension is
ordered like ``signal_names``, with gradients. ``Expression.float_gradient()`` generates the same
expression as straight-line Python on floats with its exact gradient (forward mode), for the CBF
filter's one-robot fast path, where torch's per-call overhead would dominate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from typing import TYPE_CHECKING

import numpy as np

from ..parse import ast
from ..parse.analysis import signals_used
from ..parse.format import format_node
from ..nesting import deep, run_generated

if TYPE_CHECKING:
    import torch

__all__ = ["Expression", "evaluate_expression", "FLOAT_FUNCTIONS", "ARRAY_FUNCTIONS", "float_pow", "float_div",
           "float_gradient", "expression_code", "expression_source", "affine_form", "NotAffine"]

#: The one-argument built-ins' torch functions, by name (torch is imported where an expression is first built).
_UNARY = ("abs", "sqrt", "exp", "log", "sin", "cos")


def float_pow(a: float, b: float) -> float:
    """``a ** b`` on floats as torch and numpy compute it: NaN or an infinity where math would raise."""
    try:
        return math.pow(a, b)
    except (ValueError, ZeroDivisionError):
        return math.nan
    except OverflowError:
        return math.inf


def float_div(a: float, b: float) -> float:
    """``a / b`` on floats with IEEE results for ``b = 0`` (Python raises, numpy's scalars warn)."""
    if b:  # nonzero or NaN
        return a / b
    return math.nan if a == 0 or a != a else math.copysign(math.inf, a) * math.copysign(1.0, b)


#: The built-in functions on floats, as numpy computes them: NaN or an infinity where math would raise,
#: so that the float and the array backends agree.
FLOAT_FUNCTIONS: dict[str, Callable[..., float]] = {
    "abs": abs, "sin": lambda v: math.sin(v) if math.isfinite(v) else math.nan,
    "cos": lambda v: math.cos(v) if math.isfinite(v) else math.nan, "hypot": math.hypot, "min": min, "max": max,
    "sqrt": lambda v: math.sqrt(v) if v >= 0 else math.nan,
    "exp": lambda v: math.exp(v) if v < 709.7 else math.inf,
    "log": lambda v: math.log(v) if v > 0 else (-math.inf if v == 0 else math.nan),
}

#: The same built-ins on numpy arrays (the batched stream monitor and the fused kernels).
ARRAY_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "abs": np.abs, "sqrt": np.sqrt, "exp": np.exp, "log": np.log, "sin": np.sin, "cos": np.cos,
    "hypot": np.hypot, "min": np.minimum, "max": np.maximum}


class Expression:
    """``expr(states)``: the value of a resolved expression node at every state ``(..., n)``."""

    def __init__(self, node: ast.Node, signal_names: Sequence[str], name: str | None = None):
        self.node = node
        self.signal_names = tuple(signal_names)
        self.name = name or format_node(node)
        self.used = signals_used(node)
        missing = [s for s in self.used if s not in self.signal_names]
        if missing:
            raise ValueError(f"expression '{self.name}' reads {', '.join(missing)}, which is not among the "
                             f"states {', '.join(self.signal_names)}")
        self._index = {s: i for i, s in enumerate(self.signal_names)}
        self._float_gradient: Callable[[Sequence[float]], tuple[float, tuple[float, ...]]] | None = None

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        import torch

        index = self._index
        out = evaluate_expression(self.node, lambda name: states[..., index[name]],
                                  lambda value: torch.tensor(value, dtype=states.dtype, device=states.device))
        return out.expand(states.shape[:-1]) if out.dim() < states.dim() - 1 else out

    def float_gradient(self) -> Callable[[Sequence[float]], tuple[float, tuple[float, ...]]]:
        """``f(q) -> (value, gradient)`` for one state (a sequence of ``n`` floats), generated code."""
        if self._float_gradient is None:  # generated on first use: most expressions never need it
            self._float_gradient = float_gradient(self.node, self.signal_names)
        return self._float_gradient


def evaluate_expression(node: ast.Node, signal: Callable[[str], torch.Tensor],
                        number: Callable[[float], torch.Tensor]) -> torch.Tensor:
    """A resolved arithmetic expression as torch operations; ``signal(name)`` and ``number(value)``
    give the leaves (the compiler and ``Expression`` lay out their tensors differently)."""
    import torch

    def ev(n: ast.Node) -> torch.Tensor:
        if isinstance(n, (ast.Number, ast.Constant)):
            return number(n.value)
        if isinstance(n, ast.Signal):
            return signal(n.name)
        if isinstance(n, ast.Ref):
            return ev(n.body)
        if isinstance(n, ast.Neg):
            return -ev(n.operand)
        if isinstance(n, ast.BinOp):
            a, b = ev(n.left), ev(n.right)
            if n.op == "+":
                return a + b
            if n.op == "-":
                return a - b
            if n.op == "*":
                return a * b
            if n.op == "/":
                return a / b
            return torch.pow(a, b)
        if isinstance(n, ast.Builtin):
            args = [ev(a) for a in n.args]
            if n.func in _UNARY:
                return getattr(torch, n.func)(args[0])
            if n.func == "hypot":
                return torch.hypot(*torch.broadcast_tensors(args[0], args[1]))
            reduce = torch.minimum if n.func == "min" else torch.maximum
            out = args[0]
            for a in args[1:]:
                out = reduce(out, a)
            return out
        raise TypeError(f"not a resolved arithmetic expression node: {type(n).__name__}")

    return ev(node)


class NotAffine(ValueError):
    """An expression that is not affine in the signals: ``node`` is its first such part, ``why`` says how."""

    def __init__(self, node: ast.Node, why: str):
        super().__init__(why)
        self.node, self.why = node, why


def _affine_form(node: ast.Node) -> tuple[dict[str, float], float]:
    """A resolved arithmetic expression as ``(coefficients by signal, constant)``; ``NotAffine``
    names the first part that is not affine (the MILP encodes such forms, the planner's anchored
    kernel differentiates them). Recursive: a deep expression runs on a big stack (``deep``)."""
    if isinstance(node, (ast.Number, ast.Constant)):
        return {}, float(node.value)
    if isinstance(node, ast.Signal):
        return {node.name: 1.0}, 0.0
    if isinstance(node, ast.Ref):
        return _affine_form(node.body)
    if isinstance(node, ast.Neg):
        coef, const = _affine_form(node.operand)
        return {k: -v for k, v in coef.items()}, -const
    if isinstance(node, ast.BinOp):
        (ca, ka), (cb, kb) = _affine_form(node.left), _affine_form(node.right)
        if node.op in ("+", "-"):
            s = 1.0 if node.op == "+" else -1.0
            out = dict(ca)
            for k, v in cb.items():
                out[k] = out.get(k, 0.0) + s * v
            return out, ka + s * kb
        if node.op == "*":
            if ca and cb:
                raise NotAffine(node, "a product of two signals is not")
            scale, (coef, const) = (kb, (ca, ka)) if not cb else (ka, (cb, kb))
            return {k: v * scale for k, v in coef.items()}, const * scale
        if node.op == "/":
            if cb:
                raise NotAffine(node, "a division by a signal is not")
            return {k: v / kb for k, v in ca.items()}, ka / kb
        if not ca and not cb:
            return {}, float(ka ** kb)
        raise NotAffine(node, f"'{node.op}' of a signal is not")
    if isinstance(node, ast.Builtin):
        raise NotAffine(node, f"{node.func}(...) is not")
    raise NotAffine(node, f"{type(node).__name__} is not an arithmetic expression")


affine_form = deep(_affine_form)


def float_gradient(node: ast.Node, signal_names: Sequence[str]
                   ) -> Callable[[Sequence[float]], tuple[float, tuple[float, ...]]]:
    """Generate ``f(s) -> (value, (d value / d s_0, ..., d value / d s_{n-1}))`` for a resolved
    expression: one assignment per operation (any depth), forward-mode derivatives with the ones
    known to be zero left out. At a kink the derivative is a one-sided one: ``abs'(0) = 0``, and
    ``min``/``max`` take the derivative of the earliest of tied arguments."""
    n = len(signal_names)
    index = {s: i for i, s in enumerate(signal_names)}
    lines: list[str] = []
    Part = tuple[str, tuple["str | None", ...]]  # (value source, derivative sources; None: zero)

    def emit(text: str) -> str:
        name = f"_v{len(lines)}"
        lines.append(f"{name} = {text}")
        return name

    def combine(d1, d2, f: Callable[[str | None, str | None], str | None]) -> tuple[str | None, ...]:
        return tuple(f(a, b) for a, b in zip(d1, d2))

    def scaled(d: tuple[str | None, ...], factor: str) -> tuple[str | None, ...]:
        return tuple(None if a is None else emit(f"{factor} * {a}") for a in d)

    def plus(a: str | None, b: str | None, sign: str = "+") -> str | None:
        if a is None and b is None:
            return None
        if b is None:
            return a
        if a is None:
            return emit(f"-{b}") if sign == "-" else b
        return emit(f"{a} {sign} {b}")

    zero: tuple[str | None, ...] = (None,) * n

    def step(node: ast.Node, parts: list[Part]) -> Part:
        if isinstance(node, (ast.Number, ast.Constant)):
            return repr(float(node.value)), zero
        if isinstance(node, ast.Signal):
            i = index[node.name]
            return f"s[{i}]", tuple("1.0" if j == i else None for j in range(n))
        if isinstance(node, ast.Ref):
            return parts[-1]
        if isinstance(node, ast.Neg):
            (a, da), = parts
            return emit(f"-{a}"), tuple(None if d is None else emit(f"-{d}") for d in da)
        if isinstance(node, ast.BinOp):
            (a, da), (b, db) = parts
            if node.op in "+-":
                return emit(f"{a} {node.op} {b}"), combine(da, db, lambda x, y: plus(x, y, node.op))
            if node.op == "*":
                return emit(f"{a} * {b}"), combine(scaled(da, b), scaled(db, a), plus)
            if node.op == "/":
                v = emit(f"_div({a}, {b})")
                return v, combine(scaled(da, emit(f"_div(1.0, {b})")), scaled(db, emit(f"-_div({v}, {b})")), plus)
            if b == "2.0":  # a square as a product, as torch and numpy compute x ** 2 (and without a call)
                return emit(f"{a} * {a}"), scaled(da, emit(f"2.0 * {a}"))
            v = emit(f"_pow({a}, {b})")
            if all(d is None for d in db):  # a constant exponent: b a^(b - 1), defined at a = 0
                return v, scaled(da, emit(f"{b} * _pow({a}, {b} - 1.0)"))
            return v, combine(scaled(da, emit(f"{b} * _pow({a}, {b} - 1.0)")),
                              scaled(db, emit(f"{v} * _log({a})")), plus)
        if isinstance(node, ast.Builtin):
            f = node.func
            if f in ("min", "max"):
                (v, dv), rest = parts[0], parts[1:]
                for b, db in rest:  # pairwise; ties keep the earlier argument, as torch's gradient does not
                    pick = emit(f"{b} {'<' if f == 'min' else '>'} {v}")
                    v = emit(f"{b} if {pick} else {v}")
                    dv = tuple(None if x is None and y is None else emit(f"({y or '0.0'}) if {pick} else ({x or '0.0'})")
                               for x, y in zip(dv, db))
                return v, dv
            if f == "hypot":
                (a, da), (b, db) = parts
                v = emit(f"_hypot({a}, {b})")
                return v, combine(scaled(da, emit(f"_div({a}, {v})")), scaled(db, emit(f"_div({b}, {v})")), plus)
            (a, da), = parts
            v = emit(f"_{f}({a})")
            factor = {"abs": f"(1.0 if {a} > 0 else (-1.0 if {a} < 0 else 0.0))", "sqrt": f"_div(0.5, {v})",
                      "exp": v, "log": f"_div(1.0, {a})", "sin": f"_cos({a})", "cos": f"-_sin({a})"}[f]
            return v, scaled(da, emit(factor))
        raise TypeError(f"not a resolved arithmetic expression node: {type(node).__name__}")

    value, grads = ast.fold(node, step)
    body = "\n".join(f"    {line}" for line in lines)
    source = (f"def _gradient(s):\n{body}\n    return {value}, ({''.join(f'{g or 0.0}, ' for g in grads)})\n")
    env: dict[str, object] = {"_pow": float_pow, "_div": float_div, **{f"_{k}": v for k, v in FLOAT_FUNCTIONS.items()}}
    run_generated(source, "<stlc expression gradient>", env)
    return env["_gradient"]  # type: ignore[return-value]


# ----------------------------------------------------------------------------- generated source

#: Expressions nested deeper than this are generated as a sequence of assignments (Python's
#: parser refuses more than 200 nested parentheses); shallower ones as one expression.
NESTED_EXPRESSION_DEPTH = 40


def _operation(node: ast.Node, parts: list[str], index: dict[str, int], batched: bool) -> str:
    """The source of one node given its children's sources (``parts``, in field order). Float
    code (``batched`` false) divides by anything but a nonzero number with ``_div``
    (``float_div``): its namespace must hold it."""
    if isinstance(node, (ast.Number, ast.Constant)):
        return repr(float(node.value))
    if isinstance(node, ast.Signal):
        i = index[node.name]
        return f"s[:, {i}]" if batched else f"s[{i}]"
    if isinstance(node, ast.Ref):
        return parts[-1]  # the body (the arguments are already substituted into it)
    if isinstance(node, ast.Neg):
        return f"(-{parts[0]})"
    if isinstance(node, ast.BinOp):
        left, right = parts
        if node.op == "^":
            return f"_pow({left}, {right})"
        if node.op == "/" and not batched and not _nonzero_constant(node.right):
            return f"_div({left}, {right})"  # IEEE x / 0 (inf or NaN) where Python would raise
        return f"({left} {node.op} {right})"
    if isinstance(node, ast.Builtin):
        if node.func in ("min", "max") and len(parts) > 2:
            if not batched:  # Python's min and max take any number: one flat call, the same left fold
                return f"_{node.func}({', '.join(parts)})"
            return _balanced(f"_{node.func}", parts)  # numpy's take two: a tree log2(n) deep, not n
        return f"_{node.func}({', '.join(parts)})"
    raise TypeError(f"not a resolved expression node: {type(node).__name__}")


def _balanced(function: str, parts: list[str]) -> str:
    """``function`` applied pairwise to ``parts`` as a balanced tree: nests ceil(log2(n)) calls deep
    (numpy's minimum and maximum are exact and associative, so the grouping changes no value)."""
    while len(parts) > 1:
        parts = [f"{function}({a}, {b})" for a, b in zip(parts[::2], parts[1::2])] + parts[len(parts) & ~1:]
    return parts[0]


def _source_depth(node: ast.Node) -> int:
    """How deep ``expression_source`` nests the calls and parentheses of ``node``."""
    def step(n: ast.Node, depths: list[int]) -> int:
        width = len(n.args) if isinstance(n, ast.Builtin) else 1
        return max(1, (width - 1).bit_length()) + max(depths, default=0)
    return ast.fold(node, step)


def _nonzero_constant(node: ast.Node) -> bool:
    """A number (or a definition of one) other than zero: dividing by it never raises."""
    while isinstance(node, ast.Ref):
        node = node.body
    return isinstance(node, (ast.Number, ast.Constant)) and float(node.value) != 0.0


def expression_code(node: ast.Node, index: dict[str, int], batched: bool, stem: str = "_e") -> tuple[list[str], str]:
    """``(statements, expression)``: Python source computing ``node`` from the sample ``s``. Shallow
    expressions are one expression and no statement; deep ones (any depth) assign each operation to
    a temporary ``{stem}N`` in order, so that no line nests."""
    if _source_depth(node) <= NESTED_EXPRESSION_DEPTH:
        return [], expression_source(node, index, batched)
    lines: list[str] = []

    def step(n: ast.Node, parts: list[str]) -> str:
        text = _operation(n, parts, index, batched)
        if isinstance(n, (ast.Number, ast.Constant, ast.Signal, ast.Ref)):
            return text
        name = f"{stem}{len(lines)}"
        lines.append(f"{name} = {text}")
        return name

    return lines, ast.fold(node, step)


def expression_source(node: ast.Node, index: dict[str, int], batched: bool) -> str:
    """Python source of a resolved arithmetic expression of the sample ``s``: floats ``s[i]`` for
    one stream, columns ``s[:, i]`` for many (numpy: ``s`` of shape ``(B, n)`` or ``(B, n, T)``); functions are the namespace's ``_name``. One nested
    expression (``expression_code`` for any depth)."""
    if isinstance(node, ast.Ref):
        return expression_source(node.body, index, batched)
    return _operation(node, [expression_source(c, index, batched) for c in ast.children(node)], index, batched)
