"""The reference-control problems of the seed paper: whole horizon (Pb. 2.A) and MPC (Pb. 2.B).

Both maximise a robustness (AGM by default) of the history followed by the rollout of the planned
controls, minus ``lambda * J`` with ``J = 1/2 sum ||u_k||^2``, over controls in a box. The solver,
``PlanOptimizer``, runs Adam on a tanh reparametrisation of the box (``u = mid + half tanh z``:
every iterate is admissible, gradients are exact by autograd through the rollout) for many initial
guesses of many episodes at once: one tensor program, because these problems are small and bound
by per-operation overhead, so that 16 starts cost little more than one
(``../shared/notes/direct-solution.md``). The best iterate of every start is kept (Adam is not
monotone) and the best start of every episode is returned.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from ...compile import compile as compile_spec
from ...compile.anchored import MAX_ANCHORED_WORK, MAX_COMPILED_WORK, AnchoredKernel, NotAnchored, anchored_robustness
from ...compile.anchored_jit import jit_enabled
from ...compile.module import Robustness
from ...compile.semantics import make_semantics
from ...parse import ast
from ...parse.analysis import horizon, unbounded_nodes
from ...parse.check import Spec
from ...errors import Diagnostic, StlSynthError, StlWarning
from ..dynamics import Dynamics
from .fastplan import DirectObjective, MpcObjective, maximize_numpy

__all__ = ["PlanOptimizer", "Solution", "DirectProblem", "MpcProblem", "QuadraticCost", "SignalMap", "StlSynthError"]


def synth_error(message: str, file: str = "<scenario>", line: int = 1, column: int = 1) -> StlSynthError:
    return StlSynthError(Diagnostic("synth", message, file, line, column))


class SignalMap:
    """Where each of a spec's signals comes from: a state of the model, one of its controls, or
    nowhere (a signal the spec declares but does not read, given zeros).

    Controls are signals under a zero-order hold: the sample at step ``t`` is ``u_t``, the control
    applied from ``t`` to ``t + 1``; the last sample of a trajectory (``t = K``, after which nothing is
    applied) holds ``u_{K-1}``.
    """

    def __init__(self, spec: Spec, dynamics: Dynamics, used: tuple[str, ...]):
        state, control = [], []
        for s in spec.signals:
            if s.name in dynamics.state_names:
                state.append(dynamics.state_names.index(s.name))
                control.append(-1)
            elif s.name in dynamics.control_names and s.name in used:
                state.append(-1)
                control.append(dynamics.control_names.index(s.name))
            elif s.name in used:
                where = s.span
                raise StlSynthError(Diagnostic(
                    "synth", f"the spec reads signal '{s.name}', which the {dynamics.name} dynamics do not have "
                    f"(states: {', '.join(dynamics.state_names)}; controls: {', '.join(dynamics.control_names)})",
                    where.file if where else spec.filename, where.line if where else 1, where.column if where else 1))
            else:
                state.append(-1)
                control.append(-1)
        self.state = torch.tensor(state, dtype=torch.long)  #: index of each signal's state, -1 if none
        self.control = torch.tensor(control, dtype=torch.long)  #: index of each signal's control, -1 if none
        #: names of the controls the spec reads (their predicates are on inputs)
        self.controls_read = tuple(s.name for s, c in zip(spec.signals, control) if c >= 0)
        self._identity = not self.controls_read and bool((self.state == torch.arange(len(state))).all())

    @property
    def reads_controls(self) -> bool:
        return bool(self.controls_read)

    def __call__(self, states: torch.Tensor, controls: torch.Tensor | None = None) -> torch.Tensor:
        """``states (..., T, n)`` and ``controls (..., T or T - 1, m)`` as the spec's signals
        ``(..., T, len(spec.signals))``; ``controls`` may be left out when the spec reads none. A
        single sample, ``(..., n)`` with ``(..., m)``, works the same."""
        if self._identity and states.shape[-1] == self.state.numel():
            return states  # the common case: the states are the spec's signals, in order
        idx = self.state.to(states.device)
        out = torch.where(idx >= 0, states[..., idx.clamp(min=0)], torch.zeros((), dtype=states.dtype,
                                                                             device=states.device))
        if not self.reads_controls:
            return out
        if controls is None:
            raise ValueError(f"the spec reads the controls {', '.join(self.controls_read)}: pass the controls "
                             "along with the states")
        if controls.dim() == states.dim() and controls.dim() >= 2 and controls.shape[-2] == states.shape[-2] - 1:
            controls = torch.cat([controls, controls[..., -1:, :]], dim=-2)  # the zero-order hold's last sample
        if controls.shape[:-1] != states.shape[:-1]:
            raise ValueError(f"controls of shape {tuple(controls.shape)} do not go with states of shape "
                             f"{tuple(states.shape)}")
        cidx = self.control.to(states.device)
        return torch.where(cidx >= 0, controls.to(out.dtype)[..., cidx.clamp(min=0)], out)


@dataclass(frozen=True)
class Solution:
    controls: torch.Tensor  # (E, H, m): the best plan of each episode
    value: torch.Tensor  # (E,): its objective
    feasible: torch.Tensor  # (E,) bool: the plan meets the problem's constraints (MPC), else True
    robustness: torch.Tensor  # (E,): the robustness part of the objective


class PlanOptimizer:
    """Batched Adam on ``u = mid + half * tanh(z)`` for problems ``(E, S, H, m)``."""

    def __init__(self, dynamics: Dynamics, lr: float = 0.15, betas: tuple[float, float] = (0.9, 0.99),
                 edge: float = 0.97, patience: int = 0, tolerance: float = 1e-5, time_limit: float = 0.0):
        self.dynamics = dynamics
        self.time_limit = time_limit  # seconds an ascent may run (0: none)
        self.cut = 0  # ascents the time limit stopped
        self.lr = lr
        self.patience = patience
        self.tolerance = tolerance
        self.betas = betas
        self.edge = edge  # initial guesses on the box's edge start this far inside (tanh is flat there)

    def maximize(self, evaluate: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
                 guesses: torch.Tensor, iterations: int) -> Solution:
        """``evaluate(u (N, H, m)) -> (value, robustness, feasible)``, each ``(N,)``; maximise the value.

        Among starts, a feasible one beats any infeasible one; then the larger value wins. An
        episode stops early (its starts are frozen), if ``patience`` > 0, once its best start is feasible with positive
        robustness and its best value has gained less than ``tolerance`` over ``patience``
        iterations; an episode's result never depends on the others in the batch.
        """
        E, S, H, m = guesses.shape
        deadline = time.perf_counter() + self.time_limit if self.time_limit > 0 else math.inf
        build = getattr(evaluate, "numpy_objective", None)
        objective = build() if build is not None and guesses.dtype == torch.float64 \
            and guesses.device.type == "cpu" else None
        if objective is not None:  # the same loop on numpy arrays (fastplan)
            plans, value, ok, rob, cut = maximize_numpy(
                objective, guesses.numpy(), iterations, np.array(self.dynamics.u_low), np.array(self.dynamics.u_high),
                self.lr, self.betas, self.edge, self.patience, self.tolerance, deadline)
            self.cut += int(cut)
            return Solution(torch.from_numpy(plans), torch.from_numpy(value), torch.from_numpy(ok), torch.from_numpy(rob))
        lo, hi = self.dynamics.bounds(guesses)
        mid, half = (hi + lo) / 2, (hi - lo) / 2
        z = torch.atanh(((guesses - mid) / half).clamp(-self.edge, self.edge)).reshape(E * S, H, m)
        first, second = torch.zeros_like(z), torch.zeros_like(z)
        b1, b2 = self.betas
        best_u = torch.zeros_like(z)
        best_score = torch.full((E * S,), -torch.inf, dtype=z.dtype, device=z.device)
        best_rob = best_score.clone()
        best_ok = torch.zeros(E * S, dtype=torch.bool, device=z.device)
        running = torch.ones(E, dtype=torch.bool, device=z.device)
        history: list[torch.Tensor] = []
        for it in range(iterations + 1):
            z.requires_grad_(True)
            u = mid + half * torch.tanh(z)
            with torch.enable_grad():
                value, rob, ok = evaluate(u)
                if it < iterations:
                    (grad,) = torch.autograd.grad(value.sum(), z)
            with torch.no_grad():
                value, rob = value.detach(), rob.detach()
                score = value - 1e3 * (~ok).to(value.dtype)
                better = score > best_score
                if self.patience:
                    better = better & running.repeat_interleave(S)
                best_score = torch.where(better, score, best_score)
                best_u = torch.where(better[:, None, None], u.detach(), best_u)
                if self.patience:
                    best_rob = torch.where(better, rob, best_rob)
                    best_ok = torch.where(better, ok, best_ok)
                episode_best = best_score.reshape(E, S).max(dim=1)
                top = episode_best.values
                history.append(top)
                if self.patience and len(history) > self.patience:
                    rows = torch.arange(E, device=z.device) * S + episode_best.indices
                    settled = (top - history[-1 - self.patience] < self.tolerance) & best_ok[rows] & (best_rob[rows] > 0)
                    running = running & ~settled
                if it == iterations or not bool(running.any()):
                    break
                if time.perf_counter() > deadline:
                    self.cut += 1
                    break
                z = z.detach()
                grad = -grad * running.repeat_interleave(S).to(grad.dtype)[:, None, None]  # frozen: no step
                first = b1 * first + (1 - b1) * grad
                second = b2 * second + (1 - b2) * grad * grad
                t = it + 1
                step = (first / (1 - b1**t)) / ((second / (1 - b2**t)).sqrt() + 1e-12)
                z = z - self.lr * step
        pick = best_score.reshape(E, S).argmax(dim=1)
        rows = torch.arange(E, device=z.device) * S + pick
        with torch.no_grad():  # the chosen plans' parts, evaluated once more (cheaper than tracking them)
            all_value, all_rob, all_ok = evaluate(best_u)
        return Solution(best_u[rows], all_value[rows], all_ok[rows], all_rob[rows])


def _polarities(node: ast.Node, sign: int = 1, out: dict[int, int] | None = None) -> dict[int, int]:
    """+1 for predicates under an even number of negations, -1 under an odd one, 0 under both."""
    out = {} if out is None else out
    if isinstance(node, ast.Predicate):
        out[id(node)] = sign if out.get(id(node), sign) == sign else 0
    elif isinstance(node, ast.Not):
        _polarities(node.operand, -sign, out)
    elif isinstance(node, ast.Implies):
        _polarities(node.left, -sign, out)
        _polarities(node.right, sign, out)
    elif isinstance(node, ast.Iff):
        for side in (node.left, node.right):
            _polarities(side, sign, out)
            _polarities(side, -sign, out)
    else:
        for child in ast.children(node):
            _polarities(child, sign, out)
    return out


class TightenedRobustness(Robustness):
    """Robustness with every predicate tightened by ``margin`` (in the predicate's units).

    A predicate that must hold is shifted down, one that must not hold (under a negation) up, so
    that a plan with positive tightened robustness keeps ``margin`` clear of every region edge it
    relies on: a disturbance or a CBF deflection smaller than that cannot undo it. Only samples
    from ``future_from`` on are tightened: the history is what it is.
    """

    def __init__(self, spec: Spec, semantics: str, margin: float, normalize: bool = False):
        super().__init__(spec, make_semantics(semantics), check_finite=False, normalize=normalize)
        self.margin = float(margin)
        self.future_from = 0
        self._polarity = _polarities(spec.formula)
        self._shifts: dict[tuple, torch.Tensor] = {}

    def polarity(self, node: ast.Predicate) -> int:
        """+1: the predicate is shifted down (it must hold), -1: up (it must not), 0: not shifted."""
        return self._polarity.get(id(node), 0)

    def predicate_values(self, node: ast.Predicate, x: torch.Tensor) -> torch.Tensor:
        value = super().predicate_values(node, x)
        sign = self.polarity(node)
        if not sign:
            return value
        if self.future_from <= 0:
            return value - sign * self.margin
        key = (value.shape[-1], self.future_from, value.dtype, value.device)
        shift = self._shifts.get(key)
        if shift is None:  # made once per trace length and split
            shift = torch.zeros(value.shape[-1], dtype=value.dtype, device=value.device)
            shift[self.future_from:] = self.margin
            self._shifts[key] = shift
        return value - shift if sign > 0 else value + shift


class AnchoredObjective:
    """The planner's robustness at given times by the anchored kernel (``compile/anchored.py``): the
    value and its gradient as a few dozen numpy operations instead of the torch graph's hundreds
    (measured: ``benchmarks/robustness.py --planner``). ``None`` where the kernel does not apply (a
    formula or semantics it does not cover, a GPU or float32 trace, a batch above
    ``MAX_ANCHORED_WORK``), and the caller evaluates the graph. A ``TightenedRobustness`` passes
    its margins as the kernel's predicate offsets."""

    def __init__(self, robustness: Robustness):
        self.robustness = robustness
        self.enabled = True  #: False: always the graph (for comparisons)
        self.numpy_levels = False  #: True: the kernel's numpy levels even where the compiled sweeps run (comparisons)
        self.fused = True  #: False: the optimizer's torch loop even where its numpy loop applies (comparisons)
        self._kernels: dict[tuple[int, tuple[int, ...]], AnchoredKernel | None] = {}
        self._offsets: dict[tuple, np.ndarray | None] = {}

    def kernel(self, length: int, anchors: tuple[int, ...]) -> AnchoredKernel | None:
        key = (length, anchors)
        if key not in self._kernels:
            r = self.robustness
            try:
                self._kernels[key] = AnchoredKernel(r.spec.formula, r.semantics, r.signal_index, length, anchors,
                                                    r.predicate_scale)
            except NotAnchored:
                self._kernels[key] = None
        return self._kernels[key]

    def _offset(self, kernel: AnchoredKernel) -> np.ndarray | None:
        r = self.robustness
        if not isinstance(r, TightenedRobustness) or not r.margin:
            return None
        key = (kernel.length, r.future_from, tuple(id(p) for p in kernel.predicates))
        if key not in self._offsets:
            signs = np.array([r.polarity(p) for p in kernel.predicates], dtype=float)
            offset = np.zeros((kernel.length, len(kernel.predicates)))
            offset[max(0, r.future_from):] = -signs * r.margin
            self._offsets[key] = offset
        return self._offsets[key]

    def __call__(self, trace: torch.Tensor, anchors: tuple[int, ...], first: bool = False) -> torch.Tensor | None:
        """``(N, len(anchors))`` robustness values at ``trace (N, T, n)`` (``(N,)`` at the first
        anchor where ``first``), or None (use the graph)."""
        if (not self.enabled or trace.device.type != "cpu" or trace.dtype != torch.float64
                or self.robustness.dtype != torch.float64):
            return None
        kernel = self.kernel(trace.shape[1], anchors)
        if kernel is None:
            return None
        kernel.compiled = jit_enabled() and not self.numpy_levels
        if trace.shape[0] * kernel.edges > (MAX_COMPILED_WORK if kernel.compiled else MAX_ANCHORED_WORK):
            return None
        return anchored_robustness(kernel, trace, self._offset(kernel), first)


def require_bounded(spec: Spec) -> None:
    """Synthesis plans over the spec's horizon: a future operator without an upper bound has none."""
    nodes = unbounded_nodes(spec.formula)
    if nodes:
        span = nodes[0].span
        raise synth_error(f"spec '{spec.name}' has a future operator without an upper bound: synthesis plans "
                          "a trajectory of the spec's horizon, and this operator has none; give it a bound, e.g. "
                          "always[0, 20]", spec.filename, *(span.line, span.column) if span is not None else (1, 1))


def _robustness(spec: Spec, semantics: str, margin: float, normalize: bool = False) -> Robustness:
    require_bounded(spec)
    if margin:
        return TightenedRobustness(spec, semantics, margin, normalize)
    return compile_spec(spec, semantics, check_finite=False, normalize=normalize)


def _cost(u: torch.Tensor) -> torch.Tensor:
    return 0.5 * (u * u).sum(dim=(-1, -2))


class QuadraticCost:
    """``sum_t x_t' Q x_t + u_t' R u_t`` over a plan's states after the current one and its
    controls (the scenario's ``[cost]``; stlpy's ``AddQuadraticCost`` has the same form)."""

    def __init__(self, Q: "np.ndarray | None", R: "np.ndarray | None"):
        self.Q, self.R = Q, R
        self._cache: dict[tuple, tuple] = {}

    def __call__(self, states: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        key = (states.dtype, states.device)
        if key not in self._cache:
            self._cache[key] = tuple(None if M is None else torch.as_tensor(M, dtype=states.dtype, device=states.device)
                                     for M in (self.Q, self.R))
        Q, R = self._cache[key]
        total = torch.zeros(states.shape[0], dtype=states.dtype, device=states.device)
        if Q is not None:
            total = total + torch.einsum("bti,ij,btj->b", states, Q, states)
        if R is not None:
            total = total + torch.einsum("bti,ij,btj->b", u, R, u)
        return total


class DirectProblem:
    """Pb. 2.A: at step ``k``, plan ``u_k .. u_{K-1}`` with the history ``q_0 .. q_k`` fixed."""

    def __init__(self, spec: Spec, dynamics: Dynamics, *, semantics: str = "agm", lam: float = 0.0,
                 horizon_steps: int | None = None, margin: float = 0.0, quadratic: "QuadraticCost | None" = None,
                 state_bounds: "np.ndarray | None" = None, penalty: float = 10.0, normalize: bool = False):
        self.spec = spec
        self.dynamics = dynamics
        self.robustness = _robustness(spec, semantics, margin, normalize)
        self.K = horizon_steps if horizon_steps is not None else self.robustness.horizon
        if self.K < self.robustness.horizon or self.K < 1:
            raise synth_error(f"the planning horizon K = {self.K} must be at least the spec's horizon "
                              f"{self.robustness.horizon} and at least 1")
        self.lam = lam
        self.quadratic = quadratic
        #: (n, 2) bounds on the planned states (-inf/inf where none): a plan outside them is infeasible
        #: and pays ``penalty`` per unit of excess, so that the best start keeps them when any does
        self.state_bounds = None if state_bounds is None else torch.as_tensor(state_bounds, dtype=torch.float64)
        self.penalty = penalty
        self.signals = SignalMap(spec, dynamics, self.robustness.used)
        self.index = self.signals.state
        self.anchored = AnchoredObjective(self.robustness)

    def to_spec(self, states: torch.Tensor, controls: torch.Tensor | None = None) -> torch.Tensor:
        """States (and controls, where the spec reads them) in the spec's signal order."""
        return self.signals(states, controls)

    def _past(self, history: torch.Tensor, first: int, k: int, past_controls: torch.Tensor | None) -> torch.Tensor:
        """The known samples ``first .. k - 1`` as the spec's signals."""
        if not self.signals.reads_controls:
            return self.to_spec(history[:, first:k])
        if past_controls is None or past_controls.shape[1] < k:
            if k > first:
                raise ValueError(f"the spec reads controls: planning at step {k} needs the {k} controls applied so far")
            past_controls = history.new_zeros(history.shape[0], k, self.dynamics.m)
        return self.to_spec(history[:, first:k], past_controls[:, first:k])

    def steps(self, k: int) -> int:
        return self.K - k

    def evaluator(self, history: torch.Tensor, k: int, starts: int, past_controls: torch.Tensor | None = None):
        """``evaluate(u)`` for ``starts`` plans per episode; ``history`` is ``(E, k + 1, n)``, and
        ``past_controls (E, k, m)`` the controls applied so far (needed where the spec reads controls)."""
        past = self._past(history, 0, k, past_controls).repeat_interleave(starts, 0)  # (E*S, k, ns)
        q_now = history[:, k].repeat_interleave(starts, 0)

        def evaluate(u: torch.Tensor):
            states = self.dynamics.rollout(q_now, u)
            trace = torch.cat([past, self.to_spec(states, u)], dim=1)
            if isinstance(self.robustness, TightenedRobustness):
                self.robustness.future_from = k + 1  # q_0 .. q_k are known: not tightened
            fast = self.anchored(trace, (0,), first=True)
            rho = self.robustness(trace) if fast is None else fast
            value = rho - self.lam * _cost(u) if self.lam else rho
            if self.quadratic is not None:
                value = value - self.quadratic(states[:, 1:], u)
            if self.state_bounds is None:
                return value, rho, torch.ones_like(rho, dtype=torch.bool)
            bounds = self.state_bounds.to(dtype=states.dtype, device=states.device)
            planned = states[:, 1:]
            excess = ((bounds[:, 0] - planned).clamp(min=0) + (planned - bounds[:, 1]).clamp(min=0)).sum(dim=(1, 2))
            return value - self.penalty * excess, rho, excess <= 1e-9

        # the optimizer runs its loop on numpy where this objective is covered (fastplan)
        evaluate.numpy_objective = lambda: DirectObjective.build(self, history, k, starts, past_controls)
        return evaluate

    def satisfied(self, solution: Solution) -> torch.Tensor:
        return solution.feasible & (solution.robustness > 0)


def narrowest_read(psi: ast.Node) -> float:
    """The fewest consecutive samples of a window of ``psi`` that some predicate of it is read at,
    less one: 0 for ``not Obs`` (its first sample only), 3 for ``eventually[0, 3] A``; ``inf``
    without predicates. Windows starting at ``k .. k + h_p`` read that predicate at ``h_p`` more
    samples: the default ``h_p`` closes the gap to the window's ``h_psi``."""
    def step(node: ast.Node, values: list[float]) -> float:
        if isinstance(node, ast.Predicate):
            return 0.0
        if isinstance(node, (ast.Always, ast.Eventually, ast.Historically, ast.Once)):
            iv = node.interval
            width = math.inf if iv is None or iv.hi is None else iv.hi - iv.lo
            return values[-1] + width  # the operand (the interval, when present, comes first)
        if isinstance(node, (ast.Until, ast.Since)):
            iv = node.interval
            hi = math.inf if iv is None or iv.hi is None else iv.hi
            lo = 0 if iv is None else iv.lo
            return min(values[-2] + hi, values[-1] + (hi - lo))  # left, right (after the interval)
        if isinstance(node, (ast.Ref, ast.Not, ast.And, ast.Or, ast.Implies, ast.Iff, ast.Next, ast.Prev)):
            return min(values, default=math.inf)
        return math.inf  # expressions, intervals, constants: no predicate of their own

    return ast.fold(psi, step)


def auto_h_p(psi: ast.Node, k1: int, h_psi: int) -> int:
    """The default MPC prediction horizon for ``always[0, k1] psi``: enough windows that every
    predicate of psi is read at each of the plan's first ``h_psi + 1`` samples (``h_psi`` less the
    narrowest read span, at most ``k1``): 0 for case study 2's ``F[0,3] A and F[0,3] B``, ``h_psi``
    where psi asks something of its first sample only (an avoided region); at least 1 where psi
    looks no step ahead and ``k1 > 0``, so that the plan has a step."""
    gap = h_psi - narrowest_read(psi)
    need = int(max(gap, 0)) if math.isfinite(gap) else 0
    return min(max(need, 1 if h_psi == 0 else 0), k1)


class MpcProblem:
    """Pb. 2.B for ``phi = always[0, k1] psi``: plan ``H = h_p + h_psi`` steps at a time.

    At step ``k`` the plan has ``N_k = min(H, K - k)`` controls (``K = k1 + h_psi``; the last steps
    shorten it, the paper's footnote). The objective is the robustness of ``always[0, h_p] psi`` over
    the windows that start at ``k .. min(k + h_p, k1)``; psi must stay positive on the earlier
    windows that are not complete yet, those starting at ``max(0, k - h_psi + 1) .. min(k - 1, k1)``
    (fewer at the start: the footnote again). The constraints enter the objective as the penalty
    ``mu * sum min(0, psi_s - constraint_margin)`` and decide the choice among starts (a plan that meets them
    beats any that does not). After ``k1`` no window starts any more and the objective is the
    conjunction of the constrained windows' robustness.
    """

    def __init__(self, spec: Spec, dynamics: Dynamics, *, semantics: str = "agm", lam: float = 0.0,
                 h_p: int | None = 0, penalty: float = 10.0, margin: float = 0.0, constraint_margin: float = 1e-3,
                 quadratic: "QuadraticCost | None" = None, normalize: bool = False):
        node = spec.formula
        while isinstance(node, ast.Ref):
            node = node.body
        if isinstance(node, ast.Always) and node.interval.lo == 0 and node.interval.hi is not None:
            self.k1, psi = node.interval.hi, node.operand
        else:  # one window: the whole spec, planned over its horizon and re-planned at every step
            self.k1, psi = 0, spec.formula
            where = spec.span
            place = f"{where.file or spec.filename}:{where.line}:{where.column}" if where else spec.filename
            warnings.warn(f"{place}: spec '{spec.name}' is not of the form 'always[0, k1] psi': MPC plans it as "
                          "'always[0, 0] phi', one window over its whole horizon (as method direct does)",
                          StlWarning, stacklevel=2)
        if h_p is not None and h_p < 0:
            raise synth_error(f"the MPC prediction horizon h_p must be >= 0, got {h_p}")
        self.spec = spec
        self.dynamics = dynamics
        self.psi_spec = replace(spec, name=f"{spec.name}.psi", formula=psi)
        self.psi = _robustness(self.psi_spec, semantics, margin, normalize)
        self.semantics = make_semantics(semantics)
        self.h = horizon(psi)
        #: h_p None: the windows of the next h_psi steps (at most k1) are planned too, so that
        #: whatever psi asks of its first sample (an avoided region, a bound) is seen along the whole
        #: planned path, not only at the current step (docs/synthesis.md)
        self.h_p = h_p if h_p is not None else auto_h_p(psi, self.k1, self.h)
        self.H = self.h_p + self.h
        if self.H == 0:  # the objective would read only the current state, which no control changes
            raise synth_error(f"MPC plans h_p + h_psi steps at a time, and both are 0 here (psi of '{spec.name}' "
                              "looks no step ahead): no plan could change its objective; set [mpc] h_p >= 1")
        self.K = self.k1 + self.h
        self.lam = lam
        self.quadratic = quadratic
        self.penalty = penalty
        self.constraint_margin = constraint_margin
        self.signals = SignalMap(spec, dynamics, self.psi.used)
        self.index = self.signals.state
        self.anchored = AnchoredObjective(self.psi)

    to_spec = DirectProblem.to_spec
    _past = DirectProblem._past

    def steps(self, k: int) -> int:
        return max(1, min(self.H, self.K - k))

    def windows(self, k: int) -> tuple[int, list[int], list[int]]:
        """The first sample read, the objective windows and the constrained windows at step ``k``."""
        first = max(0, k - self.h + 1)
        objective = list(range(k, min(k + self.h_p, self.k1) + 1))
        constrained = list(range(first, min(k - 1, self.k1) + 1))
        return first, objective, constrained

    def evaluator(self, history: torch.Tensor, k: int, starts: int, past_controls: torch.Tensor | None = None):
        first, objective, constrained = self.windows(k)
        past = self._past(history, first, k, past_controls).repeat_interleave(starts, 0)
        q_now = history[:, k].repeat_interleave(starts, 0)
        obj_idx = [s - first for s in objective]
        con_idx = [s - first for s in constrained]
        sem = self.semantics


        def evaluate(u: torch.Tensor):
            states = self.dynamics.rollout(q_now, u)
            trace = torch.cat([past, self.to_spec(states, u)], dim=1)
            if isinstance(self.psi, TightenedRobustness):
                self.psi.future_from = k - first + 1  # q_first .. q_k are known: not tightened
            psi = self.anchored(trace, tuple(range(trace.shape[1] - self.h)))  # psi at windows first, first + 1, ...
            if psi is None:
                psi = self.psi.signal(trace)
            cons = psi[:, con_idx] if con_idx else None
            if obj_idx:
                rho = sem.conj(psi[:, obj_idx].T, 0) if len(obj_idx) > 1 else psi[:, obj_idx[0]]
            else:
                rho = sem.conj(cons.T, 0) if len(con_idx) > 1 else cons[:, 0]
            value = rho - self.lam * _cost(u) if self.lam else rho
            if self.quadratic is not None:
                value = value - self.quadratic(states[:, 1:], u)
            if cons is not None:
                value = value + self.penalty * (cons - self.constraint_margin).clamp(max=0).sum(-1)
                ok = (cons > 0).all(-1)
            else:
                ok = torch.ones_like(rho, dtype=torch.bool)
            return value, rho, ok

        # the optimizer runs its loop on numpy where this objective is covered (fastplan)
        evaluate.numpy_objective = lambda: MpcObjective.build(self, history, k, starts, past_controls)
        return evaluate

    def satisfied(self, solution: Solution) -> torch.Tensor:
        return solution.feasible & (solution.robustness > 0)
