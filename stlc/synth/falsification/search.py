"""The falsification loop: ask the optimizer for a batch of points, simulate the closed loop at
all of them as one batch, tell the robustness (and its derivatives), until the budget of
simulations or seconds is spent.

A violation is an episode that is not a success (unsafe, or robustness <= 0 in the scenario's
semantics: what ``stlc synth`` and ``stlc eval`` count). Simulations are counted one by one in the
order the optimizer proposed them, so "simulations to the first violation" is the position of
the first violating episode, whatever the batch size.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...files import json_number
from ..episodes.runner import EpisodeResult
from .loops import ClosedLoop, objective
from .optimizers import make_optimizer
from .space import SearchSpace

__all__ = ["Found", "Falsification", "run_falsifier", "CHECKPOINTS"]

#: Budgets at which the best robustness so far is reported (those the benchmark compares).
CHECKPOINTS = (100, 1_000, 10_000, 100_000)


@dataclass
class Found:
    """One simulated point: its objective value, where it is, and the episode."""

    value: float
    simulation: int  # 1-based: the how-manieth simulation it was
    point: np.ndarray  # in [0, 1]^d
    quantities: dict[str, float]  # the same point in the scenario's units
    result: EpisodeResult = field(repr=False)

    @property
    def violated(self) -> bool:
        return not self.result.success

    def to_json(self) -> dict[str, Any]:
        r = self.result
        return {"simulation": self.simulation, "objective": _number(self.value), "violated": self.violated,
                "safe": r.safe, "satisfied": r.satisfied,
                "robustness": {s: _number(v) for s, v in r.robustness.items()}, "draw": self.quantities,
                "initial_state": r.states[0].tolist(), "obstacles": r.obstacles}


@dataclass
class Falsification:
    """What one falsifier run found."""

    optimizer: str
    controller: str
    semantics: str
    seed: int
    simulations: int
    seconds: float
    first_violation: int | None  # simulations to the first violation (None: none found)
    violations: int  # violating simulations in all
    worst: list[Found]  # the least robust points found, least first
    history: list[tuple[int, float]]  # (simulations so far, best value so far) after every batch
    stopped: str  # "budget", "seconds", "violation" or "interrupted"
    dimensions: list[str]
    steps: int = 0  # batches
    values: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # every simulation's, in order

    @property
    def best(self) -> Found:
        return self.worst[0]

    @property
    def falsified(self) -> bool:
        return self.first_violation is not None

    def best_within(self, simulations: int) -> float | None:
        """The least value among the first ``simulations`` (None where the run stopped before, for
        its budget or its seconds; a run stopped at its first violation counts on with that value)."""
        if self.simulations < simulations and self.stopped != "violation":
            return None
        return float(self.values[:simulations].min()) if self.values.size else None

    def to_json(self) -> dict[str, Any]:
        return {"optimizer": self.optimizer, "controller": self.controller, "semantics": self.semantics,
                "seed": self.seed, "simulations": self.simulations, "seconds": self.seconds,
                "falsified": self.falsified, "first_violation": self.first_violation, "violations": self.violations,
                "min_robustness": _number(self.best.value),
                "min_robustness_at": {str(c): _number(self.best_within(c)) for c in CHECKPOINTS
                                      if c <= max(self.simulations, CHECKPOINTS[0])},
                "stopped": self.stopped, "steps": self.steps, "dimensions": self.dimensions,
                "worst": [f.to_json() for f in self.worst],
                "history": [[n, _number(v)] for n, v in self.history]}


def _number(v: float | None) -> float | str | None:
    return None if v is None else json_number(float(v))


def run_falsifier(loop: ClosedLoop, space: SearchSpace, optimizer: str = "gradient", *, budget: int = 1000,
                  seconds: float | None = None, seed: int = 0, batch: int = 64, keep: int = 5,
                  semantics: str = "standard", stop_at_violation: bool = False,
                  on_batch: Callable[[int, float, int | None], None] | None = None) -> Falsification:
    """Minimise the robustness of ``loop`` over ``space`` with ``optimizer`` (``uniform``, ``cma``,
    ``gradient``, ``boundary``) within ``budget`` simulations and ``seconds`` (checked between
    steps; the first always runs); ``batch`` points per step.
    ``on_batch(simulations, best, first_violation)`` after every step."""
    if budget < 1:
        raise ValueError(f"the budget must be at least one simulation, got {budget}")
    if batch < 1:
        raise ValueError(f"the batch must be at least 1, got {batch}")
    if space.d == 0:
        budget = 1  # nothing is random: the one episode there is
    opt = make_optimizer(optimizer, max(space.d, 1), seed, batch)
    if opt.uses_gradient and not loop.differentiable:
        raise ValueError(f"the gradient falsifier needs a differentiable closed loop; {loop.name} is not "
                         "(use cma or uniform)")
    t0 = time.perf_counter()
    done, violations, first = 0, 0, None
    kept: list[Found] = []
    history: list[tuple[int, float]] = []
    stopped, steps = "budget", 0
    best = math.inf
    every: list[np.ndarray] = []
    while done < budget:
        if seconds is not None and done and time.perf_counter() - t0 >= seconds:  # (one batch at least)
            stopped = "seconds"
            break
        try:
            Z = opt.ask(min(batch, budget - done))
            Z = Z[:, : space.d] if space.d else np.zeros((len(Z), 0))
            draws = space.draws(Z, seed, done)
            results = loop.simulate(draws, done, seed)
            values = np.array([objective(r, semantics) for r in results])
            gradients = loop.gradient(space, Z, results, semantics) if opt.uses_gradient else None
        except KeyboardInterrupt:
            if not done:
                raise
            stopped = "interrupted"  # what was found so far is the answer (Ctrl-C keeps it)
            break
        every.append(values)
        opt.tell(Z if space.d else np.zeros((len(Z), 1)), values, gradients, np.stack([r.states for r in results]))
        bad = [i for i, r in enumerate(results) if not r.success]
        if bad and first is None:
            first = done + bad[0] + 1
        violations += len(bad)
        for i in np.argsort(values, kind="stable")[:keep]:
            kept.append(Found(float(values[i]), done + int(i) + 1, Z[i].copy(), space.describe(Z[i]), results[i]))
        kept = sorted(kept, key=lambda f: (f.value, f.simulation))[:keep]
        done += len(results)
        steps += 1
        best = min(best, float(values.min()))
        history.append((done, best))
        if on_batch is not None:
            on_batch(done, best, first)
        if stop_at_violation and first is not None:
            stopped = "violation"
            break
    return Falsification(optimizer, loop.name, semantics, seed, done, time.perf_counter() - t0, first, violations,
                         kept, history, stopped, [d.name for d in space.dimensions], steps,
                         np.concatenate(every) if every else np.zeros(0))
