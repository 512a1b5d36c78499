"""Offline robustness signals: stlc against rtamt, PyTeLo and stlcg++ on the same traces.

    python benchmarks/robustness.py            # full grid (T up to 10^6), about 10 minutes here
    python benchmarks/robustness.py --quick    # T up to 10^5
    python benchmarks/robustness.py --small    # only the small-input, batch, busy-machine and planner tables
    python benchmarks/robustness.py --planner  # only the planner's objective: anchored kernel vs torch graph
    python benchmarks/robustness.py --grid     # only the peer grid and the batch table
    python benchmarks/robustness.py --allocator  # phi1 in fresh processes, glibc's thresholds raised or not
    python benchmarks/robustness.py --busy     # only the busy-machine table (spinning processes on every core)
    bash benchmarks/setup_peers.sh             # once: a venv with PyTeLo and stlcg++ (antlr4 4.13)

The small-input tables (first) set stlc (its default: the fused numpy kernel, in pieces of about
``SEGMENT_ELEMENTS`` under the standard semantics at any size, up to ``FUSED_MAX_ELEMENTS`` under
AGM; the torch graph otherwise) against the torch graph alone and against a plain
numpy implementation of the same algorithms written here (``proxy``: doubling windows, a
running-minimum until; the limit of what per-call overhead allows), and rtamt. The busy-machine
table runs the same evaluations while a spinning process holds every core: stlc's thread policy
against torch's default of one thread per core, each against the idle single-threaded time.

Each peer runs in its own subprocess (``peers.py``) on traces rebuilt from the same seed; every
time is the median of several runs after a warm-up, for the whole robustness signal (every t
where the horizon fits). The first values of each peer are compared with stlc's ("agree"):
rtamt must match exactly; PyTeLo and stlcg++ put the left side of ``until`` on [t, t'] and are not
compared on it; stlcg++ computes in float32. Peers are skipped where they would run for minutes
(rtamt's and PyTeLo's cost grows with the window) or, for stlcg++, need O(T^2) memory.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import stlc  # noqa: E402
from stlc.parse import ast, horizon  # noqa: E402
from stlc.compile.fused import FUSED_MAX_ELEMENTS  # noqa: E402
from stlc.compile.windows import doubling_windows  # noqa: E402  (the proxy: the same numpy ops, no wrapper)
from stlc.parse.check import const_value  # noqa: E402

PEERS_PYTHON = HERE / ".peers" / "bin" / "python"

FORMULAS = {
    "G[0,10]": ("signal x, y\nspec s = always[0, 10] x >= 0.5", (-1, 1)),
    "G[0,20](F[0,3]x & F[0,3]y)": (
        "signal x, y\nspec s = always[0, 20] (eventually[0, 3] x >= 0.5 and eventually[0, 3] y >= 0.5)", (-1, 1)),
    "x U[1,5] y": ("signal x, y\nspec s = x >= 0.5 until[1, 5] y >= 0.5", (-1, 1)),
    "phi1 (case study 1)": ((ROOT / "specs" / "cs1.stl").read_text(), (0, 10)),
    "G[0,10]F[0,10]": ("signal x, y\nspec s = always[0, 10] eventually[0, 10] x >= 0.5", (-1, 1)),
    "G[0,100]F[0,100]": ("signal x, y\nspec s = always[0, 100] eventually[0, 100] x >= 0.5", (-1, 1)),
    "G[0,1000]F[0,1000]": ("signal x, y\nspec s = always[0, 1000] eventually[0, 1000] x >= 0.5", (-1, 1)),
}


# ----------------------------------------------------------------------------- formula trees for peers


def _value(node: ast.Node, point: dict[str, float]) -> float:
    if isinstance(node, ast.Signal):
        return point[node.name]
    if isinstance(node, ast.Ref):
        return _value(node.body, point)
    if isinstance(node, ast.Neg):
        return -_value(node.operand, point)
    if isinstance(node, ast.BinOp):
        a, b = _value(node.left, point), _value(node.right, point)
        return {"+": a + b, "-": a - b, "*": a * b, "/": a / b if b else math.nan, "^": a ** b}[node.op]
    v = const_value(node)
    if v is None:
        raise ValueError(f"not an affine predicate: {type(node).__name__}")
    return v


def _affine(pred: ast.Predicate, names: list[str]) -> dict:
    def value(point):
        left, right = _value(pred.left, point), _value(pred.right, point)
        return left - right if pred.op in (">=", ">") else right - left

    zero = {n: 0.0 for n in names}
    const = value(zero)
    coef = [value({**zero, n: 1.0}) - const for n in names]
    probe = {n: 0.37 * (i + 1) for i, n in enumerate(names)}
    if abs(value(probe) - (const + sum(c * probe[n] for c, n in zip(coef, names)))) > 1e-9:
        raise ValueError("the benchmark's peers take affine predicates only")
    return {"op": "pred", "coef": coef, "const": const}


def tree(node: ast.Node, names: list[str]) -> dict:
    if isinstance(node, ast.Ref):
        return tree(node.body, names)
    if isinstance(node, ast.Predicate):
        return _affine(node, names)
    if isinstance(node, ast.Not):
        return {"op": "not", "child": tree(node.operand, names)}
    if isinstance(node, (ast.And, ast.Or)):
        return {"op": "and" if isinstance(node, ast.And) else "or",
                "children": [tree(c, names) for c in node.operands]}
    if isinstance(node, (ast.Always, ast.Eventually)):
        return {"op": "always" if isinstance(node, ast.Always) else "eventually", "a": node.interval.lo,
                "b": node.interval.hi, "child": tree(node.operand, names)}
    if isinstance(node, ast.Until):
        return {"op": "until", "a": node.interval.lo, "b": node.interval.hi,
                "left": tree(node.left, names), "right": tree(node.right, names)}
    raise ValueError(f"peers are given G, F, U, and, or, not only (got {type(node).__name__})")


def _has_until(node: dict) -> bool:
    return node["op"] == "until" or any(_has_until(c) for c in node.get("children", [])) or any(
        _has_until(node[k]) for k in ("child", "left", "right") if k in node)


def _subtrees(node: dict) -> list[dict]:
    return [node[k] for k in ("child", "left", "right") if k in node] + list(node.get("children", []))


def _nested_cost(node: dict) -> int:
    """Product of window lengths along the deepest path: PyTeLo re-evaluates a child per offset."""
    own = node["b"] - node["a"] + 1 if "b" in node else 1
    return own * max((_nested_cost(c) for c in _subtrees(node)), default=1)


def _summed_cost(node: dict) -> int:
    """Sum of window lengths: rtamt's offline operators cost O(T w) each."""
    own = node["b"] - node["a"] + 1 if "b" in node else 1
    return own + sum(_summed_cost(c) for c in _subtrees(node))


# ----------------------------------------------------------------------------- timing


def traces(batch: int, length: int, channels: int, low: float, high: float, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(low, high, size=(batch, length, channels))


def time_stlc(f, x: torch.Tensor, repeats: int) -> tuple[float, np.ndarray]:
    """Median seconds of ``f.signal(x)`` over ``repeats`` blocks of calls (each block at least 5 ms,
    so that calls of tens of microseconds are not one timer reading each), and its first values."""
    out = f.signal(x)
    return median_times((lambda: f.signal(x),), repeats)[0], out[0, :8].numpy()


def run_peer(tool: str, python: str, job: dict, timeout: float) -> dict:
    try:
        proc = subprocess.run([python, str(HERE / "peers.py"), tool, json.dumps(job)], capture_output=True,
                              text=True, timeout=timeout, cwd=HERE)
    except subprocess.TimeoutExpired:
        return {"error": f"over {timeout:.0f} s"}
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["failed"])[-1]
        return {"error": "out of memory" if "memory" in last.lower() or proc.returncode < 0 else last[:60]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- numpy proxy


def proxy(node: dict, x: np.ndarray) -> np.ndarray:
    """The standard robustness signal of a peer tree on ``x`` ``(batch, T, n)``, plain numpy."""
    op = node["op"]
    if op == "pred":
        out = np.full(x.shape[:2], node["const"])
        for i, c in enumerate(node["coef"]):
            if c:
                out = out + c * x[..., i]
        return out
    if op == "not":
        return -proxy(node["child"], x)
    if op in ("and", "or"):
        parts = [proxy(c, x) for c in node["children"]]
        n = min(p.shape[-1] for p in parts)
        reduce = np.minimum if op == "and" else np.maximum
        out = parts[0][..., :n]
        for p in parts[1:]:
            out = reduce(out, p[..., :n])
        return out
    if op in ("always", "eventually"):
        child = proxy(node["child"], x)[..., node["a"]:]
        w = node["b"] - node["a"] + 1
        return child if w == 1 else doubling_windows(child, w, np.minimum if op == "always" else np.maximum)
    left, right = proxy(node["left"], x), proxy(node["right"], x)
    n = min(left.shape[-1], right.shape[-1])
    left, right = left[..., :n], right[..., :n]
    a, b = node["a"], node["b"]
    n_out = n - b
    # max over k in [a, b] of min(right[t + k], left[t .. t + k - 1])
    reach = None if a == 0 else doubling_windows(left, a, np.minimum)[..., :n_out]
    best = right[..., a : a + n_out] if reach is None else np.minimum(right[..., a : a + n_out], reach)
    for k in range(a + 1, b + 1):
        step = left[..., k - 1 : k - 1 + n_out]
        reach = step if reach is None else np.minimum(reach, step)
        best = np.maximum(best, np.minimum(right[..., k : k + n_out], reach))
    return best


SMALL = ["G[0,10]", "G[0,20](F[0,3]x & F[0,3]y)", "x U[1,5] y", "phi1 (case study 1)"]


def median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_times(fns, repeats: int, block_seconds: float = 0.005) -> list[float]:
    """Per-call median seconds of each of ``fns``, measured side by side: each repeat times a block
    of calls of every function in turn (blocks of at least ``block_seconds``, so that calls of tens
    of microseconds are not lost in the timer's and the machine's noise, and a machine whose speed
    drifts slows every function alike)."""
    counts = []
    for fn in fns:
        fn()
        start = time.perf_counter()
        fn()
        once = max(time.perf_counter() - start, 1e-7)
        counts.append(max(1, math.ceil(block_seconds / once)))
    samples: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, n, out in zip(fns, counts, samples):
            start = time.perf_counter()
            for _ in range(n):
                fn()
            out.append((time.perf_counter() - start) / n)
    return [statistics.median(out) for out in samples]


def small_tables(args) -> list[str]:
    """Short traces and a batch evaluated at t = 0: stlc, its torch graph, the numpy proxy, rtamt."""
    lines = ["# Small inputs, median seconds (standard semantics, float64; blocks of calls, side by side)", "",
             "stlc's default runs the fused kernel (standard semantics: at every size, in pieces). "
             "Every stlc value is checked against the proxy's (to 1e-12: the proxy writes predicates as affine forms).", "",
             "| formula | input | stlc | stlc graph | numpy proxy | stlc / proxy | rtamt | x rtamt |",
             "|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    for label in SMALL:
        text, (low, high) = FORMULAS[label]
        doc = stlc.loads(text)
        spec = doc.spec()
        names = list(doc.signals)
        peer_tree = tree(spec.formula, names)
        h = horizon(spec.formula)
        ours, graph = stlc.compile(spec, "standard"), stlc.compile(spec, "standard", fused=False)
        cases = [(f"T = {length:.0e}", traces(1, length, len(names), low, high, 1), False, length)
                 for length in (10**3, 10**4, 10**5)]
        cases.append(("1000 x 1001, t = 0", traces(1000, 1001, len(names), low, high, 2), True, None))
        for what, data, first, length in cases:
            x = torch.from_numpy(data)
            run_ours = (lambda: ours(x)) if first else (lambda: ours.signal(x))
            run_graph = (lambda: graph(x)) if first else (lambda: graph.signal(x))
            head = data[:, : h + 1] if first else data
            run_proxy = lambda: proxy(peer_tree, head)  # noqa: E731
            want = run_proxy()[:, 0] if first else run_proxy()
            if not np.allclose(run_ours().numpy(), want, rtol=0, atol=1e-12):  # its predicates: affine forms
                raise AssertionError(f"{label} {what}: stlc and the numpy proxy disagree")
            t_ours, t_graph, t_proxy = median_times((run_ours, run_graph, run_proxy), args.repeats * 4)
            rt_cell, rt_ratio = "-", "-"
            if length is not None and length <= 10**4:
                job = {"tree": peer_tree, "signals": names, "batch": 1, "length": length, "low": low, "high": high,
                       "seed": 1, "horizon": h, "repeats": args.repeats}
                result = run_peer("rtamt", args.rtamt_python, job, args.timeout)
                if "error" not in result:
                    rt_cell, rt_ratio = f"{result['seconds']:.3g}", f"{result['seconds'] / t_ours:.0f}x"
            row = (f"| {label} | {what} | {t_ours:.3g} | {t_graph:.3g} | {t_proxy:.3g} | {t_ours / t_proxy:.2f} | "
                   f"{rt_cell} | {rt_ratio} |")
            lines.append(row)
            print(row, flush=True)
    return lines


def crossover_tables(args) -> list[str]:
    """Where the defaults come from: the fused kernel forced at every size against the graph on one
    thread and on every core, by input elements (batch x time x channels)."""
    from stlc.compile.fused import SEGMENT_ELEMENTS, fused_kernel, run_segmented
    from stlc.threads import PARALLEL_MIN_ELEMENTS, available_cores, limited

    cores = available_cores()
    lines = ["", f"# Fused kernel and threads by input size (idle; FUSED_MAX_ELEMENTS = {FUSED_MAX_ELEMENTS}, "
             f"SEGMENT_ELEMENTS = {SEGMENT_ELEMENTS}, PARALLEL_MIN_ELEMENTS = {PARALLEL_MIN_ELEMENTS}), median seconds",
             "", "fused, one call: the kernel on the whole input; in pieces: on pieces of about SEGMENT_ELEMENTS "
             "(overlapping time segments), the standard semantics' default at every size.", "",
             f"| formula | semantics | elements | fused, one call | fused, in pieces | graph, 1 thread | "
             f"graph, {cores} threads |", "|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    for label, semantics in (("G[0,10]", "standard"), ("phi1 (case study 1)", "standard"), ("G[0,10]", "agm")):
        text, (low, high) = FORMULAS[label]
        spec = stlc.loads(text).spec()
        n = len(spec.signals)
        f = stlc.compile(spec, semantics, fused=False)
        kernel, _ = fused_kernel(spec.formula, f.semantics, f.signal_index, f.predicate_scale)
        for exponent in range(14, 24, 2):
            length = max(horizon(spec.formula) + 1, (1 << exponent) // n)
            data = traces(1, length, n, low, high, 3)
            channels, x = data.transpose(0, 2, 1), torch.from_numpy(data)
            with np.errstate(all="ignore"):
                t_fused = median_time(lambda: kernel(channels), args.repeats * 2)
                pieces = "-"
                if kernel.segmentable:
                    pieces = f"{median_time(lambda: run_segmented(kernel, data, f.horizon, f.past_depth), args.repeats * 2):.3g}"
            times = []
            for threads in (1, cores):  # the graph itself, without the policy's choice
                with limited(threads):
                    times.append(median_time(lambda: f._evaluate_graph(x), args.repeats * 2))
            row = (f"| {label} | {semantics} | {length * n} | {t_fused:.3g} | {pieces} | {times[0]:.3g} | "
                   f"{times[1]:.3g} |")
            lines.append(row)
            print(row, flush=True)
    return lines


def busy_tables(args) -> list[str]:
    """The same evaluations with every core held by a spinning process."""
    import stlc.threads as policy

    cores = policy.available_cores()
    lines = ["", f"# A busy machine: {cores} spinning processes on {cores} cores, median seconds", "",
             "idle 1 thread: the idle single-threaded time; policy: stlc's default; all cores: the torch graph "
             "with one thread per core (torch's default, the policy's busy check off); numpy proxy: the same "
             "algorithms in plain numpy (one thread), timed interleaved with stlc idle and busy: its busy / idle "
             "is what the machine itself leaves one thread beside the spinners (with 3 runnable processes on 2 "
             "cores, one has a core alone and two share one, and the scheduler moves them).", "",
             "| formula | T | idle 1 thread | busy, policy | busy, all cores | policy / idle | all cores / idle "
             "| proxy idle | proxy busy | proxy busy / idle | stlc / proxy, idle | stlc / proxy, busy |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    setups = []
    for label in SMALL[:3]:
        text, (low, high) = FORMULAS[label]
        doc = stlc.loads(text)
        spec = doc.spec()
        peer_tree = tree(spec.formula, list(doc.signals))
        for length in (10**5, 10**6):
            data = traces(1, length, len(spec.signals), low, high, 1)
            x = torch.from_numpy(data)
            setups.append((label, length, x, stlc.compile(spec, "standard", threads=1),
                           stlc.compile(spec, "standard"), stlc.compile(spec, "standard", fused=False, threads=cores),
                           lambda t=peer_tree, d=data: proxy(t, d)))
    reps = max(3, args.repeats)
    # stlc and the proxy side by side (interleaved blocks): with more runnable processes than cores,
    # which of them shares a core and which has one alone changes as the scheduler moves them, and
    # only interleaved runs see the same shares
    idle, proxy_idle = zip(*[median_times((lambda: one.signal(x), run), reps) for _, _, x, one, _, _, run in setups])
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(cores)]
    try:
        time.sleep(1.0)
        busy, proxy_busy = zip(*[median_times((lambda: default.signal(x), run), reps)
                                 for _, _, x, _, default, _, run in setups])
        real_busy = policy.busy_cores
        policy.busy_cores = lambda: 0  # torch's default: every core, busy or not
        try:
            greedy = [median_time(lambda: allc.signal(x), reps) for _, _, x, _, _, allc, _ in setups]
        finally:
            policy.busy_cores = real_busy
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    for (label, length, *_), t_idle, t_busy, t_greedy, p_idle, p_busy in zip(setups, idle, busy, greedy,
                                                                             proxy_idle, proxy_busy):
        row = (f"| {label} | {length:.0e} | {t_idle:.3g} | {t_busy:.3g} | {t_greedy:.3g} | {t_busy / t_idle:.2f} | "
               f"{t_greedy / t_idle:.1f} | {p_idle:.3g} | {p_busy:.3g} | {p_busy / p_idle:.2f} | "
               f"{t_idle / p_idle:.2f} | {t_busy / p_busy:.2f} |")
        lines.append(row)
        print(row, flush=True)
    return lines


ALLOCATOR_PROBE = """
import sys, time, statistics
import numpy as np, torch, stlc
text = open(sys.argv[1]).read()
f = stlc.compile(stlc.loads(text).spec("phi1"), "standard")
x = torch.from_numpy(np.random.default_rng(1).uniform(0, 10, (1, int(sys.argv[2]), 3)))
f.signal(x)
times = []
for _ in range(int(sys.argv[3])):
    start = time.perf_counter()
    f.signal(x)
    times.append(time.perf_counter() - start)
print(statistics.median(times))
"""


def allocator_tables(args) -> list[str]:
    """phi1's robustness signal in fresh processes, with glibc's thresholds raised (stlc's default)
    and with the system's (``STLC_MALLOC=system``): the cost of faulting temporaries in on every call."""
    lines = ["", "# The allocator: phi1's robustness signal in a fresh process, median seconds of 20 calls", "",
             "| T | STLC_MALLOC=tuned (default) | STLC_MALLOC=system | system / tuned |", "|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    spec = str(ROOT / "specs" / "cs1.stl")
    for length in (10**4, 10**5, 10**6):
        got = {}
        for mode in ("tuned", "system"):
            runs = [float(subprocess.run([sys.executable, "-c", ALLOCATOR_PROBE, spec, str(length), "20"],
                                         capture_output=True, text=True, check=True,
                                         env={**os.environ, "STLC_MALLOC": mode}).stdout) for _ in range(3)]
            got[mode] = statistics.median(runs)
        row = f"| {length:.0e} | {got['tuned']:.3g} | {got['system']:.3g} | {got['system'] / got['tuned']:.1f} |"
        lines.append(row)
        print(row, flush=True)
    return lines


def planner_tables(args) -> list[str]:
    """The planner's objective: case study 1's robustness at t = 0 and its gradient for batches of
    candidate plans, by the anchored kernel (compiled sweeps, the planner's default on the CPU where
    numba is installed; its numpy levels) and by the torch graph, one torch thread; then a whole
    optimizer evaluation (rollout, objective, backward)."""
    from stlc.compile.anchored import AnchoredKernel, anchored_robustness
    from stlc.compile.anchored_jit import jit_enabled
    from stlc.synth.dynamics import unicycle
    from stlc.synth.planners.reference import DirectProblem

    torch.set_num_threads(1)
    doc = stlc.load(ROOT / "specs" / "cs1.stl")
    spec = doc.spec("phi1")
    compiled = jit_enabled()
    lines = ["", "# The planner's objective: phi1 at t = 0, value and gradient (one thread, float64), median seconds", "",
             "compiled: the anchored kernel's compiled sweeps (`stlc/compile/anchored_jit.py`, numba"
             f"{'' if compiled else ': NOT AVAILABLE in this run, the numpy levels ran'}); kernel call: "
             "`forward` and `backward` on numpy arrays; through torch: `anchored_robustness` and "
             "`torch.autograd.grad` from a leaf tensor, as the planner calls it; numpy levels: the same "
             "kernel without compiled sweeps (the fallback without numba), through torch.", "",
             "| semantics | candidates | compiled, kernel call | compiled, through torch | numpy levels, through torch "
             "| torch graph | levels / compiled | graph / compiled | max difference |",
             "|---|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    for semantics in ("agm-unshifted", "agm"):
        f = stlc.compile(spec, semantics, check_finite=False)
        kernel = AnchoredKernel(spec.formula, f.semantics, f.signal_index, 21, (0,), f.predicate_scale)
        for n in (1, 16, 128, 800, 3200):
            x = torch.from_numpy(traces(n, 21, 3, 0, 10, 3))
            ones = np.ones((n, 1))

            def by_call():
                kernel.compiled = compiled
                values, tape = kernel.forward(x.numpy())
                return values, kernel.backward(tape, ones)

            def through_torch(levels: bool = False):
                kernel.compiled = compiled and not levels
                leaf = x.clone().requires_grad_(True)
                value = anchored_robustness(kernel, leaf, first=True)
                return value, torch.autograd.grad(value.sum(), leaf)[0]

            def by_graph():
                leaf = x.clone().requires_grad_(True)
                value = f(leaf)
                return value, torch.autograd.grad(value.sum(), leaf)[0]

            (v1, g1), (v2, g2), (v3, g3) = through_torch(), by_graph(), through_torch(levels=True)
            diff = max(float((v1 - v2).abs().max()), float((g1 - g2).abs().max()),
                       float((v1 - v3).abs().max()), float((g1 - g3).abs().max()))
            reps = args.repeats * (8 if n <= 128 else 2)
            t_call, t_kernel, t_levels, t_graph = median_times(
                (by_call, through_torch, lambda: through_torch(levels=True), by_graph), reps)
            kernel.compiled = compiled
            row = (f"| {semantics} | {n} | {t_call:.3g} | {t_kernel:.3g} | {t_levels:.3g} | {t_graph:.3g} "
                   f"| {t_levels / t_kernel:.1f} | {t_graph / t_kernel:.1f} | {diff:.1e} |")
            lines.append(row)
            print(row, flush=True)
    problem = DirectProblem(spec, unicycle(), semantics="agm-unshifted")
    history = torch.tensor([[[1.2, 1.4, 0.8]]], dtype=torch.float64)
    evaluate = problem.evaluator(history, 0, 16)
    u = torch.from_numpy(np.random.default_rng(4).uniform(0, 1, (16, 20, 2)))

    def iteration(enabled: bool = True, levels: bool = False):
        problem.anchored.enabled, problem.anchored.numpy_levels = enabled, levels
        try:
            leaf = u.clone().requires_grad_(True)
            value, _, _ = evaluate(leaf)
            torch.autograd.grad(value.sum(), leaf)
        finally:
            problem.anchored.enabled, problem.anchored.numpy_levels = True, False

    t_compiled, t_levels, t_graph = median_times(
        (iteration, lambda: iteration(levels=True), lambda: iteration(enabled=False)), args.repeats * 4)
    extra = ["", "One optimizer evaluation of 16 candidate plans (unicycle rollout, objective, backward), median "
             f"seconds: compiled {t_compiled:.3g}, numpy levels {t_levels:.3g} ({t_levels / t_compiled:.1f}x), "
             f"graph {t_graph:.3g} ({t_graph / t_compiled:.1f}x).", ""]
    print("\n".join(extra), flush=True)
    return lines + extra


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="signals up to 10^5 samples")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--peers-python", default=str(PEERS_PYTHON),
                        help="interpreter with PyTeLo and stlcg++ (see setup_peers.sh)")
    parser.add_argument("--rtamt-python", default=sys.executable, help="interpreter with rtamt")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds allowed to one peer run")
    parser.add_argument("--out", type=Path, help="also write the tables (markdown) to this file")
    parser.add_argument("--small", action="store_true", help="only the small-input, batch and busy-machine tables")
    parser.add_argument("--planner", action="store_true", help="only the planner's objective (anchored kernel) table")
    parser.add_argument("--grid", action="store_true", help="only the peer grid and the batch table")
    parser.add_argument("--allocator", action="store_true", help="only the allocator table (fresh processes)")
    parser.add_argument("--busy", action="store_true", help="only the busy-machine table")
    args = parser.parse_args()
    if args.planner or args.allocator or args.busy:
        lines = planner_tables(args) if args.planner else allocator_tables(args) if args.allocator else busy_tables(args)
        if args.out:
            args.out.write_text("\n".join(lines) + "\n")
        return
    torch.set_num_threads(os.cpu_count() or 1)
    small = [] if args.grid else small_tables(args) + crossover_tables(args) + busy_tables(args) + planner_tables(args)
    if args.small:
        if args.out:
            args.out.write_text("\n".join(small) + "\n")
        return
    lengths = [10**3, 10**4, 10**5] + ([] if args.quick else [10**6])
    have_peers = Path(args.peers_python).exists()
    lines = [f"# Robustness signal, median seconds ({os.cpu_count()} CPU threads, float64 for stlc)", ""]
    lines.append("| formula | T | stlc | rtamt | PyTeLo | stlcg++ | x rtamt | x PyTeLo | x stlcg++ | agree |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(lines), flush=True)
    for label, (text, (low, high)) in FORMULAS.items():
        doc = stlc.loads(text)
        spec = doc.spec()
        names = list(doc.signals)
        h = horizon(spec.formula)
        peer_tree = tree(spec.formula, names)
        nested, summed = _nested_cost(peer_tree), _summed_cost(peer_tree)
        f = stlc.compile(spec, "standard")
        for length in lengths:
            if length <= h:
                continue
            x = torch.from_numpy(traces(1, length, len(names), low, high, 1))
            reps = args.repeats if length <= 10**5 else 3
            ours, head = time_stlc(f, x, reps)
            job = {"tree": peer_tree, "signals": names, "batch": 1, "length": length, "low": low, "high": high,
                   "seed": 1, "horizon": h, "repeats": reps if length <= 10**4 else 2}
            cells, ratios, agree = [], [], []
            for tool, python, feasible in (
                ("rtamt", args.rtamt_python, length * summed <= 5 * 10**7),
                ("pytelo", args.peers_python, have_peers and length * nested <= 10**9),
                ("stlcgpp", args.peers_python, have_peers and length <= 10**4),
            ):
                if not feasible:
                    why = "not installed" if tool != "rtamt" and not have_peers else (
                        "O(T^2) memory" if tool == "stlcgpp" else "skipped (minutes)")
                    cells.append(why)
                    ratios.append("-")
                    continue
                result = run_peer(tool, python, job, args.timeout)
                if "error" in result:
                    cells.append(result["error"])
                    ratios.append("-")
                    continue
                cells.append(f"{result['seconds']:.4g}")
                ratios.append(f"{result['seconds'] / ours:.0f}x")
                if tool == "rtamt" or not _has_until(peer_tree):
                    tol = 1e-4 if tool == "stlcgpp" else 1e-12
                    ok = np.allclose(np.asarray(result["head"], dtype=float), head[: len(result["head"])], atol=tol)
                    agree.append(f"{tool}:{'yes' if ok else 'NO'}")
            row = f"| {label} | {length:.0e} | {ours:.4g} | " + " | ".join(cells) + " | " + " | ".join(ratios)
            row += f" | {' '.join(agree) or '-'} |"
            lines.append(row)
            print(row, flush=True)

    batch_lines = ["", "# Batches of traces (stlc only), median seconds", "",
                   "| formula | batch | T | whole signal | t = 0 only |", "|---|---|---|---|---|"]
    print("\n".join(batch_lines), flush=True)
    lines += batch_lines
    doc = stlc.load(ROOT / "specs" / "cs1.stl")
    f = stlc.compile(doc.spec("phi1"), "standard")
    grid = [(1000, 10**4), (10**4, 10**3), (100, 10**5)] + ([] if args.quick else [(10, 10**6)])
    for batch, length in grid:
        x = torch.from_numpy(traces(batch, length, 3, 0, 10, 2))
        whole, _ = time_stlc(f, x, 3)
        start = time.perf_counter()
        f(x)
        first = time.perf_counter() - start
        row = f"| phi1 | {batch} | {length:.0e} | {whole:.4g} | {first:.3g} |"
        lines.append(row)
        print(row, flush=True)
    if args.out:
        args.out.write_text("\n".join(small + [""] + lines) + "\n")


if __name__ == "__main__":
    main()
