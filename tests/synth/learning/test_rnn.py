"""The RNN stage end to end at small sizes: dataset (resumable, parallel, importable), training,
the numpy stepper, the RNN+CBF controller's safety, evaluation, and the CLI pipeline."""

from __future__ import annotations

import math

from pathlib import Path

import numpy as np
import pytest
import torch

import stlc
from stlc.compile import anchored_jit
from stlc.synth.learning.rnn import (
    LstmPolicy,
    RnnController,
    TrainConfig,
    load_policy,
    save_policy,
    train_policy,
)
from stlc.synth.config import SynthConfig
from stlc.synth.episodes.runner import Synthesizer
from stlc.synth.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
CS1, CS2 = ROOT / "specs" / "cs1.stl", ROOT / "specs" / "cs2.stl"


def test_training_fits_and_the_model_loads_alone(tmp_path: Path) -> None:
    g = np.random.default_rng(0)
    states = g.uniform(0, 1, (40, 6, 2))
    reference = 0.5 * np.tanh(states[:, :-1] @ np.array([[1.0, -1.0], [0.5, 0.5]]))  # a function of the state
    cfg = TrainConfig(epochs=150, hidden=16, layers=1, dropout=0.0, learning_rate=0.02, batch=16, seed=0)
    result = train_policy(states, reference, [-0.6, -0.6], [0.6, 0.6], cfg)
    assert result.validation_loss[result.best_epoch - 1] < 0.1 * float(np.mean(reference**2))
    again = train_policy(states, reference, [-0.6, -0.6], [0.6, 0.6], cfg)
    assert result.train_loss == again.train_loss  # seeded: reproducible
    path = tmp_path / "m.pt"
    save_policy(result.policy, path, {"note": "test"})
    loaded, info = load_policy(path)
    x = torch.as_tensor(states[:3, :-1])
    with torch.no_grad():
        assert torch.allclose(loaded(x)[0], result.policy(x)[0])
    assert info == {"note": "test"}
    # the numpy stepper runs the same network one state at a time
    stepper = loaded.stepper()
    with torch.no_grad():
        full = loaded(x[:1])[0][0].numpy()
    steps = np.stack([stepper(states[0, k]) for k in range(5)])
    assert np.allclose(steps, full, atol=1e-5)
    lo, hi = -0.6, 0.6
    assert (steps >= lo).all() and (steps <= hi).all()



def test_training_reads_only_the_labelled_steps_targets() -> None:
    """``labelled`` masks targets out of the loss: what a masked step's target says changes nothing,
    an all-true mask is the unmasked fit, and a mask that is not ``(M, K)`` is refused."""
    g = np.random.default_rng(1)
    states = g.uniform(0, 1, (24, 6, 2))
    reference = 0.5 * np.tanh(states[:, :-1] @ np.array([[1.0, -1.0], [0.5, 0.5]]))
    labelled = np.ones((24, 5), dtype=bool)
    labelled[::3, 2:] = False  # the later steps of every third trajectory have no target
    corrupted = reference.copy()
    corrupted[~labelled] = 0.55  # far from the function, inside the box
    cfg = TrainConfig(epochs=20, hidden=8, layers=1, dropout=0.0, learning_rate=0.02, batch=8, seed=0)
    masked = train_policy(states, reference, [-0.6, -0.6], [0.6, 0.6], cfg, labelled=labelled)
    masked_corrupted = train_policy(states, corrupted, [-0.6, -0.6], [0.6, 0.6], cfg, labelled=labelled)
    assert masked.train_loss == masked_corrupted.train_loss
    assert masked.validation_loss == masked_corrupted.validation_loss
    unmasked_corrupted = train_policy(states, corrupted, [-0.6, -0.6], [0.6, 0.6], cfg)
    assert unmasked_corrupted.train_loss != masked_corrupted.train_loss
    everything = train_policy(states, reference, [-0.6, -0.6], [0.6, 0.6], cfg, labelled=np.ones((24, 5), dtype=bool))
    assert everything.train_loss == train_policy(states, reference, [-0.6, -0.6], [0.6, 0.6], cfg).train_loss
    with pytest.raises(ValueError, match=r"labelled must be \(24, 5\)"):
        train_policy(states, reference, [-0.6, -0.6], [0.6, 0.6], cfg, labelled=labelled[:, :4])

def test_rnn_controller_is_safe_even_untrained() -> None:
    """Safety comes from the CBF filter, whatever the network outputs (here: random weights)."""
    synth = Synthesizer(stlc.load(CS1), load_scenario(CS1.with_suffix(".toml")))
    torch.manual_seed(0)
    policy = LstmPolicy(3, 2, synth.dynamics.u_low, synth.dynamics.u_high, np.zeros(3), np.ones(3), 8, 1, 0.0)
    results = RnnController(policy, synth).run_batch(list(range(30)), seed=2)
    assert all(r.safe for r in results if r.cbf_feasible.all())
    assert all((r.barriers > 0).all() for r in results if r.cbf_feasible.all())
    one = RnnController(policy, synth).run_batch([4], seed=2)[0]  # the numpy path for a single robot
    assert np.allclose(one.states, results[4].states, atol=1e-5)




def test_the_guard_hands_over_when_its_lookahead_fails_and_the_plan_satisfies(tmp_path: Path) -> None:
    """An untrained network fails case study 1; the guarded controller hands the failing steps to
    the planner and satisfies, safely. Its look-ahead is the RNN+CBF loop itself: at step 0 it
    predicts exactly the plain controller's final robustness (no disturbance in case study 1)."""
    from stlc.record import Recorder, read_recording

    synth = Synthesizer(stlc.load(CS1), load_scenario(CS1.with_suffix(".toml")))
    torch.manual_seed(0)
    policy = LstmPolicy(3, 2, synth.dynamics.u_low, synth.dynamics.u_high, np.full(3, 5.0), np.full(3, 3.0), 8, 1, 0.0)
    tests = [0, 1, 2]
    plain = RnnController(policy, synth).run_batch(tests, seed=2)
    guarded = RnnController(policy, synth, guard=True).run_batch(tests, seed=2)
    assert not any(r.success for r in plain)
    for p, g in zip(plain, guarded):
        assert g.predicted[0] == p.robustness["agm-unshifted"]
        assert g.handovers[0] and g.success and (g.barriers > 0).all()
        assert not g.handovers.all()  # the network takes steps back once its own look-ahead satisfies
        taken = g.handovers.nonzero()[0]
        assert (g.predicted[taken] <= 0).all() and (g.predicted[~g.handovers] > 0).all()
    path = tmp_path / "guarded.mcap"
    with Recorder(path, state=synth.dynamics.state_names, control=synth.dynamics.control_names) as rec:
        synth.record(rec, guarded[0])
    decisions = [m["controller"] for m in read_recording(path).steps("/stlc/guard", 0)]
    assert decisions == ["planner" if h else "rnn" for h in guarded[0].handovers]


def test_the_guard_scores_a_spec_on_inputs_with_the_applied_controls(tmp_path: Path) -> None:
    """A spec that bounds an input: the guard's look-ahead and the results read the controls the
    loop applied (the plain controller's final robustness is the look-ahead's prediction at step 0),
    and the guarded controller keeps the input bound the untrained network breaks."""
    (tmp_path / "i.stl").write_text("signal x, y, ux, uy\n"
                                    "spec s = always[0, 6] (ux <= 0.2 and ux >= -0.2) and eventually[3, 6] x >= 0.8\n")
    (tmp_path / "i.toml").write_text('method = "direct"\n[dynamics]\nname = "single-integrator"\nbound = 0.5\n'
                                     '[initial]\nx = [0, 0.1]\n')
    synth = SynthConfig.from_files(tmp_path / "i.stl").build()
    torch.manual_seed(1)
    policy = LstmPolicy(2, 2, synth.dynamics.u_low, synth.dynamics.u_high, np.zeros(2), np.ones(2), 8, 1, 0.0)
    plain = RnnController(policy, synth).run_batch([0, 1], seed=0)
    guarded = RnnController(policy, synth, guard=True).run_batch([0, 1], seed=0)
    for p, g in zip(plain, guarded):
        assert g.predicted[0] == p.robustness[synth.scenario.semantics]
        assert g.success and np.abs(g.applied[:, 0]).max() <= 0.2 + 1e-9
    assert not all(p.success for p in plain)


def test_the_guards_reused_lookahead_is_the_one_it_would_compute() -> None:
    """While the states are what the last look-ahead predicted, the guard reuses it and replays its
    controls, filter results and network states; with both switched off every result is the same,
    bit for bit."""
    synth = Synthesizer(stlc.load(CS1), load_scenario(CS1.with_suffix(".toml")))
    torch.manual_seed(0)
    policy = LstmPolicy(3, 2, synth.dynamics.u_low, synth.dynamics.u_high, np.full(3, 5.0), np.full(3, 3.0), 8, 1, 0.0)

    class Recomputing(RnnController):
        replay = False  # every step's network and filter run again

        def _guarded(self, batch, k, u_rnn, hidden, forecast):
            return super()._guarded(batch, k, u_rnn, hidden, None)

    for indices in ([3, 4], [3]):  # a batch, and one robot (numpy network, the filter's fast path)
        reused = RnnController(policy, synth, guard=True).run_batch(indices, seed=2)
        fresh = Recomputing(policy, synth, guard=True).run_batch(indices, seed=2)
        for a, b in zip(reused, fresh):
            assert np.array_equal(a.states, b.states) and np.array_equal(a.handovers, b.handovers)
            assert np.array_equal(a.predicted, b.predicted) and np.array_equal(a.applied, b.applied)
            assert np.array_equal(a.reference, b.reference) and np.array_equal(a.cbf_changed, b.cbf_changed)
            assert np.array_equal(a.cbf_feasible, b.cbf_feasible) and a.monitor == b.monitor
        assert not all(a.handovers.all() for a in reused)  # some steps were the network's: the reuse was exercised


@pytest.mark.skipif(not anchored_jit.jit_enabled(), reason="numba not importable (or STLC_JIT=0)")
@pytest.mark.parametrize("layers, dtype, hidden", [(1, torch.float32, 16), (2, torch.float32, 10),
                                                   (3, torch.float64, 16)])
def test_the_compiled_step_is_the_numpy_step(layers: int, dtype: torch.dtype, hidden: int) -> None:
    """The compiled LSTM step (rnn_jit) and the numpy one run the same network: the same controls
    and memory to rounding, step after step; the torch network agrees to its own precision."""
    torch.manual_seed(layers)
    policy = LstmPolicy(3, 2, [-0.6, -1.0], [0.6, 1.0], np.array([1.0, 2.0, 0.0]), np.array([2.0, 1.0, 3.0]), hidden,
                        layers, 0.0)
    policy.lstm.to(dtype)
    policy.head.to(dtype)
    compiled, plain = policy.stepper(), policy.stepper()
    assert compiled._compiled is not None
    plain._compiled = None
    states = np.random.default_rng(layers).uniform(-3, 3, (12, 3))
    fast = np.stack([compiled(q) for q in states])
    slow = np.stack([plain(q) for q in states])
    assert np.allclose(fast, slow, rtol=0, atol=1e-13)
    assert np.allclose(compiled.memory, plain.memory, rtol=0, atol=1e-12)
    with torch.no_grad():
        full = policy(torch.as_tensor(states)[None])[0][0].numpy()
    assert np.allclose(fast, full, atol=1e-5 if dtype == torch.float32 else 1e-12)
    branch = compiled.copy()  # a copy runs on alone: the original's memory is not written
    before = compiled.memory.copy()
    branch(states[0])
    assert np.array_equal(compiled.memory, before) and not np.array_equal(branch.memory, before)


@pytest.mark.skipif(not anchored_jit.jit_enabled(), reason="numba not importable (or STLC_JIT=0)")
def test_the_compiled_steps_exponential_is_libms_to_rounding() -> None:
    """``rnn_jit._exp_array`` (Cody-Waite reduction, degree-12 polynomial, 2^k in the exponent's
    bits): within 2 ulp of ``math.exp`` (1 for 99 % of arguments) over the range the gates reach
    and at the clamps."""
    from stlc.synth.learning import rnn_jit

    assert rnn_jit.compiled_step() is not None
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-40, 40, 20000), rng.uniform(-1e-6, 1e-6, 1000), rng.uniform(-708, 709, 2000),
                        [0.0, -0.0, 1.0, -1.0, 708.9, -707.9, 0.5 * math.log(2), -0.5 * math.log(2)]])
    got = x.copy()
    rnn_jit._exp_array(got, got.shape[0], np.empty_like(got))
    want = np.exp(x)
    ulp = np.abs(got - want) / np.spacing(want)
    assert ulp.max() <= 2 and (ulp <= 1).mean() > 0.99 and (got == want).mean() > 0.8
    special = np.array([math.nan, math.inf, -math.inf, 1e4, -1e4])
    rnn_jit._exp_array(special, 5, np.empty(5))
    assert math.isnan(special[0]) and special[1] > 1e307 and 0 <= special[2] < 1e-307  # clamped, NaN kept


@pytest.mark.parametrize("case", ["cs1", "cs2"])
def test_the_float_lookahead_is_the_tensor_lookahead(case: str) -> None:
    """For one robot the guard's look-ahead runs on floats (the numpy network, the filter's
    one-robot path, the float model, the anchored kernel's score): the same rollout as the tensor
    look-ahead to rounding, the same filter decisions, and the score the reported semantics gives."""
    path = CS1 if case == "cs1" else CS2
    synth = Synthesizer(stlc.load(path), load_scenario(path.with_suffix(".toml")))
    torch.manual_seed(3)
    n, m = synth.dynamics.n, synth.dynamics.m
    policy = LstmPolicy(n, m, synth.dynamics.u_low, synth.dynamics.u_high, np.full(n, 2.0), np.ones(n), 8, 1, 0.0)
    saturated = LstmPolicy(n, m, synth.dynamics.u_low, synth.dynamics.u_high, np.full(n, 2.0), np.ones(n), 8, 1, 0.0)
    with torch.no_grad():
        saturated.head.bias.fill_(2.0)  # near the box's corner: the filter acts on some steps
    from stlc.synth.learning.rnn import _Steps
    from stlc.synth.episodes.runner import EpisodeBatch

    compiled = acted = 0
    for index, policy in [(i, policy) for i in range(3)] + [(i, saturated) for i in range(3)]:
        controller = RnnController(policy, synth, guard=True)
        batch = EpisodeBatch(synth, [index], seed=5)
        steps = _Steps(policy, one=True)
        u0 = steps(batch.states[:, 0])
        assert controller._floats(batch, steps)
        fast = controller._lookahead_one(batch, 0, u0, steps)
        controller._floats = lambda *_: False  # the tensor look-ahead
        slow = controller.lookahead(batch, 0, u0, steps)
        del controller._floats
        assert torch.allclose(fast.states, slow.states, rtol=0, atol=1e-12)
        assert torch.allclose(fast.controls, slow.controls, rtol=0, atol=1e-12)
        assert [(c, f) for _, c, f in fast.safe] == [(c, f) for _, c, f in slow.safe]
        want = synth.final[synth.scored_semantics](synth.to_spec(fast.states))
        assert float(fast.robustness[0]) == pytest.approx(float(want[0]), rel=0, abs=1e-12)
        assert float(fast.robustness[0]) == pytest.approx(float(slow.robustness[0]), rel=0, abs=1e-10)
        if batch.rollout is not None:  # the compiled loop (lookahead_jit) is the Python floats' loop, bit for bit
            batch.rollout = None
            python = controller._lookahead_one(batch, 0, u0, steps)
            assert torch.equal(fast.states, python.states) and torch.equal(fast.controls, python.controls)
            assert [(c, f) for _, c, f in fast.safe] == [(c, f) for _, c, f in python.safe]
            assert all(np.array_equal(a.numpy.memory, b.numpy.memory) for a, b in zip(fast.steps, python.steps))
            assert len(fast.steps) == len(python.steps) and fast.value == python.value
            compiled += 1
        acted += sum(bool(changed) for _, changed, _ in fast.safe)
    assert compiled == (6 if anchored_jit.jit_enabled() else 0)
    assert acted > 0  # the compiled loop stopped where the filter acts, and resumed after it


@pytest.mark.skipif(not anchored_jit.jit_enabled(), reason="numba not importable (or STLC_JIT=0)")
@pytest.mark.parametrize("text", ["1 - (x - 2)^2 - (y - 2)^2", "min(x, y, 0.5) - abs(x * y) / 3",
                                  "x^3 - max(y, 1, x) + y^0.5", "-(x - y)^2.5 / (x - 1)", "(x - y) / (x - x)"])
def test_the_barrier_program_is_the_float_code(text: str) -> None:
    """The compiled look-ahead's register program computes an expression barrier with the float
    code's operations: the same values, bit for bit (NaN and infinities included)."""
    from stlc.compile.expression import Expression
    from stlc.synth.learning import lookahead_jit

    doc = stlc.loads(f"signal x, y\ndef b = {text}\nspec s = b >= 0\n", "b.stl")
    e = Expression(doc.expression("b"), ("x", "y"), "b")
    program = lookahead_jit.BarrierProgram([e.node], ("x", "y"))
    assert lookahead_jit.compiled_rollout() is not None
    registers = np.empty(program.ops.shape[0])
    for q in np.random.default_rng(0).uniform(-3, 3, (50, 2)).tolist() + [[1.0, 1.0], [2.0, 0.0]]:
        lookahead_jit._run_program(program.ops, program.consts, np.array(q), registers)
        got, want = registers[program.roots[0]], e.float_gradient()(q)[0]
        assert got == want or (np.isnan(got) and np.isnan(want)), (q, got, want)


def test_one_robot_runs_the_batch_controller_on_floats() -> None:
    """A guarded or plain run of one robot (floats throughout) and the same test in a batch
    (tensors) agree: states to rounding, the same verdicts (case study 2, with its disturbance)."""
    synth = Synthesizer(stlc.load(CS2), load_scenario(CS2.with_suffix(".toml")))
    torch.manual_seed(0)
    policy = LstmPolicy(2, 2, synth.dynamics.u_low, synth.dynamics.u_high, np.full(2, 2.0), np.ones(2), 8, 1, 0.0)
    for guard in (False, True):
        together = RnnController(policy, synth, guard=guard).run_batch([0, 1, 2], seed=4)
        for r in together:
            alone = RnnController(policy, synth, guard=guard).run_batch([r.index], seed=4)[0]
            assert np.allclose(alone.states, r.states, rtol=0, atol=1e-5)  # the batch's network is float32
            assert alone.safe == r.safe and alone.satisfied == r.satisfied
            if guard:
                assert np.array_equal(alone.handovers, r.handovers)
