"""The falsification loop on the small reach problem (a policy that fails for x0 <~ 0.4)."""

from __future__ import annotations

import numpy as np
import pytest

from stlc.synth.falsification.loops import CallableLoop, load_callable
from stlc.synth.falsification.search import run_falsifier
from stlc.synth.falsification.space import SearchSpace


@pytest.fixture
def loop(reach, reach_synth):
    return CallableLoop(reach_synth, load_callable(f"{reach[2]}:policy"), "policy"), SearchSpace(reach_synth, knots=1)


@pytest.mark.parametrize("optimizer", ["uniform", "cma", "boundary"])
def test_violations_are_found_counted_and_kept_least_robust_first(loop, optimizer: str) -> None:
    closed, space = loop
    f = run_falsifier(closed, space, optimizer, budget=60, seed=1, batch=8, keep=4)
    assert f.simulations == 60 and f.values.shape == (60,)
    assert f.falsified and f.violations == int((f.values <= 0).sum())
    assert f.first_violation == int(np.flatnonzero(f.values <= 0)[0]) + 1
    assert [w.value for w in f.worst] == sorted(f.values)[:4]
    assert all(w.violated == (w.value <= 0) for w in f.worst)
    assert all(w.quantities["x0"] < 0.45 for w in f.worst if w.violated)
    assert f.best_within(30) == f.values[:30].min() and f.best_within(100) is None


def test_a_run_repeats_from_its_seed_and_stops_where_asked(loop) -> None:
    closed, space = loop
    a, b = (run_falsifier(closed, space, "boundary", budget=40, seed=3, batch=4) for _ in range(2))
    np.testing.assert_array_equal(a.values, b.values)
    c = run_falsifier(closed, space, "uniform", budget=1000, seed=3, batch=4, stop_at_violation=True)
    assert c.stopped == "violation" and c.simulations < 1000 and c.first_violation <= c.simulations
    d = run_falsifier(closed, space, "uniform", budget=10_000, seed=3, batch=4, seconds=1e-9)
    assert d.stopped == "seconds" and d.simulations == 4  # the first batch, then the clock


def test_the_gradient_optimizer_needs_a_differentiable_loop(loop) -> None:
    closed, space = loop
    with pytest.raises(ValueError, match="differentiable"):
        run_falsifier(closed, space, "gradient", budget=8)


def test_a_run_that_left_the_safe_set_is_explained_by_its_barrier(reach_synth) -> None:
    """The report's explanation: the barrier and step where an episode left the safe set, else the
    predicate and step that decide its standard robustness."""
    import dataclasses

    from stlc.synth.api import explain_run

    (r,) = reach_synth.run_batch([0], 0)
    decided = explain_run(reach_synth, r)
    assert decided["kind"] == "robustness" and decided["predicate"] == "x >= 1"
    barriers = np.full((r.states.shape[0], 1), 0.5)
    barriers[3, 0] = -0.25
    unsafe = dataclasses.replace(r, barriers=barriers, barrier_names=("fence",), safe=False)
    assert explain_run(reach_synth, unsafe) == {
        "kind": "unsafe", "barrier": "fence", "step": 3, "value": -0.25, "state": r.states[3].tolist(),
        "line": "step 3: fence = -0.25 (left the safe set)"}


def test_an_interrupted_search_keeps_what_it_found(reach, reach_synth) -> None:
    closed = CallableLoop(reach_synth, load_callable(f"{reach[2]}:policy"), "policy")
    calls = {"n": 0}

    def interrupting(history, k):  # Ctrl-C during the third batch
        calls["n"] += k == 0
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return closed.policy(history, k)

    loop = CallableLoop(reach_synth, interrupting, "interrupting")
    f = run_falsifier(loop, SearchSpace(reach_synth, knots=1), "uniform", budget=100, seed=0, batch=4)
    assert f.stopped == "interrupted" and f.simulations == 8 and len(f.values) == 8
    calls["n"] = 2  # interrupted before any batch finished: nothing to keep, the interrupt goes on
    with pytest.raises(KeyboardInterrupt):
        run_falsifier(loop, SearchSpace(reach_synth, knots=1), "uniform", budget=100, seed=0, batch=4)
