"""Sliding-window kernels over the last (time) dimension, O(T) whatever the window length.

Every kernel returns, for a window of ``w`` samples, the ``L - w + 1`` values
``out[..., t] = reduce(x[..., t : t + w])``. Short windows use ``unfold`` (fast for a handful of
samples). Min and max up to ``DOUBLING_WINDOW`` samples use doubling (``log2 w`` elementwise passes,
measured fastest on these CPUs); longer windows, and all sums and log-sum-exps, split time into
blocks of ``w`` samples and combine a suffix scan of one block with a prefix scan of the next
(van Herk / Gil-Werman), a constant number of passes whatever ``w``. The blocking also keeps float64
sums accurate to about ``w`` roundings instead of ``T``. All kernels are differentiable and run
unchanged on CPU and CUDA.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .arrays import (DIRECT_UNTIL_WINDOW, DOUBLING_WINDOW, SMALL_WINDOW, doubling_windows, past_window_bounds,
                     until_running_min)

__all__ = [
    "sliding_max", "sliding_min", "sliding_sum", "sliding_logsumexp", "suffix_clamp_scan",
    "until_max_min", "past_window_bounds", "SMALL_WINDOW", "DOUBLING_WINDOW", "DIRECT_UNTIL_WINDOW",
]

def _blocks(x: torch.Tensor, w: int, fill: float) -> tuple[torch.Tensor, int]:
    """``x`` padded with ``fill`` to whole blocks of ``w`` and viewed as ``(..., nb, w)``."""
    length = x.shape[-1]
    nb = max(1, math.ceil(length / w))
    pad = nb * w - length
    if pad:
        x = F.pad(x, (0, pad), value=fill)
    return x.reshape(*x.shape[:-1], nb, w), nb


def _check(x: torch.Tensor, w: int) -> int:
    if w < 1:
        raise ValueError(f"window length must be at least 1, got {w}")
    n_out = x.shape[-1] - w + 1
    if n_out < 1:
        raise ValueError(f"window of {w} samples is longer than the {x.shape[-1]} samples given")
    return n_out


def _combine(x: torch.Tensor, w: int, fill: float, prefix, suffix, join, aligned_exact: bool) -> torch.Tensor:
    n_out = _check(x, w)
    blocks, nb = _blocks(x, w, fill)
    flat = (*x.shape[:-1], nb * w)
    pre = prefix(blocks).reshape(flat)
    suf = suffix(blocks).reshape(flat)
    head = suf[..., :n_out]
    tail = pre[..., w - 1 : w - 1 + n_out]
    if aligned_exact:  # idempotent reductions: the aligned case needs no special treatment
        return join(head, tail)
    aligned = (torch.arange(n_out, device=x.device) % w) == 0
    return torch.where(aligned, head, join(head, tail))


def _sliding_extreme(x: torch.Tensor, w: int, largest: bool) -> torch.Tensor:
    _check(x, w)
    if w == 1:
        return x
    if w <= SMALL_WINDOW:
        windows = x.unfold(-1, w, 1)
        return windows.amax(-1) if largest else windows.amin(-1)
    op = torch.maximum if largest else torch.minimum
    if w <= DOUBLING_WINDOW:
        return doubling_windows(x, w, op)
    scan = (lambda b: b.cummax(-1).values) if largest else (lambda b: b.cummin(-1).values)
    return _combine(x, w, -math.inf if largest else math.inf, scan,
                    lambda b: scan(b.flip(-1)).flip(-1), op, aligned_exact=True)


def sliding_max(x: torch.Tensor, w: int) -> torch.Tensor:
    """``max(x[..., t : t + w])`` for every full window."""
    return _sliding_extreme(x, w, largest=True)


def sliding_min(x: torch.Tensor, w: int) -> torch.Tensor:
    """``min(x[..., t : t + w])`` for every full window."""
    return _sliding_extreme(x, w, largest=False)


def sliding_sum(x: torch.Tensor, w: int) -> torch.Tensor:
    """``sum(x[..., t : t + w])`` for every full window, with blocked (accurate) prefix sums."""
    _check(x, w)
    if w == 1:
        return x
    if w <= SMALL_WINDOW:
        return x.unfold(-1, w, 1).sum(-1)
    return _combine(
        x, w, 0.0,
        lambda b: b.cumsum(-1),
        lambda b: b.flip(-1).cumsum(-1).flip(-1),
        torch.add, aligned_exact=False,
    )


def sliding_logsumexp(x: torch.Tensor, w: int) -> torch.Tensor:
    """``logsumexp(x[..., t : t + w])`` for every full window, numerically stable."""
    _check(x, w)
    if w == 1:
        return x
    if w <= SMALL_WINDOW:
        return torch.logsumexp(x.unfold(-1, w, 1), -1)
    return _combine(
        x, w, -math.inf,
        lambda b: torch.logcumsumexp(b, -1),
        lambda b: torch.logcumsumexp(b.flip(-1), -1).flip(-1),
        torch.logaddexp, aligned_exact=False,
    )


def suffix_clamp_scan(lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Compose clamps from each position to the end of the last dimension.

    Position ``p`` holds the function ``f_p(v) = clamp(v, lo_p, hi_p)`` (``lo_p <= hi_p``); the
    result at ``p`` is the clamp ``f_p o f_{p+1} o ... o f_{n-1}``. A Hillis-Steele doubling
    scan: ``ceil(log2 n)`` vectorized steps.
    """
    n = lo.shape[-1]
    k = 1
    while k < n:
        l1, h1 = lo[..., :-k], hi[..., :-k]
        l2, h2 = lo[..., k:], hi[..., k:]
        new_lo = torch.minimum(torch.maximum(l2, l1), h1)
        new_hi = torch.minimum(torch.maximum(h2, l1), h1)
        lo = torch.cat([new_lo, lo[..., n - k:]], dim=-1)
        hi = torch.cat([new_hi, hi[..., n - k:]], dim=-1)
        k *= 2
    return lo, hi


def until_max_min(left: torch.Tensor, right: torch.Tensor, w: int) -> torch.Tensor:
    """``max over t' in [t, t+w] of min(right[t'], min(left[t .. t'-1]))`` for t in [0, L - w).

    The max-min (standard) until with the interval ``[0, w]``. Windows up to
    ``DIRECT_UNTIL_WINDOW`` use a running minimum; longer ones cost O(T log w): time is cut into
    blocks of ``w + 1`` samples; the part of the window inside the block of ``t`` is a suffix
    composition of clamps ``v -> max(right, min(left, v))``, the part in the next block a prefix
    max of ``min(right, exclusive prefix min of left)``.
    """
    if w == 0:
        return right
    length = left.shape[-1]
    n_out = length - w
    if n_out < 1:
        raise ValueError(f"until over [0, {w}] needs more than {w} samples, got {length}")
    if w <= DIRECT_UNTIL_WINDOW:  # 2w + 1 elementwise passes: fastest for short windows
        return until_running_min(left, right, w, torch.maximum, torch.minimum)
    size = w + 1
    lb, nb = _blocks(left, size, math.inf)
    rb, _ = _blocks(right, size, -math.inf)
    flat = (*left.shape[:-1], nb * size)
    inner, _ = suffix_clamp_scan(rb, torch.maximum(rb, lb))
    inner = inner.reshape(flat)
    suffix_min = lb.flip(-1).cummin(-1).values.flip(-1).reshape(flat)
    exclusive_min = torch.cat(
        [torch.full_like(lb[..., :1], math.inf), lb[..., :-1].cummin(-1).values], dim=-1)
    reach = torch.minimum(rb, exclusive_min).cummax(-1).values.reshape(flat)
    a = inner[..., :n_out]
    later = torch.minimum(suffix_min[..., :n_out], reach[..., w : w + n_out])
    aligned = (torch.arange(n_out, device=left.device) % size) == 0
    return torch.where(aligned, a, torch.maximum(a, later))
