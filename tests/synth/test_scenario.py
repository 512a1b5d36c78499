"""Scenario files (errors with file, line and key) and the ``stlc synth`` command."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlc.synth.scenario import StlScenarioError, load_scenario, loads_scenario

ROOT = Path(__file__).resolve().parents[2]
CS1, CS2 = str(ROOT / "specs" / "cs1.stl"), str(ROOT / "specs" / "cs2.stl")


def test_case_study_scenarios_have_the_papers_numbers() -> None:
    cs1 = load_scenario(ROOT / "specs" / "cs1.toml")
    assert (cs1.dynamics, cs1.planner_method, cs1.alpha, cs1.weights, cs1.lam) == ("unicycle", "direct", 0.7, (1.0, 0.03),
                                                                                  0.0)
    assert cs1.method == "rnn" and cs1.solver.refine == "off"  # the pipeline, on the paper's direct solution
    assert cs1.dynamics_options == {"low": [0.0, -0.5], "high": [1.0, 0.5]}
    assert cs1.initial == {"x": (0.5, 2.0), "y": (0.5, 2.0), "theta": (0.0, 1.5707963267948966)}
    assert [(o.center, o.spread, o.radius) for o in cs1.obstacles] == [
        ((3.5, 1.5), (3.0, 0.0), 0.5), ((1.5, 3.5), (0.0, 3.0), 0.5), ((3.5, 8.5), (3.0, 0.0), 0.5),
        ((8.5, 3.5), (0.0, 3.0), 0.5)]
    cs2 = load_scenario(ROOT / "specs" / "cs2.toml")
    assert (cs2.dynamics, cs2.planner_method, cs2.alpha, cs2.lam, cs2.h_p) == ("single-integrator", "mpc", 0.8, 1e-6, 0)
    assert cs2.initial == {"x": (2.3, 2.7), "y": (1.3, 1.7)}
    assert cs2.disturbance == {"x": (-0.05, 0.05), "y": (-0.05, 0.05)}
    assert cs2.barriers == ("safe_disc",) and cs2.dynamics_options == {"low": [-0.6, -0.6], "high": [0.6, 0.6]}


@pytest.mark.parametrize("text, where, message", [
    ("name = 'x'\n[cbf]\nalpha = 1.5\n", "s.toml:3:1", "'cbf.alpha': expected a number in [0, 1], got 1.5"),
    ("name = 'x'\n[cbf]\nalfa = 0.5\n", "s.toml:3:1", "'cbf.alfa': unknown key in [cbf]"),
    ("methd = 'mpc'\n", "s.toml:1:1", "'methd': unknown key"),
    ("method = 3\n", "s.toml:1:1", "'method': expected a string, got 3"),
    ("normalize = 1\n", "s.toml:1:1", "'normalize': expected true or false, got 1"),
    ("[solver]\nrefine = 'lp'\n", "s.toml:2:1", "'solver.refine': expected 'auto' or 'on' or 'off', got 'lp'"),
    ("[initial]\nx = [2, 1]\n", "s.toml:2:1", "'initial.x': expected finite low <= high, got [2.0, 1.0]"),
    ("[solver]\nstarts = 'many'\n", "s.toml:2:1", "'solver.starts': expected an integer, got 'many'"),
    ("[[obstacles]]\ncenter = [1, 2]\nradius = -1\n", "s.toml:3:1", "expected a positive radius, got -1"),
    ("[dynamics\nname = 'x'\n", "s.toml:1:10", "invalid TOML"),
    ("[weather]\nrain = 1\n", "s.toml:1:1", "unknown table [weather]"),
    ("semantics = 'agn'\n", "s.toml:1:1", "'semantics': expected one of standard, agm, agm-unshifted, smooth, got 'agn'"),
    ("[dynamics]\nname = 'unicycle'\nlow = ['a', 0]\n", "s.toml:3:1", "'dynamics.low': expected finite numbers"),
])
def test_scenario_errors_name_file_line_and_key(text: str, where: str, message: str) -> None:
    with pytest.raises(StlScenarioError) as info:
        loads_scenario(text, "s.toml")
    out = str(info.value)
    assert out.startswith(where) and message in out, out


def test_scenario_semantics_and_methods_are_the_registries() -> None:
    from stlc.compile.semantics import SEMANTICS
    from stlc.synth.methods import METHODS

    for name in SEMANTICS:
        assert loads_scenario(f"semantics = '{name}'\n", "s.toml").semantics == name
    for name in METHODS:
        assert loads_scenario(f"method = '{name}'\n", "s.toml").method == name
    with pytest.raises(StlScenarioError, match="expected one of standard, agm, agm-unshifted, smooth"):
        loads_scenario("semantics = 'rtamt'\n", "s.toml")




@settings(max_examples=100)
@given(base=st.sampled_from(["cs1", "cs2"]), seed=st.integers(0, 2**32 - 1), rounds=st.integers(1, 4))
def test_mutated_scenarios_build_or_fail_clearly(base: str, seed: int, rounds: int) -> None:
    """A mutated scenario either builds a synthesizer that draws episodes or is an StlError
    (exit 2): every check happens before any work or output (the fuzzing of issue 14)."""
    import random
    import tempfile

    from stlc.errors import StlError
    from stlc.synth.config import SynthConfig
    from tests.support import SPECS
    from tests.support.mutations import mutate_text

    text = mutate_text((SPECS / f"{base}.toml").read_text(), random.Random(seed), rounds)
    with tempfile.TemporaryDirectory() as work:
        scenario = Path(work) / "fuzzed.toml"
        scenario.write_text(text, encoding="utf-8")
        try:
            synth = SynthConfig.from_files(SPECS / f"{base}.stl", scenario).build()
        except StlError:
            return
        draw = synth.draw(0, seed)
        assert draw is not None


@pytest.mark.parametrize("text, message", [
    ("method = 'rnm'\n", "s.toml:1:1: error: 'method': expected 'rnn' or 'direct' or 'mpc' or 'milp', got 'rnm'"),
    ("name = 'x'\nreference = 'rnn'\n", "s.toml:2:1: error: 'reference': expected 'direct' or 'mpc' or 'milp', got 'rnn'"),
])
def test_method_names_are_checked_against_the_registry(tmp_path, text: str, message: str) -> None:
    """The scenario reader leaves method names to the registry (which may grow after the file is
    read; no import circle): every config and synthesizer checks them, at the key."""
    from stlc.synth.methods import check_methods
    from stlc.synth.config import SynthConfig

    with pytest.raises(StlScenarioError) as info:
        check_methods(loads_scenario(text, "s.toml"))
    assert str(info.value).startswith(message)
    (tmp_path / "s.stl").write_text("signal x, y\nspec s = eventually[0, 3] x >= 1\n")
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(StlScenarioError, match="expected"):
        SynthConfig.from_files(tmp_path / "s.stl")


def test_scenario_and_methods_import_each_other_in_one_direction_only() -> None:
    import ast as pyast

    for module, other in (("scenario", "methods"),):
        tree = pyast.parse((ROOT / "stlc" / "synth" / f"{module}.py").read_text())
        imported = {n.module for n in pyast.walk(tree) if isinstance(n, pyast.ImportFrom) and n.module}
        assert other not in imported and f"stlc.synth.{other}" not in imported
