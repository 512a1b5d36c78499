"""How the dataset's solver effort moves plain imitation (case study 1).

    python benchmarks/imitation.py [--variants before,default,first200] [--trajectories 500] [--workers 2]

For each variant of specs/cs1.toml's ``[solver]`` table: `stlc dataset` (500 trajectories, seed 0),
then the paper's plain imitation (no consistent subset, no DAgger; 300 epochs) with two training
seeds, each evaluated (RNN+CBF, one batch) on the 1000 tests of two test seeds. Plain imitation
reads the dataset alone, so it measures how easy the demonstrations are to imitate; the default
pipeline (DAgger, the kept stage) then starts from there. Variants:

- ``before``: the first solve capped at 30 iterations with early stopping (``patience = 3``), the
  previous defaults;
- ``default``: specs/cs1.toml as it is (the first solve runs 100 iterations, no early stop);
- ``first200``: 200 iterations for the first solve, no early stop;
- ``later25``: the default with 25 iterations for every later solve;
- ``patience10``: the default, stopped early once satisfied and improving by less than 1e-5 in 10
  iterations (later solves, 6 iterations, never reach that).

Every figure comes from the synthesis API's reports; the table goes to
benchmarks/results/imitation.md.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlc.synth import DatasetJob, EvalJob, SynthConfig, TrainJob, evaluate_model, make_dataset, train_model  # noqa: E402
from stlc.synth.learning.rnn import TrainConfig  # noqa: E402
from stlc.synth.scenario import load_scenario  # noqa: E402

SPEC, SCENARIO = ROOT / "specs" / "cs1.stl", ROOT / "specs" / "cs1.toml"
VARIANTS = {"before": {"iterations_first": 30, "patience": 3}, "default": {},
            "first200": {"iterations_first": 200}, "later25": {"iterations": 25}, "patience10": {"patience": 10}}


def with_solver(text: str, settings: dict[str, int]) -> str:
    """The scenario ``text`` with ``settings`` replacing those keys of its ``[solver]`` table."""
    head, _, rest = text.partition("\n[solver]\n")
    body, marker, tail = rest.partition("\n[")
    for key, value in settings.items():
        body, n = re.subn(rf"^{key} = [^\n]*$", f"{key} = {value}", body, flags=re.M)
        if n != 1:
            raise ValueError(f"[solver] of {SCENARIO} has no single '{key} = ...' line")
    return f"{head}\n[solver]\n{body}{marker}{tail}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="before,default,first200")
    parser.add_argument("--trajectories", type=int, default=500)
    parser.add_argument("--tests", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "imitation.md"))
    args = parser.parse_args()
    lines = ["# Plain imitation by the dataset's solver effort (case study 1)", "",
             f"`python benchmarks/imitation.py --variants {args.variants} --trajectories {args.trajectories} "
             f"--tests {args.tests}`: for each variant of specs/cs1.toml's `[solver]`, a dataset of "
             f"{args.trajectories} (seed 0), plain imitation (300 epochs, no consistent subset, no DAgger) with "
             "training seeds 0 and 1, each on the tests of seeds 1 and 2 (RNN+CBF success).", "",
             "| variant | [solver] changes | dataset (s) | dataset robustness (agm-unshifted) | "
             "success: train 0 / test 1 | train 0 / test 2 | train 1 / test 1 | train 1 / test 2 | mean |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    print("\n".join(lines), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variants.split(","):
            settings = VARIANTS[name]
            scenario = Path(tmp) / f"{name}.toml"
            scenario.write_text(with_solver(SCENARIO.read_text(encoding="utf-8"), settings), encoding="utf-8")
            solver = load_scenario(scenario).solver
            assert all(getattr(solver, k) == v for k, v in settings.items()), solver
            data = Path(tmp) / name / "dataset"
            ds = make_dataset(DatasetJob(SynthConfig.from_files(SPEC, scenario), str(data), args.trajectories,
                                         seed=0, workers=args.workers)).to_json()
            rates = []
            for train_seed in (0, 1):
                model = Path(tmp) / name / f"model-{train_seed}.pt"
                train_model(TrainJob(str(data), str(model), network=TrainConfig(seed=train_seed), consistent=False,
                                     dagger_rounds=0, workers=args.workers, force=True))
                for test_seed in (1, 2):
                    ev = evaluate_model(EvalJob(str(model), str(Path(tmp) / name / f"eval-{train_seed}-{test_seed}"),
                                                args.tests, seed=test_seed, direct=False, guard=False)).to_json()
                    rates.append(ev["rnn_success_rate"])
            changes = ", ".join(f"{k} = {v}" for k, v in settings.items()) or "(as in specs/cs1.toml)"
            row = (f"| {name} | {changes} | {ds['dataset_seconds']:.0f} | {ds['mean_robustness_agm_unshifted']:.4f} | "
                   + " | ".join(f"{100 * r:.1f} %" for r in rates) + f" | {100 * sum(rates) / len(rates):.2f} % |")
            lines.append(row)
            print(row, flush=True)
    text = "\n".join(lines) + "\n"
    Path(args.output).write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
