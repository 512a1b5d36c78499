"""Mutation fuzzing of the commands: hostile specs and CSV traces end in exit 0, 1, 2 or 4 (inconclusive), never in
exit 3 (a bug) or a traceback. MCAP corruption is fuzzed in tests/traces/test_mcap.py; the long
run, with its figures, is ``benchmarks/fuzz.py``."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from stlc.cli import EXIT_INCONCLUSIVE, EXIT_INPUT, EXIT_OK, EXIT_VIOLATED, main
from tests.support import CS1, ROOT, SPECS
from tests.support.mutations import mutate_bytes, mutate_text

SPEC_TEXTS = sorted(p.read_text() for p in SPECS.glob("*.stl"))
CSV = (ROOT / "examples" / "cs1_reference.csv").read_bytes()
SETTINGS = settings(max_examples=120, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _invoke(*args: str) -> int:
    result = CliRunner().invoke(main, list(args))
    assert result.exit_code in (EXIT_OK, EXIT_VIOLATED, EXIT_INPUT, EXIT_INCONCLUSIVE), (args, result.output)
    assert "Traceback" not in result.output and "internal error" not in result.output, result.output
    return result.exit_code


@SETTINGS
@given(base=st.sampled_from(SPEC_TEXTS), seed=st.integers(0, 2**32 - 1), rounds=st.integers(1, 6),
       command=st.sampled_from(["parse", "info", "fmt", "check"]))
def test_mutated_specs_get_an_answer_or_a_clear_error(tmp_path: Path, base: str, seed: int, rounds: int,
                                                      command: str) -> None:
    spec = tmp_path / "fuzzed.stl"
    spec.write_text(mutate_text(base, random.Random(seed), rounds), encoding="utf-8", errors="surrogatepass")
    args = [command, str(spec)]
    if command == "check":
        args.append(str(ROOT / "examples" / "cs1_reference.csv"))
    _invoke(*args)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), rounds=st.integers(1, 6), command=st.sampled_from(["check", "monitor"]),
       semantics=st.sampled_from(["standard", "agm"]))
def test_mutated_csv_traces_get_an_answer_or_a_clear_error(tmp_path: Path, seed: int, rounds: int, command: str,
                                                           semantics: str) -> None:
    trace = tmp_path / "fuzzed.csv"
    trace.write_bytes(mutate_bytes(CSV, random.Random(seed), rounds))
    _invoke(command, str(CS1), str(trace), "--semantics", semantics)


# ----------------------------------------------------------------------------- recordings of other tools

BOUNDS = ["0", "1", "2", "0s", "2s", "500ms", "0.5s", "1min", "3us", "inf", "x", "1e400s", "2S", "-1s", ".5s", "1e300s"]
SOURCES = ['"/robot/pose:pose.position.x"', '"/robot/pose"', '"/b:pose.position.y"', '"/nope:x"', '"bad path:.."',
           '"/robot/pose:pose.position[0]"', '"/robot/pose:header.stamp.sec"', '""', '":x"', '"/odom:ranges[1]"']
BINDINGS = ["x=/robot/pose:pose.position.x", "y=/b:pose.position.y", "y=/robot/pose:pose.orientation.y", "x=",
            "x=/robot/pose", "z=/a:b", "y=/odom:ranges[1]", "x=/odom:x", "x=/robot/pose:pose.position.x[3]", "=x", "y"]


def _formulas():
    predicate = st.sampled_from(["x > 0", "y >= 1.5", "x - y < 0.3", "abs(x) > 2"])
    interval = st.one_of(st.just(""), st.builds(lambda a, b, close: f"[{a}, {b}{close}", st.sampled_from(BOUNDS),
                                                st.sampled_from(BOUNDS), st.sampled_from(["]", ")"])))
    return st.recursive(predicate, lambda inner: st.one_of(
        st.builds(lambda op, i, a: f"{op}{i} ({a})", st.sampled_from(["always", "eventually", "G", "F", "H", "once"]),
                  interval, inner),
        st.builds(lambda a, op, i, b: f"({a}) {op}{i} ({b})", inner, st.sampled_from(["until", "since", "U"]),
                  interval, inner),
        st.builds(lambda a, op, b: f"({a}) {op} ({b})", inner, st.sampled_from(["and", "or", "->"]), inner)),
        max_leaves=4)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    from tests.support.foreign import pose, write_protobuf, write_ros2

    tmp = tmp_path_factory.mktemp("recordings")
    write_ros2(tmp / "bag.mcap", {"/robot/pose": [(k * 10**8, pose(k * 10**8, 0.1 * k, 1.0)) for k in range(30)],
                                  "/b": [(k * 3 * 10**8 + 5, pose(k, 1.0, 2.0)) for k in range(10)]})
    write_protobuf(tmp / "pb.mcap", [(k * 5 * 10**7, 0.5 * k, -1.0, [1.0, 2.0 + k]) for k in range(8)])
    (tmp / "t.csv").write_text("t,x,y\n0,1,2\n0.5,1,1\n1,1,1.38\n1.5,-1,0\n2,1,1.6\n2.5,1,0\n")
    return {"bag": tmp / "bag.mcap", "pb": tmp / "pb.mcap", "csv": tmp / "t.csv"}


@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))
@given(formula=_formulas(), x_from=st.one_of(st.just(""), st.sampled_from(SOURCES)),
       y_from=st.one_of(st.just(""), st.sampled_from(SOURCES)), trace=st.sampled_from(["bag", "pb", "csv"]),
       command=st.sampled_from(["check", "check", "plot", "monitor"]),
       bindings=st.lists(st.sampled_from(BINDINGS), max_size=2),
       time=st.sampled_from([None, "log", "publish", "header"]), rate=st.sampled_from([None, "10", "0.5", "1e9"]),
       dt=st.sampled_from([None, "0.5", "1e-300"]), mode=st.sampled_from(["prefix", "stream"]),
       semantics=st.sampled_from(["standard", "agm", "smooth"]))
@example(formula="always[0, 1e300s] (x > 0)", x_from="", y_from="", trace="csv", command="monitor", bindings=[],
         time=None, rate=None, dt="1e-300", mode="prefix", semantics="standard")  # once an exit 3
def test_specs_bindings_and_options_for_recordings_get_an_answer_or_a_clear_error(
        recordings, tmp_path: Path, formula, x_from, y_from, trace, command, bindings, time, rate, dt, mode,
        semantics) -> None:
    """Durations, 'inf' and 'from' in specs; bindings, --time, --rate, --dt on ROS 2, protobuf and
    CSV inputs, through check, plot and monitor: exit 0, 1 or 2 (this found an unbounded allocation
    for --rate 1e9 and an exit 3 for a 2^53-step interval)."""
    spec = tmp_path / "s.stl"
    spec.write_text(f"signal x{' from ' + x_from if x_from else ''}\nsignal y in [-10, 10]"
                    f"{' from ' + y_from if y_from else ''}\nspec s = {formula}\n")
    source = str(recordings[trace])
    if command == "monitor":
        _invoke("monitor", str(spec), str(recordings["csv"]), "--mode", mode, "--semantics", semantics,
                *(["--dt", dt] if dt else []))
        return
    args = ["check", str(spec), source] if command == "check" else [
        "plot", source, "-o", str(tmp_path / "f.png"), "--force", "--check", str(spec)]
    for b in bindings:
        args += ["--signal", b]
    args += [*(["--time", time] if time else []), *(["--rate", rate] if rate else []), "--semantics", semantics]
    _invoke(*args)
