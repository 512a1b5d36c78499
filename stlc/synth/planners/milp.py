"""The exact planner (method ``milp``): the standard robustness as a mixed-integer linear program.

For linear dynamics ``q' = A q + B u`` and predicates affine in the states and the controls
(inputs, under the zero-order hold of ``reference.SignalMap``: the sample at step ``t`` is
``u_t``, the last one holds ``u_{K-1}``), the plan that
maximises the standard (min/max) robustness of the whole trajectory is the solution of a MILP.
The formula is put in negation normal form on the fly (negations pushed to the predicates), so
every operator is a monotone ``min`` or ``max`` of sub-formula values at given steps. Two encodings:

- ``fewer`` (default; Kurtz & Lin, "Mixed-integer programming for signal temporal logic with
  fewer binary variables", IEEE L-CSS 2022): since the objective maximises the robustness and
  every operator is monotone, a value only needs upper bounds: a conjunction ``r <= c_i`` (no
  binary), a disjunction ``r <= c_i + M_i (1 - z_i)``, ``sum z_i = 1`` (one binary per operand).
  At the optimum the root value is the exact robustness of the plan.
- ``bigm`` (Raman et al., "Model predictive control with signal temporal logic specifications",
  CDC 2014): every min and max encoded exactly, both sides, one binary per operand.

The big-M constants are not guesses: each value carries an interval computed from the reachable
box of the states (interval arithmetic on ``A``, ``B`` and the control box, intersected with the
scenario's ``[bounds]``), so ``M_i = hi(r) - lo(c_i)`` is exact for every feasible plan.
Constants fold: values at steps already in the history are numbers, ``true``/``false`` and
empty past windows are infinities that drop out of a min or max, and the running minimum of
``until``'s left operand is shared between its candidate switching times (O(T) values, not O(T^2)).

The problem is written with cvxpy and solved by HiGHS (open source, no licence) unless another
installed cvxpy MILP solver is named. A result carries the achieved robustness (recomputed from
the returned trajectory by the compiled standard semantics), the solver's upper bound on the best
achievable robustness (the certificate), their gap and the solver's status.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ...compile import compile as compile_spec
from ...compile.expression import NotAffine, affine_form as expression_affine_form
from ...errors import Diagnostic, StlSynthError
from ...nesting import deep
from ...parse import ast
from ...parse.check import Spec
from ..dynamics import Dynamics
from ..methods import Plan
from .reference import SignalMap, require_bounded, synth_error
from ..scenario import MilpSettings, Scenario

__all__ = ["MilpResult", "MilpPlanner", "milp_planner", "solve_milp", "check_milp", "affine_form", "reachable_boxes",
           "dynamics_rollout", "bounds_array", "linearisation", "solve_linearised", "refine_margin", "Refinement",
           "ENCODINGS"]

ENCODINGS = ("fewer", "bigm")
#: How each solver takes a time limit (seconds) and a relative gap; others run without them.
_SOLVER_OPTIONS = {
    # (not HiGHS's 'threads': it can be set only before the first solve of a process)
    "HIGHS": lambda limit, gap: {"time_limit": float(limit), "mip_rel_gap": float(gap), "random_seed": 0,
                                 "output_flag": False},
    "GUROBI": lambda limit, gap: {"TimeLimit": float(limit), "MIPGap": float(gap), "Threads": 1, "Seed": 0},
    "SCIP": lambda limit, gap: {"scip_params": {"limits/time": float(limit), "limits/gap": float(gap)}},
    "CBC": lambda limit, gap: {"maximumSeconds": int(math.ceil(limit)), "allowableFractionGap": float(gap)},
    "CPLEX": lambda limit, gap: {"cplex_params": {"timelimit": float(limit), "mip.tolerances.mipgap": float(gap)}},
}


def _not_linear(node: ast.Node, spec: Spec, why: str) -> StlSynthError:
    span = node.span
    return StlSynthError(Diagnostic(
        "synth", f"method milp needs predicates affine in the signals; {why} (use --method direct, which "
        "takes any predicate)", span.file if span else spec.filename, span.line if span else 1,
        span.column if span else 1))


def affine_form(node: ast.Node, spec: Spec) -> tuple[dict[str, float], float]:
    """``node`` (a resolved arithmetic expression) as ``(coefficients by signal, constant)``, or an
    error naming the first part that is not affine."""
    try:
        return expression_affine_form(node)
    except NotAffine as exc:
        raise _not_linear(exc.node, spec, exc.why) from None


@dataclass(frozen=True)
class MilpResult:
    """One solve: the plan, what it achieves, and the solver's certificate.

    ``robustness`` is the standard robustness of ``states`` (compiled semantics, not the solver's
    number); ``objective`` the MILP's own value of it; ``bound`` an upper bound on the robustness
    of any admissible plan (``inf`` when the solver gives none); ``gap = bound - robustness``.
    """

    states: np.ndarray  # (K + 1, n)
    controls: np.ndarray  # (K, m); the first k are the history's when re-planned at step k
    robustness: float
    objective: float
    bound: float
    gap: float
    status: str  # optimal | time_limit | infeasible | error
    solver: str
    seconds: float
    binaries: int
    variables: int
    constraints: int
    nodes: int | None = None

    def to_json(self) -> dict[str, Any]:
        num = lambda v: v if v is None or math.isfinite(v) else str(v)  # noqa: E731
        return {"robustness": num(self.robustness), "objective": num(self.objective), "bound": num(self.bound),
                "gap": num(self.gap), "status": self.status, "solver": self.solver, "seconds": self.seconds,
                "binaries": self.binaries, "variables": self.variables, "constraints": self.constraints,
                "nodes": self.nodes}


@dataclass(frozen=True)
class _Affine:
    """``sum coefs[i] w_i + const`` over the program's continuous variables ``w``."""

    coefs: dict[int, float]
    const: float


@dataclass
class _Value:
    """A sub-formula's value at one step: a number (``expr`` a float) or an affine form of the
    variables, with bounds ``lo <= value <= hi`` valid for every admissible plan."""

    expr: float | _Affine
    lo: float
    hi: float
    at: float = math.nan  #: its value at the plan being refined (``_Samples.plan_*``), nan without one

    def __post_init__(self) -> None:
        if not isinstance(self.expr, _Affine):
            self.at = float(self.expr)

    @property
    def constant(self) -> bool:
        return not isinstance(self.expr, _Affine)


class MilpProgram:
    """A MILP in matrix form, built row by row: continuous variables ``w`` with bounds, binaries
    ``z``, rows ``G_w w + G_z z <= h`` and ``E_w w + E_z z = e``, and an objective to maximise.

    Built directly as sparse matrices (cvxpy then sees four matrix constraints instead of thousands
    of scalar ones, which made its compilation cost more than the solve)."""

    def __init__(self) -> None:
        self.lower: list[float] = []
        self.upper: list[float] = []
        self.binaries = 0
        self.rows: list[tuple[dict[int, float], dict[int, float], float]] = []
        self.equalities: list[tuple[dict[int, float], dict[int, float], float]] = []

    def continuous(self, count: int = 1, lower: float = -math.inf, upper: float = math.inf) -> int:
        """The index of the first of ``count`` new continuous variables."""
        first = len(self.lower)
        self.lower += [lower] * count
        self.upper += [upper] * count
        return first

    def binary(self, count: int) -> int:
        first = self.binaries
        self.binaries += count
        return first

    def leq(self, w: dict[int, float], z: dict[int, float], rhs: float) -> None:
        self.rows.append((w, z, rhs))

    def eq(self, w: dict[int, float], z: dict[int, float], rhs: float) -> None:
        self.equalities.append((w, z, rhs))

    @staticmethod
    def _matrices(rows, n_w: int, n_z: int):
        import scipy.sparse as sp

        def build(which: int, width: int):
            ri, ci, vals = [], [], []
            for r, row in enumerate(rows):
                for c, v in row[which].items():
                    ri.append(r)
                    ci.append(c)
                    vals.append(v)
            return sp.csr_matrix((vals, (ri, ci)), shape=(len(rows), width))

        return build(0, n_w), build(1, max(n_z, 1)), np.array([r[2] for r in rows], dtype=float)

    def solve(self, objective: _Affine | None, settings: MilpSettings) -> tuple[Any, np.ndarray | None, Any]:
        """Maximise ``objective`` (None: feasibility); ``(cvxpy problem, w or None, solver info)``."""
        import cvxpy as cp

        n_w, n_z = len(self.lower), self.binaries
        w = cp.Variable(n_w)
        z = cp.Variable(max(n_z, 1), boolean=True)
        constraints = []
        for rows, make in ((self.rows, lambda a, b: a <= b), (self.equalities, lambda a, b: a == b)):
            if rows:
                Gw, Gz, h = self._matrices(rows, n_w, n_z)
                constraints.append(make(Gw @ w + Gz @ z, h))
        lower, upper = np.array(self.lower), np.array(self.upper)
        for values, side in ((lower, 1), (upper, -1)):
            idx = np.flatnonzero(np.isfinite(values))
            if idx.size:
                constraints.append(side * w[idx] >= side * values[idx])
        if objective is None:
            goal = cp.Minimize(0)
        else:
            c = np.zeros(n_w)
            for i, v in objective.coefs.items():
                c[i] += v
            goal = cp.Maximize(c @ w + objective.const)
        problem = cp.Problem(goal, constraints)
        options = _SOLVER_OPTIONS.get(settings.solver, lambda limit, gap: {})(settings.time_limit, settings.gap)
        try:
            with _quiet_stdout(), warnings.catch_warnings():  # HiGHS prints a banner on stdout from C++
                warnings.simplefilter("ignore", UserWarning)  # cvxpy's 'may be inaccurate': the status says it
                problem.solve(solver=settings.solver, **options)
        except cp.error.SolverError as exc:
            raise synth_error(f"the MILP solver {settings.solver} failed: {exc}") from None
        except ValueError as exc:  # cvxpy: "Cannot unpack invalid solution" (a status it cannot read, as on overflow)
            raise synth_error(f"the MILP solver {settings.solver} returned no usable solution ({str(exc)[:80]}); "
                              "are the model's numbers within a few orders of magnitude?") from None
        info = problem.solver_stats.extra_stats if problem.solver_stats is not None else None
        return problem, (None if w.value is None else np.asarray(w.value, dtype=float)), info


def _solve_lp(program: "MilpProgram", objective: _Affine) -> np.ndarray | None:
    """Maximise ``objective`` over a program without binaries (HiGHS through scipy: no modelling
    layer to compile, milliseconds for a plan's program); the optimal ``w``, or None."""
    from scipy.optimize import linprog

    n_w = len(program.lower)
    c = np.zeros(n_w)
    for i, v in objective.coefs.items():
        c[i] -= v
    parts = {}
    for name, rows in (("ub", program.rows), ("eq", program.equalities)):
        if rows:
            Gw, _, h = MilpProgram._matrices(rows, n_w, 0)
            parts[f"A_{name}"], parts[f"b_{name}"] = Gw, h
    bounds = np.column_stack([program.lower, program.upper])
    bounds = [(None if not math.isfinite(lo) else lo, None if not math.isfinite(hi) else hi) for lo, hi in bounds]
    result = linprog(c, bounds=bounds, method="highs", **parts)
    return np.asarray(result.x, dtype=float) if result.status == 0 and result.x is not None else None


@dataclass(frozen=True)
class _Samples:
    """What a predicate reads at step ``t``: states that are numbers up to step ``k`` (the history)
    and variables after it; controls that are numbers before ``k`` and variables from ``k`` to
    ``K - 1`` (step ``K`` holds ``u_{K-1}``)."""

    history: np.ndarray  # (k + 1, n)
    history_controls: np.ndarray  # (k, m)
    state_var: Any  # (t, j) -> the variable of state j at step t > k
    control_var: Any  # (t, j) -> the variable of control j at step k <= t < K
    boxes: np.ndarray  # (K + 1, n, 2): bounds of each state at each step
    u_low: np.ndarray  # (m,)
    u_high: np.ndarray
    K: int
    #: a plan's trajectory ``(K + 1, n)`` and controls ``(K, m)``: every value then carries its value
    #: there, and each disjunction is replaced by its operand that is largest there (``refine_margin``)
    plan_states: np.ndarray | None = None
    plan_controls: np.ndarray | None = None


class _Encoder:
    """The robustness of one spec at step 0 as rows of a ``MilpProgram`` over ``_Samples``."""

    def __init__(self, spec: Spec, signal_state: dict[str, int], signal_control: dict[str, int],
                 program: MilpProgram, samples: _Samples, encoding: str):
        self.spec = spec
        self.signal_state = signal_state
        self.signal_control = signal_control
        self.program = program
        self.samples = samples
        self.exact = encoding == "bigm"
        self._memo: dict[tuple[int, int, bool], _Value] = {}
        self._forms: dict[int, tuple[np.ndarray, float]] = {}

    # -- predicates
    def _form(self, node: ast.Predicate) -> tuple[np.ndarray, np.ndarray, float]:
        """The predicate's robustness ``a . q + b . u + c`` in the states and controls."""
        got = self._forms.get(id(node))
        if got is None:
            coef, const = affine_form(ast.BinOp("-", node.left, node.right), self.spec)
            if node.op in ("<", "<="):
                coef, const = {k: -v for k, v in coef.items()}, -const
            a = np.zeros(self.samples.boxes.shape[1])
            b = np.zeros(self.samples.u_low.shape[0])
            for name, v in coef.items():
                if name in self.signal_state:
                    a[self.signal_state[name]] += v
                else:
                    b[self.signal_control[name]] += v
            got = self._forms[id(node)] = (a, b, const)
        return got

    def _predicate(self, node: ast.Predicate, t: int, neg: bool) -> _Value:
        a, b, c = self._form(node)
        if neg:
            a, b, c = -a, -b, -c
        S = self.samples
        k = S.history.shape[0] - 1
        tc = min(t, S.K - 1)  # the zero-order hold: the last sample holds the last control
        const = float(c)
        if t <= k:
            const += float(a @ S.history[t])
        if b.any() and tc < k:
            const += float(b @ S.history_controls[tc])
        coefs: dict[int, float] = {}
        lo = hi = const
        if t > k and a.any():
            box_lo, box_hi = S.boxes[t, :, 0], S.boxes[t, :, 1]
            lo += float(np.where(a > 0, a * box_lo, a * box_hi).sum())
            hi += float(np.where(a > 0, a * box_hi, a * box_lo).sum())
            coefs.update({S.state_var(t, int(j)): float(a[j]) for j in np.flatnonzero(a)})
        if tc >= k and b.any():
            lo += float(np.where(b > 0, b * S.u_low, b * S.u_high).sum())
            hi += float(np.where(b > 0, b * S.u_high, b * S.u_low).sum())
            coefs.update({S.control_var(tc, int(j)): float(b[j]) for j in np.flatnonzero(b)})
        if not coefs:
            return _Value(const, const, const)
        at = math.nan
        if S.plan_states is not None:
            at = float(c + a @ S.plan_states[t] + (b @ S.plan_controls[tc] if b.any() else 0.0))
        return _Value(_Affine(coefs, const), lo, hi, at)

    # -- min and max
    def combine(self, kind: str, values: list[_Value]) -> _Value:
        """``min`` or ``max`` of ``values``: constants folded, one variable otherwise."""
        identity = math.inf if kind == "min" else -math.inf
        pick = min if kind == "min" else max
        consts = [v.expr for v in values if v.constant]
        if -identity in consts:
            return _Value(-identity, -identity, -identity)
        keep = [v for v in values if not v.constant]
        finite = [c for c in consts if c != identity]
        if not keep:
            c = pick(finite) if finite else identity
            return _Value(c, c, c)
        refining = self.samples.plan_states is not None
        if finite and not (refining and kind == "min"):
            # (refining a plan, a conjunction's numbers, fixed by the history, are left out: they
            # would cap the objective, and every plan reaching the cap would be an optimum, however
            # thin its margin on what the plan decides)
            c = pick(finite)
            keep.append(_Value(c, c, c))
        if len(keep) == 1:
            return keep[0]
        if kind == "max" and refining:
            # refining a plan: the disjunction as its operand that is largest at the plan (its
            # lower bound, exact there; the program is then a linear one)
            return max(keep, key=lambda v: v.at)
        lo, hi = pick(v.lo for v in keep), pick(v.hi for v in keep)
        prog = self.program
        r = prog.continuous(1, lo, hi)

        def parts(v: _Value, sign: float) -> tuple[dict[int, float], float]:
            """``sign * v`` as (coefficients, constant)."""
            if v.constant:
                return {}, sign * float(v.expr)
            return {i: sign * c for i, c in v.expr.coefs.items()}, sign * v.expr.const

        def plus(coefs: dict[int, float], index: int, value: float) -> dict[int, float]:
            out = dict(coefs)
            out[index] = out.get(index, 0.0) + value
            return out

        if kind == "min":
            for v in keep:  # r <= v
                coefs, const = parts(v, -1.0)
                prog.leq(plus(coefs, r, 1.0), {}, -const)
            if self.exact:  # r >= v_i - (hi_i - lo) (1 - z_i), one z_i = 1
                z = prog.binary(len(keep))
                for i, v in enumerate(keep):
                    M = v.hi - lo
                    coefs, const = parts(v, 1.0)
                    prog.leq(plus(coefs, r, -1.0), {z + i: M}, M - const)
                prog.eq({}, {z + i: 1.0 for i in range(len(keep))}, 1.0)
        else:
            z = prog.binary(len(keep))
            for i, v in enumerate(keep):  # r <= v_i + (hi - lo_i) (1 - z_i)
                M = hi - v.lo
                coefs, const = parts(v, -1.0)
                prog.leq(plus(coefs, r, 1.0), {z + i: M}, M - const)
            prog.eq({}, {z + i: 1.0 for i in range(len(keep))}, 1.0)
            if self.exact:
                for v in keep:  # r >= v
                    coefs, const = parts(v, 1.0)
                    prog.leq(plus(coefs, r, -1.0), {}, -const)
        return _Value(_Affine({r: 1.0}, 0.0), lo, hi, pick(v.at for v in keep))

    # -- formulas
    def value(self, node: ast.Node, t: int, neg: bool = False) -> _Value:
        """The robustness of ``node`` (of ``not node`` when ``neg``) at step ``t``."""
        key = (id(node), t, neg)
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = self._value(node, t, neg)
        return got

    def _value(self, node: ast.Node, t: int, neg: bool) -> _Value:
        conj, disj = ("max", "min") if neg else ("min", "max")
        v = self.value
        if isinstance(node, ast.Ref):
            return v(node.body, t, neg)
        if isinstance(node, ast.Predicate):
            return self._predicate(node, t, neg)
        if isinstance(node, ast.BoolConst):
            top = math.inf if node.value != neg else -math.inf
            return _Value(top, top, top)
        if isinstance(node, ast.Not):
            return v(node.operand, t, not neg)
        if isinstance(node, ast.And):
            return self.combine(conj, [v(o, t, neg) for o in node.operands])
        if isinstance(node, ast.Or):
            return self.combine(disj, [v(o, t, neg) for o in node.operands])
        if isinstance(node, ast.Implies):
            return self.combine(disj, [v(node.left, t, not neg), v(node.right, t, neg)])
        if isinstance(node, ast.Iff):
            a_b = self.combine(disj, [v(node.left, t, not neg), v(node.right, t, neg)])
            b_a = self.combine(disj, [v(node.right, t, not neg), v(node.left, t, neg)])
            return self.combine(conj, [a_b, b_a])
        if isinstance(node, (ast.Always, ast.Eventually)):
            kind = conj if isinstance(node, ast.Always) else disj
            lo, hi = node.interval.lo, node.interval.hi
            return self.combine(kind, [v(node.operand, t + j, neg) for j in range(lo, hi + 1)])
        if isinstance(node, ast.Next):
            return v(node.operand, t + 1, neg)
        if isinstance(node, ast.Prev):
            if t == 0:
                top = -math.inf if neg else math.inf
                return _Value(top, top, top)
            return v(node.operand, t - 1, neg)
        if isinstance(node, (ast.Historically, ast.Once)):
            kind = conj if isinstance(node, ast.Historically) else disj
            hi = t if node.interval.hi is None else min(node.interval.hi, t)
            return self.combine(kind, [v(node.operand, t - j, neg) for j in range(node.interval.lo, hi + 1)])
        if isinstance(node, ast.Until):
            # max over switching times tp of min(right(tp), left(t .. tp-1)); the left's running
            # minimum is shared between consecutive tp
            lo, hi = node.interval.lo, node.interval.hi
            top = math.inf if conj == "min" else -math.inf
            running = _Value(top, top, top)
            terms = []
            for tp in range(t, t + hi + 1):
                if tp >= t + lo:
                    terms.append(self.combine(conj, [v(node.right, tp, neg), running]))
                running = self.combine(conj, [running, v(node.left, tp, neg)])
            return self.combine(disj, terms)
        if isinstance(node, ast.Since):
            hi = t if node.interval.hi is None else node.interval.hi
            first = max(t - hi, 0)
            top = math.inf if conj == "min" else -math.inf
            running = _Value(top, top, top)
            terms = []
            for tp in range(t, first - 1, -1):  # tp from t down: the left's values after tp are shared
                if tp <= t - node.interval.lo:
                    terms.append(self.combine(conj, [v(node.right, tp, neg), running]))
                running = self.combine(conj, [running, v(node.left, tp, neg)])
            if not terms:
                bottom = math.inf if neg else -math.inf
                return _Value(bottom, bottom, bottom)
            return self.combine(disj, terms)
        raise TypeError(f"not a formula node: {type(node).__name__}")


def reachable_boxes(A: np.ndarray, B: np.ndarray, history: np.ndarray, K: int, u_low: np.ndarray,
                    u_high: np.ndarray, state_bounds: np.ndarray | None, c: np.ndarray | None = None) -> np.ndarray:
    """``(K + 1, n, 2)`` bounds of every state at every step: the history exactly, then interval
    arithmetic on ``A q + B u + c`` over the control box, intersected with ``state_bounds (n, 2)``.

    ``A``, ``B``, ``c``, ``u_low`` and ``u_high`` are the same at every step, or given per planned
    step (a leading axis of ``K - k``: a linearisation along a plan, with its trust region)."""
    n = A.shape[-1]
    k = history.shape[0] - 1
    steps = K - k
    A, B = np.broadcast_to(A, (steps, n, n)), np.broadcast_to(B, (steps, n, B.shape[-1]))
    c = np.zeros((steps, n)) if c is None else np.broadcast_to(c, (steps, n))
    u_low, u_high = np.broadcast_to(u_low, (steps, B.shape[-1])), np.broadcast_to(u_high, (steps, B.shape[-1]))
    out = np.empty((K + 1, n, 2))
    out[: k + 1, :, 0] = out[: k + 1, :, 1] = history
    mid, r = history[k].astype(float), np.zeros(n)
    for s_, t in enumerate(range(k + 1, K + 1)):
        cu, ru = (u_high[s_] + u_low[s_]) / 2, (u_high[s_] - u_low[s_]) / 2
        mid, r = A[s_] @ mid + B[s_] @ cu + c[s_], np.abs(A[s_]) @ r + np.abs(B[s_]) @ ru
        lo, hi = mid - r, mid + r
        if state_bounds is not None:
            lo, hi = np.maximum(lo, state_bounds[:, 0]), np.minimum(hi, state_bounds[:, 1])
            hi = np.maximum(hi, lo)  # an empty box: the bounds make the problem infeasible anyway
            mid, r = (hi + lo) / 2, (hi - lo) / 2
        out[t, :, 0], out[t, :, 1] = lo, hi
    return out


def bounds_array(names: Sequence[str], bounds: dict[str, tuple[float, float]]) -> np.ndarray | None:
    if not any(n in bounds for n in names):
        return None
    return np.array([bounds.get(n, (-math.inf, math.inf)) for n in names], dtype=float)


def _control_box(dynamics: Dynamics, bounds: dict[str, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """The model's control box narrowed by the ``bounds`` on controls."""
    u_low, u_high = np.array(dynamics.u_low, dtype=float), np.array(dynamics.u_high, dtype=float)
    control_bounds = bounds_array(dynamics.control_names, bounds)
    if control_bounds is not None:
        u_low, u_high = np.maximum(u_low, control_bounds[:, 0]), np.minimum(u_high, control_bounds[:, 1])
    return u_low, u_high


def _horizon_and_history(robustness, dynamics: Dynamics, history: np.ndarray,
                         horizon_steps: int | None) -> tuple[int, np.ndarray]:
    K = horizon_steps if horizon_steps is not None else max(robustness.horizon, 1)
    history = np.atleast_2d(np.asarray(history, dtype=float))
    k = history.shape[0] - 1
    if history.shape[1] != dynamics.n or not 0 <= k < K:
        raise ValueError(f"history has shape {history.shape}; expected (k + 1, {dynamics.n}) with k < K = {K}")
    return K, history


def solve_milp(spec: Spec, dynamics: Dynamics, history: np.ndarray, *, settings: MilpSettings = MilpSettings(),
               bounds: dict[str, tuple[float, float]] | None = None, horizon_steps: int | None = None,
               history_controls: np.ndarray | None = None) -> MilpResult:
    """The plan that maximises the standard robustness of ``spec`` at step 0, with the states
    ``history (k + 1, n)`` fixed (``k = 0``: from one initial state).

    ``bounds`` maps state and control names to ``(low, high)``: hard constraints on every planned
    step. The returned controls are ``(K, m)``; the first ``k`` rows are ``history_controls``, the
    controls applied so far (needed where the spec reads controls; zeros otherwise without them).
    """
    require_bounded(spec)
    _require_linear(dynamics)
    A, B = (np.asarray(M, dtype=float) for M in dynamics.matrices)
    robustness = compile_spec(spec, "standard", check_finite=False)
    K, history = _horizon_and_history(robustness, dynamics, history, horizon_steps)
    bounds = dict(bounds or {})
    u_low, u_high = _control_box(dynamics, bounds)
    return _solve(spec, dynamics, robustness, history, K, (A, B, None), u_low, u_high, bounds, settings,
                  history_controls, lambda u: dynamics_rollout(A, B, history, u))


@dataclass(frozen=True)
class _Built:
    """A program and where its plan lies: states ``x0 ..`` and controls ``u0 ..`` (row-major)."""

    program: "MilpProgram"
    root: _Value
    x0: int
    u0: int
    steps: int
    lo_t: np.ndarray
    hi_t: np.ndarray
    signals: SignalMap
    hist_u: np.ndarray


def _build(spec: Spec, dynamics: Dynamics, robustness, history: np.ndarray, K: int, system, u_low: np.ndarray,
           u_high: np.ndarray, bounds: dict[str, tuple[float, float]], encoding: str,
           history_controls: np.ndarray | None, plan: tuple[np.ndarray, np.ndarray] | None = None) -> _Built:
    """The program of the standard robustness over the affine model ``system = (A, B, c)`` (each the
    same at every planned step or given per step; ``c`` None for none) and the control box
    ``u_low, u_high`` (``(m,)`` or per step); with ``plan = (states (K + 1, n), controls (K, m))``
    its linear program around that plan (each disjunction fixed to its operand largest there)."""
    A, B, c = system
    n, m = dynamics.n, dynamics.m
    k = history.shape[0] - 1
    steps = K - k
    A_t, B_t = np.broadcast_to(A, (steps, n, n)), np.broadcast_to(B, (steps, n, m))
    c_t = np.zeros((steps, n)) if c is None else np.broadcast_to(c, (steps, n))
    lo_t, hi_t = np.broadcast_to(u_low, (steps, m)), np.broadcast_to(u_high, (steps, m))
    state_bounds = bounds_array(dynamics.state_names, bounds)
    signals = SignalMap(spec, dynamics, robustness.used)
    signal_state = {s.name: i for s, i in zip(spec.signals, signals.state.tolist()) if i >= 0}
    signal_control = {s.name: i for s, i in zip(spec.signals, signals.control.tolist()) if i >= 0}
    hist_u = _history_controls(signals, k, m, history_controls)
    program = MilpProgram()
    x0 = program.continuous(steps * n)  # states k+1 .. K, row-major
    u0 = program.continuous(steps * m)  # controls k .. K-1
    for s_ in range(steps):
        for j in range(m):
            program.lower[u0 + s_ * m + j], program.upper[u0 + s_ * m + j] = lo_t[s_, j], hi_t[s_, j]
        if state_bounds is not None:
            for j in range(n):
                program.lower[x0 + s_ * n + j], program.upper[x0 + s_ * n + j] = state_bounds[j]
    for s_ in range(steps):  # x_{s+1} - A_s x_s - B_s u_s = c_s, x_0 of the program being history[k]
        As, Bs = A_t[s_], B_t[s_]
        for i in range(n):
            row = {x0 + s_ * n + i: 1.0}
            rhs = float(c_t[s_, i])
            for j in range(n):
                if As[i, j]:
                    if s_ == 0:
                        rhs += As[i, j] * history[k, j]
                    else:
                        row[x0 + (s_ - 1) * n + j] = row.get(x0 + (s_ - 1) * n + j, 0.0) - As[i, j]
            for j in range(m):
                if Bs[i, j]:
                    row[u0 + s_ * m + j] = -Bs[i, j]
            program.eq(row, {}, rhs)
    boxes = reachable_boxes(A_t, B_t, history, K, lo_t, hi_t, state_bounds, c_t)
    u_box_lo, u_box_hi = lo_t.min(axis=0), hi_t.max(axis=0)  # what a control predicate can read, any step
    samples = _Samples(history, hist_u, lambda t, j: x0 + (t - k - 1) * n + j, lambda t, j: u0 + (t - k) * m + j,
                       boxes, u_box_lo, u_box_hi, K, *(plan if plan is not None else (None, None)))
    encoder = _Encoder(spec, signal_state, signal_control, program, samples, encoding)
    root = encoder.value(spec.formula, 0)
    return _Built(program, root, x0, u0, steps, lo_t, hi_t, signals, hist_u)


@deep  # the encoding recurses over the formula: deep specs get a big stack (each try starts afresh)
def _solve(spec: Spec, dynamics: Dynamics, robustness, history: np.ndarray, K: int, system, u_low: np.ndarray,
           u_high: np.ndarray, bounds: dict[str, tuple[float, float]], settings: MilpSettings,
           history_controls: np.ndarray | None, rollout) -> MilpResult:
    """The MILP over the affine model ``system`` and the control box (see ``_build``).
    ``rollout(u)`` is the true trajectory that the plan's controls lead to: the result's
    states and robustness are of that trajectory."""
    built = _build(spec, dynamics, robustness, history, K, system, u_low, u_high, bounds, settings.encoding,
                   history_controls)
    program, root, u0, steps, m = built.program, built.root, built.u0, built.steps, dynamics.m
    lo_t, hi_t, signals, hist_u = built.lo_t, built.hi_t, built.signals, built.hist_u
    t0 = time.perf_counter()
    problem, w, info = program.solve(None if root.constant else root.expr, settings)
    seconds = time.perf_counter() - t0
    n_vars = len(program.lower) + program.binaries
    n_cons = len(program.rows) + len(program.equalities)
    nodes = getattr(info, "mip_node_count", None)
    have = w is not None and (problem.status in ("optimal", "optimal_inaccurate") or (
        problem.status == "user_limit" and getattr(info, "primal_solution_status", 0) == 2))
    if not have:
        status = "infeasible" if problem.status in ("infeasible", "infeasible_inaccurate") else (
            "time_limit" if problem.status == "user_limit" else "error")
        plan_u = np.clip(np.zeros((steps, m)), lo_t, hi_t)
        traj = rollout(plan_u)
        rob = _standard(robustness, signals, traj, np.vstack([hist_u, plan_u]))
        return MilpResult(traj, np.vstack([hist_u, plan_u]), rob, -math.inf, math.inf if status != "infeasible"
                          else -math.inf, math.inf, status, settings.solver, seconds, program.binaries, n_vars,
                          n_cons, nodes)
    plan_u = np.clip(w[u0: u0 + steps * m].reshape(steps, m), lo_t, hi_t)  # solver tolerance only
    traj = rollout(plan_u)
    rob = _standard(robustness, signals, traj, np.vstack([hist_u, plan_u]))
    objective_value = float(root.expr) if root.constant else float(problem.value)
    bound = _bound(problem, info, settings.solver, objective_value, root.constant)
    status = "optimal" if problem.status == "optimal" else "time_limit"
    return MilpResult(traj, np.vstack([hist_u, plan_u]), rob, objective_value, bound, bound - rob, status,
                      settings.solver, seconds, program.binaries, n_vars, n_cons, nodes)


def _history_controls(signals: SignalMap, k: int, m: int, given: np.ndarray | None) -> np.ndarray:
    """The ``(k, m)`` controls applied before step ``k``: required where the spec reads controls."""
    if given is None:
        if signals.reads_controls and k:
            raise ValueError(f"the spec reads controls: a plan from step {k} needs the {k} controls applied so far")
        return np.zeros((k, m))
    return np.asarray(given, dtype=float).reshape(k, m)


def linearisation(dynamics: Dynamics, q0: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, ...]:
    """The model along the plan ``controls (S, m)`` from ``q0``: its states ``(S + 1, n)`` and the
    affine model ``q' ~ A_t q + B_t u + c_t`` of every step (``(S, n, n)``, ``(S, n, m)``,
    ``(S, n)``: first-order Taylor terms at the plan's state and control, exact Jacobians by autograd)."""
    u = torch.as_tensor(controls, dtype=torch.float64)[None]
    with torch.no_grad():
        states = dynamics.rollout(torch.as_tensor(q0, dtype=torch.float64)[None], u)[0]
    q = states[:-1].clone().requires_grad_(True)
    uu = u[0].clone().requires_grad_(True)
    with torch.enable_grad():
        nxt = dynamics.step(q, uu)  # (S, n): each row depends only on its own q_t, u_t
        rows = [torch.autograd.grad(nxt[:, i].sum(), (q, uu), retain_graph=i + 1 < dynamics.n)
                for i in range(dynamics.n)]
    A = torch.stack([r[0] for r in rows], dim=1).numpy()  # (S, n, n)
    B = torch.stack([r[1] for r in rows], dim=1).numpy()  # (S, n, m)
    qn, un, fn = q.detach().numpy(), uu.detach().numpy(), nxt.detach().numpy()
    c = fn - np.einsum("sij,sj->si", A, qn) - np.einsum("sij,sj->si", B, un)
    return states.numpy(), A, B, c


@dataclass(frozen=True)
class _AroundPlan:
    """What a solve around a given plan reads: the horizon, the history and the controls applied
    so far, the control box, the signals, the plan clipped to the box, and the true rollout."""

    robustness: Any
    K: int
    history: np.ndarray
    hist_u: np.ndarray
    bounds: dict[str, tuple[float, float]]
    u_low: np.ndarray
    u_high: np.ndarray
    signals: SignalMap
    plan: np.ndarray
    rollout: Any  # controls (K - k, m) -> the history followed by the states they lead to

    @property
    def k(self) -> int:
        return self.history.shape[0] - 1


def _around_plan(spec: Spec, dynamics: Dynamics, history: np.ndarray, nominal: np.ndarray, robustness,
                 bounds: dict[str, tuple[float, float]] | None, horizon_steps: int | None,
                 history_controls: np.ndarray | None) -> _AroundPlan:
    require_bounded(spec)
    robustness = robustness if robustness is not None else compile_spec(spec, "standard", check_finite=False)
    K, history = _horizon_and_history(robustness, dynamics, history, horizon_steps)
    k = history.shape[0] - 1
    bounds = dict(bounds or {})
    u_low, u_high = _control_box(dynamics, bounds)
    signals = SignalMap(spec, dynamics, robustness.used)
    hist_u = _history_controls(signals, k, dynamics.m, history_controls)
    plan = np.clip(np.asarray(nominal, dtype=float).reshape(K - k, dynamics.m), u_low, u_high)
    if dynamics.matrices is not None:
        A, B = (np.asarray(M, dtype=float) for M in dynamics.matrices)
        rollout = lambda u: dynamics_rollout(A, B, history, u)  # noqa: E731
    else:
        def rollout(u: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                tail = dynamics.rollout(torch.as_tensor(history[k], dtype=torch.float64)[None],
                                        torch.as_tensor(u, dtype=torch.float64)[None])[0].numpy()
            return np.vstack([history[:k], tail])
    return _AroundPlan(robustness, K, history, hist_u, bounds, u_low, u_high, signals, plan, rollout)


def solve_linearised(spec: Spec, dynamics: Dynamics, history: np.ndarray, nominal: np.ndarray, *,
                     settings: MilpSettings = MilpSettings(), bounds: dict[str, tuple[float, float]] | None = None,
                     horizon_steps: int | None = None, history_controls: np.ndarray | None = None,
                     trust: float = 0.08, iterations: int = 40, budget_seconds: float = 30.0) -> MilpResult:
    """A plan for a nonlinear model (predicates affine): MILPs of its linearisation along a plan,
    sequentially (sequential convex programming with a mixed-integer subproblem).

    From the planned controls ``nominal (K - k, m)``, each round linearises the model along the
    current plan, solves the MILP of the standard robustness with the controls kept within
    ``trust`` (a fraction of the control box) of it, and rolls the MILP's controls out on the true
    model; the plan moves there when the true robustness improves (and the region doubles where
    the true gain is at least half the linearised one), else the region halves.
    Stops at the first satisfying plan, after ``iterations`` rounds or ``budget_seconds``. Returns
    the best plan found (its ``robustness`` is the true model's; ``bound`` and ``gap`` are of the
    last linearised problem, not a certificate for the nonlinear one); where no round improved on
    ``nominal``, that plan with status ``error``."""
    _check_affine(spec)
    a = _around_plan(spec, dynamics, history, nominal, None, bounds, horizon_steps, history_controls)
    robustness, K, history, k, hist_u, bounds = a.robustness, a.K, a.history, a.k, a.hist_u, a.bounds
    u_low, u_high, signals, plan, true_rollout = a.u_low, a.u_high, a.signals, a.plan, a.rollout
    traj = true_rollout(plan)
    best_rob = _standard(robustness, signals, traj, np.vstack([hist_u, plan]))
    best: MilpResult | None = None
    radius = trust * (u_high - u_low)
    start = time.perf_counter()
    for _ in range(iterations):
        left = budget_seconds - (time.perf_counter() - start)
        if left <= 0.5 or best_rob > 0:
            break
        _, A, B, c = linearisation(dynamics, history[k], plan)
        lo, hi = np.maximum(plan - radius, u_low), np.minimum(plan + radius, u_high)
        got = _solve(spec, dynamics, robustness, history, K, (A, B, c), lo, hi, bounds,
                     dataclasses.replace(settings, time_limit=min(settings.time_limit, left)), hist_u, true_rollout)
        if got.status not in ("optimal", "time_limit") or not math.isfinite(got.objective):
            radius = radius / 2
            continue
        predicted = got.objective - best_rob  # the linearised model's promise, against the true gain
        if got.robustness > best_rob:
            if got.robustness - best_rob >= 0.5 * predicted:  # the model is good this far: reach further
                radius = np.minimum(2 * radius, 0.5 * (u_high - u_low))
            best_rob, best, plan = got.robustness, got, got.controls[k:]
        else:
            radius = radius / 2
    if best is None:  # no round improved: the nominal plan as it was
        return MilpResult(traj, np.vstack([hist_u, plan]), best_rob, -math.inf, math.inf, math.inf, "error",
                          settings.solver, time.perf_counter() - start, 0, 0, 0, None)
    return dataclasses.replace(best, seconds=time.perf_counter() - start)


@dataclass(frozen=True)
class Refinement:
    """A plan after ``refine_margin``: its controls ``(K, m)`` (the history's first), states
    ``(K + 1, n)``, standard robustness before and after, whether it improved, the linear programs
    solved, seconds, and whether the time budget stopped it."""

    controls: np.ndarray
    states: np.ndarray
    before: float
    robustness: float
    improved: bool
    rounds: int
    seconds: float
    cut: bool


@deep  # the encoding recurses over the formula
def refine_margin(spec: Spec, dynamics: Dynamics, history: np.ndarray, nominal: np.ndarray, *,
                  bounds: dict[str, tuple[float, float]] | None = None, horizon_steps: int | None = None,
                  history_controls: np.ndarray | None = None, rounds: int = 8, trust: float = 0.1,
                  budget_seconds: float = math.inf, robustness=None) -> Refinement:
    """The plan ``nominal (K - k, m)`` with a larger worst-case margin (standard robustness) on
    what it decides, by linear programs around it (predicates affine).

    Each round fixes every disjunction (an ``or``, an ``eventually``'s choice of time, a side of an
    avoided box) to its operand that is largest along the current plan and maximises the standard
    robustness of that fixed choice, leaving out of each conjunction the values the history fixes
    (they would cap it: at step k of an episode, a past visit's margin bounds the whole formula's
    robustness, and every plan up to that cap would be an optimum). That is a linear program: for a
    linear model it is exact, its optimum at least the current plan's value; for a nonlinear model
    the model is linearised along the plan (``linearisation``) and the controls kept within a
    trust region (``trust`` of the control box, doubled where the true gain is at least half the
    predicted one, halved where there is none). A round is kept where that objective, read again
    at the new plan, grows and the true robustness does not fall. Stops after ``rounds`` rounds, a
    gain below 1e-6, or ``budget_seconds``. Never worse than ``nominal`` in the true robustness."""
    a = _around_plan(spec, dynamics, history, nominal, robustness, bounds, horizon_steps, history_controls)
    robustness, K, history, k, hist_u, bounds = a.robustness, a.K, a.history, a.k, a.hist_u, a.bounds
    u_low, u_high, signals, plan, rollout = a.u_low, a.u_high, a.signals, a.plan, a.rollout
    linear = dynamics.matrices is not None
    if linear:
        A, B = (np.asarray(M, dtype=float) for M in dynamics.matrices)

    def program(u: np.ndarray, traj: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> _Built:
        system = (A, B, None) if linear else linearisation(dynamics, history[k], u)[1:]
        return _build(spec, dynamics, robustness, history, K, system, lo, hi, bounds, "fewer", hist_u,
                      plan=(traj, np.vstack([hist_u, u])))

    start = time.perf_counter()
    traj = rollout(plan)
    before = best = _standard(robustness, signals, traj, np.vstack([hist_u, plan]))
    radius = (u_high - u_low) * (1.0 if linear else trust)
    built = program(plan, traj, u_low, u_high)
    score = built.root.at
    done, cut, improved = 0, False, False
    for _ in range(rounds):
        if built.root.constant or not math.isfinite(score):
            break  # nothing the plan decides (or an unbounded value): nothing to refine
        if time.perf_counter() - start > budget_seconds:
            cut = True
            break
        lo, hi = np.maximum(plan - radius, u_low), np.minimum(plan + radius, u_high)
        if not linear:
            built = program(plan, traj, lo, hi)
        w = _solve_lp(built.program, built.root.expr)
        done += 1
        if w is None:
            break
        predicted = float(built.root.expr.const + sum(c * w[i] for i, c in built.root.expr.coefs.items())) - score
        new_u = np.clip(w[built.u0: built.u0 + built.steps * dynamics.m].reshape(built.steps, dynamics.m),
                        u_low, u_high)
        new_traj = rollout(new_u)
        got = _standard(robustness, signals, new_traj, np.vstack([hist_u, new_u]))
        new_built = program(new_u, new_traj, u_low, u_high)
        gain = new_built.root.at - score
        if gain > 1e-9 and got >= best - 1e-12:
            plan, traj, best, built, score, improved = new_u, new_traj, got, new_built, new_built.root.at, True
        else:
            gain = 0.0
        if linear:
            if gain < 1e-6:
                break
        elif gain > 0 and gain >= 0.5 * predicted:
            radius = np.minimum(2 * radius, 0.5 * (u_high - u_low))
        elif gain <= 0:
            radius = radius / 2
            if float(np.max(radius / (u_high - u_low))) < 1e-4:
                break
    return Refinement(np.vstack([hist_u, plan]), traj, before, best, improved, done, time.perf_counter() - start, cut)


@contextlib.contextmanager
def _quiet_stdout():
    """File descriptor 1 sent to the null device for the duration: a solver's C++ banner must not
    reach stdout, where ``--json`` prints (the solver's outcome comes back through its status)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured or replaced stdout: nothing to guard
        yield
        return
    sys.stdout.flush()
    saved, null = os.dup(fd), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(null)


def dynamics_rollout(A: np.ndarray, B: np.ndarray, history: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The history followed by the states that ``u`` leads to (exactly, in float64)."""
    out = [*history]
    for row in u:
        out.append(A @ out[-1] + B @ row)
    return np.array(out)


def _standard(robustness, signals: SignalMap, states: np.ndarray, controls: np.ndarray) -> float:
    """The compiled standard robustness of the trajectory ``states (K + 1, n)`` under ``controls (K, m)``."""
    trace = signals(torch.as_tensor(states, dtype=torch.float64), torch.as_tensor(controls, dtype=torch.float64))
    with torch.no_grad():
        return float(robustness(trace[None])[0])


def _bound(problem, info, solver: str, value: float, constant: bool) -> float:
    """The solver's upper bound on the objective (a maximisation), in the problem's units."""
    if constant:
        return value
    if solver == "HIGHS" and info is not None and math.isfinite(getattr(info, "mip_dual_bound", math.nan)):
        # HiGHS minimises -objective: its dual bound is below its objective by the absolute gap
        return float(problem.value) + abs(float(info.objective_function_value) - float(info.mip_dual_bound))
    if solver == "GUROBI" and info is not None and hasattr(info, "ObjBound"):
        return float(problem.value) + abs(float(info.ObjVal) - float(info.ObjBound))
    return value if problem.status == "optimal" else math.inf


# ----------------------------------------------------------------------------- the planner


class MilpPlanner:
    """``Planner`` for method ``milp``: one MILP per episode at step 0; a re-plan (with the history
    fixed) only at a step where the executed states left the plan (a disturbance, a CBF correction).

    ``result(draw)`` is the last solve of the episode of ``draw``: its certificate.
    """

    def __init__(self, spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                 device: torch.device):
        require_bounded(spec)
        _require_linear(dynamics, scenario.path, *(scenario.where("dynamics", "name") if scenario.dynamics
                                                   else (1, 1)))
        for key, table, present in (("lambda", "", scenario.lam > 0), ("Q", "cost", scenario.cost_q is not None),
                                    ("R", "cost", scenario.cost_r is not None)):
            if present:  # a cost the MILP would leave out is an error, not a silent difference
                raise synth_error(f"method milp maximises the standard robustness alone; the scenario's "
                                  f"{table + '.' if table else ''}{key} cost is for methods direct and mpc (remove it, "
                                  "or bound the controls with [bounds])", scenario.path, *scenario.where(table, key))
        self.spec, self.dynamics, self.scenario = spec, dynamics, scenario
        self.settings = scenario.milp
        self.bounds = dict(scenario.bounds)
        self.dtype, self.device = dtype, device
        robustness = compile_spec(spec, "standard", check_finite=False)
        self.K = max(robustness.horizon, 1)
        self.signals = SignalMap(spec, dynamics, robustness.used)
        self.reads_controls = self.signals.reads_controls
        _check_affine(spec)
        self._cache: dict[int, MilpResult] = {}  # by episode (its draw), the last solve
        self.solves = 0

    def to_spec(self, states: torch.Tensor, controls: torch.Tensor | None = None) -> torch.Tensor:
        return self.signals(states, controls)

    def plan(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list[Any],
             past_controls: torch.Tensor | None = None) -> Plan:
        hist = history.detach().cpu().numpy().astype(float)
        past = None if past_controls is None else past_controls[:, :k].detach().cpu().numpy().astype(float)
        E = hist.shape[0]
        controls = np.zeros((E, self.K - k, self.dynamics.m))
        rob = np.zeros(E)
        rescued = np.zeros(E, dtype=bool)
        for e in range(E):
            key = id(draws[e]) if draws else e
            cached = self._cache.get(key)
            on_plan = (cached is not None and cached.states.shape[0] == self.K + 1
                       and np.allclose(cached.states[: k + 1], hist[e], rtol=1e-9, atol=1e-9)
                       and (past is None or np.allclose(cached.controls[:k], past[e], rtol=1e-9, atol=1e-9)))
            if not on_plan:
                prev_u = past[e] if past is not None else cached.controls[:k] if cached is not None and k else None
                cached = self._cache[key] = solve_milp(self.spec, self.dynamics, hist[e], settings=self.settings,
                                                       bounds=self.bounds, horizon_steps=self.K,
                                                       history_controls=prev_u)
                self.solves += 1
                rescued[e] = k > 0
            controls[e] = cached.controls[k:]
            rob[e] = cached.robustness
        as_t = lambda a: torch.as_tensor(a, dtype=self.dtype, device=self.device)  # noqa: E731
        robustness = as_t(rob)
        return Plan(as_t(controls), robustness, robustness > 0, torch.as_tensor(rescued))

    def shift(self, controls: torch.Tensor, k_next: int) -> torch.Tensor:
        return controls[:, 1:]

    def result(self, draw: Any) -> MilpResult | None:
        """The last solve for the episode of ``draw`` (the certificate the report shows)."""
        return self._cache.get(id(draw))


def check_milp(spec: Spec, dynamics: Dynamics, linear_model: bool = True) -> None:
    """An error unless the MILP takes ``spec`` on ``dynamics``: affine predicates over the model's
    signals, and (``linear_model``) a linear model."""
    require_bounded(spec)
    if linear_model:
        _require_linear(dynamics)
    _check_affine(spec)
    SignalMap(spec, dynamics, compile_spec(spec, "standard", check_finite=False).used)


def _require_linear(dynamics: Dynamics, file: str = "<dynamics>", line: int = 1, column: int = 1) -> None:
    if dynamics.matrices is None:
        raise synth_error(f"method milp needs linear dynamics q' = A q + B u; the {dynamics.name} model is not "
                          "linear (use method direct, which takes any model)", file, line, column)


def _check_affine(spec: Spec) -> None:
    """Every predicate affine, or an error at the first that is not (before any solve)."""
    for node in ast.walk(spec.formula):
        if isinstance(node, ast.Predicate):
            affine_form(ast.BinOp("-", node.left, node.right, span=node.span), spec)


def milp_planner(spec: Spec, dynamics: Dynamics, scenario: Scenario, *, dtype: torch.dtype,
                 device: torch.device) -> MilpPlanner:
    """The exact MILP planner (see the module's docstring)."""
    return MilpPlanner(spec, dynamics, scenario, dtype=dtype, device=device)

