"""Generated float value-and-gradient code of expressions against torch (values) and autograd (gradients)."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stlc.compile.expression import Expression
from stlc.errors import StlError
from stlc.parse.document import loads

NAMES = ("x", "y", "theta")
leaves = st.one_of(st.sampled_from(NAMES), st.sampled_from(["2", "0.5", "3.25"]))


def _compound(children):
    return st.one_of(
        st.builds(lambda a, op, b: f"({a} {op} {b})", children, st.sampled_from("+-*/"), children),
        st.builds(lambda a, p: f"({a})^{p}", children, st.sampled_from(["2", "3", "0.5"])),
        st.builds(lambda a: f"-({a})", children),
        st.builds(lambda f, a: f"{f}({a})", st.sampled_from(["abs", "sin", "cos", "exp", "sqrt", "log"]), children),
        st.builds(lambda f, a, b: f"{f}({a}, {b})", st.sampled_from(["min", "max", "hypot"]), children, children),
    )


expressions = st.recursive(leaves, _compound, max_leaves=8)


def _expression(text: str) -> Expression:
    doc = loads(f"signal x, y, theta\ndef b = {text}\n")
    return Expression(doc.expression("b"), NAMES, "b")


@given(text=expressions, seed=st.integers(0, 2**31 - 1))
@settings(max_examples=300, deadline=None)
def test_value_and_gradient_match_torch_and_autograd(text: str, seed: int) -> None:
    try:
        expr = _expression(text)
    except StlError:  # a constant outside a function's domain, refused by the checker
        assume(False)
    q = np.random.default_rng(seed).uniform(0.1, 3.0, 3)  # inside every function's domain mostly
    value, grad = expr.float_gradient()(q.tolist())
    t = torch.tensor(q, dtype=torch.float64, requires_grad=True)
    want = expr(t[None])[0]
    if not torch.isfinite(want):
        assert not math.isfinite(value) or math.isnan(want)
        return
    assert math.isclose(value, float(want), rel_tol=1e-12, abs_tol=1e-12), (text, value, float(want))
    (g,) = torch.autograd.grad(want, t, allow_unused=True) if want.requires_grad else (torch.zeros(3, dtype=torch.float64),)
    g = torch.zeros(3, dtype=torch.float64) if g is None else g
    finite = np.isfinite(g.numpy())
    # where no tie or kink is hit, the gradient is autograd's
    np.testing.assert_allclose(np.asarray(grad)[finite], g.numpy()[finite], rtol=1e-9, atol=1e-12)


def test_the_barrier_of_case_study_two_and_its_gradient() -> None:
    f = _expression("1 - (x - 2)^2 - (y - 2)^2").float_gradient()
    value, grad = f([2.5, 1.0, 0.3])
    assert value == 1 - 0.25 - 1.0
    assert grad == (-1.0, 2.0, 0.0)


def test_division_by_zero_and_domain_errors_give_ieee_values_not_exceptions() -> None:
    value, grad = _expression("1 / x + sqrt(y) + log(theta)").float_gradient()([0.0, -1.0, 0.0])
    assert math.isnan(value) or math.isinf(value)
    f = _expression("x / y").float_gradient()
    assert f([1.0, 0.0, 0.0])[0] == math.inf and f([-1.0, 0.0, 0.0])[0] == -math.inf
    assert math.isnan(f([0.0, 0.0, 0.0])[0])


def test_deep_expressions_generate_without_recursion() -> None:
    text = "x" + " + x" * 3000
    value, grad = _expression(text).float_gradient()([1.5, 0.0, 0.0])
    assert value == 1.5 * 3001 and grad[0] == 3001.0 and grad[1] == 0.0
