"""The planner's numpy loop (stlc/synth/planners/fastplan.py) against the torch loop it stands in for: the
rollouts and their gradients against torch's and autograd's, whole solves against the torch
optimizer from the same guesses, and the numpy steering against the torch steering."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import stlc
from stlc.compile import anchored_jit
from stlc.synth.planners import guesses as guesses_module
from stlc.synth.dynamics import double_integrator, single_integrator, unicycle
from stlc.synth.planners.fastplan import DirectObjective, NumpyRollout
from stlc.synth.planners.reference import DirectProblem, PlanOptimizer
from stlc.synth.episodes.runner import Synthesizer
from stlc.synth.scenario import load_scenario

pytestmark = pytest.mark.skipif(not anchored_jit.jit_enabled(), reason="numba not importable (or STLC_JIT=0)")

ROOT = Path(__file__).resolve().parents[3]
CS1 = stlc.load(ROOT / "specs" / "cs1.stl")
f64 = torch.float64


@pytest.mark.parametrize("dynamics", [unicycle(), unicycle(dt=0.1), double_integrator(), single_integrator()],
                         ids=["unicycle", "unicycle-dt", "double-integrator", "single-integrator"])
def test_numpy_rollouts_and_gradients_equal_torchs(dynamics) -> None:
    rng = np.random.default_rng(3)
    N, H = 7, 12
    q0 = rng.uniform(-2, 2, (N, dynamics.n))
    u = rng.uniform(dynamics.u_low, dynamics.u_high, (N, H, dynamics.m))
    u[0, 3, -1] = 0.0  # a zero turn rate: the unicycle's sinc at 0
    u[1, 4, -1] = 1e-4  # and its series below 0.01
    rollout = NumpyRollout.of(dynamics)
    states = rollout(q0, u)
    leaf = torch.from_numpy(u).requires_grad_(True)
    want = dynamics.rollout(torch.from_numpy(q0), leaf)
    np.testing.assert_allclose(states, want.detach().numpy(), rtol=0, atol=1e-12)
    g = rng.standard_normal(states.shape)
    (want_grad,) = torch.autograd.grad((want * torch.from_numpy(g)).sum(), leaf)
    np.testing.assert_allclose(rollout.gradient(u, states, g), want_grad.numpy(), rtol=0, atol=1e-10)


def _solve_both(problem: DirectProblem, history: torch.Tensor, k: int, guesses: torch.Tensor, iterations: int,
                patience: int = 0):
    """The same solve by the numpy loop and by the torch loop."""
    optimizer = PlanOptimizer(problem.dynamics, patience=patience)
    evaluate = problem.evaluator(history, k, guesses.shape[1])
    assert evaluate.numpy_objective() is not None  # the case is covered
    fast = optimizer.maximize(evaluate, guesses, iterations)
    problem.anchored.fused = False
    try:
        evaluate = problem.evaluator(history, k, guesses.shape[1])
        assert evaluate.numpy_objective() is None
        slow = optimizer.maximize(evaluate, guesses, iterations)
    finally:
        problem.anchored.fused = True
    return fast, slow


@pytest.mark.parametrize("semantics,lam", [("agm-unshifted", 0.0), ("agm", 0.01), ("standard", 0.0)])
def test_the_numpy_loop_follows_the_torch_loop_on_case_study_1(semantics: str, lam: float) -> None:
    """30 iterations of 16 starts for two episodes, one at step 0 and one with a history: the same
    plans within 1e-9 (the iterates part by rounding only) and the same values within 1e-10."""
    problem = DirectProblem(CS1.spec("phi1"), unicycle(), semantics=semantics, lam=lam)
    rng = np.random.default_rng(8)
    for k in (0, 4):
        history = torch.from_numpy(np.concatenate([rng.uniform([0.5, 0.5, 0.0], [2, 2, 1.5], (2, 1, 3))] * (k + 1), 1))
        guesses = torch.from_numpy(rng.uniform([0.0, -0.5], [1.0, 0.5], (2, 16, problem.steps(k), 2)))
        fast, slow = _solve_both(problem, history, k, guesses, 30)
        np.testing.assert_allclose(fast.controls.numpy(), slow.controls.numpy(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.value.numpy(), slow.value.numpy(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(fast.robustness.numpy(), slow.robustness.numpy(), rtol=0, atol=1e-10)
        assert torch.equal(fast.feasible, slow.feasible)


def test_the_numpy_loop_stops_early_where_the_torch_loop_does() -> None:
    """Patience: an episode whose best plan stops improving is frozen at the same iteration (a
    later freeze would give a better value, an earlier one a worse)."""
    problem = DirectProblem(CS1.spec("phi1"), unicycle(), semantics="agm-unshifted")
    rng = np.random.default_rng(2)
    history = torch.from_numpy(rng.uniform([0.5, 0.5, 0.0], [2, 2, 1.5], (3, 1, 3)))
    guesses = torch.from_numpy(rng.uniform([0.0, -0.5], [1.0, 0.5], (3, 16, 20, 2)))
    fast, slow = _solve_both(problem, history, 0, guesses, 200, patience=3)
    np.testing.assert_allclose(fast.value.numpy(), slow.value.numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.controls.numpy(), slow.controls.numpy(), rtol=0, atol=1e-7)


def test_state_bounds_and_a_linear_model() -> None:
    """A double integrator with bounds on its velocities: the penalty, its gradient and the
    feasibility as the torch loop's, including plans that leave the bounds."""
    text = ("signal x, y, vx, vy\n"
            "spec s = eventually[2, 8] (x >= 2 and x <= 3 and y >= 2 and y <= 3) and always[0, 10] not (x >= 1 and x <= 1.5)\n")
    spec = stlc.loads(text).spec()
    bounds = np.array([[-np.inf, np.inf], [-np.inf, np.inf], [-0.3, 0.3], [-0.3, 0.3]])
    problem = DirectProblem(spec, double_integrator(bound=0.5), semantics="standard", state_bounds=bounds)
    rng = np.random.default_rng(4)
    history = torch.zeros(2, 1, 4, dtype=f64)
    guesses = torch.from_numpy(rng.uniform(-0.5, 0.5, (2, 8, problem.steps(0), 2)))
    fast, slow = _solve_both(problem, history, 0, guesses, 25)
    np.testing.assert_allclose(fast.value.numpy(), slow.value.numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.controls.numpy(), slow.controls.numpy(), rtol=0, atol=1e-8)
    assert torch.equal(fast.feasible, slow.feasible)
    objective = problem.evaluator(history, 0, 8).numpy_objective()
    u = rng.uniform(-0.5, 0.5, (16, problem.steps(0), 2))
    value, rob, ok = objective.value(u)
    want_value, want_rob, want_ok = problem.evaluator(history, 0, 8)(torch.from_numpy(u))
    assert not want_ok.all()  # some plans leave the bounds
    np.testing.assert_allclose(value, want_value.numpy(), rtol=0, atol=1e-12)
    assert np.array_equal(ok, want_ok.numpy())


def test_what_the_numpy_loop_leaves_to_the_torch_loop() -> None:
    spec = CS1.spec("phi1")
    history = torch.tensor([[[1.2, 1.4, 0.8]]], dtype=f64)
    covered = DirectProblem(spec, unicycle(), semantics="agm")
    assert covered.evaluator(history, 0, 4).numpy_objective() is not None
    assert covered.evaluator(history.float(), 0, 4).numpy_objective() is None  # float32
    smooth = DirectProblem(spec, unicycle(), semantics="smooth")  # not anchored
    assert smooth.evaluator(history, 0, 4).numpy_objective() is None
    from stlc.synth.dynamics import Dynamics

    plain = Dynamics("plain", ("x", "y", "theta"), ("v", "omega"), (0.0, -0.5), (1.0, 0.5), unicycle().step_fn)
    assert DirectProblem(spec, plain, semantics="agm").evaluator(history, 0, 4).numpy_objective() is None


@pytest.mark.parametrize("case,episodes", [("cs1", 2), ("cs1", 6), ("cs2", 2)])
def test_numpy_steering_equals_the_torch_steering(case: str, episodes: int, monkeypatch) -> None:
    """The aimed guesses from the histories of real episodes: bit for bit the torch steering's
    (case study 1: 2 episodes, 12 tours, take the compiled steering; 6 episodes, 36 tours, the
    numpy steps with the distinct rows; case study 2, a linear model, the numpy steps)."""
    synth = Synthesizer(stlc.load(ROOT / "specs" / f"{case}.stl"), load_scenario(ROOT / "specs" / f"{case}.toml"))
    steering = synth.planner.steering
    results, _ = synth.run(episodes, seed=5, batch=episodes)
    states = torch.tensor(np.stack([r.states for r in results]))
    K = states.shape[1] - 1
    for k in (0, 3, K - 1):
        history = states[:, : k + 1].contiguous()
        steps = synth.planner.problem.steps(k)
        fast = steering(history, k, steps)
        with monkeypatch.context() as m:
            m.setattr(guesses_module.NumpyRollout, "of", staticmethod(lambda dynamics: None))
            slow = steering(history, k, steps)
        assert torch.equal(fast, slow), (case, k)


def test_direct_objective_builds_only_from_a_direct_problem_at_float64() -> None:
    problem = DirectProblem(CS1.spec("phi1"), unicycle(), semantics="agm-unshifted")
    history = torch.tensor([[[1.2, 1.4, 0.8]]], dtype=f64)
    objective = DirectObjective.build(problem, history, 0, 3, None)
    u = np.random.default_rng(1).uniform([0.0, -0.5], [1.0, 0.5], (3, 20, 2))
    value, rob, ok = objective.value(u)
    want = problem.evaluator(history, 0, 3)(torch.from_numpy(u))[0].numpy()
    np.testing.assert_allclose(value, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 4, 9])
def test_the_numpy_loop_follows_the_torch_loop_on_case_study_2(k: int) -> None:
    """MPC (Pb. 2.B) with case study 2's settings (AGM, lambda, tightened predicates): objective
    windows, constrained windows with their penalty and feasibility, and after k1 the constrained
    windows alone: the same plans, values and feasibility as the torch loop."""
    doc = stlc.load(ROOT / "specs" / "cs2.stl")
    scenario = load_scenario(ROOT / "specs" / "cs2.toml")
    synth = Synthesizer(doc, scenario)
    problem = synth.planner.problem
    results, _ = synth.run(2, seed=3, batch=2)
    states = torch.tensor(np.stack([r.states for r in results]))[:, : k + 1].contiguous()
    steps = problem.steps(k)
    rng = np.random.default_rng(k)
    guesses = torch.from_numpy(rng.uniform(-0.6, 0.6, (2, 16, steps, 2)))
    optimizer = PlanOptimizer(problem.dynamics, lr=scenario.solver.learning_rate)
    evaluate = problem.evaluator(states, k, 16)
    assert evaluate.numpy_objective() is not None
    fast = optimizer.maximize(evaluate, guesses, 20)
    problem.anchored.fused = False
    try:
        slow = optimizer.maximize(problem.evaluator(states, k, 16), guesses, 20)
    finally:
        problem.anchored.fused = True
    np.testing.assert_allclose(fast.controls.numpy(), slow.controls.numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.value.numpy(), slow.value.numpy(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.robustness.numpy(), slow.robustness.numpy(), rtol=0, atol=1e-10)
    assert torch.equal(fast.feasible, slow.feasible)
    # values of arbitrary plans, constraints violated or not
    u = rng.uniform(-0.6, 0.6, (32, steps, 2))
    value, rob, ok = evaluate.numpy_objective().value(u)
    want = problem.evaluator(states, k, 16)(torch.from_numpy(u))
    np.testing.assert_allclose(value, want[0].numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rob, want[1].numpy(), rtol=0, atol=1e-12)
    assert np.array_equal(ok, want[2].numpy())


def test_stlc_jit_off_keeps_every_loop_on_torch_and_floats() -> None:
    """STLC_JIT=0: no numba import; the direct and MPC problems keep the torch loop and the CBF its
    Python floats, and an episode still runs."""
    import os
    import subprocess
    import sys

    code = ("import sys, torch, stlc\n"
            "from pathlib import Path\n"
            "from stlc.synth.episodes.runner import Synthesizer\n"
            "from stlc.synth.scenario import load_scenario\n"
            f"root = Path({str(ROOT)!r})\n"
            "s = Synthesizer(stlc.load(root / 'specs/cs1.stl'), load_scenario(root / 'specs/cs1.toml'))\n"
            "ev = s.planner.problem.evaluator(torch.tensor([[[1.2, 1.4, 0.8]]], dtype=torch.float64), 0, 4)\n"
            "results, _ = s.run(1, seed=3, batch=1)\n"
            "b = s.cbf\n"
            "print(ev.numpy_objective() is None, b._model is None, results[0].safe, 'numba' in sys.modules)\n")
    env = dict(os.environ, STLC_JIT="0")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=ROOT).stdout.split()
    assert out == ["True", "True", "True", "False"], out
