"""The float prefix monitor's compiled step (``prefix_jit.py``): the Python step's intervals and
verdicts, sample by sample, whether it is compiled at the start or mid-trace; the translation
itself checked without numba on many formulas, the numba function on fewer (each compiles)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlc.compile import StlTraceError
from stlc.monitor import COMPILE_WORK, monitor
from stlc.monitor.prefix_float import FloatPrefix
from stlc.monitor.prefix_jit import NotCompiled, available, cache_directory
from stlc.parse import horizon, loads
from tests.monitor.test_prefix_float import bounded, wide
from tests.support.strategies import HEADER

needs_numba = pytest.mark.skipif(not available(), reason="numba not importable (or STLC_JIT=0)")


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch) -> None:
    """Generated modules go to a directory of the test's own, not the user's cache."""
    monkeypatch.setenv("STLC_CACHE_DIR", str(tmp_path / "cache"))


def _trace(spec, seed: int, where: str) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = horizon(spec.formula) + 3
    if where == "in":
        return rng.uniform(-1, 1, size=(n, 3))
    if where == "out":
        return rng.uniform(-2, 2, size=(n, 3))
    return rng.choice([-1.0, 0.0, 0.25, 0.5, 1.0], size=(n, 3))  # ties everywhere


def _same(spec, trace: np.ndarray, switch: int, jit: bool) -> None:
    """A monitor whose float step is replaced by the translated one before sample ``switch`` gives
    the Python monitor's verdicts and floats at every sample, then after a reset again."""
    python = monitor(spec, "standard", "prefix", backend="float")
    other = monitor(spec, "standard", "prefix", backend="float")
    for _ in range(2):
        python.reset(), other.reset()
        for k in range(trace.shape[0]):
            if k == switch:
                try:
                    other._float.compile(jit=jit)
                except NotCompiled:
                    return  # a formula the translation does not cover keeps the Python step (tested below)
            a, b = python.update(trace[k].tolist()), other.update(trace[k].tolist())
            assert (a.t, a.verdict, a.decided_at) == (b.t, b.verdict, b.decided_at), (k, a, b)
            assert a.lower == b.lower and a.upper == b.upper, (k, a, b)
        assert python.finish() == other.finish()
        switch = 0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(bounded, wide), st.integers(0, 2**32 - 1), st.sampled_from(["in", "out", "edge"]),
       st.integers(0, 30))
def test_the_translated_step_is_the_python_step(formula, seed, where, switch) -> None:
    """The numba source run by Python on the packed array (no numba needed): offsets, slices, fold
    counters and constants translated right for every operator, and the state taken over mid-trace."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    if monitor(spec, "standard", "prefix").backend == "torch":
        return
    _same(spec, _trace(spec, seed, where), switch, jit=False)


@needs_numba
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(bounded, wide), st.integers(0, 2**32 - 1), st.sampled_from(["in", "out", "edge"]),
       st.integers(0, 30))
def test_the_compiled_step_is_the_python_step(formula, seed, where, switch) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    if monitor(spec, "standard", "prefix").backend == "torch":
        return
    _same(spec, _trace(spec, seed, where), switch, jit=True)


@needs_numba
def test_the_case_studies_compile_and_give_the_python_intervals() -> None:
    for path, signals in (("specs/cs1.stl", 3), ("specs/cs2.stl", 2)):
        spec = loads(open(path).read()).spec()
        compiled = monitor(spec, "standard", "prefix", backend="compiled")
        assert compiled.backend == "compiled"
        python = monitor(spec, "standard", "prefix", backend="float")
        rng = np.random.default_rng(0)
        for _ in range(3):
            python.reset(), compiled.reset()
            for sample in rng.uniform(0, 3, size=(horizon(spec.formula) + 2, len(python.signal_names))).tolist():
                assert python.update(sample) == compiled.update(sample)
        assert signals == len(python.signal_names)
    assert list(cache_directory().glob("stlc_prefix_*.py"))  # the generated modules, for numba's cache


@needs_numba
def test_auto_compiles_after_enough_samples_and_keeps_the_verdicts() -> None:
    spec = loads(HEADER + "spec s = always[0, 6] (eventually[0, 3] (x > 0.2 and z < 0.3) and eventually[0, 3] y "
                          "< 0.5)").spec()
    auto = monitor(spec, "standard", "prefix", compile_after=20)
    assert auto._float.work >= COMPILE_WORK
    python = monitor(spec, "standard", "prefix", backend="float")
    rng = np.random.default_rng(2)
    seen = []
    for _ in range(4):
        auto.reset(), python.reset()
        for sample in rng.uniform(-1, 1, size=(horizon(spec.formula) + 1, 3)).tolist():
            assert auto.update(sample) == python.update(sample)
            seen.append(auto.backend)
    assert seen[18] == "float" and seen[19] == "compiled" and seen[-1] == "compiled"  # the 20th sample on
    assert python.backend == "float"
    light = monitor(loads(HEADER + "spec s = always[0, 10] x > 0").spec(), "standard", "prefix", compile_after=2)
    assert light._float.work < COMPILE_WORK
    for sample in rng.uniform(-1, 1, size=(11, 3)).tolist():
        light.update(sample)
    assert light.backend == "float"  # numba's call would cost what its step does


def test_formulas_that_call_back_into_python_are_not_compiled() -> None:
    doc = loads("signal x, y in [-1, 1]\nspec grows = always (x > 0.5 -> eventually[0, 5] y > -0.99)\n"
                "spec u = x > -0.5 until y > 0.5\n")
    for name in ("grows", "u"):
        mon = monitor(doc.spec(name), "standard", "prefix", compile_after=1)
        assert mon.backend == "float"
        with pytest.raises(NotCompiled, match="calls back into Python"):
            mon._float.compile(jit=False)
        with pytest.raises(ValueError, match="cannot be compiled: the step calls back into Python"):
            monitor(doc.spec(name), "standard", "prefix", backend="compiled")
        mon.update([0.6, 0.0]), mon.update([0.0, 0.7])  # the countdown reached: it stays on Python floats
        assert mon.backend == "float"


def test_a_nan_bound_is_not_compiled() -> None:
    """numpy's min and Python's comparisons differ on NaN: a predicate whose bounds are NaN (given
    here directly: the spec's interval bounds avoid NaN) keeps the Python step."""
    spec = loads("signal x\nspec s = always[0, 3] x > 0").spec()
    predicate = spec.formula
    while not hasattr(predicate, "op"):
        predicate = getattr(predicate, "body", None) or predicate.operand
    fp = FloatPrefix(spec.formula, 3, {id(predicate): (math.nan, math.nan)}, {"x": 0}, {})
    with pytest.raises(NotCompiled, match="a bound is NaN"):
        fp.compile(jit=False)
    assert not fp.compiled and fp.step(0, [1.0]) == (1.0, 1.0)
    with pytest.raises(ValueError, match="unknown prefix backend 'numba'"):
        monitor(spec, "standard", "prefix", backend="numba")


@pytest.mark.parametrize("jit", [False, pytest.param(True, marks=needs_numba)])
def test_predicates_in_the_compiled_step_or_beside_it_report_undefined_samples(jit) -> None:
    """Plain arithmetic (``x / y``) is computed inside the compiled step (``fused``), where a NaN
    predicate returns NaN bounds and leaves the state as it was; ``sqrt`` stays in Python. Both
    give the Python monitor's values, and the error naming the sample where a predicate is undefined."""
    doc = loads("signal x, y\nspec div = always[0, 4] eventually[0, 2] (x / y >= 1 and abs(y) < 0.5)\n"
                "spec root = always[0, 4] eventually[0, 2] (sqrt(x) >= y)\n")
    for name, fused, bad in (("div", True, [0.0, 0.0]), ("root", False, [-1.0, 0.0])):
        python = monitor(doc.spec(name), "standard", "prefix", backend="float")
        compiled = monitor(doc.spec(name), "standard", "prefix", backend="float")
        compiled._float.compile(jit=jit)
        assert compiled._float.fused is fused
        compiled.reset()
        trace = [[1.0, 0.0], [0.25, 0.1], [2.0, -0.0], [1, 2], [0.5, 0.25]]
        for sample in trace:
            assert python.update(sample) == compiled.update(sample)
        for mon in (python, compiled):
            with pytest.raises(StlTraceError, match="sample 5: the robustness is undefined"):
                mon.update(bad)
        assert python.update([3.0, 0.2]) == compiled.update([3.0, 0.2])  # the bad sample changed nothing
