"""Many recordings and specs in one call (``stlc.monitor.fleet``, ``stlc check PATH...``): every row
is the answer of checking that recording alone, in the recordings' order, on one process, two, or Ray;
a recording that cannot be read is a row, never the end of the batch."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

import stlc
from stlc.monitor.fleet import ERROR, CheckRow, check_files, expand_paths, worst_exit
from stlc.monitor.files import CheckJob, check_file
from tests.support import CS1, run
from tests.support.foreign import pose, write_ros2
from tests.support.recordings import record

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "examples" / "cs1_reference.csv"

BAG_SPEC = """signal x in [-10, 10] from "/pose:pose.position.x"
signal y in [-10, 10] from "/pose:pose.position.y"
spec near = always x < 5
spec far = eventually[0, 3s] x > 3
spec wide = always (abs(y) < 2)
"""


def _bag(path: Path, seed: int, violate: bool) -> None:
    """A ROS 2 bag of 4 s at 10 Hz with jittered stamps (x rises past 5 when ``violate``)."""
    rng = np.random.default_rng(seed)
    stamps = np.cumsum(rng.uniform(0.08, 0.12, 40)) * 1e9
    xs = np.linspace(0, 6 if violate else 4, 40)
    write_ros2(path, {"/pose": [(int(ns), pose(int(ns), float(x), float(rng.uniform(-1, 1))))
                                for ns, x in zip(stamps, xs)]})


@pytest.fixture()
def fleet(tmp_path: Path) -> Path:
    """Bags, CSV files and broken files in nested directories."""
    (tmp_path / "day1" / "robot1").mkdir(parents=True)
    (tmp_path / "day2").mkdir()
    for i, violate in enumerate([False, True, False]):
        _bag(tmp_path / "day1" / "robot1" / f"run{i}.mcap", i, violate)
    _bag(tmp_path / "day2" / "run3.mcap", 3, True)
    whole = (tmp_path / "day2" / "run3.mcap").read_bytes()
    (tmp_path / "day2" / "truncated.mcap").write_bytes(whole[: len(whole) // 2])
    (tmp_path / "day2" / "junk.mcap").write_bytes(b"not an mcap file at all")
    (tmp_path / "day2" / "notes.txt").write_text("not a recording")
    (tmp_path / "spec.stl").write_text(BAG_SPEC)
    return tmp_path


def _alone(spec_file: Path, path: str, spec: str, **options) -> list[tuple]:
    """The rows of checking one recording against one spec by ``check_file`` (errors: one row)."""
    try:
        report = check_file(CheckJob(str(spec_file), path, spec, **options))
    except stlc.StlError:
        return [(path, spec, None, ERROR, None, None)]
    return [(path, spec, r.label, r.verdict, r.lower, r.upper) for r in report.results]


def _key(row: CheckRow) -> tuple:
    return row.file, row.spec, row.episode, row.verdict, row.lower, row.upper


def test_directories_and_globs_expand_to_recordings_in_order(fleet: Path) -> None:
    found = expand_paths([str(fleet)])
    assert [Path(p).relative_to(fleet).as_posix() for p in found] == [
        "day1/robot1/run0.mcap", "day1/robot1/run1.mcap", "day1/robot1/run2.mcap", "day2/junk.mcap",
        "day2/run3.mcap", "day2/truncated.mcap"]
    assert expand_paths([str(fleet / "**" / "run*.mcap")]) == [p for p in found if Path(p).name.startswith("run")]
    assert expand_paths([str(fleet / "missing.mcap")]) == [str(fleet / "missing.mcap")]  # its row says so


@pytest.mark.parametrize("workers", [1, 2])
def test_every_row_is_the_recording_checked_alone(fleet: Path, workers: int) -> None:
    spec_file = fleet / "spec.stl"
    paths = expand_paths([str(fleet)]) + [str(fleet / "missing.mcap")]
    rows = list(check_files(str(spec_file), [str(fleet), str(fleet / "missing.mcap")], specs=["all"],
                            workers=workers))
    want = [r for p in paths for s in ("near", "far", "wide") for r in _alone(spec_file, p, s)]
    assert [_key(r) for r in rows] == want
    verdicts = {(Path(r.file).name, r.spec): r.verdict for r in rows}
    assert verdicts[("run0.mcap", "near")] == "satisfied" and verdicts[("run1.mcap", "far")] == "satisfied"
    assert {verdicts[("junk.mcap", s)] for s in ("near", "far", "wide")} == {ERROR}
    errors = [r for r in rows if r.verdict == ERROR]
    assert all(r.error and r.file in r.error for r in errors)  # the message names the recording
    truncated = [r for r in rows if r.file.endswith("truncated.mcap")]
    assert len(truncated) == 3 and all(any("truncated or damaged" in w for w in r.warnings) for r in truncated)
    assert worst_exit(rows) == 2


def test_rows_carry_where_the_verdict_is_decided_and_the_duration(fleet: Path) -> None:
    (row,) = check_files(str(fleet / "spec.stl"), [str(fleet / "day1" / "robot1" / "run1.mcap")], specs=["near"])
    assert row.verdict == "violated" and row.predicate == "x < 5" and row.step is not None
    assert row.time is not None and 0 < row.duration < 5 and row.samples == 40
    assert json.loads(json.dumps(row.to_json()))["verdict"] == "violated"


def test_several_episodes_of_an_stlc_recording_are_rows(tmp_path: Path) -> None:
    path = tmp_path / "episodes.mcap"
    record(path, episodes=3)
    rows = list(check_files(str(CS1), [str(path), str(REFERENCE)]))
    assert [r.episode for r in rows] == ["episode 0", "episode 1", "episode 2", None]
    assert [_key(r) for r in rows] == [*_alone(CS1, str(path), "phi1"), *_alone(CS1, str(REFERENCE), "phi1")]


def test_the_spec_files_own_errors_stop_the_batch_before_any_recording(fleet: Path) -> None:
    with pytest.raises(stlc.StlError, match="no spec 'nope'|unknown spec 'nope'|nope"):
        list(check_files(str(fleet / "spec.stl"), [str(fleet)], specs=["nope"]))
    with pytest.raises(stlc.StlError, match="--signal"):
        list(check_files(str(fleet / "spec.stl"), [str(fleet)], specs=["all"], bindings=("speed=/pose:pose.position.x",)))
    with pytest.raises(stlc.StlError, match="no recordings"):
        list(check_files(str(fleet / "spec.stl"), [str(fleet / "day2" / "*.bag")], specs=["all"]))


def test_the_command_prints_rows_writes_a_report_and_exits_with_the_worst(fleet: Path) -> None:
    spec = str(fleet / "spec.stl")
    report = fleet / "day1" / "report.csv"  # inside a directory being checked: not read as a recording
    r = run("check", spec, str(fleet / "day1"), "--spec", "near", "--spec", "far", "--report", str(report))
    assert r.exit_code == 1, r.output  # run1 violates 'near'; nothing is an error
    lines = r.stdout.splitlines()
    assert len(lines) == 6 and all(len(line.split("\t")) == 6 for line in lines)
    assert "3 recordings, 6 rows" in r.stderr
    table = list(csv.DictReader(report.open()))
    assert [(Path(t["file"]).name, t["spec"], t["verdict"]) for t in table] == [
        (Path(line.split("\t")[0]).name, line.split("\t")[2], line.split("\t")[3]) for line in lines]
    again = run("check", spec, str(fleet / "day1"), "--report", str(report), "--spec", "near")
    assert again.exit_code == 2 and "exists; pass --force" in again.stderr
    assert run("check", spec, str(fleet / "day1"), "--spec", "near", "--report", str(report),
               "--force").exit_code == 1
    report.unlink()  # without --report it is one more .csv file of the directory
    rows = [json.loads(line) for line in run("check", spec, str(fleet), "--spec", "all", "--json").stdout.splitlines()]
    assert len(rows) == 18 and {r["verdict"] for r in rows} >= {"satisfied", "violated", ERROR}


def test_one_recording_and_one_spec_keep_the_single_answer(fleet: Path) -> None:
    r = run("check", str(CS1), str(REFERENCE))
    assert r.exit_code == 0 and r.stdout.startswith("phi1: satisfied, robustness 0.0885145")


def test_ray_checks_the_same_rows(fleet: Path) -> None:
    pytest.importorskip("ray", reason="the optional Ray extra (CI installs it)")
    spec = str(fleet / "spec.stl")
    alone = [_key(r) for r in check_files(spec, [str(fleet)], specs=["all"])]
    cwd = os.getcwd()
    try:
        os.chdir(fleet)  # relative paths: the actors read the same files, the rows name them as given
        rows = list(check_files(spec, ["day1", "day2"], specs=["all"], ray="local", workers=2))
    finally:
        os.chdir(cwd)
    assert [(str(fleet / r.file), *_key(r)[1:]) for r in rows] == alone
