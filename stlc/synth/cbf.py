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
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from .dynamics import Dynamics

__all__ = ["CbfFilter", "CbfResult", "solve_box_qp", "circle_barriers", "BarrierFn"]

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


def circle_barriers(centers: torch.Tensor, radii: torch.Tensor, position: tuple[int, int] = (0, 1),
                    inside: bool = False) -> BarrierFn:
    """Barriers ``(x - xo)^2 + (y - yo)^2 - r^2`` (outside each circle) for obstacles ``(B, L, 2)``, ``(B, L)``.

    ``inside=True`` gives ``r^2 - (x - xo)^2 - (y - yo)^2`` (stay inside each disc).
    """
    ix, iy = position
    sign = -1.0 if inside else 1.0

    def barrier(q: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        c, r = centers.to(q), radii.to(q)
        if rows is not None:
            c, r = c[rows], r[rows]
        dx = q[..., ix, None] - c[:, None, :, 0]
        dy = q[..., iy, None] - c[:, None, :, 1]
        return sign * (dx * dx + dy * dy - r[:, None, :] ** 2)

    return barrier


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


class CbfFilter:
    """Makes reference controls safe for ``dynamics`` under barriers with rates ``alpha``.

    ``weights`` are the cost's diagonal (case study 1: ``(1, 0.03)``). ``alpha`` is one number or
    one per barrier. ``lattice`` is the number of points per control of the fallback lattice.
    """

    def __init__(self, dynamics: Dynamics, *, alpha: float | Sequence[float], weights: Sequence[float] | None = None,
                 max_iterations: int = 12, step_tol: float = 1e-10, lattice: int | None = None):
        self.dynamics = dynamics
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
        self._constants: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def _alpha(self, like: torch.Tensor, L: int) -> torch.Tensor | float:
        if isinstance(self.alpha, (int, float)):
            return float(self.alpha)
        return torch.as_tensor(self.alpha, dtype=like.dtype, device=like.device)

    def __call__(self, q: torch.Tensor, u_ref: torch.Tensor, barrier: BarrierFn) -> CbfResult:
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
