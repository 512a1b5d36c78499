"""The anchored kernel (stlc/compile/anchored.py) against the torch graph it stands in for: the
robustness at fixed times within 1e-12, and its gradient equal to autograd's through the graph;
its compiled sweeps (stlc/compile/anchored_jit.py, numba) against its numpy levels."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile import anchored_jit
from stlc.compile.anchored import AnchoredKernel, NotAnchored, anchored_robustness
from stlc.compile.module import Robustness
from tests.support.reference import reference, rho
from tests.support.strategies import HEADER, formulas, signals, unbounded_formulas

SEMANTICS = ["standard", "agm", "agm-unshifted"]


def _compile(formula: str, semantics: str) -> Robustness:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # AGM's off-unit-range warning: beside the point here
        return stlc.compile(stlc.loads(HEADER + f"spec s = {formula}\n").spec(), semantics, check_finite=False)


def _kernel(f: Robustness, length: int, anchors) -> AnchoredKernel:
    return AnchoredKernel(f.spec.formula, f.semantics, f.signal_index, length, anchors, f.predicate_scale)


def _random_case(formula: str, semantics: str, extra: int, seed: int):
    """A random formula's kernel at up to 3 random anchors of a trace ``extra`` samples past its
    horizon: ``(robustness, generator, length, anchors, kernel)``; formulas the kernel does not
    cover (``abs()`` among the predicates) are skipped."""
    f = _compile(formula, semantics)
    rng = np.random.default_rng(seed)
    length = f.horizon + extra
    anchors = sorted(set(rng.integers(0, extra, 3).tolist()))
    try:
        kernel = _kernel(f, length, anchors)
    except NotAnchored:
        assume(False)
    return f, rng, length, anchors, kernel


def _graph(f: Robustness, x: torch.Tensor, anchors, weights: torch.Tensor):
    """Values at ``anchors`` and the gradient of ``sum(weights * values)``, by the torch graph."""
    leaf = x.clone().requires_grad_(True)
    values = f.signal(leaf)[:, list(anchors)]
    if not values.requires_grad:  # a formula without predicates: nothing depends on the trace
        return values, torch.zeros_like(x)
    (grad,) = torch.autograd.grad((values * weights).sum(), leaf, allow_unused=True)
    return values.detach(), torch.zeros_like(x) if grad is None else grad


def _anchored(kernel: AnchoredKernel, x: torch.Tensor, weights: torch.Tensor):
    leaf = x.clone().requires_grad_(True)
    values = anchored_robustness(kernel, leaf)
    (grad,) = torch.autograd.grad((values * weights).sum(), leaf)
    return values.detach(), grad


def _close(a: torch.Tensor, b: torch.Tensor, tol: float) -> bool:
    both_inf = torch.isinf(a) & (a == b)
    return a.shape == b.shape and bool(((a - b).abs() <= tol)[~both_inf].all())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.sampled_from(SEMANTICS), st.integers(1, 6),
       st.integers(0, 2**32 - 1))
def test_anchored_equals_the_graph_on_random_formulas(formula: str, semantics: str, extra: int, seed: int) -> None:
    f, rng, length, anchors, kernel = _random_case(formula, semantics, extra, seed)
    x = torch.from_numpy(signals(length, rng))
    weights = torch.from_numpy(rng.uniform(-1, 1, (x.shape[0], len(anchors))))
    want, want_grad = _graph(f, x, anchors, weights)
    got, got_grad = _anchored(kernel, x, weights)
    assert _close(got, want, 1e-12), formula
    assert _close(got_grad, want_grad, 1e-9), formula


CASES = [
    "always[0, 4] (x > 0.2 and y < 0.5) or eventually[1, 3] z >= 0",
    "(x > 0) until[1, 4] (y > 0.25 and eventually[0, 2] z < 0)",
    "(x > 0) until (y > 0.25)",
    "(x > -0.3) since[1, 3] (y > 0)",
    "(x > -0.3) since (y > 0) and historically[0, 2] z < 0.5",
    "once (x - y >= 0.1) -> prev (z > 0)",
    "next (x > 0) <-> not (y > 0)",
    "always[0, 3] (0.5 * x + y / 2 > 0) and true",
    "(x > -0.3) since[2, inf) (y > 0) or once[1, inf) (z > 0.5)",
    "always[0, 2] (historically[2, inf) (y < 0.9) -> (x > 0) since[1, inf) (z > 0))",
]


@pytest.mark.parametrize("semantics", SEMANTICS)
@pytest.mark.parametrize("formula", CASES)
def test_anchored_matches_the_brute_force_reference(formula: str, semantics: str) -> None:
    f = _compile(formula, semantics)
    length = f.horizon + 5
    trace = np.random.default_rng(7).uniform(-1, 1, (1, length, 3))
    kernel = _kernel(f, length, range(5))
    got = anchored_robustness(kernel, torch.from_numpy(trace))[0].numpy()
    sig = {n: trace[0, :, i] for i, n in enumerate("xyz")}
    expected = [rho(f.spec.formula, sig, t, reference(semantics)) for t in range(5)]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_anchored_gradient_matches_finite_differences() -> None:
    f = _compile("eventually[1, 4] (x > 0.1 and y < 0.6) and always[0, 5] not (z > 0.7)", "agm-unshifted")
    length = f.horizon + 1
    kernel = _kernel(f, length, [0])
    x = np.random.default_rng(11).uniform(0.15, 0.55, (1, length, 3))
    x[..., 2] = -0.2
    value, tape = kernel.forward(x)
    grad = kernel.backward(tape, np.ones_like(value))
    h = 1e-7
    for index in np.ndindex(x.shape):
        bumped = x.copy()
        bumped[index] += h
        estimate = (kernel.forward(bumped)[0] - value)[0, 0] / h
        assert abs(estimate - grad[index]) < 1e-5, index


def test_offsets_shift_the_predicates() -> None:
    """A predicate offset is the same as that predicate written with a shifted constant."""
    f = _compile("eventually[0, 3] x > 0.25", "agm")
    g = _compile("eventually[0, 3] x > 0.35", "agm")
    length = 6
    x = torch.from_numpy(np.random.default_rng(2).uniform(-1, 1, (3, length, 3)))
    offset = np.full((length, 1), -0.1)
    got = anchored_robustness(_kernel(f, length, [0, 1]), x, offset)
    np.testing.assert_allclose(got.numpy(), g.signal(x)[:, :2].numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("formula,semantics", [("x > 0 and abs(y) < 0.5", "agm"), ("x * y > 0", "standard"),
                                               ("always[0, 2] x > 0", "smooth")])
def test_what_is_not_anchored(formula: str, semantics: str) -> None:
    f = _compile(formula, semantics)
    with pytest.raises(NotAnchored):
        _kernel(f, f.horizon + 1, [0])


def test_anchors_outside_the_trace_are_refused() -> None:
    f = _compile("always[0, 3] x > 0", "standard")
    with pytest.raises(ValueError, match="outside"):
        _kernel(f, 5, [2])


def test_without_autograd_no_tape_is_kept() -> None:
    f = _compile("always[0, 3] x > 0", "agm")
    x = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (2, 4, 3)))
    kernel = _kernel(f, 4, [0])
    with torch.no_grad():
        out = anchored_robustness(kernel, x.clone().requires_grad_(True))
    assert not out.requires_grad
    np.testing.assert_allclose(out[:, 0].numpy(), f(x).numpy(), rtol=0, atol=1e-12)


def test_the_first_anchor_alone_has_the_same_values_and_gradient() -> None:
    f = _compile("eventually[0, 2] (x > 0.1 and not (y > 0.4))", "agm-unshifted")
    kernel = _kernel(f, 6, [0, 2])
    x = torch.from_numpy(np.random.default_rng(5).uniform(-1, 1, (3, 6, 3)))
    weights = torch.tensor([[1.0, 0.0]] * 3, dtype=torch.float64)
    want, want_grad = _anchored(kernel, x, weights)
    leaf = x.clone().requires_grad_(True)
    got = anchored_robustness(kernel, leaf, first=True)
    (got_grad,) = torch.autograd.grad(got.sum(), leaf)
    assert got.shape == (3,)
    assert torch.equal(got.detach(), want[:, 0]) and torch.equal(got_grad, want_grad)


def test_products_in_blocks_of_rows_equal_one_product(monkeypatch) -> None:
    """Leaf products go to matmul in blocks of rows (each small enough for the calling thread):
    the blocks, their last one short, give one product's values."""
    from stlc.compile import anchored

    rng = np.random.default_rng(5)
    a, b = rng.standard_normal((37, 21, 3)), rng.standard_normal((3, 12))
    whole = np.empty((37, 21, 12))
    anchored._matmul_rows(a, b, whole)
    monkeypatch.setattr(anchored, "SMALL_PRODUCT", 5 * 21 * 3 * 12)  # blocks of 5 rows: 7 full, one of 2
    blocks = np.full((37, 21, 12), np.nan)
    anchored._matmul_rows(a, b, blocks)
    np.testing.assert_allclose(blocks, a @ b, rtol=0, atol=1e-13)
    np.testing.assert_allclose(whole, a @ b, rtol=0, atol=1e-13)
    # into a strided view, as the kernel's predicate slots are: the same numbers, nothing else written
    values = np.full((37, 21 * 12 + 5), -7.0)
    strided = values[:, : 21 * 12].reshape(37, 21, 12)
    anchored._matmul_rows(a, b, strided)
    assert np.array_equal(strided, blocks) and (values[:, 21 * 12:] == -7.0).all()


needs_numba = pytest.mark.skipif(not anchored_jit.jit_enabled(), reason="numba not importable (or STLC_JIT=0)")


def _both(kernel: AnchoredKernel, x: np.ndarray, weights: np.ndarray, offset: np.ndarray | None = None):
    """Values and the gradient of ``sum(weights * values)`` by the compiled sweeps, then by the
    numpy levels of the same kernel."""
    out = []
    for compiled in (True, False):
        kernel.compiled = compiled
        values, tape = kernel.forward(x, offset)
        out.append((values, kernel.backward(tape, weights)))
    kernel.compiled = True
    return out


def _same(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Equal NaNs and infinities where either has them, within ``tol`` elsewhere."""
    if a.shape != b.shape:
        return False
    special = ~np.isfinite(a) | ~np.isfinite(b)
    return np.array_equal(a[special], b[special], equal_nan=True) and bool((np.abs(a[~special] - b[~special]) <= tol).all())


@needs_numba
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.sampled_from(SEMANTICS), st.integers(1, 6),
       st.integers(0, 2**32 - 1), st.booleans())
def test_compiled_sweeps_equal_the_numpy_levels(formula: str, semantics: str, extra: int, seed: int,
                                                shifted: bool) -> None:
    f, rng, length, anchors, kernel = _random_case(formula, semantics, extra, seed)
    assert kernel.compiled
    x = signals(length, rng)
    weights = rng.uniform(-1, 1, (x.shape[0], len(anchors)))
    offset = rng.uniform(-0.2, 0.2, (length, len(kernel.predicates))) if shifted else None
    (v1, g1), (v2, g2) = _both(kernel, x, weights, offset)
    assert _same(v1, v2, 1e-12), formula
    assert _same(g1, g2, 1e-10), formula


@needs_numba
@pytest.mark.parametrize("semantics", SEMANTICS)
def test_compiled_sweeps_keep_nan_and_infinities_where_the_numpy_levels_do(semantics: str) -> None:
    """A NaN or an infinity in a sample, a predicate exactly 0, a gate of every sign: the same
    values and gradients, NaN for NaN (0 * inf in the leaves' product included)."""
    f = _compile("eventually[0, 2] (x > 0 and y < 0.5) and always[0, 3] not (z > 0.25) or x - y > 0", semantics)
    length = f.horizon + 3
    kernel = _kernel(f, length, [0, 1, 2])
    x = np.random.default_rng(3).uniform(-1, 1, (8, length, 3))
    x[1, 2, 0] = np.nan
    x[2, 1, 1] = np.inf
    x[3, 0, 2] = -np.inf
    x[4, :, 0] = 0.0  # x > 0 exactly 0: log(0) in the AGM's sums
    x[5, 3, 1] = 0.5
    weights = np.random.default_rng(4).uniform(-1, 1, (8, 3))
    (v1, g1), (v2, g2) = _both(kernel, x, weights)
    assert not np.isfinite(v2).all()  # the case is what it says
    assert semantics == "standard" or not np.isfinite(g2).all()  # (a minimum passes nothing to a NaN)
    assert _same(v1, v2, 1e-12) and _same(g1, g2, 1e-10)


@needs_numba
def test_the_compiled_sweeps_on_the_planners_objective() -> None:
    """Case study 1's phi1 at t = 0 for 40 candidate plans: the compiled value and gradient are the
    numpy levels' within 1e-15 (sums in another order at most), and the torch function uses them."""
    from pathlib import Path

    spec = stlc.load(Path(__file__).parents[2] / "specs" / "cs1.stl").spec("phi1")
    for semantics in ("agm-unshifted", "agm"):
        f = stlc.compile(spec, semantics, check_finite=False)
        kernel = _kernel(f, 21, [0])
        x = np.random.default_rng(9).uniform(0, 10, (40, 21, 3))
        (v1, g1), (v2, g2) = _both(kernel, x, np.ones((40, 1)))
        assert np.abs(v1 - v2).max() <= 1e-15 and np.abs(g1 - g2).max() <= 1e-15
        leaf = torch.from_numpy(x).requires_grad_(True)
        value = anchored_robustness(kernel, leaf, first=True)
        (grad,) = torch.autograd.grad(value.sum(), leaf)
        assert np.array_equal(value.detach().numpy(), v1[:, 0]) and np.array_equal(grad.numpy(), g1)


def test_stlc_jit_off_keeps_the_numpy_levels() -> None:
    """STLC_JIT=0: no numba import, kernels on their numpy levels, the same values."""
    import subprocess
    import sys

    code = ("import sys, numpy as np, stlc\n"
            "from stlc.compile.anchored import AnchoredKernel\n"
            "f = stlc.compile(stlc.loads('signal x\\nspec s = always[0, 2] x > 0.1').spec(), 'agm')\n"
            "k = AnchoredKernel(f.spec.formula, f.semantics, f.signal_index, 3, [0], f.predicate_scale)\n"
            "v, _ = k.forward(np.full((1, 3, 1), 0.5))\n"
            "print(k.compiled, 'numba' in sys.modules, repr(float(v[0, 0])))\n")
    import os

    env = dict(os.environ, STLC_JIT="0")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    compiled, imported, value = out.split()
    assert compiled == "False" and imported == "False"
    assert abs(float(value) - 0.4) < 1e-12
