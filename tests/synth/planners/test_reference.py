"""Reference problems (Pb. 2.A, 2.B), aimed guesses, and whole seeded episodes of both case studies."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

import stlc
from stlc.errors import StlWarning
from stlc.synth.dynamics import single_integrator, unicycle
from stlc.synth.planners.reference import (
    DirectProblem,
    MpcProblem,
    PlanOptimizer,
    SignalMap,
    StlSynthError,
    TightenedRobustness,
)
from stlc.synth.episodes.runner import Synthesizer
from stlc.synth.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
CS1, CS2 = stlc.load(ROOT / "specs" / "cs1.stl"), stlc.load(ROOT / "specs" / "cs2.stl")
f64 = torch.float64


def test_agm_gradient_through_the_unicycle_rollout_matches_finite_differences() -> None:
    problem = DirectProblem(CS1.spec("phi1"), unicycle(), semantics="agm")
    g = torch.Generator().manual_seed(4)
    history = torch.tensor([[[1.2, 1.4, 0.8]]], dtype=f64)
    evaluate = problem.evaluator(history, 0, 1)
    # a plan through A and C, perturbed, so that the AGM branches are generic (no ties)
    u = torch.stack([torch.full((20,), 0.9, dtype=f64), 0.3 * (torch.rand(20, generator=g, dtype=f64) - 0.5)], -1)
    u = u[None].requires_grad_(True)
    assert torch.autograd.gradcheck(lambda u: evaluate(u)[0], (u,), eps=1e-7, atol=1e-6)


def test_optimizer_keeps_controls_in_the_box_and_improves() -> None:
    problem = DirectProblem(CS1.spec("phi1"), unicycle(), semantics="agm")
    history = torch.tensor([[[1.0, 1.0, 0.0]]], dtype=f64)
    guesses = torch.zeros(1, 4, 20, 2, dtype=f64) + torch.tensor([0.5, 0.0], dtype=f64)
    start = problem.evaluator(history, 0, 1)(guesses[:, 0])[0]
    sol = PlanOptimizer(unicycle()).maximize(problem.evaluator(history, 0, 4), guesses, 30)
    assert sol.controls.shape == (1, 20, 2)
    assert float(sol.value[0]) >= float(start[0])
    assert (sol.controls[..., 0] >= 0).all() and (sol.controls[..., 0] <= 1).all()
    assert (sol.controls[..., 1].abs() <= 0.5).all()


def test_mpc_windows_follow_the_footnote() -> None:
    mpc = MpcProblem(CS2.spec("phi2"), single_integrator(), h_p=0)
    assert (mpc.k1, mpc.h, mpc.H, mpc.K) == (7, 3, 3, 10)
    assert mpc.windows(0) == (0, [0], [])  # no earlier windows at the start
    assert mpc.windows(1) == (0, [1], [0])
    assert mpc.windows(5) == (3, [5], [3, 4])  # the previous h_psi - 1 windows
    assert mpc.windows(8) == (6, [], [6, 7])  # no new window after k1: only the constraints
    assert [mpc.steps(k) for k in (0, 7, 8, 9)] == [3, 3, 2, 1]  # shortened at the end
    # the default h_p: psi = F[0,3] A and F[0,3] B reads both goals at every sample of its window
    assert MpcProblem(CS2.spec("phi2"), single_integrator(), h_p=None).h_p == 0


@pytest.mark.parametrize("psi, k1, expected", [
    ("eventually[0, 10] Goal and not Obs", 10, 10),  # not Obs: the first sample only
    ("eventually[0, 10] Goal and not Obs", 4, 4),  # no window starts after k1
    ("eventually[0, 3] Goal and always[0, 3] not Obs", 7, 0),  # every sample read
    ("eventually[2, 5] Goal", 9, 2),  # samples 2 .. 5 of 0 .. 5
    ("Goal until[0, 4] not Obs", 9, 0),
    ("x >= 0", 5, 1),  # h_psi = 0: one step planned (with k1 = 0 nothing could be: an error)
    ("((x >= 1) since (y >= 1)) and eventually[0, 3] Goal", 6, 0),  # unbounded past: no interval node
    ("once (x >= 1) and not Obs and eventually[0, 3] Goal", 6, 3),
])
def test_mpc_default_h_p_covers_every_predicate(psi: str, k1: int, expected: int) -> None:
    doc = stlc.loads("signal x, y\ndef Goal = x >= 8 and y >= 8\ndef Obs = x >= 3 and x <= 6\n"
                     f"spec s = always[0, {k1}] ({psi})\n")
    problem = MpcProblem(doc.spec("s"), single_integrator(), h_p=None)
    assert problem.h_p == expected and problem.H == expected + problem.h


def test_mpc_plans_another_spec_as_one_window() -> None:
    """A spec that is not 'always[0, k1] psi' is planned as 'always[0, 0] phi', with a warning."""
    with pytest.warns(StlWarning, match="always\\[0, 0\\] phi"):
        mpc = MpcProblem(CS1.spec("phi1"), unicycle(), h_p=None)
    assert (mpc.k1, mpc.h_p, mpc.K) == (0, 0, mpc.h) and mpc.h == 20
    assert mpc.windows(0) == (0, [0], []) and mpc.windows(5) == (0, [], [0])  # window 0, kept positive


def test_mpc_plan_keeps_earlier_windows_positive() -> None:
    mpc = MpcProblem(CS2.spec("phi2"), single_integrator(), h_p=0)
    # q0 in B, q1 on the way; at k = 2 the windows 0 and 1 are incomplete and constrained
    history = torch.tensor([[[2.5, 1.5], [2.1, 1.9], [1.6, 2.4]]], dtype=f64)
    g = torch.Generator().manual_seed(0)
    guesses = (torch.rand(1, 16, 3, 2, generator=g, dtype=f64) - 0.5) * 1.2
    sol = PlanOptimizer(mpc.dynamics, lr=0.3).maximize(mpc.evaluator(history, 2, 16), guesses, 60)
    assert bool(sol.feasible[0])
    trace = torch.cat([history, mpc.dynamics.rollout(history[:, 2], sol.controls)[:, 1:]], dim=1)
    psi = stlc.compile(mpc.psi_spec, "agm").signal(trace)[0]  # independent evaluation
    assert float(psi[0]) > 0 and float(psi[1]) > 0  # the constrained windows
    assert float(psi[2]) == pytest.approx(float(sol.robustness[0]))  # the objective window


def _objective_and_gradient(problem, history: torch.Tensor, k: int, u: torch.Tensor, anchored: bool):
    problem.anchored.enabled = anchored
    leaf = u.clone().requires_grad_(True)
    value, rob, ok = problem.evaluator(history, k, u.shape[0] // history.shape[0])(leaf)
    (grad,) = torch.autograd.grad(value.sum(), leaf)
    return value.detach(), rob.detach(), ok, grad


@pytest.mark.parametrize("semantics, margin", [("agm-unshifted", 0.0), ("agm", 0.02), ("standard", 0.01)])
def test_the_anchored_objective_equals_the_graph_in_direct_and_mpc(semantics: str, margin: float) -> None:
    """The planner's objective by the anchored kernel (the default on the CPU) and by the torch graph:
    the same values (within 1e-12) and gradients, tightened predicates and the history included."""
    g = torch.Generator().manual_seed(3)
    direct = DirectProblem(CS1.spec("phi1"), unicycle(), semantics=semantics, margin=margin)
    history = torch.tensor([[[1.2, 1.4, 0.8], [1.3, 1.5, 0.9], [1.4, 1.6, 0.9]]], dtype=f64).repeat(2, 1, 1)
    u = torch.stack([torch.rand(16, 18, generator=g, dtype=f64), torch.rand(16, 18, generator=g, dtype=f64) - 0.5], -1)
    mpc = MpcProblem(CS2.spec("phi2"), single_integrator(), semantics=semantics, margin=margin, h_p=1)
    mpc_history = torch.tensor([[[2.5, 1.5], [2.1, 1.9], [1.6, 2.4]]], dtype=f64).repeat(2, 1, 1)
    mpc_u = (torch.rand(16, mpc.steps(2), 2, generator=g, dtype=f64) - 0.5) * 1.2
    for problem, hist, plans in ((direct, history, u), (mpc, mpc_history, mpc_u)):
        fast = _objective_and_gradient(problem, hist, 2, plans, anchored=True)
        assert [k for k in problem.anchored._kernels.values() if k is not None]  # the kernel ran
        slow = _objective_and_gradient(problem, hist, 2, plans, anchored=False)
        for a, b in zip(fast, slow):
            assert torch.allclose(a.to(f64), b.to(f64), rtol=0, atol=1e-10), problem


def test_the_anchored_objective_leaves_float32_large_batches_and_uncovered_formulas_to_the_graph() -> None:
    from stlc.compile.anchored import MAX_ANCHORED_WORK, MAX_COMPILED_WORK
    from stlc.compile.anchored_jit import jit_enabled

    problem = DirectProblem(CS1.spec("phi1"), unicycle(), semantics="agm")
    trace = torch.rand(4, 21, 3, dtype=f64)
    assert problem.anchored(trace, (0,)) is not None
    assert problem.anchored(trace.float(), (0,)) is None
    edges = problem.anchored.kernel(21, (0,)).edges
    largest = (MAX_COMPILED_WORK if jit_enabled() else MAX_ANCHORED_WORK) // edges
    assert problem.anchored(torch.rand(largest, 21, 3, dtype=f64), (0,)) is not None
    assert problem.anchored(torch.rand(largest + 1, 21, 3, dtype=f64), (0,)) is None
    problem.anchored.numpy_levels = True  # the numpy levels' own limit
    assert problem.anchored(torch.rand(MAX_ANCHORED_WORK // edges + 1, 21, 3, dtype=f64), (0,)) is None
    smooth = DirectProblem(CS1.spec("phi1"), unicycle(), semantics="smooth")
    assert smooth.anchored(trace, (0,)) is None


def test_tightened_robustness_shrinks_goals_and_grows_obstacles() -> None:
    spec = CS1.spec("phi1")
    loose, tight = stlc.compile(spec, "standard"), TightenedRobustness(spec, "standard", 0.01)
    g = torch.Generator().manual_seed(1)
    traces = torch.rand(50, 21, 3, generator=g, dtype=f64) * 10
    assert torch.allclose(tight(traces), loose(traces) - 0.01, atol=1e-12)  # max-min: exactly shifted


@pytest.mark.parametrize("case, episodes", [("cs1", 2), ("cs2", 3)])
def test_short_seeded_episodes_are_satisfying_and_safe(case: str, episodes: int) -> None:
    doc = CS1 if case == "cs1" else CS2
    synth = Synthesizer(doc, load_scenario(ROOT / "specs" / f"{case}.toml"))
    results, summary = synth.run(episodes, seed=11, batch=episodes)
    for r in results:
        assert r.safe and r.satisfied, (case, r.index, r.robustness)
        assert (r.barriers > 0).all()
        # the recorded robustness is the spec's, recomputed here from the states
        trace = synth.to_spec(torch.tensor(r.states)[None])
        assert float(stlc.compile(doc.spec(), "standard")(trace)[0]) == pytest.approx(r.robustness["standard"])
        lo, hi = np.array(synth.dynamics.u_low), np.array(synth.dynamics.u_high)
        assert (r.applied >= lo - 1e-12).all() and (r.applied <= hi + 1e-12).all()
        final = r.robustness[synth.scenario.semantics]  # the monitor runs the scenario's semantics
        assert r.monitor[-1][0] == pytest.approx(final) and r.monitor[-1][2] == "satisfied"
    assert summary.success_rate == 1.0


def test_an_episode_does_not_depend_on_its_batch() -> None:
    scenario = load_scenario(ROOT / "specs" / "cs2.toml")
    synth = Synthesizer(CS2, scenario)
    alone = synth.run_batch([1], seed=3)[0]
    together = synth.run_batch([0, 1], seed=3)[1]
    again = synth.run_batch([1], seed=3)[0]
    assert np.array_equal(alone.states, again.states)  # reproducible
    assert np.allclose(alone.states, together.states, atol=1e-12)
    assert alone.robustness == pytest.approx(together.robustness, abs=1e-12)


def test_spec_signals_must_be_states() -> None:
    scenario = dataclasses.replace(load_scenario(ROOT / "specs" / "cs1.toml"), dynamics="double-integrator",
                                   dynamics_options={}, obstacles=(), weights=None,
                                   initial={"x": (0.5, 2.0), "y": (0.5, 2.0)})
    synth = Synthesizer(CS1, scenario)  # x, y are states of the double integrator; theta is not read
    assert synth.dynamics.state_names == ("x", "y", "vx", "vy")
    with pytest.raises(StlSynthError, match=r"cs1.toml:\d+:1: error: \[initial\] 'theta' is not a state"):
        Synthesizer(CS1, dataclasses.replace(scenario, initial={"theta": (0.0, 1.0)}))
    doc = stlc.loads("signal x, z in [0, 1]\nspec s = eventually[0, 3] z > 0.5\n", "z.stl")
    with pytest.raises(StlSynthError, match="reads signal 'z'"):
        Synthesizer(doc, dataclasses.replace(scenario, spec=None), dynamics="single-integrator")


def test_signals_map_states_and_held_controls_and_say_what_is_missing() -> None:
    doc = stlc.loads("signal y, ux, x, w\nspec s = eventually[0, 2] (ux + x >= y)\n", "m.stl")
    signals = SignalMap(doc.spec("s"), single_integrator(), ("ux", "x", "y"))
    assert signals.reads_controls and signals.controls_read == ("ux",)
    states = torch.arange(6, dtype=f64).reshape(1, 3, 2)  # x = 0, 2, 4; y = 1, 3, 5
    controls = torch.tensor([[[10.0, 20.0], [11.0, 21.0]]], dtype=f64)
    trace = signals(states, controls)
    assert trace[0].tolist() == [[1, 10, 0, 0], [3, 11, 2, 0], [5, 11, 4, 0]]  # the last sample holds u_1
    assert signals(states[:, 1], controls[:, 1])[0].tolist() == [3, 11, 2, 0]  # one sample
    with pytest.raises(ValueError, match="reads the controls ux"):
        signals(states)
    with pytest.raises(StlSynthError, match=r"m.stl:1:\d+: .*reads signal 'w'.*controls: ux, uy"):
        SignalMap(doc.spec("s"), single_integrator(), ("w",))


def test_synthesis_refuses_a_future_operator_without_a_bound() -> None:
    spec = stlc.loads("signal x, y\nspec s = always (x > 0)\n", "u.stl").spec()
    with pytest.raises(StlSynthError, match="has a future operator without an upper bound: synthesis plans") as info:
        DirectProblem(spec, single_integrator())
    assert (info.value.line, info.value.column) == (2, 10)


def test_a_rescue_keeps_the_previous_plan_that_the_ascent_bent_out_of_satisfaction(tmp_path: Path) -> None:
    """Reaching x >= 1.999 in 4 steps of at most 0.5 needs every control within 2.5e-4 of the box's
    edge; the ascent starts guesses 3 % inside the edge and, with few iterations, cannot climb back.
    The previous plan, exactly on the edge, satisfies: the rescue must keep it as it is."""
    from stlc.synth.config import SynthConfig

    (tmp_path / "e.stl").write_text("signal x, y\nspec s = eventually[0, 4] x >= 1.999\n")
    (tmp_path / "e.toml").write_text('method = "direct"\nsemantics = "standard"\n[dynamics]\nname = "single-integrator"\n'
                                     'bound = 0.5\n[solver]\nmilp_guess = "off"\nstarts = 4\niterations = 3\n'
                                     'rescue_starts = 4\nrescue_iterations = 3\n')
    synth = SynthConfig.from_files(tmp_path / "e.stl").build()
    edge = torch.tensor([[[0.5, 0.0]] * 3], dtype=f64)  # steps 1 .. 3, from x_1 = 0.5
    history = torch.tensor([[[0.0, 0.0], [0.5, 0.0]]], dtype=f64)
    plan = synth.planner.plan(history, 1, edge, [synth.draw(0, 0)])
    assert bool(plan.satisfied[0]) and float(plan.robustness[0]) == pytest.approx(0.001, abs=1e-9)
    assert torch.equal(plan.controls, edge)
