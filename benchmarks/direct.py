"""The direct solution on the seed paper's two case studies, beside the paper's figures and a
naive variant run on the same episodes.

    python benchmarks/direct.py [--episodes 1000] [--single 20] [--naive 10] [--batch 50]

For each case study (specs/cs1.* and specs/cs2.*, the geometry of shared/casestudies.md):
- ours, batched: ``--episodes`` episodes in lockstep batches (throughput, success rate);
- ours, alone: the first ``--single`` episodes one at a time (``--batch 1``: true latencies);
  with ``--graph``, again with the planner's objective on the torch graph instead of the anchored
  kernel (``stlc/compile/anchored.py``), side by side; with ``--numpy-levels``, with the kernel's
  numpy levels instead of its compiled sweeps (``stlc/compile/anchored_jit.py``); with
  ``--torch-loop``, with the optimizer's torch loop instead of its numpy loop (``stlc/synth/planners/fastplan.py``);
- naive: the first ``--naive`` episodes with the paper-style solver that the notes describe
  (scipy SLSQP with finite-difference gradients, a fixed initial guess of constant speed 0.5 and
  no turn (case study 1) or zero control (case study 2), up to 5 restarts uniform in the control
  box at the first step, warm start by shifting the previous solution); the same CBF filter,
  dynamics, draws and success test as ours.
Success: safe at every step (every b_i(q_k) > 0) and robustness > 0. Writes a Markdown table to
benchmarks/results/direct.md (and prints it). One torch thread, float64.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import scipy.optimize
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import stlc  # noqa: E402
from stlc.synth.planners.reference import MpcProblem  # noqa: E402
from stlc.synth.episodes.runner import EpisodeResult, Synthesizer, summarize  # noqa: E402
from stlc.synth.scenario import load_scenario  # noqa: E402

PAPER = {
    "cs1": {"episode_seconds": 12.8, "solve_seconds": 0.635, "note": "500 satisfying trajectories in about 2 h"},
    "cs2": {"episode_seconds": 2.252, "solve_seconds": None, "note": "1000 satisfying trajectories in about 40 min"},
}


class NaiveSolver:
    """The paper-style reference solve: SLSQP, finite differences, fixed initial guess."""

    def __init__(self, synth: Synthesizer, restarts: int = 5):
        self.synth = synth
        self.restarts = restarts
        self.dyn = synth.dynamics
        lo, hi = np.array(self.dyn.u_low), np.array(self.dyn.u_high)
        self.lo, self.hi = lo, hi
        self.fixed = np.array([0.5, 0.0]) if self.dyn.name == "unicycle" else np.clip(np.zeros(self.dyn.m), lo, hi)

    def _functions(self, history: torch.Tensor, k: int, steps: int):
        problem = self.synth.planner.problem
        evaluate = problem.evaluator(history, k, 1)
        m = self.dyn.m

        def parts(flat: np.ndarray):
            u = torch.as_tensor(flat, dtype=torch.float64).reshape(1, steps, m)
            with torch.no_grad():
                return evaluate(u)

        def objective(flat: np.ndarray) -> float:
            value, _, _ = parts(flat)
            return -float(value[0])

        constraints = []
        if isinstance(problem, MpcProblem):
            first, _, constrained = problem.windows(k)
            if constrained:
                psi_now = problem.psi
                past = problem.to_spec(history[:, first:k])

                def psi_constraints(flat: np.ndarray) -> np.ndarray:
                    u = torch.as_tensor(flat, dtype=torch.float64).reshape(1, steps, m)
                    with torch.no_grad():
                        trace = torch.cat([past, problem.to_spec(self.dyn.rollout(history[:, k], u))], dim=1)
                        psi = psi_now.signal(trace)[0]
                    return np.array([float(psi[s - first]) for s in constrained]) - 1e-6

                constraints.append({"type": "ineq", "fun": psi_constraints})
        return objective, constraints, parts

    def solve(self, history: torch.Tensor, k: int, warm: np.ndarray | None, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
        steps = self.synth.planner.problem.steps(k)
        m = self.dyn.m
        objective, constraints, parts = self._functions(history, k, steps)
        bounds = list(zip(np.tile(self.lo, steps), np.tile(self.hi, steps)))
        starts = [warm] if warm is not None else [np.tile(self.fixed, steps)]
        best, best_ok, best_value = None, False, -math.inf
        tries = 0
        while True:
            x0 = starts[tries] if tries < len(starts) else rng.uniform(np.tile(self.lo, steps), np.tile(self.hi, steps))
            res = scipy.optimize.minimize(objective, x0, method="SLSQP", bounds=bounds, constraints=constraints,
                                          options={"maxiter": 100, "ftol": 1e-6})
            value, rob, ok = parts(res.x)
            good = bool(ok[0]) and float(rob[0]) > 0
            if best is None or (good, float(value[0])) > (best_ok, best_value):
                best, best_ok, best_value = res.x, good, float(value[0])
            tries += 1
            if best_ok or k > 0 or tries > self.restarts:
                break
        return best.reshape(steps, m), best_ok

    def episode(self, index: int, seed: int) -> EpisodeResult:
        synth, dyn = self.synth, self.dyn
        t0 = time.perf_counter()
        draw = synth.draw(index, seed)
        rng = np.random.default_rng([seed, index, 1])
        K = synth.K
        states = torch.zeros(1, K + 1, dyn.n, dtype=torch.float64)
        states[0, 0] = torch.as_tensor(draw.q0)
        barrier = synth.barrier_fn([draw]) if synth.cbf is not None else None
        ref_t, cbf_t, reference, applied = [], [], [], []
        warm = None
        for k in range(K):
            t1 = time.perf_counter()
            plan, _ = self.solve(states[:, : k + 1], k, warm, rng)
            t2 = time.perf_counter()
            u_ref = torch.as_tensor(plan[:1], dtype=torch.float64)
            u = synth.cbf(states[:, k], u_ref, barrier).control if synth.cbf is not None else u_ref
            t3 = time.perf_counter()
            with torch.no_grad():
                states[:, k + 1] = dyn.step(states[:, k], u) + torch.as_tensor(draw.w[k])
            reference.append(u_ref[0].numpy())
            applied.append(u[0].numpy())
            ref_t.append(t2 - t1)
            cbf_t.append(t3 - t2)
            nxt = synth.planner.problem.steps(k + 1) if k + 1 < K else 0
            warm = np.concatenate([plan[1:], plan[-1:].repeat(max(0, nxt - (len(plan) - 1)), 0)])[:nxt].reshape(-1) if nxt else None
        with torch.no_grad():
            trace = synth.to_spec(states)
            rob = {s: float(f(trace)[0]) for s, f in synth.final.items()}
            b = barrier(states, None)[0].numpy() if barrier is not None else np.zeros((K + 1, 0))
        sem = synth.scenario.semantics
        return EpisodeResult(index=index, seed=[seed, index], states=states[0].numpy(), reference=np.array(reference),
                             applied=np.array(applied), barrier_names=synth.barrier_names, barriers=b,
                             cbf_changed=np.zeros(K, bool), cbf_feasible=np.ones(K, bool), obstacles=[],
                             robustness=rob, planned_robustness=np.zeros(K), rescues=0, monitor=[],
                             safe=bool((b > 0).all()), satisfied=rob[sem] > 0, reference_seconds=ref_t,
                             cbf_seconds=cbf_t, episode_seconds=time.perf_counter() - t0)


def fmt_rate(x: float) -> str:
    return f"{100 * x:.1f} %"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--single", type=int, default=20)
    parser.add_argument("--naive", type=int, default=10)
    parser.add_argument("--batch", type=int, default=50)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--cases", default="cs1,cs2")
    parser.add_argument("--graph", action="store_true",
                        help="also run the single episodes with the objective on the torch graph (no anchored kernel)")
    parser.add_argument("--torch-loop", action="store_true",
                        help="also run the single episodes with the optimizer's torch loop (not stlc/synth/planners/fastplan.py)")
    parser.add_argument("--numpy-levels", action="store_true",
                        help="also run the single episodes with the anchored kernel's numpy levels (not compiled)")
    parser.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "direct.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    lines = [
        "# Direct solution: case studies 1 and 2", "",
        f"`python benchmarks/direct.py --episodes {args.episodes} --single {args.single} --naive {args.naive} "
        f"--batch {args.batch} --seed {args.seed}{' --graph' if args.graph else ''}{' --numpy-levels' if args.numpy_levels else ''}{' --torch-loop' if args.torch_loop else ''}`, one torch thread, float64, on this machine "
        "(2-core CPU). Success = safe at every step and robustness > 0. Paper: Mac, 2.6 GHz i7.", "",
        "| case | variant | episodes | success | satisfying | safe | median episode (s) | median reference solve (s) "
        "| trajectories / min | mean robustness of successes (agm / agm-unshifted) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    ratios = []
    for case in args.cases.split(","):
        doc = stlc.load(ROOT / "specs" / f"{case}.stl")
        scenario = load_scenario(ROOT / "specs" / f"{case}.toml")
        synth = Synthesizer(doc, scenario)
        synth.run(1, seed=args.seed + 1, batch=1)  # warm-up: first calls allocate
        rows = []
        results, s = synth.run(args.episodes, seed=args.seed, batch=args.batch)
        rows.append(("ours, batched", s, results))
        single, s1 = synth.run(args.single, seed=args.seed, batch=1)
        rows.append(("ours, one at a time", s1, single))
        if args.graph:  # the same episodes with the planner's objective on the torch graph
            synth.planner.problem.anchored.enabled = False
            graph_single, sg = synth.run(args.single, seed=args.seed, batch=1)
            synth.planner.problem.anchored.enabled = True
            rows.append(("ours, one at a time, torch-graph objective", sg, graph_single))
        if args.torch_loop:  # the same episodes with the optimizer's torch loop (autograd), not its numpy loop
            synth.planner.problem.anchored.fused = False
            torch_single, stl = synth.run(args.single, seed=args.seed, batch=1)
            synth.planner.problem.anchored.fused = True
            rows.append(("ours, one at a time, torch loop", stl, torch_single))
        if args.numpy_levels:  # the same episodes with the anchored kernel's numpy levels, not compiled
            synth.planner.problem.anchored.numpy_levels = True
            levels_single, sl = synth.run(args.single, seed=args.seed, batch=1)
            synth.planner.problem.anchored.numpy_levels = False
            rows.append(("ours, one at a time, numpy-levels objective", sl, levels_single))
        naive_results = []
        if args.naive:
            solver = NaiveSolver(synth)
            t0 = time.perf_counter()
            naive_results = [solver.episode(i, args.seed) for i in range(args.naive)]
            sn = summarize(naive_results, time.perf_counter() - t0, 1)
            rows.append(("naive (FD SLSQP, fixed guess)", sn, naive_results))
            ratios.append((case, sn.median_episode_seconds / s1.median_episode_seconds,
                           sn.success_rate, s1.success_rate))
        for name, summ, res in rows:
            per_min = 60 * summ.episodes / summ.total_seconds
            rob = summ.mean_robustness_successful
            lines.append(f"| {case} | {name} | {summ.episodes} | {fmt_rate(summ.success_rate)} | "
                         f"{fmt_rate(summ.satisfied_rate)} | {fmt_rate(summ.safe_rate)} | "
                         f"{summ.median_episode_seconds:.3f} | {summ.median_reference_solve_seconds:.4f} | "
                         f"{per_min:.0f} | {rob['agm']:.4f} / {rob['agm-unshifted']:.4f} |")
        paper = PAPER[case]
        lines.append(f"| {case} | paper | | | | | {paper['episode_seconds']} | {paper['solve_seconds'] or ''} | | "
                     f"{paper['note']} |")
        failed = [r.index for r in results if not r.success]
        if failed:
            lines.append(f"| {case} | failed episodes (batched run) | {len(failed)} | {failed[:20]} | | | | | | |")
        print("\n".join(lines[-len(rows) - 1 - bool(failed):]), flush=True)
    lines += ["", "Speed-up over the naive variant (median episode, both run one at a time on the same episodes):", ""]
    for case, ratio, naive_rate, ours_rate in ratios:
        lines.append(f"- {case}: {ratio:.1f}x faster; success {fmt_rate(naive_rate)} (naive) vs {fmt_rate(ours_rate)} (ours)")
    lines += ["", "In batched runs the timings are per episode, amortised over the batch "
              "(one reference solve serves every episode of the batch)."]
    text = "\n".join(lines) + "\n"
    Path(args.output).write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
