"""Datasets: resumed rather than recomputed, the same on one worker, two, or Ray; imported arrays."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from stlc.errors import StlDatasetError
from stlc.synth import SynthConfig
from stlc.synth.learning.dataset import generate_dataset, import_arrays, load_dataset

ROOT = Path(__file__).resolve().parents[3]
CS2 = ROOT / "specs" / "cs2.stl"


def _config(spec: Path) -> SynthConfig:
    return SynthConfig.from_files(spec)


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
    assert again.size == 6 and (again.robustness["agm"] > 0).all()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["format"] == "stlc-dataset" and meta["seed"] == 3 and "phi2" in meta["spec_text"]
    with pytest.raises(StlDatasetError, match="other settings \\(seed"):
        generate_dataset(_config(CS2), out, target=6, seed=4, batch=4)


def test_dataset_with_two_workers_equals_one(tmp_path: Path) -> None:
    serial = generate_dataset(_config(CS2), tmp_path / "a", target=6, seed=1, batch=3)
    parallel = generate_dataset(_config(CS2), tmp_path / "b", target=6, seed=1, batch=3, workers=2)
    assert np.allclose(serial.states, parallel.states, atol=1e-12)
    assert np.array_equal(serial.indices, parallel.indices)


def test_dataset_on_ray_equals_local(tmp_path: Path) -> None:
    if not os.environ.get("CI"):  # .ci/run installs the [ray] extra: there the test must run
        pytest.importorskip("ray", reason="the optional [ray] extra is not installed")
    import ray

    local = generate_dataset(_config(CS2), tmp_path / "a", target=4, seed=2, batch=2)
    try:
        on_ray = generate_dataset(_config(CS2), tmp_path / "b", target=4, seed=2, batch=2, workers=2,
                                  ray_address="local")
    finally:
        ray.shutdown()
    assert np.allclose(local.states, on_ray.states, atol=1e-12)


def test_load_dataset_refuses_what_is_not_one(tmp_path: Path) -> None:
    with pytest.raises(StlDatasetError, match="not a dataset directory"):
        load_dataset(tmp_path)
    (tmp_path / "meta.json").write_text("{not json")
    with pytest.raises(StlDatasetError, match="not valid JSON"):
        load_dataset(tmp_path)


def test_imported_arrays_are_one_shard_and_refuse_to_overwrite(tmp_path: Path) -> None:
    M, K = 3, 4
    states, reference = np.zeros((M, K + 1, 2)), np.zeros((M, K, 2))
    rob = {s: np.ones(M) for s in ("agm", "agm-unshifted", "standard")}
    data = import_arrays(states, reference, {"spec_name": "s"}, tmp_path / "d", rob)
    assert data.size == M and data.episodes_run == M and data.indices.tolist() == [0, 1, 2]
    assert json.loads((tmp_path / "d" / "meta.json").read_text())["target"] == M
    with pytest.raises(StlDatasetError, match="a dataset exists here"):
        import_arrays(states, reference, {"spec_name": "s"}, tmp_path / "d", rob)
