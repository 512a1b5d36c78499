"""Prefix monitoring: after each sample, an interval that must contain the final robustness.

The robust satisfaction interval (Deshmukh et al.): samples not yet seen are replaced, predicate
by predicate, by the bounds of the predicate over the declared signal ranges, and the interval
is propagated through the formula. Every operator of ``standard``, ``agm`` (both variants) and
``smooth`` is monotone in each argument, so each bound is the formula evaluated at the bounds
of its predicates (negation swaps them). Intervals are carried as tensors with a leading
dimension of two (lower, upper) through the same kernels as the offline robustness, so at the
horizon the interval is the offline value, exactly.
"""

from __future__ import annotations


import torch

from .module import Robustness
from ..parse import ast

__all__ = ["IntervalRobustness"]


class IntervalRobustness(Robustness):
    """Robustness bounds at time 0 when only the first ``known`` samples have arrived."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.known = 0
        #: after ``bounds``: ``(batch, T)`` where a known sample makes some predicate NaN (undefined);
        #: checked at the predicates, since AGM's and smooth's operators may hide a NaN (``first_undefined``)
        self._undefined: torch.Tensor | None = None
        self._bounds: dict[int, tuple[float, float]] = {id(p): self.scaled_range(p) for p in self.predicates()}

    def bounds(self, x: torch.Tensor, known: int | torch.Tensor) -> torch.Tensor:
        """``(2, batch)``: lower and upper bounds of the robustness at time 0 of ``x`` ``(batch,
        horizon + 1, n)``, of which the first ``known`` samples are real (a number, or one per
        trace: a tensor ``(batch,)``, which bounds many prefixes in one pass). For a spec with an
        unbounded future operator, ``x`` is the samples so far and ``horizon + 1 + past_lag``
        unknown ones after them: under max/min, more unknown samples within the same bounds change
        nothing."""
        self.known, self._undefined = known, None
        out = self.evaluate_unchecked(x if self.unbounded else x[:, : self.horizon + 1])
        return out[..., 0]

    def predicate_values(self, node: ast.Predicate, x: torch.Tensor) -> torch.Tensor:
        value = super().predicate_values(node, x)
        lo, hi = self._bounds[id(node)]
        times = torch.arange(x.shape[2], device=x.device)
        known = times < self.known if not isinstance(self.known, torch.Tensor) else times < self.known[:, None]
        nan = torch.isnan(value) & known  # (batch, T); read once, by first_undefined
        self._undefined = nan if self._undefined is None else self._undefined | nan
        lower = torch.where(known, value, torch.full_like(value, lo))
        upper = torch.where(known, value, torch.full_like(value, hi))
        return torch.stack([lower, upper])

    def first_undefined(self, streams: int) -> tuple[int, int] | None:
        """After ``bounds``: the earliest known sample where a predicate is NaN and its stream (row
        ``r`` of the input is stream ``r % streams``), or None where every predicate is defined."""
        nan = self._undefined
        if nan is None or not bool(nan.any()):
            return None
        where = nan.nonzero()
        r, t = (int(v) for v in where[int(torch.argmin(where[:, 1]))])
        return t, r % streams

    def constant(self, value: float, x: torch.Tensor) -> torch.Tensor:
        return torch.full((2, x.shape[0], x.shape[2]), value, dtype=x.dtype, device=x.device)

    def negate(self, values: torch.Tensor) -> torch.Tensor:
        return -values.flip(0)  # [lo, hi] -> [-hi, -lo]

