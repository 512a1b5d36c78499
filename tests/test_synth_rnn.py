"""The RNN stage end to end at small sizes: dataset (resumable, parallel, importable), training,
the numpy stepper, the RNN+CBF controller's safety, evaluation, and the CLI pipeline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import stlc
from stlc.cli import EXIT_INPUT, main
from stlc.synth.dataset import StlDatasetError, generate_dataset, load_dataset
from stlc.synth.pipeline import authors_arrays, consistent_subset, mode_labels
from stlc.synth.rnn import LstmPolicy, RnnController, TrainConfig, load_policy, save_policy, train_policy
from stlc.synth.runner import Synthesizer
from stlc.synth.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CS1, CS2 = ROOT / "specs" / "cs1.stl", ROOT / "specs" / "cs2.stl"


def _config(spec: Path) -> dict:
    doc = stlc.load(spec)
    scen = spec.with_suffix(".toml")
    return {"spec_text": doc.text, "spec_file": str(spec), "spec_name": doc.spec().name,
            "scenario_text": scen.read_text(), "scenario_path": str(scen), "dynamics": None, "method": None}


def test_dataset_is_resumed_not_recomputed(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    first = generate_dataset(_config(CS2), out, target=4, seed=3, batch=4)
    assert first.size == 4 and first.states.shape == (4, 11, 2) and first.reference.shape == (4, 10, 2)
    shard = out / "shards" / "shard-00000.npz"
    stamp = shard.stat().st_mtime_ns
    more = generate_dataset(_config(CS2), out, target=6, seed=3, batch=4)  # needs a second shard only
    assert shard.stat().st_mtime_ns == stamp
    assert more.size == 6 and np.array_equal(more.states[:4], first.states)
    assert (out / "shards" / "shard-00001.npz").exists()
    again = load_dataset(out)
    assert np.array_equal(again.states, more.states)
    assert all((again.robustness["agm"] > 0))
    meta = json.loads((out / "meta.json").read_text())
    assert meta["format"] == "stlc-dataset" and meta["seed"] == 3 and "phi2" in meta["spec_text"]
    with pytest.raises(StlDatasetError, match="other settings \\(seed"):
        generate_dataset(_config(CS2), out, target=6, seed=4, batch=4)


def test_dataset_with_two_workers_equals_one(tmp_path: Path) -> None:
    serial = generate_dataset(_config(CS2), tmp_path / "a", target=6, seed=1, batch=3)
    parallel = generate_dataset(_config(CS2), tmp_path / "b", target=6, seed=1, batch=3, workers=2)
    assert np.allclose(serial.states, parallel.states, atol=1e-12)
    assert np.array_equal(serial.indices, parallel.indices)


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


def test_mode_labels_and_consistency_on_case_study_1() -> None:
    synth = Synthesizer(stlc.load(CS1), load_scenario(CS1.with_suffix(".toml")))
    Q = np.load(ROOT / "tests" / "data" / "Q_case1.npy")[:200]
    states = np.transpose(Q, (0, 2, 1))
    labels = mode_labels(states, synth)
    assert labels.shape == (200, 1) and set(np.unique(labels)) <= {0, 1}
    went_right = states[:, 1:11, 0].max(1) > 6  # B is on the right, A on top
    assert np.array_equal(labels[:, 0] == 1, went_right)
    keep = consistent_subset(states, labels)
    assert 0.5 * 200 < keep.sum() <= 200


def test_authors_arrays_are_converted_to_our_units() -> None:
    synth = Synthesizer(stlc.load(CS1), load_scenario(CS1.with_suffix(".toml")))
    Q = np.load(ROOT / "tests" / "data" / "Q_case1.npy")[:20]
    U = np.ones((20, 2, 20)) * np.array([2.0, 3.0])[None, :, None]
    states, reference, rob = authors_arrays(Q, U, (0.5, 1 / 6), synth)
    assert states.shape == (20, 21, 3) and np.allclose(reference[..., 0], 1.0) and np.allclose(reference[..., 1], 0.5)
    assert (rob["agm-unshifted"] > 0).all()
    with pytest.raises(ValueError, match="2 factors"):
        authors_arrays(Q, U, (1.0,), synth)


def test_cli_pipeline_end_to_end_small(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = CliRunner().invoke(main, ["synth", str(CS2), "--trajectories", "6", "--epochs", "3", "--dagger-rounds", "1",
                                  "--tests", "4", "--workers", "1", "--out", str(out), "--json"],
                           catch_exceptions=False)
    assert r.exit_code in (0, 1), r.output
    report = json.loads(r.stdout)
    for key in ("rnn_success_rate", "direct_success_rate", "dataset_seconds", "rnn_step_median_seconds",
                "rnn_trajectory_median_seconds", "rnn_mean_robustness_agm_unshifted",
                "dataset_mean_robustness_agm_unshifted", "train_seconds"):
        assert key in report, key
    assert report["rnn_safety_violations"] == 0 and report["tests"] == 4
    for name in ("dataset/meta.json", "model.pt", "rnn_episodes.mcap", "report.json"):
        assert (out / name).exists(), name
    again = CliRunner().invoke(main, ["synth", str(CS2), "--trajectories", "6", "--out", str(out)])
    assert again.exit_code == EXIT_INPUT and "--force" in again.output
    evaluated = CliRunner().invoke(main, ["eval", str(out / "model.pt"), "--tests", "3", "--no-direct",
                                          "--out", str(tmp_path / "ev"), "--json"])
    assert evaluated.exit_code in (0, 1) and json.loads(evaluated.stdout)["tests"] == 3


def test_dataset_on_ray_equals_local(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    import ray

    local = generate_dataset(_config(CS2), tmp_path / "a", target=4, seed=2, batch=2)
    try:
        on_ray = generate_dataset(_config(CS2), tmp_path / "b", target=4, seed=2, batch=2, workers=2,
                                  ray_address="local")
    finally:
        ray.shutdown()
    assert np.allclose(local.states, on_ray.states, atol=1e-12)
