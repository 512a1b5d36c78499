"""The discrete-time CBF safety filter (the seed paper's Pb. 3), batched over instances.

For a state ``q``, a reference control ``u_ref`` and barriers ``b_i`` (safe where ``b_i > 0``), find

    min_u (u - u_ref)^T diag(w) (u - u_ref)
    s.t.  c_i(u) = b_i(f(q, u)) + (alpha_i - 1) b_i(q) >= 0   for every barrier i,  u in the control box.

The constraint is affine in ``u`` only for linear barriers of linear systems; for circles, discs and
the unicycle it is not. The filter solves it by sequential quadratic programming: linearise ``c``
at the current iterate (exact Jacobian by autograd), solve the QP with the box exactly
(``solve_box_qp``: every active set of at most m constraints is enumerated in one batched tensor
program, which is exact for a strictly convex QP and fast for the few controls of a robot), repeat
until the step vanishes. Because the constraint is not convex in general (a faster pass may clear
an obstacle that a slower one hits), SQP runs from several starts at once: the clipped reference,
and the cheapest distinct safe points of a lattice over the control box (from a safe start, steps
are cut back so the iterates stay safe and never get costlier). The cheapest truly safe candidate
wins; when no candidate is safe (no safe control was found), the least-violating lattice point is
applied and the instance is flagged infeasible. A control that is not verified safe is never
reported safe.

Every instance on the CPU in float64 (``CbfFilter.one``; a batch runs it per instance, so that an
instance's answer does not depend on its batch) takes a fast path first: SQP from the clipped
reference on Python floats, with the model's exact Jacobian (``Dynamics.float_step``), the
barriers' exact gradients (``BarrierSet.floats``) and each QP in closed form (``solve_qp_2d``),
then a second start from a coarse lattice where that is cheaper; its answer is used when it is
verified safe on the true constraint, and the multi-start SQP above runs only when it is not. The
fast path costs 0.01 ms on a safe step and a few tenths of a millisecond when it acts, where torch's
per-call overhead makes the batched program cost milliseconds for one robot; compiled by numba
(``cbf_jit``) for circles and a compiled model step, the same answers in about 0.02 ms.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ...compile.expression import Expression
from .cbf_jit import compiled_one, model_arguments
from ..dynamics import Dynamics

__all__ = ["CbfFilter", "CbfResult", "OneResult", "BarrierSet", "FloatBarriers", "solve_box_qp", "solve_qp_2d",
           "circle_barriers", "BarrierFn"]

#: ``barrier(q, rows)`` maps states ``(R, G, n)`` of the instances ``rows`` (indices into the batch;
#: ``None``: all of them, in order) to barrier values ``(R, G, L)``: each instance may have its own
#: obstacles.
BarrierFn = Callable[[torch.Tensor, "torch.Tensor | None"], torch.Tensor]


@dataclass(frozen=True)
class CbfResult:
    """The filter's answer for a batch: all tensors have the batch as first dimension."""

    control: torch.Tensor  # (B, m): the control to apply
    changed: torch.Tensor  # (B,) bool: the control differs from the (box-clipped) reference
    feasible: torch.Tensor  # (B,) bool: every CBF constraint holds at ``control`` (verified)
    barrier: torch.Tensor  # (B, L): b_i(q) at the current state
    constraint: torch.Tensor  # (B, L): c_i(control), >= 0 where feasible
    iterations: torch.Tensor  # (B,) int: SQP iterations used (0: the reference was safe)
    fallback: torch.Tensor  # (B,) bool: the lattice fallback decided the control


@dataclass(frozen=True)
class OneResult:
    """The filter's answer for one robot, on floats (``CbfFilter.one``)."""

    control: list[float]
    changed: bool
    feasible: bool
    barrier: list[float]
    constraint: list[float]
    iterations: int
    fallback: bool


class BarrierSet:
    """The barriers of a batch of instances: circles of each instance's own (``centers (B, L, 2)``,
    ``radii (B, L)``), then expressions of the state shared by all, each less ``margin``.

    Called as a ``BarrierFn`` (torch, batched). ``floats(row)`` gives instance ``row``'s barriers on
    Python floats with their gradients, for the filter's one-robot fast path.
    """

    def __init__(self, centers: torch.Tensor | None = None, radii: torch.Tensor | None = None, *,
                 position: tuple[int, int] = (0, 1), inside: bool = False,
                 expressions: Sequence[Expression] = (), margin: float = 0.0):
        self.centers, self.radii = centers, radii
        self.position, self.sign = position, -1.0 if inside else 1.0
        self.expressions = tuple(expressions)
        self.margin = float(margin)
        self._floats: dict[int, FloatBarriers] = {}

    def __call__(self, q: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        parts = []
        if self.centers is not None and self.centers.shape[1]:
            ix, iy = self.position
            c, r = self.centers.to(q), self.radii.to(q)
            if rows is not None:
                c, r = c[rows], r[rows]
            dx = q[..., ix, None] - c[:, None, :, 0]
            dy = q[..., iy, None] - c[:, None, :, 1]
            parts.append(self.sign * (dx * dx + dy * dy - r[:, None, :] ** 2))
        parts.extend(e(q).unsqueeze(-1) for e in self.expressions)
        if not parts:
            return q.new_zeros((*q.shape[:-1], 0))
        values = torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]
        return values - self.margin if self.margin else values

    def floats(self, row: int) -> "FloatBarriers":
        """Instance ``row``'s barriers on floats (made once per instance)."""
        if row not in self._floats:
            circles = []
            if self.centers is not None:
                circles = [(float(c[0]), float(c[1]), float(r) * float(r))
                           for c, r in zip(self.centers[row].tolist(), self.radii[row].tolist())]
            self._floats[row] = FloatBarriers(circles, self.sign, self.position,
                                              [e.float_gradient() for e in self.expressions], self.margin,
                                              self, row)
        return self._floats[row]


class FloatBarriers:
    """One instance's barriers on Python floats: ``values(q)``, ``safe(q, need)`` and
    ``linearised(q, dq/du)`` (values and Jacobians in the control)."""

    def __init__(self, circles: list[tuple[float, float, float]], sign: float, position: tuple[int, int],
                 gradients: list[Callable], margin: float, parent: BarrierSet, row: int):
        self.circles, self.sign, self.position = circles, sign, position
        self.gradients, self.margin = gradients, margin
        self.parent, self.row = parent, row
        self._last_failed: int | None = None  # the barrier ``safe`` found violated last
        self._array: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.circles) + len(self.gradients)

    def array(self) -> np.ndarray:
        """The circles as an ``(L, 3)`` array ``(xo, yo, r^2)`` (made once)."""
        if self._array is None:
            self._array = np.array(self.circles, dtype=float).reshape(len(self.circles), 3)
        return self._array

    def values(self, q: Sequence[float]) -> list[float]:
        ix, iy = self.position
        x, y, sign, margin = q[ix], q[iy], self.sign, self.margin
        out = [sign * ((x - xo) * (x - xo) + (y - yo) * (y - yo) - r2) - margin for xo, yo, r2 in self.circles]
        out.extend(g(q)[0] - margin for g in self.gradients)
        return out

    def safe(self, q: Sequence[float], need: Sequence[float]) -> bool:
        """Whether every barrier value at ``q`` is at least its ``need`` (``values(q) >= need``
        throughout), stopping at the first that is not, and trying first the one that failed last
        time (a filter's candidates tend to fail on the same obstacle)."""
        ix, iy = self.position
        x, y, sign, margin = q[ix], q[iy], self.sign, self.margin
        circles, first = self.circles, self._last_failed
        if first is not None:
            if first < len(circles):
                xo, yo, r2 = circles[first]
                if not sign * ((x - xo) * (x - xo) + (y - yo) * (y - yo) - r2) - margin >= need[first]:
                    return False
            elif not self.gradients[first - len(circles)](q)[0] - margin >= need[first]:
                return False
        for i, (xo, yo, r2) in enumerate(circles):
            if not sign * ((x - xo) * (x - xo) + (y - yo) * (y - yo) - r2) - margin >= need[i]:
                self._last_failed = i
                return False
        for j, g in enumerate(self.gradients):
            if not g(q)[0] - margin >= need[len(circles) + j]:
                self._last_failed = len(circles) + j
                return False
        return True

    def linearised(self, q: Sequence[float], jf: Sequence[Sequence[float]]) -> tuple[list[float], list[list[float]]]:
        """Values ``(L,)`` at ``q`` and their Jacobians in the control, ``L`` rows of ``m``: each
        barrier's state gradient times ``jf = dq/du`` (``n`` rows of ``m``; the identity gives the
        state gradients). A circle's gradient has two entries, so its row is two products per
        control (the same numbers as the full product, whose other terms are exact zeros)."""
        ix, iy = self.position
        x, y, sign, margin = q[ix], q[iy], self.sign, self.margin
        fx, fy = jf[ix], jf[iy]
        columns = range(len(fx))
        values, J = [], []
        for xo, yo, r2 in self.circles:
            dx, dy = x - xo, y - yo
            values.append(sign * (dx * dx + dy * dy - r2) - margin)
            a, b = 2.0 * sign * dx, 2.0 * sign * dy
            J.append([a * fx[j] + b * fy[j] for j in columns])
        for g in self.gradients:
            v, d = g(q)
            values.append(v - margin)
            J.append([sum(gk * jf[k][j] for k, gk in enumerate(d)) for j in columns])
        return values, J

    def torch(self) -> BarrierFn:
        """This instance alone as a batched ``BarrierFn`` (the multi-start fallback)."""
        parent, index = self.parent, torch.tensor([self.row])

        def barrier(q: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
            return parent(q, index if rows is None else index[rows.cpu()].to(rows.device))

        return barrier


def circle_barriers(centers: torch.Tensor, radii: torch.Tensor, position: tuple[int, int] = (0, 1),
                    inside: bool = False) -> BarrierSet:
    """Barriers ``(x - xo)^2 + (y - yo)^2 - r^2`` (outside each circle) for obstacles ``(B, L, 2)``, ``(B, L)``.

    ``inside=True`` gives ``r^2 - (x - xo)^2 - (y - yo)^2`` (stay inside each disc).
    """
    return BarrierSet(centers, radii, position=position, inside=inside)


_SUBSETS: dict[tuple[int, int], list[torch.Tensor]] = {}


def _subsets(n_constraints: int, m: int) -> list[torch.Tensor]:
    key = (n_constraints, m)
    if key not in _SUBSETS:
        _SUBSETS[key] = [torch.tensor(list(itertools.combinations(range(n_constraints), k)), dtype=torch.long)
                         for k in range(1, min(m, n_constraints) + 1)]
    return _SUBSETS[key]


def solve_box_qp(target: torch.Tensor, weights: torch.Tensor, G: torch.Tensor, h: torch.Tensor,
                 tol: float = 1e-9) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact solution of ``min (u - target)^T diag(weights) (u - target) s.t. G u <= h``, batched.

    ``target`` ``(B, m)``, ``weights`` ``(m,)`` positive, ``G`` ``(B, c, m)``, ``h`` ``(B, c)``. The optimum of a
    strictly convex QP is the projection of the target onto the affine set of some linearly
    independent active set of at most m constraints; every such set is enumerated, and the feasible
    candidate of least cost is the optimum. Returns ``(u, feasible)``; where no candidate is
    feasible (an empty polytope) ``u`` is the candidate of least total violation.
    """
    B, c, m = G.shape
    scale = weights.rsqrt().to(G)  # z = sqrt(w) u turns the cost into a Euclidean distance
    Gz = G * scale
    p = target / scale  # target in z coordinates: sqrt(w) * target
    candidates = [p.unsqueeze(1)]  # (B, 1, m): the unconstrained optimum
    for idx in _subsets(c, m):
        idx = idx.to(G.device)
        k = idx.shape[1]
        Gs = Gz[:, idx]  # (B, S, k, m)
        hs = h[:, idx]  # (B, S, k)
        M = Gs @ Gs.transpose(-1, -2)  # (B, S, k, k)
        rhs = (Gs @ p[:, None, :, None]).squeeze(-1) - hs
        gram = torch.diagonal(M, dim1=-2, dim2=-1).prod(-1)
        if k == 1:  # closed forms for one and two active constraints: no batched solver calls
            det = M[..., 0, 0]
            mu = rhs / torch.where(det > 0, det, torch.ones_like(det))[..., None]
        elif k == 2:
            a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
            det = a * d - b * c
            safe = torch.where(det.abs() > 0, det, torch.ones_like(det))
            mu = torch.stack([d * rhs[..., 0] - b * rhs[..., 1], a * rhs[..., 1] - c * rhs[..., 0]], -1) / safe[..., None]
        else:
            sol, info = torch.linalg.solve_ex(M, rhs.unsqueeze(-1))
            mu = sol.squeeze(-1)
            det = torch.where(info == 0, torch.linalg.det(M), torch.zeros_like(gram))
        z = p[:, None] - (Gs.transpose(-1, -2) @ mu.unsqueeze(-1)).squeeze(-1)  # (B, S, m)
        # a (nearly) dependent set gives no point of its own: its optimum is another set's
        singular = det.abs() <= 1e-12 * gram.clamp(min=1e-300)
        z = torch.where(singular.unsqueeze(-1), torch.full_like(z, math.nan), z)
        candidates.append(z)
    z = torch.cat(candidates, dim=1)  # (B, N, m)
    slack = (z @ Gz.transpose(-1, -2)) - h[:, None]  # (B, N, c): <= 0 where feasible
    bound = tol * (1.0 + h.abs())[:, None]
    violation = (slack - bound).clamp(min=0).sum(-1)
    violation = torch.where(torch.isnan(violation), torch.full_like(violation, math.inf), violation)
    feasible = violation == 0
    cost = ((z - p[:, None]) ** 2).sum(-1)
    cost = torch.where(feasible, cost, torch.full_like(cost, math.inf))
    best_cost, best = cost.min(dim=1)
    any_feasible = torch.isfinite(best_cost)
    least_violating = violation.argmin(dim=1)
    pick = torch.where(any_feasible, best, least_violating)
    u = z.gather(1, pick[:, None, None].expand(B, 1, m)).squeeze(1) * scale
    return u, any_feasible


def solve_qp_2d(target: Sequence[float], weights: Sequence[float], G: Sequence[Sequence[float]],
                h: Sequence[float], tol: float = 1e-9, guess: tuple[int, ...] | None = None
                ) -> tuple[list[float], bool, tuple[int, ...]]:
    """``solve_box_qp`` for one instance with one or two controls, on Python floats.

    The same enumeration in closed form: the target, its ``W``-projection onto each constraint's
    line, and (two controls) each intersection of two independent lines; candidates whose KKT
    multipliers are negative cannot be the optimum and are dropped, the rest are tried cheapest
    first and the first feasible one is the optimum. ``guess``, an active set (indices of ``G``'s
    rows, e.g. the last SQP iteration's), is tried first: a feasible candidate with non-negative
    multipliers is a KKT point, the optimum of a strictly convex QP. Returns ``(u, feasible, active
    set)``; with no feasible candidate, the least violating one.
    """
    m = len(target)
    if m == 1:
        G, target, weights = [(g[0], 0.0) for g in G], [target[0], 0.0], [weights[0], 1.0]
    elif m != 2:
        raise ValueError(f"solve_qp_2d takes one or two controls, got {m}")
    t0, t1 = target
    w0, w1 = weights
    i0, i1 = 1.0 / w0, 1.0 / w1
    rows = [(a, b, hj, a * a * i0 + b * b * i1, hj + tol * (1.0 + abs(hj))) for (a, b), hj in zip(G, h)]
    out = (lambda u0, u1: [u0, u1]) if m == 2 else (lambda u0, u1: [u0])  # noqa: E731

    def violation(u0: float, u1: float) -> float:
        total = 0.0
        for a, b, _, _, bound in rows:
            slack = a * u0 + b * u1 - bound
            if slack > 0:
                total += slack
        return total

    def single(i: int) -> tuple[float, float, float] | None:
        """The projection onto row i's line, where its multiplier is not negative: (cost, u)."""
        a, b, hj, nj, _ = rows[i]
        gap = a * t0 + b * t1 - hj
        if nj > 0 and gap >= 0:
            lam = gap / nj
            return gap * lam, t0 - i0 * a * lam, t1 - i1 * b * lam
        return None

    def pair(i: int, j: int) -> tuple[float, float, float] | None:
        """The intersection of rows i and j, where independent and both multipliers are not negative."""
        a, b, hi_, ni, _ = rows[i]
        c, d, hj, nj, _ = rows[j]
        det = a * d - b * c
        if det * det * i0 * i1 <= 1e-12 * ni * nj:  # (nearly) parallel: no point of its own
            return None
        u0, u1 = (hi_ * d - hj * b) / det, (a * hj - c * hi_) / det
        r0, r1 = w0 * (t0 - u0), w1 * (t1 - u1)  # W (t - u) = mu_i g_i + mu_j g_j, mu >= 0
        if (r0 * d - c * r1) / det >= 0 and (a * r1 - b * r0) / det >= 0:
            return w0 * (u0 - t0) ** 2 + w1 * (u1 - t1) ** 2, u0, u1
        return None

    least, least_violation = (t0, t1), violation(t0, t1)
    if least_violation == 0.0:
        return list(target)[:m], True, ()
    if guess:
        found = single(guess[0]) if len(guess) == 1 else pair(*guess) if m == 2 and len(guess) == 2 else None
        if found is not None and violation(found[1], found[2]) == 0.0:
            return out(found[1], found[2]), True, guess
    # one active constraint: the projection onto its line; its cost bounds every point of the line
    bounds = []
    for a, b, hj, nj, _ in rows:
        gap = a * t0 + b * t1 - hj
        bounds.append(gap * gap / nj if nj > 0 else math.inf)
    best, best_cost, best_set = None, math.inf, ()
    for i in sorted(range(len(rows)), key=bounds.__getitem__):
        found = single(i)
        if found is None:
            continue
        v = violation(found[1], found[2])
        if v == 0.0:
            best, best_cost, best_set = found[1:], found[0], (i,)
            break
        if v < least_violation:
            least, least_violation = found[1:], v
    if m == 2:  # two active constraints: a point no cheaper than either line's bound
        pairs = []
        for i in range(len(rows)):
            if bounds[i] < best_cost:
                for j in range(i + 1, len(rows)):
                    if bounds[j] < best_cost:
                        found = pair(i, j)
                        if found is not None and found[0] < best_cost:
                            pairs.append((found, (i, j)))
        for found, ij in sorted(pairs):
            v = violation(found[1], found[2])
            if v == 0.0:
                best, best_cost, best_set = found[1:], found[0], ij
                break
            if v < least_violation:
                least, least_violation = found[1:], v
    if best is not None:
        return out(*best), True, best_set
    return out(*least), False, ()


class CbfFilter:
    """Makes reference controls safe for ``dynamics`` under barriers with rates ``alpha``.

    ``weights`` are the cost's diagonal (case study 1: ``(1, 0.03)``). ``alpha`` is one number or
    one per barrier. ``lattice`` is the number of points per control of the fallback lattice.
    ``fast=False`` makes every batch take the batched multi-start SQP (as on CUDA). ``step_tol`` and
    ``fast_tol`` end the multi-start's and the fast path's SQP when a step moves the control less than
    that (relative): the answer is verified on the true constraint either way, so the fast path's
    looser default only leaves the control within about 1e-8 of the local optimum.
    """

    def __init__(self, dynamics: Dynamics, *, alpha: float | Sequence[float], weights: Sequence[float] | None = None,
                 max_iterations: int = 12, step_tol: float = 1e-10, lattice: int | None = None, fast: bool = True,
                 fast_tol: float = 1e-8):
        self.dynamics = dynamics
        self.fast, self.fast_tol = fast, fast_tol
        self.alpha = alpha
        self.weights = tuple(float(w) for w in (weights or [1.0] * dynamics.m))
        if len(self.weights) != dynamics.m or min(self.weights) <= 0:
            raise ValueError(f"the CBF cost needs {dynamics.m} positive weights, got {list(self.weights)}")
        alphas = [alpha] if isinstance(alpha, (int, float)) else list(alpha)
        if not all(0.0 <= a <= 1.0 for a in alphas):
            raise ValueError(f"alpha must lie in [0, 1], got {alphas}")
        self.max_iterations = max_iterations
        self.step_tol = step_tol
        self.lattice = lattice or max(3, int(round(4096 ** (1.0 / dynamics.m))))
        self.coarse = max(3, int(round(81 ** (1.0 / dynamics.m))))  # the fast path's lattice: 9 x 9 for two controls
        self._coarse_axes = [[a + (b - a) * i / (self.coarse - 1) for i in range(self.coarse)]
                             for a, b in zip(dynamics.u_low, dynamics.u_high)]
        self._fractions = [0.5 ** i for i in range(11)]
        self._constants: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        #: the fast path compiled by numba (``cbf_jit``) where it covers the model and the barriers;
        #: False: always the Python floats (comparisons)
        self.compiled = True
        self._model: tuple | None = None
        self._box: tuple = ()
        self._alphas: dict[int, list[float]] = {}

    def _alpha(self, like: torch.Tensor, L: int) -> torch.Tensor | float:
        if isinstance(self.alpha, (int, float)):
            return float(self.alpha)
        return torch.as_tensor(self.alpha, dtype=like.dtype, device=like.device)

    def one(self, q: Sequence[float], u_ref: Sequence[float], barriers: FloatBarriers) -> OneResult:
        """The filter for one robot on floats: the fast path (SQP from the clipped reference with
        exact Jacobians and the closed-form QP), and the multi-start SQP where the fast path's
        control fails the true constraint."""
        dyn = self.dynamics
        step = dyn.float_step
        if step is None or dyn.m > 2:
            raise ValueError(f"the one-robot filter needs a model with a float step and at most two controls "
                             f"({dyn.name})")
        L = len(barriers)
        alphas = self.alphas(L)
        compiled = self._compiled_one(barriers)
        if compiled is not None:  # the same fast path compiled (cbf_jit); the Python path where it finds nothing
            kernel, model = compiled
            control, bq_, c_ = np.empty(2), np.empty(L), np.empty(L)
            found, changed, iterations = kernel(*model, barriers.array(), float(barriers.sign), barriers.position[0],
                                                barriers.position[1], float(barriers.margin), np.array(alphas),
                                                np.array(q, dtype=float), np.array(u_ref, dtype=float),
                                                *self._box, control, bq_, c_)
            if found:
                return OneResult(control.tolist(), bool(changed), True, bq_.tolist(), c_.tolist(), int(iterations),
                                 False)
        bq = barriers.values(q)
        need = [(1.0 - a) * b for a, b in zip(alphas, bq)]
        u_clip = dyn.clip_floats(u_ref)
        after = dyn.next_floats  # the same next state, without the Jacobian
        c = [b - n for b, n in zip(barriers.values(after(q, u_clip)), need)]
        if all(ci >= 0 for ci in c):
            return OneResult(u_clip, False, True, bq, c, 0, False)
        # from the clipped reference (full steps); then, where a point of a coarse lattice over the
        # box is safe and cheaper than that answer (or that answer is unsafe: near an obstacle the
        # linearisation at the reference may have no feasible point), from the cheapest such point,
        # with steps cut back so that the iterates stay safe and get no costlier. The answer is
        # never costlier than a safe point of the lattice.
        cost = lambda v: sum(wi * (a - t) ** 2 for wi, a, t in zip(self.weights, v, u_ref))  # noqa: E731
        safe = lambda v: barriers.safe(after(q, v), need)  # noqa: E731
        u, iterations = self._float_sqp(q, u_clip, u_ref, need, barriers, False)
        best, best_cost = (u, cost(u)) if safe(u) else (None, math.inf)
        for _, point in self._coarse_cheaper(u_ref, best_cost):
            if safe(point):
                u, it = self._float_sqp(q, point, u_ref, need, barriers, True)
                iterations += it
                if cost(u) < best_cost and safe(u):
                    best, best_cost = u, cost(u)
                break
        if best is not None:
            c = [b - n for b, n in zip(barriers.values(step(q, best)[0]), need)]
            changed = max(abs(a - b) for a, b in zip(best, u_clip)) > 1e-12
            return OneResult(best, changed, True, bq, c, iterations, False)
        # the fast path found no verified-safe control: the multi-start SQP on this instance
        like = torch.float64
        res = self._batched(torch.tensor([list(q)], dtype=like), torch.tensor([list(u_ref)], dtype=like),
                            barriers.torch())
        return OneResult(res.control[0].tolist(), bool(res.changed[0]), bool(res.feasible[0]), bq,
                         res.constraint[0].tolist(), iterations + int(res.iterations[0]), bool(res.fallback[0]))

    def alphas(self, count: int) -> list[float]:
        """The class-K factor of each of ``count`` barriers as floats (made once per count)."""
        alphas = self._alphas.get(count)
        if alphas is None:
            alphas = self._alphas[count] = ([float(self.alpha)] * count if isinstance(self.alpha, (int, float))
                                            else [float(a) for a in self.alpha])
        return alphas

    def _compiled_one(self, barriers: "FloatBarriers") -> tuple[Callable, tuple] | None:
        """The compiled fast path and the model's arguments, where it covers these barriers (circles
        only) and this model (a compiled step, two controls); None otherwise."""
        dyn = self.dynamics
        if not self.compiled or barriers.gradients or dyn.m != 2 or dyn.fused not in ("unicycle", "linear"):
            return None
        if self._model is None:
            kernel = compiled_one()
            if kernel is None:
                self.compiled = False
                return None
            self._model = (kernel, model_arguments(dyn))
            self._box = (np.array(dyn.u_low, dtype=float), np.array(dyn.u_high, dtype=float),
                         np.array(self.weights), np.array(self._coarse_axes), np.array(self._fractions),
                         self.max_iterations, float(self.fast_tol))
        return self._model

    def _coarse_cheaper(self, u_ref: Sequence[float], bound: float) -> list[tuple[float, list[float]]]:
        """The points of the fast path's lattice over the box (9 x 9 for two controls) that cost less
        than ``bound``, cheapest first. The cost is a sum over the axes, so each axis is priced once."""
        priced = [[(w * (v - t) ** 2, v) for v in axis] for axis, w, t in zip(self._coarse_axes, self.weights, u_ref)]
        points = [(0.0, [])]
        for axis in priced:
            points = [(c + ca, [*p, v]) for c, p in points for ca, v in axis if c + ca < bound]
        return sorted(points)

    def _float_sqp(self, q, u, u_ref, need, barriers, descent: bool) -> tuple[list[float], int]:
        """SQP on floats from ``u`` (``_sqp`` for one robot): the last iterate and the count."""
        dyn = self.dynamics
        step, m, lo, hi, w = dyn.float_step, dyn.m, dyn.u_low, dyn.u_high, self.weights
        after = dyn.next_floats
        margin = [1e-9 * (1.0 + abs(n)) for n in need]
        box_G = [[1.0 if i == j else 0.0 for j in range(m)] for i in range(m)]
        box_G += [[-v for v in row] for row in box_G]
        box_h = [*hi, *(-v for v in lo)]
        cost = lambda v: sum(wi * (a - t) ** 2 for wi, a, t in zip(w, v, u_ref))  # noqa: E731
        iterations, active = 0, None
        for iterations in range(1, self.max_iterations + 1):
            nxt, jf = step(q, u)
            # c + J (u' - u) >= margin  <=>  -J u' <= c - J u - margin, with J = db/dq' dq'/du
            values, J = barriers.linearised(nxt, jf)
            G = [[-v for v in row] for row in J] + box_G
            h = [v - n - sum(a * b for a, b in zip(row, u)) - mg for v, n, row, mg in zip(values, need, J, margin)]
            u_new, ok, active = solve_qp_2d(u_ref, w, G, h + box_h, guess=active)
            if not ok:
                break
            if descent:  # the first of 1, 1/2, ..., 1/1024 of the step that stays safe and no costlier
                base_cost, accepted = cost(u) + 1e-15, None
                for f in self._fractions:
                    trial = [a + f * (b - a) for a, b in zip(u, u_new)]
                    if cost(trial) <= base_cost and barriers.safe(after(q, trial), need):
                        accepted = trial
                        break
                if accepted is None:
                    break
                u_new = accepted
            moved = max(abs(a - b) for a, b in zip(u_new, u))
            u = u_new
            if moved <= self.fast_tol * (1.0 + max(abs(v) for v in u)):
                break
        return [min(max(v, a), b) for v, a, b in zip(u, lo, hi)], iterations  # the QP meets the box to 1e-9

    def __call__(self, q: torch.Tensor, u_ref: torch.Tensor, barrier: BarrierFn) -> CbfResult:
        """The filter for a batch. On the CPU in float64, with a model that has a float step and at
        most two controls and a ``BarrierSet``, every instance takes ``one`` (so that an instance's
        answer does not depend on the batch it is in); otherwise the batched multi-start SQP."""
        if not self.takes_fast_path(u_ref, barrier):
            return self._batched(q, u_ref, barrier)
        out = [self.one(qi, ui, barrier.floats(i)) for i, (qi, ui) in enumerate(zip(q.tolist(), u_ref.tolist()))]
        floats = lambda key: torch.tensor([getattr(r, key) for r in out], dtype=u_ref.dtype)  # noqa: E731
        flags = lambda key: torch.tensor([getattr(r, key) for r in out], dtype=torch.bool)  # noqa: E731
        return CbfResult(floats("control"), flags("changed"), flags("feasible"),
                         floats("barrier").reshape(len(out), -1), floats("constraint").reshape(len(out), -1),
                         torch.tensor([r.iterations for r in out], dtype=torch.long), flags("fallback"))

    def takes_fast_path(self, u_ref: torch.Tensor, barrier: BarrierFn) -> bool:
        """Whether ``__call__`` runs ``one`` on these inputs (CPU, float64, float model, ``BarrierSet``)."""
        return (self.fast and isinstance(barrier, BarrierSet) and self.dynamics.float_step is not None
                and self.dynamics.m <= 2 and u_ref.dtype == torch.float64 and u_ref.device.type == "cpu")

    def _batched(self, q: torch.Tensor, u_ref: torch.Tensor, barrier: BarrierFn) -> CbfResult:
        dyn = self.dynamics
        B, m = u_ref.shape
        key = (u_ref.dtype, u_ref.device)
        if key not in self._constants:  # made once: the filter runs at every step
            lo, hi = dyn.bounds(u_ref)
            self._constants[key] = (lo, hi, torch.tensor(self.weights, dtype=u_ref.dtype, device=u_ref.device))
        lo, hi, w = self._constants[key]
        u_ref = u_ref.detach()
        with torch.no_grad():
            bq = barrier(q[:, None], None)[:, 0]  # (B, L)
        need = (1.0 - self._alpha(bq, bq.shape[-1])) * bq  # c(u) = b(f(q, u)) - need

        def constraint(rows: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            """c(u) for instances ``rows``, ``u`` ``(R, G, m)`` -> ``(R, G, L)``."""
            qs = q[rows][:, None].expand(-1, u.shape[1], -1)
            return barrier(dyn.step(qs, u), rows) - need[rows][:, None]

        u_clip = torch.minimum(torch.maximum(u_ref, lo), hi)
        with torch.no_grad():  # every instance: no row gathers
            c_clip = (barrier(dyn.step(q, u_clip)[:, None], None) - need[:, None])[:, 0]
        u, c_now = u_clip.clone(), c_clip.clone()
        iterations = torch.zeros(B, dtype=torch.long, device=u.device)
        fallback = torch.zeros(B, dtype=torch.bool, device=u.device)
        rows = (~(c_clip >= 0).all(-1)).nonzero().squeeze(-1)
        if rows.numel():
            # Starts: the clipped reference, and a few cheap, distinct safe points of a lattice over
            # the box (the constraint is not convex in general: they guard against a poor local
            # optimum and against a linearisation that has no feasible point).
            grid_u, grid_safe, least = self._lattice(rows, u_ref[rows], w, lo, hi, constraint)  # (R, k, m)
            R, k = rows.numel(), grid_u.shape[1]
            starts = torch.cat([u_clip[rows], grid_u.transpose(0, 1).reshape(k * R, -1)])
            ends, it = self._sqp(rows.repeat(k + 1), starts, u_ref[rows].repeat(k + 1, 1), w, lo, hi, need,
                                 constraint)
            iters = it.reshape(k + 1, R).sum(0)
            pts = torch.cat([ends.reshape(k + 1, R, -1).transpose(0, 1), grid_u, least[:, None]], dim=1)
            with torch.no_grad():
                c_pts = constraint(rows, pts)  # (R, 2k + 2, L)
            safe = (c_pts >= 0).all(-1)
            cost = ((pts - u_ref[rows][:, None]) ** 2 * w).sum(-1)
            best = torch.where(safe, cost, torch.full_like(cost, math.inf)).argmin(1)
            pick = torch.where(safe.any(1), best, torch.full_like(best, pts.shape[1] - 1))
            r = torch.arange(rows.numel(), device=u.device)
            u[rows], c_now[rows] = pts[r, pick], c_pts[r, pick]
            iterations[rows] = iters
            fallback[rows] = pick > k  # a lattice point, not an SQP limit, was best
        feasible = (c_now >= 0).all(-1)
        changed = (u - u_clip).abs().amax(-1) > 1e-12
        return CbfResult(u, changed, feasible, bq, c_now, iterations, fallback)

    def _sqp(self, rows, u, u_ref, w, lo, hi, need, constraint):
        """SQP iterations from ``u`` for instances ``rows``; returns the last iterate and the count.

        From a truly safe start the iterates stay safe and never get costlier: a step is cut back
        (halved up to 10 times) until both hold, so a poor linearisation cannot throw the iterate
        to a worse local optimum. From an unsafe start (the clipped reference) full steps are taken.
        """
        m = u.shape[-1]
        L = need.shape[-1]
        u = u.clone()
        count = torch.zeros(rows.numel(), dtype=torch.long, device=u.device)
        active = torch.ones(rows.numel(), dtype=torch.bool, device=u.device)
        margin = 1e-9 * (1.0 + need[rows].abs())  # aim a hair inside, so the limit is truly safe
        eye = torch.eye(m, dtype=u.dtype, device=u.device)
        box_G, box_h = torch.cat([eye, -eye]), torch.cat([hi, -lo])  # u <= hi, -u <= -lo
        with torch.no_grad():
            descent = (constraint(rows, u[:, None])[:, 0] >= 0).all(-1)  # safe starts stay safe
        fractions = 0.5 ** torch.arange(0, 11, dtype=u.dtype, device=u.device)  # 1, 1/2, ..., 1/1024

        for _ in range(self.max_iterations):
            idx = active.nonzero().squeeze(-1)
            if idx.numel() == 0:
                break
            # the Jacobian in one backward pass: L copies of each iterate, copy i differentiates c_i
            ua = u[idx][:, None].expand(-1, L, -1).clone().requires_grad_(True)  # (R, L, m)
            with torch.enable_grad():
                c_all = constraint(rows[idx], ua)  # (R, L copies, L constraints)
                (jac,) = torch.autograd.grad(torch.diagonal(c_all, dim1=1, dim2=2).sum(), ua)  # (R, L, m)
            ca = c_all[:, 0].detach()
            # c + J (u' - u) >= margin  <=>  -J u' <= c - J u - margin
            G = torch.cat([-jac, box_G.expand(idx.numel(), -1, -1)], dim=1)
            h = torch.cat([ca - (jac @ u[idx, :, None]).squeeze(-1) - margin[idx],
                           box_h.expand(idx.numel(), -1)], dim=1)
            u_new, ok = solve_box_qp(u_ref[idx], w, G, h)
            cut = descent[idx]
            if bool(cut.any()):
                sel = cut.nonzero().squeeze(-1)
                base, target = u[idx[sel]], u_new[sel]
                trial = base[:, None] + fractions[None, :, None] * (target - base)[:, None]  # (S, F, m)
                with torch.no_grad():
                    safe = (constraint(rows[idx[sel]], trial) >= 0).all(-1)
                cheaper = ((trial - u_ref[idx[sel]][:, None]) ** 2 * w).sum(-1) <= ((base - u_ref[idx[sel]]) ** 2
                                                                                    * w).sum(-1)[:, None] + 1e-15
                good = safe & cheaper
                first_good = torch.where(good.any(1), good.float().argmax(1), torch.full_like(sel, -1))
                accepted = first_good >= 0
                chosen = trial[torch.arange(sel.numel(), device=u.device), first_good.clamp(min=0)]
                u_new[sel] = torch.where(accepted[:, None], chosen, base)
                ok = ok.clone()
                ok[sel] = ok[sel] & accepted
            step = (u_new - u[idx]).abs().amax(-1)
            u[idx] = torch.where(ok[:, None], u_new, u[idx])
            count[idx] += 1
            done = (~ok) | (step <= self.step_tol * (1 + u[idx].abs().amax(-1)))
            active[idx[done]] = False
        return u, count

    def _lattice(self, rows, u_ref, w, lo, hi, constraint, starts: int = 3):
        """Safe lattice points to start SQP from, and the least-violating lattice point.

        The safe set may have several components (passing an obstacle on either side, or fast
        enough to clear it): the ``starts`` cheapest safe points that lie at least four lattice
        spacings apart (greedily), so that each component near the optimum gets a start.
        """
        m = u_ref.shape[-1]
        axes = [torch.linspace(float(lo[i]), float(hi[i]), self.lattice, dtype=u_ref.dtype, device=u_ref.device)
                for i in range(m)]
        grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, m)
        pts = grid.expand(rows.numel(), -1, -1)
        with torch.no_grad():
            worst = constraint(rows, pts).amin(-1)  # (R, G)
        safe = worst >= 0
        cost = ((pts - u_ref[:, None]) ** 2 * w).sum(-1)
        cost = torch.where(safe, cost, torch.full_like(cost, math.inf))
        spacing = (hi - lo) / (self.lattice - 1)
        chosen = []
        for _ in range(starts):
            pick = cost.argmin(1)
            chosen.append(grid[pick])
            near = ((grid[None] - grid[pick][:, None]).abs() / spacing <= 4).all(-1)  # (R, G)
            cost = torch.where(near, torch.full_like(cost, math.inf), cost)
        # least violating: the largest worst-case constraint value; among ties, the cheapest
        top = worst.amax(1, keepdim=True)
        tied = worst >= top - 1e-12 * (1 + top.abs())
        full_cost = ((pts - u_ref[:, None]) ** 2 * w).sum(-1)
        least = torch.where(tied, full_cost, torch.full_like(full_cost, math.inf)).argmin(1)
        return torch.stack(chosen, dim=1), safe.any(1), grid[least]
