"""The end-of-trace policies' cost: the robustness at step 0 of one long recorded trace under
``strict`` (the plain kernels), ``interval`` and ``truncate`` (``stlc.compile.ends``), side by side
with rtamt's offline monitor (whose convention ``truncate`` is) on the same trace, in one process.

    python benchmarks/ends.py [--samples 1000000] [--rtamt-samples 20000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from stlc.compile import compile as compile_spec, make_semantics
from stlc.compile.ends import EndRobustness
from stlc.parse import loads

SPEC = ("signal d in [0, 100]\nsignal v in [0, 40]\n"
        "spec brake = always (d < 10 -> eventually[0, 20] v < 20)\n")


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def _trace(samples: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 100, samples), rng.uniform(0, 40, samples)], axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--rtamt-samples", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    spec = loads(SPEC).spec()
    std = make_semantics("standard")
    plain = compile_spec(spec)
    interval, truncate = EndRobustness(spec, std), EndRobustness(spec, std, end="truncate")
    print(f"spec: {spec.name} = always (d < 10 -> eventually[0, 20] v < 20); best of {args.repeat}")
    print(f"{'samples':>10}  {'strict':>9}  {'interval':>9}  {'truncate':>9}  {'rtamt':>9}")
    for n in sorted({args.rtamt_samples, args.samples}):
        x = torch.from_numpy(_trace(n))
        row = [_best(lambda: plain.at(x, 0), args.repeat), _best(lambda: interval.at(x, 0), args.repeat),
               _best(lambda: truncate.at(x, 0), args.repeat)]
        peer = float("nan")
        if n <= args.rtamt_samples:
            import rtamt

            r = rtamt.StlDiscreteTimeSpecification()
            r.declare_var("d", "float")
            r.declare_var("v", "float")
            r.spec = "always (d < 10 implies eventually[0:20] v < 20)"
            r.parse()
            data = {"time": list(range(n)), "d": x[:, 0].tolist(), "v": x[:, 1].tolist()}
            peer = _best(lambda: r.evaluate(data), 1)
            want = r.evaluate(data)[0][1]
            assert float(truncate.at(x, 0)[0]) == want, "truncate must be rtamt's value"
        print(f"{n:>10,}  " + "  ".join(f"{v * 1e3:>7.1f}ms" for v in row + [peer]))


if __name__ == "__main__":
    main()
