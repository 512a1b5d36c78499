"""Future operators without an upper bound (``always p``, ``G[a, inf)``, ``p until q``): over a
finite trace the value at t reads every later sample. Against the brute-force reference in every
semantics, against rtamt's discrete-time offline monitor, and by hand."""

from __future__ import annotations


import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.parse import loads
from stlc.parse.analysis import unbounded_future
from tests.compile.test_robustness import SEMANTICS, check_against_reference, rtamt_signal
from tests.support.strategies import HEADER, close, signals, unbounded_formulas


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(unbounded_formulas, st.sampled_from(SEMANTICS), st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_unbounded_operators_match_the_brute_force_reference(formula: str, semantics: str, extra: int,
                                                             seed: int) -> None:
    check_against_reference(formula, semantics, extra, seed)


@pytest.mark.parametrize("formula", [
    "always (x > 0)", "eventually (x > 0.25)", "(x > -0.5) until (y > 0.5)", "always (x > 0 -> eventually (y > 0))",
    "eventually (always (z < 0.5))", "always (once[0, 2] (x > 0))", "not (eventually (historically (y > -0.2)))",
    "(x > -0.8 or y > 0) until (eventually (z > 0.5))",
])
@pytest.mark.parametrize("seed", range(5))
def test_unbounded_operators_match_rtamt(formula: str, seed: int) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    assert unbounded_future(spec.formula)
    trace = signals(12, np.random.default_rng(seed))[0]
    want = rtamt_signal(spec, trace)
    got = stlc.compile(spec, "standard").signal(torch.from_numpy(trace)).numpy()
    assert close(got, want, 1e-12), (formula, got, want)


def test_unbounded_operators_by_hand() -> None:
    doc = loads("signal x, y\nspec g = G x > 0\nspec late = always[2, inf) x > 0\nspec u = x > 0 until y > 0\n"
                "spec f = F (x > 0.5 and G y > 0)\n")
    x = torch.tensor([[0.5, -0.1], [0.3, 0.2], [0.7, -0.3], [0.1, 0.4], [-0.2, 0.9]], dtype=torch.float64)
    value = lambda name: stlc.compile(doc.spec(name), "standard").signal(x).tolist()  # noqa: E731
    assert value("g") == [-0.2] * 5  # the suffix minimum of x: -0.2 is the last sample
    assert value("late") == [-0.2, -0.2, -0.2]  # x from t + 2 on; defined while t + 2 is in the trace
    # y > 0 first at t = 1 (0.2, with x(0) = 0.5 before it), then at 3 (0.4 after min x = 0.3), at 4 (0.9 after 0.1)
    assert value("u") == pytest.approx([0.3, 0.3, 0.4, 0.4, 0.9])
    assert value("f")[0] == pytest.approx(-0.3)  # G y > 0 is at most -0.3 before t = 3; x > 0.5 fails after


def test_the_horizon_counts_the_least_an_unbounded_operator_reads() -> None:
    doc = loads("signal x\nspec s = always[3, inf) (eventually[0, 2] x > 0)\n")
    f = stlc.compile(doc.spec(), "standard")
    assert (f.horizon, f.unbounded) == (5, True)
    with pytest.raises(stlc.errors.StlTraceError, match="needs at least 6 samples"):
        f(torch.zeros(5, 1, dtype=torch.float64))
