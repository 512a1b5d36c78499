"""Closed loops: simulations are the controllers' own episodes, the RNN+CBF replay's derivatives
are those of the simulation, Python policies are checked."""

from __future__ import annotations

import numpy as np
import pytest

from stlc.errors import StlError
from stlc.synth import SynthConfig
from stlc.synth.falsification.loops import CallableLoop, PlannerLoop, RnnLoop, load_callable, objective
from stlc.synth.falsification.space import SearchSpace
from stlc.synth.learning.rnn import RnnController
from tests.support import CS1

from .conftest import small_policy


@pytest.fixture(scope="module")
def cs1():
    return SynthConfig.from_files(CS1).build()


def test_a_simulation_is_the_controllers_episode_from_the_same_draw(cs1) -> None:
    policy = small_policy(cs1)
    draws = [cs1.draw(i, 4) for i in range(3)]
    ours = RnnLoop(cs1, policy).simulate(draws, 0, 4)
    theirs = RnnController(policy, cs1).run_batch([0, 1, 2], 4)
    for a, b in zip(ours, theirs):
        np.testing.assert_array_equal(a.states, b.states)
        assert a.robustness == b.robustness


def test_the_replays_derivatives_are_the_simulations(cs1) -> None:
    """Central differences of the simulated objective against the replay's gradient, at points
    where the two one-sided differences agree (the objective is smooth there: no switch of the
    min/max's witness or of the filter's active set within the step); some of them with the
    filter acting, so that its linearisation is what is checked."""
    policy = small_policy(cs1, seed=1)
    loop, space = RnnLoop(cs1, policy), SearchSpace(cs1)
    Z = np.random.default_rng(5).uniform(0.05, 0.95, size=(24, space.d))
    results = loop.simulate(space.draws(Z, 0, 0), 0, 0)
    g = loop.gradient(space, Z, results, "standard")
    h = 1e-6
    shifted = np.repeat(Z[:, None], 2 * space.d, axis=1)  # (B, 2d, d): +h and -h along each axis
    for j in range(space.d):
        shifted[:, 2 * j, j] += h
        shifted[:, 2 * j + 1, j] -= h
    runs = loop.simulate(space.draws(shifted.reshape(-1, space.d), 0, 0), 0, 0)  # one batch
    moved = np.array([objective(r, "standard") for r in runs]).reshape(len(Z), space.d, 2)
    checked = with_filter = 0
    for b in range(len(Z)):
        f0 = objective(results[b], "standard")
        for j in range(space.d):
            fu, fd = moved[b, j]
            right, left = (fu - f0) / h, (f0 - fd) / h
            if abs(right - left) > 1e-5 * (1 + abs(right)):
                continue  # a kink within the step
            # (the filter stops within ~1e-8 of its optimum: differences of 1e-6 carry ~1e-3 of noise)
            assert g[b, j] == pytest.approx((fu - fd) / (2 * h), rel=3e-3, abs=1e-5)
            checked += 1
            with_filter += bool(results[b].cbf_changed.any()) and g[b, j] != 0
    assert checked >= 60 and with_filter >= 5


def test_the_guarded_controller_and_the_methods_have_no_gradient(cs1) -> None:
    assert not RnnLoop(cs1, small_policy(cs1), guard=True).differentiable
    assert not PlannerLoop(cs1).differentiable
    for loop in (PlannerLoop(cs1), RnnLoop(cs1, small_policy(cs1), guard=True)):
        with pytest.raises(ValueError, match="has no derivatives here"):
            loop.gradient(SearchSpace(cs1), np.zeros((1, 7)), [], "standard")


def test_a_python_policy_runs_under_the_filter_and_bad_answers_are_named(reach, reach_synth) -> None:
    _, _, path = reach
    loop = CallableLoop(reach_synth, load_callable(f"{path}:policy"), "p")
    space = SearchSpace(reach_synth)
    Z = np.array([[0.9, 0.5] + [0.5] * reach_synth.K, [0.1, 0.5] + [0.5] * reach_synth.K])
    fast, slow = loop.simulate(space.draws(Z, 0, 0), 0, 0)
    np.testing.assert_allclose(np.diff(fast.states[:, 0]), 0.3)  # the middle of [-0.01, 0.01]: no disturbance
    assert fast.success and not slow.success
    for name, message in (("wrong_shape", "shape"), ("not_finite", "not finite"),
                          ("raising", "the policy raised ZeroDivisionError at step 0")):
        with pytest.raises(StlError, match=message):
            CallableLoop(reach_synth, load_callable(f"{path}:{name}"), name).simulate(space.draws(Z, 0, 0), 0, 0)


@pytest.mark.parametrize("reference, message", [("no_colon", "expected MODULE:FUNCTION"),
                                                ("no_such_module_xyz:f", "cannot import"),
                                                ("missing.py:f", "no such file"),
                                                ("{policy}:absent", "no function 'absent'"),
                                                ("{broken}:f", "importing the module raised RuntimeError")])
def test_policy_references_that_do_not_resolve_are_input_errors(reach, tmp_path, reference, message) -> None:
    broken = tmp_path / "broken_module.py"
    broken.write_text("raise RuntimeError('no config')\n")
    with pytest.raises(StlError, match=message):
        load_callable(reference.format(policy=reach[2], broken=broken))
