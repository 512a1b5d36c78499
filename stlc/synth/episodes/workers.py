"""Worker processes that each keep one warm ``Synthesizer``: dataset shards and DAgger labels.

Building a synthesizer (parsing, compiling, the aimed-guess lattice) costs far more than one
shard, so each worker builds it once, from a ``SynthConfig`` (texts travel, objects do not), and
keeps one torch thread. Local workers are spawned processes (fork after torch threads is
unsafe); Ray actors call the same functions.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

from ..config import SynthConfig

if TYPE_CHECKING:
    from .runner import Synthesizer

__all__ = ["init_worker", "synthesizer", "use_synthesizer", "run_shard", "relabel_chunk", "process_pool", "pack"]

_STATE: dict[str, "Synthesizer"] = {}  # this process's synthesizer, under "synth"


def init_worker(config: SynthConfig) -> None:
    """Build this process's synthesizer (a pool's initializer, or a Ray actor's constructor)."""
    import torch

    torch.set_num_threads(1)
    _STATE["synth"] = config.build()


def use_synthesizer(synth: "Synthesizer") -> None:
    """Run the worker functions in this process with ``synth`` (one worker: no pool)."""
    _STATE["synth"] = synth


def synthesizer() -> "Synthesizer":
    return _STATE["synth"]


def pack(results) -> dict[str, np.ndarray]:
    """Episode results as the arrays of a dataset shard (``dataset`` documents them)."""
    from .runner import REPORTED_SEMANTICS

    out = {
        "index": np.array([r.index for r in results], dtype=np.int64),
        "states": np.stack([r.states for r in results]),
        "reference": np.stack([r.reference for r in results]),
        "applied": np.stack([r.applied for r in results]),
        "safe": np.array([r.safe for r in results]),
        "satisfied": np.array([r.satisfied for r in results]),
        "seconds": np.array([r.episode_seconds for r in results]),
    }
    for s in REPORTED_SEMANTICS:
        out[f"robustness_{s}"] = np.array([r.robustness[s] for r in results])
    return out


def run_shard(shard: int, batch: int, seed: int) -> dict[str, np.ndarray]:
    """Episodes ``shard * batch .. (shard + 1) * batch - 1``, packed."""
    return pack(synthesizer().run_batch(list(range(shard * batch, (shard + 1) * batch)), seed))


def relabel_chunk(states: np.ndarray, indices: list[int], seed: int,
                  applied: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The expert's controls along ``states`` (``Synthesizer.relabel``)."""
    return synthesizer().relabel(states, indices, seed, applied)


def process_pool(config: SynthConfig, workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes, each with its synthesizer built."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=init_worker, initargs=(config,))
