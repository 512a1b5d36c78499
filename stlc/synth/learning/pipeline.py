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

from ..config import (DAGGER_EPOCH_DIVISOR, DAGGER_POOL, DAGGER_ROUNDS, DAGGER_SIZE, VALIDATION_DRAWS,
                     VALIDATION_OFFSET, SynthConfig)
from .dataset import Dataset
from .rnn import LstmPolicy, RnnController
from ..episodes.runner import REPORTED_SEMANTICS, EpisodeResult, Synthesizer
from ..episodes.workers import process_pool, relabel_chunk

__all__ = ["evaluate", "authors_arrays", "mode_labels", "consistent_subset", "relabel", "fit_policy"]


def _mean(values) -> float:
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def _robustness_stats(results: list[EpisodeResult], prefix: str) -> dict[str, float]:
    out = {}
    for s in REPORTED_SEMANTICS:
        key = s.replace("-", "_")
        out[f"{prefix}_mean_robustness_{key}"] = _mean(r.robustness[s] for r in results)
        out[f"{prefix}_mean_robustness_{key}_successful"] = _mean(r.robustness[s] for r in results if r.success)
    return out


def _run_tests(controller: RnnController, tests: int, seed: int, batch: int, on_progress, kind: str
               ) -> tuple[list[EpisodeResult], float]:
    """Every test under ``controller``, ``batch`` in lockstep; the results and the seconds they took."""
    results: list[EpisodeResult] = []
    t0 = time.perf_counter()
    for start in range(0, tests, batch):
        results.extend(controller.run_batch(list(range(start, min(start + batch, tests))), seed))
        if on_progress is not None:
            on_progress(kind, len(results))
    return results, time.perf_counter() - t0


def _latencies(controller: RnnController, tests: int, seed: int) -> tuple[list[EpisodeResult], list[float]]:
    """Tests run one at a time (the controller as it would run on a robot): results and per-step times."""
    controller.run_batch([0], seed)  # warm-up
    results = [controller.run_batch([i], seed)[0] for i in range(tests)]
    return results, [t for r in results for t in r.reference_seconds]


def evaluate(policy: LstmPolicy, synth: Synthesizer, *, tests: int = 1000, seed: int = 1, batch: int = 1000,
             timing_tests: int = 50, direct: bool = True, direct_batch: int = 50, guard: bool = True,
             dataset: Dataset | None = None, on_progress=None
             ) -> tuple[dict[str, Any], list[EpisodeResult], list[EpisodeResult], list[EpisodeResult]]:
    """Test the RNN+CBF controller (the paper's), the monitor-guarded one (``guard``) and the
    direct solution (``direct``) on the same ``tests`` random tests; the figures and the results
    of each (empty lists for what was not run)."""
    torch.set_num_threads(1)
    controller = RnnController(policy, synth)
    rnn, rnn_seconds = _run_tests(controller, tests, seed, batch, on_progress, "rnn")
    timed, step_times = _latencies(controller, min(timing_tests, tests), seed)
    cbf_times = [t for r in timed for t in r.cbf_seconds]
    trajectory_times = [r.episode_seconds for r in timed]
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
    guarded: list[EpisodeResult] = []
    if guard:
        keeper = RnnController(policy, synth, guard=True)
        guarded, guarded_seconds = _run_tests(keeper, tests, seed, batch, on_progress, "guarded")
        timed, _ = _latencies(keeper, min(timing_tests, tests), seed)
        handed = [r for r in guarded if r.handovers.any()]
        timed_handed = [r.episode_seconds for r in timed if r.handovers.any()]
        report.update({
            "guarded_success_rate": sum(r.success for r in guarded) / tests,
            "guarded_satisfied_rate": sum(r.satisfied for r in guarded) / tests,
            "guarded_safety_violations": sum(not r.safe for r in guarded),
            **_robustness_stats(guarded, "guarded"),
            "guarded_handover_tests": len(handed),
            "guarded_handover_steps": int(sum(r.handovers.sum() for r in guarded)),
            "guarded_trajectory_median_seconds": float(np.median([r.episode_seconds for r in timed])),
            "guarded_trajectory_with_handover_median_seconds": float(np.median(timed_handed)) if timed_handed
            else None,
            "guarded_batched_seconds_per_test": guarded_seconds / tests,
            "guarded_failed_tests": [r.index for r in guarded if not r.success][:100],
        })
    if dataset is not None:
        for s in REPORTED_SEMANTICS:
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
    return report, rnn, guarded, direct_results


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
        trace = synth.to_spec(torch.as_tensor(states), torch.as_tensor(reference))
        rob = {s: f(trace).numpy() for s, f in synth.final.items()}
    return states, reference, rob


def mode_labels(states: np.ndarray, synth: Synthesizer) -> np.ndarray:
    """Which alternative of each multi-alternative goal a trajectory took: ``(M, goals)`` ints.

    For phi1 this is A (0) or B (1). The first alternative whose robustness is positive within the
    goal's window counts; -1 where none is.
    """
    from ..planners.guesses import StateRobustness, goals_of

    goals = [g for g in goals_of(synth.spec, states=synth.dynamics.state_names) if len(g.alternatives) > 1]
    names = tuple(s.name for s in synth.spec.signals)
    q = torch.as_tensor(states)
    trace = synth.to_spec(q, q.new_zeros(*q.shape[:-1], synth.dynamics.m)).numpy()  # the goals read states only
    labels = np.full((states.shape[0], len(goals)), -1, dtype=np.int64)
    for j, goal in enumerate(goals):
        lo, hi = goal.lo, min(goal.hi, trace.shape[1] - 1)
        first = np.full((states.shape[0], len(goal.alternatives)), np.iinfo(np.int64).max)
        for a, target in enumerate(goal.alternatives):
            inside = StateRobustness(target.spec.formula, names)(torch.as_tensor(trace[:, lo : hi + 1])).numpy() > 0
            hit = inside.any(1)
            first[hit, a] = inside[hit].argmax(1)
        some = first.min(1) < np.iinfo(np.int64).max
        labels[some, j] = first[some].argmin(1)
    return labels


def consistent_subset(states: np.ndarray, labels: np.ndarray, neighbours: int = 10) -> np.ndarray:
    """Trajectories whose mode agrees with the majority of their nearest initial states.

    Imitation by least squares averages demonstrations that choose different alternatives from
    nearly the same start (heading between A and B reaches neither); dropping the minority of each
    neighbourhood makes the demonstrated choice a learnable function of the initial state.
    """
    M = states.shape[0]
    if labels.shape[1] == 0 or M <= neighbours:
        return np.ones(M, dtype=bool)
    x = states[:, 0, :]
    x = (x - x.mean(0)) / np.maximum(x.std(0), 1e-12)
    d = ((x[:, None] - x[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    near = np.argsort(d, axis=1)[:, :neighbours]
    keep = np.ones(M, dtype=bool)
    for j in range(labels.shape[1]):
        votes = labels[near, j]
        majority = np.array([np.bincount(v[v >= 0]).argmax() if (v >= 0).any() else -1 for v in votes])
        keep &= labels[:, j] == majority
    return keep


def relabel(synth: Synthesizer, states: np.ndarray, indices: list[int], seed: int, *, applied: np.ndarray | None = None,
            batch: int = 50, workers: int = 1, worker_config: SynthConfig | None = None,
            draws: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``synth.relabel`` over many trajectories (with the controls ``applied`` along them, which a
    spec on inputs reads), in batches, on ``workers`` processes if asked (``worker_config`` rebuilds
    ``synth`` in each). ``draws``: the episodes' draws where they are not the scenario's for
    ``(seed, index)`` (a falsifier's); those are labelled in this process."""
    chunks = [(states[i : i + batch], indices[i : i + batch], None if applied is None else applied[i : i + batch],
               None if draws is None else draws[i : i + batch]) for i in range(0, len(indices), batch)]
    if workers <= 1 or worker_config is None or len(chunks) == 1 or draws is not None:
        parts = [synth.relabel(X, idx, seed, U, draws=D) for X, idx, U, D in chunks]
    else:
        with process_pool(worker_config, workers) as pool:
            parts = list(pool.map(relabel_chunk, [c[0] for c in chunks], [c[1] for c in chunks],
                                  [seed] * len(chunks), [c[2] for c in chunks]))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def worst_runs(runs: list[EpisodeResult], semantics: str, count: int) -> np.ndarray:
    """The positions of the ``count`` runs where a controller did worst: its failures (in their
    order), then the least robust in ``semantics``."""
    margin = np.array([run.robustness[semantics] if run.success else -np.inf for run in runs])
    return np.argsort(margin, kind="stable")[:count]


def labelled_steps(planned: np.ndarray, partial: bool) -> np.ndarray:
    """Which steps of relabelled runs keep the expert's label, from the robustness of its plan at
    each step ``(E, K)`` (negative where no plan satisfies): the steps before the first that has
    none (``partial``), or every step of the runs where none is missing."""
    ok = planned > 0
    if partial:
        return np.cumprod(ok, axis=1).astype(bool)
    return np.repeat(ok.all(1, keepdims=True), ok.shape[1], axis=1)


def fit_policy(dataset: Dataset, synth: Synthesizer, config, *, consistent: bool = True,
               dagger_rounds: int = DAGGER_ROUNDS, dagger_size: int = DAGGER_SIZE, dagger_epochs: int | None = None,
               dagger_pool: int = DAGGER_POOL, partial_labels: bool = True, validation_draws: int = VALIDATION_DRAWS,
               workers: int = 1, worker_config: SynthConfig | None = None,
               on_stage=None, on_epoch=None, checkpoint=None, counterexamples=None, counterexample_rounds: int = 0):
    """Train the LSTM on ``dataset`` (optionally its consistent subset), then ``dagger_rounds`` of DAgger.

    Each round runs the policy in closed loop (RNN+CBF) from ``dagger_pool`` new draws (at least
    ``dagger_size``) and has the expert label the ``dagger_size`` runs where it did worst: the
    failures first, then the least robust. With ``partial_labels`` a run is labelled up to the
    step before the expert's first plan that no longer satisfies (what to do before it was too
    late; the network still reads the later states); without it, only runs whose every plan
    satisfies are kept. After every stage (the imitation, each round) the policy runs in closed
    loop on the same ``validation_draws`` held-out draws; the stage with the highest success is
    returned (the later one on a tie; with ``validation_draws = 0`` the last stage). The imitation
    loss picks each stage's epoch, but a lower loss is not always a better controller, and the
    rounds' success goes up and down by a few tenths of a percent. Returns the policy and what was
    done (sizes, losses, validation success, seconds per stage, the stage kept). ``checkpoint(policy,
    stages)`` is called after every stage, so an interrupted training keeps its last stage.

    ``counterexample_rounds`` rounds of counterexample-guided training follow (``stlc train
    --falsify``): ``counterexamples(policy, r)`` falsifies the current policy and returns the
    episodes it found, least robust first (``EpisodeResult``s with their ``EpisodeDraw``s) and a
    summary of the search; the expert labels the states the policy visited there, as in a DAgger
    round, and the policy trains on. A last call (``r = counterexample_rounds``) falsifies the
    final policy, for the report only.
    """
    import copy
    import time as _time

    from .rnn import train_policy

    if validation_draws < 0 or dagger_rounds < 0 or dagger_size < 1 or dagger_pool < 1:
        raise ValueError(f"fit_policy needs validation_draws >= 0, dagger_rounds >= 0, dagger_size >= 1 and "
                         f"dagger_pool >= 1; got {validation_draws}, {dagger_rounds}, {dagger_size} and {dagger_pool}")
    states, reference = dataset.states, dataset.reference
    dagger_epochs = dagger_epochs or max(1, config.epochs // DAGGER_EPOCH_DIVISOR)
    info: dict[str, Any] = {"dataset_size": dataset.size, "dagger_epochs": dagger_epochs,
                            "validation_draws": validation_draws}
    if consistent:
        keep = consistent_subset(states, mode_labels(states, synth))
        states, reference = states[keep], reference[keep]
    info["consistent_size"] = int(states.shape[0])
    meta = dataset.meta
    seed = int(meta.get("seed") or 0)
    stages = []
    best: tuple[float, int, LstmPolicy] | None = None
    validation = list(range(VALIDATION_OFFSET, VALIDATION_OFFSET + validation_draws))
    pool = max(dagger_pool, dagger_size)  # each round's new draws

    def closed_loop(policy: LstmPolicy, indices: list[int]) -> list[EpisodeResult]:
        controller = RnnController(policy, synth)
        return [run for start in range(0, len(indices), 100)
                for run in controller.run_batch(indices[start : start + 100], seed)]

    def validate(policy: LstmPolicy, stage: dict[str, Any]) -> None:
        nonlocal best
        if validation_draws:
            t = _time.perf_counter()
            success = float(np.mean([run.success for run in closed_loop(policy, validation)]))
            stage.update({"validation_success": success, "validation_seconds": _time.perf_counter() - t})
            if best is None or success >= best[0]:
                best = (success, len(stages), copy.deepcopy(policy))
        stages.append(stage)
        if checkpoint is not None:
            checkpoint(policy, stages)

    t0 = _time.perf_counter()
    if on_stage is not None:
        on_stage("train", 0)
    result = train_policy(states, reference, meta["u_low"], meta["u_high"], config, on_epoch=on_epoch)
    policy = result.policy
    labelled = np.ones(reference.shape[:2], dtype=bool)
    validate(policy, {"stage": "imitation", "trajectories": int(states.shape[0]), "seconds": result.seconds,
                      "validation_loss": result.validation_loss[result.best_epoch - 1],
                      "best_epoch": result.best_epoch})
    def learn_from(runs: list[EpisodeResult], draws, t1: float, stage: dict[str, Any]) -> None:
        """A round's labels: the expert along the policy's ``runs`` (at ``draws`` where they are not
        the scenario's), added to the aggregate; then training on from the current weights (the
        aggregate grows each round, and a warm start needs fewer epochs than a fresh fit)."""
        nonlocal states, reference, labelled, policy
        X = np.stack([run.states for run in runs])
        applied = np.stack([run.applied for run in runs])
        L, P = relabel(synth, X, [run.index for run in runs], seed, applied=applied, workers=workers,
                       worker_config=worker_config, draws=draws)
        steps = labelled_steps(P, partial_labels)
        good = steps.any(1)
        states, reference = np.concatenate([states, X[good]]), np.concatenate([reference, L[good]])
        labelled = np.concatenate([labelled, steps[good]])
        label_seconds = _time.perf_counter() - t1
        result = train_policy(states, reference, meta["u_low"], meta["u_high"], config, on_epoch=on_epoch,
                              init=policy, epochs=dagger_epochs, labelled=labelled)
        policy = result.policy
        validate(policy, {**stage, "labelled": int(good.sum()), "labelled_steps": int(steps[good].sum()),
                          "trajectories": int(states.shape[0]), "label_seconds": label_seconds,
                          "seconds": result.seconds, "validation_loss": result.validation_loss[result.best_epoch - 1],
                          "best_epoch": result.best_epoch})

    for r in range(dagger_rounds):
        if on_stage is not None:
            on_stage("dagger", r + 1)
        t1 = _time.perf_counter()
        offset = 1_000_000 * (r + 1)  # draws that no dataset episode and no test uses
        runs = closed_loop(policy, list(range(offset, offset + pool)))
        rnn_success = float(np.mean([run.success for run in runs]))
        runs = [runs[i] for i in sorted(worst_runs(runs, synth.scored_semantics, dagger_size))]
        learn_from(runs, None, t1, {"stage": f"dagger {r + 1}", "rnn_success_on_new_draws": rnn_success,
                                    "new_draws": pool})
    for r in range(counterexample_rounds):
        if on_stage is not None:
            on_stage("falsify", dagger_rounds + r + 1)
        t1 = _time.perf_counter()
        runs, draws, search = counterexamples(policy, r)
        learn_from(runs, draws, t1, {"stage": f"falsify {r + 1}", "falsifier": search})
    kept = len(stages) - 1
    if best is not None:
        _, kept, policy = best
    if counterexample_rounds:
        info["falsifier_after"] = counterexamples(policy, counterexample_rounds)[2]
    info.update({"stages": stages, "train_seconds": _time.perf_counter() - t0, "final_size": int(states.shape[0]),
                 "dagger_rounds": dagger_rounds, "consistent": consistent, "kept_stage": stages[kept]["stage"]})
    return policy, info
