"""One robot at a time: the RNN+CBF controller's and the guarded controller's whole-trajectory time,
on floats (the default: compiled network step, the filter's one-robot path, the float model, the
look-ahead scored by the anchored kernel) against the same controller on tensors (``RnnController.floats
= False``: a batch of one, as one robot ran before, though it shares the compiled network step and
the filter's and the model's faster float code), side by side in one process, rounds interleaved.

    python benchmarks/rnn_latency.py MODEL.pt [MODEL.pt ...] [--tests 50] [--rounds 3]

A model is what ``stlc synth`` or ``stlc train`` wrote (``runs/cs1-rnn/model.pt`` after the README's
headline command). Each test is run as ``stlc eval`` times it (``evaluate``'s ``_latencies``: one
robot, test seed 1); the figure is the median over the tests of each round, and the table gives the
least and the greatest of the rounds' medians. The two paths' verdicts are compared test by test.
Table: ``benchmarks/results/rnn_latency.md``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from stlc.synth.config import SynthConfig  # noqa: E402
from stlc.synth.learning.rnn import RnnController, load_policy  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", type=Path)
    parser.add_argument("--tests", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "rnn_latency.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    lines = ["# One robot at a time: whole trajectories on floats and on tensors", "",
             f"`python benchmarks/rnn_latency.py {' '.join(str(m) for m in args.models)} --tests {args.tests} "
             f"--rounds {args.rounds}` (one process, one torch thread, rounds interleaved; the least and the "
             "greatest of the rounds' medians over the tests).", "",
             "| model | spec | controller | tensors (ms) | floats (ms) | ratio | verdicts equal | hand-overs |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for path in args.models:
        policy, info = load_policy(path)
        synth = SynthConfig.from_json(info, method=None).build()
        for guard in (False, True):
            medians: dict[bool, list[float]] = {False: [], True: []}
            verdicts: dict[bool, list[tuple[bool, bool]]] = {}
            handovers = 0
            for _ in range(args.rounds):
                for floats in (False, True):
                    controller = RnnController(policy, synth, guard=guard)
                    controller.floats = floats
                    controller.run_batch([0], 1)  # warm-up (compilation, caches)
                    results = [controller.run_batch([i], 1)[0] for i in range(args.tests)]
                    medians[floats].append(statistics.median(r.episode_seconds for r in results))
                    verdicts[floats] = [(r.safe, r.satisfied) for r in results]
                    if floats and guard:
                        handovers = sum(bool(r.handovers.any()) for r in results)
            lo = {f: 1e3 * min(v) for f, v in medians.items()}
            hi = {f: 1e3 * max(v) for f, v in medians.items()}
            ratio = statistics.median(medians[False]) / statistics.median(medians[True])
            lines.append(f"| {path} | {info.get('spec_name', '')} | {'guarded' if guard else 'RNN+CBF'} | "
                         f"{lo[False]:.2f}-{hi[False]:.2f} | {lo[True]:.2f}-{hi[True]:.2f} | {ratio:.1f}x | "
                         f"{sum(a == b for a, b in zip(verdicts[False], verdicts[True]))}/{args.tests} | "
                         f"{handovers if guard else ''} |")
            print(lines[-1], flush=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
