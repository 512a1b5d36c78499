"""Dynamics: exact unicycle discretisation (smooth at omega = 0), linear systems via python-control."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stlc.synth.dynamics import (
    DYNAMICS,
    StlDynamicsError,
    double_integrator,
    linear_system,
    make_dynamics,
    register_dynamics,
    single_integrator,
    unicycle,
)

f64 = torch.float64


def _unicycle_by_formula(q, u):
    """The case study's formula, dividing by omega (valid away from 0)."""
    x, y, th = q
    v, w = u
    return (x + v / w * (math.sin(th + w) - math.sin(th)), y + v / w * (math.cos(th) - math.cos(th + w)), th + w)


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4), st.floats(0, 1), st.floats(-0.5, 0.5))
@settings(max_examples=200, deadline=None)
def test_unicycle_step_matches_the_exact_formula(x, y, th, v, w) -> None:
    q = torch.tensor([[x, y, th]], dtype=f64)
    u = torch.tensor([[v, w]], dtype=f64)
    out = unicycle().step(q, u)[0].tolist()
    if abs(w) > 1e-6:
        expected = _unicycle_by_formula((x, y, th), (v, w))
    else:  # the limit: straight line
        expected = (x + v * math.cos(th + w / 2), y + v * math.sin(th + w / 2), th + w)
    assert out == pytest.approx(expected, abs=1e-9)


def test_unicycle_is_smooth_at_zero_turn_rate() -> None:
    q = torch.tensor([[1.0, 2.0, 0.3]], dtype=f64, requires_grad=True)
    u = torch.tensor([[0.7, 0.0]], dtype=f64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda q, u: unicycle().step(q, u), (q, u))
    out = unicycle().step(q, u)
    (gx,) = torch.autograd.grad(out[0, 0], u)
    # d x' / d omega at omega = 0: v d/dw [cos(th + w/2) sinc(w/2)] = -v sin(th) / 2
    assert gx[0, 1].item() == pytest.approx(-0.7 * math.sin(0.3) / 2, abs=1e-12)


@pytest.mark.parametrize("make", [unicycle, single_integrator, double_integrator])
def test_rollout_equals_repeated_steps(make) -> None:
    dyn = make()
    g = torch.Generator().manual_seed(0)
    q0 = torch.rand((5, dyn.n), generator=g, dtype=f64) * 3
    lo, hi = dyn.bounds(q0)
    u = lo + (hi - lo) * torch.rand((5, 7, dyn.m), generator=g, dtype=f64)
    states = dyn.rollout(q0, u)
    q = q0
    assert torch.equal(states[:, 0], q0)
    for k in range(7):
        q = dyn.step(q, u[:, k])
        assert torch.allclose(states[:, k + 1], q, atol=1e-12)


def test_double_integrator_is_the_exact_zero_order_hold() -> None:
    dyn = double_integrator(dt=0.5)
    A, B = dyn.matrices
    assert np.allclose(A, [[1, 0, 0.5, 0], [0, 1, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]])
    assert np.allclose(B, [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]])
    assert dyn.state_names == ("x", "y", "vx", "vy") and dyn.control_names == ("ax", "ay")
    assert dyn.dt == 0.5


def test_linear_system_from_python_control() -> None:
    continuous = control.ss([[0, 1], [-2, -0.5]], [[0], [1]], [[1, 0]], [[0]], states=["p", "v"], inputs=["f"])
    dyn = linear_system(continuous, dt=0.1, low=[-1], high=[1])
    expected = control.c2d(continuous, 0.1)
    assert np.allclose(dyn.matrices[0], expected.A) and np.allclose(dyn.matrices[1], expected.B)
    assert dyn.state_names == ("p", "v") and dyn.control_names == ("f",)
    discrete = control.ss([[1, 1], [0, 1]], [[0], [1]], [[1, 0]], [[0]], dt=1)
    assert linear_system(discrete, low=[-1], high=[1]).n == 2
    with pytest.raises(StlDynamicsError, match="needs a time step"):
        linear_system(continuous, low=[-1], high=[1])


def test_make_dynamics_from_scenario_options() -> None:
    dyn = make_dynamics("linear", {"A": [[1, 1], [0, 1]], "B": [[0], [1]], "low": [-2], "high": [2],
                                   "states": ["x", "v"], "controls": ["a"]})
    assert dyn.state_names == ("x", "v") and dyn.u_high == (2.0,)
    assert make_dynamics("unicycle", {"low": [0, -1], "high": [2, 1]}).u_high == (2.0, 1.0)
    with pytest.raises(StlDynamicsError, match="unknown dynamics 'bicycle'"):
        make_dynamics("bicycle")
    with pytest.raises(StlDynamicsError, match="need the matrix B"):
        make_dynamics("linear", {"A": [[1]], "low": [0], "high": [1]})
    with pytest.raises(StlDynamicsError, match="bounds lo < hi"):
        make_dynamics("single-integrator", {"low": [1, 1], "high": [0, 2]})
    with pytest.raises(StlDynamicsError, match="bad option"):
        make_dynamics("unicycle", {"wheelbase": 2})


def test_register_dynamics() -> None:
    register_dynamics("slow-integrator", lambda: single_integrator(bound=0.1))
    try:
        assert make_dynamics("slow-integrator").u_high == (0.1, 0.1)
    finally:
        del DYNAMICS["slow-integrator"]
    with pytest.raises(StlDynamicsError):
        register_dynamics("bad name", unicycle)


@pytest.mark.parametrize("make", [unicycle, single_integrator, double_integrator])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=40, deadline=None)
def test_the_float_step_is_the_step_and_its_jacobian_is_autograds(make, seed) -> None:
    dyn = make()
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, dyn.n)
    u = rng.uniform(dyn.u_low, dyn.u_high)
    if dyn.name == "unicycle" and seed % 2:
        u[1] = rng.choice([0.0, 1e-7, -3e-4, 0.0099, 0.0101])  # the small-angle series and its seam
    nxt, jac = dyn.float_step(q.tolist(), u.tolist())
    if dyn.float_next is not None:  # the next state alone: the same numbers, bit for bit
        assert dyn.float_next(q.tolist(), u.tolist()) == nxt
    if dyn.name == "unicycle":
        slow = unicycle(dt=0.25)
        assert slow.float_next(q.tolist(), u.tolist()) == slow.float_step(q.tolist(), u.tolist())[0]
    qt, ut = torch.tensor(q)[None], torch.tensor(u)
    assert np.allclose(nxt, dyn.step(qt, ut[None])[0].numpy(), rtol=0, atol=1e-14)
    want = torch.autograd.functional.jacobian(lambda v: dyn.step(qt, v[None])[0], ut).numpy()
    # torch's sinc gradient is the less exact near 0: (cos(pi x) - sinc(x)) / x cancels (seen: 3.2e-10 at
    # omega = 1e-7, v = 0.84)
    assert np.allclose(jac, want, rtol=1e-9, atol=1e-9)


@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=40, deadline=None)
def test_the_generated_linear_float_step_sums_every_term(seed) -> None:
    """A linear model's float step is generated code over the nonzero coefficients: the same
    numbers as the sum over every term, for matrices with zeros, ones and general entries."""
    from stlc.synth.dynamics import _linear_float_functions

    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 4))
    A = rng.choice([0.0, 1.0, -1.0, 0.1, 2.5], (n, n)) * rng.uniform(0.5, 1.5, (n, n)) ** rng.integers(0, 2, (n, n))
    B = rng.choice([0.0, 1.0, 0.3], (n, m))
    step, after = _linear_float_functions(A, B)
    q, u = rng.uniform(-3, 3, n).tolist(), rng.uniform(-1, 1, m).tolist()
    want = [sum(float(a) * x for a, x in zip(ar, q)) + sum(float(b) * v for b, v in zip(br, u)) for ar, br in zip(A, B)]
    assert after(q, u) == want and step(q, u)[0] == want
    assert step(q, u)[1] == B.tolist()
