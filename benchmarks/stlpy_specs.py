"""Write stlpy's six planning benchmarks (and its nonlinear reach-avoid) as stlc specs and scenarios,
and our unicycle variants of three of them.

Our own translation, from stlpy 0.3.0's ``stlpy/benchmarks`` and ``examples`` (geometry, horizons,
initial states, control and state bounds): ``specs/stlpy/NAME.stl`` and ``NAME.toml``. The random
geometry of 'random multi-target' (seed 0) and 'stepping stones' (seed 1) is drawn with numpy's
legacy generator in stlpy's order, so the numbers are the same as stlpy's. ``benchmarks/suite.py
--check`` compares the translation with stlpy's own robustness on random trajectories.

The variants ``unicycle_NAME`` (ours, not stlpy's) keep a benchmark's geometry, horizon and x0 and
replace its double integrator with a unicycle (dt = 1, v in [0, 2] per step, omega in [-1.5, 1.5]
rad per step, heading 0 at the start): the same long ``always`` constraints on a nonlinear model,
where the exact MILP does not apply.

    python benchmarks/stlpy_specs.py            # (re)write specs/stlpy/
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "specs" / "stlpy"

Box = tuple[float, float, float, float]  # x_min, x_max, y_min, y_max


@dataclass(frozen=True)
class Benchmark:
    name: str
    title: str
    T: int
    x0: tuple[float, ...]
    formula: str  # the spec's formula, regions by name
    regions: tuple[tuple[str, Box, str], ...]  # drawn in recordings: name, box, goal|obstacle
    state_bounds: dict[str, tuple[float, float]]
    workspace: Box
    dynamics: str = "double-integrator-euler"
    controls: tuple[tuple[float, float], ...] = ((-0.5, 0.5), (-0.5, 0.5))


def _num(v: float) -> str:
    return repr(float(v)) if not float(v).is_integer() else str(int(v))


def _box(b: Box) -> str:
    return ", ".join(_num(v) for v in b)


DI_BOUNDS = {"x": (0.0, 10.0), "y": (0.0, 10.0), "vx": (-1.0, 1.0), "vy": (-1.0, 1.0)}
BOX_DEFS = ("def inside(a, b, c, d) = x >= a and x <= b and y >= c and y <= d",
            "def outside(a, b, c, d) = x <= a or x >= b or y <= c or y >= d")


def _random_boxes(seed: int, count: int, size: float, groups: int = 0, per_group: int = 0):
    """stlpy's draws: ``np.random.seed(seed)``, then x, y ~ U(0, 9) per box, obstacles first."""
    rng = np.random.RandomState(seed)
    first = [(x, x + size, y, y + size) for x, y in ((rng.uniform(0, 9), rng.uniform(0, 9)) for _ in range(count))]
    grouped = [[(x, x + 1, y, y + 1) for x, y in ((rng.uniform(0, 9), rng.uniform(0, 9)) for _ in range(per_group))]
               for _ in range(groups)]
    return first, grouped


def benchmarks() -> list[Benchmark]:
    out = []
    out.append(Benchmark(
        "reach_avoid", "reach-avoid", 10, (1.0, 2.0, 0.0, 0.0),
        "always[0, T] outside(O) and eventually[0, T] inside(G)",
        (("G", (7, 8, 8, 9), "goal"), ("O", (3, 5, 4, 6), "obstacle")), DI_BOUNDS, (0, 10, 0, 10)))
    out.append(Benchmark(
        "either_or", "either-or", 20, (2.0, 2.0, 0.0, 0.0),
        "eventually[0, T - 5] (always[0, 5] inside(T1) or always[0, 5] inside(T2)) and always[0, T] outside(O) "
        "and eventually[0, T] inside(G)",
        (("G", (7, 8, 8, 9), "goal"), ("T1", (1, 2, 6, 7), "goal"), ("T2", (7, 8, 4.5, 5.5), "goal"),
             ("O", (3, 5, 4, 6), "obstacle")), DI_BOUNDS, (0, 10, 0, 10)))
    passage_obs = [(2, 5, 4, 6), (5.5, 9, 3.8, 5.7), (4.6, 8, 0.5, 3.5), (2.2, 4.4, 6.4, 11)]
    passage_goals = [(7, 8, 8, 9), (9.5, 10.5, 1.5, 2.5)]
    out.append(Benchmark(
        "narrow_passage", "narrow passage", 25, (3.0, 3.6, 0.0, 0.0),
        "eventually[0, T] (inside(G1) or inside(G2)) and always[0, T] (" +
        " and ".join(f"outside(O{i + 1})" for i in range(4)) + ")",
        tuple([(f"G{i + 1}", g, "goal") for i, g in enumerate(passage_goals)] +
                  [(f"O{i + 1}", o, "obstacle") for i, o in enumerate(passage_obs)]), DI_BOUNDS, (0, 12, 0, 12)))
    obstacles, groups = _random_boxes(0, 1, 2.0, groups=5, per_group=2)
    regions = [("O1", obstacles[0], "obstacle")]
    for g, group in enumerate(groups):
        regions += [(f"T{g + 1}{chr(97 + j)}", box, "goal") for j, box in enumerate(group)]
    out.append(Benchmark(
        "random_multitarget", "random multi-target", 25, (5.0, 2.0, 0.0, 0.0),
        "always[0, T] outside(O1) and " + " and ".join(
            f"eventually[0, T] (inside(T{g + 1}a) or inside(T{g + 1}b))" for g in range(5)),
        tuple(regions), DI_BOUNDS, (0, 10, 0, 10)))
    door = {"G": (14.1, 14.9, 4.1, 5.9), "O1": (8, 15.01, -0.01, 4), "O2": (8, 15.01, 6, 10.01),
            "O3": (3.5, 5, -0.01, 2.5), "O4": (-0.01, 2.5, 4, 6), "O5": (3.5, 5, 7.5, 10.01),
            "D1": (12.8, 14, 3.99, 6.01), "D2": (11.5, 12.7, 3.99, 6.01), "K1": (1, 2, 1, 2), "K2": (1, 2, 8, 9)}
    out.append(Benchmark(
        "door_puzzle", "door puzzle (2 doors)", 25, (6.0, 1.0, 0.0, 0.0),
        "always[0, T] (" + " and ".join(f"outside(O{i})" for i in range(1, 6)) + ") and "
        "(outside(D1) until[0, T] inside(K1)) and (outside(D2) until[0, T] inside(K2)) and eventually[0, T] inside(G)",
        tuple((k, v, "obstacle" if k[0] in "OD" else "goal") for k, v in door.items()),
        {"x": (0.0, 15.0), "y": (0.0, 10.0), "vx": (-2.0, 2.0), "vy": (-2.0, 2.0)}, (0, 15, 0, 10)))
    stones, _ = _random_boxes(1, 15, 1.0)
    out.append(Benchmark(
        "stepping_stones", "stepping stones", 15, (2.0, 1.3, 0.0, 0.0),
        "always[0, T] (" + " or ".join(f"inside(S{i + 1})" for i in range(15)) + ") and eventually[0, T] inside(S15)",
        tuple((f"S{i + 1}", s, "goal") for i, s in enumerate(stones)), DI_BOUNDS, (0, 10, 0, 10)))
    return out


def write_linear(b: Benchmark, out: Path) -> None:
    formula = b.formula
    for name, box, _ in sorted(b.regions, key=lambda r: -len(r[0])):  # T1a before T1
        formula = formula.replace(f"inside({name})", f"inside({_box(box)})").replace(
            f"outside({name})", f"outside({_box(box)})")
    lines = [f"# stlpy's '{b.title}' benchmark (stlpy 0.3.0), translated by benchmarks/stlpy_specs.py.",
             "# A 2-D double integrator (x, y, vx, vy); predicates as stlpy's: a . y - b >= 0.",
             "# Regions (x_min, x_max, y_min, y_max):",
             *(f"#   {name}: {_box(box)} ({kind})" for name, box, kind in b.regions), "",
             "signal x, y, vx, vy", "", f"const T = {b.T}", "", *BOX_DEFS, "", f"spec {b.name} = {formula}", ""]
    (out / f"{b.name}.stl").write_text("\n".join(lines), encoding="utf-8")
    x0 = dict(zip(("x", "y", "vx", "vy"), b.x0))
    toml = [f"# stlpy's '{b.title}': exact MILP plans from x0 = ({', '.join(_num(v) for v in b.x0)}) +- 0.1 m.",
            f'name = "{b.name}"', f'spec = "{b.name}"', 'method = "milp"', 'semantics = "standard"', "",
            "[dynamics]", f'name = "{b.dynamics}"   # p\' = p + v, v\' = v + a (stlpy\'s DoubleIntegrator)',
            f"low = [{', '.join(_num(c[0]) for c in b.controls)}]",
            f"high = [{', '.join(_num(c[1]) for c in b.controls)}]", "",
            "[initial]", *(f"{k} = [{_num(v - 0.1)}, {_num(v + 0.1)}]" for k, v in x0.items() if k in ("x", "y")),
            "", "[bounds]   # stlpy's state bounds, hard constraints while planning",
            *(f"{k} = [{_num(lo)}, {_num(hi)}]" for k, (lo, hi) in b.state_bounds.items()), "",
            "[milp]", "time_limit = 300", "", "[scene]", f"workspace = [{_box(b.workspace)}]", "regions = ["]
    toml += [f'  {{ name = "{n}", box = [{_box(box)}], kind = "{kind}" }},' for n, box, kind in b.regions]
    toml.append("]")
    (out / f"{b.name}.toml").write_text("\n".join(toml) + "\n", encoding="utf-8")


NONLINEAR = """# stlpy's nonlinear reach-avoid benchmark (stlpy 0.3.0): a unicycle with dt = 0.1 reaches the
# goal disc (centre (7.5, 8.5), radius 0.75) and avoids the obstacle disc (centre (3.5, 5),
# radius 1.5) over 15 steps. Predicates as stlpy's: r^2 - |p - c|^2.

signal x, y, theta

const T = 15

def in_disc(cx, cy, r) = r^2 - (x - cx)^2 - (y - cy)^2 >= 0

spec nonlinear_reach_avoid = always[0, T] !in_disc(3.5, 5, 1.5) and eventually[0, T] in_disc(7.5, 8.5, 0.75)
"""

NONLINEAR_TOML = """# stlpy's nonlinear reach-avoid: a unicycle (dt = 0.1, v in [0, 10], omega in [-5, 5]) from
# (1, 2, 0) +- 0.1 m; nonlinear predicates and dynamics: method direct.
name = "nonlinear_reach_avoid"
spec = "nonlinear_reach_avoid"
method = "direct"
semantics = "agm"

[dynamics]
name = "unicycle"
dt = 0.1
low = [0, -5]
high = [10, 5]

[initial]
x = [0.9, 1.1]
y = [1.9, 2.1]

[scene]
workspace = [0, 10, 0, 10]
"""


#: stlpy's benchmarks that get a unicycle variant (ours), with their scenarios' solver settings
UNICYCLE_VARIANTS = {"either_or": "", "narrow_passage": "",
                     "door_puzzle": "[solver]\nmilp_guess_seconds = 120   # the linearised MILPs need ~60-90 s here\n"}


def write_unicycle(b: Benchmark, out: Path) -> None:
    """Our variant of ``b``: its spec over ``x, y, theta`` and a unicycle scenario for method direct."""
    text = (out / f"{b.name}.stl").read_text(encoding="utf-8")
    body = text.split("\n\nsignal x, y, vx, vy\n", 1)[1]
    (out / f"unicycle_{b.name}.stl").write_text(
        f"# Our unicycle variant of stlpy's '{b.title}' benchmark (benchmarks/stlpy_specs.py): its geometry,\n"
        "# horizon and x0 with a unicycle (x, y, theta) instead of the double integrator.\n\n"
        f"signal x, y, theta\n{body}", encoding="utf-8")
    x0 = dict(zip(("x", "y"), b.x0))
    lines = [f"# Our unicycle variant of stlpy's '{b.title}': method direct (the model is not linear).",
             f'name = "unicycle_{b.name}"', f'spec = "{b.name}"', 'method = "direct"', 'semantics = "agm"', "",
             "[dynamics]", 'name = "unicycle"', "low = [0, -1.5]", "high = [2, 1.5]", "",
             "[initial]", *(f"{k} = [{_num(v - 0.1)}, {_num(v + 0.1)}]" for k, v in x0.items()), "",
             "[bounds]   # the workspace", *(f"{k} = [{_num(lo)}, {_num(hi)}]" for k, (lo, hi) in b.state_bounds.items()
                                            if k in ("x", "y")), ""]
    if UNICYCLE_VARIANTS[b.name]:
        lines.append(UNICYCLE_VARIANTS[b.name])
    (out / f"unicycle_{b.name}.toml").write_text("\n".join(lines).rstrip("\n") + "\n", encoding="utf-8")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for b in benchmarks():
        write_linear(b, out)
        if b.name in UNICYCLE_VARIANTS:
            write_unicycle(b, out)
    (out / "nonlinear_reach_avoid.stl").write_text(NONLINEAR, encoding="utf-8")
    (out / "nonlinear_reach_avoid.toml").write_text(NONLINEAR_TOML, encoding="utf-8")
    print(f"wrote {len(benchmarks()) + 1 + len(UNICYCLE_VARIANTS)} specs and scenarios to {out}")


if __name__ == "__main__":
    main()
