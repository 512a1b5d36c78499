"""One stream under the standard semantics, compiled into a single generated Python function.

Every operator of a formula has a static delay: it emits its value for time t at sample
t + delay, one value per sample from then on (a predicate: delay 0; ``always[a, b]``: its child's
delay + b; ``until[a, b]``: b + the larger delay of its sides; past operators: their children's).
So the whole monitor is straight-line code run once per sample: each operator's value is a local
variable, children with a smaller delay than their parent are aligned by a short deque, windows
keep the last w values in a deque and take min/max of it (in C) or, for long windows, push into
the streaming block aggregate. No queues of pending values and no per-operator dispatch.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable

from ..parse import ast
from ..compile.expression import expression_code, float_div, float_pow
from .stream import FLOAT_OPS, SHORT_WINDOW, SlidingAggregate
from ..nesting import run_generated

__all__ = ["compile_standard_monitor"]

#: ``until`` windows up to this length are unrolled into one expression of min/max calls.
UNROLL_UNTIL = 8


class _Codegen:
    def __init__(self, index: dict[str, int], scale: dict[int, float]):
        self.index = index
        self.scale = scale
        self.lines: list[str] = []
        self.env: dict[str, object] = {"deque": deque, "inf": math.inf, "_pow": float_pow, "_div": float_div,
                                       **{f"_{k}": f for k, f in FLOAT_OPS.functions.items()}}
        self.scalars: list[str] = []
        self.done: dict[int, tuple[str, int]] = {}
        self.count = 0

    def fresh(self, stem: str) -> str:
        self.count += 1
        return f"{stem}{self.count}"

    def state(self, stem: str, value: object) -> str:
        name = self.fresh(stem)
        self.env[name] = value
        return name

    def scalar(self, stem: str) -> str:
        name = self.fresh(stem)
        self.scalars.append(name)
        return name

    def emit(self, line: str, indent: int = 0) -> None:
        if line.startswith("if k >= 0:"):  # always true: the sample counter starts at 0
            rest = line[len("if k >= 0:"):].strip()
            if not rest:  # a block header: its body follows one level deeper
                self.lines.append("    " * (indent + 1) + "if True:")
                return
            line = rest
        self.lines.append("    " * (indent + 1) + line)

    def aligned(self, var: str, delay: int, target: int) -> str:
        """An expression for the child's value for time k - target (the child has ``delay``)."""
        if delay == target:
            return var
        q = self.state("align", deque(maxlen=target - delay + 1))
        self.emit(f"if k >= {delay}: {q}.append({var})")
        return f"{q}[0]"

    def node(self, node: ast.Node) -> tuple[str, int]:
        key = id(node)
        if key not in self.done:
            self.done[key] = self._node(node)
        return self.done[key]

    def _node(self, node: ast.Node) -> tuple[str, int]:
        """The variable holding ``node``'s value and the delay (samples) after which it is known."""
        method = _GENERATORS.get(type(node))
        if method is None:
            raise TypeError(f"not a resolved formula node: {type(node).__name__}")
        return method(self, node)

    def _gen_ref(self, node) -> tuple[str, int]:
        """A definition: its body."""
        return self.node(node.body)

    def _gen_predicate(self, node) -> tuple[str, int]:
        """The predicate's value, at once."""
        setup_left, left = expression_code(node.left, self.index, False, self.fresh("l") + "_")
        setup_right, right = expression_code(node.right, self.index, False, self.fresh("r") + "_")
        for line in (*setup_left, *setup_right):
            self.emit(line)
        body = f"({left}) - ({right})" if node.op in (">=", ">") else f"({right}) - ({left})"
        if id(node) in self.scale:
            body = f"({body}) / {self.scale[id(node)]!r}"
        v = self.fresh("v")
        self.emit(f"{v} = {body}")
        self.emit(f"if {v} != {v}: raise _undefined(k)")  # at the sample itself, not where a value is emitted
        return v, 0

    def _gen_bool_const(self, node) -> tuple[str, int]:
        """true/false: +inf/-inf."""
        v = self.fresh("v")
        self.emit(f"{v} = {'inf' if node.value else '-inf'}")
        return v, 0

    def _gen_not(self, node) -> tuple[str, int]:
        """The negated value."""
        c, d = self.node(node.operand)
        v = self.fresh("v")
        self.emit(f"if k >= {d}: {v} = -{c}")
        return v, d

    def _gen_boolean(self, node) -> tuple[str, int]:
        """and, or, ->, <->: min/max of the children aligned to the latest."""
        if isinstance(node, (ast.And, ast.Or)):
            parts = [self.node(o) for o in node.operands]
        else:
            parts = [self.node(node.left), self.node(node.right)]
        d = max(p[1] for p in parts)
        exprs = [self.aligned(var, dv, d) for var, dv in parts]
        v = self.fresh("v")
        if isinstance(node, (ast.And, ast.Or)) and len(exprs) == 2 and all(e.startswith("v") for e in exprs):
            a_, b_ = exprs
            op = "<" if isinstance(node, ast.And) else ">"
            value = f"{a_} if {a_} {op} {b_} else {b_}"
        elif isinstance(node, ast.And):
            value = f"min({', '.join(exprs)})"
        elif isinstance(node, ast.Or):
            value = f"max({', '.join(exprs)})"
        elif isinstance(node, ast.Implies):
            value = f"max(-{exprs[0]}, {exprs[1]})"
        else:
            a, b = exprs
            value = f"min(max(-{a}, {b}), max(-{b}, {a}))"
        self.emit(f"if k >= {d}: {v} = {value}")
        return v, d

    def _gen_future_window(self, node) -> tuple[str, int]:
        """always/eventually[a, b]: a deque (short windows) or a sliding aggregate, b samples late."""
        c, dc = self.node(node.operand)
        a, b = node.interval.lo, node.interval.hi
        w = b - a + 1
        reduce = "min" if isinstance(node, ast.Always) else "max"
        v = self.fresh("v")
        if w <= SHORT_WINDOW:
            q = self.state("win", deque(maxlen=w))
            self.emit(f"if k >= {dc}:")
            self.emit(f"{q}.append({c})", 1)
            self.emit(f"if k >= {dc + b}: {v} = {reduce}({q})", 1)
        else:
            push = self.state("push", SlidingAggregate(w, min if reduce == "min" else max).push)
            r = self.fresh("r")
            self.emit(f"if k >= {dc}:")
            self.emit(f"{r} = {push}({c})", 1)
            self.emit(f"if k >= {dc + b}: {v} = {r}", 1)
        return v, dc + b

    def _gen_past_window(self, node) -> tuple[str, int]:
        """historically/once[a, b]: a delay line of a samples, then a window or a running value."""
        c, dc = self.node(node.operand)
        a, b = node.interval.lo, node.interval.hi
        reduce = "min" if isinstance(node, ast.Historically) else "max"
        empty = "inf" if reduce == "min" else "-inf"
        v = self.fresh("v")
        self.emit(f"if k >= {dc}:")
        src = c
        if a:
            delay = self.state("delay", deque(maxlen=a + 1))
            self.emit(f"{delay}.append({c})", 1)
            self.emit(f"if len({delay}) <= {a}: {v} = {empty}", 1)
            self.emit("else:", 1)
            src, indent = f"{delay}[0]", 2
        else:
            indent = 1
        if b is None:
            run = self.scalar("run")
            self.emit(f"{run} = {src} if {run} is None else {reduce}({run}, {src})", indent)
            self.emit(f"{v} = {run}", indent)
        else:
            q = self.state("win", deque(maxlen=b - a + 1))
            self.emit(f"{q}.append({src})", indent)
            self.emit(f"{v} = {reduce}({q})", indent)
        return v, dc

    def _gen_next(self, node) -> tuple[str, int]:
        """The child one sample late."""
        c, dc = self.node(node.operand)
        v = self.fresh("v")
        self.emit(f"if k >= {dc + 1}: {v} = {c}")
        return v, dc + 1

    def _gen_prev(self, node) -> tuple[str, int]:
        """The child's previous value (+inf at the start)."""
        c, dc = self.node(node.operand)
        v, last = self.fresh("v"), self.scalar("last")
        self.emit(f"if k >= {dc}:")
        self.emit(f"{v} = inf if {last} is None else {last}", 1)
        self.emit(f"{last} = {c}", 1)
        return v, dc

    def _gen_until(self, node) -> tuple[str, int]:
        """until[a, b]: unrolled comparisons for short windows, else a call; b samples late."""
        (lv, dl), (rv, dr) = self.node(node.left), self.node(node.right)
        a, b = node.interval.lo, node.interval.hi
        m = max(dl, dr)
        L = self.state("L", deque(maxlen=b + 1 + m - dl))
        R = self.state("R", deque(maxlen=b + 1 + m - dr))
        self.emit(f"if k >= {dl}: {L}.append({lv})")
        self.emit(f"if k >= {dr}: {R}.append({rv})")
        v = self.fresh("v")
        if b <= UNROLL_UNTIL:  # straight-line comparisons: no calls
            self.emit(f"if k >= {b + m}:")
            best, reach, r, l_ = (self.fresh(n) for n in ("best", "reach", "r", "l"))
            first = True
            for j in range(b + 1):
                if j >= a:
                    self.emit(f"{r} = {R}[{j}]", 1)
                    if j == 0:
                        term = r
                    else:
                        self.emit(f"{r} = {r} if {r} < {reach} else {reach}", 1)
                        term = r
                    if first:
                        self.emit(f"{best} = {term}", 1)
                        first = False
                    else:
                        self.emit(f"{best} = {term} if {term} > {best} else {best}", 1)
                if j < b:
                    if j == 0:
                        self.emit(f"{reach} = {L}[0]", 1)
                    else:
                        self.emit(f"{l_} = {L}[{j}]", 1)
                        self.emit(f"{reach} = {l_} if {l_} < {reach} else {reach}", 1)
            self.emit(f"{v} = {best}", 1)
        else:
            self.env["_until"] = _until
            self.emit(f"if k >= {b + m}: {v} = _until({L}, {R}, {a}, {b})")
        return v, b + m

    def _gen_since(self, node) -> tuple[str, int]:
        """since[a, b]: a running value when unbounded, else a call over the last b samples."""
        (lv, dl), (rv, dr) = self.node(node.left), self.node(node.right)
        m = max(dl, dr)
        l_at, r_at = self.aligned(lv, dl, m), self.aligned(rv, dr, m)
        v = self.fresh("v")
        a, b = node.interval.lo, node.interval.hi
        if b is None and a == 0:  # S(t) = max(r(t), min(l(t), S(t - 1)))
            run = self.scalar("since")
            self.emit(f"if k >= {m}:")
            self.emit(f"{run} = {r_at} if {run} is None else max({r_at}, min({l_at}, {run}))", 1)
            self.emit(f"{v} = {run}", 1)
        elif b is None:  # S(t) = max(min(l(t), S(t - 1)), min(r(t - a), l over (t - a, t])) once t >= a
            run, c, x, y = self.scalar("since"), self.fresh("c"), self.fresh("x"), self.fresh("y")
            Ld = self.state("Ld", deque(maxlen=a))
            Rd = self.state("Rd", deque(maxlen=a + 1))
            self.emit(f"if k >= {m}:")
            self.emit(f"{Ld}.append({l_at}); {Rd}.append({r_at})", 1)
            self.emit(f"{c} = -inf if {run} is None else ({l_at} if {l_at} < {run} else {run})", 1)
            self.emit(f"if len({Rd}) > {a}:", 1)
            self.emit(f"{x} = min({Ld}); {y} = {Rd}[0]; {x} = {y} if {y} < {x} else {x}", 2)
            self.emit(f"{c} = {x} if {x} > {c} else {c}", 2)
            self.emit(f"{run} = {c}", 1)
            self.emit(f"{v} = {c}", 1)
        else:
            Lh = self.state("Lh", deque(maxlen=b + 1))
            Rh = self.state("Rh", deque(maxlen=b + 1))
            self.env["_since"] = _since
            self.emit(f"if k >= {m}:")
            self.emit(f"{Lh}.append({l_at}); {Rh}.append({r_at})", 1)
            self.emit(f"{v} = _since({Lh}, {Rh}, {a})", 1)
        return v, m




#: Formula node type -> the code generator of ``_Codegen`` for it.
_GENERATORS = {
    ast.Ref: _Codegen._gen_ref,
    ast.Predicate: _Codegen._gen_predicate,
    ast.BoolConst: _Codegen._gen_bool_const,
    ast.Not: _Codegen._gen_not,
    ast.And: _Codegen._gen_boolean,
    ast.Or: _Codegen._gen_boolean,
    ast.Implies: _Codegen._gen_boolean,
    ast.Iff: _Codegen._gen_boolean,
    ast.Always: _Codegen._gen_future_window,
    ast.Eventually: _Codegen._gen_future_window,
    ast.Historically: _Codegen._gen_past_window,
    ast.Once: _Codegen._gen_past_window,
    ast.Next: _Codegen._gen_next,
    ast.Prev: _Codegen._gen_prev,
    ast.Until: _Codegen._gen_until,
    ast.Since: _Codegen._gen_since,
}


def _until(L, R, a: int, b: int) -> float:
    best, reach = -math.inf, math.inf
    for j in range(b + 1):
        if j >= a:
            term = R[j] if reach > R[j] else reach
            best = term if term > best else best
        reach = L[j] if L[j] < reach else reach
    return best


def _since(Lh, Rh, a: int) -> float:
    n = len(Rh)
    best, reach = -math.inf, math.inf
    for j in range(n - 1, -1, -1):
        if n - 1 - j >= a:
            term = Rh[j] if reach > Rh[j] else reach
            best = term if term > best else best
        reach = Lh[j] if Lh[j] < reach else reach
    return best


def compile_standard_monitor(formula: ast.Node, index: dict[str, int], scale: dict[int, float] | None,
                             n: int, check: Callable, undefined: Callable, verdict_type: type
                             ) -> tuple[Callable, int, str]:
    """``(update, delay, source)`` for one stream under the standard semantics.

    ``update(sample)`` checks the sample (``check(sample, k)`` gives the clear error or the
    cleaned floats), advances every operator once and returns a ``verdict_type`` tuple
    ``(t, lower, upper, verdict, decided_at, values)``; ``values`` holds ``(t - delay, rho)``
    once ``t >= delay``.
    """
    gen = _Codegen(index, scale or {})
    root, delay = gen.node(formula)
    scalars = ["first", "verdict", "decided", *gen.scalars]
    env = dict(gen.env, _check=check, _undefined=undefined, _Verdict=verdict_type, _new=tuple.__new__,
               _isfinite=math.isfinite, _sum=sum, _len=len)
    declare = "".join(f"    {name} = None\n" for name in scalars)
    body = "\n".join("    " + line for line in gen.lines)
    source = (
        "def factory():\n"
        "    k = -1\n"
        f"{declare}"
        "    def update(s):\n"
        f"        nonlocal k, {', '.join(scalars)}\n"
        "        try:\n"
        f"            ok = _len(s) == {n} and _isfinite(_sum(s))\n"
        "        except TypeError:\n"
        "            ok = False\n"
        "        if not ok:\n"
        "            s = _check(s, k)\n"
        "        k += 1\n"
        f"{body}\n"
        f"        if k < {delay}:\n"
        "            return _new(_Verdict, (k, -inf, inf, 'undecided', None, ()))\n"
        f"        v = {root}\n"
        "        if v != v:\n"
        "            raise _undefined(k)\n"
        "        if first is None:\n"
        "            first, decided = v, k\n"
        "            verdict = 'satisfied' if v > 0 else 'violated'\n"
        f"        return _new(_Verdict, (k, first, first, verdict, decided, ((k - {delay}, v),)))\n"
        "    return update\n"
    )
    namespace = dict(env)
    run_generated(source, "<stlc stream monitor>", namespace)
    return namespace["factory"](), delay, source
