"""Goals read from the spec, tours over their alternatives, and aimed initial guesses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import stlc
from stlc.synth.planners import guesses
from stlc.synth.planners.guesses import StateRobustness, TourSteering, _distinct_rows, goals_of, tours_of
from stlc.synth.episodes.runner import Synthesizer
from stlc.synth.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
CS1 = stlc.load(ROOT / "specs" / "cs1.stl")
CS2 = stlc.load(ROOT / "specs" / "cs2.stl")
f64 = torch.float64


def test_goals_of_phi1_are_a_or_b_then_c() -> None:
    goals = goals_of(CS1.spec("phi1"))
    assert [(g.lo, g.hi, g.repeating) for g in goals] == [(1, 10, False), (11, 20, False)]
    assert [len(g.alternatives) for g in goals] == [2, 1]
    points = [tuple(round(v, 1) for v in t.point[:2]) for g in goals for t in g.alternatives]
    assert points == [(2.0, 8.0), (8.0, 2.0), (8.0, 8.0)]  # the centres of A, B and C
    tours = tours_of(goals)
    assert len(tours) == 6 and all(not t.cyclic for t in tours)


def test_goals_of_phi2_repeat() -> None:
    goals = goals_of(CS2.spec("phi2"))
    assert [(g.lo, g.hi, g.repeating) for g in goals] == [(0, 10, True), (0, 10, True)]
    assert all(t.cyclic for t in tours_of(goals))


def test_aimed_guesses_alone_reach_a_target() -> None:
    synth = Synthesizer(CS1, load_scenario(ROOT / "specs" / "cs1.toml"))
    history = torch.tensor([[[1.0, 1.0, 0.5]]], dtype=f64)
    plans = synth.planner.steering(history, 0, 20)  # (1, tours, 20, 2)
    lo, hi = synth.dynamics.bounds(history)
    assert ((plans >= lo) & (plans <= hi)).all()
    traces = synth.dynamics.rollout(history[:, 0].expand(plans.shape[1], -1), plans[0])
    rho = synth.final["standard"](synth.to_spec(traces))
    assert int((rho > 0).sum()) >= 2  # guesses aimed at A and at B satisfy phi1 without any optimisation


def test_state_robustness_of_a_box_is_the_standard_robustness() -> None:
    doc = stlc.loads("signal x, y in [0, 10]\ndef A = x >= 1 and x <= 3 and y >= 7 and not (y > 9)\nspec s = A\n")
    spec = doc.spec("s")
    q = torch.rand(200, 2, dtype=f64) * 10
    got = StateRobustness(spec.formula, ("x", "y"))(q)
    want = stlc.compile(spec, "standard")(q[:, None, :])
    assert torch.allclose(got, want, atol=1e-12)


def _steering_histories(synth: Synthesizer, episodes: int, seed: int) -> torch.Tensor:
    """States ``(E, K + 1, n)`` of real episodes (the CBF's detours, arrivals at every stage)."""
    results, _ = synth.run(episodes, seed=seed, batch=episodes)
    return torch.tensor(np.stack([r.states for r in results]), dtype=f64)


@pytest.mark.parametrize("case", ["cs1", "cs2"])
def test_steering_scores_each_distinct_row_once_with_the_same_controls(case: str, monkeypatch) -> None:
    """Rows that share a state and a target are scored once: the guesses are bit for bit those of
    scoring every row, at several steps of real episodes, and with the targets' rows stacked or not."""
    synth = Synthesizer(CS1 if case == "cs1" else CS2, load_scenario(ROOT / "specs" / f"{case}.toml"))
    steering = synth.planner.steering
    history = _steering_histories(synth, 8, seed=11)
    history = torch.cat([history, history[:2]])  # coinciding episodes: every row has a twin
    for k in (0, 4, synth.K // 2):
        steps = synth.planner.problem.steps(k)
        fast = steering(history[:, : k + 1], k, steps)
        monkeypatch.setattr(guesses, "DISTINCT_ROWS_FROM", 10**9)
        monkeypatch.setattr(TourSteering, "_stacked_boxes", lambda self, dtype, device: None)
        every_row = steering(history[:, : k + 1], k, steps)
        monkeypatch.undo()
        assert torch.equal(fast, every_row)
        assert torch.equal(fast[-2:], fast[:2])


def test_distinct_rows_compare_states_bit_for_bit() -> None:
    q = torch.tensor([[0.0, 1.0], [-0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [2.0, 3.0]], dtype=f64)
    label = np.array([0, 0, 0, 1, 0])
    first, inverse = _distinct_rows(q, label)
    assert len(first) == 4  # the signed zero and the other label keep their rows apart
    assert torch.equal(q[torch.from_numpy(first)][torch.from_numpy(inverse)], q)
    assert (label[first][inverse] == label).all()
    assert sorted(inverse[[0, 2]].tolist()) == [inverse[0]] * 2 and len(set(inverse[[0, 1, 3, 4]].tolist())) == 4
