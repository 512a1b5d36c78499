"""The fused numpy kernels (stlc/compile/fused.py) against the torch graph they stand in for:
equal values under the standard semantics, within 1e-12 under AGM; and the rules that decide
which of the two runs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile.fused import FUSED_MAX_ELEMENTS, fused_kernel
from stlc.compile.module import Robustness
from tests.support.reference import reference, rho
from tests.support.strategies import HEADER, divided_formulas, formulas, signals

FUSED_SEMANTICS = ["standard", "agm", "agm-unshifted"]


def _compile(formula: str, semantics: str, **options) -> Robustness:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # AGM's off-unit-range warning: beside the point here
        return stlc.compile(stlc.loads(HEADER + f"spec s = {formula}\n").spec(), semantics, **options)


def _agree(fused: np.ndarray, graph: np.ndarray, semantics: str) -> bool:
    if semantics == "standard":
        return np.array_equal(fused, graph)
    return fused.shape == graph.shape and bool(np.all(np.abs(fused - graph) <= 1e-12))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas, st.sampled_from(FUSED_SEMANTICS), st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_fused_equals_the_graph_on_random_formulas(formula: str, semantics: str, extra: int, seed: int) -> None:
    f = _compile(formula, semantics)
    x = torch.from_numpy(signals(f.horizon + extra, np.random.default_rng(seed)))
    graph = _compile(formula, semantics, fused=False).signal(x).numpy()
    assert _agree(f.signal(x).numpy(), graph, semantics), formula


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(divided_formulas, st.booleans(), st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_divisions_after_the_formula_equal_the_graph(formula: str, normalize: bool, extra: int, seed: int) -> None:
    """Predicates ``(x - a) / W >= 0`` stay undivided through min, max, windows and until, and are
    divided once at the end: equal values, bit for bit (a positive division is monotone)."""
    f = _compile(formula, "standard", normalize=normalize)
    x = torch.from_numpy(signals(f.horizon + extra, np.random.default_rng(seed)) * 3.0)
    graph = _compile(formula, "standard", normalize=normalize, fused=False).signal(x).numpy()
    assert np.array_equal(f.signal(x).numpy(), graph), formula


def test_one_division_for_a_formula_of_divided_predicates() -> None:
    f = _compile("always[0, 3] ((x - 0.5) / 10 >= 0 and (1 - y) / 10 > 0) or eventually[1, 2] z / 10 > 0",
                 "standard")
    _, source = fused_kernel(f.spec.formula, f.semantics, f.signal_index)
    assert source.count("/ 10.0") == 1 and "- (0.0)" not in source, source
    mixed = _compile("(x - 0.5) / 10 >= 0 and y / 2 > 0", "standard")
    _, source = fused_kernel(mixed.spec.formula, mixed.semantics, mixed.signal_index)
    assert source.count("/ 10.0") == 1 and source.count("/ 2.0") == 1, source


def test_equal_predicates_are_computed_once() -> None:
    f = _compile("eventually[0, 3] (x - 1 >= 0 and y < 0.5) and always[0, 2] x - 1 >= 0", "standard")
    _, source = fused_kernel(f.spec.formula, f.semantics, f.signal_index)
    assert source.count("s[:, 0] - 1.0") == 1, source


@pytest.mark.parametrize("formula", ["always[0, 3] x > 0.5", "always[0, 3] (x - 0.5) / 10 > 0",
                                     "always[0, 3] min(x, 1) > 0", "eventually[0, 2] 1 / x > 0",
                                     "always[0, 2] (x > 0 and y < 0.5)"])
@pytest.mark.parametrize("bad", [float("inf"), -float("inf"), float("nan")])
def test_a_non_finite_sample_the_min_hides_is_still_reported(formula: str, bad: float) -> None:
    """An infinite input under a min (or behind 1/x, min(x, 1)) changes no output value; the
    graph's input check reports it, and so must the kernel's path."""
    f = _compile(formula, "standard")
    x = torch.from_numpy(np.random.default_rng(4).uniform(-1, 1, (1, 9, 3)))
    x[0, 2, 0] = bad
    for module in (f, _compile(formula, "standard", fused=False)):
        with pytest.raises(stlc.StlTraceError, match="sample 2"):
            module.signal(x)
    x[0, 2, 0] = 0.3
    x[0, 5, 2] = bad  # z: a signal the spec does not read
    assert torch.equal(f.signal(x), _compile(formula, "standard", fused=False).signal(x))


def test_an_overflow_to_nan_in_a_predicate_is_reported_as_the_graph_does() -> None:
    formula = "always[0, 2] 1e300 * x - 1e300 * y > 0"
    x = torch.from_numpy(np.random.default_rng(5).uniform(-1, 1, (1, 6, 3)))
    x[0, 3, 0], x[0, 3, 1] = 1e10, 1e10  # inf - inf
    for module in (_compile(formula, "standard"), _compile(formula, "standard", fused=False)):
        with pytest.raises(stlc.StlTraceError, match="undefined"):
            module.signal(x)


LONG = [
    "always[0, 5000] x > 0",  # van Herk blocks (over DOUBLING_WINDOW)
    "eventually[3, 450] (x > 0 and y < 0.2)",  # doubling
    "always[2, 20] eventually[0, 100] x > 0",  # blocked sums for AGM
    "x > 0 until[0, 32] y > 0",
    "x > 0 until[5, 30] (eventually[0, 9] y > 0)",
    "historically[3, 40] x > 0",
    "once[0, 5000] x > 0",
    "(x > 0) since[2, 30] (y > 0)",
    "historically x > 0 and once[2, 7] y > 0.5",
    "once[4, 9] (x^2 > 0.3) or always[0, 30] sin(x) > 0.1",  # predicates torch evaluates
    "prev (x > 0) or next (y > 0) -> (z > 0 <-> true)",
]


@pytest.mark.parametrize("semantics", FUSED_SEMANTICS)
@pytest.mark.parametrize("formula", LONG)
def test_fused_equals_the_graph_on_long_windows(formula: str, semantics: str) -> None:
    f, g = _compile(formula, semantics), _compile(formula, semantics, fused=False)
    for length in (f.horizon + 1, f.horizon + 9, 9000):
        x = torch.from_numpy(np.random.default_rng(length).uniform(-1, 1, (3, length, 3)))
        if semantics == "standard" or "until" not in formula and "since" not in formula:
            assert f.fused_kernel(x) is not None, formula
        assert _agree(f.signal(x).numpy(), g.signal(x).numpy(), semantics), (formula, length)


def test_fused_matches_the_brute_force_reference() -> None:
    rng = np.random.default_rng(3)
    for formula in ["always[1, 3] (x > 0 or eventually[0, 2] y < 0.25)", "x > 0 until[1, 4] (y > 0 and z < 0.5)",
                    "historically[0, 2] x > -0.3 and once y > 0.5"]:
        for semantics in ("standard", "agm"):
            f = _compile(formula, semantics)
            trace = rng.uniform(-1, 1, (1, f.horizon + 6, 3))
            x = torch.from_numpy(trace)
            assert f.fused_kernel(x) is not None or "until" in formula
            got = f.signal(x)[0].numpy()
            sig = {n: trace[0, :, i] for i, n in enumerate("xyz")}
            spec = stlc.loads(HEADER + f"spec s = {formula}\n").spec()
            want = [rho(spec.formula, sig, t, reference(semantics)) for t in range(got.shape[0])]
            assert np.allclose(got, want, atol=1e-12), (formula, semantics)


@pytest.mark.parametrize("formula, semantics, why", [
    ("always[0, 3] x > 0", "smooth", "smooth"),
    ("x > 0 until[0, 3] y > 0", "agm", "until"),
    ("x > 0 until[0, 40] y > 0", "standard", "longer than"),
    ("x > 0 since y > 0", "standard", "longer than"),
])
def test_what_is_not_fused_stays_on_the_graph(formula: str, semantics: str, why: str) -> None:
    f = _compile(formula, semantics)
    x = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (2, f.horizon + 5, 3)))
    assert f.fused_kernel(x) is None
    from stlc.compile.fused import NotFused
    with pytest.raises(NotFused, match=why):
        fused_kernel(f.spec.formula, f.semantics, f.signal_index)
    assert torch.equal(f.signal(x), _compile(formula, semantics, fused=False).signal(x))


def test_the_graph_runs_for_autograd_other_dtypes_large_inputs_and_subclasses() -> None:
    f = _compile("always[0, 4] x > 0.2", "agm")
    small = torch.from_numpy(np.random.default_rng(1).uniform(-1, 1, (2, 10, 3)))
    assert f.fused_kernel(small) is not None
    wanting = small.clone().requires_grad_(True)
    assert f.fused_kernel(wanting) is None
    f(wanting).sum().backward()
    assert wanting.grad is not None and bool(torch.isfinite(wanting.grad).all())
    with torch.no_grad():
        assert f.fused_kernel(wanting) is not None  # no graph to build: the kernel may run
    assert f.fused_kernel(small.float()) is None
    single = _compile("always[0, 4] x > 0.2", "agm", dtype=torch.float32)
    assert single.fused_kernel(small) is None and single(small).dtype == torch.float32  # float64 in, float32 asked
    large = torch.zeros(1, FUSED_MAX_ELEMENTS // 3 + 1, 3, dtype=torch.float64)
    assert f.fused_kernel(large) is None

    class Shifted(Robustness):  # changes what flows through the formula: the kernel would be wrong
        def predicate_values(self, node, x):
            return super().predicate_values(node, x) + 1.0

    shifted = Shifted(f.spec, f.semantics)
    assert shifted.fused_kernel(small) is None
    assert torch.allclose(shifted(small), stlc.compile(f.spec, "agm", fused=False)(small + 1.0), atol=1e-12)


def test_undefined_values_are_still_reported_from_the_kernel() -> None:
    f = _compile("always[0, 2] x / y > 0", "standard")
    x = torch.zeros(1, 5, 3, dtype=torch.float64)
    assert f.fused_kernel(x) is not None
    with pytest.raises(stlc.StlTraceError, match="undefined"):
        f.signal(x)


def test_kernel_output_is_a_fresh_array() -> None:
    f = _compile("true", "standard")
    x = torch.zeros(2, 4, 3, dtype=torch.float64)
    out = f.signal(x)
    out += 1.0  # writable, owned: no warning, no aliasing of the input
    assert out.shape == (2, 4) and bool((x == 0).all())


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e150, 1e200, 1e305])
def test_inputs_near_overflow_give_the_graphs_values_without_warnings(scale: float) -> None:
    for formula in ("always[0, 3] 1e10 * x - y > 0.5", "eventually[0, 2] x - y >= 0.1",
                    "always[0, 3] x > 0.5", "eventually[0, 2] (x - 0.5) / 10 >= 0 and y < 0.2"):  # the last two: quiet
        f, g = _compile(formula, "standard"), _compile(formula, "standard", fused=False)
        x = torch.from_numpy(np.random.default_rng(1).uniform(-1, 1, (2, 8, 3)) * scale)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a RuntimeWarning from numpy would fail the test
            got = f.signal(x)
        assert torch.equal(got, g.signal(x)), (formula, scale)


def test_a_nan_sample_is_still_reported_through_the_fused_path() -> None:
    f = _compile("always[0, 3] x > 0.5", "standard")
    x = torch.zeros(1, 6, 3, dtype=torch.float64)
    x[0, 2, 0] = float("nan")
    with pytest.raises(stlc.StlError, match="sample 2"):
        f.signal(x)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, divided_formulas), st.integers(1, 80), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_pieces_give_one_calls_values(formula: str, extra: int, rows: int, seed: int) -> None:
    """Rows in groups and long rows in overlapping time segments (a few elements each here): the
    values of one call, bit for bit, wherever the cuts fall (the standard semantics)."""
    from stlc.compile import fused
    f = _compile(formula, "standard")
    kernel = f.fused_kernel(torch.zeros(1, f.horizon + 1, 3, dtype=torch.float64))
    if kernel is None:
        return
    values = signals(f.horizon + extra, np.random.default_rng(seed))[:1].repeat(rows, 0)
    values[1:] += np.random.default_rng(seed + 1).uniform(-0.2, 0.2, values[1:].shape)
    with np.errstate(all="ignore"):
        whole = kernel(values.transpose(0, 2, 1))
        for piece in (3, 3 * (f.horizon + 2), 3 * (f.horizon + extra)):
            old, fused.SEGMENT_ELEMENTS = fused.SEGMENT_ELEMENTS, piece
            try:
                parts = fused.run_segmented(kernel, values, f.horizon, f.past_depth)
            finally:
                fused.SEGMENT_ELEMENTS = old
            assert np.array_equal(parts, whole), (formula, piece)


@pytest.mark.parametrize("formula", ["always[0, 10] x > 0.5", "eventually[1, 10] (x - 0.2) / 10 >= 0 and "
                                     "historically[0, 4] y < 0.8", "prev (x > 0) or (x > 0 since[1, 6] y > 0.3)"])
def test_inputs_over_the_fused_limit_run_the_kernel_in_pieces(formula: str) -> None:
    f, g = _compile(formula, "standard"), _compile(formula, "standard", fused=False)
    x = torch.from_numpy(np.random.default_rng(6).uniform(-1, 1, (2, FUSED_MAX_ELEMENTS // 2, 3)))
    assert f.fused_kernel(x) is not None
    assert torch.equal(f.signal(x), g.signal(x))
    x[1, 100_000, 0] = float("inf")
    with pytest.raises(stlc.StlTraceError, match="sample 100000 of trace 1"):
        f.signal(x)
    once = _compile("once x > 0.5", "standard")  # an unbounded past: no time segments for long rows
    assert once.fused_kernel(x) is None and once.fused_kernel(x[:, :20_000]) is not None


def test_numpy_checks_no_flag_after_vdot() -> None:
    """Quiet kernels scan short predicate arrays by np.vdot outside any errstate: an overflow there
    must stay silent (it only sends the input to the general path)."""
    big = np.full(100, 1e200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.vdot(big, big) == np.inf
    f = _compile("always[0, 3] x > 0.5", "standard")
    assert f.fused_kernel(torch.zeros(1, 8, 3, dtype=torch.float64)).quiet


def test_a_reversed_result_of_one_sample_reaches_torch() -> None:
    """``since`` ends the kernel in a time reversal; over one output sample numpy calls the reversed view
    contiguous, torch refuses its negative stride (found by the monitor's 10^4-example property run)."""
    import stlc
    from stlc.parse import loads

    spec = loads("signal x, y, z in [-1, 1]\nspec s = next ((abs(x) < 0.6) since[0, 1] (abs(x) < 0.6))\n").spec()
    f = stlc.compile(spec)
    x = torch.tensor([[0.5, 0.0, 0.0], [0.2, 0.0, 0.0]], dtype=torch.float64)
    assert float(f.at(x.numpy(), 0)) == float(f(x)) == float(f.signal(x)[0]) == pytest.approx(0.4)
