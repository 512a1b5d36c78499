"""The RNN stage on both case studies, beside the paper's figures.

    python benchmarks/rnn.py [--out DIR] [--cases cs1,cs2] [--tests 1000] [--workers 2]

Per case study: `stlc dataset` (500 trajectories for cs1, 1000 for cs2, as the paper), `stlc train`
(300 epochs; with consistent demonstrations and the default DAgger rounds, and again with plain imitation as
the paper), `stlc eval` on 1000 random tests (with the direct solution and, for our model, the
monitor-guarded controller on the same tests). For cs1
also the authors' published dataset (`shared/reference-data/`), imported and trained on with our
pipeline (plain imitation, as they did), evaluated on the same tests. Every figure comes from the
synthesis API's reports (what the commands print with --json); the table goes to
benchmarks/results/rnn.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlc.record import Recorder  # noqa: E402
from stlc.synth.config import DAGGER_ROUNDS  # noqa: E402
from stlc.synth import (DatasetJob, EvalJob, ImportJob, SynthConfig, TrainJob, evaluate_model,  # noqa: E402
                        import_dataset, make_dataset, train_model)
AUTHORS = ROOT.parent / "shared" / "reference-data"
PAPER = {"cs1": {"success": "99.5 %", "robustness": "0.0425 (dataset 0.0423)", "step": "0.417 ms",
                 "trajectory": "58.2 ms", "dataset": "about 2 h for 500"},
         "cs2": {"success": "100 %", "robustness": "", "step": "", "trajectory": "8.85 ms",
                 "dataset": "about 40 min for 1000"}}


def train(dataset: Path, model: Path, workers: int, plain: bool = False) -> dict:
    """``stlc train``: ours (consistent subset, the default DAgger rounds, the stage kept by closed-loop
    validation) or plain imitation, as the paper."""
    job = TrainJob(str(dataset), str(model), consistent=not plain, dagger_rounds=0 if plain else DAGGER_ROUNDS,
                   workers=workers, force=True)
    return train_model(job).to_json()


def evaluate(model: Path, out: Path, tests: int, direct: bool = True, guard: bool = True) -> dict:
    return evaluate_model(EvalJob(str(model), str(out), tests, direct=direct, force=True, guard=guard),
                          recorder=Recorder).to_json()


def row(case: str, variant: str, ds: dict | None, tr: dict | None, ev: dict) -> str:
    f = lambda v, fmt: "" if v is None else format(v, fmt)  # noqa: E731
    return (f"| {case} | {variant} | {f(ds and ds.get('trajectories'), 'd')} | {f(ds and ds.get('dataset_seconds'), '.0f')} | "
            f"{f(tr and tr.get('train_seconds'), '.0f')} | {100 * ev['rnn_success_rate']:.1f} % | "
            f"{ev['rnn_safety_violations']} | {ev['rnn_mean_robustness_agm_unshifted']:.4f} | "
            f"{f(ev.get('dataset_mean_robustness_agm_unshifted'), '.4f')} | {1e3 * ev['rnn_step_median_seconds']:.3f} | "
            f"{1e3 * ev['rnn_trajectory_median_seconds']:.1f} | "
            f"{f(ev.get('direct_success_rate') and 100 * ev['direct_success_rate'], '.1f')} | "
            f"{f(ev.get('guarded_success_rate') and 100 * ev['guarded_success_rate'], '.1f')} | "
            f"{f(ev.get('guarded_handover_tests'), 'd')} | "
            f"{f(ev.get('guarded_trajectory_median_seconds') and 1e3 * ev['guarded_trajectory_median_seconds'], '.1f')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=None)
    parser.add_argument("--cases", default="cs1,cs2")
    parser.add_argument("--tests", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "rnn.md"))
    args = parser.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="stlc-rnn-"))
    lines = ["# RNN stage: case studies 1 and 2", "",
             f"`python benchmarks/rnn.py --tests {args.tests} --workers {args.workers}` on this machine (2-core CPU, "
             "one torch thread per process). Success = safe at every step and robustness > 0, over random tests with "
             "random obstacles never seen in training (test seed 1). Robustness: mean over all tests of the "
             "normalised unshifted AGM (the paper's figure). Times: one robot at a time (RNN step: the network "
             "alone; trajectory: 20 or 10 steps with the CBF filter). Paper: Mac, 2.6 GHz i7.", "",
             "| case | variant | trajectories | dataset (s) | training (s) | RNN success | unsafe | RNN robustness "
             "| dataset robustness | RNN step (ms) | trajectory with CBF (ms) | direct success on the same tests "
             "| guarded RNN success | tests handed over | guarded trajectory (ms) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for case in args.cases.split(","):
        config = SynthConfig.from_files(ROOT / "specs" / f"{case}.stl")
        n = 500 if case == "cs1" else 1000
        d = out / case
        ds = make_dataset(DatasetJob(config, str(d / "dataset"), n, workers=args.workers)).to_json()
        tr = train(d / "dataset", d / "model.pt", args.workers)
        ev = evaluate(d / "model.pt", d / "eval", args.tests)
        lines.append(row(case, f"ours: consistent + {DAGGER_ROUNDS} DAgger rounds", ds, tr, ev))
        print(lines[-1], flush=True)
        tr0 = train(d / "dataset", d / "plain.pt", args.workers, plain=True)
        ev0 = evaluate(d / "plain.pt", d / "eval-plain", args.tests, direct=False, guard=False)
        lines.append(row(case, "ours: plain imitation (as the paper)", ds, tr0, ev0))
        print(lines[-1], flush=True)
        if case == "cs1" and (AUTHORS / "Q_case1.npy").exists():
            ida = import_dataset(ImportJob(config, str(AUTHORS / "Q_case1.npy"), str(AUTHORS / "U_case1.npy"),
                                           str(d / "authors"), (0.5, 1 / 6))).to_json()
            tra = train(d / "authors", d / "authors.pt", args.workers, plain=True)
            eva = evaluate(d / "authors.pt", d / "eval-authors", args.tests, direct=False, guard=False)
            lines.append(row(case, "authors' dataset, plain imitation", {"trajectories": ida["trajectories"]}, tra, eva))
            print(lines[-1], flush=True)
        p = PAPER[case]
        lines.append(f"| {case} | paper | {n} | {p['dataset']} | about 120 | {p['success']} | | {p['robustness']} | | "
                     f"{p['step']} | {p['trajectory']} | | | | |")
    lines += ["", f"Outputs (datasets, models, MCAP episodes, reports): {out}"]
    text = "\n".join(lines) + "\n"
    Path(args.output).write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
