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
