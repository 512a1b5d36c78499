"""The semantics' stream faces: each conjunction as a commutative monoid over statistics, on any
arithmetic backend (floats or numpy arrays: ``stlc.monitor.stream``), without torch."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

__all__ = ["Monoid", "MinMonoid", "AgmMonoid", "LogSumExpMonoid"]


class Monoid(ABC):
    """A conjunction as a commutative monoid over statistics: ``stat``, ``merge``, ``finish``.

    ``finish(None)`` is the conjunction of nothing (``top``). Disjunction is ``-conj(-x)``. ``ops``
    is the arithmetic backend (floats or numpy arrays, ``stlc.monitor.stream``).
    """

    top = math.inf
    bottom = -math.inf

    def __init__(self, ops: Any):
        self.ops = ops

    @abstractmethod
    def stat(self, v: Any) -> Any:
        """The statistic of one value."""

    @abstractmethod
    def merge(self, a: Any, b: Any) -> Any:
        """Two statistics combined (associative, commutative)."""

    @abstractmethod
    def finish(self, s: Any) -> Any:
        """The conjunction from a statistic (``None``: of nothing, ``top``)."""

    def conj(self, values: list) -> Any:
        acc = None
        for v in values:
            s = self.stat(v)
            acc = s if acc is None else self.merge(acc, s)
        return self.finish(acc)

    def disj(self, values: list) -> Any:
        return -self.conj([-v for v in values])


class MinMonoid(Monoid):
    """The standard semantics' conjunction: the minimum."""

    def stat(self, v):
        return v

    def merge(self, a, b):
        return self.ops.minimum(a, b)

    def finish(self, s):
        return self.top if s is None else s


class AgmMonoid(Monoid):
    """AGM's conjunction from (count, non-positive count, sum of logs, sum of negative parts)."""

    top, bottom = 1.0, -1.0

    def __init__(self, ops: Any, shifted: bool = True):
        super().__init__(ops)
        self.shifted = shifted

    def stat(self, v):
        ops = self.ops
        positive = ops.gt0(v)
        log = ops.log1p_pos(v) if self.shifted else ops.log_pos(v)
        return (1.0, 1.0 - ops.indicator(positive), log, ops.clamp_neg(v))

    def merge(self, a, b):
        return (a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3])

    def finish(self, s):
        if s is None:
            return self.top
        n, nonpos, log, neg = s
        ops = self.ops
        gm = ops.expm1(log / n) if self.shifted else ops.exp(log / n)
        return ops.where(nonpos > 0.5, neg / n, gm)


class LogSumExpMonoid(Monoid):
    """The smooth semantics' conjunction: a soft minimum, carried as ``logsumexp(-tau v)``."""

    def __init__(self, ops: Any, tau: float):
        super().__init__(ops)
        self.tau = tau

    def stat(self, v):
        return -self.tau * v

    def merge(self, a, b):
        return self.ops.logaddexp(a, b)

    def finish(self, s):
        return self.top if s is None else -s / self.tau
