"""Online monitoring cost per sample: stlc's stream monitor against rtamt's discrete-time online
monitor (and stlrom where installed), on the same samples, in one script.

    python benchmarks/online.py [--samples 10000]

Single stream: ``update`` called once per sample; median of repeated runs after a warm-up run, the
garbage collector run before each, the same for rtamt. Batched: one monitor steps
1000 streams with arrays (1000, n) per sample. Window lengths 10, 100 and 1000 show the cost flat
in the window length; 10^4 and 10^5 samples flat in the stream's length. The prefix monitor of one
stream (the float monitor, its Python step and the step compiled by numba) beside its torch backend,
on these formulas and the case studies, and the seconds a compiled monitor takes to build. Last,
the prefix monitor of a spec with an unbounded ``always``, whose cost grows with the samples so far.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import stlc  # noqa: E402
from stlc.monitor import monitor  # noqa: E402

FORMULAS = {  # stlc, rtamt, stlrom syntax
    "G[0,10]": ("always[0, 10] x >= 0.5", "always[0:10](x >= 0.5)", "alw_[0, 10] (x[t] >= 0.5)"),
    "G[0,100]": ("always[0, 100] x >= 0.5", "always[0:100](x >= 0.5)", "alw_[0, 100] (x[t] >= 0.5)"),
    "G[0,1000]": ("always[0, 1000] x >= 0.5", "always[0:1000](x >= 0.5)", "alw_[0, 1000] (x[t] >= 0.5)"),
    "G[0,20](F[0,3]x & F[0,3]y)": (
        "always[0, 20] (eventually[0, 3] x >= 0.5 and eventually[0, 3] y >= 0.5)",
        "always[0:20]((eventually[0:3](x >= 0.5)) and (eventually[0:3](y >= 0.5)))",
        "alw_[0, 20] ((ev_[0, 3] (x[t] >= 0.5)) and (ev_[0, 3] (y[t] >= 0.5)))"),
    "x U[1,5] y": ("x >= 0.5 until[1, 5] y >= 0.5", "(x >= 0.5) until[1:5] (y >= 0.5)",
                   "(x[t] >= 0.5) until_[1, 5] (y[t] >= 0.5)"),
}

# stlrom's robust satisfaction interval of phi at time 0, recomputed after each sample.
STLROM_SNIPPET = """
import sys, time, json, numpy as np, stlrom
formula, n = sys.argv[1], int(sys.argv[2])
x = np.random.default_rng(0).uniform(-1, 1, size=(n, 2))
driver = stlrom.STLDriver()
driver.parse_string("signal x, y\\nphi := " + formula + "\\n")
mon = driver.get_monitor("phi")
start = time.perf_counter()
for k in range(n):
    mon.add_sample([float(k), float(x[k, 0]), float(x[k, 1])])
    mon.eval_rob()
    bounds = (mon.lower_rob, mon.upper_rob)
print(json.dumps({"us": (time.perf_counter() - start) / n * 1e6}))
"""


def _timed(setup, run, repeats: int = 5) -> float:
    """Median seconds of ``run(setup())`` after a warm-up run, with the collector run before each;
    ``setup`` (building the monitor) is not timed. Both tools are measured the same way."""
    run(setup())
    times = []
    for _ in range(repeats):
        state = setup()
        gc.collect()
        start = time.perf_counter()
        run(state)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def ours_single(text: str, xs: list[list[float]]) -> float:
    doc = stlc.loads(f"signal x, y\nspec s = {text}")

    def run(mon) -> None:
        update = mon.update
        for sample in xs:
            update(sample)

    return _timed(lambda: monitor(doc.spec(), mode="stream"), run) / len(xs) * 1e6


def ours_batched(text: str, xb: np.ndarray) -> float:
    doc = stlc.loads(f"signal x, y\nspec s = {text}")
    mon = monitor(doc.spec(), mode="stream", batch=xb.shape[1])
    start = time.perf_counter()
    for sample in xb:
        mon.update(sample)
    return xb.shape[0] * xb.shape[1] / (time.perf_counter() - start)


def rtamt_single(text: str, xs: list[list[float]]) -> float | None:
    try:
        import rtamt
    except ImportError:
        return None
    def setup():
        spec = rtamt.StlDiscreteTimeSpecification()
        spec.declare_var("x", "float")
        spec.declare_var("y", "float")
        spec.spec = text
        spec.parse()
        spec.pastify()
        return spec

    def run(spec) -> None:
        update = spec.update
        for k, (a, b) in enumerate(xs):
            update(k, [("x", a), ("y", b)])

    return _timed(setup, run, repeats=3) / len(xs) * 1e6


#: Samples per timed run of the prefix monitor of one stream (in traces of horizon + 1 samples).
PREFIX_SAMPLES = 2000


def ours_prefix(text: str, xs: list[list[float]], backend: str = "float", header: str = "signal x, y") -> float:
    """Prefix mode, one stream: microseconds per sample over traces of horizon + 1 samples (after
    them the verdict is final and an update costs nothing), one monitor reset for each trace
    (timed), about PREFIX_SAMPLES samples a run (the torch backend: one trace). ``backend``:
    'float' (the float monitor's Python step), 'compiled' (its step compiled by numba) or 'torch'
    (the vectorised pass over the horizon)."""
    return _prefix(text, xs, backend, header)[0]


def _prefix(text: str, xs: list[list[float]], backend: str, header: str = "signal x, y") -> tuple[float, float]:
    """``ours_prefix`` and the seconds the monitor took to build (compiled: numba's compile)."""
    spec = stlc.loads(f"{header}\nspec s = {text}").spec() if "spec " not in text else stlc.loads(text).spec()
    start = time.perf_counter()
    mon = monitor(spec, mode="prefix", backend=backend)  # built once, reset for each trace
    build = time.perf_counter() - start
    n = mon.horizon + 1
    # traces of h + 1 samples back to back, each after a reset (timed with it), enough of them for
    # PREFIX_SAMPLES samples a run: a single short trace would time mostly the first call after the
    # collector (which evicts the caches, whatever the backend)
    traces = 1 if backend == "torch" else max(1, -(-PREFIX_SAMPLES // n))
    chunks = [[xs[(i * n + j) % len(xs)] for j in range(n)] for i in range(traces)]

    def setup():
        mon.reset()
        return mon

    def run(mon) -> None:
        for trace in chunks:
            mon.reset()
            update = mon.update
            for sample in trace:
                update(sample)

    return _timed(setup, run, repeats=5 if backend != "torch" else 3) / (n * traces) * 1e6, build


def ours_prefix_batched(text: str, xb: np.ndarray) -> float:
    """Prefix mode, 1000 streams: samples per second over the first horizon + 1 samples."""
    doc = stlc.loads(f"signal x, y\nspec s = {text}")
    mon = monitor(doc.spec(), mode="prefix", batch=xb.shape[1])
    n = mon.horizon + 1
    start = time.perf_counter()
    for sample in xb[:n]:
        mon.update(sample)
    return n * xb.shape[1] / (time.perf_counter() - start)


def ours_prefix_unbounded(marks: tuple[int, ...], repeats: int = 20, backend: str = "float") -> dict[int, float]:
    """Microseconds per sample of a prefix monitor of a spec with an unbounded ``always``, after
    ``marks`` samples. The float monitor grows its lists by one entry per sample (O(1) work); the
    torch backend evaluates the whole prefix (O(t) per sample). (Not compiled: its lists grow.)"""
    doc = stlc.loads("signal x, y in [-1, 1]\nspec s = always (x > 0.5 -> eventually[0, 5] y > -0.99)\n")
    mon = monitor(doc.spec(), "standard", "prefix", backend=backend)
    rng = np.random.default_rng(1)
    out = {}
    for k in range(max(marks) + 1):
        mon.update(rng.uniform(-0.9, 1, size=2).tolist())
        if k in marks:
            start = time.perf_counter()
            for _ in range(repeats):
                mon.update([0.0, 0.0])
            out[k] = (time.perf_counter() - start) / repeats * 1e6
    return out


def stlrom_single(formula: str, n: int, python: str) -> str:
    try:
        proc = subprocess.run([python, "-c", STLROM_SNIPPET, formula, str(n)], capture_output=True, text=True,
                              timeout=300)
    except subprocess.TimeoutExpired:
        return "over 300 s"
    if proc.returncode != 0:
        return "not available"
    import json

    return f"{json.loads(proc.stdout)['us']:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--peers-python", default=str(HERE / ".peers" / "bin" / "python"),
                        help="interpreter with stlrom (see setup_peers.sh)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    xs = rng.uniform(-1, 1, size=(args.samples, 2)).tolist()
    xb = rng.uniform(-1, 1, size=(2000, 1000, 2))
    builds: list[float] = []
    os.environ["STLC_CACHE_DIR"] = tempfile.mkdtemp(prefix="stlc-bench-cache-")  # every compile measured cold
    print(f"# Stream monitoring, {args.samples} samples (microseconds per sample; batched: samples per second)")
    print()
    print("| formula | stream: stlc | rtamt online | x rtamt | stream: stlc, 1000 streams | prefix: stlc float "
          "(Python step), traces of h+1 samples | prefix: stlc compiled | float / compiled | prefix: stlc torch "
          "backend | torch / float | prefix: stlc, 1000 streams | prefix: stlrom (2000 samples) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for label, (ours_text, rtamt_text, stlrom_text) in FORMULAS.items():
        ours = ours_single(ours_text, xs)
        theirs = rtamt_single(rtamt_text, xs)
        batched = ours_batched(ours_text, xb)
        prefix = ours_prefix(ours_text, xs)
        compiled, built = _prefix(ours_text, xs, "compiled")
        builds.append(built)
        prefix_torch = ours_prefix(ours_text, xs, "torch")
        prefix_many = ours_prefix_batched(ours_text, xb)
        rom = stlrom_single(stlrom_text, min(args.samples, 2000), args.peers_python) if Path(
            args.peers_python).exists() else "not installed"
        ratio = f"{theirs / ours:.1f}x" if theirs else "-"
        theirs_text = f"{theirs:.1f}" if theirs else "not installed"
        print(f"| {label} | {ours:.2f} | {theirs_text} | {ratio} | {batched / 1e6:.2f} M/s | {prefix:.1f} | "
              f"{compiled:.1f} | {prefix / compiled:.1f}x | {prefix_torch:.0f} | {prefix_torch / prefix:.0f}x | {prefix_many / 1e6:.2f} M/s | {rom} |", flush=True)
    print()
    print("| case study | prefix: stlc float (Python step), traces of h+1 samples, us/sample | prefix: stlc "
          "compiled | float / compiled | prefix: stlc torch backend | torch / float |")
    print("|---|---|---|---|---|---|")
    for name, lo, hi in (("cs1", 0.0, 10.0), ("cs2", 1.0, 3.0)):
        text = (HERE.parent / "specs" / f"{name}.stl").read_text()
        states = rng.uniform(lo, hi, size=(200, 3 if name == "cs1" else 2)).tolist()
        fast, slow = ours_prefix(text, states), ours_prefix(text, states, "torch")
        compiled, built = _prefix(text, states, "compiled")
        builds.append(built)
        print(f"| {name} | {fast:.1f} | {compiled:.1f} | {fast / compiled:.1f}x | {slow:.0f} | {slow / fast:.0f}x |",
              flush=True)
    print()
    print(f"Compiled monitors built in {min(builds):.2f}-{max(builds):.2f} s each (numba's compile, the cache "
          f"directory {os.environ['STLC_CACHE_DIR']} empty at the start; the first also imports numba).")
    print()
    print("| stream length | stlc G[0,100], us/sample |")
    print("|---|---|")
    for n in (10_000, 100_000):
        long = rng.uniform(-1, 1, size=(n, 2)).tolist()
        print(f"| {n} | {ours_single(FORMULAS['G[0,100]'][0], long):.2f} |", flush=True)
    print()
    print("| samples so far | prefix: stlc, always (x > 0.5 -> eventually[0, 5] y > -0.99), us/sample | "
          "torch backend | x torch |")
    print("|---|---|---|---|")
    marks = (1_000, 10_000)
    fast, slow = ours_prefix_unbounded(marks), ours_prefix_unbounded(marks, backend="torch")
    for k in marks:
        print(f"| {k} | {fast[k]:.1f} | {slow[k]:.0f} | {slow[k] / fast[k]:.0f}x |", flush=True)


if __name__ == "__main__":
    main()
