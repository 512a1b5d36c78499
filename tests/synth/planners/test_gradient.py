"""Method direct at its defaults (issue 37): the margin stage, the fast path, plans kept while an
episode follows them, declared signal ranges as bounds, normalisation and the time limit."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

import stlc
from stlc.errors import StlSynthError, StlWarning
from stlc.synth.config import BUILT_IN_DYNAMICS, SynthConfig
from stlc.synth.dynamics import DYNAMICS
from stlc.synth.planners.gradient import GradientPlanner
from stlc.synth.episodes.runner import Synthesizer

ROOT = Path(__file__).resolve().parents[3]
DI = ROOT / "specs" / "problems" / "di_reach.stl"


def _synth(spec_file: Path, method: str | None = None, **solver) -> Synthesizer:
    cfg = SynthConfig.from_files(spec_file)
    scenario = cfg.scenario()
    if solver:
        scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, **solver))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StlWarning)
        return Synthesizer(cfg.document(), scenario, method=method)


def test_direct_at_its_defaults_keeps_half_the_exact_margin() -> None:
    """The issue's double-integrator problem: the default plans pass 2 mm from an edge without the
    margin stage; with it, at least half the MILP's margin on the same episodes."""
    direct, exact = _synth(DI, "direct"), _synth(DI, "milp")
    assert direct.planner.refine == "lp"
    results, summary = direct.run(2, seed=0, batch=2)
    optimum, _ = exact.run(2, seed=0, batch=2)
    assert summary.success_rate == 1.0 and direct.planner.refined >= 2
    ours = np.median([r.robustness["standard"] for r in results])
    best = np.median([r.robustness["standard"] for r in optimum])
    assert ours >= 0.5 * best > 0
    before, _ = _synth(DI, "direct", refine="off").run(2, seed=0, batch=2)
    assert ours > 5 * np.median([r.robustness["standard"] for r in before])  # what the stage adds


def _count(monkeypatch, name: str) -> list[int]:
    """Rows passed to ``GradientPlanner.<name>`` (its first argument after self is the histories)."""
    rows: list[int] = []
    original = getattr(GradientPlanner, name)

    def counted(self, history, *args, **kwargs):
        rows.append(int(history.shape[0]))
        return original(self, history, *args, **kwargs)

    monkeypatch.setattr(GradientPlanner, name, counted)
    return rows


def test_an_episode_that_follows_its_plan_is_not_replanned(monkeypatch) -> None:
    solves = _count(monkeypatch, "solve")
    _, summary = _synth(DI, "direct").run(2, seed=1, batch=2)
    assert summary.success_rate == 1.0 and solves == [2]  # one solve at step 0, then the plans as they are
    solves.clear()
    synth = _synth(DI, "direct", refine="off")
    synth.run(2, seed=1, batch=2)
    assert solves == [2] * synth.K  # the paper's: re-planned at every step


def test_the_milp_seed_runs_only_where_the_cheap_solve_fails(monkeypatch) -> None:
    seeds = _count(monkeypatch, "exact_guess")
    _, summary = _synth(DI, "direct").run(3, seed=0, batch=3)
    assert summary.success_rate == 1.0 and seeds == []  # the gradient solve alone succeeds here
    # stlpy's reach-avoid with its state bounds: the cheap solve leaves episodes unsatisfied
    reach = ROOT / "specs" / "stlpy" / "reach_avoid.stl"
    cfg = SynthConfig.from_files(reach)
    sc = dataclasses.replace(cfg.scenario(), semantics="agm", method=None)
    results, summary = Synthesizer(cfg.document(), sc, method="direct").run(3, seed=0, batch=3)
    assert summary.success_rate == 1.0 and seeds and sum(seeds) <= 3
    assert min(r.robustness["standard"] for r in results) > 0.25  # the margin stage from the seed (optimum 0.5)
    seeds.clear()
    Synthesizer(cfg.document(), dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, refine="off")),
                method="direct").run(1, seed=0)
    assert seeds == [1]  # without the stage: the seed first, as before


def _write(tmp_path: Path, spec: str, scenario: str) -> Path:
    (tmp_path / "p.stl").write_text(spec)
    (tmp_path / "p.toml").write_text(scenario)
    return tmp_path / "p.stl"


DI_TOML = '[dynamics]\nname = "double-integrator"\n[initial]\nx = [1, 1.2]\ny = [1, 1.2]\n'


def test_declared_signal_ranges_are_bounds_while_planning(tmp_path: Path) -> None:
    spec = "signal x, y in [0, 10]\nsignal vx in [-0.5, 0.5]\nsignal vy, ax in [-0.7, 2]\nspec s = eventually[0, 9] (x >= 8)\n"
    path = _write(tmp_path, spec, DI_TOML + "[bounds]\ny = [-1, 4]\n")
    for method in ("direct", "milp"):
        synth = SynthConfig.from_files(path, method=method).build()
        b = synth.scenario.bounds
        assert b["x"] == (0, 10) and b["vx"] == (-0.5, 0.5) and b["y"] == (-1, 4)  # [bounds] overrides
        assert synth.dynamics.u_low[0] == -0.7 and synth.dynamics.u_high[0] == 1.0  # ax narrowed by its range
    direct = SynthConfig.from_files(path, method="direct").build()
    assert direct.planner.problem.state_bounds is not None
    results, _ = direct.run(2, seed=0)
    for r in results:  # the range holds on the planned and executed states
        assert np.abs(r.states[:, 2]).max() <= 0.5 + 1e-9 and r.states[:, 0].min() >= -1e-9
    mpc = SynthConfig.from_files(_write(tmp_path, spec.replace("eventually[0, 9]", "always[0, 3] eventually[0, 3]"),
                                        DI_TOML), method="mpc").build()
    assert "x" not in mpc.scenario.bounds and mpc.scenario.bounds["ax"] == (-0.7, 2)  # MPC takes no state bounds
    declined = SynthConfig.from_files(_write(tmp_path, spec, DI_TOML + "[bounds]\nx = [-inf, inf]\n"),
                                      method="direct").build()
    assert "x" not in declined.scenario.bounds and declined.scenario.bounds["vx"] == (-0.5, 0.5)  # declined
    cs1 = SynthConfig.from_files(ROOT / "specs" / "cs1.stl").build()
    assert cs1.scenario.bounds == {} and cs1.planner.problem.state_bounds is None  # the paper's problem
    bad = _write(tmp_path, "signal x, y, vx, vy\nsignal ax in [3, 4]\nspec s = eventually[0, 4] (x >= 1)\n", DI_TOML)
    with pytest.raises(StlSynthError, match=r"p.stl:2:1: error: signal 'ax' is declared in \[3, 4\], which leaves no"):
        SynthConfig.from_files(bad, method="direct").build()


def test_normalize_in_the_scenario_scales_the_objective_not_the_margin(tmp_path: Path) -> None:
    spec = DI.read_text()
    unscalable = _write(tmp_path, spec, "normalize = true\n" + DI.with_suffix(".toml").read_text())
    with pytest.raises(stlc.StlError, match=r"p.stl:10:14: error: cannot normalise predicate 'ax <= 1': signal "
                                            "'ax' has no declared range"):
        SynthConfig.from_files(unscalable, method="direct").build()
    spec = spec.replace("signal ax, ay\n", "signal ax, ay in [-1, 1]\n")
    plain = SynthConfig.from_files(_write(tmp_path, spec, DI.with_suffix(".toml").read_text()), method="direct")
    with pytest.warns(StlWarning, match="normalize = true in a synthesis scenario"):
        plain.build()
    scaled = _write(tmp_path, spec, "normalize = true\n" + DI.with_suffix(".toml").read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("error", StlWarning)  # no range warning: the predicates are in [-1, 1]
        synth = SynthConfig.from_files(scaled, method="direct").build()
    assert synth.planner.problem.robustness.predicate_scale  # the objective's predicates are divided
    assert not synth.final["standard"].predicate_scale  # the reported margin stays in metres
    assert synth.final["agm"].predicate_scale
    results, summary = synth.run(2, seed=0)
    assert summary.success_rate == 1.0 and min(r.robustness["standard"] for r in results) > 0.1


def test_the_time_limit_reaches_the_scenario_of_every_config(tmp_path: Path) -> None:
    with_solver = SynthConfig.from_files(ROOT / "specs" / "cs1.stl").with_time_limit(2.5)
    assert with_solver.scenario().solver.time_limit == 2.5 and with_solver.scenario().solver.starts == 16
    assert with_solver.with_time_limit(1).scenario().solver.time_limit == 1.0  # replaced, not added twice
    path = _write(tmp_path, "signal x, y\nspec s = eventually[0, 3] x >= 1\n", 'name = "q"\n')
    assert SynthConfig.from_files(path).with_time_limit(4).scenario().solver.time_limit == 4.0
    bare = SynthConfig.from_files(path)
    bare = dataclasses.replace(bare, scenario_text=None, scenario_path=None).with_time_limit(3)
    assert bare.scenario().solver.time_limit == 3.0 and bare.scenario().name == "p"


def test_the_built_in_dynamics_named_without_torch_are_the_registry() -> None:
    assert set(BUILT_IN_DYNAMICS) == {*DYNAMICS, "linear"}


def test_the_margin_stage_ascends_where_predicates_are_not_affine(tmp_path: Path) -> None:
    """A disc goal (not affine): the stage is gradient ascent on the standard robustness, and the
    margin grows over the AGM plan's without losing the visit."""
    spec = ("signal x, y in [0, 4]\nspec s = eventually[0, 8] ((x - 3)^2 + (y - 3)^2 <= 0.64) and "
            "always[0, 8] ((x - 1.6)^2 + (y - 1.4)^2 >= 0.25)\n")
    scenario = '[dynamics]\nname = "single-integrator"\n[initial]\nx = [0.4, 0.6]\ny = [0.4, 0.6]\n'
    path = _write(tmp_path, spec, scenario)
    on = SynthConfig.from_files(path, method="direct").build()
    off = SynthConfig.from_files(_write(tmp_path, spec, scenario + '[solver]\nrefine = "off"\n'), method="direct").build()
    assert on.planner.refine == "ascent" and off.planner.refine is None
    got, summary = on.run(3, seed=0)
    before, _ = off.run(3, seed=0)
    assert summary.success_rate == 1.0 and on.planner.refined >= 3
    for a, b in zip(got, before):
        assert a.robustness["standard"] > b.robustness["standard"] + 0.02


def test_the_time_limit_cuts_the_ascents_and_the_seeds_and_says_so() -> None:
    """A budget far below what the problem needs: every stage stops with what it has, each cut is
    counted, and the run still ends (the plans may then fail: the user's budget)."""
    synth = _synth(DI, "direct", time_limit=0.002)
    assert synth.planner._seed_seconds() == 0.002
    _, summary = synth.run(1, seed=0)
    assert summary.time_limited_solves >= 2
