"""The robustness at a few fixed times, with its gradient, for the planner's small batches.

The reference solve maximises the robustness at time 0 (direct) or at a few window starts (MPC) of
short traces (case study 1: 21 samples) for 1-1000 candidate plans at once. There the torch graph
costs its dispatch, not its arithmetic: ~150 small operations forward and as many backward (2.6-4.2
ms an evaluation for 1-128 candidates, measured before this kernel existed). ``AnchoredKernel`` unrolls the formula at those times (the
"anchors") into a DAG of n-ary conjunctions over the predicates' samples: a disjunction is
``-conj(-x)``, a negation a sign on an edge, ``G[a, b]`` at t the conjunction of its operand at
``t + a .. t + b``, and so on, exactly as the semantics define them. Its gates are grouped by depth,
and each level runs as a handful of numpy operations on index tables built once: gather the
children, reduce per gate (``reduceat``), write the gates' values. The gradient is the reverse
sweep over the same tables. The cost is a few dozen numpy calls for any batch; where numba is
installed, two compiled loops over the same tables (``anchored_jit``) replace them.

What it covers: the standard and both AGM semantics, predicates affine in the signals (their
gradient is a constant matrix), every operator. Anything else (``smooth``, ``abs`` or ``x * y`` in a
predicate, a formula that unrolls to more than ``MAX_ANCHORED_EDGES`` edges) raises ``NotAnchored``
at construction, and the caller keeps the torch graph.

Agreement with the torch graph: values within 1e-12 (sums in another order; predicates as
``coefficients . signals + constant``); gradients are the graph's: AGM's by its formulas (a
conjunction's non-positive branch passes ``1/m`` to every value ``<= 0``, as torch's ``clamp`` does),
the standard semantics' to the minimum, split evenly among tied values as ``amin``'s.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..nesting import deep
from ..parse import ast
from ..parse.analysis import horizon
from . import anchored_jit
from .expression import NotAffine, affine_form
from .semantics import Agm, AgmUnshifted, Semantics, Standard
from .windows import past_window_bounds

__all__ = ["AnchoredKernel", "NotAnchored", "anchored_robustness", "MAX_ANCHORED_EDGES", "MAX_ANCHORED_WORK",
           "MAX_COMPILED_WORK"]

#: Unrolled formulas with more edges than this are not anchored (the tables would cost more than the graph).
MAX_ANCHORED_EDGES = 1 << 18

#: Batches whose traces times the kernel's edges exceed this run the torch graph, which is as fast
#: or faster there (measured: ``benchmarks/robustness.py --planner``; case study 1 at 21 samples
#: has 268 edges: the kernel up to about 2000 traces).
MAX_ANCHORED_WORK = 1 << 19

#: The same limit for the compiled sweeps (``anchored_jit``), faster than the graph on every batch
#: measured (case study 1: 1.8-2x at 3200 traces, ``benchmarks/robustness.py --planner``).
MAX_COMPILED_WORK = 1 << 20


#: Levels whose gates all have this many edges or fewer, as many each, reduce by strided slices.
UNROLL_FAN_IN = 8

#: Products (traces x samples x channels x predicates) up to this size go to matmul: OpenBLAS runs
#: a product of at most 65536 * 4 multiplications on the calling thread (interface/gemm.c).
SMALL_PRODUCT = 1 << 18


_NO_OFFSET = np.zeros((0, 0))


class NotAnchored(Exception):
    """The formula (or semantics) is outside what the anchored kernel covers."""


@dataclass(frozen=True)
class _Level:
    """The gates of one depth: ``children`` (edge -> slot), ``signs`` (edge -> +-1, None if all +1),
    ``starts`` (gate -> its first edge), ``counts`` (gate -> its number of edges), ``gate_of``
    (edge -> gate), and the slots ``first .. first + len(starts)`` the gates write."""

    children: np.ndarray
    signs: np.ndarray | None
    starts: np.ndarray
    counts: np.ndarray
    gate_of: np.ndarray
    first: int
    unique: bool  # no slot read twice in this level: the gradient scatters with one indexed add
    uniform: int | None  # every gate's number of edges where they are equal and at most UNROLL_FAN_IN

    @property
    def end(self) -> int:
        return self.first + len(self.starts)

    def reduce(self, op: np.ufunc, edges: np.ndarray) -> np.ndarray:
        """``op`` over each gate's edges (the last axis), in edge order: by strided slices where
        the level's gates have a few edges each (``reduceat`` costs per gate and row), else ``reduceat``."""
        c = self.uniform
        if c is None:
            return op.reduceat(edges, self.starts, axis=-1)
        if c == 1:
            return edges.copy()
        out = op(edges[..., 0::c], edges[..., 1::c])
        for k in range(2, c):
            op(out, edges[..., k::c], out=out)
        return out


class _Unroller:
    """The formula at given times as slots: predicate samples first (slot ``t * P + p``), then
    ``top`` and ``bottom``, then one slot per conjunction gate."""

    def __init__(self, predicates: dict[int, int], length: int):
        self.predicates = predicates  # id(node) -> predicate number
        self.length = length
        self.P = len(predicates)
        self.top = length * self.P
        self.bottom = self.top + 1
        self.gates: list[list[tuple[int, int]]] = []  # children (slot, sign) of each gate, slot numbers before levelling
        self.memo: dict[tuple[int, int], tuple[int, int]] = {}
        self.edges = 0

    def gate(self, children: list[tuple[int, int]], disj: bool) -> tuple[int, int]:
        """A reference ``(slot, sign)`` to the conjunction (or disjunction) of ``children``."""
        if len(children) == 1:
            return children[0]
        if disj:
            children = [(slot, -sign) for slot, sign in children]
        self.edges += len(children)
        if self.edges > MAX_ANCHORED_EDGES:
            raise NotAnchored(f"the formula unrolled at these times has more than {MAX_ANCHORED_EDGES} edges")
        self.gates.append(children)
        return self.bottom + len(self.gates), -1 if disj else 1

    def constant(self, value: bool) -> tuple[int, int]:
        return (self.top, 1) if value else (self.bottom, 1)

    def at(self, node: ast.Node, t: int) -> tuple[int, int]:
        key = (id(node), t)
        ref = self.memo.get(key)
        if ref is None:
            ref = self.memo[key] = self._at(node, t)
        return ref

    def _held(self, right: ast.Node, t: int, left: list[tuple[int, int]]) -> tuple[int, int]:
        """``right`` at ``t`` and the conjunction of ``left`` (one term of until and since)."""
        here = self.at(right, t)
        return self.gate([here, self.gate(left, disj=False)], disj=False) if left else here

    def _at(self, node: ast.Node, t: int) -> tuple[int, int]:
        f = self.at
        if isinstance(node, ast.Ref):
            return f(node.body, t)
        if isinstance(node, ast.Predicate):
            return t * self.P + self.predicates[id(node)], 1
        if isinstance(node, ast.BoolConst):
            return self.constant(node.value)
        if isinstance(node, ast.Not):
            slot, sign = f(node.operand, t)
            return slot, -sign
        if isinstance(node, (ast.And, ast.Or)):
            return self.gate([f(o, t) for o in node.operands], isinstance(node, ast.Or))
        if isinstance(node, ast.Implies):
            slot, sign = f(node.left, t)
            return self.gate([(slot, -sign), f(node.right, t)], disj=True)
        if isinstance(node, ast.Iff):
            (sa, ga), (sb, gb) = f(node.left, t), f(node.right, t)
            one = self.gate([(sa, -ga), (sb, gb)], disj=True)
            two = self.gate([(sb, -gb), (sa, ga)], disj=True)
            return self.gate([one, two], disj=False)
        if isinstance(node, (ast.Always, ast.Eventually)):
            lo, hi = node.interval.lo, node.interval.hi
            last = t + hi if hi is not None else self.length - 1 - horizon(node.operand)
            return self.gate([f(node.operand, s) for s in range(t + lo, last + 1)], isinstance(node, ast.Eventually))
        if isinstance(node, (ast.Historically, ast.Once)):
            conj = isinstance(node, ast.Historically)
            lo, hi = past_window_bounds(node.interval.lo, node.interval.hi, self.length - horizon(node.operand))
            if lo is None or t - lo < 0:  # the window lies before the trace: the conjunction of nothing
                return self.constant(conj)
            start = 0 if hi is None else max(0, t - hi)
            return self.gate([f(node.operand, s) for s in range(start, t - lo + 1)], not conj)
        if isinstance(node, ast.Next):
            return f(node.operand, t + 1)
        if isinstance(node, ast.Prev):
            return self.constant(True) if t == 0 else f(node.operand, t - 1)
        if isinstance(node, ast.Until):  # right at t + k while left holds on t .. t + k - 1
            lo, hi = node.interval.lo, node.interval.hi
            if hi is None:  # to the end of the trace: as far as both sides are defined
                hi = self.length - 1 - max(horizon(node.left), horizon(node.right)) - t
            return self.gate([self._held(node.right, t + k, [f(node.left, s) for s in range(t, t + k)])
                              for k in range(lo, hi + 1)], disj=True)
        if isinstance(node, ast.Since):  # right at t - k while left has held on t - k + 1 .. t
            width = self.length - max(horizon(node.left), horizon(node.right))
            lo, hi = past_window_bounds(node.interval.lo, node.interval.hi, width)
            last = t if hi is None else min(hi, t)
            if lo is None or lo > last:  # no sample far enough back: the disjunction of nothing
                return self.constant(False)
            return self.gate([self._held(node.right, t - k, [f(node.left, s) for s in range(t - k + 1, t + 1)])
                              for k in range(lo, last + 1)], disj=True)
        raise NotAnchored(f"the operator {type(node).__name__}")


class AnchoredKernel:
    """``formula`` at the times ``anchors`` of traces of ``length`` samples: values and gradients.

    ``forward(x)`` takes float64 traces ``(N, length, n)`` (channels in ``index``'s order) and an
    optional ``offset (length, P)`` added to the predicates (the planner's tightening; ``predicates``
    gives their order) and returns ``(values (N, len(anchors)), tape)``; ``backward(tape, g)`` the
    gradient ``(N, length, n)`` of ``sum(g * values)``.
    """

    def __init__(self, formula: ast.Node, semantics: Semantics, index: Mapping[str, int], length: int,
                 anchors: Sequence[int], scale: Mapping[int, float] | None = None):
        if type(semantics) is Standard:
            self.shift: float | None = None
        elif type(semantics) in (Agm, AgmUnshifted):
            self.shift = 1.0 if semantics.shifted else 0.0
        else:
            raise NotAnchored(f"the {semantics.describe()} semantics")
        self.semantics = semantics
        self.length = length
        self.anchors = tuple(int(a) for a in anchors)
        if any(a < 0 or a >= length - horizon(formula) for a in self.anchors):
            raise ValueError(f"anchors {self.anchors} outside the {length - horizon(formula)} times a trace of "
                             f"{length} samples has")
        self.predicates, self.coefficients, self.constants = self._predicates(formula, index, scale or {})
        self._build(formula)

    @staticmethod
    def _predicates(formula: ast.Node, index: Mapping[str, int], scale: Mapping[int, float]):
        """The predicates in order, and their affine forms: ``value = coefficients[:, p] . x + constants[p]``."""
        nodes: dict[int, ast.Predicate] = {}
        for n in ast.walk(formula):
            if isinstance(n, ast.Predicate):
                nodes.setdefault(id(n), n)
        coefficients = np.zeros((len(index), len(nodes)))
        constants = np.zeros(len(nodes))
        for p, node in enumerate(nodes.values()):
            try:
                coef, const = affine_form(ast.BinOp("-", node.left, node.right))
            except NotAffine as exc:
                raise NotAnchored(f"a predicate that is not affine ({exc.why})") from None
            sign = 1.0 if node.op in (">=", ">") else -1.0
            divide = scale.get(id(node), 1.0)
            for name, c in coef.items():
                coefficients[index[name], p] = sign * c / divide
            constants[p] = sign * const / divide
        return tuple(nodes.values()), coefficients, constants

    @deep
    def _build(self, formula: ast.Node) -> None:
        order = {id(n): p for p, n in enumerate(self.predicates)}
        u = _Unroller(order, self.length)
        roots = [u.at(formula, t) for t in self.anchors]
        leaves = u.bottom + 1
        depth = np.zeros(leaves + len(u.gates), dtype=np.int64)
        for g, children in enumerate(u.gates):  # gates are made after their children: one pass
            depth[leaves + g] = 1 + max(depth[slot] for slot, _ in children)
        order_gates = sorted(range(len(u.gates)), key=lambda g: depth[leaves + g])
        renumber = np.arange(leaves + len(u.gates))
        for new, g in enumerate(order_gates):
            renumber[leaves + g] = leaves + new
        self.slots = leaves + len(u.gates)
        self.levels: list[_Level] = []
        gate_depths = np.array([depth[leaves + g] for g in order_gates], dtype=np.int64)
        position = 0
        for d in range(1, int(depth.max(initial=0)) + 1):
            gates = order_gates[position: int(np.searchsorted(gate_depths, d, side="right"))]
            children = [c for g in gates for c in u.gates[g]]
            counts = np.array([len(u.gates[g]) for g in gates], dtype=float)
            slots = renumber[[c[0] for c in children]]
            signs = np.array([c[1] for c in children], dtype=float)
            self.levels.append(_Level(
                children=slots, signs=None if (signs > 0).all() else signs,
                starts=np.concatenate([[0], np.cumsum(counts[:-1])]).astype(np.int64), counts=counts,
                gate_of=np.repeat(np.arange(len(gates)), counts.astype(np.int64)),
                first=leaves + position, unique=len(np.unique(slots)) == len(slots),
                uniform=int(counts[0]) if len(counts) and (counts == counts[0]).all()
                and counts[0] <= UNROLL_FAN_IN else None))
            position += len(gates)
        self.edges = u.edges  #: the unrolled formula's size: a forward pass reads this many values per trace
        self.root_slots = renumber[[r[0] for r in roots]]
        self.root_signs = np.array([r[1] for r in roots], dtype=float)
        self._unique_roots = len(set(self.root_slots.tolist())) == len(self.root_slots)
        self.top, self.bottom = u.top, u.bottom
        # the levels as one table for the compiled sweeps (anchored_jit): gates in slot order
        counts = np.concatenate([lv.counts for lv in self.levels] + [np.zeros(0)]).astype(np.int64)
        self._gates = (
            np.concatenate([lv.children for lv in self.levels] + [np.zeros(0)]).astype(np.int64),
            np.concatenate([np.ones(len(lv.children)) if lv.signs is None else lv.signs for lv in self.levels]
                           + [np.zeros(0)]),
            np.cumsum(counts) - counts,  # each gate's first edge: the gates' edges follow one another
            counts,
            leaves,
            np.array([lv.first - leaves for lv in self.levels] + [self.slots - leaves], dtype=np.int64),
        )
        self._mode = 0 if self.shift is None else (2 if self.shift else 1)
        # the coefficients' nonzeros by predicate (the leaves) and by channel (their gradient)
        chan, pred = np.nonzero(self.coefficients)
        by_p = np.lexsort((chan, pred))
        self._by_predicate = (np.searchsorted(pred[by_p], np.arange(self.coefficients.shape[1] + 1)).astype(np.int64),
                              chan[by_p].astype(np.int64), self.coefficients[chan[by_p], pred[by_p]].copy())
        by_c = np.lexsort((pred, chan))
        self._by_channel = (np.searchsorted(chan[by_c], np.arange(self.coefficients.shape[0] + 1)).astype(np.int64),
                            pred[by_c].astype(np.int64), self.coefficients[chan[by_c], pred[by_c]].copy())
        #: whether forward and backward run the compiled sweeps (``STLC_JIT``, numba); else numpy levels
        self.compiled = anchored_jit.jit_enabled()

    # -- evaluation
    def forward(self, x: np.ndarray, offset: np.ndarray | None = None) -> tuple[np.ndarray, tuple]:
        N = x.shape[0]
        values = np.empty((N, self.slots))
        if self.compiled:
            children, signs, starts, counts, first, _ = self._gates
            saved = np.empty((N, len(starts)))
            out = np.empty((N, len(self.anchors)))
            anchored_jit.evaluate(np.ascontiguousarray(x, dtype=np.float64), self.coefficients, self.constants,
                                  _NO_OFFSET if offset is None else np.ascontiguousarray(offset, dtype=np.float64),
                                  *self._by_predicate, float(self.semantics.top), float(self.semantics.bottom), children, signs, starts,
                                  counts, first, self.root_slots, self.root_signs, self._mode, values, saved, out)
            return out, (N, values, saved)
        leaves = values[:, : self.top].reshape(N, self.length, -1)  # a view: the predicates' slots
        self._leaves(x, leaves)
        leaves += self.constants
        if offset is not None:
            leaves += offset
        values[:, self.top] = self.semantics.top
        values[:, self.bottom] = self.semantics.bottom
        with np.errstate(all="ignore"):
            tape = [self._level_forward(level, values) for level in self.levels]
        out = values[:, self.root_slots] * self.root_signs
        return out, (N, values, tape)

    def _leaves(self, x: np.ndarray, out: np.ndarray) -> None:
        """``out (N, T, P) = x (N, T, n) . coefficients``."""
        _matmul_rows(x, self.coefficients, out)

    def _level_forward(self, level: _Level, values: np.ndarray):
        """One level's gates written into ``values``; returns what its gradient needs."""
        v = values.take(level.children, axis=1)
        if level.signs is not None:
            v *= level.signs
        gates = values[:, level.first:level.end]
        if self.shift is None:
            gates[...] = level.reduce(np.minimum, v)
            return v, gates  # a view: the level's slots are written once
        # one reduction for the statistics of every gate: min(r, 0), log(max(r, 0)) (log1p where
        # shifted) and, shifted, the count of r <= 0, stacked
        stats = np.empty((3 if self.shift else 2, *v.shape))
        np.minimum(v, 0.0, out=stats[0])
        np.maximum(v, 0.0, out=stats[1])
        if self.shift:  # (prod (1 + r))^(1/m) - 1 by log1p and expm1, as the graph computes it
            np.log1p(stats[1], out=stats[1])
            np.less_equal(v, 0.0, out=stats[2])
        else:
            np.log(stats[1], out=stats[1])
        sums = level.reduce(np.add, stats)
        sums[:2] /= level.counts  # means, divided as the graph's
        if self.shift:
            geometric = np.expm1(sums[1])
            nonpositive = sums[2] > 0
            gates[...] = np.where(nonpositive, sums[0], geometric)
            geometric += 1.0
            geometric[nonpositive] = 0.0
            return v, geometric  # d/dr_i = this / (m (1 + r_i))
        # (prod r)^(1/m) and (1/m) sum min(r, 0): log(0) = -inf makes the first 0 wherever some
        # r <= 0, and the second is 0 wherever none is, so that their sum is the conjunction
        geometric = np.exp(sums[1], out=sums[1])
        np.add(sums[0], geometric, out=gates)
        return v, geometric  # d/dr_i = this / (m r_i)

    def backward(self, tape: tuple, g: np.ndarray) -> np.ndarray:
        """The gradient ``(N, length, n)`` of ``sum(g * values)`` at the traces of ``tape``."""
        N, values, levels = tape
        if isinstance(levels, np.ndarray):  # the compiled forward's saved factors: the compiled sweep
            children, signs, starts, counts, first, bounds = self._gates
            grad = np.empty((N, self.slots))
            result = np.empty((N, self.length, self.coefficients.shape[0]))
            anchored_jit.gradient(values, levels, np.ascontiguousarray(g, dtype=np.float64), self.coefficients,
                                  *self._by_channel, children, signs, starts, counts, first, bounds, self.root_slots, self.root_signs,
                                  self._mode, grad, result)
            return result
        grad = np.zeros((N, self.slots))
        if self._unique_roots:
            grad[:, self.root_slots] = g * self.root_signs
        else:
            np.add.at(grad, (slice(None), self.root_slots), g * self.root_signs)
        with np.errstate(all="ignore"):
            for level, (v, saved) in zip(reversed(self.levels), reversed(levels)):
                upstream = grad[:, level.first: level.end]
                if self.shift is None:  # to the minimum, split evenly among ties (as torch's amin)
                    tied = v == saved.take(level.gate_of, axis=1)
                    ties = level.reduce(np.add, tied.astype(float))
                    edge = np.where(tied, (upstream / ties).take(level.gate_of, axis=1), 0.0)
                else:  # a positive r_i: scale / (m (shift + r_i)); r_i <= 0 (its gate's value is the
                    # negative part): 1/m, as torch's clamp passes it
                    per_gate = np.empty((2, *upstream.shape))
                    np.divide(upstream, level.counts, out=per_gate[1])
                    np.multiply(per_gate[1], saved, out=per_gate[0])
                    both = per_gate.take(level.gate_of, axis=2)
                    edge = both[1]
                    np.divide(both[0], v + self.shift if self.shift else v, out=edge, where=v > 0)
                if level.signs is not None:
                    edge *= level.signs
                if level.unique:
                    grad[:, level.children] += edge
                else:
                    np.add.at(grad, (slice(None), level.children), edge)
        leaves = grad[:, : self.top].reshape(N, self.length, -1)
        out = np.empty((N, self.length, self.coefficients.shape[0]))
        _matmul_rows(leaves, self.coefficients.T, out)
        return out


def _matmul_rows(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = a @ b`` for ``a (N, T, k)``, in blocks of rows of under ``SMALL_PRODUCT``
    multiplications each: OpenBLAS runs products that small on the calling thread (its own threads
    would oversubscribe a busy machine and the synthesizer's worker processes). Each block is one
    product of ``(rows * T, k)`` by ``(k, P)``: a stacked product calls BLAS once per trace, which
    costs more than the arithmetic at these sizes (about 3x for case study 2's 800 x 5 x 2 x 8), and
    numpy's einsum about 3x more again."""
    N, T, k = a.shape
    P = b.shape[1]
    if out.size == 0 or k == 0:  # no predicates, or predicates of no signal (constants): nothing to sum
        out[...] = 0.0
        return
    rows = max(1, SMALL_PRODUCT // max(T * k * P, 1))
    for start in range(0, N, rows):
        block, target = a[start:start + rows], out[start:start + rows]
        flat = _flat(target)
        if flat is not None:
            np.matmul(block.reshape(-1, k), b, out=flat)
        else:  # a strided view (the kernel's predicate slots): written from a contiguous product
            target[...] = (block.reshape(-1, k) @ b).reshape(target.shape)


def _flat(x: np.ndarray) -> np.ndarray | None:
    """``x (N, T, P)`` as an ``(N * T, P)`` view of the same memory, or None where its strides
    do not allow one."""
    view = x.view()
    try:
        view.shape = (-1, x.shape[-1])
    except AttributeError:
        return None
    return view


class _Anchored(torch.autograd.Function):
    """The kernel as a torch function of the trace (CPU float64), differentiable once; ``first``:
    the values at the first anchor alone, ``(N,)`` (no select operation for torch to run and undo)."""

    @staticmethod
    def forward(ctx, trace: torch.Tensor, kernel: AnchoredKernel, offset: np.ndarray | None,
                first: bool) -> torch.Tensor:
        values, tape = kernel.forward(trace.detach().numpy(), offset)
        ctx.kernel, ctx.first = kernel, first
        if first:  # one value per trace: its gradient now (the reverse sweep with g = 1), scaled later
            g = np.zeros((values.shape[0], len(kernel.anchors)))
            g[:, 0] = 1.0
            ctx.jacobian = torch.from_numpy(kernel.backward(tape, g))
        else:
            ctx.tape = tape
        return torch.from_numpy(values[:, 0] if first else values)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        if ctx.first:
            return ctx.jacobian * grad[:, None, None], None, None, None
        return torch.from_numpy(ctx.kernel.backward(ctx.tape, grad.detach().numpy())), None, None, None


def anchored_robustness(kernel: AnchoredKernel, trace: torch.Tensor, offset: np.ndarray | None = None,
                        first: bool = False) -> torch.Tensor:
    """``(N, len(anchors))`` (``(N,)``, the first anchor's, where ``first``): the kernel's values at a
    CPU float64 trace ``(N, length, n)``, with torch gradients (a kernel evaluation forward, one
    reverse sweep backward)."""
    if trace.requires_grad and torch.is_grad_enabled():
        return _Anchored.apply(trace, kernel, offset, first)
    values, _ = kernel.forward(trace.detach().numpy(), offset)
    return torch.from_numpy(values[:, 0] if first else values)
