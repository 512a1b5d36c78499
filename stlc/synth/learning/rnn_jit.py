"""One step of the LSTM policy for one robot, compiled by numba.

``NumpyStepper`` (``rnn.py``) runs the network one state at a time in numpy: per layer a
``(4H, d + H)`` matrix-vector product and a dozen elementwise calls, each a few microseconds of
call overhead on this machine (about 80 us a step for two layers of 64). Here the same step is one
compiled call: the gates accumulated four inputs at a time over the transposed weights (an inner
loop over the 4H gates that vectorises), then each layer's 5H exponentials (sigmoid and tanh both
by one ``exp``) in two vectorised passes of plain arithmetic (``_exp_array``: libm's ``exp``, one
call per element, does not vectorise), the cell and hidden updates and the head. The sums run
in another order than BLAS's and the exponentials are within 2 ulp of libm's, so the controls
agree with the numpy step to rounding (``tests/synth/test_rnn.py`` compares them), not bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ...compile import anchored_jit

__all__ = ["compiled_step"]

_step: Callable | None = None


def compiled_step() -> Callable | None:
    """``_step_py`` compiled, or None without numba (or with ``STLC_JIT=0``)."""
    global _step, _exp_array, _accumulate
    if _step is None and anchored_jit.jit_enabled():
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        _exp_array, _accumulate = jit(_exp_array), jit(_accumulate)
        _step = jit(_step_py)
    return _step


#: ``exp`` by Cody and Waite's reduction: ``x = k ln 2 + r``, ``|r| <= ln 2 / 2``, ``ln 2`` split
#: so that ``k * LN2_HI`` is exact; ``exp(r)`` by its Taylor polynomial to degree 12 (the
#: remainder below 2e-16 of it), ``2^k`` by writing ``k + 1023`` into the exponent's bits.
LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
ROUND = 6755399441055744.0  # 1.5 * 2^52: adding it rounds to an integer, held in the low mantissa bits
_C = tuple(1.0 / math.factorial(i) for i in range(13))
C0, C1, C2, C3, C4, C5, C6, C7, C8, C9, C10, C11, C12 = _C


def _exp_array(a, n, scratch):
    """``a[:n] = exp(a[:n])`` in three loops of plain arithmetic that vectorise (libm's ``exp``,
    called per element, does not): within 2 units in the last place of ``math.exp`` (equal to it
    for most arguments; tested), arguments clamped to ``[-708, 709]`` (the network's gates never
    reach them; NaN stays NaN). ``scratch``: ``n`` floats."""
    for i in range(n):
        x = a[i]
        x = -708.0 if x < -708.0 else x  # (comparisons, not min/max: NaN stays NaN)
        x = 709.0 if x > 709.0 else x
        s = x * LOG2E + ROUND
        k = s - ROUND  # the nearest integer to x / ln 2
        r = (x - k * LN2_HI) - k * LN2_LO
        p = C12
        p = p * r + C11
        p = p * r + C10
        p = p * r + C9
        p = p * r + C8
        p = p * r + C7
        p = p * r + C6
        p = p * r + C5
        p = p * r + C4
        p = p * r + C3
        p = p * r + C2
        p = p * r + C1
        a[i] = p * r + C0
        scratch[i] = s
    bits = scratch.view(np.int64)
    for i in range(n):
        bits[i] = (bits[i] + 1023) << 52  # k's low bits, moved into the exponent: 2^k
    scale = bits.view(np.float64)
    for i in range(n):
        a[i] = a[i] * scale[i]


def _accumulate(W, x, d, h, gates):
    """``gates += W.T @ [x[:d], h]``, four inputs at a time (each gate's sum in pairs of pairs, in
    input order): a vectorisable inner loop over the 4H gates."""
    G = gates.shape[0]
    H = h.shape[0]
    for part in range(2):
        v = x if part == 0 else h
        count = d if part == 0 else H
        row = 0 if part == 0 else d
        j = 0
        while j + 4 <= count:
            v0, v1, v2, v3 = v[j], v[j + 1], v[j + 2], v[j + 3]
            for r in range(G):
                gates[r] += (W[row + j, r] * v0 + W[row + j + 1, r] * v1) + (W[row + j + 2, r] * v2
                                                                             + W[row + j + 3, r] * v3)
            j += 4
        while j < count:
            vj = v[j]
            for r in range(G):
                gates[r] += W[row + j, r] * vj
            j += 1


def _step_py(first, rest, bias, head, head_bias, mean, inv_std, mid, half, q, memory, memory_next, work, u):
    """Controls ``u (m,)`` for the state ``q (n,)``; the network's new memory ``memory_next (2,
    layers, H)`` (hidden states, then cells) from ``memory``, which is only read.

    ``first (n + H, 4H)`` is layer 0's input and recurrent weights transposed, ``rest (layers - 1,
    2H, 4H)`` the others', ``bias (layers, 4H)`` the summed biases, gates in torch's order (i, f,
    g, o); ``head (H, m)`` the output layer transposed; ``work (4, max(4H, n))`` and ``u`` are
    written. ``sigmoid(v) = 1 / (1 + exp(-v))`` and ``tanh(v) = sign(v) (1 - e) / (1 + e)`` with
    ``e = exp(-2 |v|)``, each layer's exponentials in two vectorised passes (``_exp_array``).
    """
    h, c = memory[0], memory[1]
    h_next, c_next = memory_next[0], memory_next[1]
    layers, H = h.shape[0], h.shape[1]
    n = q.shape[0]
    G = 4 * H
    gates, e, scratch, x = work[0], work[1], work[2], work[3]
    for j in range(n):
        x[j] = (q[j] - mean[j]) * inv_std[j]
    d = n
    for layer in range(layers):
        for r in range(G):
            gates[r] = bias[layer, r]
        if layer == 0:
            _accumulate(first, x, d, h[layer], gates)
        else:
            _accumulate(rest[layer - 1], x, d, h[layer], gates)
        for r in range(G):
            e[r] = -gates[r]
        for j in range(2 * H, 3 * H):
            e[j] = -2.0 * abs(gates[j])
        _exp_array(e, G, scratch)
        for j in range(H):
            eg = e[2 * H + j]
            cell = (1.0 / (1.0 + e[H + j])) * c[layer, j] + (1.0 / (1.0 + e[j])) * math.copysign(
                (1.0 - eg) / (1.0 + eg), gates[2 * H + j])
            c_next[layer, j] = cell
            gates[j] = cell  # (the input gate is spent)
            e[j] = -2.0 * abs(cell)
        _exp_array(e, H, scratch)
        for j in range(H):
            ec = e[j]
            out = (1.0 / (1.0 + e[3 * H + j])) * math.copysign((1.0 - ec) / (1.0 + ec), gates[j])
            h_next[layer, j] = out
            x[j] = out
        d = H
    for i in range(u.shape[0]):
        s = head_bias[i]
        for j in range(H):
            s += head[j, i] * x[j]
        ee = math.exp(-2.0 * abs(s))
        u[i] = mid[i] + half[i] * math.copysign((1.0 - ee) / (1.0 + ee), s)
