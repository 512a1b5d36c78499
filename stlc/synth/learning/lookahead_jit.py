"""The guard's look-ahead for one robot compiled by numba, while the CBF filter does not act.

A look-ahead (``RnnController._lookahead_one``) rolls the RNN+CBF loop out to the end of the
horizon on the nominal model. On most steps the filter does not act: the clipped reference is
safe, and ``CbfFilter.one`` returns it after one check (the barriers at the state, at the next
state, ``b(next) >= (1 - alpha) b(q)`` for each). Here those steps run as one compiled loop: the
network's step (``rnn_jit``), the clip, the model's step and the check, with the same operations in
the same order as the Python code (``cbf_jit``'s model and circles; the expression barriers as a
small register program whose operations are those of the generated float code, ``x ^ 2`` a
product), so that each step's floats are the Python path's. The loop stops at the first step
whose check fails or is not finite, and the caller runs the filter there in Python (its SQP,
fallbacks and all) and resumes the loop after it.

Expression barriers are covered when they use ``+ - * / ^``, negation, ``abs``, ``min`` and ``max``;
others (``sqrt``, ``exp``, ...: the float code's domain handling) leave the look-ahead in Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ...compile import anchored_jit
from ...parse import ast
from ..safety import cbf_jit
from . import rnn_jit

__all__ = ["compiled_rollout", "BarrierProgram", "NotCompiled"]

_rollout: Callable | None = None

# opcodes of the register program: register i holds instruction i's value
_CONST, _SIGNAL, _ADD, _SUB, _MUL, _DIV, _POW, _SQUARE, _NEG, _MIN, _MAX, _ABS = range(12)
_BINARY = {"+": _ADD, "-": _SUB, "*": _MUL, "/": _DIV}


class NotCompiled(Exception):
    """An expression outside the register program's operations."""


class BarrierProgram:
    """Expression barriers as one register program: ``ops (P, 3)`` (opcode, operands), ``consts
    (P,)``, and each barrier's result register ``roots``."""

    def __init__(self, nodes: Sequence[ast.Node], signal_names: Sequence[str]):
        index = {s: i for i, s in enumerate(signal_names)}
        ops: list[tuple[int, int, int]] = []
        consts: list[float] = []

        def add(op: int, a: int = 0, b: int = 0, value: float = 0.0) -> int:
            ops.append((op, a, b))
            consts.append(value)
            return len(ops) - 1

        def step(node: ast.Node, parts: list[int]) -> int:
            if isinstance(node, (ast.Number, ast.Constant)):
                return add(_CONST, value=float(node.value))
            if isinstance(node, ast.Signal):
                return add(_SIGNAL, index[node.name])
            if isinstance(node, ast.Ref):
                return parts[-1]
            if isinstance(node, ast.Neg):
                return add(_NEG, parts[0])
            if isinstance(node, ast.BinOp):
                a, b = parts
                if node.op in _BINARY:
                    return add(_BINARY[node.op], a, b)
                if ops[b][0] == _CONST and consts[b] == 2.0:  # a literal 2 (through references too)
                    return add(_SQUARE, a)  # the float code's square: a product
                return add(_POW, a, b)
            if isinstance(node, ast.Builtin) and node.func in ("min", "max"):
                v = parts[0]
                for b in parts[1:]:  # pairwise, ties keep the earlier argument (the float code's order)
                    v = add(_MIN if node.func == "min" else _MAX, v, b)
                return v
            if isinstance(node, ast.Builtin) and node.func == "abs":
                return add(_ABS, parts[0])
            raise NotCompiled(type(node).__name__ if not isinstance(node, ast.Builtin) else node.func)

        self.roots = np.array([ast.fold(n, step) for n in nodes], dtype=np.int64)
        self.ops = np.array(ops, dtype=np.int64).reshape(len(ops), 3)
        self.consts = np.array(consts, dtype=np.float64)


def compiled_rollout() -> Callable | None:
    """``_rollout_py`` compiled, or None without numba (or with ``STLC_JIT=0``)."""
    global _rollout, _run_program, _barriers
    if (_rollout is None and anchored_jit.jit_enabled() and cbf_jit.compiled_one() is not None
            and rnn_jit.compiled_step() is not None):  # (their helpers compiled: this loop calls them)
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        _run_program, _barriers = jit(_run_program), jit(_barriers)
        _rollout = jit(_rollout_py)
    return _rollout


def _run_program(ops, consts, q, registers):
    for i in range(ops.shape[0]):
        op, a, b = ops[i, 0], ops[i, 1], ops[i, 2]
        if op == _CONST:
            v = consts[i]
        elif op == _SIGNAL:
            v = q[a]
        elif op == _ADD:
            v = registers[a] + registers[b]
        elif op == _SUB:
            v = registers[a] - registers[b]
        elif op == _MUL:
            v = registers[a] * registers[b]
        elif op == _DIV:
            v = registers[a] / registers[b]
        elif op == _POW:
            v = registers[a] ** registers[b]
        elif op == _SQUARE:
            v = registers[a] * registers[a]
        elif op == _NEG:
            v = -registers[a]
        elif op == _MIN:
            v = registers[b] if registers[b] < registers[a] else registers[a]
        elif op == _MAX:
            v = registers[b] if registers[b] > registers[a] else registers[a]
        else:
            v = abs(registers[a])
        registers[i] = v


def _barriers(circles, sign, ix, iy, margin, ops, consts, roots, registers, q, out):
    """Every barrier's value at ``q`` into ``out``: the circles, then the expressions (as
    ``FloatBarriers.values``)."""
    L = circles.shape[0]
    cbf_jit._values(circles, sign, ix, iy, margin, q, out)
    if roots.shape[0]:
        _run_program(ops, consts, q, registers)
        for i in range(roots.shape[0]):
            out[L + i] = registers[roots[i]] - margin


def _rollout_py(first, rest, bias, head, head_bias, mean, inv_std, mid, half, memory,
                kind, h, A, B, lo, hi, circles, sign, ix, iy, margin, alphas, ops, consts, roots,
                states, k, start, K, u_first, controls, applied, memories, gates, scratch):
    """Steps ``start .. K - 1`` of a look-ahead from step ``k``: the reference ``controls[j - k]``
    (``u_first`` at ``j = k``, else the network on ``states[j]`` from ``memory``, its new memory
    into ``memories[j - k - 1]``), the clipped control into ``applied[j - k]`` and the next state
    into ``states[j + 1]``, while the clipped control passes the filter's check. Returns the first
    step that does not (its reference and memory made, nothing applied), or ``K``.

    ``scratch (4, max(n, m, barriers, registers))``: work rows."""
    n, m = states.shape[1], lo.shape[0]
    nb = circles.shape[0] + roots.shape[0]
    bq, bn, registers = scratch[0, :nb], scratch[1, :nb], scratch[2]
    u = np.empty(m)
    jac = np.zeros((0, 0))
    for j in range(start, K):
        q = states[j]
        if j == k:
            for i in range(m):
                u[i] = u_first[i]
        else:
            out = memories[j - k - 1]
            rnn_jit._step(first, rest, bias, head, head_bias, mean, inv_std, mid, half, q, memory, out, gates, u)
            memory = out
        for i in range(m):
            controls[j - k, i] = u[i]
        row = applied[j - k]
        for i in range(m):  # min(max(u, lo), hi) as Python's min and max pick
            v = u[i]
            v = lo[i] if lo[i] > v else v
            row[i] = hi[i] if hi[i] < v else v
        _barriers(circles, sign, ix, iy, margin, ops, consts, roots, registers, q, bq)
        nxt = scratch[3, :n]
        cbf_jit._step(kind, h, A, B, q, row, nxt, jac)
        _barriers(circles, sign, ix, iy, margin, ops, consts, roots, registers, nxt, bn)
        for i in range(nb):
            c = bn[i] - (1.0 - alphas[i]) * bq[i]
            if not (c >= 0 and math.isfinite(c)):
                return j
        for i in range(n):
            states[j + 1, i] = nxt[i]
    return K
