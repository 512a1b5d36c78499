"""The direct problem's optimizer iteration in numpy and numba, for one episode or a few.

``PlanOptimizer.maximize`` (``reference.py``) runs Adam on torch tensors and takes its gradient
from autograd through the rollout and the robustness. For the planner's small problems (one
episode of case study 1: 16 starts of 20 controls) that costs torch's per-operation dispatch and
the autograd engine, not arithmetic: about 2 ms an iteration, 250 iterations an episode. Here the
same iteration runs on numpy arrays: the rollout and its adjoint (compiled by numba for the unicycle,
one matrix product each way for a linear model), the robustness and its gradient by the anchored
kernel (``compile/anchored.py``, its compiled sweeps), and Adam with the same updates, the same
choice of the best iterate and the same early stop as the torch loop.

What it covers (``DirectObjective.build`` returns None otherwise, and the torch loop runs): the
direct problem on the CPU in float64, a model with a fused rollout (``Dynamics.fused``: the
unicycle, linear models), predicates on states only, state bounds or none, no quadratic cost, a
formula and semantics the anchored kernel covers, numba importable and ``STLC_JIT`` not off.

The numbers are the torch loop's up to rounding (the rollout's sines and sums in another order):
the iterates can part after many iterations, as any two implementations of the same ascent do,
into plans of the same quality (``tests/synth/test_fastplan.py``; ``benchmarks/direct.py --torch-loop``
compares success and robustness side by side).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import torch

from ...compile import anchored_jit
from ...compile.anchored import MAX_ANCHORED_WORK, MAX_COMPILED_WORK, AnchoredKernel
from ..dynamics import Dynamics, sinc_and_slope as _sinc_and_slope

__all__ = ["DirectObjective", "MpcObjective", "NumpyRollout", "maximize_numpy", "steer_kernel", "unicycle_kernels"]

_unicycle: tuple[Callable, Callable] | None = None
_loop: tuple[Callable, Callable] | None = None


def unicycle_kernels() -> tuple[Callable, Callable] | None:
    """``(rollout, adjoint)`` of the unicycle compiled by numba, or None without it."""
    global _unicycle
    if _unicycle is None and anchored_jit.jit_enabled():
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        globals()["_sinc_and_slope"] = jit(_sinc_and_slope)  # the adjoint calls it by this name
        _unicycle = (jit(_unicycle_rollout), jit(_unicycle_adjoint))
    return _unicycle


def loop_kernels() -> tuple[Callable, Callable]:
    """``(adam_step, keep_best)`` compiled (``jit_enabled()`` must be true)."""
    global _loop
    if _loop is None:
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        _loop = (jit(_adam_step), jit(_keep_best))
    return _loop


_steer: Callable | None = None


def steer_kernel() -> Callable | None:
    """``_steer_unicycle`` compiled, or None without numba."""
    global _steer
    if _steer is None and anchored_jit.jit_enabled():
        import numba

        _steer = numba.njit(cache=True, nogil=True, error_model="numpy")(_steer_unicycle)
    return _steer


def _steer_unicycle(history, k, steps, h, stage, stage_ids, stage_len, earliest, deadline, cyclic, A, c, R,
                    index, points, masks, weighed, columns, grid, L, out):
    """``TourSteering`` for unicycle rows, one row (an episode's tour) at a time: the history's
    replay through the tour's state machine, then at each step the lattice control (``grid (C, 2)``)
    whose constant application for ``L`` steps comes closest to the current target, then that
    step. ``history (N, k + 1, 3)``; targets are ``P`` conjunctions of ``R`` affine rows ``A (P R,
    ns) . q + c``; ``index`` maps spec signals to states. The same operations in the same order
    as ``_steer_numpy`` (its scores sum the weighed terms in order, its minima take the first)."""
    N = history.shape[0]
    P = points.shape[0]
    C = grid.shape[0]
    length = stage_ids.shape[1]
    ns = index.shape[0]
    future = np.empty((L + 1, 3))
    spec_q = np.empty(ns)
    arrived_at = np.empty(P, dtype=np.bool_)
    q = np.empty(3)
    for i in range(N):
        st = stage[i]
        for t in range(k + steps):
            if t < k:
                q[0], q[1], q[2] = history[i, t, 0], history[i, t, 1], history[i, t, 2]
            elif t == k:
                q[0], q[1], q[2] = history[i, k, 0], history[i, k, 1], history[i, k, 2]
            # inside(q): every target's rows positive
            for j in range(ns):
                spec_q[j] = q[index[j]] if index[j] >= 0 else 0.0
            for p in range(P):
                lowest = np.inf
                for r in range(R):
                    row = p * R + r
                    acc = 0.0
                    for j in range(ns):
                        acc += spec_q[j] * A[row, j]
                    acc += c[row]
                    if acc < lowest or acc != acc:
                        lowest = acc
                arrived_at[p] = lowest > 0
            # advance
            s = min(st, length - 1)
            move = (arrived_at[stage_ids[i, s]] and t >= earliest[i, s]) or t >= deadline[i, s]
            nxt = st + (1 if move else 0)
            st = nxt % stage_len[i] if cyclic[i] else min(nxt, stage_len[i] - 1)
            if t < k:
                continue
            current = stage_ids[i, min(st, length - 1)]
            best, best_score = 0, np.inf
            for cc in range(C):
                v, omega = h * grid[cc, 0], h * grid[cc, 1]
                half = 0.5 * omega
                sc = 1.0 if half == 0.0 else np.sin(half) / half
                x, y, theta = q[0], q[1], q[2]
                future[0, 0], future[0, 1], future[0, 2] = x, y, theta
                for l in range(L):
                    mid = theta + half
                    x += v * np.cos(mid) * sc
                    y += v * np.sin(mid) * sc
                    theta += omega
                    future[l + 1, 0], future[l + 1, 1], future[l + 1, 2] = x, y, theta
                closest = np.inf
                first_dist = 0.0
                for l in range(L):
                    dist = 0.0
                    for w in range(weighed.shape[0]):
                        d = future[l + 1, columns[w]] - points[current, weighed[w]]
                        term = d * d * masks[current, weighed[w]]
                        dist = term if w == 0 else dist + term
                    if l == 0:
                        first_dist = dist
                    if dist < closest or dist != dist:
                        closest = dist
                score = closest + 1e-3 * first_dist
                if score < best_score:
                    best, best_score = cc, score
            out[i, t - k, 0], out[i, t - k, 1] = grid[best, 0], grid[best, 1]
            v, omega = h * grid[best, 0], h * grid[best, 1]
            half = 0.5 * omega
            sc = 1.0 if half == 0.0 else np.sin(half) / half
            mid = q[2] + half
            q[0] += v * np.cos(mid) * sc
            q[1] += v * np.sin(mid) * sc
            q[2] += omega


def _adam_step(z, tz, du, first, second, mid, half, running, starts, b1, b2, c1, c2, lr, u):
    """One Adam step on ``z`` in place (the gradient of the value in ``z`` is ``du half (1 - tz^2)``,
    ascended; rows of frozen episodes, ``running[row // starts]`` false, take none), then the new
    ``tz = tanh(z)`` and ``u = mid + half tz``; ``c1 = 1 - b1^t``, ``c2 = 1 - b2^t``. Elementwise the
    same operations as the numpy (and torch) loop."""
    N, H, m = z.shape
    for i in range(N):
        live = running[i // starts]
        for t in range(H):
            for j in range(m):
                g = -(du[i, t, j] * (half[j] * (1.0 - tz[i, t, j] * tz[i, t, j])))
                if not live:
                    g = g * 0.0
                f = b1 * first[i, t, j] + (1 - b1) * g
                s = b2 * second[i, t, j] + (1 - b2) * g * g
                first[i, t, j] = f
                second[i, t, j] = s
                z[i, t, j] = z[i, t, j] - lr * ((f / c1) / (np.sqrt(s / c2) + 1e-12))
                tz[i, t, j] = np.tanh(z[i, t, j])
                u[i, t, j] = mid[j] + half[j] * tz[i, t, j]


def _keep_best(score, rob, ok, u, running, starts, patience, best_score, best_rob, best_ok, best_u):
    """Rows whose ``score`` beats their best (and whose episode runs, where ``patience``) take it."""
    N, H, m = u.shape
    for i in range(N):
        if score[i] > best_score[i] and (patience == 0 or running[i // starts]):
            best_score[i] = score[i]
            best_rob[i] = rob[i]
            best_ok[i] = ok[i]
            for t in range(H):
                for j in range(m):
                    best_u[i, t, j] = u[i, t, j]


def _unicycle_rollout(q0, u, h, states):
    """``states (N, H + 1, 3)`` from ``q0 (N, 3)`` under ``u (N, H, 2)`` (``(v, omega)`` scaled by
    the time step ``h``): the exact step of constant ``(v, omega)``, as ``dynamics._unicycle_rollout``:
    ``dx = v cos(theta + omega/2) sinc(omega/2)``, theta the sum of the omegas."""
    N, H = u.shape[0], u.shape[1]
    for i in range(N):
        x, y, theta = q0[i, 0], q0[i, 1], q0[i, 2]
        states[i, 0, 0], states[i, 0, 1], states[i, 0, 2] = x, y, theta
        for t in range(H):
            v, omega = h * u[i, t, 0], h * u[i, t, 1]
            half = 0.5 * omega
            s = 1.0 if half == 0.0 else math.sin(half) / half
            mid = theta + half
            x += v * math.cos(mid) * s
            y += v * math.sin(mid) * s
            theta += omega
            states[i, t + 1, 0], states[i, t + 1, 1], states[i, t + 1, 2] = x, y, theta


def _unicycle_adjoint(u, states, g, h, du):
    """``du (N, H, 2)``: the gradient with respect to the controls of ``sum(g * states)`` for
    ``g (N, H + 1, 3)`` (the row of ``q0`` is not read). A position's increment at step j moves
    every later position; omega_j turns every later heading (``theta_{t}``, t > j) and the
    increments after it (through ``mid``), and its own increment by half (``mid``) and through
    ``sinc``."""
    N, H = u.shape[0], u.shape[1]
    for i in range(N):
        gx = 0.0  # sum over t > j of g[x_t], built from the end
        gy = 0.0
        gth = 0.0  # sum over t > j of g[theta_t]
        later = 0.0  # sum over j' > j of d/dmid_j'
        for j in range(H - 1, -1, -1):
            gx += g[i, j + 1, 0]
            gy += g[i, j + 1, 1]
            gth += g[i, j + 1, 2]
            v, omega = h * u[i, j, 0], h * u[i, j, 1]
            half = 0.5 * omega
            s, ds = _sinc_and_slope(half)
            mid = states[i, j, 2] + half
            c, sn = math.cos(mid), math.sin(mid)
            along = gx * c + gy * sn  # d/d(v s) of this step's increments
            dmid = v * s * (gy * c - gx * sn)
            du[i, j, 0] = h * along * s
            du[i, j, 1] = h * (later + 0.5 * dmid + 0.5 * v * along * ds + gth)
            later += dmid


class NumpyRollout:
    """A model's rollout on numpy arrays, and its gradient: compiled for the unicycle, one matrix
    product each way for a linear model (``Dynamics.fused``)."""

    def __init__(self, dynamics: Dynamics):
        if dynamics.fused not in ("unicycle", "linear") or (dynamics.fused == "unicycle" and unicycle_kernels() is None):
            raise ValueError(f"no numpy rollout for the {dynamics.name} dynamics")
        self.dynamics = dynamics
        self.h = float(dynamics.dt) if dynamics.fused == "unicycle" else 1.0
        self._linear: dict[int, np.ndarray] = {}

    @staticmethod
    def of(dynamics: Dynamics) -> "NumpyRollout | None":
        """The model's numpy rollout (one per model), or None where it has none."""
        if dynamics.fused not in ("unicycle", "linear") or not anchored_jit.jit_enabled():
            return None
        cached = _rollouts.get(id(dynamics))
        if cached is None or cached[0] is not dynamics:
            cached = _rollouts[id(dynamics)] = (dynamics, NumpyRollout(dynamics))
        return cached[1]

    def _matrix(self, H: int) -> np.ndarray:
        """``[q0, u_0 .. u_{H-1}] -> [q_0 .. q_H]`` as one ``(n + H m, (H + 1) n)`` matrix (as the
        torch rollout's)."""
        if H not in self._linear:
            A, B = self.dynamics.matrices
            n, m = B.shape
            powers = [np.eye(n)]
            for _ in range(H):
                powers.append(A @ powers[-1])
            forced = np.zeros((H + 1, n, H, m))
            for t in range(1, H + 1):
                for j in range(t):
                    forced[t, :, j, :] = powers[t - 1 - j] @ B
            both = np.concatenate([np.stack(powers), forced.reshape(H + 1, n, H * m)], axis=2)
            self._linear[H] = np.ascontiguousarray(both.reshape((H + 1) * n, n + H * m).T)
        return self._linear[H]

    def __call__(self, q0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States ``(N, H + 1, n)`` from ``q0 (N, n)`` under ``u (N, H, m)``."""
        N, H = u.shape[0], u.shape[1]
        if self.dynamics.fused == "unicycle":
            states = np.empty((N, H + 1, 3))
            unicycle_kernels()[0](np.ascontiguousarray(q0), np.ascontiguousarray(u), self.h, states)
            return states
        stacked = np.concatenate([q0, u.reshape(N, -1)], axis=1)
        return (stacked @ self._matrix(H)).reshape(N, H + 1, self.dynamics.n)

    def gradient(self, u: np.ndarray, states: np.ndarray, g_states: np.ndarray) -> np.ndarray:
        """``d sum(g_states * states) / d u``, ``(N, H, m)``."""
        N, H, m = u.shape
        if self.dynamics.fused == "unicycle":
            du = np.empty_like(u)
            unicycle_kernels()[1](u, states, g_states, self.h, du)
            return du
        full = g_states.reshape(N, -1) @ self._matrix(H).T
        return full[:, self.dynamics.n:].reshape(N, H, m)


_rollouts: dict[int, tuple[Dynamics, NumpyRollout]] = {}


def _covered(problem, robustness, history: torch.Tensor) -> bool:
    """Whether the numpy loop covers ``problem`` (a direct or MPC problem) at ``history``: a model
    with a numpy rollout, no quadratic cost, no predicates on inputs, CPU float64, the anchored
    kernel on (and the numpy loop not turned off for a comparison)."""
    anchored = problem.anchored
    return (problem.quadratic is None and not problem.signals.reads_controls
            and history.device.type == "cpu" and history.dtype == torch.float64
            and robustness.dtype == torch.float64 and anchored.enabled and anchored.fused
            and NumpyRollout.of(problem.dynamics) is not None)


def _kernel(anchored, length: int, anchors: tuple[int, ...], rows: int) -> AnchoredKernel | None:
    """The anchored kernel for ``rows`` traces of ``length`` samples at ``anchors``, on its compiled
    sweeps unless ``anchored.numpy_levels``; None where there is none or the batch is above its limit."""
    kernel = anchored.kernel(length, anchors)
    if kernel is None:
        return None
    kernel.compiled = not anchored.numpy_levels
    return None if rows * kernel.edges > (MAX_COMPILED_WORK if kernel.compiled else MAX_ANCHORED_WORK) else kernel


class DirectObjective:
    """``DirectProblem``'s objective at step ``k`` for ``starts`` plans per episode, on numpy
    arrays: ``value_and_gradient(u (N, H, m)) -> (value, robustness, feasible, gradient)`` and
    ``value(u) -> (value, robustness, feasible)``."""

    def __init__(self, kernel: AnchoredKernel, offset: np.ndarray | None, past: np.ndarray, q_now: np.ndarray,
                 state_of_signal: np.ndarray, dynamics: Dynamics, lam: float, bounds: np.ndarray | None = None,
                 penalty: float = 10.0):
        self.kernel, self.offset = kernel, offset
        self.k = past.shape[1]
        self.past, self.q_now = past, q_now
        self.state_of_signal = state_of_signal
        self.identity = bool((state_of_signal == np.arange(len(state_of_signal))).all()) and \
            len(state_of_signal) == dynamics.n
        self.dynamics = dynamics
        self.rollout = NumpyRollout.of(dynamics)
        self.lam = lam
        #: ``(n, 2)`` bounds on the planned states (or None): outside them a plan is infeasible and
        #: pays ``penalty`` per unit of excess, as ``DirectProblem``'s
        self.bounds, self.penalty = bounds, penalty
        self._ones = np.ones((q_now.shape[0], len(kernel.anchors)))

    @staticmethod
    def build(problem, history: torch.Tensor, k: int, starts: int, past_controls: torch.Tensor | None
              ) -> "DirectObjective | None":
        """The objective of ``problem.evaluator(history, k, starts)`` on numpy, or None where it is
        not covered (see the module docstring)."""
        if not _covered(problem, problem.robustness, history):
            return None
        kernel = _kernel(problem.anchored, problem.K + 1, (0,), history.shape[0] * starts)
        if kernel is None:
            return None
        anchored, dyn = problem.anchored, problem.dynamics
        robustness = problem.robustness
        if hasattr(robustness, "future_from"):
            robustness.future_from = k + 1  # q_0 .. q_k are known: not tightened
        past = problem._past(history, 0, k, past_controls).repeat_interleave(starts, 0).numpy()
        q_now = history[:, k].repeat_interleave(starts, 0).numpy()
        state_of_signal = problem.signals.state.numpy()
        bounds = None if problem.state_bounds is None else problem.state_bounds.numpy()
        return DirectObjective(kernel, anchored._offset(kernel), np.ascontiguousarray(past),
                               np.ascontiguousarray(q_now), state_of_signal, dyn, float(problem.lam), bounds,
                               float(problem.penalty))

    # -- the objective
    def _trace(self, states: np.ndarray) -> np.ndarray:
        N = states.shape[0]
        if self.identity and self.k == 0:
            return states
        trace = np.empty((N, self.k + states.shape[1], len(self.state_of_signal)))
        trace[:, : self.k] = self.past
        if self.identity:
            trace[:, self.k:] = states
        else:
            for i, s in enumerate(self.state_of_signal):
                trace[:, self.k:, i] = states[:, :, s] if s >= 0 else 0.0
        return trace

    def _state_gradient(self, g_trace: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The gradient with respect to the planned states of one with respect to the trace."""
        if self.identity:
            return np.ascontiguousarray(g_trace[:, self.k:])
        g_states = np.zeros_like(states)
        for i, s in enumerate(self.state_of_signal):
            if s >= 0:
                g_states[:, :, s] += g_trace[:, self.k:, i]
        return g_states

    def _constrained(self, value: np.ndarray, states: np.ndarray, grad: np.ndarray | None):
        """The state bounds' penalty on ``value`` (and its gradient with respect to the states,
        added into ``grad``, where given), and feasibility: as ``DirectProblem``'s evaluate, with
        torch's ``clamp(min=0)`` gradient (1 from the bound on, 0 below it)."""
        if self.bounds is None:
            return value, np.ones(value.shape[0], dtype=bool)
        planned = states[:, 1:]
        low, high = self.bounds[:, 0], self.bounds[:, 1]
        below, above = low - planned, planned - high
        excess = (np.maximum(below, 0.0) + np.maximum(above, 0.0)).sum(axis=(1, 2))
        if grad is not None:
            grad[:, 1:] += self.penalty * ((below >= 0).astype(float) - (above >= 0).astype(float))
        return value - self.penalty * excess, excess <= 1e-9

    def value(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(value, robustness, feasible)`` of plans ``u (N, H, m)``."""
        states = self.rollout(self.q_now, u)
        rob, _ = self.kernel.forward(self._trace(states), self.offset)
        rob = rob[:, 0]
        value = rob - self.lam * (0.5 * (u * u).sum(axis=(1, 2))) if self.lam else rob
        value, ok = self._constrained(value, states, None)
        return value, rob, ok

    def value_and_gradient(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(value, robustness, feasible, d value / d u)`` of plans ``u (N, H, m)``."""
        states = self.rollout(self.q_now, u)
        values, tape = self.kernel.forward(self._trace(states), self.offset)
        g_states = self._state_gradient(self.kernel.backward(tape, self._ones), states)
        rob = values[:, 0]
        value = rob - self.lam * (0.5 * (u * u).sum(axis=(1, 2))) if self.lam else rob
        value, ok = self._constrained(value, states, g_states)
        grad = self.rollout.gradient(u, states, g_states)
        if self.lam:
            grad -= self.lam * u
        return value, rob, ok, grad


class MpcObjective(DirectObjective):
    """``MpcProblem``'s objective at step ``k`` on numpy arrays (the same interface): psi at every
    window start of the trace by the anchored kernel, the objective windows' conjunction (by the
    kernel's own compiled gate sweep, the same formulas), the constrained windows' penalty
    ``mu * sum min(0, psi_s - margin)`` (torch's ``clamp(max=0)`` gradient: 1 up to the bound) and
    their feasibility, ``psi_s > 0``."""

    def __init__(self, kernel: AnchoredKernel, offset: np.ndarray | None, past: np.ndarray, q_now: np.ndarray,
                 state_of_signal: np.ndarray, dynamics: Dynamics, lam: float, objective: list[int],
                 constrained: list[int], penalty: float, constraint_margin: float):
        super().__init__(kernel, offset, past, q_now, state_of_signal, dynamics, lam)
        self.objective_windows = objective if objective else constrained
        self.constrained = constrained
        self.penalty, self.constraint_margin = penalty, constraint_margin
        n = len(self.objective_windows)
        # one gate over the objective windows' values: slots 0 .. n-1, then top, bottom, the gate
        self._gate = (np.arange(n, dtype=np.int64), np.ones(n), np.zeros(1, dtype=np.int64),
                      np.array([n], dtype=np.int64), n + 2, np.array([0, 1], dtype=np.int64))

    @staticmethod
    def build(problem, history: torch.Tensor, k: int, starts: int, past_controls: torch.Tensor | None
              ) -> "MpcObjective | None":
        if not _covered(problem, problem.psi, history) or problem.h == 0:
            return None  # h_psi = 0: the windows' first sample is k + 1, past the trace this builds (torch's path)
        first, objective, constrained = problem.windows(k)
        length = (k - first) + problem.steps(k) + 1
        kernel = _kernel(problem.anchored, length, tuple(range(length - problem.h)), history.shape[0] * starts)
        if kernel is None:
            return None
        anchored, dyn = problem.anchored, problem.dynamics
        if hasattr(problem.psi, "future_from"):
            problem.psi.future_from = k - first + 1  # q_first .. q_k are known: not tightened
        past = problem._past(history, first, k, past_controls).repeat_interleave(starts, 0).numpy()
        q_now = history[:, k].repeat_interleave(starts, 0).numpy()
        return MpcObjective(kernel, anchored._offset(kernel), np.ascontiguousarray(past),
                            np.ascontiguousarray(q_now), problem.signals.state.numpy(), dyn, float(problem.lam),
                            [s - first for s in objective], [s - first for s in constrained],
                            float(problem.penalty), float(problem.constraint_margin))

    def _conjunction(self, psi: np.ndarray, gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The conjunction of the objective windows' psi ``(N,)`` and its gradient ``(N, windows)``."""
        columns = psi[:, self.objective_windows]
        n = columns.shape[1]
        if n == 1:
            return columns[:, 0].copy(), np.ones_like(columns) if gradient else None
        children, signs, starts, counts, first, bounds = self._gate
        values = np.empty((psi.shape[0], n + 3))
        values[:, :n] = columns
        values[:, n] = self.kernel.semantics.top
        values[:, n + 1] = self.kernel.semantics.bottom
        saved = np.empty((psi.shape[0], 1))
        anchored_jit.gates_forward(values, saved, children, signs, starts, counts, first, self.kernel._mode)
        if not gradient:
            return values[:, n + 2].copy(), None
        grad = np.zeros_like(values)
        grad[:, n + 2] = 1.0
        anchored_jit.gates_backward(grad, values, saved, children, signs, starts, counts, first, bounds,
                                    self.kernel._mode)
        return values[:, n + 2].copy(), grad[:, :n]

    def _score(self, u: np.ndarray, gradient: bool):
        states = self.rollout(self.q_now, u)
        psi, tape = self.kernel.forward(self._trace(states), self.offset)
        rob, g_rob = self._conjunction(psi, gradient)
        value = rob - self.lam * (0.5 * (u * u).sum(axis=(1, 2))) if self.lam else rob
        ok = np.ones(rob.shape[0], dtype=bool)
        g_psi = None
        if gradient:
            g_psi = np.zeros_like(psi)
            g_psi[:, self.objective_windows] += g_rob
        if self.constrained:
            shortfall = psi[:, self.constrained] - self.constraint_margin
            value = value + self.penalty * np.minimum(shortfall, 0.0).sum(-1)
            ok = (psi[:, self.constrained] > 0).all(-1)
            if gradient:
                g_psi[:, self.constrained] += self.penalty * (shortfall <= 0).astype(float)
        if not gradient:
            return value, rob, ok, None
        g_states = self._state_gradient(self.kernel.backward(tape, g_psi), states)
        grad = self.rollout.gradient(u, states, g_states)
        if self.lam:
            grad -= self.lam * u
        return value, rob, ok, grad

    def value(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        value, rob, ok, _ = self._score(u, False)
        return value, rob, ok

    def value_and_gradient(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self._score(u, True)


def maximize_numpy(objective: DirectObjective, guesses: np.ndarray, iterations: int, low: np.ndarray,
                   high: np.ndarray, lr: float, betas: tuple[float, float], edge: float, patience: int,
                   tolerance: float, deadline: float = math.inf
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """``PlanOptimizer.maximize`` on numpy: Adam on ``u = mid + half tanh z`` from ``guesses (E, S,
    H, m)``; returns each episode's best plan ``(E, H, m)``, its value, feasibility and robustness.
    The same updates, the same best iterates (a feasible start beats an infeasible one, then the
    larger value) and the same early stop as the torch loop; the step and the bookkeeping compiled.
    The last item says whether ``deadline`` (``time.perf_counter``) stopped it."""
    adam_step, keep_best = loop_kernels()
    E, S, H, m = guesses.shape
    N = E * S
    mid, half = (high + low) / 2, (high - low) / 2
    z = np.arctanh(np.clip((guesses - mid) / half, -edge, edge)).reshape(N, H, m)
    tz = np.tanh(z)
    u = mid + half * tz
    first, second = np.zeros_like(z), np.zeros_like(z)
    b1, b2 = betas
    best_u = np.zeros_like(z)
    best_score = np.full(N, -np.inf)
    best_rob = best_score.copy()
    best_ok = np.zeros(N, dtype=bool)
    running = np.ones(E, dtype=bool)
    history: list[np.ndarray] = []
    cut = False
    for it in range(iterations + 1):
        if it < iterations:
            value, rob, ok, du = objective.value_and_gradient(u)
        else:
            value, rob, ok = objective.value(u)
        score = value - 1e3 * (~ok).astype(value.dtype)
        keep_best(score, rob, ok, u, running, S, patience, best_score, best_rob, best_ok, best_u)
        per_episode = best_score.reshape(E, S)
        top = per_episode.max(axis=1)
        history.append(top)
        if patience and len(history) > patience:
            rows = np.arange(E) * S + per_episode.argmax(axis=1)
            settled = (top - history[-1 - patience] < tolerance) & best_ok[rows] & (best_rob[rows] > 0)
            running = running & ~settled
        if it == iterations or not running.any():
            break
        if time.perf_counter() > deadline:
            cut = True
            break
        t = it + 1
        adam_step(z, tz, du, first, second, mid, half, running, S, b1, b2, 1 - b1**t, 1 - b2**t, lr, u)
    pick = best_score.reshape(E, S).argmax(axis=1)
    rows = np.arange(E) * S + pick
    value, rob, ok = objective.value(best_u)  # the chosen plans' parts, evaluated once more
    return best_u[rows], value[rows], ok[rows], rob[rows], cut
