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

from ...errors import StlSynthError
from ...parse.check import Spec
from ..dynamics import Dynamics
from .guesses import TourSteering, goals_of, tours_of
from ..methods import Plan
from ...compile import compile as compile_spec
from .milp import bounds_array, check_milp, refine_margin, solve_linearised, solve_milp
from .reference import DirectProblem, MpcProblem, PlanOptimizer, QuadraticCost, Solution, synth_error
from ..scenario import MilpSettings, Scenario

__all__ = ["GradientPlanner", "direct_planner", "mpc_planner"]


class GradientPlanner:
    """A ``Planner`` over a reference problem (direct or MPC), solved by ``PlanOptimizer``."""

    def __init__(self, problem: DirectProblem | MpcProblem, spec: Spec, dynamics: Dynamics, scenario: Scenario,
                 *, dtype: torch.dtype, device: torch.device):
        self.problem = problem
        self.spec, self.scenario = spec, scenario
        #: "exact" (linear model: MILP plans seed the first solves and rescues), "linearised"
        #: (nonlinear model: rescues start from MILPs of its linearisation along the best plan), or None
        self.milp_seed = _milp_seed(spec, dynamics, scenario) if isinstance(problem, DirectProblem) else None
        self.dynamics = dynamics
        self.settings = scenario.solver
        self.dtype, self.device = dtype, device
        self.K = problem.K
        self.reads_controls = problem.signals.reads_controls  # the spec has predicates on inputs
        self.optimizer = PlanOptimizer(dynamics, lr=self.settings.learning_rate, patience=self.settings.patience,
                                       time_limit=self.settings.time_limit)
        self.tours = tours_of(goals_of(spec, states=dynamics.state_names))
        self.steering = TourSteering(spec, dynamics, self.tours, problem.index)
        #: the margin stage ([solver] refine) of method direct: "lp" (affine predicates), "ascent", or None
        self.refine = _refine_mode(spec, dynamics, scenario) if isinstance(problem, DirectProblem) else None
        self._standard = compile_spec(spec, "standard", check_finite=False) if self.refine else None
        #: the margin stage's problem where it ascends: the standard robustness alone, the same bounds
        self._margin_problem = (DirectProblem(spec, dynamics, semantics="standard", horizon_steps=problem.K,
                                              state_bounds=None if problem.state_bounds is None
                                              else problem.state_bounds.numpy())
                                if self.refine == "ascent" else None)
        self._expected: torch.Tensor | None = None  # (E, n): where the last plans lead next, for on-plan steps
        self._expected_k = -1
        self.refined = 0  # plans the margin stage improved
        self.refine_cut = 0  # margin stages and MILP seeds that [solver] time_limit stopped

    @property
    def milp_guess(self) -> bool:
        """Whether exact MILP plans seed the first solves (a linear model)."""
        return self.milp_seed == "exact"

    def to_spec(self, states: torch.Tensor, controls: torch.Tensor | None = None) -> torch.Tensor:
        return self.problem.to_spec(states, controls)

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

    def _seed_inputs(self, history: torch.Tensor, k: int, past_controls: torch.Tensor | None):
        """What a MILP seed reads: its solver settings (its time limit ``milp_guess_seconds``, or
        ``time_limit`` where that is set and smaller), the histories and the past controls, in numpy."""
        settings = MilpSettings(solver=self.scenario.milp.solver, time_limit=self._seed_seconds(), gap=1e-3)
        hist = history.detach().cpu().numpy().astype(float)
        past = None if past_controls is None else past_controls[:, :k].detach().cpu().numpy().astype(float)
        return settings, hist, past

    def _seed_seconds(self) -> float:
        limit = self.settings.time_limit
        return min(self.settings.milp_guess_seconds, limit) if limit > 0 else self.settings.milp_guess_seconds

    def _seed_cut(self, status: str) -> None:
        """Count a seed that ``time_limit`` (not its own ``milp_guess_seconds``) stopped."""
        if status == "time_limit" and 0 < self.settings.time_limit < self.settings.milp_guess_seconds:
            self.refine_cut += 1

    def exact_guess(self, history: torch.Tensor, k: int, steps: int, past_controls: torch.Tensor | None = None
                    ) -> torch.Tensor:
        """``(E, steps, m)``: each episode's MILP plan of the standard robustness from its history,
        within the time limit for guesses (the solver's best plan so far; zeros where it has none)."""
        settings, hist, past = self._seed_inputs(history, k, past_controls)
        out = torch.zeros(hist.shape[0], steps, self.dynamics.m, dtype=self.dtype)
        for e in range(hist.shape[0]):
            result = solve_milp(self.spec, self.dynamics, hist[e, : k + 1], settings=settings, horizon_steps=self.K,
                                bounds=self.scenario.bounds, history_controls=None if past is None else past[e])
            self._seed_cut(result.status)
            if result.status in ("optimal", "time_limit") and math.isfinite(result.objective):
                out[e] = torch.as_tensor(result.controls[k: k + steps], dtype=self.dtype)
        return out.to(self.device)

    def linearised_guess(self, history: torch.Tensor, k: int, nominal: torch.Tensor,
                         past_controls: torch.Tensor | None = None) -> torch.Tensor:
        """``(E, steps, m)``: each episode's plan from MILPs of the model linearised along its
        ``nominal`` plan (``milp.solve_linearised``, within the budget for guesses)."""
        settings, hist, past = self._seed_inputs(history, k, past_controls)
        nominal_np = nominal.detach().cpu().numpy().astype(float)
        out = torch.zeros_like(nominal, dtype=self.dtype, device=torch.device("cpu"))
        for e in range(hist.shape[0]):
            result = solve_linearised(self.spec, self.dynamics, hist[e, : k + 1], nominal_np[e], settings=settings,
                                      bounds=self.scenario.bounds, horizon_steps=self.K,
                                      history_controls=None if past is None else past[e],
                                      budget_seconds=self._seed_seconds())
            out[e] = torch.as_tensor(result.controls[k:], dtype=self.dtype)
        return out.to(self.device)

    def _as_solution(self, history: torch.Tensor, k: int, controls: torch.Tensor,
                     past_controls: torch.Tensor | None = None) -> Solution:
        """Plans ``(E, steps, m)`` evaluated as they are (an exact plan on the box's edge would be
        moved inside by the optimizer's reparametrisation; here it keeps its bang-bang controls)."""
        with torch.no_grad():
            value, rob, ok = self.problem.evaluator(history, k, 1, past_controls)(controls)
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

    def solve(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list,
              past_controls: torch.Tensor | None = None) -> tuple[Solution, torch.Tensor]:
        """The best plan of every episode, and which episodes needed a rescue solve."""
        pc = past_controls
        st = self.settings
        steps = self.problem.steps(k)
        first = k == 0 or warm is None
        # the exact seed first only where the margin stage is off (as before it); with it, the
        # cheap solve goes first and the MILP only where its rescue fails (the fast path)
        exact = (self.exact_guess(history, k, steps, pc) if self.milp_guess and first and not self.refine
                 else None)
        guesses = self.guesses(history, k, steps, warm, draws, st.starts, exact)
        iters = st.iterations_first if first else st.iterations
        sol = self.optimizer.maximize(self.problem.evaluator(history, k, guesses.shape[1], pc), guesses, iters)
        everyone = torch.arange(history.shape[0], device=sol.value.device)
        # an exact plan and its warm starts as they are: the optimizer starts guesses inside the box's
        # edge, which bends a bang-bang plan (only with exact seeds: the case studies stay as they were)
        for plan in (exact, warm if self.milp_guess else None):
            if plan is not None:
                sol = self._better(sol, everyone, self._as_solution(history, k, plan, pc))
        bad = ~self.problem.satisfied(sol)
        rescued = torch.zeros_like(bad)
        if bool(bad.any()):
            rows = bad.nonzero().squeeze(-1)
            sub_draws = [draws[i] for i in rows.tolist()]
            sub = history[rows]
            sub_pc = None if pc is None else pc[rows]
            again_exact = (exact[rows] if exact is not None else
                           self.exact_guess(sub, k, steps, sub_pc) if self.milp_guess and not self.refine else None)
            again = self.guesses(sub, k, steps, sol.controls[rows], sub_draws, st.rescue_starts, again_exact)
            extra = self.optimizer.maximize(self.problem.evaluator(sub, k, again.shape[1], sub_pc), again,
                                            st.rescue_iterations)
            if again_exact is not None:
                extra = self._better(extra, torch.arange(len(rows)), self._as_solution(sub, k, again_exact, sub_pc))
            if warm is not None and not self.milp_guess:  # the previous plan as it was (the ascent may bend
                # a plan on the box's edge out of satisfaction; with exact seeds it was evaluated above)
                extra = self._better(extra, torch.arange(len(rows)), self._as_solution(sub, k, warm[rows], sub_pc))
            sol = self._better(sol, rows, extra)
            rescued[rows] = True
            if self.milp_seed == "exact" and self.refine and first:  # the fast path's last resort
                sol = self._seeded_rescue(sol, history, k, pc, lambda sub, sub_pc, plans: self.exact_guess(
                    sub, k, steps, sub_pc))
            if self.milp_seed == "linearised" and first:  # once an episode, as the exact seed
                sol = self._seeded_rescue(sol, history, k, pc, lambda sub, sub_pc, plans: self.linearised_guess(
                    sub, k, plans, sub_pc))
        if self.refine:
            sol = self._refine(sol, history, k, pc)
        return sol, rescued

    def _seeded_rescue(self, sol: Solution, history: torch.Tensor, k: int, pc: torch.Tensor | None,
                       seed_of) -> Solution:
        """Episodes whose first solve the rescue left unsatisfied: a MILP seed, ``seed_of(histories,
        past controls, their best plans)`` (the exact MILP's plan for a linear model, MILPs of the
        model linearised along the best plan for another), as it is and as the start of an ascent
        beside the best plan. The last resort, so that the solves that already succeed cost nothing
        more; only in first solves, so that an unsatisfiable history, as DAgger's and the guard's may
        be, does not pay it at every step."""
        bad = ~self.problem.satisfied(sol)
        if not bool(bad.any()):
            return sol
        rows = bad.nonzero().squeeze(-1)
        sub, sub_pc = history[rows], None if pc is None else pc[rows]
        seed = seed_of(sub, sub_pc, sol.controls[rows])
        starts = torch.stack([seed, sol.controls[rows]], dim=1)
        extra = self.optimizer.maximize(self.problem.evaluator(sub, k, 2, sub_pc), starts,
                                        self.settings.rescue_iterations)
        extra = self._better(extra, torch.arange(len(rows)), self._as_solution(sub, k, seed, sub_pc))
        return self._better(sol, rows, extra)

    def _refine(self, sol: Solution, history: torch.Tensor, k: int, pc: torch.Tensor | None) -> Solution:
        """The margin stage: each satisfying plan with its worst-case margin raised (linear programs
        around it, ``milp.refine_margin``, or an ascent on the standard robustness); a refined plan
        replaces the plan only where it still meets the problem (its constraints and ``[solver]
        margin``)."""
        ok = self.problem.satisfied(sol)
        if not bool(ok.any()):
            return sol
        if self.refine == "ascent":
            refined, changed = self._ascend_margin(sol, history, k, pc, ok)
        else:
            refined, changed = self._lp_margin(sol, history, k, pc, ok)
        if not bool(changed.any()):
            return sol
        new = self._as_solution(history, k, refined, pc)
        take = changed & self.problem.satisfied(new)
        self.refined += int(take.sum())
        pick = lambda old, fresh: torch.where(take.reshape(-1, *([1] * (old.dim() - 1))), fresh, old)  # noqa: E731
        return Solution(pick(sol.controls, new.controls), pick(sol.value, new.value), pick(sol.feasible, new.feasible),
                        pick(sol.robustness, new.robustness))

    def _ascend_margin(self, sol: Solution, history: torch.Tensor, k: int, pc: torch.Tensor | None,
                       ok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The margin stage where predicates are not affine: ``rescue_iterations`` of the ascent on
        the standard robustness from each plan (one start; its best iterate), kept where it raises
        that robustness and keeps the state bounds."""
        rows = ok.nonzero().squeeze(-1)
        sub, sub_pc = history[rows], None if pc is None else pc[rows]
        problem = self._margin_problem
        with torch.no_grad():
            _, before, _ = problem.evaluator(sub, k, 1, sub_pc)(sol.controls[rows])
        cut = self.optimizer.cut
        got = self.optimizer.maximize(problem.evaluator(sub, k, 1, sub_pc), sol.controls[rows][:, None],
                                      self.settings.rescue_iterations)
        self.refine_cut += self.optimizer.cut - cut
        self.optimizer.cut = cut  # counted once, as the margin stage's
        better = got.feasible & (got.robustness > before + 1e-9)
        refined = sol.controls.clone()
        changed = torch.zeros_like(ok)
        refined[rows[better]] = got.controls[better]
        changed[rows[better]] = True
        return refined, changed

    def _lp_margin(self, sol: Solution, history: torch.Tensor, k: int, pc: torch.Tensor | None,
                   ok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The margin stage where predicates are affine: ``milp.refine_margin`` per episode."""
        hist = history.detach().cpu().numpy().astype(float)
        plans = sol.controls.detach().cpu().numpy().astype(float)
        past = None if pc is None else pc[:, :k].detach().cpu().numpy().astype(float)
        limit = self.settings.time_limit if self.settings.time_limit > 0 else math.inf
        refined = sol.controls.clone()
        changed = torch.zeros_like(ok)
        for e in ok.nonzero().squeeze(-1).tolist():
            got = refine_margin(self.spec, self.dynamics, hist[e, : k + 1], plans[e], bounds=self.scenario.bounds,
                                horizon_steps=self.K, history_controls=None if past is None else past[e],
                                budget_seconds=limit, robustness=self._standard)
            self.refine_cut += int(got.cut)
            if got.improved:
                refined[e] = torch.as_tensor(got.controls[k:], dtype=refined.dtype, device=refined.device)
                changed[e] = True
        return refined, changed

    def plan(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list,
             past_controls: torch.Tensor | None = None) -> Plan:
        on_plan = self._on_plan(history, k, warm)
        if on_plan is None:
            sol, rescued = self.solve(history, k, warm, draws, past_controls)
        else:  # with the margin stage: an episode still on its satisfying plan keeps it (no solve)
            sol = self._as_solution(history, k, warm, past_controls)
            keep = on_plan & self.problem.satisfied(sol)
            rescued = torch.zeros_like(keep)
            if not bool(keep.all()):
                rows = (~keep).nonzero().squeeze(-1)
                sub_pc = None if past_controls is None else past_controls[rows]
                fresh, fresh_rescued = self.solve(history[rows], k, warm[rows], [draws[i] for i in rows.tolist()],
                                                  sub_pc)
                sol = _replace_rows(sol, rows, fresh)
                rescued[rows] = fresh_rescued
        if self.refine:
            self._remember(history, k, sol.controls)
        return Plan(sol.controls, sol.robustness, self.problem.satisfied(sol), rescued)

    def _remember(self, history: torch.Tensor, k: int, controls: torch.Tensor) -> None:
        """Where the plans made at step ``k`` lead at ``k + 1`` (the on-plan test of the next step)."""
        with torch.no_grad():
            self._expected = self.dynamics.step(history[:, k], controls[:, 0]).detach().clone()
        self._expected_k = k + 1

    def _on_plan(self, history: torch.Tensor, k: int, warm: torch.Tensor | None) -> torch.Tensor | None:
        """``(E,)`` which episodes are where their last plans led (the margin stage keeps those
        plans), or None where this step is not a continuation of the remembered plans."""
        if (not self.refine or warm is None or k == 0 or self._expected is None or self._expected_k != k
                or self._expected.shape != history[:, k].shape):
            return None
        now = history[:, k]
        return torch.isclose(now, self._expected.to(now), rtol=1e-9, atol=1e-9).all(dim=-1)

    def shift(self, controls: torch.Tensor, k_next: int) -> torch.Tensor:
        """The previous plan moved one step on, fitted to the next problem's length."""
        steps = self.problem.steps(k_next)
        rest = controls[:, 1:]
        if rest.shape[1] >= steps:
            return rest[:, :steps]
        pad = controls[:, -1:].expand(-1, steps - rest.shape[1], -1)
        return torch.cat([rest, pad], dim=1)


def _replace_rows(sol: Solution, rows: torch.Tensor, new: Solution) -> Solution:
    """``sol`` with its rows ``rows`` replaced by ``new``'s."""
    def put(old: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
        out = old.clone()
        out[rows] = fresh
        return out

    return Solution(put(sol.controls, new.controls), put(sol.value, new.value), put(sol.feasible, new.feasible),
                    put(sol.robustness, new.robustness))


def _refine_mode(spec: Spec, dynamics: Dynamics, scenario: Scenario) -> str | None:
    """The margin stage of method direct ([solver] refine): "lp" where every predicate is affine
    (linear programs around the plan, the model linearised where it is not linear), "ascent"
    elsewhere (gradient ascent on the standard robustness from the plan), None where it is "off".
    "auto" leaves it out under a [disturbance]: every step is re-planned there, and the stage had
    nothing to add (case study 2 by direct, 200 episodes: 100 % either way, mean standard margin
    0.0518 off, 0.0501 on; docs/synthesis.md); "on" runs it there too."""
    choice = scenario.solver.refine
    if choice == "off" or (choice == "auto" and scenario.disturbance):
        return None
    try:
        check_milp(spec, dynamics, linear_model=False)
    except StlSynthError:
        return "ascent"
    return "lp"


def _milp_seed(spec: Spec, dynamics: Dynamics, scenario: Scenario) -> str | None:
    """Which MILP plans seed direct's solves ([solver] milp_guess): "exact" for a linear model,
    "linearised" for another, None where the predicates are not affine or the choice is "off"."""
    choice = scenario.solver.milp_guess
    if choice == "off":
        return None
    try:
        check_milp(spec, dynamics, linear_model=False)
    except StlSynthError as exc:
        if choice == "on":
            line, column = scenario.where("solver", "milp_guess")
            raise StlSynthError([dataclasses.replace(d, message=f"[solver] milp_guess = \"on\": {d.message}",
                                                     file=scenario.path, line=line, column=column)
                                 for d in exc.diagnostics]) from None
        return None
    return "exact" if dynamics.matrices is not None else "linearised"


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
                            state_bounds=bounds_array(dynamics.state_names, scenario.bounds),
                            normalize=scenario.normalize)
    return GradientPlanner(problem, spec, dynamics, scenario, dtype=dtype, device=device)


def mpc_planner(spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                device: torch.device) -> GradientPlanner:
    """Pb. 2.B: a window of ``h_p + horizon(psi)`` steps for ``always[0, k1] psi``."""
    problem = MpcProblem(spec, dynamics, semantics=scenario.semantics, lam=scenario.lam, h_p=scenario.h_p,
                         margin=scenario.solver.margin, quadratic=quadratic_cost(scenario, dynamics),
                         normalize=scenario.normalize)
    return GradientPlanner(problem, spec, dynamics, scenario, dtype=dtype, device=device)
