"""Quantitative semantics: how robustness values combine, one class per semantics.

The evaluator (``module.py``) walks the formula and calls these operations on tensors whose last
dimension is time. A semantics supplies n-ary ``conj`` (and, by default, ``disj`` as its dual),
windows over the future (``window_conj``), over the past (``past_window_conj``) and ``until``;
``since`` is ``until`` on reversed time. Adding a semantics is a subclass that overrides what
differs and one entry in ``SEMANTICS``: every operation has a generic default written from the
definitions.

Each semantics has two faces, both here: the tensor operations above, which the offline
robustness and the prefix monitor evaluate, and ``monoid(ops)``, its conjunction as a
commutative monoid over per-value statistics (``stat``, ``merge``, ``finish``), which the stream
monitors fold incrementally over Python floats or numpy arrays (``ops`` supplies the scalar
arithmetic of either backend). ``SEMANTICS`` is the one registry of names; ``SEMANTICS_NAMES``
lists them in order.

All operations are differentiable and keep per-sample cost independent of window lengths, except
``until``/``since`` of ``agm`` and ``smooth``, which cost O(T * window) (see docs/semantics.md).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import torch

from .names import SEMANTICS_NAMES
from .monoids import AgmMonoid, LogSumExpMonoid, MinMonoid, Monoid
from .windows import sliding_logsumexp, sliding_max, sliding_min, sliding_sum, until_max_min

__all__ = ["Semantics", "Standard", "Agm", "AgmUnshifted", "Smooth", "SEMANTICS", "SEMANTICS_NAMES", "make_semantics",
           "Monoid"]


def _shift_right(x: torch.Tensor, k: int, fill: float) -> torch.Tensor:
    """``x`` delayed by ``k`` samples along time, the first ``k`` filled with ``fill``; same length."""
    if k == 0:
        return x
    length = x.shape[-1]
    head = torch.full((*x.shape[:-1], min(k, length)), fill, dtype=x.dtype, device=x.device)
    return torch.cat([head, x[..., : max(length - k, 0)]], dim=-1)


class Semantics(ABC):
    """Base class. ``top``/``bottom`` are the robustness of ``true``/``false``."""

    name = "base"
    top = math.inf
    bottom = -math.inf

    # -- Boolean operators (over a stacked operand dimension)
    @abstractmethod
    def conj(self, xs: torch.Tensor, dim: int) -> torch.Tensor:
        """The n-ary conjunction of the values along ``dim``."""

    def disj(self, xs: torch.Tensor, dim: int) -> torch.Tensor:
        return -self.conj(-xs, dim)

    def conj_many(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """The conjunction of equally shaped tensors (default: stack, then ``conj``)."""
        return self.conj(torch.stack(parts), 0)

    def disj_many(self, parts: list[torch.Tensor]) -> torch.Tensor:
        return self.disj(torch.stack(parts), 0)

    # -- future windows: out[t] = conj(x[t : t + w])
    def window_conj(self, x: torch.Tensor, w: int) -> torch.Tensor:
        return self.conj(x.unfold(-1, w, 1), -1)

    def window_disj(self, x: torch.Tensor, w: int) -> torch.Tensor:
        return -self.window_conj(-x, w)

    # -- past windows: out[t] = conj(x[max(0, t - b) : t - a + 1]); b None means from 0
    def past_window_conj(self, x: torch.Tensor, a: int, b: int | None) -> torch.Tensor:
        length = x.shape[-1]
        span = length if b is None else b
        padded = torch.cat([torch.full((*x.shape[:-1], span), self.top, dtype=x.dtype, device=x.device), x], -1)
        return self.window_conj(padded, span - a + 1)[..., :length]

    def past_window_disj(self, x: torch.Tensor, a: int, b: int | None) -> torch.Tensor:
        return -self.past_window_conj(-x, a, b)

    # -- unbounded future windows over a finite trace: out[t] = conj(x[t:]), past windows on reversed time
    def suffix_conj(self, x: torch.Tensor) -> torch.Tensor:
        return self.past_window_conj(x.flip(-1), 0, None).flip(-1)

    def suffix_disj(self, x: torch.Tensor) -> torch.Tensor:
        return -self.suffix_conj(-x)

    def until_unbounded(self, left: torch.Tensor, right: torch.Tensor, a: int) -> torch.Tensor:
        """``until[a, inf)`` to the end of a finite trace, for t in [0, L - a): ``since[a, inf)`` on
        reversed time (the ``left`` samples between t and t' are the same set either way round)."""
        out = self.since(left.flip(-1), right.flip(-1), a, None).flip(-1)
        return out[..., : left.shape[-1] - a]

    # -- until over [a, b]: out[t] = disj over t' of conj(right[t'], conj(left[t .. t'-1]))
    def until(self, left: torch.Tensor, right: torch.Tensor, a: int, b: int) -> torch.Tensor:
        """Generic definition: O(T * (b - a + 1)) time and memory."""
        n_out = left.shape[-1] - b
        terms = []
        for k in range(a, b + 1):
            r = right[..., k : k + n_out]
            if k == 0:
                terms.append(r)
            else:
                g = self.window_conj(left, k)[..., :n_out]
                terms.append(self.conj(torch.stack([r, g]), 0))
        return self.disj(torch.stack(terms), 0)

    def since(self, left: torch.Tensor, right: torch.Tensor, a: int, b: int | None) -> torch.Tensor:
        """``since`` is ``until`` on reversed time, with samples before 0 that never count."""
        length = left.shape[-1]
        span = length if b is None else b
        pad_l = torch.full((*left.shape[:-1], span), self.top, dtype=left.dtype, device=left.device)
        pad_r = torch.full_like(pad_l, self.bottom)
        lp = torch.cat([pad_l, left], -1).flip(-1)
        rp = torch.cat([pad_r, right], -1).flip(-1)
        return self._until_with_padding(lp, rp, a, span, span).flip(-1)

    def _until_with_padding(self, left, right, a, b, pad):
        """``until`` where the last ``pad`` samples of ``right`` and ``left`` are padding.

        With ``top``/``bottom`` padding that the semantics ignores (max-min, log-sum-exp) this is
        plain ``until``; semantics that average (AGM) override it to drop padded terms.
        """
        return self.until(left, right, a, b)

    def prev_fill(self) -> float:
        """The value of ``prev phi`` at time 0 (weak previous, as rtamt): ``top``."""
        return self.top

    def describe(self) -> str:
        return self.name

    @abstractmethod
    def monoid(self, ops: Any) -> Monoid:
        """The stream face: this semantics' conjunction as a monoid over ``ops``' values."""


class Standard(Semantics):
    """Classical max/min robustness (Donze-Maler), discrete time, rtamt's conventions."""

    name = "standard"

    def monoid(self, ops):
        return MinMonoid(ops)

    def conj(self, xs, dim):
        return xs.amin(dim)

    def disj(self, xs, dim):
        return xs.amax(dim)

    def conj_many(self, parts):
        out = parts[0]
        for p in parts[1:]:
            out = torch.minimum(out, p)
        return out

    def disj_many(self, parts):
        out = parts[0]
        for p in parts[1:]:
            out = torch.maximum(out, p)
        return out

    def window_conj(self, x, w):
        return sliding_min(x, w)

    def window_disj(self, x, w):
        return sliding_max(x, w)

    def past_window_conj(self, x, a, b):
        if b is None:
            return _shift_right(x.cummin(-1).values, a, math.inf)
        return super().past_window_conj(x, a, b)

    def past_window_disj(self, x, a, b):
        if b is None:
            return _shift_right(x.cummax(-1).values, a, -math.inf)
        return -super().past_window_conj(-x, a, b)

    def until(self, left, right, a, b):
        n_out = left.shape[-1] - b
        rho = until_max_min(left[..., a:], right[..., a:], b - a)
        if a == 0:
            return rho
        return torch.minimum(sliding_min(left, a)[..., :n_out], rho)


class Agm(Semantics):
    """Arithmetic-geometric mean robustness (Mehdipour, Vasile, Belta, ACC 2019).

    Conjunction of m values: ``(prod(1 + r_i))^(1/m) - 1`` when all are positive, else the mean of
    the negative parts ``(1/m) sum min(r_i, 0)``; disjunction is the dual ``-conj(-r)``; ``G`` is the
    conjunction over the window's samples. Predicates should lie in [-1, 1].
    """

    name = "agm"
    top = 1.0

    def monoid(self, ops):
        return AgmMonoid(ops, shifted=self.shifted)

    bottom = -1.0
    shifted = True

    def _log(self, x: torch.Tensor, positive: torch.Tensor) -> torch.Tensor:
        # Masked before the log so that neither branch produces NaN values or gradients.
        if self.shifted:
            return torch.log1p(torch.where(positive, x, torch.zeros_like(x)))
        return torch.log(torch.where(positive, x, torch.ones_like(x)))

    def _mean_from_log(self, mean_log: torch.Tensor) -> torch.Tensor:
        return torch.expm1(mean_log) if self.shifted else torch.exp(mean_log)

    def _combine(self, n, n_nonpos, sum_log, sum_neg):
        """Conjunction from its sufficient statistics over ``n`` values (``n`` may be 0: ``top``)."""
        safe_n = n.clamp(min=1)
        value = torch.where(n_nonpos > 0.5, sum_neg / safe_n, self._mean_from_log(sum_log / safe_n))
        return torch.where(n > 0.5, value, torch.full_like(value, self.top))

    def _stats(self, x: torch.Tensor, valid: torch.Tensor | None = None):
        positive = x > 0
        one = torch.ones_like(x)
        nonpos = (~positive).to(x.dtype)
        log = self._log(x, positive)
        neg = x.clamp(max=0)
        if valid is not None:
            zero = torch.zeros_like(x)
            one = torch.where(valid, one, zero)
            nonpos = torch.where(valid, nonpos, zero)
            log = torch.where(valid, log, zero)
            neg = torch.where(valid, neg, zero)
        return one, nonpos, log, neg

    def conj(self, xs, dim):
        n, nonpos, log, neg = (s.sum(dim) for s in self._stats(xs))
        return self._combine(n, nonpos, log, neg)

    def window_conj(self, x, w):
        n, nonpos, log, neg = (sliding_sum(s, w) for s in self._stats(x))
        return self._combine(n, nonpos, log, neg)

    def past_window_conj(self, x, a, b):
        length = x.shape[-1]
        if b is None:
            sums = [_shift_right(s.cumsum(-1), a, 0.0) for s in self._stats(x)]
            return self._combine(*sums)
        valid = torch.cat([torch.zeros((*x.shape[:-1], b), dtype=torch.bool, device=x.device),
                           torch.ones_like(x, dtype=torch.bool)], -1)
        padded = torch.cat([torch.zeros((*x.shape[:-1], b), dtype=x.dtype, device=x.device), x], -1)
        sums = [sliding_sum(s, b - a + 1)[..., :length] for s in self._stats(padded, valid)]
        return self._combine(*sums)

    def until(self, left, right, a, b):
        return self._until(left, right, a, b, None)

    def _until_with_padding(self, left, right, a, b, pad):
        valid = torch.ones_like(right, dtype=torch.bool)
        valid[..., right.shape[-1] - pad:] = False
        return self._until(left, right, a, b, valid)

    def _until(self, left, right, a, b, valid_right):
        """Running statistics over t' = t + k: O(T) memory, O(T * (b + 1)) time."""
        n_out = left.shape[-1] - b
        zeros = torch.zeros_like(left[..., :n_out])
        g_n, g_nonpos, g_log, g_neg = zeros, zeros, zeros, zeros  # stats of left[t .. t+k-1]
        o_n, o_nonpos, o_log, o_neg = zeros, zeros, zeros, zeros  # stats of the negated terms
        for k in range(b + 1):
            if k >= a:
                r = right[..., k : k + n_out]
                if k == 0:
                    term = r
                else:
                    g = self._combine(g_n, g_nonpos, g_log, g_neg)
                    term = self.conj(torch.stack([r, g]), 0)
                v = None if valid_right is None else valid_right[..., k : k + n_out]
                n, nonpos, log, neg = self._stats(-term, v)
                o_n, o_nonpos, o_log, o_neg = o_n + n, o_nonpos + nonpos, o_log + log, o_neg + neg
            n, nonpos, log, neg = self._stats(left[..., k : k + n_out])
            g_n, g_nonpos, g_log, g_neg = g_n + n, g_nonpos + nonpos, g_log + log, g_neg + neg
        # disjunction = -conj(-terms); no valid term at all gives bottom
        conj_neg = self._combine(o_n, o_nonpos, o_log, o_neg)
        return torch.where(o_n > 0.5, -conj_neg, torch.full_like(conj_neg, self.bottom))


class AgmUnshifted(Agm):
    """The AGM variant of the seed paper's code: ``(prod r_i)^(1/m)`` when all are positive."""

    name = "agm-unshifted"
    shifted = False


class Smooth(Semantics):
    """Soft min/max by log-sum-exp with temperature ``tau`` (stlcg-style).

    ``softmax(x) = log(sum exp(tau x)) / tau``, ``softmin(x) = -softmax(-x)``. For n values,
    ``max(x) <= softmax(x) <= max(x) + log(n)/tau`` and ``min(x) - log(n)/tau <= softmin(x) <= min(x)``;
    both tend to ``standard`` as ``tau -> inf``.
    """

    name = "smooth"

    def __init__(self, temperature: float = 10.0):
        if not (temperature > 0 and math.isfinite(temperature)):
            raise ValueError(f"the temperature must be a positive finite number, got {temperature}")
        self.tau = float(temperature)

    def monoid(self, ops):
        return LogSumExpMonoid(ops, self.tau)

    def conj(self, xs, dim):
        return -torch.logsumexp(-self.tau * xs, dim) / self.tau

    def disj(self, xs, dim):
        return torch.logsumexp(self.tau * xs, dim) / self.tau

    def window_conj(self, x, w):
        return -sliding_logsumexp(-self.tau * x, w) / self.tau

    def window_disj(self, x, w):
        return sliding_logsumexp(self.tau * x, w) / self.tau

    def past_window_conj(self, x, a, b):
        if b is None:
            return _shift_right(-torch.logcumsumexp(-self.tau * x, -1) / self.tau, a, math.inf)
        return super().past_window_conj(x, a, b)

    def until(self, left, right, a, b):
        """Running log-sum-exp over t' = t + k: O(T) memory, O(T * (b + 1)) time."""
        n_out = left.shape[-1] - b
        tau = self.tau
        inner = torch.full_like(left[..., :n_out], -math.inf)  # logsumexp(-tau * left[t .. t+k-1])
        outer = torch.full_like(inner, -math.inf)  # logsumexp over k of tau * term_k
        for k in range(b + 1):
            if k >= a:
                r = right[..., k : k + n_out]
                term_lse = torch.logaddexp(-tau * r, inner)  # softmin(r, left window) = -term_lse / tau
                outer = torch.logaddexp(outer, -term_lse)
            inner = torch.logaddexp(inner, -tau * left[..., k : k + n_out])
        return outer / tau

    def describe(self) -> str:
        return f"smooth (temperature {self.tau:g})"


#: The one registry of semantics names: the CLI's choices, scenarios, monitors and the compiler read it.
SEMANTICS: dict[str, type[Semantics]] = {
    "standard": Standard,
    "agm": Agm,
    "agm-unshifted": AgmUnshifted,
    "smooth": Smooth,
}
if tuple(SEMANTICS) != SEMANTICS_NAMES:  # pragma: no cover - a registry edited on one side only
    raise ImportError(f"compile/names.py lists {SEMANTICS_NAMES}, the registry {tuple(SEMANTICS)}")


def make_semantics(name: str, **options) -> Semantics:
    """The semantics called ``name`` with its options (``temperature`` for ``smooth``)."""
    if name not in SEMANTICS:
        raise ValueError(f"unknown semantics '{name}'; choose one of {', '.join(SEMANTICS)}")
    cls = SEMANTICS[name]
    if cls is Smooth:
        return Smooth(**{k: v for k, v in options.items() if k == "temperature"})
    return cls()
