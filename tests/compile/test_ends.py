"""The end-of-trace policies (``stlc.compile.ends``) against the brute-force definitions, rtamt's
windows cut at the last sample, and every continuation of the trace."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile import make_semantics
from stlc.compile.ends import EndRobustness, verdict_of
from stlc.compile.module import Robustness
from stlc.parse import ast, horizon, loads
from stlc.parse.analysis import unbounded_future
from tests.compile.test_robustness import rtamt_signal
from tests.support.reference import expr_value, rho_end
from tests.support.strategies import HEADER, close, formulas, rtamt_formulas, unbounded_formulas

STANDARD = make_semantics("standard")


def _spec(formula: str):
    return loads(HEADER + f"spec s = {formula}").spec()


def _values(trace: np.ndarray):
    """``predicate(p, u)`` of ``rho_end``: the predicate's value at sample ``u`` of ``trace`` ``(T, 3)``, twice."""
    data = {name: trace[:, i].tolist() for i, name in enumerate("xyz")}

    def value(p: ast.Predicate, u: int) -> tuple[float, float]:
        left, right = expr_value(p.left, data, u), expr_value(p.right, data, u)
        v = left - right if p.op in (">", ">=") else right - left
        return v, v

    return value


def _brute(spec, trace: np.ndarray, end: str) -> np.ndarray:
    """``rho_end`` at every real step of one trace ``(T, 3)``: ``(2, T)``."""
    known = trace.shape[0]
    value = _values(trace)
    # each predicate's bounds over the declared ranges are the prefix monitor's (tested with it): what is
    # tested here is what every window reads
    ranges = EndRobustness(spec, STANDARD)._bounds
    predicate = lambda p, u: value(p, u) if u < known else ranges[id(p)]  # noqa: E731
    return np.array([rho_end(spec.formula, predicate, t, known, end) for t in range(known)]).T


def _traces(draw_length: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(draw_length, 3))


def _at_every_step(f: EndRobustness, trace: np.ndarray) -> np.ndarray:
    return f.evaluate_padded(torch.from_numpy(trace)[None])[:, 0, : trace.shape[0]].numpy()


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_interval_policy_matches_the_definitions(formula: str, length: int, seed: int) -> None:
    spec = _spec(formula)
    trace = _traces(length, seed)
    got = _at_every_step(EndRobustness(spec, STANDARD), trace)
    assert close(got, _brute(spec, trace, "interval")), (formula, got, _brute(spec, trace, "interval"))
    assert np.all(got[0] <= got[1])


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_truncate_policy_matches_the_definitions(formula: str, length: int, seed: int) -> None:
    spec = _spec(formula)
    trace = _traces(length, seed)
    got = _at_every_step(EndRobustness(spec, STANDARD, end="truncate"), trace)
    assert np.array_equal(got[0], got[1])
    assert close(got, _brute(spec, trace, "truncate")), formula


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rtamt_formulas, st.integers(2, 8), st.integers(0, 2**32 - 1))  # rtamt fails on 1 sample
def test_truncate_policy_is_rtamts_offline_monitor_at_every_step(formula: str, length: int, seed: int) -> None:
    spec = _spec(formula)
    trace = _traces(length, seed)
    got = _at_every_step(EndRobustness(spec, STANDARD, end="truncate"), trace)[0]
    assert close(got, rtamt_signal(spec, trace), 1e-12), formula


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.integers(0, 3), st.integers(0, 2**32 - 1))
def test_where_every_window_fits_both_policies_are_the_plain_robustness_bit_for_bit(formula: str, extra: int,
                                                                                   seed: int) -> None:
    spec = _spec(formula)
    if unbounded_future(spec.formula):
        return  # an unbounded window never fits a finite trace: the policies say what its tail reads
    trace = torch.from_numpy(_traces(horizon(spec.formula) + 1 + extra, seed))
    plain = stlc.compile(spec, "standard").at(trace, 0)
    for end in ("interval", "truncate"):
        got = EndRobustness(spec, STANDARD, end=end).at(trace, 0)
        assert float(got[0]) == float(got[1]) == float(plain) or (math.isnan(plain) and got.isnan().all())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_every_continuation_within_the_ranges_lies_in_the_interval(formula: str, known: int, seed: int) -> None:
    """Soundness: the trace continued by random samples in [-1, 1] (and by the extremes), read as the
    interval policy reads it (bounded windows on into the continuation, unbounded ones to the last
    real sample), has a robustness inside the interval."""
    spec = _spec(formula)
    rng = np.random.default_rng(seed)
    trace = rng.uniform(-1, 1, size=(known, 3))
    lower, upper = EndRobustness(spec, STANDARD).at(torch.from_numpy(trace), 0).tolist()
    far = known + 8
    for tail in [rng.uniform(-1, 1, size=(far + 30, 3)) for _ in range(4)] + [np.full((far + 30, 3), v)
                                                                               for v in (-1.0, 1.0)]:
        continued = np.concatenate([trace, tail])
        value, _ = rho_end(spec.formula, _values(continued), 0, known, "interval", far)
        assert lower - 1e-12 <= value <= upper + 1e-12, (formula, lower, value, upper)
