"""Falsifiers' optimizers behind one small interface: ``ask(n)`` points of the unit cube,
``tell(points, values, gradients)``; each minimises the closed loop's robustness.

- ``uniform``: independent uniform points (the baseline every falsification tool reports).
- ``cma``: CMA-ES (the ``cma`` package) in the cube, restarted from a fresh uniform mean with a
  doubled population each time it stops (IPOP).
- ``gradient``: projected Adam on the robustness's derivatives through the differentiable closed
  loop, from a population of uniform starts; a start that has not improved for ``patience`` steps
  (a local minimum, or a flat spot where the robustness does not depend on the point) is
  replaced by a fresh uniform point.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

__all__ = ["Optimizer", "UniformRandom", "CmaEs", "GradientDescent", "OPTIMIZERS", "make_optimizer"]


class Optimizer(Protocol):
    name: str
    #: ``tell`` needs the derivatives of the values at the points
    uses_gradient: bool

    def ask(self, n: int) -> np.ndarray:
        """Up to ``n`` points ``(k, d)`` of [0, 1]^d to simulate next (k >= 1)."""

    def tell(self, points: np.ndarray, values: np.ndarray, gradients: np.ndarray | None,
             trajectories: np.ndarray) -> None:
        """The robustness at the points just asked (and its derivatives, for ``uses_gradient``),
        and their episodes' states ``(k, K + 1, n)``."""


class UniformRandom:
    name, uses_gradient = "uniform", False

    def __init__(self, d: int, seed: int, population: int = 64):
        self.d, self.rng = d, np.random.default_rng([seed, 1])

    def ask(self, n: int) -> np.ndarray:
        return self.rng.uniform(size=(n, self.d))

    def tell(self, points: np.ndarray, values: np.ndarray, gradients: np.ndarray | None,
             trajectories: np.ndarray) -> None:
        pass


class CmaEs:
    """CMA-ES with bounds [0, 1] (``cma`` repairs points outside), IPOP restarts."""

    name, uses_gradient = "cma", False

    def __init__(self, d: int, seed: int, population: int = 64, sigma: float = 0.3):
        self.d, self.sigma, self.seed = d, sigma, seed
        self.rng = np.random.default_rng([seed, 2])
        self.population = max(4, min(population, 4 + int(3 * math.log(max(d, 1)))))  # CMA-ES's own default, capped
        self.restarts = 0
        self._start()
        self._pending: list[np.ndarray] = []
        self._told: list[tuple[np.ndarray, float]] = []

    def _start(self) -> None:
        import cma

        options = {"bounds": [0.0, 1.0], "popsize": self.population * 2 ** self.restarts, "seed": int(
            self.rng.integers(1, 2**31 - 1)), "verbose": -9}
        mean = self.rng.uniform(size=self.d)
        self.es = cma.CMAEvolutionStrategy(mean.tolist(), self.sigma, options) if self.d > 1 else None
        self.mean1 = mean  # one dimension: cma needs two; the search is then a shrinking uniform window
        self.window = 0.5

    def ask(self, n: int) -> np.ndarray:
        if self.es is None:
            return np.clip(self.mean1 + self.rng.uniform(-self.window, self.window, size=(n, 1)), 0, 1)
        if not self._pending:
            self._pending = [np.asarray(x, dtype=float) for x in self.es.ask()]
            self._told = []
        take, self._pending = self._pending[:n], self._pending[n:]
        return np.clip(np.stack(take), 0.0, 1.0)

    def tell(self, points: np.ndarray, values: np.ndarray, gradients: np.ndarray | None,
             trajectories: np.ndarray) -> None:
        if self.es is None:
            best = int(np.argmin(values))
            self.mean1, self.window = points[best], max(self.window * 0.7, 1e-3)
            return
        self._told.extend(zip(points, values.tolist()))
        if self._pending:
            return  # a generation is told whole
        xs, fs = zip(*self._told)
        fs = [v if math.isfinite(v) else 1e300 for v in fs]
        self.es.tell(list(xs), fs)
        if self.es.stop():
            self.restarts += 1
            self._start()


class GradientDescent:
    """Projected Adam from ``population`` uniform starts, each restarted when it stalls."""

    name, uses_gradient = "gradient", True

    def __init__(self, d: int, seed: int, population: int = 64, lr: float = 0.05, patience: int = 4):
        self.d, self.lr, self.patience = d, lr, patience
        self.rng = np.random.default_rng([seed, 3])
        self.Z = self.rng.uniform(size=(population, d))
        self.m = np.zeros_like(self.Z)
        self.v = np.zeros_like(self.Z)
        self.t = np.zeros(population)
        self.best = np.full(population, math.inf)
        self.stall = np.zeros(population, dtype=int)

    def ask(self, n: int) -> np.ndarray:
        return self.Z[:n].copy()

    def tell(self, points: np.ndarray, values: np.ndarray, gradients: np.ndarray | None,
             trajectories: np.ndarray) -> None:
        n = len(points)
        g = np.zeros_like(points) if gradients is None else np.nan_to_num(np.asarray(gradients, dtype=float))
        improved = values < self.best[:n] - 1e-12
        self.best[:n] = np.minimum(self.best[:n], values)
        self.stall[:n] = np.where(improved, 0, self.stall[:n] + 1)
        b1, b2 = 0.9, 0.999
        self.t[:n] += 1
        self.m[:n] = b1 * self.m[:n] + (1 - b1) * g
        self.v[:n] = b2 * self.v[:n] + (1 - b2) * g * g
        mhat = self.m[:n] / (1 - b1 ** self.t[:n, None])
        vhat = self.v[:n] / (1 - b2 ** self.t[:n, None])
        step = self.lr * mhat / (np.sqrt(vhat) + 1e-12)
        self.Z[:n] = np.clip(points - step, 0.0, 1.0)
        flat = ~np.any(g != 0, axis=1)
        restart = np.flatnonzero((self.stall[:n] >= self.patience) | flat)
        if restart.size:
            self.Z[restart] = self.rng.uniform(size=(restart.size, self.d))
            self.m[restart] = self.v[restart] = 0.0
            self.t[restart] = 0
            self.best[restart] = math.inf
            self.stall[restart] = 0


class BoundarySearch:
    """Bisection towards the closed loop's decision boundaries.

    A learned or planned controller that chooses between alternatives (A or B, passing an obstacle
    on the left or the right) splits the search space into regions whose episodes go different
    ways; its failures lie mostly on the thin boundaries between them, where it hesitates, and a
    uniform sampler hits a boundary only by chance. Pairs of uniform points are simulated; a pair
    whose episodes differ (the largest distance between their states at one step, in units of the
    states' spread) is bisected: the midpoint is simulated and the half whose ends still differ
    more is kept, until the pair is shorter than ``resolution``; then a new pair. Each step halves
    every pair, so a boundary is reached in about log2(1 / resolution) simulations per pair,
    whatever the dimension. Two pairs are bisected at first (a step's simulations all count, so
    few pairs reach the first boundary in the fewest); each pair that ends adds one more, up to
    ``population / 2`` at once (one batch of closed loops).
    """

    name, uses_gradient = "boundary", False

    def __init__(self, d: int, seed: int, population: int = 64, resolution: float = 1e-3):
        self.d, self.resolution = d, resolution
        self.most = max(1, population // 2)
        self.pairs = min(2, self.most)  # pairs in flight: grows by one as each pair ends
        self.rng = np.random.default_rng([seed, 4])
        self.scale: np.ndarray | None = None
        self.open: list[list] = []  # [a, traj_a, b, traj_b]: being bisected
        self._asked: list[tuple[str, int]] = []  # what each asked point is: ("seed", -) or ("mid", pair)

    def _distance(self, s: np.ndarray, t: np.ndarray) -> float:
        return float(np.max(np.abs(s - t) / self.scale))

    def ask(self, n: int) -> np.ndarray:
        points, self._asked = [], []
        n = min(n, 2 * self.pairs)
        for i, pair in enumerate(self.open[:n]):
            points.append((pair[0] + pair[2]) / 2)
            self._asked.append(("mid", i))
        seeds = 2 * max(0, self.pairs - len(self.open))  # fresh pairs where fewer are open than wanted
        wanted = min(n, max(len(points) + seeds, 1))
        while len(points) < wanted:
            points.append(self.rng.uniform(size=self.d))
            self._asked.append(("seed", -1))
        return np.stack(points)

    def tell(self, points: np.ndarray, values: np.ndarray, gradients: np.ndarray | None,
             trajectories: np.ndarray) -> None:
        if self.scale is None:  # the states' spread, from the first episodes: distances in its units
            spread = trajectories.reshape(-1, trajectories.shape[-1]).std(0)
            self.scale = np.where(spread > 0, spread, 1.0)
        keep: list[list] = []
        for (kind, i), z, traj in zip(self._asked, points, trajectories):
            if kind != "mid":
                continue
            a, ta, b, tb = self.open[i]
            left, right = self._distance(ta, traj), self._distance(traj, tb)
            half = [a, ta, z, traj] if left >= right else [z, traj, b, tb]
            if max(left, right) > 0 and np.max(np.abs(half[0] - half[2])) > self.resolution:
                keep.append(half)
            else:
                self.pairs = min(self.pairs + 1, self.most)
        asked_mids = sum(kind == "mid" for kind, _ in self._asked)
        keep.extend(self.open[asked_mids:])
        seeds = [(z, t) for (kind, _), z, t in zip(self._asked, points, trajectories) if kind == "seed"]
        # fresh pairs from the uniform points: the two whose episodes differ most, then the next two ...
        while len(seeds) >= 2:
            best, far = (0, 1), -1.0
            for i in range(len(seeds)):
                for j in range(i + 1, len(seeds)):
                    dist = self._distance(seeds[i][1], seeds[j][1])
                    if dist > far:
                        best, far = (i, j), dist
            if far <= 0:
                break
            (a, ta), (b, tb) = seeds[best[0]], seeds[best[1]]
            keep.append([a, ta, b, tb])
            seeds = [s for k, s in enumerate(seeds) if k not in best]
        self.open = keep


OPTIMIZERS = {"uniform": UniformRandom, "cma": CmaEs, "gradient": GradientDescent, "boundary": BoundarySearch}


def make_optimizer(name: str, d: int, seed: int, population: int) -> Optimizer:
    return OPTIMIZERS[name](d, seed, population)
