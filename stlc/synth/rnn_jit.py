"""One step of the LSTM policy for one robot, compiled by numba.

``NumpyStepper`` (``rnn.py``) runs the network one state at a time in numpy: per layer a
``(4H, d + H)`` matrix-vector product and a dozen elementwise calls, each a few microseconds of
call overhead on this machine (about 80 us a step for two layers of 64). Here the same step is one
compiled call: the gates accumulated input by input over the transposed weights (an inner loop
over the 4H gates that vectorises with no reordering of any sum), then the cell and hidden updates
and the head (``tanh`` by one ``exp``). The sums run in another order than BLAS's, so the controls agree with the numpy
step to rounding (``tests/synth/test_rnn.py`` compares them), not bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..compile import anchored_jit

__all__ = ["compiled_step"]

_step: Callable | None = None


def compiled_step() -> Callable | None:
    """``_step_py`` compiled, or None without numba (or with ``STLC_JIT=0``)."""
    global _step, _sigmoid, _tanh, _accumulate
    if _step is None and anchored_jit.jit_enabled():
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        _sigmoid, _tanh, _accumulate = jit(_sigmoid), jit(_tanh), jit(_accumulate)
        _step = jit(_step_py)
    return _step


def _sigmoid(v):
    return 1.0 / (1.0 + math.exp(-v))


def _tanh(v):
    """``tanh`` by one ``exp`` (libm's ``tanh`` costs twice as much here): ``(1 - e) / (1 + e)``
    with ``e = exp(-2 |v|)``, signed; within a few units of 1e-16 of ``math.tanh``."""
    e = math.exp(-2.0 * abs(v))
    return math.copysign((1.0 - e) / (1.0 + e), v)


def _accumulate(W, x, d, h, gates):
    """``gates += W.T @ [x[:d], h]``, input by input: each gate's sum in input order."""
    G = gates.shape[0]
    for j in range(d):
        xj = x[j]
        for r in range(G):
            gates[r] += W[j, r] * xj
    for j in range(h.shape[0]):
        hj = h[j]
        for r in range(G):
            gates[r] += W[d + j, r] * hj


def _step_py(first, rest, bias, head, head_bias, mean, inv_std, mid, half, q, memory, memory_next, gates, u):
    """Controls ``u (m,)`` for the state ``q (n,)``; the network's new memory ``memory_next (2,
    layers, H)`` (hidden states, then cells) from ``memory``, which is only read.

    ``first (n + H, 4H)`` is layer 0's input and recurrent weights transposed, ``rest (layers - 1,
    2H, 4H)`` the others', ``bias (layers, 4H)`` the summed biases, gates in torch's order (i, f,
    g, o); ``head (H, m)`` the output layer transposed; ``gates (4H,)`` and ``u`` are written.
    """
    h, c = memory[0], memory[1]
    h_next, c_next = memory_next[0], memory_next[1]
    layers, H = h.shape[0], h.shape[1]
    n = q.shape[0]
    G = 4 * H
    x = np.empty(max(n, H))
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
        for j in range(H):
            cell = _sigmoid(gates[H + j]) * c[layer, j] + _sigmoid(gates[j]) * _tanh(gates[2 * H + j])
            c_next[layer, j] = cell
            out = _sigmoid(gates[3 * H + j]) * _tanh(cell)
            h_next[layer, j] = out
            x[j] = out
        d = H
    for i in range(u.shape[0]):
        s = head_bias[i]
        for j in range(H):
            s += head[j, i] * x[j]
        u[i] = mid[i] + half[i] * _tanh(s)
