"""The built-in methods ``direct`` and ``mpc``: reference plans by batched gradient ascent.

At each step the planner solves the reference problem (``DirectProblem``, Pb. 2.A, or
``MpcProblem``, Pb. 2.B) for every episode of a batch at once, from many initial guesses: the
previous plan shifted (warm start), guesses aimed at the spec's targets from the current state
and time (``guesses``), and uniform random guesses from the episode's own generator. A solve
whose best plan is not satisfying is redone at once with many more starts and iterations (a
rescue). ``PlanOptimizer`` (``reference``) runs the ascent.
"""

from __future__ import annotations

import torch

from ..parse.check import Spec
from .dynamics import Dynamics
from .guesses import TourSteering, goals_of, tours_of
from .methods import Plan
from .reference import DirectProblem, MpcProblem, PlanOptimizer, Solution
from .scenario import Scenario

__all__ = ["GradientPlanner", "direct_planner", "mpc_planner"]


class GradientPlanner:
    """A ``Planner`` over a reference problem (direct or MPC), solved by ``PlanOptimizer``."""

    def __init__(self, problem: DirectProblem | MpcProblem, spec: Spec, dynamics: Dynamics, scenario: Scenario,
                 *, dtype: torch.dtype, device: torch.device):
        self.problem = problem
        self.dynamics = dynamics
        self.settings = scenario.solver
        self.dtype, self.device = dtype, device
        self.K = problem.K
        self.optimizer = PlanOptimizer(dynamics, lr=self.settings.learning_rate, patience=self.settings.patience)
        self.tours = tours_of(goals_of(spec))
        self.steering = TourSteering(spec, dynamics, self.tours, problem.index)

    def to_spec(self, states: torch.Tensor) -> torch.Tensor:
        return self.problem.to_spec(states)

    def guesses(self, history: torch.Tensor, k: int, steps: int, warm: torch.Tensor | None, draws: list,
                total: int) -> torch.Tensor:
        """``(E, total, steps, m)`` initial plans: the warm start, aimed tours, then uniform draws."""
        m = self.dynamics.m
        parts = []
        if warm is not None:
            parts.append(warm[:, None])
        if self.tours:
            aimed = self.steering(history, k, steps)
            parts.append(aimed[:, : max(0, total - len(parts))])
        used = sum(p.shape[1] for p in parts)
        n_random = max(total - used, 0)
        if n_random:
            lo, hi = self.dynamics.bounds(history)
            rand = torch.stack([torch.rand((n_random, steps, m), generator=d.generator, dtype=self.dtype)
                                for d in draws]).to(self.device)
            parts.append(lo + (hi - lo) * rand)
        return torch.cat(parts, dim=1)

    def solve(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list) -> tuple[Solution, torch.Tensor]:
        """The best plan of every episode, and which episodes needed a rescue solve."""
        st = self.settings
        steps = self.problem.steps(k)
        guesses = self.guesses(history, k, steps, warm, draws, st.starts)
        iters = st.iterations_first if (k == 0 or warm is None) else st.iterations
        sol = self.optimizer.maximize(self.problem.evaluator(history, k, guesses.shape[1]), guesses, iters)
        bad = ~self.problem.satisfied(sol)
        rescued = torch.zeros_like(bad)
        if bool(bad.any()):
            rows = bad.nonzero().squeeze(-1)
            sub_draws = [draws[i] for i in rows.tolist()]
            again = self.guesses(history[rows], k, steps, sol.controls[rows], sub_draws, st.rescue_starts)
            extra = self.optimizer.maximize(self.problem.evaluator(history[rows], k, again.shape[1]), again,
                                            st.rescue_iterations)
            keep_old = (sol.feasible[rows] & ~extra.feasible) | (
                (sol.feasible[rows] == extra.feasible) & (sol.value[rows] >= extra.value))

            def pick(old: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
                return torch.where(keep_old.reshape(-1, *([1] * (old.dim() - 1))), old[rows], new)

            controls = sol.controls.clone()
            controls[rows] = pick(sol.controls, extra.controls)
            value, feasible, rob = sol.value.clone(), sol.feasible.clone(), sol.robustness.clone()
            value[rows], feasible[rows], rob[rows] = (pick(sol.value, extra.value), pick(sol.feasible, extra.feasible),
                                                      pick(sol.robustness, extra.robustness))
            sol = Solution(controls, value, feasible, rob)
            rescued[rows] = True
        return sol, rescued

    def plan(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list) -> Plan:
        sol, rescued = self.solve(history, k, warm, draws)
        return Plan(sol.controls, sol.robustness, self.problem.satisfied(sol), rescued)

    def shift(self, controls: torch.Tensor, k_next: int) -> torch.Tensor:
        """The previous plan moved one step on, fitted to the next problem's length."""
        steps = self.problem.steps(k_next)
        rest = controls[:, 1:]
        if rest.shape[1] >= steps:
            return rest[:, :steps]
        pad = controls[:, -1:].expand(-1, steps - rest.shape[1], -1)
        return torch.cat([rest, pad], dim=1)


def direct_planner(spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                   device: torch.device) -> GradientPlanner:
    """Pb. 2.A: the rest of the horizon, re-planned at every step."""
    problem = DirectProblem(spec, dynamics, semantics=scenario.semantics, lam=scenario.lam,
                            margin=scenario.solver.margin)
    return GradientPlanner(problem, spec, dynamics, scenario, dtype=dtype, device=device)


def mpc_planner(spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                device: torch.device) -> GradientPlanner:
    """Pb. 2.B: a window of ``h_p + horizon(psi)`` steps for ``always[0, k1] psi``."""
    problem = MpcProblem(spec, dynamics, semantics=scenario.semantics, lam=scenario.lam, h_p=scenario.h_p,
                         margin=scenario.solver.margin)
    return GradientPlanner(problem, spec, dynamics, scenario, dtype=dtype, device=device)
