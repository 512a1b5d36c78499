"""The anchored kernel's gate sweeps compiled by numba: one loop over the gates instead of a few
dozen numpy calls per level.

``AnchoredKernel`` (``anchored.py``) runs its levels as numpy operations on index tables: for the
planner's batches of 1-100 candidate plans that is per-call overhead, not arithmetic (case study 1
at 21 samples has 268 edges: 16 candidates are about 4300 edge operations, a few microseconds of
work, against a few hundred microseconds of numpy calls). These functions do the same sweeps gate
by gate on the same tables by the same formulas (each gate's statistics summed over its edges in
edge order, divided by its edge count; the gradient swept level by level from the last, each
level's edges in order): the numpy levels' values within 1e-12 and gradients within 1e-10, NaN for
NaN (``tests/compile/test_anchored.py``).

numba is imported here alone, when the first kernel is built: ``stlc check`` and the monitors never
pay for it. Without numba (or with ``STLC_JIT=0``) the kernel keeps its numpy levels. Compiled
code is cached on disk (numba's ``cache=True``), so that a process after the first starts warm.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import env_flag

__all__ = ["ENV", "numba_allowed", "jit_enabled", "evaluate", "gradient", "gates_forward", "gates_backward"]

#: ``STLC_JIT=0`` (or off, false, no) keeps the numpy levels even where numba is installed.
ENV = "STLC_JIT"

_compiled: tuple | None = None
_tried = False


def numba_allowed():
    """numba, imported, where it is importable and ``STLC_JIT`` is not off; else None (what every
    compiled path of stlc asks first)."""
    if not env_flag(ENV):
        return None
    try:
        import numba
    except ImportError:  # no numba for this Python: the Python and numpy paths run
        return None
    return numba


def jit_enabled() -> bool:
    """Whether the compiled sweeps are available: numba importable and ``STLC_JIT`` not off.
    numba is imported (and the sweeps compiled, or loaded from its cache) on the first call."""
    global _compiled, _tried, _gates_forward, _gates_backward, _leaves_forward, _leaves_backward
    if not _tried:
        _tried = True
        numba = numba_allowed()
        if numba is not None:
            jit = numba.njit(cache=True, nogil=True, error_model="numpy")  # x / 0: inf or NaN, not an exception
            # the drivers call these by their global names: compiled first, the drivers then
            _gates_forward, _gates_backward = jit(_gates_forward), jit(_gates_backward)
            _leaves_forward, _leaves_backward = jit(_leaves_forward), jit(_leaves_backward)
            _compiled = (jit(_evaluate), jit(_gradient))
    return _compiled is not None


def gates_forward(*args) -> None:
    """``_gates_forward`` compiled (``jit_enabled()`` must be true): a table of gates alone."""
    _gates_forward(*args)


def gates_backward(*args) -> None:
    """``_gates_backward`` compiled (``jit_enabled()`` must be true)."""
    _gates_backward(*args)


def evaluate(*args) -> None:
    """``_evaluate`` compiled (``jit_enabled()`` must be true)."""
    _compiled[0](*args)


def gradient(*args) -> None:
    """``_gradient`` compiled (``jit_enabled()`` must be true)."""
    _compiled[1](*args)


def _evaluate(x, coefficients, constants, offset, by_predicate, channels, channel_weights, top, bottom,
              children, signs, starts, counts, first_slot, root_slots, root_signs, mode, values, saved, out):
    """The forward pass: ``values (N, slots)`` (predicate samples, ``top``, ``bottom``, the gates),
    ``saved (N, gates)`` and the roots ``out (N, anchors)`` of traces ``x (N, T, n)``; ``offset``
    ``(T, P)`` is added to the predicates where it is not empty."""
    _leaves_forward(x, coefficients, constants, offset, values, by_predicate, channels, channel_weights)
    T, P = x.shape[1], coefficients.shape[1]
    for i in range(values.shape[0]):
        values[i, T * P] = top
        values[i, T * P + 1] = bottom
    _gates_forward(values, saved, children, signs, starts, counts, first_slot, mode)
    for i in range(values.shape[0]):
        for a in range(root_slots.shape[0]):
            out[i, a] = values[i, root_slots[a]] * root_signs[a]


def _gradient(values, saved, g, coefficients, by_channel, predicates, predicate_weights, children, signs, starts,
              counts, first_slot, level_bounds, root_slots, root_signs, mode, grad, result):
    """The reverse sweep of ``sum(g * out)``: ``grad (N, slots)`` zeroed here, the gradient with
    respect to the traces written into ``result (N, T, n)``."""
    grad[...] = 0.0
    for i in range(values.shape[0]):
        for a in range(root_slots.shape[0]):  # in anchor order, as numpy's add.at
            grad[i, root_slots[a]] += g[i, a] * root_signs[a]
    _gates_backward(grad, values, saved, children, signs, starts, counts, first_slot, level_bounds, mode)
    _leaves_backward(grad, coefficients, result, by_channel, predicates, predicate_weights)


def _leaves_forward(x, coefficients, constants, offset, values, by_predicate, channels, weights):
    """``values[i, t * P + p] = x[i, t] . coefficients[:, p] + constants[p] (+ offset[t, p])``: over
    each predicate's nonzero coefficients (``channels[by_predicate[p]:by_predicate[p + 1]]``,
    ``weights`` likewise), which is the dense sum exactly where the sample is finite (zero terms
    add nothing), densely at samples with a NaN or infinity (``0 * inf`` is NaN, as the product's)."""
    N, T, n = x.shape
    P = coefficients.shape[1]
    shifted = offset.shape[0] > 0
    for i in range(N):
        for t in range(T):
            finite = True
            for c in range(n):
                if not np.isfinite(x[i, t, c]):
                    finite = False
            for p in range(P):
                acc = 0.0
                if finite:
                    for j in range(by_predicate[p], by_predicate[p + 1]):
                        acc += x[i, t, channels[j]] * weights[j]
                else:
                    for c in range(n):
                        acc += x[i, t, c] * coefficients[c, p]
                acc += constants[p]
                if shifted:
                    acc += offset[t, p]
                values[i, t * P + p] = acc


def _leaves_backward(grad, coefficients, result, by_channel, predicates, weights):
    """``result[i, t, c] = sum_p grad[i, t * P + p] * coefficients[c, p]``: over each channel's
    nonzero coefficients (``predicates[by_channel[c]:by_channel[c + 1]]``), densely at samples
    whose gradients have a NaN or infinity."""
    N, T, n = result.shape
    P = coefficients.shape[1]
    for i in range(N):
        for t in range(T):
            finite = True
            for p in range(P):
                if not np.isfinite(grad[i, t * P + p]):
                    finite = False
            for c in range(n):
                acc = 0.0
                if finite:
                    for j in range(by_channel[c], by_channel[c + 1]):
                        acc += grad[i, t * P + predicates[j]] * weights[j]
                else:
                    for p in range(P):
                        acc += grad[i, t * P + p] * coefficients[c, p]
                result[i, t, c] = acc


def _gates_forward(values, saved, children, signs, starts, counts, first_slot, shift_mode):
    """Every gate's value written into ``values (N, slots)`` in gate order; ``saved (N, gates)``
    what the gradient needs (AGM: the geometric factor, standard: unused). ``shift_mode``: 0 the
    standard semantics (minimum), 1 AGM unshifted, 2 AGM shifted."""
    N = values.shape[0]
    G = starts.shape[0]
    for n in range(N):
        for g in range(G):
            s0 = starts[g]
            c = counts[g]
            if shift_mode == 0:
                acc = values[n, children[s0]] * signs[s0]
                for e in range(s0 + 1, s0 + c):
                    r = values[n, children[e]] * signs[e]
                    if r < acc or r != r:  # np.minimum: NaN wins (and stays: nothing is below NaN)
                        acc = r
                values[n, first_slot + g] = acc
                continue
            # first pass: the negative parts' sum (from the first edge's, as numpy's sums start),
            # the count of r <= 0 and whether an edge is NaN or +inf
            neg = 0.0
            nonpositive = 0
            odd = False
            for e in range(s0, s0 + c):
                r = values[n, children[e]] * signs[e]
                lo = r if (r < 0.0 or r != r) else 0.0  # np.minimum(r, 0): NaN propagates
                neg = lo if e == s0 else neg + lo
                if r <= 0.0:
                    nonpositive += 1
                elif r != r or r == np.inf:
                    odd = True
            m = float(c)
            neg = neg / m
            if shift_mode == 2 and nonpositive > 0:  # the gate is its negative parts' mean
                values[n, first_slot + g] = neg
                saved[n, g] = 0.0
                continue
            if shift_mode == 1 and nonpositive > 0 and not odd:  # a log(0) = -inf in the sum:
                values[n, first_slot + g] = neg + 0.0  # the geometric factor is exp(-inf) = 0
                saved[n, g] = 0.0
                continue
            # second pass, only where the logs decide: log(max(r, 0)) (log1p where shifted)
            logs = 0.0
            for e in range(s0, s0 + c):
                r = values[n, children[e]] * signs[e]
                hi = r if (r > 0.0 or r != r) else 0.0  # np.maximum(r, 0)
                term = np.log1p(hi) if shift_mode == 2 else np.log(hi)
                logs = term if e == s0 else logs + term
            logs = logs / m
            if shift_mode == 2:
                geometric = np.expm1(logs)
                values[n, first_slot + g] = geometric
                saved[n, g] = geometric + 1.0
            else:
                geometric = np.exp(logs)
                values[n, first_slot + g] = neg + geometric
                saved[n, g] = geometric


def _gates_backward(grad, values, saved, children, signs, starts, counts, first_slot, level_bounds, shift_mode):
    """The reverse sweep: ``grad (N, slots)`` holds the roots' seeds; each level, from the last,
    passes its gates' gradients to their children (edges in order, as the numpy levels add them)."""
    N = values.shape[0]
    L = level_bounds.shape[0] - 1
    for n in range(N):
        for level in range(L - 1, -1, -1):
            for g in range(level_bounds[level], level_bounds[level + 1]):
                s0 = starts[g]
                c = counts[g]
                up = grad[n, first_slot + g]
                if shift_mode == 0:  # to the minimum, split evenly among ties (as torch's amin)
                    value = values[n, first_slot + g]
                    ties = 0.0
                    for e in range(s0, s0 + c):
                        if values[n, children[e]] * signs[e] == value:
                            ties += 1.0
                    share = up / ties
                    for e in range(s0, s0 + c):
                        if values[n, children[e]] * signs[e] == value:
                            grad[n, children[e]] += share * signs[e]
                    continue
                a = up / float(c)
                b = a * saved[n, g]
                for e in range(s0, s0 + c):
                    r = values[n, children[e]] * signs[e]
                    if r > 0.0:
                        edge = b / (r + 1.0) if shift_mode == 2 else b / r
                    else:
                        edge = a
                    grad[n, children[e]] += edge * signs[e]
