"""Initial guesses aimed at the spec's targets: what makes the reference-control solve reliable.

The AGM landscape is flat away from the regions a spec asks to visit, and the alternatives of a
disjunction pull against each other, so a solve from a fixed or uniformly random guess rarely
finds a satisfying plan (``../shared/notes/direct-solution.md``). This module reads the spec's
*goals* (the operands of ``eventually`` and the right sides of ``until``, with their absolute time
windows and their disjunction alternatives), finds for each alternative a state deep inside it (a
lattice search over the declared signal ranges, maximising the standard robustness), and builds
*tours*: one alternative per goal, visited in window order (or cyclically, for goals repeated by an
enclosing ``always``). A greedy steering policy (the control of a lattice over the box whose
constant application for a few steps comes closest to the current target) turns each tour into a
control sequence from the current state and time. Tours advance on arrival (the target's
robustness positive, at or after a chosen earliest time) or at the goal's deadline; replaying
the state machine over the history makes guesses made at step k start from the right goal.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from ...compile import compile as compile_spec
from ...parse import ast
from ...parse.analysis import horizon, signals_used
from ...nesting import deep
from ...parse.check import Spec
from ...parse.format import format_node
from ...compile.expression import Expression, NotAffine, affine_form
from ..dynamics import Dynamics
from .fastplan import NumpyRollout, steer_kernel

__all__ = ["Target", "Goal", "goals_of", "Tour", "tours_of", "TourSteering", "StateRobustness"]

#: Steering looks for rows with the same state and target from this many (episode, tour) rows on;
#: below it the search costs more than the rows it saves (a few torch calls a step).
DISTINCT_ROWS_FROM = 32


@dataclass(frozen=True)
class Target:
    """One alternative of a goal: a state formula and a state deep inside it."""

    text: str
    point: tuple[float, ...]  # in the spec's signal order (0 where not read)
    mask: tuple[float, ...]  # 1 / range^2 for the signals the alternative reads, else 0
    spec: Spec  # the alternative alone, for the arrival test


@dataclass(frozen=True)
class Goal:
    alternatives: tuple[Target, ...]
    lo: int  # absolute window of the visit
    hi: int
    repeating: bool  # inside an ``always`` with a non-trivial window: visited again and again


def _alternatives(node: ast.Node) -> list[ast.Node]:
    while isinstance(node, ast.Ref):
        node = node.body
    if isinstance(node, ast.Or):
        return [a for o in node.operands for a in _alternatives(o)]
    return [node]


def _target(spec: Spec, node: ast.Node, points: int = 20000, states: tuple[str, ...] | None = None) -> Target | None:
    """A state deep inside ``node`` (a formula without temporal operators), or None (also where
    ``node`` reads a signal outside ``states``, the model's state names: a target on inputs is not a
    place to steer to)."""
    if horizon(node) != 0 or any(isinstance(n, (ast.Historically, ast.Once, ast.Since, ast.Prev))
                                 for n in ast.walk(node)):
        return None
    used = signals_used(node)
    info = {s.name: s for s in spec.signals}
    if not used or len(used) > 4 or any(not info[s].bounded for s in used) or (
            states is not None and any(s not in states for s in used)):
        return None
    per_axis = max(2, int(points ** (1.0 / len(used))))
    axes = [torch.linspace(info[s].lower, info[s].upper, per_axis, dtype=torch.float64) for s in used]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, len(used))
    states = torch.zeros(grid.shape[0], 1, len(spec.signals), dtype=torch.float64)
    for j, s in enumerate(used):
        states[:, 0, info[s].index] = grid[:, j]
    alone = replace(spec, name=format_node(node), formula=node)
    rho = compile_spec(alone, "standard", check_finite=False)(states)
    best = int(rho.argmax())
    if not float(rho[best]) > 0:
        return None
    point = [0.0] * len(spec.signals)
    mask = [0.0] * len(spec.signals)
    for s in used:
        i = info[s].index
        point[i] = float(states[best, 0, i])
        mask[i] = 1.0 / max(info[s].upper - info[s].lower, 1e-12) ** 2
    return Target(format_node(node), tuple(point), tuple(mask), alone)


def goals_of(spec: Spec, states: tuple[str, ...] | None = None) -> list[Goal]:
    """The visits a spec asks for, with absolute windows, in the order of their windows (only
    targets over the signals ``states``, where given)."""
    goals: list[Goal] = []

    def visit(node: ast.Node, lo: int, hi: int, repeating: bool) -> None:
        if isinstance(node, ast.Ref):
            visit(node.body, lo, hi, repeating)
        elif isinstance(node, ast.And):
            for o in node.operands:
                visit(o, lo, hi, repeating)
        elif isinstance(node, ast.Always):
            a, b = node.interval.lo, node.interval.hi
            visit(node.operand, lo + a, hi + b, repeating or b > a)
        elif isinstance(node, (ast.Eventually, ast.Until)):
            a, b = node.interval.lo, node.interval.hi
            child = node.operand if isinstance(node, ast.Eventually) else node.right
            alts = [t for t in (_target(spec, n, states=states) for n in _alternatives(child)) if t is not None]
            if alts:
                goals.append(Goal(tuple(alts), lo + a, hi + b, repeating))

    visit(spec.formula, 0, 0, False)
    goals.sort(key=lambda g: (g.lo, g.hi))
    return goals


@dataclass(frozen=True)
class Tour:
    """Targets visited in order; stage ``i`` may end from ``earliest[i]`` on arrival, and ends at ``deadline[i]``."""

    targets: tuple[Target, ...]
    earliest: tuple[int, ...]
    deadline: tuple[int, ...]
    cyclic: bool


def tours_of(goals: list[Goal], limit: int = 12) -> list[Tour]:
    """Tours over one alternative per goal: sequential with a few dwell variants, or cyclic."""
    if not goals:
        return []
    tours: list[Tour] = []
    combos = list(itertools.islice(itertools.product(*(g.alternatives for g in goals)), limit))
    if any(g.repeating for g in goals):
        for combo in combos:
            for start in range(len(combo)):
                order = combo[start:] + combo[:start]
                tours.append(Tour(tuple(order), (0,) * len(order), (10**9,) * len(order), True))
    else:
        for combo in combos:
            for dwell in (None, 4, 2):
                earliest = tuple(g.lo if dwell is None else max(g.lo, g.hi - dwell) for g in goals)
                tours.append(Tour(tuple(combo), earliest, tuple(g.hi for g in goals), False))
    return tours[:limit]


class StateRobustness:
    """The standard robustness of a formula without temporal operators at states ``(M, ns)``.

    A few tensor operations, where the general compiler would cost a module call per state test.
    """

    def __init__(self, node: ast.Node, signal_names: tuple[str, ...]):
        self.node = node
        self.signal_names = signal_names
        self._sides: dict[int, tuple[Expression, Expression]] = {}
        # a conjunction of affine predicates (a box, a polytope) is min(q @ A^T + c): one product
        rows = _affine_conjunction(node, signal_names)
        self._affine = None if rows is None else (torch.tensor([r[0] for r in rows], dtype=torch.float64),
                                                  torch.tensor([r[1] for r in rows], dtype=torch.float64))

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        if self._affine is not None:
            A, c = self._affine
            return (q @ A.to(q).T + c.to(q)).amin(-1)
        return self._evaluate(q)

    @deep  # recursive over the formula: a deeply nested one gets a big stack
    def _evaluate(self, q: torch.Tensor) -> torch.Tensor:
        return self._eval(self.node, q)

    def _eval(self, node: ast.Node, q: torch.Tensor) -> torch.Tensor:
        if isinstance(node, ast.Ref):
            return self._eval(node.body, q)
        if isinstance(node, ast.Predicate):
            sides = self._sides.get(id(node))
            if sides is None:
                sides = self._sides[id(node)] = (Expression(node.left, self.signal_names),
                                                 Expression(node.right, self.signal_names))
            left, right = sides[0](q), sides[1](q)
            return left - right if node.op in (">=", ">") else right - left
        if isinstance(node, ast.BoolConst):
            return torch.full(q.shape[:-1], math.inf if node.value else -math.inf, dtype=q.dtype, device=q.device)
        if isinstance(node, ast.Not):
            return -self._eval(node.operand, q)
        if isinstance(node, (ast.And, ast.Or)):
            parts = [self._eval(o, q) for o in node.operands]
            out = parts[0]
            for p in parts[1:]:
                out = torch.minimum(out, p) if isinstance(node, ast.And) else torch.maximum(out, p)
            return out
        if isinstance(node, ast.Implies):
            return torch.maximum(-self._eval(node.left, q), self._eval(node.right, q))
        if isinstance(node, ast.Iff):
            a, b = self._eval(node.left, q), self._eval(node.right, q)
            return torch.minimum(torch.maximum(-a, b), torch.maximum(-b, a))
        raise TypeError(f"not a state formula: {type(node).__name__}")


def _affine(node: ast.Node, names: tuple[str, ...]) -> tuple[list[float], float] | None:
    """``(coefficients in the order of names, constant)`` of an affine expression of the signals, or None."""
    try:
        coef, const = affine_form(node)
    except NotAffine:
        return None
    return [coef.get(name, 0.0) for name in names], const


def _affine_conjunction(node: ast.Node, names: tuple[str, ...]) -> list[tuple[list[float], float]] | None:
    while isinstance(node, ast.Ref):
        node = node.body
    parts = node.operands if isinstance(node, ast.And) else (node,)
    rows = []
    for p in parts:
        while isinstance(p, ast.Ref):
            p = p.body
        if not isinstance(p, ast.Predicate):
            return None
        left, right = _affine(p.left, names), _affine(p.right, names)
        if left is None or right is None:
            return None
        sign = 1.0 if p.op in (">=", ">") else -1.0
        rows.append(([sign * (x - y) for x, y in zip(left[0], right[0])], sign * (left[1] - right[1])))
    return rows


class TourSteering:
    """Control sequences that follow tours, batched over many (state, tour) pairs.

    ``lattice`` controls per axis are tried at each step; each is held for ``lookahead`` steps and
    scored by the closest approach to the current target (weighted by the declared ranges).
    """

    def __init__(self, spec: Spec, dynamics: Dynamics, tours: list[Tour], state_to_spec: torch.Tensor,
                 lattice: int = 11, lookahead: int = 3):
        self.dynamics = dynamics
        self.tours = tours
        self.state_to_spec = state_to_spec  # index of each spec signal in the state vector (-1: none)
        targets: list[Target] = []
        for tour in tours:
            for t in tour.targets:
                if t not in targets:
                    targets.append(t)
        self.targets = targets
        names = tuple(x.name for x in spec.signals)
        self.inside = [StateRobustness(t.spec.formula, names) for t in targets]
        self.stage_target = [[targets.index(t) for t in tour.targets] for tour in tours]
        self.lattice = lattice
        self.lookahead = lookahead
        self._identity = bool((state_to_spec == torch.arange(state_to_spec.numel())).all())
        self._boxes: dict[tuple, tuple[torch.Tensor, torch.Tensor] | None] = {}  # _stacked_boxes, by dtype and device
        self._tables: dict[int, tuple] = {}  # _machine's tables, by number of episodes
        self._grid: tuple[np.ndarray, np.ndarray] | None = None  # _lattice

    def _stacked_boxes(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Every target's affine rows stacked, ``(P * R, ns)`` and ``(P * R,)``, where every target is
        a conjunction of ``R`` affine predicates (boxes, polytopes of one size); else None."""
        key = (dtype, device)
        if key not in self._boxes:
            parts = [f._affine for f in self.inside]
            self._boxes[key] = None if any(p is None for p in parts) or len({p[0].shape[0] for p in parts}) != 1 \
                else (torch.cat([p[0] for p in parts]).to(dtype=dtype, device=device),
                      torch.cat([p[1] for p in parts]).to(dtype=dtype, device=device))
        return self._boxes[key]

    def _spec_states(self, states: torch.Tensor) -> torch.Tensor:
        if self._identity and states.shape[-1] == self.state_to_spec.numel():
            return states  # the states are the spec's signals, in order (case study 1)
        idx = self.state_to_spec.clamp(min=0)
        out = states[..., idx]
        return torch.where(self.state_to_spec >= 0, out, torch.zeros_like(out))

    def __call__(self, history: torch.Tensor, k: int, steps: int) -> torch.Tensor:
        """Controls ``(E, len(tours), steps, m)`` from states ``history`` ``(E, k + 1, n)`` at time ``k``."""
        rollout = NumpyRollout.of(self.dynamics) if history.device.type == "cpu" and history.dtype == torch.float64 \
            else None
        boxes = self._stacked_boxes(torch.float64, torch.device("cpu")) if rollout is not None else None
        if boxes is not None:  # the same steps on numpy arrays: a few microseconds a call, not torch's dispatch
            return self._steer_numpy(history.numpy(), k, steps, rollout, boxes[0].numpy(), boxes[1].numpy())
        dyn = self.dynamics
        E, n_tours = history.shape[0], len(self.tours)
        dtype, device = history.dtype, history.device
        # the tours' state machines in numpy: a few rows of integers, where torch would cost its dispatch
        points_np, masks_np, tours, weighed, columns = self._machine(E)
        points = torch.from_numpy(points_np).to(dtype=dtype, device=device)  # (P, ns)
        masks = torch.from_numpy(masks_np).to(dtype=dtype, device=device)
        N = E * n_tours

        boxes = self._stacked_boxes(dtype, device)

        def inside(q: torch.Tensor) -> np.ndarray:
            """Whether each state ``(M, n)`` is inside each target: ``(M, P)``."""
            spec_q = self._spec_states(q)
            if boxes is not None:  # every target a conjunction of as many affine rows: one product
                A, c = boxes
                return ((spec_q @ A.T + c).reshape(q.shape[0], len(self.inside), -1).amin(-1) > 0).cpu().numpy()
            return torch.stack([f(spec_q) > 0 for f in self.inside], dim=-1).cpu().numpy()

        if k:  # replay the history: which stage each tour is in at time k
            tours.replay(inside(history[:, :k].reshape(E * k, -1)).reshape(E, k, -1).repeat(n_tours, axis=0))
        lo, hi = dyn.bounds(history)
        axes = [torch.linspace(float(lo[i]), float(hi[i]), self.lattice, dtype=dtype, device=device)
                for i in range(dyn.m)]
        grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, dyn.m)  # (C, m)
        C, L = grid.shape[0], self.lookahead
        held = grid[:, None].expand(C, L, dyn.m).repeat(N, 1, 1)  # (N*C, L, m): the same at every step
        q = history[:, k].repeat_interleave(n_tours, dim=0)
        controls = []
        for t in range(k, k + steps):
            tours.advance(inside(q), t)
            current = tours.current()
            # rows with the same state and target get the same control (tours that share a target
            # until their dwell times differ): each distinct row is scored once
            unique, inverse, U = _rows_to_score(q, current)
            q_u = q[torch.from_numpy(unique).to(device)] if U < N else q
            current_u = torch.from_numpy(current[unique] if U < N else current).to(device)
            future = dyn.rollout(q_u.repeat_interleave(C, 0), held[: U * C]).reshape(U, C, L + 1, -1)
            goal, weight = points[current_u][:, None, None], masks[current_u][:, None, None]  # (U, 1, 1, ns)
            dist = _distances(future, goal, weight, weighed, columns)
            if dist is None:  # no target weighs a state: every control scores alike
                dist = torch.zeros(U, C, L, dtype=dtype, device=device)
            score = dist.amin(-1) + 1e-3 * dist[..., 0]
            u = grid[score.argmin(-1)]
            if U < N:
                u = u[torch.from_numpy(inverse).to(device)]
            controls.append(u)
            q = dyn.step(q, u)
        return torch.stack(controls, dim=1).reshape(E, n_tours, steps, dyn.m)

    def _machine(self, E: int) -> tuple:
        """``(points, masks, tours, weighed, columns)`` for ``E`` episodes: the targets' points and
        weights ``(P, ns)`` as numpy, a fresh ``_Tours`` for their tours, and the signals some target
        weighs with their state columns (the score reads only those; the others add exact zeros).
        The tables are made once per ``E``."""
        if E not in self._tables:
            n_tours = len(self.tours)
            points = np.array([t.point for t in self.targets], dtype=float)
            masks = np.array([t.mask for t in self.targets], dtype=float)
            length = max(len(s) for s in self.stage_target)
            tour_of = np.tile(np.arange(n_tours), E)
            tables = (length, np.arange(E * n_tours),
                      np.array([s + [s[-1]] * (length - len(s)) for s in self.stage_target])[tour_of],
                      np.array([len(s) for s in self.stage_target])[tour_of],
                      np.array([list(t.earliest) + [10**9] * (length - len(t.earliest)) for t in self.tours])[tour_of],
                      np.array([list(t.deadline) + [10**9] * (length - len(t.deadline)) for t in self.tours])[tour_of],
                      np.array([t.cyclic for t in self.tours])[tour_of])
            weighed = [i for i in range(masks.shape[1]) if bool((masks[:, i] != 0).any())]
            columns = [int(self.state_to_spec[i]) for i in weighed]
            if len(self._tables) > 8:  # batch sizes vary little; keep the cache small
                self._tables.clear()
            self._tables[E] = (points, masks, tables, weighed, columns)
        points, masks, tables, weighed, columns = self._tables[E]
        return points, masks, _Tours(*tables), weighed, columns

    def _lattice(self) -> tuple[np.ndarray, np.ndarray]:
        """The steering's lattice ``(C, m)`` (torch's ``linspace``, to the bit) and its controls held
        for the look-ahead, ``(C, L, m)``."""
        if self._grid is None:
            dyn = self.dynamics
            axes = [torch.linspace(dyn.u_low[i], dyn.u_high[i], self.lattice, dtype=torch.float64).numpy()
                    for i in range(dyn.m)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dyn.m)
            self._grid = (grid, np.ascontiguousarray(np.broadcast_to(grid[:, None], (grid.shape[0], self.lookahead,
                                                                                     dyn.m))))
        return self._grid

    def _steer_numpy(self, history: np.ndarray, k: int, steps: int, rollout: NumpyRollout, A: np.ndarray,
                     c: np.ndarray) -> torch.Tensor:
        """``__call__`` on numpy arrays, for a model with a numpy rollout (``fastplan``) and targets
        that are conjunctions of as many affine rows (``A``, ``c``: ``_stacked_boxes``): the same
        state machine, lattice, scores and choices, in the same order."""
        dyn = self.dynamics
        E, n_tours = history.shape[0], len(self.tours)
        points, masks, tours, weighed, columns = self._machine(E)
        grid, held = self._lattice()
        N = E * n_tours
        index = self.state_to_spec.numpy()
        P = len(self.inside)
        kernel = steer_kernel() if dyn.fused == "unicycle" and N < DISTINCT_ROWS_FROM else None
        if kernel is not None:  # a few rows (one episode's tours): each row's whole steering compiled
            out = np.empty((N, steps, dyn.m))
            kernel(np.ascontiguousarray(np.repeat(history, n_tours, axis=0)), k, steps, float(dyn.dt), tours.stage,
                   tours.stage_ids, tours.stage_len, tours.earliest, tours.deadline, tours.cyclic,
                   np.ascontiguousarray(A), np.ascontiguousarray(c),
                   A.shape[0] // P, index.astype(np.int64), points, masks, np.array(weighed, dtype=np.int64),
                   np.array(columns, dtype=np.int64), grid, self.lookahead, out)
            return torch.from_numpy(out.reshape(E, n_tours, steps, dyn.m))

        def spec_states(q: np.ndarray) -> np.ndarray:
            if self._identity and q.shape[-1] == index.size:
                return q
            return np.where(index >= 0, q[..., np.maximum(index, 0)], 0.0)

        def inside(q: np.ndarray) -> np.ndarray:
            return (spec_states(q) @ A.T + c).reshape(q.shape[0], P, -1).min(-1) > 0

        if k:  # replay the history: which stage each tour is in at time k
            tours.replay(inside(history[:, :k].reshape(E * k, -1)).reshape(E, k, -1).repeat(n_tours, axis=0))
        C, L = grid.shape[0], self.lookahead
        q = np.repeat(history[:, k], n_tours, axis=0)
        controls = []
        for t in range(k, k + steps):
            tours.advance(inside(q), t)
            current = tours.current()
            unique, inverse, U = _rows_to_score(q, current)
            q_u = q[unique] if U < N else q
            current_u = current[unique] if U < N else current
            future = rollout(np.repeat(q_u, C, axis=0), np.tile(held, (U, 1, 1))).reshape(U, C, L + 1, -1)
            goal, weight = points[current_u][:, None, None], masks[current_u][:, None, None]  # (U, 1, 1, ns)
            dist = _distances(future, goal, weight, weighed, columns)
            if dist is None:  # no target weighs a state: every control scores alike
                dist = np.zeros((U, C, L))
            score = dist.min(-1) + 1e-3 * dist[..., 0]
            u = grid[score.argmin(-1)]
            if U < N:
                u = u[inverse]
            controls.append(u)
            q = rollout(q, u[:, None])[:, 1]
        return torch.from_numpy(np.stack(controls, axis=1).reshape(E, n_tours, steps, dyn.m))


def _rows_to_score(q, current: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, int]:
    """``(unique, inverse, U)``: from ``DISTINCT_ROWS_FROM`` rows on, the distinct rows of ``(q,
    current target)`` and every row's place among them (``_distinct_rows``); below it every row
    (``None, None, len(q)``)."""
    if len(q) >= DISTINCT_ROWS_FROM:
        unique, inverse = _distinct_rows(q, current)
        return unique, inverse, unique.shape[0]
    return None, None, len(q)


def _distances(future, goal, weight, weighed: list[int], columns: list[int]):
    """The weighted squared distances ``(U, C, L)`` of the look-ahead states ``future (U, C, L + 1,
    n)`` (after the first) to each row's target, summed over the weighed signals in order (torch or
    numpy arrays alike); None where no signal is weighed."""
    dist = None
    for i, j in zip(weighed, columns):
        term = (future[:, :, 1:, j] - goal[..., i]) ** 2 * weight[..., i]
        dist = term if dist is None else dist + term
    return dist


class _Tours:
    """The tours' state machines of ``N`` rows (an episode's tours, episode after episode): each
    row's stage, advanced on arrival (the stage's target reached at or after its earliest time) or
    at its deadline, cyclically for repeated goals."""

    def __init__(self, length: int, rows: np.ndarray, stage_ids: np.ndarray, stage_len: np.ndarray,
                 earliest: np.ndarray, deadline: np.ndarray, cyclic: np.ndarray):
        self.length, self.rows, self.stage_ids, self.stage_len = length, rows, stage_ids, stage_len
        self.earliest, self.deadline, self.cyclic = earliest, deadline, cyclic
        self.stage = np.zeros(len(rows), dtype=np.int64)

    def advance(self, arrived_all: np.ndarray, t: int) -> None:
        """One step at time ``t``; ``arrived_all (N, P)``: whether each row's state is in each target."""
        rows, s = self.rows, np.minimum(self.stage, self.length - 1)
        arrived = arrived_all[rows, self.stage_ids[rows, s]]
        move = (arrived & (t >= self.earliest[rows, s])) | (t >= self.deadline[rows, s])
        nxt = self.stage + move
        self.stage = np.where(self.cyclic, nxt % self.stage_len, np.minimum(nxt, self.stage_len - 1))

    def replay(self, seen: np.ndarray) -> None:
        """The steps ``0 .. k - 1`` of a history, ``seen (N, k, P)`` (inside each target at each step)."""
        for t in range(seen.shape[1]):
            self.advance(seen[:, t], t)

    def current(self) -> np.ndarray:
        """Each row's current target."""
        return self.stage_ids[self.rows, np.minimum(self.stage, self.length - 1)]


def _distinct_rows(q: torch.Tensor | np.ndarray, label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first index of each distinct row of ``(q, label)`` (states compared bit for bit, so that
    rows differing only in a signed zero stay apart) and, for every row, its distinct row's place
    among them."""
    values = q.detach().cpu().numpy() if isinstance(q, torch.Tensor) else q
    bits = values.view(np.int64) if values.dtype == np.float64 and values.flags.c_contiguous else \
        np.ascontiguousarray(values).view(np.uint8).reshape(values.shape[0], -1).astype(np.int64)
    key = np.concatenate([bits, label[:, None].astype(np.int64)], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)
