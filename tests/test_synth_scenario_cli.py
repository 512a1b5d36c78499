"""Scenario files (errors with file, line and key) and the ``stlc synth`` command."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from stlc.cli import EXIT_INPUT, EXIT_OK, main
from stlc.record import read_recording
from stlc.synth.scenario import StlScenarioError, load_scenario, loads_scenario

ROOT = Path(__file__).resolve().parents[1]
CS1, CS2 = str(ROOT / "specs" / "cs1.stl"), str(ROOT / "specs" / "cs2.stl")


def run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_case_study_scenarios_have_the_papers_numbers() -> None:
    cs1 = load_scenario(ROOT / "specs" / "cs1.toml")
    assert (cs1.dynamics, cs1.method, cs1.alpha, cs1.weights, cs1.lam) == ("unicycle", "direct", 0.7, (1.0, 0.03), 0.0)
    assert cs1.dynamics_options == {"low": [0.0, -0.5], "high": [1.0, 0.5]}
    assert cs1.initial == {"x": (0.5, 2.0), "y": (0.5, 2.0), "theta": (0.0, 1.5707963267948966)}
    assert [(o.center, o.spread, o.radius) for o in cs1.obstacles] == [
        ((3.5, 1.5), (3.0, 0.0), 0.5), ((1.5, 3.5), (0.0, 3.0), 0.5), ((3.5, 8.5), (3.0, 0.0), 0.5),
        ((8.5, 3.5), (0.0, 3.0), 0.5)]
    cs2 = load_scenario(ROOT / "specs" / "cs2.toml")
    assert (cs2.dynamics, cs2.method, cs2.alpha, cs2.lam, cs2.h_p) == ("single-integrator", "mpc", 0.8, 1e-6, 0)
    assert cs2.initial == {"x": (2.3, 2.7), "y": (1.3, 1.7)}
    assert cs2.disturbance == {"x": (-0.05, 0.05), "y": (-0.05, 0.05)}
    assert cs2.barriers == ("safe_disc",) and cs2.dynamics_options == {"low": [-0.6, -0.6], "high": [0.6, 0.6]}


@pytest.mark.parametrize("text, where, message", [
    ("name = 'x'\n[cbf]\nalpha = 1.5\n", "s.toml:3:1", "'cbf.alpha': expected a number in [0, 1], got 1.5"),
    ("name = 'x'\n[cbf]\nalfa = 0.5\n", "s.toml:3:1", "'cbf.alfa': unknown key in [cbf]"),
    ("methd = 'mpc'\n", "s.toml:1:1", "'methd': unknown key"),
    ("method = 'rnn'\n", "s.toml:1:1", "'method': expected 'direct' or 'mpc', got 'rnn'"),
    ("[initial]\nx = [2, 1]\n", "s.toml:2:1", "'initial.x': expected finite low <= high, got [2.0, 1.0]"),
    ("[solver]\nstarts = 'many'\n", "s.toml:2:1", "'solver.starts': expected an integer, got 'many'"),
    ("[[obstacles]]\ncenter = [1, 2]\nradius = -1\n", "s.toml:3:1", "expected a positive radius, got -1"),
    ("[dynamics\nname = 'x'\n", "s.toml:1:10", "invalid TOML"),
    ("[weather]\nrain = 1\n", "s.toml:1:1", "unknown table [weather]"),
    ("semantics = 'agn'\n", "s.toml:1:1", "'semantics': expected one of agm, agm-unshifted"),
    ("[dynamics]\nname = 'unicycle'\nlow = ['a', 0]\n", "s.toml:3:1", "'dynamics.low': expected finite numbers"),
])
def test_scenario_errors_name_file_line_and_key(text: str, where: str, message: str) -> None:
    with pytest.raises(StlScenarioError) as info:
        loads_scenario(text, "s.toml")
    out = str(info.value)
    assert out.startswith(where) and message in out, out


def test_synth_writes_recording_and_summary_and_refuses_to_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = run("synth", CS2, "--method", "mpc", "--episodes", "3", "--seed", "5", "--out", str(out), "--json")
    assert r.exit_code == EXIT_OK, r.output
    report = json.loads(r.stdout)
    for key in ("success_rate", "mean_robustness_successful", "safety_violations", "median_reference_solve_seconds",
                "median_cbf_solve_seconds", "median_episode_seconds", "recording", "summary"):
        assert key in report
    assert report["success_rate"] == 1.0 and report["method"] == "mpc" and report["dynamics"] == "single-integrator"
    assert json.loads((out / "summary.json").read_text()) == report
    rec = read_recording(out / "episodes.mcap")
    summaries = [m for _, m in rec.decoded("/stlc/episode")]
    assert len(summaries) == 3 and all(m["success"] for m in summaries)
    assert len(rec.decoded("/stlc/control")) == 3 * 10 and len(rec.decoded("/stlc/state")) == 3 * 11
    assert "spec.stl" in rec.attachments and "scenario.json" in rec.attachments
    # the recording checks with stlc check, episode by episode
    checked = run("check", CS2, str(out / "episodes.mcap"), "--semantics", "agm", "--json")
    assert checked.exit_code == EXIT_OK
    values = [e["robustness"] for e in json.loads(checked.stdout)["episodes"]]
    assert values == pytest.approx([m["robustness"]["agm"] for m in summaries])
    again = run("synth", CS2, "--method", "mpc", "--episodes", "1", "--out", str(out))
    assert again.exit_code == EXIT_INPUT and "pass --force" in again.output
    forced = run("synth", CS2, "--method", "mpc", "--episodes", "1", "--out", str(out), "--force")
    assert forced.exit_code == EXIT_OK and "success rate" in forced.stdout


def test_synth_input_errors_exit_2(tmp_path: Path) -> None:
    r = run("synth", CS1, "--dynamics", "bicycle", "--out", str(tmp_path / "a"))
    assert r.exit_code == EXIT_INPUT and "unknown dynamics 'bicycle'" in r.output
    assert not (tmp_path / "a").exists()  # nothing is written for a bad input
    r = run("synth", CS1, "--method", "direct", "--dynamics", "bicycle", "--out", str(tmp_path / "a2"))
    assert r.exit_code == EXIT_INPUT and "unknown dynamics 'bicycle'" in r.output
    r = run("synth", CS1, "--method", "mpc", "--out", str(tmp_path / "b"))
    assert r.exit_code == EXIT_INPUT and "MPC needs a spec of the form" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[cbf]\nbarriers = ['nope']\n")
    r = run("synth", CS2, "--method", "mpc", "--scenario", str(bad), "--dynamics", "single-integrator",
            "--out", str(tmp_path / "c"))
    assert r.exit_code == EXIT_INPUT and "no definition named 'nope'" in r.output
    assert "Traceback" not in r.output


def test_scenario_semantics_are_the_compilers() -> None:
    from stlc.compile.semantics import SEMANTICS
    from stlc.synth.scenario import SEMANTIC_NAMES

    assert set(SEMANTIC_NAMES) == set(SEMANTICS)


def test_bad_options_exit_2_without_traceback(tmp_path: Path) -> None:
    q = ROOT / "tests" / "data" / "Q_case1.npy"
    r = run("dataset", CS1, "--import-npy", str(q), str(q), "--control-scale", "half,third", "--out", str(tmp_path / "d"))
    assert r.exit_code == EXIT_INPUT and "--control-scale half,third: expected numbers" in r.output
    r = run("synth", CS2, "--method", "mpc", "--device", "toaster", "--out", str(tmp_path / "e"))
    assert r.exit_code == EXIT_INPUT and "not a torch device" in r.output
