"""The sliding-window kernels against numpy evaluated window by window, on every code path."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stlc.compile import windows
from stlc.compile.windows import (
    sliding_logsumexp,
    sliding_max,
    sliding_min,
    sliding_sum,
    suffix_clamp_scan,
    until_max_min,
)

# 1..8: unfold; 9..4096: doubling; above: van Herk blocks (sums and log-sum-exp: blocks above 8)
WINDOWS = [1, 2, 7, 8, 9, 16, 17, 31, 32, 33, 100, 4096, 4097, 5000]


@pytest.mark.parametrize("w", WINDOWS)
def test_sliding_reductions(w: int) -> None:
    rng = np.random.default_rng(w)
    x = rng.normal(size=(2, w + 3 * w // 2 + 5))
    win = np.lib.stride_tricks.sliding_window_view(x, w, axis=-1)
    t = torch.from_numpy(x)
    assert np.array_equal(sliding_max(t, w).numpy(), win.max(-1))
    assert np.array_equal(sliding_min(t, w).numpy(), win.min(-1))
    assert np.allclose(sliding_sum(t, w).numpy(), win.sum(-1), rtol=0, atol=1e-11)
    peak = win.max(-1, keepdims=True)
    lse = peak[..., 0] + np.log(np.exp(win - peak).sum(-1))
    assert np.allclose(sliding_logsumexp(t, w).numpy(), lse, rtol=0, atol=1e-11)


def test_window_paths_are_the_ones_documented() -> None:
    assert windows.SMALL_WINDOW == 8 and windows.DOUBLING_WINDOW == 4096


def test_windows_reject_impossible_lengths() -> None:
    with pytest.raises(ValueError, match="window of 5 samples is longer than the 3 samples given"):
        sliding_max(torch.zeros(3), 5)
    with pytest.raises(ValueError, match="at least 1"):
        sliding_sum(torch.zeros(3), 0)


def _until_reference(left: list[float], right: list[float], w: int) -> list[float]:
    return [max(min([right[tp]] + left[t:tp]) for tp in range(t, t + w + 1)) for t in range(len(left) - w)]


@pytest.mark.parametrize("w", [0, 1, 2, 5, 31, 32, 33, 40, 64, 100])
@pytest.mark.parametrize("length", [1, 2, 7, 101, 250])
def test_until_max_min(w: int, length: int) -> None:
    if w >= length:
        return
    rng = np.random.default_rng(length * 1000 + w)
    left, right = rng.normal(size=(2, length)), rng.normal(size=(2, length))
    got = until_max_min(torch.from_numpy(left), torch.from_numpy(right), w).numpy()
    for b in range(2):
        assert np.array_equal(got[b], _until_reference(left[b].tolist(), right[b].tolist(), w))


def test_suffix_clamp_scan_composes_clamps() -> None:
    rng = np.random.default_rng(0)
    lo = rng.normal(size=13)
    hi = lo + rng.uniform(0, 1, size=13)
    got_lo, got_hi = suffix_clamp_scan(torch.from_numpy(lo), torch.from_numpy(hi))
    for p in range(13):
        for v in (-math.inf, -0.3, 0.0, 0.7, math.inf):
            want = v
            for q in reversed(range(p, 13)):
                want = min(max(want, lo[q]), hi[q])
            assert min(max(v, got_lo[p].item()), got_hi[p].item()) == want


def test_long_float64_sums_stay_accurate() -> None:
    """Blocked prefix sums: error of a few roundings per window, not per 10^6 samples."""
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, size=10**6) + 1e3
    got = sliding_sum(torch.from_numpy(x), 50).numpy()
    idx = rng.choice(got.size, 500, replace=False)
    want = np.array([math.fsum(x[i : i + 50]) for i in idx])
    assert np.max(np.abs(got[idx] - want)) < 1e-9
