"""The RNN stage on both case studies, beside the paper's figures.

    python benchmarks/rnn.py [--out DIR] [--cases cs1,cs2] [--tests 1000] [--workers 2]

Per case study: `stlc dataset` (500 trajectories for cs1, 1000 for cs2, as the paper), `stlc train`
(300 epochs; with consistent demonstrations and 3 DAgger rounds, and again with plain imitation as
the paper), `stlc eval` on 1000 random tests (with the direct solution on the same tests). For cs1
also the authors' published dataset (`shared/reference-data/`), imported and trained on with our
pipeline (plain imitation, as they did), evaluated on the same tests. Every figure comes from the
commands' --json output; the table goes to benchmarks/results/rnn.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AUTHORS = ROOT.parent / "shared" / "reference-data"
PAPER = {"cs1": {"success": "99.5 %", "robustness": "0.0425 (dataset 0.0423)", "step": "0.417 ms",
                 "trajectory": "58.2 ms", "dataset": "about 2 h for 500"},
         "cs2": {"success": "100 %", "robustness": "", "step": "", "trajectory": "8.85 ms",
                 "dataset": "about 40 min for 1000"}}


def stlc(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "stlc", *args, "--json"], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"stlc {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return json.loads(proc.stdout)


def row(case: str, variant: str, ds: dict | None, tr: dict | None, ev: dict) -> str:
    f = lambda v, fmt: "" if v is None else format(v, fmt)  # noqa: E731
    return (f"| {case} | {variant} | {f(ds and ds.get('trajectories'), 'd')} | {f(ds and ds.get('dataset_seconds'), '.0f')} | "
            f"{f(tr and tr.get('train_seconds'), '.0f')} | {100 * ev['rnn_success_rate']:.1f} % | "
            f"{ev['rnn_safety_violations']} | {ev['rnn_mean_robustness_agm_unshifted']:.4f} | "
            f"{f(ev.get('dataset_mean_robustness_agm_unshifted'), '.4f')} | {1e3 * ev['rnn_step_median_seconds']:.3f} | "
            f"{1e3 * ev['rnn_trajectory_median_seconds']:.1f} | "
            f"{f(ev.get('direct_success_rate') and 100 * ev['direct_success_rate'], '.1f')} |")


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
             "| dataset robustness | RNN step (ms) | trajectory with CBF (ms) | direct success on the same tests |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for case in args.cases.split(","):
        spec = f"specs/{case}.stl"
        n = 500 if case == "cs1" else 1000
        d = out / case
        ds = stlc("dataset", spec, "--trajectories", str(n), "--workers", str(args.workers), "--out", str(d / "dataset"))
        tr = stlc("train", str(d / "dataset"), "--out", str(d / "model.pt"), "--workers", str(args.workers), "--force")
        ev = stlc("eval", str(d / "model.pt"), "--tests", str(args.tests), "--out", str(d / "eval"), "--force")
        lines.append(row(case, "ours: consistent + 5 DAgger rounds", ds, tr, ev))
        print(lines[-1], flush=True)
        tr0 = stlc("train", str(d / "dataset"), "--out", str(d / "plain.pt"), "--dagger-rounds", "0",
                   "--no-consistent", "--force")
        ev0 = stlc("eval", str(d / "plain.pt"), "--tests", str(args.tests), "--no-direct", "--out", str(d / "eval-plain"),
                   "--force")
        lines.append(row(case, "ours: plain imitation (as the paper)", ds, tr0, ev0))
        print(lines[-1], flush=True)
        if case == "cs1" and (AUTHORS / "Q_case1.npy").exists():
            ida = stlc("dataset", spec, "--import-npy", str(AUTHORS / "Q_case1.npy"), str(AUTHORS / "U_case1.npy"),
                       "--control-scale", "0.5,0.16666666666666666", "--out", str(d / "authors"))
            tra = stlc("train", str(d / "authors"), "--out", str(d / "authors.pt"), "--dagger-rounds", "0",
                       "--no-consistent", "--force")
            eva = stlc("eval", str(d / "authors.pt"), "--tests", str(args.tests), "--no-direct",
                       "--out", str(d / "eval-authors"), "--force")
            lines.append(row(case, "authors' dataset, plain imitation", {"trajectories": ida["trajectories"]}, tra, eva))
            print(lines[-1], flush=True)
        p = PAPER[case]
        lines.append(f"| {case} | paper | {n} | {p['dataset']} | about 120 | {p['success']} | | {p['robustness']} | | "
                     f"{p['step']} | {p['trajectory']} | |")
    lines += ["", f"Outputs (datasets, models, MCAP episodes, reports): {out}"]
    text = "\n".join(lines) + "\n"
    Path(args.output).write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
