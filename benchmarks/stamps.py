"""Intervals in seconds on irregular time stamps against uniform ones: ``stlc check``'s evaluation
of one long trace, the same spec, side by side in one process.

- uniform: stamps every 10 ms, the spec turned into steps (the fused kernels, as ``stlc check`` runs it);
- irregular: stamps 10 ms apart +-3 ms (``stlc.compile.stamps``: two-pointer windows, monotone deques);
- the stamped evaluator on the uniform stamps too (the same code path as irregular, same windows).

    python benchmarks/stamps.py [--samples 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import stlc
from stlc.compile.stamps import StampedRobustness
from stlc.parse import loads
from stlc.parse.timing import resolve_durations

SPEC = ("signal x in [-1, 1]\nsignal y in [0, 2]\n"
        "spec s = always (x > -0.9 -> eventually[0.2s, 0.5s] y > 0.95) and historically[0s, 1s] (y < 1.9)\n")


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n = args.samples
    rng = np.random.default_rng(0)
    x = np.column_stack([np.sin(np.arange(n) / 500), 1 + 0.9 * np.cos(np.arange(n) / 300)])
    uniform = np.arange(n, dtype=np.int64) * 10_000_000
    jitter = uniform + rng.integers(-3_000_000, 3_000_001, size=n)
    jitter.sort()
    spec = loads(SPEC).spec()
    from stlc.compile.ends import EndRobustness
    from stlc.compile import make_semantics

    stepped = EndRobustness(resolve_durations(spec, 0.01), make_semantics("standard"))
    stamped = StampedRobustness(stlc.compile(resolve_durations(spec, 1e-9), "standard"))
    stamped.at(x[:100], uniform[:100], 0)  # numba's compilation (or its cache) before timing
    rows = [("uniform, steps (EndRobustness: the spec's unbounded always)", lambda: stepped.at(x, 0).tolist()),
            ("uniform, stamps (StampedRobustness)", lambda: stamped.at(x, uniform, 0)),
            ("irregular, stamps (StampedRobustness)", lambda: stamped.at(x, jitter, 0))]
    print(f"{n:,} samples, best of {args.repeat}; spec: {SPEC.splitlines()[-1]}")
    base = None
    for name, fn in rows:
        seconds, value = _best(fn, args.repeat)
        base = base or seconds
        print(f"{name:<62} {seconds * 1e3:>9.1f} ms  x{seconds / base:>5.2f}  bounds {value}")


if __name__ == "__main__":
    main()
