"""``stlc falsify``: files, exit codes, JSON, and the errors it gives instead of tracebacks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from stlc.synth import SynthConfig
from stlc.synth.learning.rnn import save_policy
from tests.support import run
from tests.synth.falsification.conftest import POLICY_PY, REACH_STL, REACH_TOML, small_policy


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "reach.stl").write_text(REACH_STL)
    (tmp_path / "reach.toml").write_text(REACH_TOML)
    (tmp_path / "reach_policy.py").write_text(POLICY_PY)
    return {"spec": str(tmp_path / "reach.stl"), "policy": f"{tmp_path / 'reach_policy.py'}:policy",
            "out": str(tmp_path / "out"), "dir": str(tmp_path)}


def test_a_python_policy_is_falsified_recorded_and_checked(files) -> None:
    got = run("falsify", files["spec"], "--controller", files["policy"], "--budget", "40", "--out", files["out"],
              "--json")
    assert got.exit_code == 1, got.output
    report = json.loads(got.output)
    assert report["falsified"] and report["simulations"] == 40 and report["first_violation"] <= 40
    assert report["worst"][0]["violated"] and report["worst"][0]["draw"]["x0"] < 0.45
    assert report["explanation"]["predicate"] == "x >= 1"
    assert json.loads(Path(files["out"], "falsify.json").read_text())["violations"] == report["violations"]
    checked = run("check", files["spec"], str(Path(files["out"], "falsified.mcap")), "--json")
    assert checked.exit_code == 1 and checked.output.count('"violated"') >= 1
    again = run("falsify", files["spec"], "--controller", files["policy"], "--budget", "4", "--out", files["out"])
    assert again.exit_code == 2 and "--force" in again.output


def test_a_model_plain_and_guarded_and_the_direct_solution(files) -> None:
    config = SynthConfig.from_files(files["spec"])
    synth = config.build()
    model = Path(files["dir"], "model.pt")
    save_policy(small_policy(synth), model, {**config.to_json(), "state_names": list(synth.dynamics.state_names),
                                             "control_names": list(synth.dynamics.control_names)})
    plain = run("falsify", "--controller", str(model), "--optimizer", "gradient", "--batch", "8", "--budget", "16",
                "--out", files["out"] + "1", "--json")
    assert plain.exit_code in (0, 1), plain.output
    assert json.loads(plain.output)["controller"].endswith("(RNN+CBF)")
    guarded = run("falsify", files["spec"], "--controller", str(model), "--guard", "--budget", "4",
                  "--out", files["out"] + "2", "--json")
    assert guarded.exit_code in (0, 1) and json.loads(guarded.output)["controller"] == "model.pt (guarded RNN+CBF)"
    direct = run("falsify", files["spec"], "--controller", "direct", "--optimizer", "cma", "--budget", "4",
                 "--out", files["out"] + "3", "--json")
    assert direct.exit_code in (0, 1) and json.loads(direct.output)["controller"] == "direct"


@pytest.mark.parametrize("args, message", [
    (["{spec}", "--controller", "nonsense"], "expected a method"),
    (["--controller", "direct"], "SPEC.stl is needed"),
    (["{spec}", "--controller", "direct", "--guard"], "--guard applies to a trained model"),
    (["{spec}", "--controller", "direct", "--optimizer", "gradient"], "no derivatives here"),
    (["{spec}", "--controller", "{dir}/absent.pt"], "no such model file"),
    (["{spec}", "--controller", "{dir}/reach_policy.py:absent"], "no function 'absent'"),
    (["{spec}", "--controller", "{policy}", "--knots", "9"], "knots must lie in 1..5"),
])
def test_input_errors_exit_2_with_a_message(files, args: list[str], message: str) -> None:
    got = run("falsify", *[a.format(**files) for a in args], "--out", files["out"])
    assert got.exit_code == 2 and message in got.output, got.output
    assert "Traceback" not in got.output


def test_the_command_lines_names_are_the_registries() -> None:
    from stlc.cli.falsify import OPTIMIZER_NAMES, SEMANTICS_NAMES
    from stlc.synth.episodes.runner import REPORTED_SEMANTICS
    from stlc.synth.falsification.optimizers import OPTIMIZERS

    assert set(OPTIMIZER_NAMES) == set(OPTIMIZERS) and set(SEMANTICS_NAMES) == set(REPORTED_SEMANTICS)
