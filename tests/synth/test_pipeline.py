"""The RNN pipeline's pieces: which alternative a trajectory took, the consistent subset, and the
authors' arrays in our units."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import stlc
from stlc.synth.pipeline import authors_arrays, consistent_subset, mode_labels
from stlc.synth.runner import Synthesizer
from stlc.synth.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
CS1 = ROOT / "specs" / "cs1.stl"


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


def test_training_keeps_the_stage_whose_rnn_succeeds_most_often_on_held_out_draws(tmp_path: Path) -> None:
    """Every stage (the imitation, each DAgger round) runs in closed loop on the same held-out
    draws; the policy returned is the stage with the most successes (the later one on a tie), and
    without validation draws the last stage's."""
    import copy

    import torch

    from stlc.synth import DatasetJob, SynthConfig, make_dataset
    from stlc.synth.dataset import load_dataset
    from stlc.synth.pipeline import fit_policy
    from stlc.synth.rnn import TrainConfig

    cs2 = ROOT / "specs" / "cs2.stl"
    config = SynthConfig.from_files(cs2)
    make_dataset(DatasetJob(config, str(tmp_path / "d"), 16, workers=1))
    data, synth = load_dataset(tmp_path / "d"), config.build()
    cfg = TrainConfig(epochs=12, hidden=16, layers=1, dropout=0.0, batch=8, seed=0)
    snapshots: list = []
    policy, info = fit_policy(data, synth, cfg, dagger_rounds=3, dagger_size=8, validation_draws=40,
                              checkpoint=lambda pol, stages: snapshots.append(copy.deepcopy(pol)))
    success = [st["validation_success"] for st in info["stages"]]
    assert len(success) == 4 and len(snapshots) == 4
    best = max(i for i, s in enumerate(success) if s == max(success))
    assert best < 3, success  # this seeded case has a later round that does worse: the choice is exercised
    assert info["kept_stage"] == info["stages"][best]["stage"]
    x = torch.as_tensor(data.states[:3, :-1])
    with torch.no_grad():
        assert torch.equal(policy(x)[0], snapshots[best](x)[0])
    last, info_last = fit_policy(data, synth, cfg, dagger_rounds=3, dagger_size=8, validation_draws=0)
    assert info_last["kept_stage"] == "dagger 3" and "validation_success" not in info_last["stages"][0]
    with torch.no_grad():
        assert torch.equal(last(x)[0], snapshots[-1](x)[0])  # seeded: the same stages again
    with pytest.raises(ValueError, match="validation_draws >= 0"):
        fit_policy(data, synth, cfg, dagger_rounds=1, dagger_size=8, validation_draws=-1)
