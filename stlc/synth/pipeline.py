"""The RNN pipeline's evaluation and the import of the authors' datasets.

``evaluate`` runs N random tests (initial states and obstacles drawn from the scenario with a seed
of their own, never seen in training) under the RNN+CBF controller and, on the same tests, under
the direct solution; it reports success (safe and satisfying), robustness (both AGM variants beside
the dataset's), safety violations and timings. Latencies are measured on tests run one at a time;
success and robustness on all tests run in lockstep.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch

from .dataset import Dataset
from .rnn import LstmPolicy, RnnController
from .runner import EpisodeResult, Synthesizer, summarize

__all__ = ["evaluate", "authors_arrays"]


def _mean(values) -> float:
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def _robustness_stats(results: list[EpisodeResult], prefix: str) -> dict[str, float]:
    out = {}
    for s in ("agm", "agm-unshifted", "standard"):
        key = s.replace("-", "_")
        out[f"{prefix}_mean_robustness_{key}"] = _mean(r.robustness[s] for r in results)
        out[f"{prefix}_mean_robustness_{key}_successful"] = _mean(r.robustness[s] for r in results if r.success)
    return out


def evaluate(policy: LstmPolicy, synth: Synthesizer, *, tests: int = 1000, seed: int = 1, batch: int = 1000,
             timing_tests: int = 50, direct: bool = True, direct_batch: int = 50, dataset: Dataset | None = None,
             on_progress=None) -> tuple[dict[str, Any], list[EpisodeResult], list[EpisodeResult]]:
    """Test the RNN+CBF controller (and the direct solution) on ``tests`` random tests."""
    torch.set_num_threads(1)
    controller = RnnController(policy, synth)
    rnn: list[EpisodeResult] = []
    t0 = time.perf_counter()
    for start in range(0, tests, batch):
        rnn.extend(controller.run_batch(list(range(start, min(start + batch, tests))), seed))
        if on_progress is not None:
            on_progress("rnn", len(rnn))
    rnn_seconds = time.perf_counter() - t0
    # latencies: one test at a time (the controller as it would run on a robot)
    controller.run_batch([0], seed)  # warm-up
    step_times, trajectory_times, cbf_times = [], [], []
    for i in range(min(timing_tests, tests)):
        r = controller.run_batch([i], seed)[0]
        step_times.extend(r.reference_seconds)
        cbf_times.extend(r.cbf_seconds)
        trajectory_times.append(r.episode_seconds)
    report: dict[str, Any] = {
        "tests": tests, "test_seed": seed,
        "rnn_success_rate": sum(r.success for r in rnn) / tests,
        "rnn_satisfied_rate": sum(r.satisfied for r in rnn) / tests,
        "rnn_safety_violations": sum(not r.safe for r in rnn),
        "rnn_steps_without_safe_control": int(sum((~r.cbf_feasible).sum() for r in rnn)),
        **_robustness_stats(rnn, "rnn"),
        "rnn_step_median_seconds": float(np.median(step_times)),
        "rnn_cbf_step_median_seconds": float(np.median(cbf_times)),
        "rnn_trajectory_median_seconds": float(np.median(trajectory_times)),
        "rnn_batched_seconds_per_test": rnn_seconds / tests,
        "rnn_failed_tests": [r.index for r in rnn if not r.success][:100],
    }
    if dataset is not None:
        for s in ("agm", "agm-unshifted", "standard"):
            report[f"dataset_mean_robustness_{s.replace('-', '_')}"] = float(np.mean(dataset.robustness[s]))
        report["dataset_size"] = dataset.size
    direct_results: list[EpisodeResult] = []
    if direct:
        direct_results, summary = synth.run(tests, seed=seed, batch=direct_batch,
                                            on_step=(lambda n: on_progress("direct", n)) if on_progress else None)
        report.update({
            "direct_success_rate": summary.success_rate,
            "direct_safety_violations": summary.safety_violations,
            **_robustness_stats(direct_results, "direct"),
            "direct_episode_median_seconds_batched": summary.median_episode_seconds,
            "direct_reference_solve_median_seconds_batched": summary.median_reference_solve_seconds,
            "direct_batch": direct_batch,
        })
    return report, rnn, direct_results


def authors_arrays(Q: np.ndarray, U: np.ndarray, control_scale: tuple[float, ...], synth: Synthesizer) -> tuple[
        np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The authors' ``Q (M, n, K+1)``, ``U (M, m, K)`` as ``states (M, K+1, n)``, ``reference (M, K, m)``.

    ``control_scale`` multiplies each control component (case study 1's code units: ``v = v_code / 2``,
    ``omega = w_code / 6``, so ``(0.5, 1/6)``). Returns the robustness of every trajectory under our
    semantics as well.
    """
    dyn = synth.dynamics
    if Q.ndim != 3 or U.ndim != 3 or Q.shape[0] != U.shape[0]:
        raise ValueError(f"expected Q (M, n, K+1) and U (M, m, K), got {Q.shape} and {U.shape}")
    if Q.shape[1] != dyn.n or U.shape[1] != dyn.m:
        raise ValueError(f"Q has {Q.shape[1]} state components and U {U.shape[1]} controls; the {dyn.name} "
                         f"dynamics have {dyn.n} ({', '.join(dyn.state_names)}) and {dyn.m} "
                         f"({', '.join(dyn.control_names)})")
    if Q.shape[2] != U.shape[2] + 1 or Q.shape[2] != synth.K + 1:
        raise ValueError(f"Q has {Q.shape[2]} steps and U {U.shape[2]}; the spec's horizon needs {synth.K + 1} and {synth.K}")
    if len(control_scale) != dyn.m:
        raise ValueError(f"--control-scale needs {dyn.m} factors, got {len(control_scale)}")
    states = np.ascontiguousarray(np.transpose(Q, (0, 2, 1)), dtype=np.float64)
    reference = np.ascontiguousarray(np.transpose(U, (0, 2, 1)) * np.asarray(control_scale), dtype=np.float64)
    with torch.no_grad():
        trace = synth.problem.to_spec(torch.as_tensor(states))
        rob = {s: f(trace).numpy() for s, f in synth.final.items()}
    return states, reference, rob
