"""MCAP recording: round trip, interrupted and truncated files, schemas, foreign files, check, plot."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from click.testing import CliRunner
from mcap.writer import Writer

from stlc.cli import EXIT_INPUT, EXIT_OK, EXIT_VIOLATED, main
from stlc.record import Recorder, StlRecordError, read_mcap_traces, read_recording
from stlc.traces import StlTraceFileError, read_traces
from tests.support import CS1, ROOT
from tests.support.recordings import SCENARIO, STATES, record


def test_round_trip_identical_values(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    record(path)
    rec = read_recording(path)
    assert rec.complete and rec.warnings == []
    assert rec.spec_text == CS1.read_text() and rec.scenario == SCENARIO
    assert sorted(rec.episode_summaries()) == [0, 1, 2]
    for e in range(3):
        steps = rec.steps("/stlc/state", e)
        got = np.array([[s["x"], s["y"], s["theta"]] for s in steps])
        assert np.array_equal(got, STATES[e].T)  # JSON floats round-trip exactly
        controls = rec.steps("/stlc/control", e)
        assert controls[20]["applied"] == {"v": 0.5, "omega": 0.1} and controls[0]["reference"]["omega"] == -0.1
        cbf = rec.steps("/stlc/cbf", e)
        assert cbf[4]["values"] == {"b0": 5.0, "b1": 2.5} and cbf[3]["changed"] is True
        mon = rec.steps("/stlc/monitor", e)
        assert mon[0]["lower"] is None and mon[20]["lower"] == 0.05 and mon[5]["upper"] == 0.2
    summary = rec.episode_summaries()[1]
    assert summary["seed"] == 1 and summary["steps"] == 20 and summary["robustness"] == {"standard": 0.08,
                                                                                           "agm": 0.05}
    assert summary["initial_state"] == dict(zip(["x", "y", "theta"], STATES[1, :, 0].tolist()))


def test_log_times_follow_steps_and_episodes(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    record(path, episodes=2)
    rec = read_recording(path)
    times = [ns for ns, m in rec.messages["/stlc/state"]]
    assert times[:3] == [0, 500_000_000, 1_000_000_000]  # dt = 0.5 s
    assert times[21] == 21 * 500_000_000  # the second episode starts one step after the first ends
    first = rec.messages["/stlc/state"][1][1]
    assert first["time"] == {"sec": 0, "nsec": 500_000_000} and first["episode"] == 0 and first["step"] == 1


def test_every_message_is_valid_against_its_channel_schema(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    record(path, episodes=2)
    rec = read_recording(path)
    assert set(rec.schemas) == {"/stlc/state", "/stlc/control", "/stlc/cbf", "/stlc/monitor", "/stlc/episode",
                                "/stlc/scene", "/stlc/guard"}
    assert rec.schemas["/stlc/scene"][0] == "foxglove.SceneUpdate"
    for topic, (name, schema) in rec.schemas.items():
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)
        for _, message in rec.messages[topic]:
            validator.validate(message)
    scene = rec.messages["/stlc/scene"][0][1]
    ids = [e["id"] for e in scene["entities"]]
    assert ids == ["region/A", "region/B", "region/C", "region/Obs", "obstacle/0", "robot", "path"]


def test_existing_file_is_not_overwritten_without_force(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(StlRecordError, match="the file exists; pass force=True"):
        Recorder(path, state=["x"])
    assert path.read_bytes() == b"precious"
    record(path, episodes=1, force=True)
    assert read_recording(path).complete


def test_bad_values_are_refused_with_the_field_named(tmp_path: Path) -> None:
    with Recorder(tmp_path / "r.mcap", state=["x", "y"]) as rec:
        ep = rec.episode()
        with pytest.raises(StlRecordError, match="episode 0: state 'y' is nan"):
            ep.step(state=[1.0, math.nan])
        with pytest.raises(StlRecordError, match=r"state has 3 components, expected 2 \(x, y\)"):
            ep.step(state=[1.0, 2.0, 3.0])
        with pytest.raises(StlRecordError, match="episode 0 is not finished"):
            rec.episode()


_KILL_MIDWAY = """
import os, sys
sys.path.insert(0, {root!r})
import numpy as np
from stlc.record import Recorder
states = np.load({data!r})
rec = Recorder({path!r}, state=["x", "y", "theta"], dt=1.0, chunk_size={chunk})
for e in range(3):
    ep = rec.episode(seed=e)
    for k in range(21):
        ep.step(state=states[e, :, k])
        if e == 2 and k == 10:
            os._exit(9)  # killed: no finish, no close
    ep.finish(robustness={{"standard": 0.1}})
"""


@pytest.mark.parametrize("chunk", [128 * 1024, 512])
def test_an_interrupted_run_keeps_every_finished_episode(tmp_path: Path, chunk: int) -> None:
    path = tmp_path / "killed.mcap"
    script = _KILL_MIDWAY.format(root=str(ROOT), data=str(Path(__file__).resolve().parents[2] / "tests" / "data" / "Q_case1.npy"),
                                 path=str(path), chunk=chunk)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 9, proc.stderr
    rec = read_recording(path)
    assert not rec.complete
    assert any("no footer" in w or "truncated" in w for w in rec.warnings)
    assert sorted(rec.episode_summaries()) == [0, 1]
    traces = read_mcap_traces(path, signals=("x", "y"))
    assert [t.label for t in traces] == ["episode 0", "episode 1"]
    assert any("truncated" in w or "no footer" in w for w in traces[0].warnings)
    if chunk == 512:  # small chunks: part of episode 2 reached the disk, and is left out by name
        assert any("episode(s) 2 did not finish and are left out" in w for w in traces[0].warnings)
    assert np.array_equal(traces[1].values, STATES[1, :2].T)


@pytest.mark.parametrize("keep", [0.97, 0.8, 0.55, 0.3])
def test_truncated_files_are_read_up_to_the_cut_with_a_warning(tmp_path: Path, keep: float) -> None:
    full = tmp_path / "full.mcap"
    record(full, episodes=4)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep)])
    rec = read_recording(cut)
    assert not rec.complete and rec.warnings  # never silently complete
    whole = read_recording(full)
    for topic, messages in rec.messages.items():
        assert messages == whole.messages[topic][: len(messages)]  # a prefix of what was written


def test_garbage_is_an_input_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(StlTraceFileError, match="not a readable MCAP file"):
        read_recording(bad)


def _foreign(path: Path, with_episode: bool = False) -> None:
    """A file written with plain mcap calls: odometry with nested fields, plus an unrelated topic."""
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("robot.Odometry", "jsonschema", b'{"type": "object"}')
        odom = writer.register_channel("/robot/odom", "json", schema)
        other = writer.register_channel("/robot/battery", "json", schema)
        for k in range(21):
            msg = {"pose": {"x": STATES[0, 0, k], "y": STATES[0, 1, k]}, "theta": STATES[0, 2, k], "seq": k}
            writer.add_message(odom, log_time=k * 100_000_000, data=json.dumps(msg).encode(),
                               publish_time=k * 100_000_000)
            writer.add_message(other, log_time=k * 100_000_000, data=b'{"volts": 12.0}',
                               publish_time=k * 100_000_000)
        writer.finish()


def test_check_on_a_foreign_file(tmp_path: Path) -> None:
    path = tmp_path / "foreign.mcap"
    _foreign(path)
    (trace,) = read_traces(path, signals=("x", "y"))
    assert trace.names == ("x", "y") and np.array_equal(trace.values, STATES[0, :2].T)
    r = CliRunner().invoke(main, ["check", str(CS1), str(path)])
    assert r.exit_code == EXIT_OK, r.output
    assert r.output.startswith("phi1: satisfied, robustness 0.0885")
    r = CliRunner().invoke(main, ["check", str(CS1), str(path), "--topic", "/robot/battery"])
    assert r.exit_code == EXIT_INPUT
    assert "signal 'x': no numeric field named 'x' on topic '/robot/battery'" in r.output
    assert "/robot/battery (robot.Odometry): volts; /robot/odom (robot.Odometry): pose.x, pose.y, theta, seq" in r.output


def test_check_all_episodes_and_one(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    record(path, episodes=3)
    r = CliRunner().invoke(main, ["check", str(CS1), str(path)])
    assert r.exit_code == EXIT_OK
    assert r.output.splitlines()[-1] == "phi1: 3 of 3 episodes satisfied (standard, horizon 20)"
    r = CliRunner().invoke(main, ["check", str(CS1), str(path), "--episode", "2", "--json"])
    data = json.loads(r.output)
    assert data["episode"] == "episode 2" and data["satisfied"] is True
    r = CliRunner().invoke(main, ["check", str(CS1), str(path), "--episode", "7"])
    assert r.exit_code == EXIT_INPUT and "no episode 7 on topic '/stlc/state' (episodes: 0, 1, 2)" in r.output
    r = CliRunner().invoke(main, ["check", str(CS1), str(path), "--json", "--semantics", "agm-unshifted"])
    episodes = json.loads(r.output)["episodes"]
    assert [e["episode"] for e in episodes] == ["episode 0", "episode 1", "episode 2"]


def test_check_reports_violated_episodes(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path, state=["x", "y", "theta"]) as rec:
        for e in range(2):
            ep = rec.episode()
            for k in range(21):
                ep.step(state=STATES[e, :, k] if e == 0 else [5.0, 5.0, 0.0])  # episode 1 sits in Obs
            ep.finish()
    r = CliRunner().invoke(main, ["check", str(CS1), str(path)])
    assert r.exit_code == EXIT_VIOLATED
    assert "phi1: 1 of 2 episodes satisfied" in r.output


def test_csv_refuses_mcap_options(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["check", str(CS1), str(ROOT / "examples" / "cs1_reference.csv"), "--episode", "1"])
    assert r.exit_code == EXIT_INPUT and "a CSV file has no topics or episodes" in r.output


def test_plot_writes_a_figure_and_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    record(path, episodes=3)
    out = tmp_path / "fig.png"
    r = CliRunner().invoke(main, ["plot", str(path), "-o", str(out)])
    assert r.exit_code == EXIT_OK, r.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    before = out.read_bytes()
    r = CliRunner().invoke(main, ["plot", str(path), "-o", str(out), "--episode", "1"])
    assert r.exit_code == EXIT_INPUT and "exists; pass --force" in r.output
    assert out.read_bytes() == before
    r = CliRunner().invoke(main, ["plot", str(path), "-o", str(out), "--episode", "1", "--force"])
    assert r.exit_code == EXIT_OK and "1 episodes" in r.output


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_chunk_compression_reads_back(tmp_path: Path, compression: str) -> None:
    path = tmp_path / f"{compression}.mcap"
    record(path, episodes=2, compression=compression)
    (first, second) = read_mcap_traces(path, signals=("x", "y"))
    assert np.array_equal(second.values, STATES[1, :2].T) and not first.warnings
    with pytest.raises(StlRecordError, match="unknown compression 'bz2'; expected one of zstd, lz4, none"):
        Recorder(tmp_path / "x.mcap", state=["x"], compression="bz2")
