"""The search space: the scenario's draws as a unit cube, on arrays and on tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stlc.synth import SynthConfig
from stlc.synth.falsification.space import SearchSpace
from tests.support import CS1, CS2


@pytest.fixture(scope="module")
def cs1():
    return SynthConfig.from_files(CS1).build()


@pytest.fixture(scope="module")
def cs2():
    return SynthConfig.from_files(CS2).build()


def test_case_study_1_searches_its_initial_states_and_obstacle_offsets(cs1) -> None:
    space = SearchSpace(cs1)
    assert [d.name for d in space.dimensions] == ["x0", "y0", "theta0", "obstacle0.x", "obstacle1.y",
                                                  "obstacle2.x", "obstacle3.y"]
    assert space.describe(np.zeros(space.d)) == {"x0": 0.5, "y0": 0.5, "theta0": 0.0, "obstacle0.x": 3.5,
                                                  "obstacle1.y": 3.5, "obstacle2.x": 3.5, "obstacle3.y": 3.5}


def test_every_scenario_draw_is_a_point_of_the_space(cs1, cs2) -> None:
    """The scenario's own random episodes lie in the cube: inverting a draw and mapping it back
    gives the same initial state, obstacles and disturbance."""
    for synth in (cs1, cs2):
        space = SearchSpace(synth)
        for index in range(5):
            d = synth.draw(index, 3)
            z = []
            for dim in space.dimensions:
                if dim.kind == "initial":
                    v = d.q0[dim.index[0]]
                elif dim.kind == "obstacle":
                    v = d.obstacles[dim.index[0]][0][dim.index[1]]
                else:
                    v = d.w[dim.index[1], dim.index[0]]
                z.append((v - dim.low) / (dim.high - dim.low))
            (back,) = space.draws(np.array([z]), 0, 0)
            np.testing.assert_allclose(back.q0, d.q0, atol=1e-12)
            np.testing.assert_allclose(back.w, d.w, atol=1e-12)
            for (c1, r1), (c2, r2) in zip(back.obstacles, d.obstacles):
                np.testing.assert_allclose(c1, c2, atol=1e-12)
                assert r1 == r2


def test_tensors_agree_with_draws_and_carry_derivatives(cs2) -> None:
    space = SearchSpace(cs2, knots=5)
    assert space.d == 2 + 2 * 5
    Z = np.random.default_rng(0).uniform(size=(4, space.d))
    z = torch.tensor(Z, requires_grad=True)
    q0, centers, radii, w = space.tensors(z)
    for b, d in enumerate(space.draws(Z, 0, 0)):
        np.testing.assert_allclose(q0[b].detach().numpy(), d.q0)
        np.testing.assert_allclose(w[b].detach().numpy(), d.w)
        assert (d.w[0:2] == d.w[0]).all() and not (d.w[1] == d.w[2]).all()  # knots: runs of two steps
    (g,) = torch.autograd.grad(w.sum(), z)
    assert np.allclose(g[:, 2:].numpy(), 2 * 0.1)  # each knot holds 2 steps of width 0.1
    assert np.allclose(g[:, :2].numpy(), 0)


def test_knots_outside_the_horizon_are_refused(cs2) -> None:
    with pytest.raises(ValueError, match="knots must lie in 1..10"):
        SearchSpace(cs2, knots=11)
