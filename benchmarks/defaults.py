"""Synthesis at its defaults on problems we did not tune for: margin, time, and MPC.

For each planning problem (stlpy's six linear benchmarks in ``specs/stlpy``, from their noisy
starts and with their state bounds; the double-integrator problem of issue 37,
``specs/problems/di_reach.stl``; our unicycle variants of stlpy's geometry and stlpy's nonlinear
reach-avoid), the same episodes under:

- ``milp``: the exact optimum of the standard robustness (linear models): the margin to match;
- ``direct`` at its defaults (AGM objective; the margin stage, ``[solver] refine = "auto"``;
  the MILP seed only where the cheap solve fails);
- the other configurations of direct's expensive stages: ``refine = "off"`` (the paper's:
  re-planned at every step, the MILP seed first), ``refine = "off"`` with ``milp_guess = "off"``,
  and ``milp_guess = "off"`` with the margin stage.

A configuration *succeeds* where every episode is safe and satisfying and (linear models) the
median standard robustness is at least half the MILP's median on the same episodes. The table
gives each configuration's success, median robustness, the ratio to the MILP and seconds per
episode (wall time of the whole batch over its episodes), and the defaults' time over the
cheapest configuration that succeeds. Then MPC at its defaults: ``patrol_mpc`` (the default
``h_p`` from the spec) against ``h_p = 0``, and case study 2 as its scenario gives it and with the
default ``h_p``. With ``--case-studies N``: the two case studies by direct with the margin stage
off (as their scenarios set it) and on.

    python benchmarks/defaults.py                       # everything (about 40 minutes here)
    python benchmarks/defaults.py --only reach_avoid di_reach --episodes 3
    python benchmarks/defaults.py --only --no-mpc --case-studies 200   # the case studies alone

Results: ``benchmarks/results/defaults.md`` (and ``defaults.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stlc.errors import StlWarning  # noqa: E402
from stlc.synth.config import SynthConfig  # noqa: E402

LINEAR = {name: ROOT / "specs" / "stlpy" / f"{name}.stl" for name in
          ("reach_avoid", "either_or", "narrow_passage", "random_multitarget", "door_puzzle", "stepping_stones")}
LINEAR["di_reach"] = ROOT / "specs" / "problems" / "di_reach.stl"
NONLINEAR = {name: ROOT / "specs" / "stlpy" / f"{name}.stl" for name in
             ("nonlinear_reach_avoid", "unicycle_either_or", "unicycle_narrow_passage", "unicycle_door_puzzle")}
#: direct's configurations of its expensive stages: name -> [solver] changes
CONFIGS = {
    "defaults": {},
    "refine off (before)": {"refine": "off"},
    "refine off, no MILP seed": {"refine": "off", "milp_guess": "off"},
    "no MILP seed": {"milp_guess": "off"},
}


def synthesizer(spec_file: Path, method: str, solver: dict | None = None):
    """The problem's synthesizer under ``method`` at the defaults: the scenario's own objective and
    method keys dropped (so that direct runs its default AGM objective), ``solver`` changes applied."""
    from stlc.synth.episodes.runner import Synthesizer

    cfg = SynthConfig.from_files(spec_file)
    base = cfg.scenario()
    defaults = type(base)(path=base.path, name=base.name)
    changes = {"semantics": defaults.semantics, "method": None, "reference": None}
    if solver:
        changes["solver"] = dataclasses.replace(base.solver, **solver)
    return Synthesizer(cfg.document(), dataclasses.replace(base, **changes), method=method)


def run(synth, episodes: int, seed: int = 0) -> dict:
    t0 = time.perf_counter()
    results, summary = synth.run(episodes, seed=seed, batch=episodes)
    seconds = time.perf_counter() - t0
    rob = [r.robustness["standard"] for r in results]
    return {"success_rate": summary.success_rate, "median_standard_robustness": float(np.median(rob)),
            "min_standard_robustness": float(np.min(rob)), "seconds_per_episode": seconds / episodes,
            "rescues": summary.rescues, "refined": getattr(synth.planner, "refined", None)}


def problem(name: str, spec_file: Path, args) -> dict:
    out: dict = {"problem": name}
    if name in LINEAR:
        out["milp"] = run(synthesizer(spec_file, "milp"), args.episodes)
    optimum = out.get("milp", {}).get("median_standard_robustness")
    if args.warm_up:  # one untimed episode first: the spec's kernels, made on first use, cost no column
        run(synthesizer(spec_file, "direct"), 1)
    for label, solver in CONFIGS.items():
        got = run(synthesizer(spec_file, "direct", solver), args.episodes)
        ratio = got["median_standard_robustness"] / optimum if optimum and optimum > 0 else None
        got["ratio_to_milp"] = ratio
        got["succeeds"] = got["success_rate"] == 1.0 and (ratio is None or ratio >= 0.5)
        out[label] = got
        print(f"  {name} {label}: {json.dumps(got)}", flush=True)
    winners = [out[c]["seconds_per_episode"] for c in CONFIGS if out[c]["succeeds"]]
    out["defaults_over_cheapest"] = (out["defaults"]["seconds_per_episode"] / min(winners)
                                     if winners and out["defaults"]["succeeds"] else None)
    return out


def mpc(args) -> list[dict]:
    di = LINEAR["di_reach"]
    rows = []
    for label, spec_file, spec, changes, episodes in (
            ("patrol_mpc, default h_p", di, "patrol_mpc", {}, args.episodes),
            ("patrol_mpc, h_p = 0", di, "patrol_mpc", {"h_p": 0}, args.episodes),
            ("case study 2 (its scenario: h_p = 0)", ROOT / "specs" / "cs2.stl", None, None, args.cs2_episodes),
            ("case study 2, default h_p", ROOT / "specs" / "cs2.stl", None, {"h_p": None}, args.cs2_episodes)):
        if changes is None:  # the case study exactly as its scenario gives it
            synth = SynthConfig.from_files(spec_file, method="mpc").build()
        else:
            from stlc.synth.episodes.runner import Synthesizer

            cfg = SynthConfig.from_files(spec_file, spec=spec)
            synth = Synthesizer(cfg.document(), dataclasses.replace(cfg.scenario(), **changes), method="mpc")
        got = run(synth, episodes)
        rows.append({"run": label, "episodes": episodes, "h_p": synth.planner.problem.h_p, **got})
        print(f"  {label}: {json.dumps(rows[-1])}", flush=True)
    return rows


def case_studies(args) -> list[dict]:
    """Case studies 1 and 2 by direct, their scenarios as they are (the stage off, as they set it)
    against the stage on: what ``refine = "auto"`` would change in the paper's pipeline."""
    from stlc.synth.episodes.runner import Synthesizer

    rows = []
    for case in ("cs1", "cs2"):
        cfg = SynthConfig.from_files(ROOT / "specs" / f"{case}.stl")
        base = cfg.scenario()
        for refine in ("off", "on"):
            sc = dataclasses.replace(base, solver=dataclasses.replace(base.solver, refine=refine))
            synth = Synthesizer(cfg.document(), sc, method="direct")
            t0 = time.perf_counter()
            results, summary = synth.run(args.case_studies, seed=0, batch=32)
            ok = [r for r in results if r.success]
            rows.append({"case": case, "refine": refine, "episodes": args.case_studies,
                         "success_rate": summary.success_rate,
                         **{f"mean_{k}": float(np.mean([r.robustness[k] for r in ok])) if ok else None
                            for k in ("standard", "agm", "agm-unshifted")},
                         "seconds_per_episode": (time.perf_counter() - t0) / args.case_studies})
            print(f"  {json.dumps(rows[-1])}", flush=True)
    return rows


def _f(v, fmt=".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def table(rows: list[dict], mpc_rows: list[dict], args, case_rows: list[dict] = ()) -> str:
    lines = ["# Synthesis at its defaults: margin, time, MPC", "",
             f"`python benchmarks/defaults.py {' '.join(sys.argv[1:])}` on this machine (2-core CPU), "
             f"{args.episodes} episodes per problem from its scenario's random starts (the same episodes in every "
             "column), in one batch. Robustness: the standard (worst-case margin) robustness of the executed "
             "trajectory, median over episodes, and its ratio to the MILP's median on the same episodes; "
             "s/ep: the batch's wall time over its episodes. A configuration succeeds at 100 % success and a "
             "ratio of at least 0.5 (linear models). Last column: the defaults' time over the cheapest "
             "configuration that succeeds.", "",
             "| problem | milp: rob, s/ep | " + " | ".join(f"{c}: success, rob (/milp), s/ep" for c in CONFIGS)
             + " | defaults / cheapest |", "|---" * (len(CONFIGS) + 3) + "|"]
    for r in rows:
        m = r.get("milp")
        cells = [r["problem"], f"{_f(m['median_standard_robustness'])}, {_f(m['seconds_per_episode'], '.2f')}"
                 if m else "-"]
        for c in CONFIGS:
            d = r[c]
            ratio = f" ({d['ratio_to_milp']:.2f})" if d["ratio_to_milp"] is not None else ""
            cells.append(f"{d['success_rate']:.0%}, {_f(d['median_standard_robustness'])}{ratio}, "
                         f"{_f(d['seconds_per_episode'], '.2f')}")
        cells.append(_f(r["defaults_over_cheapest"], ".2f"))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## MPC at its defaults", "", "| run | h_p | episodes | success | median rob | s/ep | rescues |",
              "|---|---|---|---|---|---|---|"]
    for r in mpc_rows:
        lines.append(f"| {r['run']} | {r['h_p']} | {r['episodes']} | {r['success_rate']:.1%} | "
                     f"{_f(r['median_standard_robustness'])} | {_f(r['seconds_per_episode'], '.3f')} | {r['rescues']} |")
    if case_rows:
        lines += ["", "## The case studies by direct, the margin stage off (their scenarios) and on", "",
                  "| case | refine | episodes | success | mean standard | mean agm | mean agm-unshifted | s/ep |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in case_rows:
            lines.append(f"| {r['case']} | {r['refine']} | {r['episodes']} | {r['success_rate']:.1%} | "
                         f"{_f(r['mean_standard'], '.4f')} | {_f(r['mean_agm'], '.4f')} | "
                         f"{_f(r['mean_agm-unshifted'], '.4f')} | {_f(r['seconds_per_episode'], '.3f')} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="*", choices=(*LINEAR, *NONLINEAR), default=None)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--cs2-episodes", type=int, default=1000)
    parser.add_argument("--no-mpc", dest="mpc", action="store_false")
    parser.add_argument("--warm-up", action="store_true",
                        help="run one untimed episode of direct before a problem's columns")
    parser.add_argument("--case-studies", type=int, default=0, metavar="N",
                        help="also run the case studies by direct with the stage off and on, N episodes each")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "defaults.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", StlWarning)
    rows = []
    for name, spec_file in {**LINEAR, **NONLINEAR}.items():
        if args.only is not None and name not in args.only:  # --only with no names: no problems
            continue
        t0 = time.perf_counter()
        rows.append(problem(name, spec_file, args))
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    mpc_rows = mpc(args) if args.mpc else []
    case_rows = case_studies(args) if args.case_studies else []
    text = table(rows, mpc_rows, args, case_rows)
    Path(args.out).write_text(text, encoding="utf-8")
    Path(args.out).with_suffix(".json").write_text(json.dumps({"problems": rows, "mpc": mpc_rows,
                                                                "case_studies": case_rows}, indent=1),
                                                   encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
