"""The CBF filter's cost and answers: the one-robot fast path beside the batched multi-start SQP.

    python benchmarks/cbf.py [--model runs/cs1-rnn/model.pt]

Case study 1's unicycle with four circular obstacles (alpha 0.7, weights 1 and 0.03): a reference
that is already safe and one the filter must change; random batches of states and references;
and, for both paths on the same random instances (states uniform over the workspace, obstacles
anywhere, references partly outside the box), how often the fast path's answer costs more than the
multi-start's (a different local optimum of the non-convex problem) and how often either is unsafe.
With ``--model``, also the filter calls of case study 1 closed loops (the model's RNN+CBF on 30
tests, one robot at a time), replayed through both paths. Then the fast path compiled by numba
against the same path on Python floats, on the same acting calls. One torch thread, float64, medians.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stlc.synth.safety.cbf import CbfFilter, circle_barriers  # noqa: E402
from stlc.synth.dynamics import unicycle  # noqa: E402

f64 = torch.float64


def timed(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def random_instances(B: int, seed: int):
    """States safe now, four obstacles of radius 0.3-1.3 anywhere, references 20 % beyond the box."""
    dyn = unicycle()
    g = torch.Generator().manual_seed(seed)
    q = torch.rand((B, 3), generator=g, dtype=f64) * torch.tensor([10, 10, 2 * math.pi], dtype=f64)
    centres = torch.rand((B, 4, 2), generator=g, dtype=f64) * 10
    radii = 0.3 + torch.rand((B, 4), generator=g, dtype=f64)
    lo, hi = dyn.bounds(q)
    refs = lo + (hi - lo) * (1.4 * torch.rand((B, 2), generator=g, dtype=f64) - 0.2)
    keep = (circle_barriers(centres, radii)(q[:, None], None)[:, 0] > 0).all(-1)
    return q[keep], refs[keep], circle_barriers(centres[keep], radii[keep])


def compare(label: str, calls, fast: CbfFilter, multi: CbfFilter) -> str:
    """One row: per acting call, both paths' median time (each path over all calls in turn, twice,
    the second pass timed) and the fast path's extra cost."""
    w = torch.tensor(fast.weights, dtype=f64)
    tensors = [(torch.tensor([q], dtype=f64), torch.tensor([u], dtype=f64)) for q, u, _ in calls]
    t_fast, t_multi, answers_fast, answers_multi = [], [], [], []
    for _ in range(2):
        t_fast.clear()
        answers_fast.clear()
        for q, u, barrier in calls:
            t0 = time.perf_counter()
            answers_fast.append(fast.one(q, u, barrier.floats(0)))
            t_fast.append(time.perf_counter() - t0)
    for _ in range(2):
        t_multi.clear()
        answers_multi.clear()
        for (qt, ut), (_, _, barrier) in zip(tensors, calls):
            t0 = time.perf_counter()
            answers_multi.append(multi(qt, ut, barrier))
            t_multi.append(time.perf_counter() - t0)
    costlier, extra, unsafe = 0, [], [0, 0]
    for a, b, (_, ut) in zip(answers_fast, answers_multi, tensors):
        unsafe[0] += not a.feasible
        unsafe[1] += not bool(b.feasible[0])
        ca = float(((torch.tensor(a.control, dtype=f64) - ut[0]) ** 2 * w).sum())
        cb = float(((b.control[0] - ut[0]) ** 2 * w).sum())
        if ca > cb + 1e-6:
            costlier += 1
            extra.append(ca - cb)
    n = len(calls)
    return (f"| {label} | {n} | {1e6 * statistics.median(t_fast):.0f} | {1e6 * statistics.median(t_multi):.0f} | "
            f"{statistics.median(t_multi) / statistics.median(t_fast):.0f}x | {costlier} ({100 * costlier / n:.1f} %) | "
            f"{statistics.median(extra) if extra else 0:.4f} | {unsafe[0]} / {unsafe[1]} | "
            f"{statistics.median(a.iterations for a in answers_fast):.0f} |")


def compiled_rows(label: str, calls, dyn, alpha, weights) -> str:
    """One row: the fast path compiled (``cbf_jit``) and on Python floats on the same acting calls,
    timed call by call in turn (two passes, the second timed), and whether every answer is equal."""
    compiled = CbfFilter(dyn, alpha=alpha, weights=weights)
    floats = CbfFilter(dyn, alpha=alpha, weights=weights)
    floats.compiled = False
    t_c, t_p, equal = [], [], 0
    for _ in range(2):
        t_c.clear()
        t_p.clear()
        equal = 0
        for q, u, barrier in calls:
            t0 = time.perf_counter()
            a = compiled.one(q, u, barrier.floats(0))
            t1 = time.perf_counter()
            b = floats.one(q, u, barrier.floats(0))
            t2 = time.perf_counter()
            t_c.append(t1 - t0)
            t_p.append(t2 - t1)
            equal += a == b
    ran = "yes" if compiled._model is not None else "NO (numba missing)"
    return (f"| {label} | {len(calls)} | {1e6 * statistics.median(t_c):.1f} | {1e6 * statistics.median(t_p):.1f} | "
            f"{statistics.median(t_p) / statistics.median(t_c):.1f}x | {equal} of {len(calls)} | {ran} |")


def closed_loop_calls(model: str):
    """The acting filter calls of 30 case study 1 tests under the model's RNN+CBF, one robot each."""
    from stlc.synth.config import SynthConfig
    from stlc.synth.learning.rnn import RnnController, load_policy

    policy, info = load_policy(model)
    synth = SynthConfig.from_json(info, method=None).build()
    calls = []
    original = synth.cbf.one

    def spy(q, u, barriers):
        result = original(q, u, barriers)
        if result.iterations:
            calls.append((list(q), list(u), barriers.parent))
        return result

    synth.cbf.one = spy
    controller = RnnController(policy, synth)
    for i in range(30):
        controller.run_batch([i], 1)
    return calls, synth.cbf


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", help="a case study 1 model (stlc train) for the closed-loop rows")
    args = parser.parse_args()
    torch.set_num_threads(1)
    dyn = unicycle()
    fast = CbfFilter(dyn, alpha=0.7, weights=(1.0, 0.03))
    multi = CbfFilter(dyn, alpha=0.7, weights=(1.0, 0.03), fast=False)
    q = torch.tensor([[3.0, 1.5, 0.0]], dtype=f64)
    centres = torch.tensor([[[4.2, 1.5], [1.5, 5.0], [5.0, 8.5], [8.5, 5.0]]], dtype=f64)
    barrier = circle_barriers(centres, torch.full((1, 4), 0.5, dtype=f64))
    safe_ref = torch.tensor([[0.2, 0.0]], dtype=f64)
    acting_ref = torch.tensor([[1.0, 0.0]], dtype=f64)
    assert not bool(fast(q, safe_ref, barrier).changed[0]) and bool(fast(q, acting_ref, barrier).changed[0])
    print("## Cost per call\n")
    print("| case | batch | fast path (ms) | multi-start (ms) | ratio |")
    print("|---|---:|---:|---:|---:|")
    for name, ref in (("reference already safe", safe_ref), ("filter acts", acting_ref)):
        one = timed(lambda: fast.one(q[0].tolist(), ref[0].tolist(), barrier.floats(0)), 300)
        many = timed(lambda: multi(q, ref, barrier), 100)
        print(f"| {name} | 1 | {1e3 * one:.4f} | {1e3 * many:.3f} | {many / one:.0f}x |")
    g = torch.Generator().manual_seed(0)
    for B in (50, 1000):
        states = torch.rand((B, 3), generator=g, dtype=f64) * torch.tensor([10, 10, 6.28], dtype=f64)
        cs = torch.rand((B, 4, 2), generator=g, dtype=f64) * 10
        keep = (circle_barriers(cs, torch.full((B, 4), 0.5, dtype=f64))(states[:, None], None)[:, 0] > 0).all(-1)
        states, cs = states[keep], cs[keep]
        bar = circle_barriers(cs, torch.full((cs.shape[0], 4), 0.5, dtype=f64))
        refs = torch.rand((states.shape[0], 2), generator=g, dtype=f64) - torch.tensor([0.0, 0.5], dtype=f64)
        acting = float(fast(states, refs, bar).changed.double().mean())
        t_fast = timed(lambda: fast(states, refs, bar), 10)
        t_multi = timed(lambda: multi(states, refs, bar), 10)
        print(f"| random states, {100 * acting:.0f} % acting | {states.shape[0]} | {1e3 * t_fast:.2f} | "
              f"{1e3 * t_multi:.2f} | {t_multi / t_fast:.1f}x |")
    print("\n## Acting calls, one robot: time and answers of both paths\n")
    print("| calls | n | fast path median (us) | multi-start median (us) | ratio | fast path costlier | "
          "median extra cost | unsafe (fast / multi) | fast path SQP iterations (median) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    qs, refs, bars = random_instances(3000, 1)
    calls = []
    for i in range(qs.shape[0]):
        one_bar = circle_barriers(bars.centers[i:i + 1], bars.radii[i:i + 1])
        if fast.one(qs[i].tolist(), refs[i].tolist(), one_bar.floats(0)).iterations:
            calls.append((qs[i].tolist(), refs[i].tolist(), one_bar))
    print(compare("random instances", calls, fast, multi))
    if args.model:
        loop, filt = closed_loop_calls(args.model)
        print(compare("case study 1 closed loops (30 tests)", loop, CbfFilter(filt.dynamics, alpha=filt.alpha,
                                                                            weights=filt.weights),
                      CbfFilter(filt.dynamics, alpha=filt.alpha, weights=filt.weights, fast=False)))
    print("\n## The fast path compiled (numba, stlc/synth/safety/cbf_jit.py) and on Python floats, the same acting calls\n")
    print("| calls | n | compiled median (us) | Python floats median (us) | ratio | answers equal | compiled ran |")
    print("|---|---:|---:|---:|---:|---:|---|")
    print(compiled_rows("random instances", calls, dyn, 0.7, (1.0, 0.03)))
    if args.model:
        print(compiled_rows("case study 1 closed loops (30 tests)", loop, filt.dynamics, filt.alpha, filt.weights))


if __name__ == "__main__":
    main()
