"""Falsification benchmark: stlc's optimizers against PSY-TaLiRo's on the same closed loops.

Closed loops: case study 1's RNN+CBF (a trained model), case study 2's RNN+CBF, and case study 1's
direct solution. For each optimizer and each of ``--seeds`` seeds, one run of ``--budget``
simulations (not stopped at the first violation, so that the least robustness at each budget
comes from the same run): the falsification rate (seeds with a violation within 100, 1,000 and
10,000 simulations), the median simulations to the first violation, and the median over seeds of
the least standard robustness found within each budget. PSY-TaLiRo (``psy-taliro`` 3.2, installed
by ``benchmarks/setup_peers.sh``) runs its uniform random and its dual annealing on the same
search space (the scenario's uncertainty as the unit cube: ``stlc.synth.falsification.space``)
with a cost function that simulates the same closed loop one point at a time and returns the
same objective; its calls are counted as simulations. A step of the gradient falsifier (64 closed
loops of case study 1 simulated and differentiated) is timed on its own.

    benchmarks/.peers/bin/python benchmarks/falsify.py --cs1-model runs/cs1-rnn/model.pt \
        --cs2-model runs/cs2-rnn/model.pt

writes ``benchmarks/results/falsify.md`` and ``falsify.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlc.synth import SynthConfig  # noqa: E402
from stlc.synth.falsification.loops import PlannerLoop, RnnLoop, objective  # noqa: E402
from stlc.synth.falsification.search import run_falsifier  # noqa: E402
from stlc.synth.falsification.space import SearchSpace  # noqa: E402
from stlc.synth.learning.rnn import load_policy  # noqa: E402

CHECKS = (100, 1_000, 10_000)


def rnn_loop(model: str):
    policy, info = load_policy(model)
    synth = SynthConfig.from_json(info, method=None).build()
    return RnnLoop(synth, policy), SearchSpace(synth)


def direct_loop(spec: str):
    synth = SynthConfig.from_files(ROOT / spec, method="direct").build()
    return PlannerLoop(synth), SearchSpace(synth)


def ours(loop, space, optimizer: str, budget: int, seed: int) -> dict:
    t = time.perf_counter()
    f = run_falsifier(loop, space, optimizer, budget=budget, seed=seed, batch=64, keep=1)
    return {"values": f.values, "first": f.first_violation, "seconds": time.perf_counter() - t}


def psy_taliro(loop, space, optimizer: str, budget: int, seed: int) -> dict:
    import staliro

    names = [f"z{i}" for i in range(space.d)]
    values: list[float] = []
    first: list[int] = []  # the first violating call (a violation: not safe and satisfying, as stlc counts)

    class Cost(staliro.CostFunc):
        def evaluate(self, inputs):
            z = np.array([[inputs.static[n] for n in names]])
            (r,) = loop.simulate(space.draws(z, seed, len(values)), len(values), seed)
            values.append(objective(r, "standard"))
            if not r.success and not first:
                first.append(len(values))
            return staliro.Result(values[-1], None)

    opt = staliro.optimizers.UniformRandom() if optimizer == "uniform" else staliro.optimizers.DualAnnealing()
    options = staliro.TestOptions(static_inputs={n: (0.0, 1.0) for n in names}, iterations=budget, runs=1,
                                  seed=seed + 1)  # (its seeds must be positive)
    t = time.perf_counter()
    staliro.test(Cost(), opt, options)
    return {"values": np.array(values[:budget]), "first": first[0] if first and first[0] <= budget else None,
            "seconds": time.perf_counter() - t}


def summarise(runs: list[dict], budget: int) -> dict:
    firsts = [r["first"] if r["first"] is not None else math.inf for r in runs]
    out = {"seeds": len(runs), "budget": budget, "median_first_violation": float(np.median(firsts)),
           "first_violations": [f if math.isfinite(f) else None for f in firsts],
           "seconds_per_run": float(np.median([r["seconds"] for r in runs]))}
    for c in CHECKS:
        if c <= budget:
            out[f"rate_{c}"] = float(np.mean([f <= c for f in firsts]))
            out[f"min_robustness_{c}"] = float(np.median([r["values"][:c].min() for r in runs]))
    return out


def gradient_step_seconds(loop, space, repeats: int = 10) -> float:
    """One step of the gradient falsifier: 64 closed loops simulated and differentiated."""
    rng = np.random.default_rng(0)
    times = []
    for i in range(repeats + 1):
        Z = rng.uniform(size=(64, space.d))
        t = time.perf_counter()
        results = loop.simulate(space.draws(Z, 0, 0), 0, 0)
        loop.gradient(space, Z, results, "standard")
        if i:  # the first warms the caches
            times.append(time.perf_counter() - t)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cs1-model", default="runs/cs1-rnn/model.pt")
    ap.add_argument("--cs2-model", default="runs/cs2-rnn/model.pt")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--budget", type=int, default=10_000, help="simulations per run (RNN loops)")
    ap.add_argument("--gradient-budget", type=int, default=1_000, help="simulations per run of the gradient falsifier")
    ap.add_argument("--direct-budget", type=int, default=100, help="simulations per run on the direct solution")
    ap.add_argument("--only", nargs="*", default=None, help="loops to run: cs1-rnn cs2-rnn cs1-direct")
    ap.add_argument("--no-peers", action="store_true", help="leave PSY-TaLiRo out")
    ap.add_argument("--peers-only", action="store_true", help="PSY-TaLiRo alone (stlc's rows from another run)")
    ap.add_argument("--peer-budget", type=int, default=None,
                    help="simulations per PSY-TaLiRo run (default: the loop's budget); it simulates one point at "
                         "a time, about 5 ms each on this machine")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "falsify"))
    ap.add_argument("--merge", nargs="+", default=None, metavar="PART.json",
                    help="write OUT.md/.json from the tables of runs made side by side (--only ... --out PART)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.merge:
        table: dict[str, dict] = {}
        for part in args.merge:  # the rows of one loop may come from several runs
            for k, v in json.loads(Path(part).read_text()).items():
                entry = table.setdefault(k, {"dimensions": v["dimensions"], "rows": {}})
                entry["rows"].update(v["rows"])
                entry.update({key: val for key, val in v.items() if key not in ("dimensions", "rows")})
        Path(args.out + ".json").write_text(json.dumps(table, indent=1))
        Path(args.out + ".md").write_text(markdown(table, args))
        return

    loops = {"cs1-rnn": lambda: rnn_loop(args.cs1_model), "cs2-rnn": lambda: rnn_loop(args.cs2_model),
             "cs1-direct": lambda: direct_loop("specs/cs1.stl")}
    chosen = args.only or list(loops)
    table: dict[str, dict] = {}
    for name in chosen:
        loop, space = loops[name]()
        budget = args.direct_budget if name.endswith("direct") else args.budget
        candidates = [("stlc boundary", "boundary"), ("stlc cma", "cma"), ("stlc uniform", "uniform")]
        if loop.differentiable:
            candidates.insert(1, ("stlc gradient", "gradient"))
        rows: dict[str, dict] = {}
        for label, opt in ([] if args.peers_only else candidates):
            b = min(budget, args.gradient_budget) if opt == "gradient" else budget
            rows[label] = summarise([ours(loop, space, opt, b, s) for s in range(args.seeds)], b)
            print(name, label, rows[label], flush=True)
        if not args.no_peers:
            pb = min(budget, args.peer_budget or budget)
            for label, opt in (("PSY-TaLiRo uniform", "uniform"), ("PSY-TaLiRo dual annealing", "annealing")):
                rows[label] = summarise([psy_taliro(loop, space, opt, pb, s) for s in range(args.seeds)], pb)
                print(name, label, rows[label], flush=True)
        entry = {"dimensions": [d.name for d in space.dimensions], "rows": rows}
        if loop.differentiable:
            entry["gradient_step_64_seconds"] = gradient_step_seconds(loop, space)
            print(name, "gradient step (64)", entry["gradient_step_64_seconds"], flush=True)
        table[name] = entry
        Path(args.out + ".json").write_text(json.dumps(table, indent=1))  # after each loop: a long run keeps its parts
        Path(args.out + ".md").write_text(markdown(table, args))


def markdown(table: dict, args) -> str:
    def cell(v, fmt="{:.3g}"):
        return "-" if v is None or (isinstance(v, float) and math.isinf(v)) else fmt.format(v)

    lines = ["# Falsification: stlc and PSY-TaLiRo on the same closed loops", "",
             f"`benchmarks/.peers/bin/python benchmarks/falsify.py` ({args.seeds} seeds; this 2-core machine, one "
             "process, one torch thread). Rate: seeds with a violation within the budget; first violation: median "
             "simulations to it over seeds (- : not found by half of them); min robustness: median over seeds of "
             "the least standard robustness within the budget. A row's budget is its runs' length: PSY-TaLiRo "
             "simulates one point at a time through its cost function (about 5 ms each here, the closed loop "
             "included), so its runs may be shorter (`--peer-budget`); compare rows at the budgets both reach. The "
             "parts of one table may come from runs made side by side (`--merge`).", ""]
    for name, entry in table.items():
        lines += [f"## {name}", "", f"searched: {', '.join(entry['dimensions'])}", ""]
        if "gradient_step_64_seconds" in entry:
            lines += [f"one gradient step (64 closed loops simulated and differentiated): "
                      f"{entry['gradient_step_64_seconds']:.3f} s", ""]
        checks = [c for c in CHECKS if any(f"rate_{c}" in r for r in entry["rows"].values())]
        head = ["optimizer", "budget", "first violation (median)", *[f"rate @{c}" for c in checks],
                *[f"min rob. @{c}" for c in checks], "s / run"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for label, r in entry["rows"].items():
            lines.append("| " + " | ".join([label, str(r["budget"]), cell(r["median_first_violation"], "{:.0f}"),
                                             *[cell(r.get(f"rate_{c}"), "{:.0%}") for c in checks],
                                             *[cell(r.get(f"min_robustness_{c}"), "{:+.3g}") for c in checks],
                                             f"{r['seconds_per_run']:.1f}"]) + " |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
