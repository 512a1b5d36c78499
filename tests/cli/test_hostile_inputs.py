"""Issue 35's hostile inputs, one regression each: every one is an answer or an exit-2 error that
names what is wrong (the option, the message, the scenario key), never exit 3."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import pytest

from stlc.cli import EXIT_INPUT, EXIT_OK, EXIT_VIOLATED
from tests.support import CS2, run
from tests.support.foreign import pose, write_ros2

SPEC = 'signal x in [-1, 1]\nspec s = eventually[0, 1] x > 0\n'


def _json_mcap(path: Path, messages: list, topic: str = "/j", times: list[int] | None = None) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        channel = writer.register_channel(topic, "json", writer.register_schema("X", "jsonschema", b"{}"))
        for i, m in enumerate(messages):
            t = times[i] if times else i * 10**8
            writer.add_message(channel, t, m if isinstance(m, bytes) else json.dumps(m).encode(), t)
        writer.finish()
    return path


@pytest.fixture()
def spec(tmp_path: Path) -> Path:
    path = tmp_path / "s.stl"
    path.write_text(SPEC)
    return path


@pytest.mark.parametrize("rate", ["inf", "nan", "-inf", "0"])
@pytest.mark.parametrize("kind", ["csv", "mcap"])
def test_a_rate_that_is_not_a_finite_positive_number_is_refused_naming_rate(spec, tmp_path, rate, kind) -> None:
    trace = tmp_path / "t.csv"
    trace.write_text("t,x\n0,0.5\n1,0.5\n")
    if kind == "mcap":
        trace = _json_mcap(tmp_path / "t.mcap", [{"x": 0.5}] * 3)
    r = run("check", str(spec), str(trace), "--rate", rate)
    assert r.exit_code == EXIT_INPUT and "'--rate'" in r.output and "samples per second" in r.output, r.output
    assert "convert float" not in r.output


def test_a_rate_over_a_huge_span_is_refused_before_counting(spec, tmp_path) -> None:
    trace = tmp_path / "t.csv"
    trace.write_text("t,x\n0,0.5\n1e300,0.5\n")
    r = run("check", str(spec), str(trace), "--rate", "1e9")
    assert r.exit_code == EXIT_INPUT and "--rate" in r.output and "choose a lower rate" in r.output, r.output


def test_a_log_time_past_signed_64_bits_names_the_message(spec, tmp_path) -> None:
    path = _json_mcap(tmp_path / "late.mcap", [{"x": 0.5}] * 3, times=[2**63 + i for i in range(3)])
    r = run("check", str(spec), str(path))
    assert r.exit_code == EXIT_INPUT and "has log time 9223372036854775808 ns" in r.output, r.output


def test_a_json_message_nested_too_deep_is_an_undecodable_message(spec, tmp_path) -> None:
    deep = b'{"x": 0.5, "a": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    path = _json_mcap(tmp_path / "deep.mcap", [deep] * 3)
    for args in (["check", str(spec), str(path)], ["plot", str(path), "--check", str(spec),
                                                   "--output", str(tmp_path / "p.png")]):
        r = run(*args)
        assert r.exit_code == EXIT_INPUT and "nests deeper than the JSON decoder follows" in r.output, r.output


def test_a_message_that_is_not_json_is_an_error_where_a_signal_reads_it(spec, tmp_path) -> None:
    """One rule for every encoding (docs/mcap.md): the message, its topic and why."""
    path = _json_mcap(tmp_path / "bad.mcap", [{"x": 0.5}] * 5 + [b"not json"] + [{"x": 0.5}] * 5)
    r = run("check", str(spec), str(path))
    assert r.exit_code == EXIT_INPUT and "message 6 of topic '/j'" in r.output and "not valid JSON" in r.output
    other = tmp_path / "other.mcap"  # the same message on a topic no signal reads: no error
    from mcap.writer import Writer

    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        good, junk = (w.register_channel(t, "json", w.register_schema("X", "jsonschema", b"{}")) for t in ("/j", "/k"))
        for i in range(5):
            w.add_message(good, i * 10**8, b'{"x": 0.5}', i * 10**8)
            w.add_message(junk, i * 10**8, b"not json", i * 10**8)
        w.finish()
    assert run("check", str(spec), str(other), "--topic", "/j").exit_code == EXIT_OK


def test_a_topic_with_a_cdr_and_a_json_channel_is_read_whole_bound_or_not(tmp_path) -> None:
    path = tmp_path / "mixed.mcap"
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f)
        schema = writer.register_msgdef("test_msgs/msg/X", "float64 x")
        raw = writer._writer  # the mcap writer under the ROS 2 one: a JSON channel on the same topic
        json_channel = raw.register_channel("/pose", "json", raw.register_schema("P", "jsonschema", b"{}"))
        for k in range(15):
            writer.write_message("/pose", schema, {"x": 0.5}, log_time=k * 10**8, publish_time=k * 10**8)
            body = json.dumps({"x": -0.5 if k == 7 else 0.5}).encode()
            raw.add_message(json_channel, k * 10**8 + 5, body, k * 10**8 + 5)
        writer.finish()
    spec = tmp_path / "p.stl"
    spec.write_text("signal x in [-1, 1]\nspec s = always[0, 20] x > 0\n")
    unbound = run("check", str(spec), str(path), "--json")
    bound = run("check", str(spec), str(path), "--json", "--signal", "x=/pose:x")
    assert unbound.exit_code == bound.exit_code == EXIT_VIOLATED, (unbound.output, bound.output)
    samples = [json.loads(r.output.strip().splitlines()[-1])["samples"] for r in (unbound, bound)]
    assert samples[0] == samples[1] == 30


def test_a_signal_bound_twice_on_the_command_line_is_refused(spec, tmp_path) -> None:
    path = _json_mcap(tmp_path / "j.mcap", [{"x": 0.5, "y": 0.1}] * 3)
    r = run("check", str(spec), str(path), "--signal", "x=/j:x", "--signal", "x=/j:y")
    assert r.exit_code == EXIT_INPUT and "signal 'x' is bound twice" in r.output, r.output


def test_a_binding_error_is_located_at_the_spec_files_from(tmp_path) -> None:
    path = _json_mcap(tmp_path / "j.mcap", [{"x": 0.5}] * 3)
    spec = tmp_path / "b.stl"
    spec.write_text('# bound\nsignal x in [-1, 1] from "/j:q"\nspec s = x > 0\n')
    r = run("check", str(spec), str(path))
    assert r.exit_code == EXIT_INPUT and r.output.startswith(f"{spec}:2:"), r.output
    assert f"in {path} its messages have no number at q" in r.output and ".mcap:1:1" not in r.output


def test_a_window_in_microseconds_at_a_period_of_hours_holds_no_sample(tmp_path) -> None:
    spec = tmp_path / "us.stl"
    spec.write_text("signal x in [-1, 1]\nspec s = eventually[1us, 5us] x > 0\n")
    trace = tmp_path / "slow.csv"
    trace.write_text("t,x\n" + "".join(f"{k * 1e4},0.5\n" for k in range(5)))
    r = run("check", str(spec), str(trace))
    assert r.exit_code == EXIT_INPUT and "holds no sample at a sampling period of 10000 s" in r.output, r.output


@pytest.mark.parametrize("variable", ["STLC_JIT", "STLC_CACHE"])
def test_an_on_off_switch_takes_only_on_or_off(spec, tmp_path, variable, monkeypatch) -> None:
    trace = tmp_path / "t.csv"
    trace.write_text("t,x\n0,0.5\n1,0.5\n")
    monkeypatch.setenv(variable, "banana")
    r = run("check", str(spec), str(trace))
    assert r.exit_code == EXIT_INPUT and f"{variable}='banana'" in r.output, r.output
    monkeypatch.setenv(variable, "off")
    assert run("check", str(spec), str(trace)).exit_code == EXIT_OK


@pytest.mark.parametrize("text, message", [
    ("[solver]\nstarts = 100000000\n", "'solver.starts': 100,000,000 is more than the limit of 4,096"),
    ("[solver]\niterations = 99999999999999999999\n", "'solver.iterations': 99,999,999,999,999,999,999 is more"),
    ("[mpc]\nh_p = 1000000\n", "'mpc.h_p': 1,000,000 is more than the limit"),
    ('[dynamics]\nname = "single-integrator"\ndt = 1e300\n', "'dynamics.dt': expected a number in [0, 1e+06]"),
    ('[dynamics]\nname = "single-integrator"\nlow = [-1e308, -1]\nhigh = [1, 1]\n', "'dynamics.low': -1e+308 is beyond"),
    ("[disturbance]\nx = [-1e308, 1e308]\n", "'disturbance.x': -1e+308 is beyond the limit"),
    ('[dynamics]\nname = "linear"\nA = [[1e200, 0], [0, 1]]\nB = [[1, 0], [0, 1]]\nlow = [-1, -1]\nhigh = [1, 1]\n',
     "'dynamics.A': 1e+200 is beyond"),
    ('[dynamics]\nname = "linear"\nA = [[1, 0], [0, 1]]\nB = [[1, 0], [0, 1]]\nlow = [-1, -1]\nhigh = [1, 1]\n'
     'states = [1, 2]\n', "'dynamics.states': expected distinct names"),
])
def test_scenario_numbers_that_size_work_have_limits_checked_before_output(tmp_path, text, message) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    out = tmp_path / "out"
    r = run("synth", str(CS2), "--method", "direct", "--episodes", "1", "--scenario", str(scenario),
            "--dynamics", "single-integrator", "--out", str(out))
    assert r.exit_code == EXIT_INPUT and message in r.output, r.output
    assert f"{scenario}:" in r.output and not out.exists()


def test_a_solver_time_limit_cuts_the_ascents_and_the_summary_counts_them(tmp_path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('[solver]\ntime_limit = 0.000001\niterations_first = 5000\nmilp_guess = "off"\n')
    r = run("synth", str(CS2), "--method", "direct", "--episodes", "1", "--scenario", str(scenario),
            "--dynamics", "single-integrator", "--out", str(tmp_path / "o"), "--json")
    report = json.loads(r.output.strip().splitlines()[-1])
    assert report["time_limited_solves"] > 0, r.output


def test_warnings_reach_the_terminal_as_warning_lines_without_source_lines(tmp_path) -> None:
    spec = tmp_path / "w.stl"
    spec.write_text("signal x, y in [-3, 3]\nspec s = eventually[0, 3] (" +
                    " and ".join(f"x > {i / 100}" for i in range(30)) + ")\n")
    import subprocess
    import sys

    # a process of its own: pytest records warnings in-process before any handler of stlc's sees them
    r = subprocess.run([sys.executable, "-m", "stlc", "synth", str(spec), "--method", "milp", "--episodes", "1",
                        "--dynamics", "single-integrator", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode in (0, 1) and "StlWarning" not in r.stderr and "return callback" not in r.stderr, r.stderr
    assert "warning: " in r.stderr and "more predicates range beyond [-1, 1]" in r.stderr, r.stderr


def test_an_attachment_crc_is_found_after_its_data_not_at_the_records_end() -> None:
    from stlc.traces.mcapscan import _attachment_crc_ok

    def field(text: bytes) -> bytes:
        return struct.pack("<I", len(text)) + text

    fields = struct.pack("<QQ", 1, 2) + field(b"myFile") + field(b"text/plain") + struct.pack("<Q", 3) + b"abc"
    record = fields + struct.pack("<I", zlib.crc32(fields))
    assert _attachment_crc_ok(record) and _attachment_crc_ok(record + b"\x00" * 8)  # trailing bytes allowed
    assert not _attachment_crc_ok(record[:-1] + bytes([record[-1] ^ 1]))
    assert not _attachment_crc_ok(fields[:20])  # fields that run past the record


def test_a_ros2_bag_check_still_reads_bound_fields(tmp_path) -> None:
    """The generated CDR reader beside the new checks: the same numbers as the decoder's."""
    path = tmp_path / "bag.mcap"
    write_ros2(path, {"/pose": [(k * 10**8, pose(k * 10**8, 0.1 * k, 0.0)) for k in range(10)]})
    spec = tmp_path / "r.stl"
    spec.write_text('signal x in [0, 1] from "/pose:pose.position.x"\nspec s = eventually[0, 5] x > 0.45\n')
    assert run("check", str(spec), str(path)).exit_code == EXIT_OK


def test_a_deep_spec_under_a_3_gib_address_space_limit_is_checked(tmp_path) -> None:
    """The big stack is 2 GiB of address space: under ``ulimit -v`` 3 GiB (torch mapped too) a
    smaller one is used instead of failing with "can't start new thread"."""
    import resource
    import subprocess
    import sys

    spec = tmp_path / "deep.stl"
    spec.write_text("signal x in [-1, 1]\nspec s = " + "not " * 5_000 + "x > 0\n")
    trace = tmp_path / "t.csv"
    trace.write_text("x\n0.5\n")
    limit = 3 * 2**30

    def limited() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    r = subprocess.run([sys.executable, "-m", "stlc", "check", str(spec), str(trace), "--semantics", "agm"],
                       capture_output=True, text=True, preexec_fn=limited, env={**__import__("os").environ, "STLC_CACHE": "0"})
    assert r.returncode == 0 and "internal error" not in r.stderr, r.stderr[-500:]


def test_states_that_leave_the_floats_name_the_scenario_and_mpc_without_a_step_is_refused(tmp_path) -> None:
    spec = tmp_path / "lin.stl"
    spec.write_text("signal x, y in [-3, 3]\nspec s = always[0, 40] x < 10\n")
    scenario = tmp_path / "lin.toml"
    scenario.write_text('[dynamics]\nname = "linear"\nA = [[1e9, 0], [0, 1e9]]\nB = [[1, 0], [0, 1]]\nlow = [-1, -1]\n'
                        'high = [1, 1]\nstates = ["x", "y"]\n[initial]\nx = [0.1, 0.2]\n[solver]\nmilp_guess = "off"\n')
    r = run("synth", str(spec), "--method", "direct", "--episodes", "1", "--scenario", str(scenario),
            "--out", str(tmp_path / "o"))
    assert r.exit_code == EXIT_INPUT and f"{scenario}: error: episode 0: state 'x' is inf at step 35" in r.output, r.output
    # MPC at its default h_p plans one step ahead here (psi looks no step ahead) and meets the same states
    r = run("synth", str(spec), "--method", "mpc", "--episodes", "1", "--scenario", str(scenario),
            "--out", str(tmp_path / "o2"))
    assert r.exit_code == EXIT_INPUT and f"{scenario}: error: episode 0: state 'x' is inf" in r.output, r.output
    zero = tmp_path / "zero.toml"
    zero.write_text(scenario.read_text() + "[mpc]\nh_p = 0\n")
    r = run("synth", str(spec), "--method", "mpc", "--episodes", "1", "--scenario", str(zero),
            "--out", str(tmp_path / "o3"))
    assert r.exit_code == EXIT_INPUT and f"{zero}: error: MPC plans h_p + h_psi steps" in r.output, r.output


def test_an_mpc_of_psi_without_temporal_operators_plans_on_the_numpy_loop_as_on_torchs(tmp_path) -> None:
    """h_psi = 0 and h_p = 1: the numpy loop's windows would start past its trace; torch's path plans."""
    spec = tmp_path / "lin.stl"
    spec.write_text("signal x, y in [-3, 3]\nspec s = always[0, 8] x < 2.5\n")
    scenario = tmp_path / "lin.toml"
    scenario.write_text('[dynamics]\nname = "linear"\nA = [[1, 0], [0, 1]]\nB = [[1, 0], [0, 1]]\nlow = [-1, -1]\n'
                        'high = [1, 1]\nstates = ["x", "y"]\n[initial]\nx = [2, 2.4]\n[mpc]\nh_p = 1\n')
    r = run("synth", str(spec), "--method", "mpc", "--episodes", "4", "--scenario", str(scenario),
            "--out", str(tmp_path / "o"), "--json")
    assert r.exit_code == EXIT_OK and json.loads(r.output.strip().splitlines()[-1])["success_rate"] == 1.0, r.output
