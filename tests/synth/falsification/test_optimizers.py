"""The optimizers on functions whose answers are known, without a closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from stlc.synth.falsification.optimizers import OPTIMIZERS, BoundarySearch, make_optimizer


def _drive(opt, f, steps: int, n: int, features=None) -> np.ndarray:
    """Ask and tell ``steps`` times; every point asked, in order."""
    asked = []
    for _ in range(steps):
        Z = opt.ask(n)
        values = np.array([f(z) for z in Z])
        grads = np.array([_numeric_grad(f, z) for z in Z]) if opt.uses_gradient else None
        traj = np.array([features(z) for z in Z]) if features else np.zeros((len(Z), 2, 1))
        opt.tell(Z, values, grads, traj)
        asked.append(Z)
    return np.concatenate(asked)


def _numeric_grad(f, z, h=1e-6):
    return np.array([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(len(z))])


@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
def test_points_stay_in_the_cube_and_a_seed_repeats_them(name: str) -> None:
    f = lambda z: float(np.sum((z - 0.3) ** 2))  # noqa: E731
    runs = [_drive(make_optimizer(name, 3, 7, 8), f, 6, 8, features=lambda z: np.array([[z[0]], [z[1] > 0.5]]))
            for _ in range(2)]
    assert ((runs[0] >= 0) & (runs[0] <= 1)).all()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("name", ["cma", "gradient"])
def test_the_searching_optimizers_approach_a_minimum(name: str) -> None:
    target = np.array([0.2, 0.7, 0.4])
    f = lambda z: float(np.sum((z - target) ** 2))  # noqa: E731
    asked = _drive(make_optimizer(name, 3, 0, 8), f, 60, 8)
    assert min(f(z) for z in asked) < 1e-3
    uniform = _drive(make_optimizer("uniform", 3, 0, 8), f, 60, 8)
    assert min(f(z) for z in asked) < min(f(z) for z in uniform)


def test_the_boundary_search_bisects_to_where_episodes_go_different_ways() -> None:
    """Episodes that go one way for z0 < 0.37 and the other way above: the pairs' midpoints end
    within the resolution of 0.37, in about log2(1 / resolution) steps."""
    opt = BoundarySearch(2, 0, population=2, resolution=1e-3)
    features = lambda z: np.array([[0.0], [1.0 if z[0] > 0.37 else -1.0]])  # noqa: E731
    asked = _drive(opt, lambda z: 1.0, 14, 2, features)
    mids = asked[2:]  # after the first pair
    assert abs(mids[-1][0] - 0.37) < 2e-3 or opt.open == []
    assert min(abs(m[0] - 0.37) for m in mids) < 2e-3
