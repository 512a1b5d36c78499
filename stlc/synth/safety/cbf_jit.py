"""The CBF filter's one-robot fast path compiled by numba, for circular barriers.

``CbfFilter.one`` (``cbf.py``) runs its fast path on Python floats: SQP from the clipped reference
with the closed-form QP (``solve_qp_2d``), then a second start from the cheapest safe point of a
coarse lattice, with a line search that keeps the iterates safe. When it acts that is a few hundred
Python-level operations per SQP iteration (0.2-0.4 ms a call). Here the same algorithm runs as one
compiled function for barriers that are circles (``FloatBarriers`` without expression barriers)
and models with a compiled step (``Dynamics.fused``: the unicycle, linear models) of two controls:
the same operations in the same order on the same floats (sums from zero as Python's ``sum``,
candidates sorted as Python sorts its tuples, the lattice points priced per axis), so that its
answers are the Python fast path's (``tests/synth/test_cbf.py`` compares them exactly). Where the
fast path finds no verified-safe control the caller runs the Python path, whose multi-start
fallback stays as it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ...compile import anchored_jit
from ..dynamics import sinc_and_slope as _sinc_and_slope

__all__ = ["compiled_one", "model_arguments"]

_one: Callable | None = None


def compiled_one() -> Callable | None:
    """``_one`` compiled, or None without numba (or with ``STLC_JIT=0``)."""
    global _one
    if _one is None and anchored_jit.jit_enabled():
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        g = globals()
        for name in ("_sinc_and_slope", "_step", "_values", "_safe", "_linearised", "_violation", "_single", "_pair", "_before", "_qp",
                     "_cost", "_sqp"):
            g[name] = jit(getattr(g[name], "py_func", g[name]))  # (a helper another module compiled: its function)
        _one = jit(_one_py)
    return _one


# -- the model: kind 0 the unicycle (``h`` scales the controls), 1 linear (A, B)

def model_arguments(dyn) -> tuple | None:
    """``(kind, h, A, B)``: what ``_step`` takes for a model with a compiled step
    (``Dynamics.fused``), or None for any other model."""
    if dyn.fused == "unicycle":
        return 0, float(dyn.dt), np.zeros((0, 0)), np.zeros((0, 0))
    if dyn.fused == "linear":
        A, B = dyn.matrices
        return 1, 1.0, np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(B, dtype=float)
    return None


def _step(kind, h, A, B, q, u, nxt, jac):
    """The next state into ``nxt`` and, where ``jac`` has rows, its Jacobian in ``u`` (as
    ``dynamics._unicycle_float_step`` and ``_linear_float_functions``)."""
    if kind == 0:
        x, y, theta = q[0], q[1], q[2]
        v, omega = h * u[0], h * u[1]
        s, ds = _sinc_and_slope(0.5 * omega)
        half = 0.5 * omega
        c, sn = math.cos(theta + half), math.sin(theta + half)
        nxt[0] = x + v * c * s
        nxt[1] = y + v * sn * s
        nxt[2] = theta + omega
        if jac.shape[0]:
            jac[0, 0], jac[0, 1] = h * (c * s), h * (0.5 * v * (c * ds - sn * s))
            jac[1, 0], jac[1, 1] = h * (sn * s), h * (0.5 * v * (sn * ds + c * s))
            jac[2, 0], jac[2, 1] = h * 0.0, h * 1.0
        return
    n = q.shape[0]
    for i in range(n):
        a = 0.0
        for j in range(n):
            a += A[i, j] * q[j]
        b = 0.0
        for j in range(u.shape[0]):
            b += B[i, j] * u[j]
        nxt[i] = a + b
    if jac.shape[0]:
        for i in range(n):
            for j in range(u.shape[0]):
                jac[i, j] = B[i, j]


# -- the barriers: circles (xo, yo, r^2), sign, the position's coordinates, a margin

def _values(circles, sign, ix, iy, margin, q, out):
    x, y = q[ix], q[iy]
    for i in range(circles.shape[0]):
        xo, yo, r2 = circles[i, 0], circles[i, 1], circles[i, 2]
        out[i] = sign * ((x - xo) * (x - xo) + (y - yo) * (y - yo) - r2) - margin


def _safe(circles, sign, ix, iy, margin, q, need):
    x, y = q[ix], q[iy]
    for i in range(circles.shape[0]):
        xo, yo, r2 = circles[i, 0], circles[i, 1], circles[i, 2]
        if not sign * ((x - xo) * (x - xo) + (y - yo) * (y - yo) - r2) - margin >= need[i]:
            return False
    return True


def _linearised(circles, sign, ix, iy, margin, q, jf, values, J):
    x, y = q[ix], q[iy]
    for i in range(circles.shape[0]):
        xo, yo, r2 = circles[i, 0], circles[i, 1], circles[i, 2]
        dx, dy = x - xo, y - yo
        values[i] = sign * (dx * dx + dy * dy - r2) - margin
        a, b = 2.0 * sign * dx, 2.0 * sign * dy
        for j in range(2):
            J[i, j] = a * jf[ix, j] + b * jf[iy, j]


# -- the QP in closed form (``solve_qp_2d`` for two controls)

def _violation(rows, u0, u1):
    total = 0.0
    for r in range(rows.shape[0]):
        slack = rows[r, 0] * u0 + rows[r, 1] * u1 - rows[r, 4]
        if slack > 0:
            total += slack
    return total


def _single(rows, i, t0, t1, i0, i1, out):
    """The projection onto row i's line where its multiplier is not negative: ``out = (cost, u0,
    u1)``; False where there is none."""
    a, b, hj, nj = rows[i, 0], rows[i, 1], rows[i, 2], rows[i, 3]
    gap = a * t0 + b * t1 - hj
    if nj > 0 and gap >= 0:
        lam = gap / nj
        out[0], out[1], out[2] = gap * lam, t0 - i0 * a * lam, t1 - i1 * b * lam
        return True
    return False


def _pair(rows, i, j, t0, t1, w0, w1, i0, i1, out):
    a, b, hi_, ni = rows[i, 0], rows[i, 1], rows[i, 2], rows[i, 3]
    c, d, hj, nj = rows[j, 0], rows[j, 1], rows[j, 2], rows[j, 3]
    det = a * d - b * c
    if det * det * i0 * i1 <= 1e-12 * ni * nj:
        return False
    u0, u1 = (hi_ * d - hj * b) / det, (a * hj - c * hi_) / det
    r0, r1 = w0 * (t0 - u0), w1 * (t1 - u1)
    if (r0 * d - c * r1) / det >= 0 and (a * r1 - b * r0) / det >= 0:
        out[0], out[1], out[2] = w0 * (u0 - t0) ** 2 + w1 * (u1 - t1) ** 2, u0, u1
        return True
    return False


def _before(a, b):
    """Python's order of ``((cost, u0, u1), (i, j))`` tuples: ``a`` and ``b`` rows of 5 numbers."""
    for k in range(5):
        if a[k] < b[k]:
            return True
        if a[k] > b[k]:
            return False
    return False


def _qp(t0, t1, w0, w1, G, h, guess, u):
    """``solve_qp_2d(target, weights, G, h, guess=guess)``: ``u`` the answer; returns ``(feasible,
    active set size, i, j)``; ``guess`` ``(size, i, j)``."""
    tol = 1e-9
    i0, i1 = 1.0 / w0, 1.0 / w1
    R = G.shape[0]
    rows = np.empty((R, 5))
    for r in range(R):
        a, b, hj = G[r, 0], G[r, 1], h[r]
        rows[r, 0], rows[r, 1], rows[r, 2] = a, b, hj
        rows[r, 3] = a * a * i0 + b * b * i1
        rows[r, 4] = hj + tol * (1.0 + abs(hj))
    least0, least1 = t0, t1
    least_violation = _violation(rows, t0, t1)
    if least_violation == 0.0:
        u[0], u[1] = t0, t1
        return True, 0, -1, -1
    found = np.empty(3)
    if guess[0] == 1:
        if _single(rows, guess[1], t0, t1, i0, i1, found) and _violation(rows, found[1], found[2]) == 0.0:
            u[0], u[1] = found[1], found[2]
            return True, 1, guess[1], -1
    elif guess[0] == 2:
        if _pair(rows, guess[1], guess[2], t0, t1, w0, w1, i0, i1, found) and \
                _violation(rows, found[1], found[2]) == 0.0:
            u[0], u[1] = found[1], found[2]
            return True, 2, guess[1], guess[2]
    bounds = np.empty(R)
    for r in range(R):
        gap = rows[r, 0] * t0 + rows[r, 1] * t1 - rows[r, 2]
        bounds[r] = gap * gap / rows[r, 3] if rows[r, 3] > 0 else np.inf
    order = np.arange(R)  # sorted(range(R), key=bounds): a stable insertion sort (a few rows)
    for p in range(1, R):
        r = order[p]
        q = p - 1
        while q >= 0 and bounds[r] < bounds[order[q]]:
            order[q + 1] = order[q]
            q -= 1
        order[q + 1] = r
    have, best_cost, best0, best1, bi, bj, size = False, np.inf, 0.0, 0.0, -1, -1, 0
    for r in order:
        if not _single(rows, r, t0, t1, i0, i1, found):
            continue
        v = _violation(rows, found[1], found[2])
        if v == 0.0:
            have, best_cost, best0, best1, bi, bj, size = True, found[0], found[1], found[2], r, -1, 1
            break
        if v < least_violation:
            least0, least1, least_violation = found[1], found[2], v
    pairs = np.empty((R * (R - 1) // 2 + 1, 5))
    P = 0
    for i in range(R):
        if bounds[i] < best_cost:
            for j in range(i + 1, R):
                if bounds[j] < best_cost:
                    if _pair(rows, i, j, t0, t1, w0, w1, i0, i1, found) and found[0] < best_cost:
                        pairs[P, 0], pairs[P, 1], pairs[P, 2], pairs[P, 3], pairs[P, 4] = found[0], found[1], found[2], i, j
                        P += 1
    for p in range(1, P):  # insertion sort in Python's tuple order
        row = pairs[p].copy()
        q = p - 1
        while q >= 0 and _before(row, pairs[q]):
            pairs[q + 1] = pairs[q]
            q -= 1
        pairs[q + 1] = row
    for p in range(P):
        v = _violation(rows, pairs[p, 1], pairs[p, 2])
        if v == 0.0:
            have, best_cost, best0, best1, bi, bj, size = True, pairs[p, 0], pairs[p, 1], pairs[p, 2], \
                int(pairs[p, 3]), int(pairs[p, 4]), 2
            break
        if v < least_violation:
            least0, least1, least_violation = pairs[p, 1], pairs[p, 2], v
    if have:
        u[0], u[1] = best0, best1
        return True, size, bi, bj
    u[0], u[1] = least0, least1
    return False, 0, -1, -1


def _cost(w, v, t):
    return 0.0 + w[0] * (v[0] - t[0]) ** 2 + w[1] * (v[1] - t[1]) ** 2


def _sqp(kind, h, A, B, circles, sign, ix, iy, margin, q, u_start, u_ref, need, lo, hi, w, descent,
         max_iterations, fast_tol, fractions, out):
    """``CbfFilter._float_sqp``: the last iterate (clipped to the box) into ``out``; returns the
    iteration count."""
    L = circles.shape[0]
    n = q.shape[0]
    mg = np.empty(L)
    for i in range(L):
        mg[i] = 1e-9 * (1.0 + abs(need[i]))
    G = np.zeros((L + 4, 2))
    hh = np.empty(L + 4)
    G[L, 0], G[L, 1], G[L + 1, 0], G[L + 1, 1] = 1.0, 0.0, 0.0, 1.0
    G[L + 2, 0], G[L + 2, 1], G[L + 3, 0], G[L + 3, 1] = -1.0, -0.0, -0.0, -1.0
    hh[L], hh[L + 1], hh[L + 2], hh[L + 3] = hi[0], hi[1], -lo[0], -lo[1]
    u = u_start.copy()
    u_new = np.empty(2)
    trial = np.empty(2)
    nxt = np.empty(n)
    jf = np.empty((n, 2))
    none = np.empty((0, 2))
    values = np.empty(L)
    J = np.empty((L, 2))
    guess = np.array([0, -1, -1])
    iterations = 0
    for it in range(1, max_iterations + 1):
        iterations = it
        _step(kind, h, A, B, q, u, nxt, jf)
        _linearised(circles, sign, ix, iy, margin, nxt, jf, values, J)
        for i in range(L):
            G[i, 0], G[i, 1] = -J[i, 0], -J[i, 1]
            hh[i] = values[i] - need[i] - (0.0 + J[i, 0] * u[0] + J[i, 1] * u[1]) - mg[i]
        ok, size, gi, gj = _qp(u_ref[0], u_ref[1], w[0], w[1], G, hh, guess, u_new)
        guess[0], guess[1], guess[2] = size, gi, gj
        if not ok:
            break
        if descent:
            base_cost = _cost(w, u, u_ref) + 1e-15
            accepted = False
            for f in fractions:
                trial[0] = u[0] + f * (u_new[0] - u[0])
                trial[1] = u[1] + f * (u_new[1] - u[1])
                if _cost(w, trial, u_ref) <= base_cost:
                    _step(kind, h, A, B, q, trial, nxt, none)
                    if _safe(circles, sign, ix, iy, margin, nxt, need):
                        accepted = True
                        break
            if not accepted:
                break
            u_new[0], u_new[1] = trial[0], trial[1]
        moved = max(abs(u_new[0] - u[0]), abs(u_new[1] - u[1]))
        u[0], u[1] = u_new[0], u_new[1]
        if moved <= fast_tol * (1.0 + max(abs(u[0]), abs(u[1]))):
            break
    for j in range(2):
        out[j] = min(max(u[j], lo[j]), hi[j])
    return iterations


def _one_py(kind, h, A, B, circles, sign, ix, iy, margin, alphas, q, u_ref, lo, hi, w, axes, fractions,
            max_iterations, fast_tol, control, barrier, constraint):
    """``CbfFilter.one``'s fast path: ``control``, ``barrier`` (the values at ``q``) and
    ``constraint`` written; returns ``(found, changed, iterations)``; not found: the caller runs
    the Python path and its multi-start fallback."""
    L = circles.shape[0]
    n = q.shape[0]
    _values(circles, sign, ix, iy, margin, q, barrier)
    need = np.empty(L)
    for i in range(L):
        need[i] = (1.0 - alphas[i]) * barrier[i]
    u_clip = np.empty(2)
    for j in range(2):
        u_clip[j] = min(max(u_ref[j], lo[j]), hi[j])
    nxt = np.empty(n)
    none = np.empty((0, 2))
    after = np.empty(L)
    _step(kind, h, A, B, q, u_clip, nxt, none)
    _values(circles, sign, ix, iy, margin, nxt, after)
    clear = True
    for i in range(L):
        constraint[i] = after[i] - need[i]
        if not constraint[i] >= 0:
            clear = False
    if clear:
        control[0], control[1] = u_clip[0], u_clip[1]
        return True, False, 0
    u = np.empty(2)
    iterations = _sqp(kind, h, A, B, circles, sign, ix, iy, margin, q, u_clip, u_ref, need, lo, hi, w, False,
                      max_iterations, fast_tol, fractions, u)
    have = False
    best = np.empty(2)
    best_cost = np.inf
    _step(kind, h, A, B, q, u, nxt, none)
    if _safe(circles, sign, ix, iy, margin, nxt, need):
        have, best_cost = True, _cost(w, u, u_ref)
        best[0], best[1] = u[0], u[1]
    # the coarse lattice's points cheaper than that, cheapest first (priced per axis, as Python's)
    C0, C1 = axes.shape[1], axes.shape[1]
    points = np.empty((C0 * C1, 3))
    P = 0
    for a in range(C0):
        ca = 0.0 + w[0] * (axes[0, a] - u_ref[0]) ** 2
        if not ca < best_cost:
            continue
        for b in range(C1):
            cb = ca + w[1] * (axes[1, b] - u_ref[1]) ** 2
            if cb < best_cost:
                points[P, 0], points[P, 1], points[P, 2] = cb, axes[0, a], axes[1, b]
                P += 1
    for p in range(1, P):  # insertion sort by (cost, v0, v1), as sorted() on Python's tuples
        row = points[p].copy()
        r = p - 1
        while r >= 0 and (row[0] < points[r, 0] or (row[0] == points[r, 0] and (
                row[1] < points[r, 1] or (row[1] == points[r, 1] and row[2] < points[r, 2])))):
            points[r + 1] = points[r]
            r -= 1
        points[r + 1] = row
    point = np.empty(2)
    for p in range(P):
        point[0], point[1] = points[p, 1], points[p, 2]
        _step(kind, h, A, B, q, point, nxt, none)
        if _safe(circles, sign, ix, iy, margin, nxt, need):
            iterations += _sqp(kind, h, A, B, circles, sign, ix, iy, margin, q, point, u_ref, need, lo, hi, w,
                               True, max_iterations, fast_tol, fractions, u)
            c = _cost(w, u, u_ref)
            if c < best_cost:
                _step(kind, h, A, B, q, u, nxt, none)
                if _safe(circles, sign, ix, iy, margin, nxt, need):
                    have, best_cost = True, c
                    best[0], best[1] = u[0], u[1]
            break
    if not have:
        return False, False, iterations
    _step(kind, h, A, B, q, best, nxt, none)
    _values(circles, sign, ix, iy, margin, nxt, after)
    for i in range(L):
        constraint[i] = after[i] - need[i]
    control[0], control[1] = best[0], best[1]
    changed = max(abs(best[0] - u_clip[0]), abs(best[1] - u_clip[1])) > 1e-12
    return True, changed, iterations
