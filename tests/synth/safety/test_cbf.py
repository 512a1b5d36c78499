"""The CBF filter: never unsafe when a safe control exists, optimal, exact QPs, infeasibility said."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile import anchored_jit
from stlc.synth.safety.cbf import CbfFilter, circle_barriers, solve_box_qp, solve_qp_2d
from stlc.synth.dynamics import double_integrator, single_integrator, unicycle
from stlc.synth.episodes.runner import Synthesizer
from stlc.synth.scenario import load_scenario

f64 = torch.float64


def _lattice_best(dyn, q, u_ref, barrier, alpha, weights, n=201):
    """Brute force: the cheapest safe control on a fine lattice (or None), per instance."""
    axes = [torch.linspace(lo, hi, n, dtype=f64) for lo, hi in zip(dyn.u_low, dyn.u_high)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dyn.m)
    B = q.shape[0]
    nxt = dyn.step(q[:, None].expand(-1, grid.shape[0], -1), grid.expand(B, -1, -1))
    c = barrier(nxt, None) - (1 - alpha) * barrier(q[:, None], None)
    safe = c.amin(-1) >= 0
    cost = ((grid[None] - u_ref[:, None]) ** 2 * torch.tensor(weights, dtype=f64)).sum(-1)
    best = torch.where(safe, cost, torch.full_like(cost, math.inf)).amin(1)
    return safe.any(1), best


def _random_case(seed: int, B: int, dyn):
    g = torch.Generator().manual_seed(seed)
    q = torch.rand((B, dyn.n), generator=g, dtype=f64) * 10
    if dyn.n == 3:
        q[:, 2] = torch.rand(B, generator=g, dtype=f64) * 2 * math.pi
    centers = torch.rand((B, 4, 2), generator=g, dtype=f64) * 10
    radii = 0.3 + torch.rand((B, 4), generator=g, dtype=f64)
    lo, hi = dyn.bounds(q)
    u_ref = lo + (hi - lo) * (1.4 * torch.rand((B, dyn.m), generator=g, dtype=f64) - 0.2)  # some outside the box
    barrier = circle_barriers(centers, radii)
    inside = (barrier(q[:, None], None)[:, 0] > 0).all(-1)  # only states that are safe now
    return q[inside], u_ref[inside], circle_barriers(centers[inside], radii[inside])


def _in_disc(seed: int, B: int, reach: float) -> tuple[torch.Tensor, torch.Tensor]:
    """States uniform over most of case study 2's safe disc, references uniform in [-reach, reach]^2."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(0, 0.95, B))
    ang = rng.uniform(0, 2 * np.pi, B)
    q = torch.tensor(np.stack([2 + r * np.cos(ang), 2 + r * np.sin(ang)], -1))
    return q, torch.tensor(rng.uniform(-reach, reach, (B, 2)))


@pytest.mark.parametrize("fast", [False, True], ids=["multistart", "fast"])
@pytest.mark.parametrize("make, weights, alpha", [(unicycle, (1.0, 0.03), 0.7),
                                                   (lambda: single_integrator(bound=0.6), (1.0, 1.0), 0.8)])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=6, deadline=None)
def test_never_unsafe_when_a_safe_control_exists_and_as_good_as_brute_force(make, weights, alpha, fast, seed) -> None:
    """Both paths are never unsafe when a safe control exists. The multi-start SQP is as good as a
    201^2 lattice; the fast path (a local optimum) is as good as its own 9^2 lattice, and where the
    multi-start found another local optimum, the two answers are both safe."""
    dyn = make()
    q, u_ref, barrier = _random_case(seed, 200, dyn)  # 6 x 200 cases a path (the suite's time budget)
    filt = CbfFilter(dyn, alpha=alpha, weights=weights, fast=fast)
    res = filt(q, u_ref, barrier)
    assert filt.takes_fast_path(u_ref, barrier) == fast
    exists, best = _lattice_best(dyn, q, u_ref, barrier, alpha, weights, n=201 if not fast else filt.coarse)
    # the true constraint, recomputed here, at the returned control
    c = barrier(dyn.step(q[:, None], res.control[:, None]), None)[:, 0] - (1 - alpha) * barrier(q[:, None], None)[:, 0]
    lo, hi = dyn.bounds(q)
    assert ((res.control >= lo - 1e-12) & (res.control <= hi + 1e-12)).all()
    assert bool((res.feasible == (c >= 0).all(-1)).all()), "feasible must mean verified safe"
    if not fast:
        assert bool(res.feasible[exists].all()), "a safe control existed but the filter returned an unsafe one"
    else:  # a safe control on the fine lattice: the fast path (or the multi-start it falls back to) finds one
        fine, _ = _lattice_best(dyn, q, u_ref, barrier, alpha, weights)
        assert bool(res.feasible[fine].all()), "a safe control existed but the filter returned an unsafe one"
    ours = ((res.control - u_ref) ** 2 * torch.tensor(weights, dtype=f64)).sum(-1)
    assert bool((ours[exists] <= best[exists] + 1e-6).all()), "worse than the lattice"


def test_the_fast_path_is_the_multistart_answer_on_a_convex_problem() -> None:
    """Case study 2's filter (stay in a disc, single integrator) is convex: one local optimum, so the
    fast path and the multi-start SQP agree."""
    dyn = single_integrator(bound=0.6)
    B = 200
    q, u_ref = _in_disc(9, B, 0.8)
    disc = circle_barriers(torch.tensor([[[2.0, 2.0]]] * B, dtype=f64), torch.ones(B, 1, dtype=f64), inside=True)
    fast = CbfFilter(dyn, alpha=0.8)(q, u_ref, disc)
    multi = CbfFilter(dyn, alpha=0.8, fast=False)(q, u_ref, disc)
    assert bool(fast.feasible.all()) and bool(multi.feasible.all()) and bool(fast.changed.any())
    cost = lambda r: ((r.control - u_ref) ** 2).sum(-1)  # noqa: E731
    assert torch.allclose(cost(fast), cost(multi), rtol=1e-8, atol=1e-10)  # the optimum (its cost is flat near it)
    assert torch.allclose(fast.control, multi.control, atol=1e-4)
    assert torch.equal(fast.changed, multi.changed)


def test_one_robot_alone_gets_the_answer_it_gets_in_a_batch() -> None:
    dyn = unicycle()
    q, u_ref, barrier = _random_case(11, 40, dyn)
    filt = CbfFilter(dyn, alpha=0.7, weights=(1, 0.03))
    batch = filt(q, u_ref, barrier)
    for i in range(q.shape[0]):
        alone = filt.one(q[i].tolist(), u_ref[i].tolist(), barrier.floats(i))
        assert alone.control == batch.control[i].tolist() and alone.feasible == bool(batch.feasible[i])


def test_the_closed_form_qp_is_the_batched_qp() -> None:
    rng = np.random.default_rng(4)
    for _ in range(300):
        c = int(rng.integers(1, 9))
        G, h = rng.normal(size=(c, 2)), rng.uniform(-0.5, 1.0, size=c)
        target, w = rng.normal(scale=2, size=2), rng.uniform(0.01, 2, size=2)
        u, ok, active = solve_qp_2d(target.tolist(), w.tolist(), G.tolist(), h.tolist())
        ut, okt = solve_box_qp(torch.tensor(target[None]), torch.tensor(w), torch.tensor(G[None]), torch.tensor(h[None]))
        assert ok == bool(okt[0])
        if ok:
            assert u == pytest.approx(ut[0].tolist(), abs=1e-9)
            # the answer's active set as a guess gives the same answer; a wrong guess changes nothing
            assert solve_qp_2d(target.tolist(), w.tolist(), G.tolist(), h.tolist(), guess=active)[0] == u
            for wrong in [(0,), (0, c - 1)] if c > 1 else [(0,)]:
                again, ok2, _ = solve_qp_2d(target.tolist(), w.tolist(), G.tolist(), h.tolist(), guess=wrong)
                assert ok2 and again == pytest.approx(u, abs=1e-9)


def test_a_safe_reference_is_returned_clipped_and_unchanged() -> None:
    dyn = unicycle()
    q = torch.tensor([[1.0, 1.0, 0.0]], dtype=f64)
    barrier = circle_barriers(torch.tensor([[[5.0, 5.0]]], dtype=f64), torch.tensor([[0.5]], dtype=f64))
    res = CbfFilter(dyn, alpha=0.7, weights=(1, 0.03))(q, torch.tensor([[1.5, 0.2]], dtype=f64), barrier)
    assert res.control.tolist() == [[1.0, 0.2]] and not res.changed[0] and res.feasible[0]
    assert res.iterations[0] == 0


def test_no_safe_control_is_said_and_the_least_violating_one_applied() -> None:
    """A double integrator racing at a wall: no admissible braking keeps the CBF condition."""
    dyn = double_integrator(bound=0.1)
    q = torch.tensor([[0.0, 0.0, 1.0, 0.0]], dtype=f64)  # x = 0, vx = 1; the wall is x = 1.2

    def wall(states, rows=None):
        return (1.2 - states[..., 0]).unsqueeze(-1)

    res = CbfFilter(dyn, alpha=0.5)(q, torch.tensor([[0.1, 0.03]], dtype=f64), wall)
    assert not bool(res.feasible[0]) and bool(res.changed[0])
    # the least violating control brakes fully: x' = 0.95, b' = 0.25 < (1 - 0.5) * 1.2
    assert res.control[0, 0].item() == pytest.approx(-0.1)
    assert res.constraint[0, 0].item() == pytest.approx(0.25 - 0.6)
    assert abs(res.control[0, 1].item() - 0.03) < 0.2 / 63  # the other axis stays near the reference


def test_box_qp_matches_cvxpy() -> None:
    rng = np.random.default_rng(3)
    B, m, c = 200, 2, 7
    G = torch.tensor(rng.normal(size=(B, c, m)))
    h = torch.tensor(rng.uniform(0.1, 1.0, size=(B, c)))  # 0 is feasible: non-empty polytopes
    target = torch.tensor(rng.normal(scale=3, size=(B, m)))
    w = torch.tensor([1.0, 0.03], dtype=f64)
    u, ok = solve_box_qp(target, w, G, h)
    assert bool(ok.all())
    x = cp.Variable(m)
    Gp, hp, tp = cp.Parameter((c, m)), cp.Parameter(c), cp.Parameter(m)
    problem = cp.Problem(cp.Minimize(cp.sum(cp.multiply(w.numpy(), cp.square(x - tp)))), [Gp @ x <= hp])
    for i in range(B):
        Gp.value, hp.value, tp.value = G[i].numpy(), h[i].numpy(), target[i].numpy()
        problem.solve(solver=cp.CLARABEL)
        # ours is exact: feasible, and no costlier than the interior-point solution (tolerance 1e-6)
        assert (G[i].numpy() @ u[i].numpy() <= h[i].numpy() + 1e-9).all()
        assert problem.value is not None and float(problem.objective.value) >= -1e-12
        ours = float((w * (u[i] - target[i]) ** 2).sum())
        assert ours <= problem.value + 1e-7
        assert u[i].numpy() == pytest.approx(x.value, abs=5e-5)


def test_box_qp_reports_an_empty_polytope() -> None:
    G = torch.tensor([[[1.0, 0.0], [-1.0, 0.0]]], dtype=f64)
    h = torch.tensor([[-1.0, -1.0]], dtype=f64)  # x <= -1 and x >= 1
    _, ok = solve_box_qp(torch.zeros(1, 2, dtype=f64), torch.ones(2, dtype=f64), G, h)
    assert not bool(ok[0])


def test_convex_disc_barrier_matches_cvxpy_on_the_true_problem() -> None:
    """Case study 2's filter (single integrator, stay in a disc) is a convex QCQP: cvxpy solves it exactly."""
    dyn = single_integrator(bound=0.6)
    B = 60
    q, u_ref = _in_disc(5, B, 0.6)

    def disc(states, rows=None):
        return (1 - (states[..., 0] - 2) ** 2 - (states[..., 1] - 2) ** 2).unsqueeze(-1)

    res = CbfFilter(dyn, alpha=0.8)(q, u_ref, disc)
    assert bool(res.feasible.all())
    u = cp.Variable(2)
    qp, up, need = cp.Parameter(2), cp.Parameter(2), cp.Parameter()
    problem = cp.Problem(cp.Minimize(cp.sum_squares(u - up)),
                         [1 - cp.sum_squares(qp + u - np.array([2.0, 2.0])) >= need, u <= 0.6, u >= -0.6])
    for i in range(B):
        qp.value, up.value = q[i].numpy(), u_ref[i].numpy()
        need.value = 0.2 * float(disc(q[i : i + 1])[0, 0])
        problem.solve(solver=cp.CLARABEL)
        ours = float(((res.control[i] - u_ref[i]) ** 2).sum())
        assert ours <= problem.value + 1e-7  # and ours is verified feasible (above)
        assert res.control[i].numpy() == pytest.approx(u.value, abs=1e-4)


def test_float_barriers_are_the_torch_barriers_with_autograd_gradients() -> None:
    """The synthesizer's barriers (case study 1's random circles; case study 2's expression barrier
    with a CBF margin) on floats: the same values as the torch call, gradients as autograd's."""
    specs = Path(__file__).resolve().parents[3] / "specs"
    for name, margin in (("cs1", 0.0), ("cs2", 0.05)):
        scenario = load_scenario(specs / f"{name}.toml")
        if margin:
            scenario = dataclasses.replace(scenario, cbf_margin=margin)
        synth = Synthesizer(stlc.load(specs / f"{name}.stl"), scenario)
        draws = [synth.draw(i, 3) for i in range(4)]
        barriers = synth.barrier_fn(draws)
        rng = np.random.default_rng(1)
        for row in range(4):
            q = torch.tensor(rng.uniform(0, 10 if name == "cs1" else 3, synth.dynamics.n), requires_grad=True)
            want = barriers(q[None, None], torch.tensor([row]))[0, 0]
            n, m = synth.dynamics.n, synth.dynamics.m
            identity = [[float(i == j) for j in range(n)] for i in range(n)]
            values, grads = barriers.floats(row).linearised(q.tolist(), identity)  # the state gradients
            assert values == pytest.approx(want.tolist(), rel=1e-13, abs=1e-13)
            assert barriers.floats(row).values(q.tolist()) == values
            for i, g in enumerate(grads):
                (auto,) = torch.autograd.grad(want[i], q, retain_graph=True)
                assert g == pytest.approx(auto.tolist(), rel=1e-12, abs=1e-12)
            # in the control: the full product of the state gradients with dq/du, the same numbers
            jf = rng.normal(size=(n, m)).tolist()
            lin_values, J = barriers.floats(row).linearised(q.tolist(), jf)
            assert lin_values == values
            assert J == [[sum(gk * jf[k][j] for k, gk in enumerate(g)) for j in range(m)] for g in grads]


def test_the_float_safety_test_is_every_value_at_least_its_need() -> None:
    """``FloatBarriers.safe`` (early exit, the last violated barrier first) says what comparing every
    value with its need says, for circles and expression barriers, whichever failed before."""
    specs = Path(__file__).resolve().parents[3] / "specs"
    rng = np.random.default_rng(4)
    for name in ("cs1", "cs2"):
        synth = Synthesizer(stlc.load(specs / f"{name}.stl"), load_scenario(specs / f"{name}.toml"))
        barriers = synth.barrier_fn([synth.draw(i, 5) for i in range(3)])
        for row in range(3):
            floats = barriers.floats(row)
            for _ in range(300):
                q = rng.uniform(0, 10 if name == "cs1" else 3, synth.dynamics.n).tolist()
                need = rng.uniform(-2, 2, len(floats)).tolist()
                want = all(v >= n for v, n in zip(floats.values(q), need))
                assert floats.safe(q, need) == want


@pytest.mark.skipif(not anchored_jit.jit_enabled(), reason="numba not importable (or STLC_JIT=0)")
@pytest.mark.parametrize("make,alpha", [(unicycle, 0.7), (unicycle, 0.3), (lambda: unicycle(dt=0.1), 0.7),
                                        (double_integrator, 0.5), (single_integrator, 0.8)],
                         ids=["unicycle-0.7", "unicycle-0.3", "unicycle-dt", "double-integrator", "single-integrator"])
def test_the_compiled_fast_path_gives_the_python_fast_paths_answers(make, alpha) -> None:
    """The fast path compiled (stlc/synth/safety/cbf_jit.py) against the same path on Python floats: every
    field of every answer equal, exactly (controls, flags, barrier and constraint values, iteration
    counts), on random states beside four random circles, references inside and beyond the box,
    about half of them acting; where the fast path finds nothing both end in the same fallback."""
    dyn = make()
    g = torch.Generator().manual_seed(17)
    B = 400
    q = torch.rand((B, dyn.n), generator=g, dtype=torch.float64) * 4
    centres = q[:, None, :2] + (torch.rand((B, 4, 2), generator=g, dtype=torch.float64) - 0.5) * 3
    radii = 0.2 + 0.6 * torch.rand((B, 4), generator=g, dtype=torch.float64)
    keep = (circle_barriers(centres, radii)(q[:, None], None)[:, 0] > 0).all(-1)
    lo, hi = dyn.bounds(q)
    refs = lo + (hi - lo) * (1.4 * torch.rand((B, dyn.m), generator=g, dtype=torch.float64) - 0.2)
    fast = CbfFilter(dyn, alpha=alpha, weights=[1.0, 0.03][: dyn.m])
    slow = CbfFilter(dyn, alpha=alpha, weights=[1.0, 0.03][: dyn.m])
    slow.compiled = False
    acting = 0
    for i in keep.nonzero().squeeze(-1).tolist():
        a = fast.one(q[i].tolist(), refs[i].tolist(), circle_barriers(centres[i:i + 1], radii[i:i + 1]).floats(0))
        b = slow.one(q[i].tolist(), refs[i].tolist(), circle_barriers(centres[i:i + 1], radii[i:i + 1]).floats(0))
        assert a == b, i
        acting += a.iterations > 0
    assert acting >= 5, acting  # the case is what it says: calls that act
    assert fast._model is not None  # and the compiled path ran
