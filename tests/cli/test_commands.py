"""The command line: outputs, exit codes, errors without tracebacks, safe rewriting."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from stlc.cli import EXIT_INPUT, EXIT_OK, EXIT_VIOLATED, main
from tests.support import run

ROOT = Path(__file__).resolve().parents[2]
CS1 = str(ROOT / "specs" / "cs1.stl")




def test_info_shows_phi1_with_horizon_20() -> None:
    r = run("info", CS1)
    assert r.exit_code == EXIT_OK
    assert "phi1: horizon 20, past depth 0, reads x, y" in r.output
    assert "x      [0, 10]" in r.output and "theta  unbounded" in r.output


def test_info_json() -> None:
    r = run("info", CS1, "--json")
    data = json.loads(r.output)
    assert data["specs"] == [{
        "name": "phi1", "horizon": 20, "past_depth": 0, "signals": ["x", "y"], "line": 24,
        "formula": "eventually[1, 10] (A or B) and eventually[11, 20] C and always[0, 20] not Obs",
    }]
    assert [s["name"] for s in data["signals"]] == ["x", "y", "theta"]
    assert data["signals"][2] == {"name": "theta", "lower": None, "upper": None}
    assert {"name": "box", "params": ["a", "b", "c", "d"], "kind": "formula"} in data["definitions"]


def test_info_unknown_spec_lists_the_names() -> None:
    r = run("info", CS1, "--spec", "nope")
    assert r.exit_code == EXIT_INPUT
    assert "no spec named 'nope' (the file has: phi1)" in r.output


def test_parse_json_has_types_children_and_spans() -> None:
    r = run("parse", CS1, "--json")
    data = json.loads(r.output)
    f = data["specs"]["phi1"]["formula"]
    assert f["type"] == "And" and len(f["operands"]) == 3
    ev = f["operands"][0]
    assert ev["type"] == "Eventually" and ev["interval"]["lo"] == 1 and ev["interval"]["hi"] == 10
    assert ev["operand"]["type"] == "Or"
    assert ev["operand"]["operands"][0]["type"] == "Ref" and ev["operand"]["operands"][0]["name"] == "A"
    assert f["span"]["line"] == 24 and f["span"]["column"] == 13


def test_parse_tree_and_raw() -> None:
    r = run("parse", CS1)
    assert r.exit_code == 0
    assert r.output.splitlines()[:3] == ["spec phi1 (line 24, horizon 20)", "  And", "    Eventually [1, 10]"]
    raw = run("parse", CS1, "--raw", "--json")
    assert json.loads(raw.output)["type"] == "Module"


def test_errors_exit_2_with_file_line_column_and_caret(tmp_path: Path) -> None:
    bad = tmp_path / "bad.stl"
    bad.write_text("signal x\nspec a = always[0,5] y > 0\n")
    r = run("info", str(bad))
    assert r.exit_code == EXIT_INPUT
    assert r.output.splitlines() == [
        f"{bad}:2:22: error: unknown name 'y'",
        "  spec a = always[0,5] y > 0",
        "                       ^",
    ]


def test_errors_as_json(tmp_path: Path) -> None:
    bad = tmp_path / "bad.stl"
    bad.write_text("signal x\nspec a = always[0,5] y > 0\n")
    r = CliRunner().invoke(main, ["info", str(bad), "--json"])
    payload = json.loads(r.stdout)
    assert r.exit_code == EXIT_INPUT
    assert payload["ok"] is False
    assert payload["errors"][0]["code"] == "unknown-name"
    assert (payload["errors"][0]["line"], payload["errors"][0]["column"]) == (2, 22)


def test_missing_file_is_an_input_error(tmp_path: Path) -> None:
    r = run("info", str(tmp_path / "missing.stl"))
    assert r.exit_code == EXIT_INPUT
    assert "missing.stl:1:1: error: no such file" in r.output


def test_fmt_prints_checks_and_writes(tmp_path: Path) -> None:
    f = tmp_path / "a.stl"
    f.write_text("signal x   # pos\nspec a=G[0,5]x>0\n")
    r = run("fmt", str(f))
    assert r.exit_code == 0
    assert r.output == "signal x  # pos\nspec a = always[0, 5] x > 0\n"
    assert f.read_text() == "signal x   # pos\nspec a=G[0,5]x>0\n"  # printing never touches the file
    r = run("fmt", "--check", str(f))
    assert r.exit_code == EXIT_VIOLATED and "not in canonical form" in r.output
    r = run("fmt", "--write", str(f))
    assert r.exit_code == 0 and f.read_text() == "signal x  # pos\nspec a = always[0, 5] x > 0\n"
    assert run("fmt", "--check", str(f)).exit_code == EXIT_OK
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.stl"]  # no temporary file left behind


def test_fmt_does_not_write_a_file_with_errors(tmp_path: Path) -> None:
    f = tmp_path / "a.stl"
    f.write_text("spec a = (x > 0\n")
    r = run("fmt", "--write", str(f))
    assert r.exit_code == EXIT_INPUT
    assert f.read_text() == "spec a = (x > 0\n"


def test_fmt_reads_standard_input() -> None:
    r = run("fmt", "-", input="spec a=x>0&y<1")
    assert r.output == "spec a = x > 0 and y < 1\n"


def test_fmt_option_errors_are_usage_errors(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["fmt", "--check", "--write", CS1])
    assert r.exit_code == 2 and "exclude each other" in r.output


@pytest.mark.parametrize("command", ["fmt", "parse", "info"])
def test_every_command_has_help(command: str) -> None:
    r = run(command, "--help")
    assert r.exit_code == 0 and "Usage:" in r.output


def test_console_script_never_prints_a_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"signal x\nspec a = x \xff> 0\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "stlc", "info", str(bad)], capture_output=True, text=True, env=env)
    assert proc.returncode == EXIT_INPUT
    assert "Traceback" not in proc.stderr
    assert f"{bad}:2:12: error: the file is not valid UTF-8" in proc.stderr


def test_parser_commands_do_not_import_torch() -> None:
    """`import stlc`, loading and formatting stay fast: torch is imported by the stages that need it."""
    code = (
        "import sys, stlc\n"
        f"stlc.load({CS1!r})\n"
        "from stlc.cli import main\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr


#: What a check under the standard semantics must not load: the torch stack and the JIT compiler.
HEAVY = ("torch", "numba", "scipy", "cvxpy", "control")


@pytest.mark.parametrize("argv, absent", [
    (["check", CS1, str(ROOT / "examples" / "cs1_reference.csv")], HEAVY + ("mcap", "rich")),
    (["check", CS1, str(ROOT / "examples" / "cs1_reference.csv"), "--end", "truncate", "--json"], HEAVY),
    (["check", str(ROOT / "specs" / "robot_bag.stl"), str(ROOT / "examples" / "robot_bag.mcap"), "--spec", "patrol"],
     HEAVY),
    (["monitor", CS1, str(ROOT / "examples" / "cs1_reference.csv")], HEAVY + ("mcap",)),
    (["monitor", CS1, str(ROOT / "examples" / "cs1_reference.csv"), "--mode", "stream"], HEAVY + ("mcap",)),
    (["info", CS1], HEAVY + ("mcap",)),
    (["fmt", CS1], HEAVY + ("mcap",)),
])
def test_checks_and_the_parser_commands_start_without_torch(argv: list[str], absent: tuple[str, ...]) -> None:
    """``stlc check`` (CSV and MCAP, standard semantics), ``monitor`` (one stream, standard), ``info`` and ``fmt`` import
    neither torch nor numba: most of a short check's time was torch's import (issue 36)."""
    code = (
        "import sys\n"
        "from stlc.cli import main\n"
        f"sys.argv = ['stlc', *{argv!r}]\n"
        "try:\n    main()\nexcept SystemExit as exit:\n    code = exit.code\n"
        f"loaded = sorted({{m.split('.')[0] for m in sys.modules}} & set({absent!r}))\n"
        "print('LOADED', loaded, 'EXIT', code, file=sys.stderr)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert "LOADED [] EXIT" in proc.stderr and proc.stderr.split("EXIT")[-1].strip() in ("0", "1", "4"), proc.stderr


def test_agm_checks_still_load_torch() -> None:
    """The other semantics evaluate by torch (what the fast start leaves out is only what the
    standard semantics does not need): their answer is the same as before."""
    r = run("check", CS1, str(ROOT / "examples" / "cs1_reference.csv"), "--semantics", "agm", "--json")
    assert r.exit_code in (EXIT_OK, EXIT_VIOLATED) and json.loads(r.stdout)["semantics"] == "agm", r.output


def test_binary_files_and_long_lines_show_a_short_window(tmp_path: Path) -> None:
    f = tmp_path / "bin.stl"
    f.write_bytes(b"signal x\n" + b"\x01\x02" * 200 + b"\xff" + b"\x00" * 300 + b"\n")
    r = run("info", str(f))
    assert r.exit_code == EXIT_INPUT
    lines = r.output.splitlines()
    assert lines[0] == f"{f}:2:401: error: the file is not valid UTF-8: byte 0xff cannot be decoded"
    assert len(lines[1]) < 140 and lines[2].strip() == "^"
    assert lines[2].index("^") < len(lines[1])


def test_info_and_parse_read_standard_input() -> None:
    r = run("info", "-", input="signal x\nspec s = always[0, 3] x > 0\n")
    assert r.exit_code == 0 and "s: horizon 3" in r.output
    r = run("parse", "-", input="spec s = y > 0\n")
    assert r.exit_code == EXIT_INPUT and "<stdin>:1:10: error: unknown name 'y'" in r.output
