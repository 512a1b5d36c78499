"""``stlc check`` and the CSV trace reader: verdicts, exit codes and the errors for bad traces."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from stlc.cli import EXIT_INCONCLUSIVE, EXIT_INPUT, EXIT_OK, EXIT_VIOLATED, main
from tests.support import run

ROOT = Path(__file__).resolve().parents[2]
CS1 = str(ROOT / "specs" / "cs1.stl")
CS1_TRACE = str(ROOT / "examples" / "cs1_reference.csv")
SPEC = "signal x, y in [-5, 5]\nspec s = always[0, 2] x > 0 and eventually[0, 2] y > 1\n"


@pytest.fixture()
def spec(tmp_path: Path) -> str:
    path = tmp_path / "s.stl"
    path.write_text(SPEC)
    return str(path)


def write(tmp_path: Path, text: str, name: str = "trace.csv") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_case_study_reference_trajectory_is_satisfied() -> None:
    r = run("check", CS1, CS1_TRACE)
    assert r.exit_code == EXIT_OK
    assert r.output.startswith("phi1: satisfied, robustness 0.0885")


def test_json_output_has_the_documented_keys() -> None:
    r = run("check", CS1, CS1_TRACE, "--json", "--semantics", "agm-unshifted")
    data = json.loads(r.output)
    assert {"spec", "semantics", "robustness", "satisfied", "horizon", "samples"} <= set(data)
    assert data["spec"] == "phi1" and data["semantics"] == "agm-unshifted" and data["horizon"] == 20
    assert data["samples"] == 21 and data["satisfied"] is True and 0 < data["robustness"] < 0.1


def test_violated_exits_1_and_at_moves_the_evaluation(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "x,y\n1,0\n2,0\n-1,3\n1,0\n1,0\n")
    r = run("check", spec, trace)
    assert r.exit_code == EXIT_VIOLATED and "s: violated, robustness -1 at step 0" in r.output
    r = run("check", spec, trace, "--at", "2", "--json")
    assert json.loads(r.output)["robustness"] == -1.0
    # at step 3 the windows run past the last sample: bounded over x, y in [-5, 5] (always[0, 2] x > 0
    # reads 1, 1 and an unknown x: [-5, 1]; eventually[0, 2] y > 1 reads 0, 0 and an unknown y: [-1, 4])
    r = run("check", spec, trace, "--at", "3", "--json")
    data = json.loads(r.output)
    assert r.exit_code == EXIT_INCONCLUSIVE and data["verdict"] == "inconclusive"
    assert (data["lower"], data["upper"], data["robustness"], data["exact"]) == (-5.0, 1.0, None, False)
    r = run("check", spec, trace, "--at", "3", "--end", "strict")
    assert r.exit_code == EXIT_INPUT
    assert "robustness at step 3 needs at least 6 samples; the trace has 5" in r.output
    assert run("check", spec, trace, "--at", "5").exit_code == EXIT_INPUT  # not a step of the trace


def test_semantics_options_reach_the_cli(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "x,y\n1,2\n2,0\n3,0\n")
    sharp = json.loads(run("check", spec, trace, "--semantics", "smooth", "--temperature", "1000", "--json").output)
    soft = json.loads(run("check", spec, trace, "--semantics", "smooth", "--temperature", "1", "--json").output)
    exact = json.loads(run("check", spec, trace, "--json").output)
    assert sharp["temperature"] == 1000 and sharp["robustness"] == pytest.approx(exact["robustness"], abs=1e-2)
    assert soft["robustness"] < exact["robustness"]
    normalized = json.loads(run("check", spec, trace, "--semantics", "agm", "--normalize", "--json").output)
    assert normalized["normalized"] is True


def test_bad_temperatures_are_input_errors(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "x,y\n1,2\n2,0\n3,0\n")
    for value in ("0", "-1", "inf"):
        r = CliRunner().invoke(main, ["check", spec, trace, "--semantics", "smooth", "--temperature", value])
        assert r.exit_code == EXIT_INPUT, (value, r.output)
        assert "Traceback" not in r.output and "internal error" not in r.output


def test_agm_warning_for_unnormalised_predicates(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "x,y\n1,2\n2,0\n3,0\n")
    r = CliRunner().invoke(main, ["check", spec, trace, "--semantics", "agm"])
    assert "warning:" in r.stderr and "AGM expects predicates in [-1, 1]" in r.stderr


def test_time_column_and_extra_columns(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "time,x,y,speed\n0.0,1,2,9\n0.1,2,0,9\n0.2,3,0,9\n")
    r = CliRunner().invoke(main, ["check", spec, trace])
    assert r.exit_code == EXIT_OK
    assert "ignoring column 'speed'" in r.stderr


def test_bad_cells_are_located_by_line_and_column(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "x,y\n# a comment\n1,2\n\n3,abc\n")
    r = run("check", spec, trace)
    assert r.exit_code == EXIT_INPUT
    lines = r.output.splitlines()
    assert lines[0] == f"{trace}:5:2: error: column 'y': 'abc' is not a number"
    assert lines[1] == "  3,abc"


def test_missing_signals_are_listed(spec: str, tmp_path: Path) -> None:
    trace = write(tmp_path, "x,z\n1,2\n2,0\n3,0\n")
    r = run("check", spec, trace)
    assert r.exit_code == EXIT_INPUT
    assert "spec 's' reads signal(s) y that the trace lacks; the trace has: x, z" in r.output


def test_too_few_samples_says_how_many_are_needed(spec: str, tmp_path: Path) -> None:
    r = run("check", spec, write(tmp_path, "x,y\n1,2\n"), "--end", "strict")
    assert r.exit_code == EXIT_INPUT
    assert "has horizon 2, so its robustness needs at least 3 samples; the trace has 1" in r.output


def test_a_trace_shorter_than_the_horizon_is_answered_under_the_end_policy(spec: str, tmp_path: Path) -> None:
    # x = 1, y = 2 and then unknown samples in [-5, 5]: always[0, 2] x > 0 in [-5, 1], eventually[0, 2] y > 1 in [1, 4]
    r = run("check", spec, write(tmp_path, "x,y\n1,2\n"))
    assert r.exit_code == EXIT_INCONCLUSIVE
    assert "s: inconclusive, robustness in [-5, 1] at step 0" in r.output
    assert "always[0, 2] at step 0 reads to step 2; the trace ends at step 0" in r.output
    # a violation the continuation cannot mend is a violation: x = -1 now
    r = run("check", spec, write(tmp_path, "x,y\n-1,2\n"), "--json")
    data = json.loads(r.output)
    assert r.exit_code == EXIT_VIOLATED and (data["verdict"], data["lower"], data["upper"]) == ("violated", -5.0, -1.0)
    assert data["explanation"]["step"] == 0 and data["explanation"]["predicate"] == "x > 0"
    # rtamt's convention: the windows cut at the last sample
    r = run("check", spec, write(tmp_path, "x,y\n1,2\n"), "--end", "truncate", "--json")
    assert r.exit_code == EXIT_OK and json.loads(r.output)["robustness"] == 1.0


def test_unknown_trace_format_and_missing_file(spec: str, tmp_path: Path) -> None:
    r = run("check", spec, str(tmp_path / "trace.parquet"))
    assert r.exit_code == EXIT_INPUT and "unknown trace format '.parquet'; known formats: .csv" in r.output
    r = run("check", spec, str(tmp_path / "missing.csv"))
    assert r.exit_code == EXIT_INPUT and "missing.csv:1:1: error: no such file" in r.output


def test_spec_errors_are_reported_before_reading_the_trace(tmp_path: Path) -> None:
    bad = write(tmp_path, "signal x\nspec s = always[2, 1] x > 0\n", "bad.stl")
    r = run("check", bad, str(tmp_path / "missing.csv"), "--json")
    assert r.exit_code == EXIT_INPUT
    assert json.loads(r.stdout)["errors"][0]["code"] == "interval"




def test_a_spec_the_stream_monitor_refuses_is_reported_at_the_spec_file(tmp_path: Path) -> None:
    spec = write(tmp_path, "signal x in [-1, 1]\nspec s = x > 0 since x > 0.5\n", "since.stl")
    r = run("monitor", spec, write(tmp_path, "x\n0.6\n0.1\n"), "--semantics", "agm", "--mode", "stream")
    assert r.exit_code == EXIT_INPUT and r.output.startswith(f"{spec}: error: an unbounded 'since'"), r.output


@pytest.mark.parametrize("semantics", ["standard", "agm", "smooth"])
def test_an_undefined_predicate_names_the_trace_the_predicate_and_the_sample(tmp_path: Path, semantics: str) -> None:
    """0 / 0 at sample 1: ``check`` names the trace file, the predicate (with its place in the
    spec) and the sample; ``monitor`` the row's line (prefix and stream mode). They named
    ``<trace>`` and, in stream mode, sample 2 until 2026-12-21; numpy's division warned too."""
    spec_path = write(tmp_path, "signal x, y\nspec s = always[0, 2] (x / y >= 0)\n", "u.stl")
    trace = write(tmp_path, "t,x,y\n0,1,1\n1,0,0\n2,1,1\n3,1,1\n")
    r = run("check", spec_path, trace, "--semantics", semantics)
    assert r.exit_code == EXIT_INPUT
    assert (f"{trace}: error: the robustness at time 0 is undefined (NaN): {spec_path}:2:24: predicate "
            "'x / y >= 0' is undefined at sample 1") in r.stderr, r.stderr
    assert "RuntimeWarning" not in r.stderr
    for mode in ("prefix", "stream"):
        r = run("monitor", spec_path, trace, "--semantics", semantics, "--mode", mode)
        assert r.exit_code == EXIT_INPUT
        assert f"{trace}:3:1: error: sample 1: the robustness is undefined" in r.stderr, (mode, r.stderr)
        assert "RuntimeWarning" not in r.stderr
