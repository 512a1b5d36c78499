"""The float prefix monitor (one stream, standard semantics): the torch interval monitor's values,
sample by sample, and its verdicts, resets and errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlc.compile import StlTraceError
from stlc.monitor import monitor
from stlc.monitor.prefix_float import FloatPrefix, NotFloatPrefix
from stlc.parse import horizon, loads
from tests.support.reference import STANDARD, rho, rho_bounds
from tests.support.strategies import HEADER, compound, leaves, unbounded_formulas

bounded = st.recursive(leaves, compound, max_leaves=7)
# wider windows than the shared strategies, so that final, changing and untouched operand entries all occur
wide = st.recursive(leaves, lambda c: st.one_of(
    compound(c),
    st.builds(lambda a, w, x: f"always[{a}, {a + w}] ({x})", st.integers(0, 6), st.integers(0, 12), c),
    st.builds(lambda a, w, x: f"eventually[{a}, {a + w}] ({x})", st.integers(0, 6), st.integers(0, 12), c),
    st.builds(lambda a, w, x: f"once[{a}, {a + w}] ({x})", st.integers(0, 4), st.integers(0, 8), c),
    st.builds(lambda a, w, x, y: f"({x}) until[{a}, {a + w}] ({y})", st.integers(0, 3), st.integers(0, 6), c, c)),
    max_leaves=6)


def _run_both(spec, trace: np.ndarray, require_float: bool = True):
    fast, slow = monitor(spec, "standard", "prefix"), monitor(spec, "standard", "prefix", backend="torch")
    assert slow.backend == "torch" and (fast.backend == "float" or not require_float)
    for k in range(trace.shape[0]):
        a, b = fast.update(trace[k].tolist()), slow.update(trace[k].tolist())
        assert (a.t, a.verdict, a.decided_at) == (b.t, b.verdict, b.decided_at), (k, a, b)
        assert a.lower == b.lower or (math.isnan(a.lower) and math.isnan(b.lower)), (k, a, b)  # same floats
        assert a.upper == b.upper, (k, a, b)
    return fast, slow


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(bounded, wide), st.integers(0, 2**32 - 1), st.sampled_from(["in", "out", "edge"]))
def test_the_float_monitor_gives_the_torch_monitors_intervals_sample_by_sample(formula, seed, where) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    rng = np.random.default_rng(seed)
    n = horizon(spec.formula) + 3
    if where == "in":  # inside the declared ranges
        trace = rng.uniform(-1, 1, size=(n, 3))
    elif where == "out":  # outside them too: the interval need not contain the result, but it is the same
        trace = rng.uniform(-2, 2, size=(n, 3))
    else:  # at the bounds and thresholds: ties everywhere
        trace = rng.choice([-1.0, 0.0, 0.25, 0.5, 1.0], size=(n, 3))
    fast, slow = _run_both(spec, trace)
    assert fast.finish() == slow.finish()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(unbounded_formulas, st.integers(0, 2**32 - 1), st.integers(0, 6))
def test_unbounded_specs_give_the_torch_intervals_and_the_offline_value_at_the_end(formula, seed, extra) -> None:
    """Future operators without an upper bound: the float monitor's lists grow by one entry per
    sample; its intervals are the torch backend's (which evaluates the samples so far and horizon
    + 1 + past lag unknown ones) and ``finish()`` the offline robustness. Unbounded operators
    inside unbounded future ones run the torch backend."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    trace = np.random.default_rng(seed).choice([-1.0, -0.3, 0.0, 0.25, 0.5, 0.9, 1.0], size=(horizon(spec.formula)
                                                                                          + 1 + extra, 3))
    fast, slow = _run_both(spec, trace, require_float=False)
    assert fast.finish() == slow.finish()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(bounded, unbounded_formulas), st.integers(0, 2**32 - 1))
def test_intervals_equal_a_brute_force_interval_evaluation(formula, seed) -> None:
    """Against tests/support/reference.py's interval evaluator, written from the definitions: the
    known predicate values, then each predicate's bounds at unseen samples, on a trace long enough
    for any continuation (unbounded specs: far more unknown samples than the monitor's tail)."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    mon = monitor(spec, "standard", "prefix")
    h = horizon(spec.formula)
    trace = np.random.default_rng(seed).choice([-1.0, -0.3, 0.0, 0.25, 0.5, 1.0], size=(h + 3, 3))
    signals = {name: trace[:, i].tolist() for i, name in enumerate("xyz")}
    bounds = mon._interval._bounds
    length = h + 1 if not mon.unbounded else None
    for k in range(trace.shape[0] if mon.unbounded else h + 1):  # bounded: up to the horizon (then exact)
        v = mon.update(trace[k].tolist())

        def predicate(p, u, k=k):
            if u <= k:
                value = rho(p, signals, u, STANDARD)
                return value, value
            return bounds[id(p)]

        n = length if length is not None else k + 1 + 3 * (h + 8)
        assert (v.lower, v.upper) == rho_bounds(spec.formula, predicate, 0, n), (formula, k)


def test_an_unbounded_always_grows_one_entry_per_sample_and_costs_the_same_late() -> None:
    spec = loads("signal x, y in [-1, 1]\nspec s = always (x > 0.5 -> eventually[0, 5] y > -0.99)\n").spec()
    mon = monitor(spec, "standard", "prefix")
    assert mon.backend == "float"
    trace = np.random.default_rng(3).uniform(-0.9, 1, size=(300, 2))
    lengths = []
    for k in range(300):
        mon.update(trace[k].tolist())
        lengths.append(sum(len(e.lo) for e in mon._float._entries.values()))
    assert len(set(np.diff(lengths))) == 1  # the same growth every sample: the work does not grow with t
    _run_both(spec, trace)


def test_an_unbounded_until_is_folded_as_its_pairs_become_final() -> None:
    doc = loads("signal x, y in [-1, 1]\nspec u = x > -0.5 until y > 0.5\n"
                "spec v = always[0, 3] ((x > -0.9) until[2, inf) (eventually[0, 2] y > 0.8))\n")
    for name in ("u", "v"):
        for seed in range(5):
            trace = np.random.default_rng(seed).uniform(-1, 1, size=(40, 2))
            fast, slow = _run_both(doc.spec(name), trace)
            assert fast.finish() == slow.finish()


def test_long_windows_cost_what_changes_not_the_window() -> None:
    """``always[0, 1000]``: the first sample recomputes two entries, whatever the window (the
    estimate that chooses the backend says so), and a nested long window is still covered."""
    doc = loads("signal x, y in [-1, 1]\nspec a = always[0, 1000] x > 0\n"
                "spec b = always[0, 10] eventually[0, 1000] (x > 0 and once[0, 500] y > 0)\n")
    for name in ("a", "b"):
        spec = doc.spec(name)
        trace = np.random.default_rng(1).uniform(-0.2, 1, size=(horizon(spec.formula) + 1, 2))
        _run_both(spec, trace)
    fp = monitor(doc.spec("a"), "standard", "prefix")._float
    order = fp._topological()
    assert fp._work(order)[0] < 20


def test_verdicts_decide_early_and_stay() -> None:
    spec = loads("signal x in [-1, 1]\nspec s = eventually[0, 5] x > 0.5 and always[0, 5] x > -0.5\n").spec()
    mon = monitor(spec, "standard", "prefix")
    got = [mon.update([v]) for v in (0.0, 0.7, 0.1, 0.2, 0.3, 0.4, 0.9)]
    assert [v.verdict for v in got] == ["undecided"] * 5 + ["satisfied", "satisfied"]
    assert (got[1].lower, got[1].upper) == (-0.5, 0.5) and got[5].lower == got[5].upper == pytest.approx(0.2)
    assert got[5].decided_at == 5 and got[6].t == 6 and got[6].lower == got[5].lower
    bad = [monitor(spec, "standard", "prefix").update([v]) for v in (-0.6,)]
    assert bad[0].verdict == "violated" and bad[0].decided_at == 0 and bad[0].upper == pytest.approx(-0.1)


def test_reset_and_finish_match_the_torch_monitor() -> None:
    spec = loads(HEADER + "spec s = always[0, 4] (x > 0 or eventually[1, 3] y < 0.2)").spec()
    trace = np.random.default_rng(5).uniform(-1, 1, size=(12, 3))
    fast, slow = _run_both(spec, trace)
    fast.reset(), slow.reset()
    with pytest.raises(StlTraceError, match="the trace ended before its first sample"):
        fast.finish()
    _run_both(spec, trace[::-1].copy())


def test_undefined_predicates_and_bad_samples_are_reported() -> None:
    mon = monitor(loads("signal x\nspec s = always[0, 3] sqrt(x) > 1").spec(), "standard", "prefix")
    assert mon.backend == "float"
    mon.update([4.0])
    with pytest.raises(StlTraceError, match="sample 1: the robustness is undefined"):
        mon.update([-1.0])
    mon = monitor(loads("signal x, y\nspec s = always[0, 3] x > y").spec(), "standard", "prefix")
    with pytest.raises(StlTraceError, match="sample 0: signal 'y' is nan"):
        mon.update([1.0, math.nan])
    with pytest.raises(StlTraceError, match="expected 2 values"):
        mon.update([1.0])
    assert mon.update({"x": 1.0, "y": 0.0}).t == 0


def test_where_the_float_monitor_does_not_apply_the_torch_one_runs() -> None:
    doc = loads("signal x in [-1, 1]\nspec u = always (x > 0 until x < 0.5)\nspec b = always[0, 3] x > 0\n"
                "spec big = always[0, 3000] eventually[0, 3000] x > 0\nspec gf = always eventually x > 0\n")
    assert monitor(doc.spec("u"), "standard", "prefix").backend == "torch"  # unbounded until, nested
    assert monitor(doc.spec("gf"), "standard", "prefix").backend == "torch"  # O(t) per sample either way
    assert monitor(doc.spec("b"), "agm", "prefix").backend == "torch"
    assert monitor(doc.spec("b"), "standard", "prefix", batch=2).backend == "torch"
    assert monitor(doc.spec("b"), "standard", "prefix", dtype=torch.float32).backend == "torch"
    assert monitor(doc.spec("big"), "standard", "prefix").backend == "torch"  # too much work per sample
    with pytest.raises(ValueError, match="float prefix monitor covers"):
        monitor(doc.spec("big"), "standard", "prefix", backend="float")
    with pytest.raises(NotFloatPrefix):
        FloatPrefix(doc.spec("u").formula, 0, {}, {"x": 0}, {})
    with pytest.raises(NotFloatPrefix, match="unbounded window inside"):
        FloatPrefix(doc.spec("gf").formula, 0, {}, {"x": 0}, {})
