"""Arithmetic expressions of the spec language as batched torch functions of a state vector.

The synthesizer's barrier functions are written in the spec language (``def b = 1 - (x-2)^2 - ...``);
``Expression`` evaluates such a resolved expression on states ``(..., n)`` whose last dimension is
ordered like ``signal_names``, with gradients.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from ..parse import ast
from ..parse.analysis import signals_used
from ..parse.format import format_node

__all__ = ["Expression", "evaluate_expression"]

_UNARY = {"abs": torch.abs, "sqrt": torch.sqrt, "exp": torch.exp, "log": torch.log, "sin": torch.sin,
          "cos": torch.cos}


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

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        index = self._index
        out = evaluate_expression(self.node, lambda name: states[..., index[name]],
                                  lambda value: torch.tensor(value, dtype=states.dtype, device=states.device))
        return out.expand(states.shape[:-1]) if out.dim() < states.dim() - 1 else out


def evaluate_expression(node: ast.Node, signal: Callable[[str], torch.Tensor],
                        number: Callable[[float], torch.Tensor]) -> torch.Tensor:
    """A resolved arithmetic expression as torch operations; ``signal(name)`` and ``number(value)``
    give the leaves (the compiler and ``Expression`` lay out their tensors differently)."""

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
                return _UNARY[n.func](args[0])
            if n.func == "hypot":
                return torch.hypot(*torch.broadcast_tensors(args[0], args[1]))
            reduce = torch.minimum if n.func == "min" else torch.maximum
            out = args[0]
            for a in args[1:]:
                out = reduce(out, a)
            return out
        raise TypeError(f"not a resolved arithmetic expression node: {type(n).__name__}")

    return ev(node)
