"""The built-in methods ``direct`` and ``mpc``: reference plans by batched gradient ascent.

At each step the planner solves the reference problem (``DirectProblem``, Pb. 2.A, or
``MpcProblem``, Pb. 2.B) for every episode of a batch at once, from many initial guesses: the
previous plan shifted (warm start), guesses aimed at the spec's targets from the current state
and time (``guesses``), and uniform random guesses from the episode's own generator. A solve
whose best plan is not satisfying is redone at once with many more starts and iterations (a
rescue). ``PlanOptimizer`` (``reference``) runs the ascent.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from ..errors import StlSynthError
from ..parse.check import Spec
from .dynamics import Dynamics
from .guesses import TourSteering, goals_of, tours_of
from .methods import Plan
from .milp import bounds_array, check_milp, solve_milp
from .reference import DirectProblem, MpcProblem, PlanOptimizer, QuadraticCost, Solution, synth_error
from .scenario import MilpSettings, Scenario

__all__ = ["GradientPlanner", "direct_planner", "mpc_planner"]


class GradientPlanner:
    """A ``Planner`` over a reference problem (direct or MPC), solved by ``PlanOptimizer``."""

    def __init__(self, problem: DirectProblem | MpcProblem, spec: Spec, dynamics: Dynamics, scenario: Scenario,
                 *, dtype: torch.dtype, device: torch.device):
        self.problem = problem
        self.spec, self.scenario = spec, scenario
        self.milp_guess = isinstance(problem, DirectProblem) and _milp_guess_wanted(spec, dynamics, scenario)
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
                total: int, exact: torch.Tensor | None = None) -> torch.Tensor:
        """``(E, total, steps, m)`` initial plans: the warm start, the exact MILP plan ``exact (E,
        steps, m)`` where there is one, aimed tours, then uniform draws."""
        m = self.dynamics.m
        parts = []
        if warm is not None:
            parts.append(warm[:, None])
        if exact is not None:
            parts.append(exact[:, None])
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

    def exact_guess(self, history: torch.Tensor, k: int, steps: int) -> torch.Tensor:
        """``(E, steps, m)``: each episode's MILP plan of the standard robustness from its history,
        within the time limit for guesses (the solver's best plan so far; zeros where it has none)."""
        st = self.settings
        settings = MilpSettings(solver=self.scenario.milp.solver, time_limit=st.milp_guess_seconds, gap=1e-3)
        hist = history.detach().cpu().numpy().astype(float)
        out = torch.zeros(hist.shape[0], steps, self.dynamics.m, dtype=self.dtype)
        for e in range(hist.shape[0]):
            result = solve_milp(self.spec, self.dynamics, hist[e, : k + 1], settings=settings, horizon_steps=self.K,
                                bounds=self.scenario.bounds)
            if result.status in ("optimal", "time_limit") and math.isfinite(result.objective):
                out[e] = torch.as_tensor(result.controls[k: k + steps], dtype=self.dtype)
        return out.to(self.device)

    def _as_solution(self, history: torch.Tensor, k: int, controls: torch.Tensor) -> Solution:
        """Plans ``(E, steps, m)`` evaluated as they are (an exact plan on the box's edge would be
        moved inside by the optimizer's reparametrisation; here it keeps its bang-bang controls)."""
        with torch.no_grad():
            value, rob, ok = self.problem.evaluator(history, k, 1)(controls)
        return Solution(controls, value, ok, rob)

    @staticmethod
    def _better(sol: Solution, rows: torch.Tensor, new: Solution) -> Solution:
        """``sol`` with the rows ``rows`` replaced by ``new`` where it is better (feasible first, then
        the larger value)."""
        keep_old = (sol.feasible[rows] & ~new.feasible) | (
            (sol.feasible[rows] == new.feasible) & (sol.value[rows] >= new.value))

        def pick(old: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
            out = old.clone()
            out[rows] = torch.where(keep_old.reshape(-1, *([1] * (old.dim() - 1))), old[rows], fresh)
            return out

        return Solution(pick(sol.controls, new.controls), pick(sol.value, new.value),
                        pick(sol.feasible, new.feasible), pick(sol.robustness, new.robustness))

    def solve(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list) -> tuple[Solution, torch.Tensor]:
        """The best plan of every episode, and which episodes needed a rescue solve."""
        st = self.settings
        steps = self.problem.steps(k)
        first = k == 0 or warm is None
        exact = self.exact_guess(history, k, steps) if self.milp_guess and first else None
        guesses = self.guesses(history, k, steps, warm, draws, st.starts, exact)
        iters = st.iterations_first if first else st.iterations
        sol = self.optimizer.maximize(self.problem.evaluator(history, k, guesses.shape[1]), guesses, iters)
        everyone = torch.arange(history.shape[0], device=sol.value.device)
        # an exact plan and its warm starts as they are: the optimizer starts guesses inside the box's
        # edge, which bends a bang-bang plan (only with exact seeds: the case studies stay as they were)
        for plan in (exact, warm if self.milp_guess else None):
            if plan is not None:
                sol = self._better(sol, everyone, self._as_solution(history, k, plan))
        bad = ~self.problem.satisfied(sol)
        rescued = torch.zeros_like(bad)
        if bool(bad.any()):
            rows = bad.nonzero().squeeze(-1)
            sub_draws = [draws[i] for i in rows.tolist()]
            sub = history[rows]
            again_exact = (exact[rows] if exact is not None else
                           self.exact_guess(sub, k, steps) if self.milp_guess else None)
            again = self.guesses(sub, k, steps, sol.controls[rows], sub_draws, st.rescue_starts, again_exact)
            extra = self.optimizer.maximize(self.problem.evaluator(sub, k, again.shape[1]), again,
                                            st.rescue_iterations)
            if again_exact is not None:
                extra = self._better(extra, torch.arange(len(rows)), self._as_solution(sub, k, again_exact))
            sol = self._better(sol, rows, extra)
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


def _milp_guess_wanted(spec: Spec, dynamics: Dynamics, scenario: Scenario) -> bool:
    """Whether the first solves start from an exact MILP plan ([solver] milp_guess)."""
    choice = scenario.solver.milp_guess
    if choice == "off":
        return False
    try:
        check_milp(spec, dynamics)
    except StlSynthError as exc:
        if choice == "on":
            line, column = scenario.where("solver", "milp_guess")
            raise StlSynthError([dataclasses.replace(d, message=f"[solver] milp_guess = \"on\": {d.message}",
                                                     file=scenario.path, line=line, column=column)
                                 for d in exc.diagnostics]) from None
        return False
    return True


def quadratic_cost(scenario: Scenario, dynamics: Dynamics) -> QuadraticCost | None:
    """The scenario's ``[cost] Q, R`` as matrices of the model's sizes, or None without them."""
    if scenario.cost_q is None and scenario.cost_r is None:
        return None
    mats = []
    for key, raw, size, names in (("Q", scenario.cost_q, dynamics.n, dynamics.state_names),
                                  ("R", scenario.cost_r, dynamics.m, dynamics.control_names)):
        if raw is None:
            mats.append(None)
            continue
        M = np.diag(raw) if np.ndim(raw) == 1 else np.asarray(raw, dtype=float)
        if M.shape != (size, size):
            what = "states" if key == "Q" else "controls"
            given = f"{len(raw)} numbers" if np.ndim(raw) == 1 else f"a {M.shape[0]} x {M.shape[1]} matrix"
            raise synth_error(f"[cost] {key} is {given}; the "
                              f"{dynamics.name} dynamics have {size} {what} ({', '.join(names)}): give {size} "
                              f"numbers (a diagonal) or a {size} x {size} matrix", scenario.path,
                              *scenario.where("cost", key))
        mats.append(M)
    return QuadraticCost(*mats)


def direct_planner(spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                   device: torch.device) -> GradientPlanner:
    """Pb. 2.A: the rest of the horizon, re-planned at every step."""
    problem = DirectProblem(spec, dynamics, semantics=scenario.semantics, lam=scenario.lam,
                            margin=scenario.solver.margin, quadratic=quadratic_cost(scenario, dynamics),
                            state_bounds=bounds_array(dynamics.state_names, scenario.bounds))
    return GradientPlanner(problem, spec, dynamics, scenario, dtype=dtype, device=device)


def mpc_planner(spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                device: torch.device) -> GradientPlanner:
    """Pb. 2.B: a window of ``h_p + horizon(psi)`` steps for ``always[0, k1] psi``."""
    problem = MpcProblem(spec, dynamics, semantics=scenario.semantics, lam=scenario.lam, h_p=scenario.h_p,
                         margin=scenario.solver.margin, quadratic=quadratic_cost(scenario, dynamics))
    return GradientPlanner(problem, spec, dynamics, scenario, dtype=dtype, device=device)
