"""The end of a recorded trace: what a window that runs past the last sample reads.

A finite trace of T samples ends before some windows do (``eventually[0, 20] p`` at step T - 5).
Three policies, one choice for ``stlc check``, ``stlc monitor`` and the library (docs/language.md):

``interval`` (the default): the robust satisfaction interval over every continuation of the trace
    within the declared signal ranges. The samples after the last one are unknown: each predicate
    there lies within its bounds over the ranges (the prefix monitor's rule), and the bounds are
    propagated through the formula. An unbounded future operator (``always p``, ``p until q``)
    reads to the last sample, where its operand's values are themselves intervals if the operand
    reads past the end; at a step after the last one (inside a window that runs past the end) it
    reads the continuation. The verdict is ``satisfied`` when the whole interval is above 0,
    ``violated`` when it is at or below 0, and ``inconclusive`` otherwise.
``truncate``: rtamt's convention (its discrete-time offline monitor): every window is cut at the
    last sample, an empty window is its operator's identity (``always`` and ``next``: +inf,
    ``eventually`` and ``until``: -inf). One number; standard semantics only.
``strict``: only whole windows: the value at step t needs ``t + horizon + 1`` samples, and an
    unbounded operator reads its operand where the operand's own windows fit (the plain
    ``Robustness``; ``EndRobustness`` does not take it).

Where every window fits (a bounded spec and ``T >= t + horizon + 1``) the three agree with the plain
robustness, bit for bit.
"""

from __future__ import annotations

from typing import Any

import torch

from ..errors import trace_error
from ..nesting import deep
from ..parse import ast
from ..parse.analysis import past_lag
from .intervals import IntervalRobustness
from .module import FUTURE_OPERATORS, future_operands
from .names import END_POLICIES, INCONCLUSIVE, SATISFIED, VIOLATED, verdict_of

__all__ = ["END_POLICIES", "EndRobustness", "verdict_of", "SATISFIED", "VIOLATED", "INCONCLUSIVE"]

class EndRobustness(IntervalRobustness):
    """Bounds of the robustness at a step of whole recorded traces under the ``interval`` or
    ``truncate`` end policy (module docstring): ``at(trace, t)`` is ``(2,)`` (lower, upper) for a
    trace ``(T, n)``, ``(2, batch)`` for traces ``(batch, T, n)``; under ``truncate`` both rows are
    the one value."""

    def __init__(self, *args: Any, end: str = "interval", **kwargs: Any):
        super().__init__(*args, **kwargs)
        if end not in ("interval", "truncate"):
            raise ValueError(f"EndRobustness takes end='interval' or 'truncate', not {end!r} ('strict' is the plain "
                             "Robustness: only whole windows)")
        if end == "truncate" and self.semantics.name != "standard":
            raise ValueError(f"end='truncate' (rtamt's windows cut at the last sample) is defined for the standard "
                             f"semantics only; {self.semantics.name} averages over a window's samples")
        self.end = end
        #: Unknown samples after the last one: enough for every window to read only unknown ones at the
        #: end (under max/min more would change nothing), so that the value exists at every real step.
        self.pad = self.horizon + 1 + past_lag(self.spec.formula)

    def padded(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` ``(batch, T, n)`` followed by ``pad`` samples of zeros, which no window reads as values."""
        tail = torch.zeros(x.shape[0], self.pad, x.shape[2], dtype=x.dtype, device=x.device)
        return torch.cat([x, tail], dim=1)

    def at(self, trace: Any, t: int = 0) -> torch.Tensor:  # type: ignore[override]
        """Lower and upper bounds of the robustness at step ``t`` of whole traces (every sample given)."""
        x, unbatched = self._as_tensor(trace)
        if not 0 <= t < x.shape[1]:
            raise trace_error(f"step {t} is not a step of the trace, which has {x.shape[1]} samples")
        out = self.evaluate_padded(x)[..., t]
        first = self.first_undefined(x.shape[0])
        if first is not None:
            raise trace_error(f"sample {first[0]}" + (f" of trace {first[1]}" if x.shape[0] > 1 else "")
                              + ": the robustness is undefined (NaN): an expression of the spec is undefined on "
                              "these values (sqrt or log of a negative number, 0 / 0, a negative base to a "
                              "fractional power, ...)")
        return out[:, 0] if unbatched else out

    def evaluate_padded(self, x: torch.Tensor) -> torch.Tensor:
        """``(2, batch, T')``: the bounds at every step of ``x`` ``(batch, T, n)`` (and of some steps
        after it), its ``T`` samples all known."""
        self.known, self._undefined = x.shape[1], None
        return self.evaluate_unchecked(self.padded(x))

    def node_bounds(self, trace: Any) -> tuple[dict[int, Any], Any]:
        """``node_signals`` for bounds: every sub-formula's ``(2, T')`` bounds of one trace, by
        ``id(node)``, and the trace ``(T, n)``: what ``explain`` walks."""
        x, _ = self._as_tensor(trace)
        x = x[:1]
        self.known, self._undefined = x.shape[1], None
        memo: dict[int, torch.Tensor] = {}
        with torch.no_grad():
            self._graph_memo(self.padded(x), memo)
        return ({k: v.detach().cpu().double().numpy().reshape(2, -1) for k, v in memo.items()},
                x[0].detach().cpu().double().numpy())

    @deep
    def _graph_memo(self, x: torch.Tensor, memo: dict) -> None:
        self._formula(self.spec.formula, x.transpose(1, 2).contiguous(), memo)

    # -- what a future operator reads past the last sample
    def _formula_uncached(self, node: ast.Node, x: torch.Tensor, memo) -> torch.Tensor:
        if not isinstance(node, FUTURE_OPERATORS):
            return super()._formula_uncached(node, x, memo)
        operands = [self._formula(o, x, memo) for o in future_operands(node)]
        unbounded = not isinstance(node, ast.Next) and node.interval.hi is None
        if self.end == "interval" and not unbounded:
            return self.future_values(node, operands)  # the continuation's bounds, read as they are
        fills = _identities(node, self.semantics)
        cut = self.future_values(node, [self._cut(v, fill) for v, fill in zip(operands, fills)])
        if self.end == "truncate":
            return cut
        # interval, unbounded: to the last sample at the steps whose window starts by then; after
        # them (steps inside a window that runs past the end) the continuation, as it is
        whole = self.future_values(node, operands)
        n = max(0, self.known - node.interval.lo)
        return torch.cat([cut[..., :n], whole[..., n:]], dim=-1)

    def _cut(self, values: torch.Tensor, fill: float) -> torch.Tensor:
        """``values`` with every step from the first unknown sample on replaced by ``fill``."""
        steps = torch.arange(values.shape[-1], device=values.device)
        return torch.where(steps < self.known, values, torch.full_like(values, fill))


def _identities(node: ast.Node, semantics) -> tuple[float, ...]:
    """What a future operator's operands read after the last sample when its windows are cut there:
    the identity of the operator's own combination (``until``: its left side never bounds a term
    whose right side is cut)."""
    if isinstance(node, ast.Until):
        return semantics.top, semantics.bottom
    return (semantics.bottom,) if isinstance(node, ast.Eventually) else (semantics.top,)
