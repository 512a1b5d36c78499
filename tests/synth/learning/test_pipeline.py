"""The RNN pipeline's pieces: which alternative a trajectory took, the consistent subset, and the
authors' arrays in our units."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import stlc
from stlc.synth.learning.pipeline import authors_arrays, consistent_subset, mode_labels
from stlc.synth.episodes.runner import Synthesizer
from stlc.synth.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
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
    from stlc.synth.learning.dataset import load_dataset
    from stlc.synth.learning.pipeline import fit_policy
    from stlc.synth.learning.rnn import TrainConfig

    cs2 = ROOT / "specs" / "cs2.stl"
    config = SynthConfig.from_files(cs2)
    make_dataset(DatasetJob(config, str(tmp_path / "d"), 16, workers=1))
    data, synth = load_dataset(tmp_path / "d"), config.build()
    cfg = TrainConfig(epochs=12, hidden=16, layers=1, dropout=0.0, batch=8, seed=0)
    snapshots: list = []
    old = {"dagger_pool": 8, "partial_labels": False}  # DAgger as before the pool: this seed's later round does worse
    policy, info = fit_policy(data, synth, cfg, dagger_rounds=3, dagger_size=8, validation_draws=40, **old,
                              checkpoint=lambda pol, stages: snapshots.append(copy.deepcopy(pol)))
    success = [st["validation_success"] for st in info["stages"]]
    assert len(success) == 4 and len(snapshots) == 4
    best = max(i for i, s in enumerate(success) if s == max(success))
    assert best < 3, success  # this seeded case has a later round that does worse: the choice is exercised
    assert info["kept_stage"] == info["stages"][best]["stage"]
    x = torch.as_tensor(data.states[:3, :-1])
    with torch.no_grad():
        assert torch.equal(policy(x)[0], snapshots[best](x)[0])
    last, info_last = fit_policy(data, synth, cfg, dagger_rounds=3, dagger_size=8, validation_draws=0, **old)
    assert info_last["kept_stage"] == "dagger 3" and "validation_success" not in info_last["stages"][0]
    with torch.no_grad():
        assert torch.equal(last(x)[0], snapshots[-1](x)[0])  # seeded: the same stages again
    with pytest.raises(ValueError, match="validation_draws >= 0"):
        fit_policy(data, synth, cfg, dagger_rounds=1, dagger_size=8, validation_draws=-1)
    with pytest.raises(ValueError, match="dagger_pool >= 1"):
        fit_policy(data, synth, cfg, dagger_rounds=1, dagger_size=8, dagger_pool=0)


def test_worst_runs_and_labelled_steps() -> None:
    from types import SimpleNamespace

    from stlc.synth.learning.pipeline import labelled_steps, worst_runs

    runs = [SimpleNamespace(success=s, robustness={"standard": r})
            for s, r in [(True, 0.3), (False, 0.2), (True, 0.1), (False, -0.5), (True, 0.05), (True, 0.2)]]
    assert list(worst_runs(runs, "standard", 4)) == [1, 3, 4, 2]  # failures in order, then the least robust
    planned = np.array([[0.1, 0.2, 0.3, 0.1], [0.1, -1.0, 0.2, 0.3], [-1.0, 0.1, 0.1, 0.1]])
    assert labelled_steps(planned, True).tolist() == [[True] * 4, [True, False, False, False], [False] * 4]
    assert labelled_steps(planned, False).tolist() == [[True] * 4, [False] * 4, [False] * 4]


def test_dagger_labels_where_the_network_did_worst_up_to_the_experts_first_failing_plan(tmp_path: Path,
                                                                                        monkeypatch) -> None:
    """A round runs the network from ``dagger_pool`` draws, the expert labels the ``dagger_size``
    worst (checked against the same network run independently), and a run is trained on up to the
    step before the expert's first plan that fails (with ``partial_labels``; else it is dropped)."""
    import copy

    from stlc.synth import DatasetJob, SynthConfig, make_dataset
    from stlc.synth.learning import pipeline, rnn
    from stlc.synth.learning.dataset import load_dataset
    from stlc.synth.learning.rnn import RnnController, TrainConfig

    config = SynthConfig.from_files(ROOT / "specs" / "cs2.stl")
    make_dataset(DatasetJob(config, str(tmp_path / "d"), 12, workers=1))
    data, synth = load_dataset(tmp_path / "d"), config.build()
    cfg = TrainConfig(epochs=3, hidden=8, layers=1, dropout=0.0, batch=8, seed=0)
    labelled_runs: list[list[int]] = []
    masks: list = []
    real_relabel, real_train = pipeline.relabel, rnn.train_policy

    def relabel(synth_, states, indices, seed, **kw):
        labelled_runs.append(list(indices))
        controls, planned = real_relabel(synth_, states, indices, seed, **kw)
        planned = np.ones_like(planned)
        planned[0, 3:] = -1.0  # the expert has no satisfying plan from step 3 of the first run
        planned[1, 0] = -1.0  # nor from the start of the second
        return controls, planned

    def train(*args, labelled=None, **kw):
        masks.append(labelled)
        return real_train(*args, labelled=labelled, **kw)

    monkeypatch.setattr(pipeline, "relabel", relabel)
    monkeypatch.setattr(rnn, "train_policy", train)
    snapshots: list = []
    _, info = pipeline.fit_policy(data, synth, cfg, consistent=False, dagger_rounds=1, dagger_size=4, dagger_pool=12,
                                  validation_draws=0, checkpoint=lambda pol, st: snapshots.append(copy.deepcopy(pol)))
    pool = list(range(1_000_000, 1_000_012))
    runs = RnnController(snapshots[0], synth).run_batch(pool, int(data.meta.get("seed") or 0))
    margin = [(0, r.robustness[synth.scored_semantics]) if r.success else (-1, i) for i, r in enumerate(runs)]
    worst = sorted(sorted(range(12), key=lambda i: margin[i])[:4])
    assert labelled_runs == [[pool[i] for i in worst]]
    round_ = info["stages"][1]
    assert round_["new_draws"] == 12 and round_["labelled"] == 3 and round_["labelled_steps"] == 3 + 2 * synth.K
    assert round_["trajectories"] == 12 + 3
    assert masks[0] is None and masks[1].shape == (15, synth.K)
    assert masks[1][:12].all() and masks[1][12].tolist() == [True] * 3 + [False] * (synth.K - 3)
    assert masks[1][13:].all()
    labelled_runs.clear()
    _, whole = pipeline.fit_policy(data, synth, cfg, consistent=False, dagger_rounds=1, dagger_size=4, dagger_pool=12,
                                   validation_draws=0, partial_labels=False)
    assert whole["stages"][1]["labelled"] == 2 and whole["stages"][1]["trajectories"] == 14
