"""Arithmetic expressions of the spec language as batched torch functions of a state vector.

The synthesizer's barrier functions are written in the spec language (``def b = 1 - (x-2)^2 - ...``);
``Expression`` evaluates such a resolved expression on states ``(..., n)`` whose last dimension is
ordered like ``signal_names``, with gradients.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..parse import ast
from ..parse.analysis import signals_used
from ..parse.format import format_node

__all__ = ["Expression"]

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
        out = self._eval(self.node, states)
        return out.expand(states.shape[:-1]) if out.dim() < states.dim() - 1 else out

    def _eval(self, node: ast.Node, q: torch.Tensor) -> torch.Tensor:
        if isinstance(node, (ast.Number, ast.Constant)):
            return torch.tensor(node.value, dtype=q.dtype, device=q.device)
        if isinstance(node, ast.Signal):
            return q[..., self._index[node.name]]
        if isinstance(node, ast.Ref):
            return self._eval(node.body, q)
        if isinstance(node, ast.Neg):
            return -self._eval(node.operand, q)
        if isinstance(node, ast.BinOp):
            a, b = self._eval(node.left, q), self._eval(node.right, q)
            if node.op == "+":
                return a + b
            if node.op == "-":
                return a - b
            if node.op == "*":
                return a * b
            if node.op == "/":
                return a / b
            return torch.pow(a, b)
        if isinstance(node, ast.Builtin):
            args = [self._eval(a, q) for a in node.args]
            if node.func in _UNARY:
                return _UNARY[node.func](args[0])
            if node.func == "hypot":
                return torch.hypot(*torch.broadcast_tensors(args[0], args[1]))
            reduce = torch.minimum if node.func == "min" else torch.maximum
            out = args[0]
            for a in args[1:]:
                out = reduce(out, a)
            return out
        raise TypeError(f"not a resolved arithmetic expression node: {type(node).__name__}")
