"""Which training stage generalises: every DAgger stage, and averages of their weights, on many tests.

    python benchmarks/dagger_stages.py [--seeds 0,1] [--tests 5000] [--trajectories 500] [--workers 2]
                                       [--dagger-pool 1000] [--whole-runs] [--output FILE]

Case study 1: `stlc dataset` (seed 0), then the default training (consistent subset, the default
DAgger rounds, closed-loop validation on 1000 held-out draws) once per training seed, keeping every
stage's weights (``fit_policy``'s checkpoint). Each stage, and the weights averaged over the last
2, 3, 4 and 6 stages, then runs RNN+CBF (one batch) on the tests of seed 1: the first 1000 (what
the README's headline reports) and all ``--tests``. It measures how well the 1000 validation draws
pick a stage (the kept one against the others) and whether averaging the rounds' weights (they
continue from one another) would do better. ``--dagger-pool`` and ``--whole-runs`` change how
DAgger picks and labels its runs (``fit_policy``'s ``dagger_pool`` and ``partial_labels``):
``--dagger-pool 300 --whole-runs`` is the training before the pool. Table:
benchmarks/results/dagger_stages.md.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from stlc.synth import DatasetJob, SynthConfig, make_dataset  # noqa: E402
from stlc.synth.config import DAGGER_EPOCH_DIVISOR, DAGGER_POOL  # noqa: E402
from stlc.synth.learning.dataset import load_dataset  # noqa: E402
from stlc.synth.learning.pipeline import fit_policy  # noqa: E402
from stlc.synth.learning.rnn import RnnController, TrainConfig  # noqa: E402

SPEC = ROOT / "specs" / "cs1.stl"
FIXED = ("mean", "std", "u_mid", "u_half")  # normalisation buffers: every round keeps the imitation's


def average(states: list[dict]) -> dict:
    """The mean of state dicts, entry by entry (the normalisation buffers are the first's)."""
    return {k: v if k in FIXED or not v.is_floating_point() else sum(s[k] for s in states) / len(states)
            for k, v in states[0].items()}


def success(template, weights: dict, synth, tests: int, seed: int = 1) -> np.ndarray:
    """RNN+CBF success on tests ``0 .. tests - 1`` of ``seed``, in batches of 1000."""
    policy = copy.deepcopy(template)
    policy.load_state_dict(weights)
    controller = RnnController(policy, synth)
    return np.array([run.success for start in range(0, tests, 1000)
                     for run in controller.run_batch(list(range(start, min(tests, start + 1000))), seed)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0,1", help="training seeds")
    parser.add_argument("--tests", type=int, default=5000)
    parser.add_argument("--trajectories", type=int, default=500)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--dagger-pool", type=int, default=DAGGER_POOL,
                        help="draws each DAgger round runs, of which the expert labels the worst")
    parser.add_argument("--whole-runs", action="store_true",
                        help="label only runs the expert can still satisfy at every step (no partial labels)")
    parser.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "dagger_stages.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = SynthConfig.from_files(SPEC)
    work = Path(tempfile.mkdtemp(prefix="stlc-stages-"))
    make_dataset(DatasetJob(config, str(work / "dataset"), args.trajectories, seed=0, workers=args.workers))
    data, synth = load_dataset(work / "dataset"), config.build()
    lines = ["# Every training stage on many tests (case study 1)", "",
             f"`python benchmarks/dagger_stages.py --seeds {args.seeds} --tests {args.tests} --trajectories "
             f"{args.trajectories} --dagger-pool {args.dagger_pool}{' --whole-runs' if args.whole_runs else ''}`: "
             f"one dataset (seed 0), the default training per training seed, each stage "
             f"and the weights averaged over the last stages run (RNN+CBF) on the tests of seed 1. Success in %: "
             f"validation (the 1000 held-out draws that pick the stage kept), the first 1000 tests (the "
             f"headline's), all {args.tests}.", "",
             "| training seed | stage | validation | tests 0-999 | all tests |", "|---|---|---:|---:|---:|"]
    timings: list[str] = []
    for seed in (int(s) for s in args.seeds.split(",")):
        cfg = TrainConfig(seed=seed)
        weights: list[dict] = []
        policy, fit = fit_policy(data, synth, cfg, dagger_epochs=max(1, cfg.epochs // DAGGER_EPOCH_DIVISOR),
                                 dagger_pool=args.dagger_pool, partial_labels=not args.whole_runs,
                                 workers=args.workers, worker_config=config,
                                 checkpoint=lambda pol, stages: weights.append(copy.deepcopy(pol.state_dict())))
        timings.append(f"Training seed {seed}: {fit['train_seconds']:.0f} s, of which the expert's labels "
                       f"{sum(st.get('label_seconds', 0.0) for st in fit['stages']):.0f} s.")
        rows = [(st["stage"] + (" (kept)" if st["stage"] == fit["kept_stage"] else ""), st["validation_success"], w)
                for st, w in zip(fit["stages"], weights)]
        rows += [(f"average of the last {n} stages", None, average(weights[-n:])) for n in (2, 3, 4, 6)]
        for name, validation, w in rows:
            ok = success(policy, w, synth, args.tests)
            cell = "" if validation is None else f"{100 * validation:.1f}"
            lines.append(f"| {seed} | {name} | {cell} | {100 * ok[:1000].mean():.1f} | {100 * ok.mean():.2f} |")
            print(lines[-1], flush=True)
    lines += ["", *timings, "", f"Dataset and intermediate files: {work}"]
    Path(args.output).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
