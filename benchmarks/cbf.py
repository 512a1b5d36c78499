"""The CBF filter's cost: one instance (a robot at run time) and batches (lockstep episodes).

    python benchmarks/cbf.py

Case study 1's unicycle with four circular obstacles (alpha 0.7, weights 1 and 0.03): a reference
that is already safe (one constraint evaluation) and one the filter must change (multi-start SQP),
then random batches of states and references. One torch thread, float64, median of repeats.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stlc.synth.cbf import CbfFilter, circle_barriers  # noqa: E402
from stlc.synth.dynamics import unicycle  # noqa: E402


def timed(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    torch.set_num_threads(1)
    f64 = torch.float64
    dyn = unicycle()
    cbf = CbfFilter(dyn, alpha=0.7, weights=(1.0, 0.03))
    q = torch.tensor([[3.0, 1.5, 0.0]], dtype=f64)
    centres = torch.tensor([[[4.2, 1.5], [1.5, 5.0], [5.0, 8.5], [8.5, 5.0]]], dtype=f64)
    barrier = circle_barriers(centres, torch.full((1, 4), 0.5, dtype=f64))
    safe_ref = torch.tensor([[0.2, 0.0]], dtype=f64)
    acting_ref = torch.tensor([[1.0, 0.0]], dtype=f64)
    assert not bool(cbf(q, safe_ref, barrier).changed[0]) and bool(cbf(q, acting_ref, barrier).changed[0])
    print("| case | batch | median per call (ms) | per instance (us) |")
    print("|---|---:|---:|---:|")
    for name, ref in (("reference already safe", safe_ref), ("filter acts (SQP)", acting_ref)):
        t = timed(lambda: cbf(q, ref, barrier), 200)
        print(f"| {name} | 1 | {1e3 * t:.3f} | {1e6 * t:.0f} |")
    g = torch.Generator().manual_seed(0)
    for B in (50, 1000):
        states = torch.rand((B, 3), generator=g, dtype=f64) * torch.tensor([10, 10, 6.28], dtype=f64)
        cs = torch.rand((B, 4, 2), generator=g, dtype=f64) * 10
        bar = circle_barriers(cs, torch.full((B, 4), 0.5, dtype=f64))
        keep = (bar(states[:, None], None)[:, 0] > 0).all(-1)
        states, cs = states[keep], cs[keep]
        bar = circle_barriers(cs, torch.full((cs.shape[0], 4), 0.5, dtype=f64))
        refs = torch.rand((states.shape[0], 2), generator=g, dtype=f64) * torch.tensor([1.0, 1.0], dtype=f64) \
            - torch.tensor([0.0, 0.5], dtype=f64)
        acting = float(cbf(states, refs, bar).changed.double().mean())
        t = timed(lambda: cbf(states, refs, bar), 20)
        print(f"| random states, {100 * acting:.0f} % acting | {states.shape[0]} | {1e3 * t:.2f} | "
              f"{1e6 * t / states.shape[0]:.1f} |")


if __name__ == "__main__":
    main()
