"""``stlc synth``, ``dataset``, ``train``, ``eval``: outputs, recordings, refusals, exit codes."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

from stlc.cli import EXIT_INPUT, EXIT_OK, EXIT_VIOLATED
from stlc.errors import StlWarning
from stlc.record import read_recording
from tests.support import ROOT, run

CS1, CS2 = str(ROOT / "specs" / "cs1.stl"), str(ROOT / "specs" / "cs2.stl")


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
    # a spec that is not 'always[0, k1] psi' is planned as one window, with a warning line (not refused)
    with warnings.catch_warnings():  # the suite ignores StlWarning; the command shows it
        warnings.simplefilter("default", StlWarning)
        r = run("synth", CS1, "--method", "mpc", "--episodes", "1", "--out", str(tmp_path / "b"))
    assert r.exit_code in (EXIT_OK, 1) and "warning: " in r.output and "'always[0, 0] phi'" in r.output, r.output
    assert r.output.count("is not of the form") == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[cbf]\nbarriers = ['nope']\n")
    r = run("synth", CS2, "--method", "mpc", "--scenario", str(bad), "--dynamics", "single-integrator",
            "--out", str(tmp_path / "c"))
    assert r.exit_code == EXIT_INPUT and "no definition named 'nope'" in r.output
    assert "Traceback" not in r.output


def test_bad_options_exit_2_without_traceback(tmp_path: Path) -> None:
    q = ROOT / "tests" / "data" / "Q_case1.npy"
    r = run("dataset", CS1, "--import-npy", str(q), str(q), "--control-scale", "half,third", "--out", str(tmp_path / "d"))
    assert r.exit_code == EXIT_INPUT and "--control-scale: error: half,third: expected numbers" in r.output
    r = run("synth", CS2, "--method", "mpc", "--device", "toaster", "--out", str(tmp_path / "e"))
    assert r.exit_code == EXIT_INPUT and "not a torch device" in r.output


def test_cli_pipeline_end_to_end_small(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = run("synth", str(CS2), "--trajectories", "6", "--epochs", "3", "--dagger-rounds", "1", "--tests", "4",
            "--workers", "1", "--out", str(out), "--json")
    report = json.loads(r.stdout)
    # exit 0 exactly when every test is safe and satisfying under the controller delivered, the
    # guarded one (the tiny model alone may or may not manage it)
    assert r.exit_code == (EXIT_OK if report["guarded_success_rate"] == 1.0 else EXIT_VIOLATED), r.output
    assert json.loads((out / "report.json").read_text()) == report
    for key in ("rnn_success_rate", "direct_success_rate", "dataset_seconds", "rnn_step_median_seconds",
                "rnn_trajectory_median_seconds", "rnn_mean_robustness_agm_unshifted",
                "dataset_mean_robustness_agm_unshifted", "train_seconds", "guarded_success_rate",
                "guarded_handover_tests", "guarded_trajectory_median_seconds"):
        assert key in report, key
    assert report["tests"] == 4
    # a 3-epoch network may hover at the disc's edge, where case study 2's disturbance (which the CBF
    # does not bound) can push it out: safety is counted, not promised, here
    for controller in ("rnn", "guarded", "direct"):
        unsafe = report[f"{controller}_safety_violations"]
        assert 0 <= unsafe <= 4 and report[f"{controller}_success_rate"] <= 1 - unsafe / 4
    for name in ("dataset/meta.json", "model.pt", "rnn_episodes.mcap", "guarded_episodes.mcap", "report.json",
                 "rnn_episodes.png"):
        assert (out / name).exists(), name
    again = run("synth", str(CS2), "--trajectories", "6", "--out", str(out))
    assert again.exit_code == EXIT_INPUT and "--force" in again.output
    evaluated = run("eval", str(out / "model.pt"), "--tests", "3", "--no-direct", "--no-guard", "--out",
                    str(tmp_path / "ev"), "--json")
    figures = json.loads(evaluated.stdout)
    assert figures["tests"] == 3 and "direct_success_rate" not in figures and "guarded_success_rate" not in figures
    assert not (tmp_path / "ev" / "guarded_episodes.mcap").exists()
    assert evaluated.exit_code == (EXIT_OK if figures["rnn_success_rate"] == 1.0 else EXIT_VIOLATED)
    # counterexample-guided training: one round of falsifying (8 simulations), labelling the 4 least
    # robust runs found, training on; then the kept policy falsified again
    trained = run("train", str(out / "dataset"), "--out", str(tmp_path / "cegis.pt"), "--epochs", "2",
                  "--dagger-rounds", "0", "--falsify", "1", "--falsify-budget", "8", "--falsify-size", "4",
                  "--validation-draws", "4", "--json")
    assert trained.exit_code == EXIT_OK, trained.output
    fit = json.loads(trained.stdout)
    assert [st["stage"] for st in fit["stages"]] == ["imitation", "falsify 1"]
    searched = fit["stages"][1]["falsifier"]
    assert searched["simulations"] == 8 and searched["optimizer"] == "boundary"
    assert 0 <= fit["stages"][1]["labelled"] <= 4 and fit["falsifier_after"]["simulations"] == 8


def test_a_spec_on_inputs_is_synthesized_and_checked_on_its_own_recording(tmp_path: Path) -> None:
    """Predicates on the controls: synth keeps them, and ``stlc check`` of the recording reads the
    applied controls (held at the last state) and finds the robustness the synthesizer reported."""
    (tmp_path / "u.stl").write_text("signal x, y, ux, uy\nspec s = always[0, 6] (ux <= 0.15 and ux >= -0.15) "
                                    "and eventually[3, 6] (x >= 0.7)\n")
    (tmp_path / "u.toml").write_text('method = "milp"\nsemantics = "standard"\n[dynamics]\n'
                                     'name = "single-integrator"\nbound = 0.5\n[initial]\nx = [0, 0.2]\n')
    made = run("synth", str(tmp_path / "u.stl"), "--method", "milp", "--episodes", "2", "--out", str(tmp_path / "o"),
               "--json")
    assert made.exit_code == EXIT_OK, made.output
    checked = run("check", str(tmp_path / "u.stl"), str(tmp_path / "o" / "episodes.mcap"), "--json")
    assert checked.exit_code == EXIT_OK, checked.output
    got = sorted(r["robustness"] for r in json.loads(checked.stdout)["episodes"])
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert got == pytest.approx(sorted(c["robustness"] for c in summary["certificates"]), abs=1e-9)


def test_synth_milp_reports_certificates_and_refuses_a_nonlinear_model(tmp_path: Path) -> None:
    spec = str(ROOT / "specs" / "stlpy" / "reach_avoid.stl")
    r = run("synth", spec, "--method", "milp", "--episodes", "2", "--out", str(tmp_path / "m"), "--json")
    assert r.exit_code == EXIT_OK, r.output
    report = json.loads(r.stdout)
    assert report["method"] == "milp" and report["success_rate"] == 1.0
    for cert in report["certificates"]:
        assert cert["status"] == "optimal" and cert["solver"] == "HIGHS"
        assert cert["bound"] >= cert["robustness"] - 1e-9 and cert["gap"] <= 1e-4
    table = run("synth", spec, "--method", "milp", "--episodes", "1", "--out", str(tmp_path / "t"))
    assert table.exit_code == EXIT_OK and "MILP solves proved optimal" in table.stdout
    refused = run("synth", CS1, "--method", "milp", "--out", str(tmp_path / "u"))
    assert refused.exit_code == EXIT_INPUT and "needs linear dynamics" in refused.output
    assert "cs1.toml" in refused.output and "Traceback" not in refused.output


def test_synth_runs_the_scenarios_method_and_shows_each_warning_once(tmp_path: Path) -> None:
    """Issue 37: without --method the scenario's method runs (the pipeline only where it says "rnn"
    or nothing); warnings are one 'warning:' line each, with advice a scenario can follow; the
    summary is written with the recording's mode."""
    import os
    import subprocess
    import sys

    spec = ROOT / "specs" / "problems" / "di_reach.stl"
    scenario = tmp_path / "milp.toml"
    scenario.write_text('method = "milp"\n' + spec.with_suffix(".toml").read_text())
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "stlc", "synth", str(spec), "--scenario", str(scenario), "--episodes",
                        "1", "--out", str(out), "--json"], capture_output=True, text=True,
                       env={**os.environ, "STLC_CACHE": "0"})
    assert r.returncode == EXIT_OK, r.stderr[-800:]
    assert json.loads(r.stdout)["method"] == "milp"
    lines = r.stderr.splitlines()
    warned = [line for line in lines if line.startswith("warning: ")]
    assert warned and len(warned) == len(set(warned)) and "StlWarning" not in r.stderr
    assert all(line.startswith("warning: ") for line in lines if "ranges over" in line)
    assert any("normalize = true in a synthesis scenario" in line for line in warned)
    mode = lambda p: p.stat().st_mode & 0o777  # noqa: E731
    assert mode(out / "summary.json") == mode(out / "episodes.mcap")
