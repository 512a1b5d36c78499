"""``stlc.compile.arrays``: the numpy evaluator ``stlc check`` runs under the standard semantics,
against the brute-force definitions, rtamt, and the torch evaluators it stands in for (bit for bit:
min and max are exact, whatever the algorithm)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlc.compile import make_semantics
from stlc.compile.arrays import ArrayRobustness, since_standard, until_standard, until_unbounded
from stlc.compile.ends import EndRobustness
from stlc.compile.module import Robustness
from stlc.errors import StlTraceError
from stlc.parse import horizon, loads
from tests.compile.test_ends import _brute, _spec, _traces
from tests.compile.test_robustness import rtamt_signal
from tests.support.strategies import HEADER, close, formulas, rtamt_formulas, unbounded_formulas

STANDARD = make_semantics("standard")


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_both_end_policies_match_the_definitions(formula: str, length: int, seed: int) -> None:
    spec = _spec(formula)
    trace = _traces(length, seed)
    for end in ("interval", "truncate"):
        got = ArrayRobustness(spec, end).signal(trace)[:, :length]
        assert close(got, _brute(spec, trace, end)), (formula, end, got)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rtamt_formulas, st.integers(2, 8), st.integers(0, 2**32 - 1))  # rtamt fails on 1 sample
def test_truncate_is_rtamts_offline_monitor(formula: str, length: int, seed: int) -> None:
    spec = _spec(formula)
    trace = _traces(length, seed)
    got = ArrayRobustness(spec, "truncate").signal(trace)[0, :length]
    assert close(got, rtamt_signal(spec, trace), 1e-12), formula


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.integers(1, 14), st.integers(0, 2**32 - 1))
def test_every_policy_is_the_torch_evaluators_bit_for_bit(formula: str, length: int, seed: int) -> None:
    spec = _spec(formula)
    trace = _traces(length, seed)
    plain = Robustness(spec, STANDARD, fused=False)
    if length > plain.horizon:
        assert np.array_equal(ArrayRobustness(spec).signal(trace), plain.signal(torch.from_numpy(trace)).numpy())
    for end in ("interval", "truncate"):
        want = EndRobustness(spec, STANDARD, end=end, check_finite=False).evaluate_padded(
            torch.from_numpy(trace)[None])[:, 0].numpy()
        assert np.array_equal(ArrayRobustness(spec, end).signal(trace), want), (formula, end)


LONG = ["x > 0 until[0, 50] y > 0.3", "x > -0.5 until[3, 100] y > 0.9", "x > -0.9 since[2, 80] y > 0.95",
        "x > -0.99 since y > 0.999", "always[0, 5000] x > -0.9999", "eventually[10, 4500] y > 0.9999",
        "x > -0.9 until y > 0.999", "x > -0.9 until[5, inf) y > 0.999", "historically[3, 700] x > -0.999",
        "once[0, 9000] y > 0.99999", "not (x > 0 until[0, 40] (y > 0.5 since[1, 33] z > 0.9))"]


@pytest.mark.parametrize("formula", LONG)
def test_long_windows_use_the_block_kernels_and_agree(formula: str) -> None:
    """Windows past the running-minimum and doubling lengths (32, 4096 samples) take the O(T log w)
    kernels; their values are the torch graph's."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    trace = np.random.default_rng(len(formula)).uniform(-1, 1, size=(12_000, 3))
    want = Robustness(spec, STANDARD, fused=False).signal(torch.from_numpy(trace)).numpy()
    assert np.array_equal(ArrayRobustness(spec).signal(trace), want)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 60), st.integers(0, 5), st.integers(0, 40), st.integers(0, 2**32 - 1))
def test_until_and_since_kernels_are_their_definitions(length: int, a: int, width: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    left, right = rng.uniform(-1, 1, (2, length)).round(1)  # ties on purpose
    b = a + width

    def until(t: int, last: int) -> float:
        terms = [min([right[u], *left[t:u]]) for u in range(t + a, min(last, length - 1) + 1)]
        return max(terms, default=-np.inf)

    if length > b:
        assert np.array_equal(until_standard(left, right, a, b), [until(t, t + b) for t in range(length - b)])
    if length > a:
        assert np.array_equal(until_unbounded(left, right, a), [until(t, length - 1) for t in range(length - a)])
    since = [max([min([right[u], *left[u + 1: t + 1]]) for u in range(max(0, t - b), t - a + 1)], default=-np.inf)
             for t in range(length)]
    assert np.array_equal(since_standard(left, right, a, b), since)


def test_bad_traces_name_the_signal_and_sample() -> None:
    spec = loads(HEADER + "spec s = always[0, 2] x / y >= 0").spec()
    trace = np.ones((4, 3))
    trace[2, 0] = np.inf
    with pytest.raises(StlTraceError, match="signal 'x' is inf at sample 2"):
        ArrayRobustness(spec).at(trace)
    trace[2] = (0.0, 0.0, 1.0)
    with pytest.raises(StlTraceError, match="the robustness at time 0 is undefined .* is undefined at sample 2"):
        ArrayRobustness(spec).at(trace)
    with pytest.raises(StlTraceError, match="sample 2: the robustness is undefined"):
        ArrayRobustness(spec, "interval").at(trace)
    with pytest.raises(StlTraceError, match="needs at least 3 samples"):
        ArrayRobustness(spec).at(np.ones((2, 3)))


def test_nesting_far_past_pythons_stack() -> None:
    """The evaluator recurses over the formula: deep specs run on the big stack (``stlc.nesting``)."""
    spec = loads(HEADER + "spec s = " + "not " * 5000 + "always[0, 1] " * 300 + "x > 0").spec()
    trace = np.random.default_rng(0).uniform(-1, 1, size=(400, 3))
    value = ArrayRobustness(spec).at(trace)
    assert value == Robustness(spec, STANDARD).at(torch.from_numpy(trace), 0).item()
    assert horizon(spec.formula) == 300
