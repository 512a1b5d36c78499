"""Counterexample-guided training, measured: models before and after ``stlc train --falsify N``.

For each model: the plain RNN+CBF's success on ``--tests`` fresh random draws (seed ``--seed``,
which no dataset, DAgger round, validation or falsifier used), and the falsifier (``--optimizer``,
``--budget`` simulations, seed ``--falsify-seed``) against the plain and the guarded controller:
violations found, simulations to the first, the least standard robustness.

    python benchmarks/falsify_training.py runs/cs1-rnn/model.pt runs/cs1-cegis/model.pt

writes ``benchmarks/results/falsify_training.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlc.synth import SynthConfig  # noqa: E402
from stlc.synth.falsification.loops import RnnLoop  # noqa: E402
from stlc.synth.falsification.search import run_falsifier  # noqa: E402
from stlc.synth.falsification.space import SearchSpace  # noqa: E402
from stlc.synth.learning.rnn import RnnController, load_policy  # noqa: E402


def measure(model: str, args) -> dict:
    policy, info = load_policy(model)
    synth = SynthConfig.from_json(info, method=None).build()
    controller = RnnController(policy, synth)
    t = time.perf_counter()
    ok = [r.success for start in range(0, args.tests, 500)
          for r in controller.run_batch(list(range(start, min(start + 500, args.tests))), args.seed)]
    out = {"model": model, "kept_stage": info.get("fit", {}).get("kept_stage"), "tests": args.tests,
           "test_seed": args.seed, "rnn_success": float(np.mean(ok)), "rnn_failures": int(len(ok) - sum(ok)),
           "test_seconds": time.perf_counter() - t}
    space = SearchSpace(synth)
    for guard in (False, True):
        f = run_falsifier(RnnLoop(synth, policy, guard=guard), space, args.optimizer, budget=args.budget,
                          seed=args.falsify_seed, batch=64, keep=1)
        key = "guarded" if guard else "plain"
        out[f"falsifier_{key}"] = {"simulations": f.simulations, "violations": f.violations,
                                   "first_violation": f.first_violation, "min_robustness": f.best.value,
                                   "seconds": f.seconds}
        print(model, key, out[f"falsifier_{key}"], flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", nargs="+")
    ap.add_argument("--tests", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--budget", type=int, default=10_000)
    ap.add_argument("--optimizer", default="boundary")
    ap.add_argument("--falsify-seed", type=int, default=123)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "falsify_training"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = [measure(m, args) for m in args.models]
    Path(args.out + ".json").write_text(json.dumps(rows, indent=1))
    Path(args.out + ".md").write_text(markdown(rows, args))


def markdown(rows: list[dict], args) -> str:
    lines = ["# Counterexample-guided training, measured", "",
             f"`python benchmarks/falsify_training.py {' '.join(args.models)}` (this 2-core machine): plain RNN+CBF "
             f"success on {args.tests} fresh draws (seed {args.seed}); the {args.optimizer} falsifier with "
             f"{args.budget} simulations (seed {args.falsify_seed}) against the plain and the guarded controller.", "",
             "| model | kept stage | RNN+CBF success | failures | plain: violations / first / min rob. "
             "| guarded: violations / first / min rob. |", "|---|---|---|---|---|---|"]
    for r in rows:
        cells = []
        for key in ("plain", "guarded"):
            f = r[f"falsifier_{key}"]
            cells.append(f"{f['violations']} / {f['first_violation'] or '-'} / {f['min_robustness']:+.3g}")
        lines.append(f"| {r['model']} | {r['kept_stage']} | {r['rnn_success']:.2%} | {r['rnn_failures']} | "
                     f"{cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
