"""Datasets of satisfying trajectories: generation (parallel, resumable), storage, import.

A dataset is a directory::

    meta.json               what made it: spec text and name, scenario text, dynamics, method,
                            seed, batch, target count, state and control names, control box
    shards/shard-00000.npz  episodes 0 .. B-1 (B = batch), every one of them, satisfying or not
    shards/shard-00001.npz  episodes B .. 2B-1, ...

Each shard holds ``index (E,)``, ``states (E, K+1, n)``, ``reference (E, K, m)`` (the reference
controls: what the RNN learns), ``applied (E, K, m)`` (after the CBF filter), ``robustness_<sem>
(E,)`` for agm, agm-unshifted and standard, ``safe (E,)``, ``satisfied (E,)`` and ``seconds (E,)``.
The dataset is the first ``target`` episodes, in index order, that are safe and satisfying.

Episodes depend only on ``(seed, index)``, so shards are independent units of work: they run in
worker processes (``workers``) or on a Ray cluster (``ray_address``), each worker warm (it builds
the synthesizer once and keeps one torch thread), and a run that is interrupted resumes where it
stopped: finished shards are read back, not recomputed. Shards are written atomically.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import Diagnostic, StlDatasetError
from ...files import atomic_path, output_directory, write_json
from ..episodes import workers as workers_
from ..config import SynthConfig
from ..episodes.runner import REPORTED_SEMANTICS

__all__ = ["Dataset", "generate_dataset", "load_dataset", "import_arrays", "StlDatasetError", "FORMAT"]

FORMAT = "stlc-dataset"
VERSION = 1


def _error(message: str, path: str | os.PathLike[str]) -> StlDatasetError:
    return StlDatasetError(Diagnostic("dataset", message, os.fspath(path), 1, 1))


@dataclass
class Dataset:
    """Satisfying trajectories: ``states (M, K+1, n)``, ``reference (M, K, m)``, and what made them."""

    meta: dict[str, Any]
    states: np.ndarray
    reference: np.ndarray
    robustness: dict[str, np.ndarray]
    indices: np.ndarray
    episodes_run: int  # episodes computed to find them (satisfying or not)
    seconds: float  # their controller time, summed over episodes

    @property
    def size(self) -> int:
        return int(self.states.shape[0])


# ----------------------------------------------------------------------------- storage


def _shard_path(root: Path, shard: int) -> Path:
    return root / "shards" / f"shard-{shard:05d}.npz"


def _write_shard(root: Path, shard: int, arrays: dict[str, np.ndarray]) -> None:
    path = _shard_path(root, shard)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


#: What training reads from a dataset's metadata (``require_meta``).
TRAINING_META = ("spec_text", "spec_file", "spec_name", "scenario_text", "scenario_path", "dynamics", "method",
                 "state_names", "control_names", "u_low", "u_high")


def require_meta(data: "Dataset", keys: tuple[str, ...], path: str | os.PathLike[str]) -> None:
    """An error naming the dataset when its metadata lacks what a stage needs."""
    missing = [k for k in keys if k not in data.meta]
    if missing:
        raise _error(f"meta.json lacks {', '.join(missing)}; the dataset is damaged or not made by stlc",
                     Path(path) / "meta.json")
_SHARD = ("index", "states", "reference", "safe", "satisfied", "seconds",
          *(f"robustness_{s}" for s in REPORTED_SEMANTICS))


def _read_shard(path: Path) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, KeyError):
        return None  # a torn or foreign file: recomputed
    if any(k not in arrays for k in _SHARD) or len({len(arrays[k]) for k in _SHARD}) != 1:
        return None  # not one of ours, or damaged: recomputed (or, when reading, the end of the dataset)
    return arrays


_IDENTITY = ("format", "version", "spec_text", "spec_name", "scenario_text", "dynamics", "method", "seed", "batch")


def generate_dataset(config: SynthConfig, out: str | os.PathLike[str], *, target: int, seed: int = 0,
                     batch: int = 50, workers: int = 1, ray_address: str | None = None,
                     progress: Callable[[int, int], None] | None = None) -> Dataset:
    """Run episodes until ``target`` are safe and satisfying; store and return them.

    ``progress(satisfying, episodes)`` is called as shards finish. An existing directory made with
    the same identity is resumed; one made differently is an error (choose another directory).
    """
    if target < 1:
        raise _error(f"the number of trajectories must be at least 1, got {target}", out)
    root = Path(out)
    synth = config.build()  # fails early on a bad spec or scenario, in this process
    meta = {
        "format": FORMAT, "version": VERSION, **{k: getattr(config, k) for k in (
            "spec_text", "spec_name", "scenario_text", "spec_file", "scenario_path")},
        "dynamics": synth.dynamics.name, "method": synth.method, "seed": seed, "batch": batch,
        "semantics": synth.scenario.semantics, "horizon": synth.K,
        "state_names": list(synth.dynamics.state_names), "control_names": list(synth.dynamics.control_names),
        "u_low": list(synth.dynamics.u_low), "u_high": list(synth.dynamics.u_high),
        "dynamics_options": synth.scenario.dynamics_options if config.dynamics in (None, synth.scenario.dynamics) else {},
    }
    meta_path = root / "meta.json"
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text(encoding="utf-8"))
        except ValueError:
            raise _error("meta.json is not valid JSON; choose another directory", meta_path) from None
        diff = [k for k in _IDENTITY if old.get(k) != meta.get(k)]
        if diff:
            raise _error(f"this directory holds a dataset made with other settings ({', '.join(diff)} differ); "
                         "choose another --out, or remove it", root)
    output_directory(root / "shards")
    done: dict[int, dict[str, np.ndarray]] = {}
    for path in sorted((root / "shards").glob("shard-*.npz")):
        if path.name.endswith(".tmp.npz"):
            continue
        arrays = _read_shard(path)
        if arrays is not None:
            done[int(path.stem.split("-")[1])] = arrays
    meta["target"] = target
    write_json(meta_path, meta)

    def satisfying_prefix() -> tuple[int, int]:
        count, episodes, shard = 0, 0, 0
        while shard in done and count < target:
            a = done[shard]
            count += int((a["safe"] & a["satisfied"]).sum())
            episodes += len(a["index"])
            shard += 1
        return count, episodes

    def report() -> None:
        if progress is not None:
            progress(*satisfying_prefix())

    report()
    if satisfying_prefix()[0] < target:
        if ray_address is not None:
            _run_with_ray(config, root, done, batch, seed, target, satisfying_prefix, report, ray_address, workers)
        elif workers <= 1:
            workers_.use_synthesizer(synth)
            shard = 0
            while satisfying_prefix()[0] < target:
                while shard in done:
                    shard += 1
                arrays = workers_.run_shard(shard, batch, seed)
                _write_shard(root, shard, arrays)
                done[shard] = arrays
                report()
        else:
            _run_with_processes(config, root, done, batch, seed, target, satisfying_prefix, report, workers)
    return load_dataset(root, target=target)


def _next_shards(done: dict[int, Any], running: set[int], start: int):
    shard = start
    while True:
        if shard not in done and shard not in running:
            yield shard
        shard += 1


def _run_with_processes(config, root, done, batch, seed, target, satisfying_prefix, report, workers) -> None:
    with workers_.process_pool(config, workers) as pool:
        running: dict[Future, int] = {}
        shards = _next_shards(done, set(), 0)
        try:
            while satisfying_prefix()[0] < target:
                while len(running) < workers:
                    s = next(shards)
                    running[pool.submit(workers_.run_shard, s, batch, seed)] = s
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    s = running.pop(fut)
                    arrays = fut.result()
                    _write_shard(root, s, arrays)
                    done[s] = arrays
                report()
        finally:
            for fut in running:
                fut.cancel()


def _run_with_ray(config, root, done, batch, seed, target, satisfying_prefix, report, address, workers) -> None:
    try:
        import ray
    except ImportError:
        raise _error("--ray needs Ray: pip install 'stlc[ray]' (or pip install -e '.[ray]' in a checkout)", root) from None
    ray.init(address=None if address in ("", "local") else address, ignore_reinit_error=True,
             log_to_driver=False)

    @ray.remote(num_cpus=1)
    class ShardWorker:  # a warm worker: the synthesizer is built once per actor
        def __init__(self, config):
            workers_.init_worker(config)

        def run(self, shard, batch, seed):
            return workers_.run_shard(shard, batch, seed)

    n = max(1, workers if workers > 1 else int(ray.available_resources().get("CPU", 1)))
    actors = [ShardWorker.remote(config) for _ in range(n)]
    idle = list(actors)
    running: dict[Any, tuple[int, Any]] = {}
    shards = _next_shards(done, set(), 0)
    try:
        while satisfying_prefix()[0] < target:
            while idle:
                actor = idle.pop()
                s = next(shards)
                running[actor.run.remote(s, batch, seed)] = (s, actor)
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                s, actor = running.pop(ref)
                arrays = ray.get(ref)
                _write_shard(root, s, arrays)
                done[s] = arrays
                idle.append(actor)
            report()
    finally:
        for ref in running:
            ray.cancel(ref)


def load_dataset(path: str | os.PathLike[str], target: int | None = None) -> Dataset:
    """Read a dataset directory: the first ``target`` (default: the stored target) satisfying episodes."""
    root = Path(path)
    meta_path = root / "meta.json"
    if not meta_path.is_file():
        raise _error("not a dataset directory (no meta.json); make one with 'stlc dataset'", root)
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except ValueError:
        raise _error("meta.json is not valid JSON", meta_path) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise _error(f"meta.json is not an stlc dataset (format {found!r})", meta_path)
    stored = meta.get("target")
    if stored is not None and (not isinstance(stored, int) or isinstance(stored, bool) or stored < 1):
        raise _error(f"meta.json: 'target' is {stored!r}, expected a positive integer", meta_path)
    target = int(target or stored or 0) or None
    states, reference, indices, robustness = [], [], [], {s: [] for s in REPORTED_SEMANTICS}
    episodes, seconds, shard, count = 0, 0.0, 0, 0
    while True:
        path_s = _shard_path(root, shard)
        if not path_s.exists():
            break
        a = _read_shard(path_s)
        if a is None:
            break
        keep = a["safe"] & a["satisfied"]
        if target is not None:
            room = target - count
            positions = np.flatnonzero(keep)[:room]
            keep = np.zeros_like(keep)
            keep[positions] = True
            completes = positions.size > 0 and count + positions.size >= target
            used = int(positions[-1]) + 1 if completes else len(a["index"])
        else:
            used = len(a["index"])
        states.append(a["states"][keep])
        reference.append(a["reference"][keep])
        indices.append(a["index"][keep])
        for s in REPORTED_SEMANTICS:
            robustness[s].append(a[f"robustness_{s}"][keep])
        episodes += used
        seconds += float(a["seconds"][:used].sum())
        count += int(keep.sum())
        shard += 1
        if target is not None and count >= target:
            break
    if not states:
        raise _error("the dataset has no finished shard yet", root)
    return Dataset(meta, np.concatenate(states), np.concatenate(reference),
                   {s: np.concatenate(v) for s, v in robustness.items()}, np.concatenate(indices), episodes, seconds)


def import_arrays(states: np.ndarray, reference: np.ndarray, meta: dict[str, Any], out: str | os.PathLike[str],
                  robustness: dict[str, np.ndarray]) -> Dataset:
    """Store trajectories made elsewhere (e.g. the authors' ``.npy`` files) as one shard of a dataset."""
    root = Path(out)
    if (root / "meta.json").exists():
        raise _error("a dataset exists here; choose another --out", root)
    M = states.shape[0]
    output_directory(root / "shards")
    arrays = {"index": np.arange(M), "states": states, "reference": reference, "applied": reference,
              "safe": np.ones(M, bool), "satisfied": np.ones(M, bool), "seconds": np.zeros(M)}
    for s in REPORTED_SEMANTICS:
        arrays[f"robustness_{s}"] = robustness[s]
    _write_shard(root, 0, arrays)
    meta = {"format": FORMAT, "version": VERSION, "target": M, "batch": M, **meta}
    write_json(root / "meta.json", meta)
    return load_dataset(root)
