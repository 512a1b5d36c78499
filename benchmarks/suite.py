"""The field's standard planning benchmarks: stlpy's six linear ones and its nonlinear reach-avoid.

For each benchmark (our translation in ``specs/stlpy``, written by ``benchmarks/stlpy_specs.py``):

- ``milp`` from the fixed x0 with both encodings (Kurtz & Lin's ``fewer`` binaries and the
  classic ``bigm`` of Raman et al.): achieved standard robustness, the solver's certified bound,
  status, time and binaries;
- ``milp`` episodes from noisy x0 (+-0.1 m, the scenario's ``[initial]``);
- ``direct`` (the gradient planner at its defaults: AGM objective, the first solve seeded with
  an exact MILP plan since these models are linear; without stlpy's state bounds unless
  ``--direct-state-bounds``) from the fixed x0 and from the noisy x0, and with the standard
  objective from the noisy x0: success rate, median standard robustness against the MILP optimum,
  time per episode, and how many episodes kept stlpy's state bounds;
- stlpy's own solver where it runs here (``ScipyGradientSolver``: SLSQP without control or state
  bounds; its MICP solvers need Gurobi or Drake), its plan re-evaluated by stlc with the bounds
  checked; and, with ``--check``, the translation against stlpy's robustness on random traces.

    python benchmarks/suite.py                       # everything (about an hour at the defaults)
    python benchmarks/suite.py --only reach_avoid --episodes 3 --time-limit 60
    python benchmarks/suite.py --direct-only --direct-state-bounds --episodes 5 --out benchmarks/results/suite_direct_bounds.md
    python benchmarks/suite.py --unicycle --episodes 5 --out benchmarks/results/suite_unicycle.md

``--unicycle`` runs our unicycle variants (``specs/stlpy/unicycle_*``: stlpy's geometry on a
nonlinear model) with direct, with and without its MILP seeds (``[solver] milp_guess``: for a
nonlinear model, MILPs of its linearisation where a first solve's rescue fails).

Results: ``benchmarks/results/suite.md`` (and ``suite.json``).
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

from stlc.errors import StlError, StlWarning  # noqa: E402
from stlc.synth.config import SynthConfig  # noqa: E402
from stlc.synth.planners.milp import solve_milp  # noqa: E402

SPECS = ROOT / "specs" / "stlpy"
LINEAR = ("reach_avoid", "either_or", "narrow_passage", "random_multitarget", "door_puzzle", "stepping_stones")
ALL = (*LINEAR, "nonlinear_reach_avoid")
UNICYCLE = ("unicycle_either_or", "unicycle_narrow_passage", "unicycle_door_puzzle")  # ours: stlpy's geometry


def _config(name: str, method: str | None = None, semantics: str | None = None, fixed: bool = False,
            drop_state_bounds: bool = False, time_limit: float | None = None, milp_guess: str | None = None):
    """The benchmark's synthesizer: its scenario, optionally with x0 fixed at the centre of its
    range, another method or semantics, no state bounds, or another MILP time limit."""
    from stlc.synth.episodes.runner import Synthesizer

    cfg = SynthConfig.from_files(SPECS / f"{name}.stl")
    base = cfg.scenario()
    changes: dict = {}
    if fixed:
        changes["initial"] = {k: ((lo + hi) / 2, (lo + hi) / 2) for k, (lo, hi) in base.initial.items()}
    if semantics:
        changes["semantics"] = semantics
    if drop_state_bounds:
        states = cfg.build().dynamics.state_names
        changes["bounds"] = {k: v for k, v in base.bounds.items() if k not in states}
    if time_limit is not None:
        changes["milp"] = dataclasses.replace(base.milp, time_limit=time_limit)
    if milp_guess is not None:
        changes["solver"] = dataclasses.replace(base.solver, milp_guess=milp_guess)
    return Synthesizer(cfg.document(), dataclasses.replace(base, **changes), method=method)


def x0_of(synth) -> np.ndarray:
    sc = synth.scenario
    return np.array([np.mean(sc.initial.get(s, (0.0, 0.0))) for s in synth.dynamics.state_names])


def milp_fixed(name: str, encoding: str, time_limit: float) -> dict:
    synth = _config(name)
    settings = dataclasses.replace(synth.scenario.milp, encoding=encoding, time_limit=time_limit)
    r = solve_milp(synth.spec, synth.dynamics, x0_of(synth)[None], settings=settings, bounds=synth.scenario.bounds)
    return {"encoding": encoding, **r.to_json()}


def episodes(synth, count: int, seed: int = 0) -> dict:
    t0 = time.perf_counter()
    results, summary = synth.run(count, seed=seed, batch=min(count, 32))
    rob = [r.robustness["standard"] for r in results]
    return {"episodes": count, "success_rate": summary.success_rate, "rescues": summary.rescues,
            "median_standard_robustness": float(np.median(rob)), "min_standard_robustness": float(np.min(rob)),
            "median_episode_seconds": summary.median_episode_seconds, "total_seconds": time.perf_counter() - t0,
            "state_bounds_kept": _bounds_kept(synth, results)}


def _bounds_kept(synth, results) -> float | None:
    """The share of episodes whose states keep the benchmark's state bounds (stlpy's x_min, x_max)."""
    full = SynthConfig.from_files(SPECS / f"{synth.spec.name}.stl").scenario().bounds
    names = [n for n in full if n in synth.dynamics.state_names]
    if not names:
        return None
    ok = 0
    for r in results:
        ok += all(full[n][0] - 1e-6 <= v <= full[n][1] + 1e-6
                  for n in names for v in r.states[:, synth.dynamics.state_names.index(n)])
    return ok / len(results)


def stlpy_problem(name: str):
    """stlpy's own benchmark object with the examples' parameters (None for the nonlinear one's spec)."""
    from stlpy.benchmarks import (DoorPuzzle, EitherOr, NarrowPassage, NonlinearReachAvoid, RandomMultitarget,
                                  ReachAvoid, SteppingStones)

    return {
        "reach_avoid": lambda: ReachAvoid((7, 8, 8, 9), (3, 5, 4, 6), 10),
        "either_or": lambda: EitherOr((7, 8, 8, 9), (1, 2, 6, 7), (7, 8, 4.5, 5.5), (3, 5, 4, 6), 20, 5),
        "narrow_passage": lambda: NarrowPassage(25),
        "random_multitarget": lambda: RandomMultitarget(1, 5, 2, 25, seed=0),
        "door_puzzle": lambda: DoorPuzzle(25, 2),
        "stepping_stones": lambda: SteppingStones(15, 15, seed=1),
        "nonlinear_reach_avoid": lambda: NonlinearReachAvoid((7.5, 8.5), 0.75, (3.5, 5), 1.5, 15),
    }[name]()


def check_translation(name: str, traces: int = 300) -> float:
    """The largest |stlc - stlpy| robustness over random trajectories (stlpy's output signal y)."""
    import stlc

    synth = _config(name)
    spec = stlpy_problem(name).GetSpecification()
    robustness = stlc.compile(synth.spec, "standard")
    rng = np.random.default_rng(0)
    K = synth.K
    n = synth.dynamics.n
    worst = 0.0
    for _ in range(traces):
        lo, hi = (0, 15) if name == "door_puzzle" else (0, 10)
        states = rng.uniform(lo, hi, size=(K + 1, n))
        if n == 4:
            states[:, 2:] = rng.uniform(-1, 1, size=(K + 1, 2))
            y = np.vstack([states.T, np.zeros((2, K + 1))])  # stlpy's y = (position, velocity, control)
        else:
            states[:, 2] = rng.uniform(-np.pi, np.pi, K + 1)
            y = states.T
        theirs = float(np.asarray(spec.robustness(y, 0)).ravel()[0])
        with torch.no_grad():
            ours = float(robustness(torch.as_tensor(states[None, :, : len(synth.spec.signals)])))
        worst = max(worst, abs(theirs - ours))
    return worst


def stlpy_gradient(name: str) -> dict:
    """stlpy's ScipyGradientSolver (SLSQP, no bounds) from the fixed x0, re-evaluated by stlc."""
    import stlc
    from stlpy.solvers import ScipyGradientSolver

    problem = stlpy_problem(name)
    synth = _config(name)
    x0 = x0_of(synth)
    solver = ScipyGradientSolver(problem.GetSpecification(), problem.GetSystem(), x0, synth.K + 1, verbose=False)
    t0 = time.perf_counter()
    x, u, rho, _ = solver.Solve()
    seconds = time.perf_counter() - t0
    if u is None:
        return {"status": "failed", "seconds": seconds}
    u = u.T[: synth.K]
    lo, hi = np.array(synth.dynamics.u_low), np.array(synth.dynamics.u_high)
    states = synth.dynamics.rollout(torch.as_tensor(x0[None]), torch.as_tensor(u[None]))[0].numpy()
    with torch.no_grad():
        ours = float(stlc.compile(synth.spec, "standard")(torch.as_tensor(states[None, :, : len(synth.spec.signals)])))
    return {"status": "solved", "seconds": seconds, "stlpy_robustness": float(rho), "standard_robustness": ours,
            "controls_in_bounds": bool((u >= lo - 1e-9).all() and (u <= hi + 1e-9).all()),
            "largest_control": float(np.abs(u).max())}


def run(name: str, args) -> dict:
    out: dict = {"benchmark": name}
    linear = name in LINEAR
    drop = not args.direct_state_bounds
    if args.direct_only:
        out["direct_noisy"] = episodes(_config(name, method="direct", semantics="agm", drop_state_bounds=drop),
                                       args.episodes)
        return out
    if linear:
        out["milp_fixed"] = [milp_fixed(name, enc, args.time_limit if enc == "fewer" else args.bigm_time_limit)
                             for enc in args.encodings]
        out["milp_noisy"] = episodes(_config(name, time_limit=args.time_limit), args.episodes)
    else:
        try:
            _config(name, method="milp")
        except StlError as exc:
            out["milp_refused"] = str(exc).splitlines()[0]
    out["direct_fixed"] = episodes(_config(name, method="direct", semantics="agm", fixed=True,
                                           drop_state_bounds=drop), 1)
    out["direct_noisy"] = episodes(_config(name, method="direct", semantics="agm", drop_state_bounds=drop),
                                   args.episodes)
    out["direct_standard_noisy"] = episodes(_config(name, method="direct", semantics="standard",
                                                    drop_state_bounds=drop), args.episodes)
    if args.stlpy:
        try:
            out["stlpy_gradient"] = stlpy_gradient(name)
        except Exception as exc:  # a peer failing is a result, not a crash of the benchmark
            out["stlpy_gradient"] = {"status": f"error: {type(exc).__name__}: {exc}"}
        if args.check:
            out["translation_max_abs_difference"] = check_translation(name)
    return out


def run_unicycle(name: str, args) -> dict:
    return {"benchmark": name, "direct_noisy": episodes(_config(name), args.episodes),
            "direct_noisy_without_seed": episodes(_config(name, milp_guess="off"), args.episodes)}


def unicycle_table(rows: list[dict], args) -> str:
    lines = ["# Our unicycle variants of stlpy's benchmarks: stlc direct with and without its MILP seeds", "",
             f"`python benchmarks/suite.py {' '.join(sys.argv[1:])}` on this machine (2-core CPU); "
             f"{args.episodes} episodes from the scenario's x0 +- 0.1 m; standard robustness of the executed "
             "trajectories. 'seeded': the default `milp_guess = \"auto\"` (for this nonlinear model, MILPs of its "
             "linearisation where a first solve's rescue fails); 'without': `milp_guess = \"off\"`.", "",
             "| benchmark | seeded: success | median robustness | s/episode | without: success | median robustness "
             "| s/episode |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        a, b = r["direct_noisy"], r["direct_noisy_without_seed"]
        lines.append(f"| {r['benchmark']} | {a['success_rate']:.0%} | {_f(a['median_standard_robustness'])} | "
                     f"{_f(a['median_episode_seconds'], '.1f')} | {b['success_rate']:.0%} | "
                     f"{_f(b['median_standard_robustness'])} | {_f(b['median_episode_seconds'], '.1f')} |")
    return "\n".join(lines) + "\n"


def _f(v, fmt=".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def direct_table(rows: list[dict], args) -> str:
    lines = ["# stlpy's planning benchmarks: stlc direct (AGM objective) with stlpy's state bounds", "",
             f"`python benchmarks/suite.py {' '.join(sys.argv[1:])}` on this machine (2-core CPU); "
             f"{args.episodes} episodes from the scenario's x0 +- 0.1 m; standard robustness of the executed "
             "trajectories.", "",
             "| benchmark | success | median robustness | smallest | s/episode | episodes within the state bounds |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        d = r["direct_noisy"]
        lines.append(f"| {r['benchmark']} | {d['success_rate']:.0%} | {_f(d['median_standard_robustness'])} | "
                     f"{_f(d['min_standard_robustness'])} | {_f(d['median_episode_seconds'], '.2f')} | "
                     f"{_f(d['state_bounds_kept'], '.0%')} |")
    return "\n".join(lines) + "\n"


def table(rows: list[dict], args) -> str:
    lines = ["# stlpy's planning benchmarks: stlc milp, stlc direct, stlpy's gradient solver", "",
             f"`python benchmarks/suite.py {' '.join(sys.argv[1:])}` on this machine (2-core CPU). Standard "
             "robustness throughout; 'bound' is the MILP solver's certified upper bound on the best achievable "
             f"robustness. Noisy x0: {args.episodes} episodes from the scenario's x0 +- 0.1 m.", "",
             "## milp from the fixed x0 (the two encodings)", "",
             "| benchmark | encoding | robustness | bound | status | seconds | binaries |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        for m in r.get("milp_fixed", []):
            lines.append(f"| {r['benchmark']} | {m['encoding']} | {_f(m['robustness'])} | {_f(m['bound'])} | "
                         f"{m['status']} | {_f(m['seconds'], '.2f')} | {m['binaries']} |")
    lines += ["", "## success and margin", "",
              "| benchmark | MILP optimum (fixed x0) | milp noisy: success, median rob, s/episode | "
              "direct fixed: rob | direct noisy: success, median rob (/ optimum), s/episode, bounds kept | "
              "direct, standard objective, noisy: same | stlpy SLSQP: rob by stlc, controls in bounds, s |",
              "|---|---|---|---|---|---|---|"]
    for r in rows:
        best = next((m["robustness"] for m in r.get("milp_fixed", []) if m["encoding"] == "fewer"), None)
        mn, df, dn, sp = r.get("milp_noisy"), r["direct_fixed"], r["direct_noisy"], r.get("stlpy_gradient")
        milp_cell = (f"{mn['success_rate']:.0%}, {_f(mn['median_standard_robustness'])}, "
                     f"{_f(mn['median_episode_seconds'], '.2f')}" if mn else r.get("milp_refused", "-"))
        def direct_cell(d: dict) -> str:
            ratio = f" ({d['median_standard_robustness'] / best:.2f})" if best and best > 0 else ""
            return (f"{d['success_rate']:.0%}, {_f(d['median_standard_robustness'])}{ratio}, "
                    f"{_f(d['median_episode_seconds'], '.2f')}, {_f(d['state_bounds_kept'], '.0%')}")

        stlpy_cell = ("-" if not sp else f"{_f(sp.get('standard_robustness'))}, {sp.get('controls_in_bounds', '-')}, "
                      f"{_f(sp.get('seconds'), '.1f')}" if sp.get("status") == "solved" else sp["status"][:60])
        lines.append(f"| {r['benchmark']} | {_f(best)} | {milp_cell} | {_f(df['median_standard_robustness'])} | "
                     f"{direct_cell(dn)} | {direct_cell(r['direct_standard_noisy'])} | {stlpy_cell} |")
    checks = [(r["benchmark"], r["translation_max_abs_difference"]) for r in rows
              if "translation_max_abs_difference" in r]
    if checks:
        lines += ["", "Translation check (300 random trajectories each, largest |stlc - stlpy| robustness): " +
                  ", ".join(f"{n} {v:.1e}" for n, v in checks) + "."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="*", choices=(*ALL, *UNICYCLE), default=None)
    parser.add_argument("--unicycle", action="store_true", help="our unicycle variants: direct with and without "
                                                                 "its MILP seeds")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--time-limit", type=float, default=300.0, help="seconds per MILP solve (fewer)")
    parser.add_argument("--bigm-time-limit", type=float, default=300.0, help="seconds per MILP solve (bigm)")
    parser.add_argument("--encodings", nargs="*", default=["fewer", "bigm"], choices=["fewer", "bigm"])
    parser.add_argument("--no-stlpy", dest="stlpy", action="store_false", help="skip stlpy's solver and the check")
    parser.add_argument("--check", action="store_true", help="compare the translation with stlpy's robustness")
    parser.add_argument("--direct-state-bounds", action="store_true",
                        help="give direct stlpy's state bounds (by default it runs without them, as stlpy's "
                             "gradient solver does)")
    parser.add_argument("--direct-only", action="store_true", help="only direct (AGM) from the noisy x0")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "suite.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", StlWarning)
    if args.stlpy:
        try:
            import stlpy  # noqa: F401
        except ImportError:
            print("stlpy is not installed (pip install stlpy): its solver and the check are skipped")
            args.stlpy = False
    rows = []
    for name in args.only or (UNICYCLE if args.unicycle else ALL):
        t0 = time.perf_counter()
        rows.append(run_unicycle(name, args) if args.unicycle else run(name, args))
        print(f"{name}: {time.perf_counter() - t0:.0f} s", json.dumps(rows[-1]), flush=True)
    text = (unicycle_table(rows, args) if args.unicycle else direct_table(rows, args) if args.direct_only
            else table(rows, args))
    Path(args.out).write_text(text, encoding="utf-8")
    Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1), encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
