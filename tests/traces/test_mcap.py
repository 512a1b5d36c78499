"""Damaged MCAP files: every checksum is checked, a damaged chunk or attachment is named and left
out with what it held, everything else is still read, and no verdict changes silently."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from stlc.cli import EXIT_INPUT, EXIT_OK
from stlc.errors import StlError
from stlc.monitor.files import CheckJob, check_file
from stlc.traces.mcap import read_mcap_traces, read_recording
from tests.support import CS1, run
from tests.support.recordings import STATES, record


def _summary(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _flip(data: bytes, offset: int, mask: int = 0xFF) -> bytes:
    out = bytearray(data)
    out[offset] ^= mask
    return bytes(out)


def _results(path: Path) -> tuple[dict[str, float], list[str]]:
    notes: list[str] = []
    report = check_file(CheckJob(str(CS1), str(path)), warn=notes.append)
    return {r.label: r.robustness for r in report.results}, notes


@pytest.fixture(scope="module", params=["zstd", "none"])
def recording(tmp_path_factory, request) -> Path:
    """Five finished episodes; the writer flushes a chunk at the end of each. Uncompressed chunks
    have no decompressor to trip over: only their checksums tell damage from data."""
    path = tmp_path_factory.mktemp("mcap") / f"run-{request.param}.mcap"
    record(path, episodes=5, compression=request.param)
    return path


def test_a_damaged_chunk_is_named_and_only_its_episode_is_left_out(recording: Path, tmp_path: Path) -> None:
    chunks = sorted(_summary(recording).chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 5
    third = chunks[2]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(recording.read_bytes(), third.chunk_start_offset + third.chunk_length - 40))
    rec = read_recording(bad)
    assert rec.complete
    assert any(f"chunk 3 of {len(chunks)} (byte {third.chunk_start_offset}, log time" in w and "is damaged" in w
               for w in rec.warnings), rec.warnings
    whole, _ = _results(recording)
    damaged, notes = _results(bad)
    assert set(whole) - set(damaged) == {"episode 2"}  # the chunk held episode 2 (one chunk per episode)
    assert all(damaged[e] == whole[e] for e in damaged)  # the others read exactly as before
    assert any(f"chunk 3 of {len(chunks)} held no message of an episode that was read: the episodes recorded from "
               f"log time {third.message_start_time / 1e9:g} s to {third.message_end_time / 1e9:g} s are missing" in n
               for n in notes), notes
    r = run("check", str(CS1), str(bad))
    assert r.exit_code == EXIT_OK and f"{len(damaged)} of {len(damaged)} episodes satisfied" in r.output
    assert "chunk 3 of" in r.output


def test_a_damaged_summary_is_read_around(recording: Path, tmp_path: Path) -> None:
    data = recording.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(data, summary_start + 20))
    rec = read_recording(bad)
    assert any("the summary section is damaged (checksum mismatch)" in w for w in rec.warnings)
    assert _results(bad)[0] == _results(recording)[0]


def test_a_damaged_chunk_of_a_file_without_index(recording: Path, tmp_path: Path) -> None:
    """A killed run leaves no summary: the walk from the start skips the damaged chunk and reads on."""
    data = recording.read_bytes()
    chunks = sorted(_summary(recording).chunk_indexes, key=lambda c: c.chunk_start_offset)
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    bad = tmp_path / "bad.mcap"
    fourth = chunks[3]
    bad.write_bytes(_flip(data[:summary_start], fourth.chunk_start_offset + fourth.chunk_length - 40))
    rec = read_recording(bad)
    assert not rec.complete
    assert any(f"the chunk at byte {fourth.chunk_start_offset} (byte {fourth.chunk_start_offset}, log time" in w
               for w in rec.warnings), rec.warnings
    whole, _ = _results(recording)
    damaged, _ = _results(bad)
    assert 0 < len(whole) - len(damaged) <= 2 and all(damaged[e] == whole[e] for e in damaged)
    assert "episode 4" in damaged  # the episode after the damage is still read


def test_a_damaged_attachment_is_left_out_and_the_plot_still_draws(recording: Path, tmp_path: Path) -> None:
    (index,) = [a for a in _summary(recording).attachment_indexes if a.name == "scenario.json"]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(recording.read_bytes(), index.offset + index.length - 10))
    rec = read_recording(bad)
    assert "scenario.json" not in rec.attachments and "spec.stl" in rec.attachments
    assert any(f"attachment 'scenario.json' (byte {index.offset}) is damaged: checksum mismatch" in w
               for w in rec.warnings)
    r = run("plot", str(bad), "-o", str(tmp_path / "fig.png"))
    assert r.exit_code == EXIT_OK and "attachment 'scenario.json'" in r.output


def _stlc_file(path: Path, scenario: object) -> None:
    """An stlc-style file written with plain mcap calls, with ``scenario`` as its scenario attachment."""
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.add_metadata("stlc", {"version": "0", "dt": "0.5"})
        writer.add_attachment(0, 0, "scenario.json", "application/json", json.dumps(scenario).encode())
        schema = writer.register_schema("s", "jsonschema", b"{}")
        state = writer.register_channel("/stlc/state", "json", schema)
        episode = writer.register_channel("/stlc/episode", "json", schema)
        for k in range(21):
            message = {"episode": 0, "step": k, "x": float(STATES[0, 0, k]), "y": float(STATES[0, 1, k])}
            writer.add_message(state, log_time=k * 500_000_000, data=json.dumps(message).encode(),
                               publish_time=k * 500_000_000)
        summary = {"episode": 0, "steps": 20, "obstacles": [{"center": "here"}], "robustness": {"standard": "x"}}
        writer.add_message(episode, log_time=20 * 500_000_000, data=json.dumps(summary).encode(),
                           publish_time=20 * 500_000_000)
        writer.finish()


@pytest.mark.parametrize("scenario, problem", [
    ({"regions": [{"name": "A"}]}, "regions[0] has no 'box' of four finite numbers"),
    ({"regions": [{"box": [0, 1, "a", 2]}], "safe_set": {"center": [0]}, "workspace": [0, 10]},
     "'safe_set' is not a disc"),
    ({"regions": {"A": 1}}, "'regions' is not a list"),
    ([1, 2], "the scenario attachment is not a JSON object"),
])
def test_a_malformed_scenario_attachment_is_drawn_around(tmp_path: Path, scenario, problem: str) -> None:
    path = tmp_path / "odd.mcap"
    _stlc_file(path, scenario)
    r = run("plot", str(path), "-o", str(tmp_path / "fig.png"))
    assert r.exit_code == EXIT_OK and problem in r.output, r.output
    assert (tmp_path / "fig.png").stat().st_size > 1000


def test_a_foreign_trace_stops_where_a_damaged_chunk_begins(tmp_path: Path) -> None:
    path = tmp_path / "odom.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=400)
        writer.start()
        channel = writer.register_channel("/odom", "json", writer.register_schema("o", "jsonschema", b"{}"))
        for k in range(40):
            writer.add_message(channel, log_time=k * 100_000_000, publish_time=k * 100_000_000,
                               data=json.dumps({"x": float(k), "y": 1.0}).encode())
        writer.finish()
    chunks = sorted(_summary(path).chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunks[len(chunks) // 2]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(path.read_bytes(), middle.chunk_start_offset + middle.chunk_length - 20))
    (trace,) = read_mcap_traces(bad, signals=("x", "y"))
    cut = middle.message_start_time
    assert np.array_equal(trace.values[:, 0], [float(k) for k in range(40) if k * 100_000_000 < cut])
    assert any(f"is read up to log time {cut / 1e9:g} s, where a damaged chunk begins" in w for w in trace.warnings)
    first = chunks[0]
    bad.write_bytes(_flip(path.read_bytes(), first.chunk_start_offset + first.chunk_length - 20))
    r = run("check", str(CS1), str(bad))
    assert r.exit_code == EXIT_INPUT and "its first messages were in a damaged chunk" in r.output
    assert "the file is damaged; chunk 1 of" in r.output


def test_non_finite_and_oversized_numbers_in_messages_are_refused(tmp_path: Path) -> None:
    for value, message in (("NaN", "x is nan"), ("1" + "0" * 400, "x is inf"), ('"a"', "lacks a number for x")):
        path = tmp_path / "odd.mcap"
        with open(path, "wb") as f:
            writer = Writer(f)
            writer.start()
            channel = writer.register_channel("/a", "json", writer.register_schema("o", "jsonschema", b"{}"))
            for k in range(25):
                text = value if k == 5 else "0.5"
                writer.add_message(channel, log_time=k * 10**8, publish_time=k * 10**8,
                                   data=f'{{"x": {text}, "y": 1}}'.encode())
            writer.finish()
        r = run("check", str(CS1), str(path))
        assert r.exit_code == EXIT_INPUT and "topic '/a', time 0.5 s" in r.output and message in r.output, r.output


def _state_bytes(path: Path, data: bytes) -> list[int]:
    """Offsets of the bytes of the state messages' payloads where the file holds them as they are
    (uncompressed chunks): the bytes whose silent change would change a verdict."""
    offsets: list[int] = []
    for _, payload in read_recording(path).raw["/stlc/state"]:
        at = data.find(payload)
        if at >= 0:
            offsets.extend(range(at, at + len(payload)))
    return offsets


@settings(max_examples=80, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.sampled_from([1 << b for b in range(8)] + [255]),
                                st.booleans()), min_size=1, max_size=3),
       cut=st.booleans())
def test_corruption_never_changes_a_verdict_silently(recording: Path, tmp_path: Path, flips, cut: bool) -> None:
    """Any few flipped bytes (anywhere, or in the states' own bytes; in a complete file or one
    without its index): an episode that is read has exactly the samples that were written (so its
    verdict cannot change), and an episode that is not read is accounted for by a warning."""
    data = recording.read_bytes()
    states = _state_bytes(recording, data)
    if cut:
        data = data[:struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]]
        states = [i for i in states if i < len(data)]
    whole = {t.label: t.values for t in read_mcap_traces(recording, signals=("x", "y"))}
    for where, mask, in_states in flips:
        offset = states[int(where * len(states))] if in_states and states else 8 + int(where * (len(data) - 8))
        data = _flip(data, offset, mask)
    bad = tmp_path / "fuzzed.mcap"
    bad.write_bytes(data)
    try:
        traces = read_mcap_traces(bad, signals=("x", "y"))
    except StlError:
        return  # refused with a clear error (exit 2): nothing passed for what it is not
    notes = [n for t in traces for n in t.warnings]
    read = {t.label: t.values for t in traces}
    assert set(read) <= set(whole)
    assert all(np.array_equal(read[e], whole[e]) for e in read), (flips, notes)  # every sample as written
    if set(read) != set(whole):
        assert any("damaged" in n or "truncated" in n or "left out" in n for n in notes), notes
    try:
        _results(bad)  # and the check itself ends in a verdict or a clear error
    except StlError:
        pass


def test_a_length_field_beyond_any_size_is_damage(recording: Path, tmp_path: Path) -> None:
    """An attachment whose data length reads as 2^64 - 1 (a file without index, read from the start)."""
    data = recording.read_bytes()
    data = data[:struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]]
    (index,) = [a for a in _summary(recording).attachment_indexes if a.name == "spec.stl"]
    at = index.offset + 9 + 16 + 4 + len("spec.stl") + 4 + len("text/plain")  # its data_length field
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:at] + b"\xff" * 8 + data[at + 8:])
    rec = read_recording(bad)
    assert "spec.stl" not in rec.attachments and "scenario.json" in rec.attachments
    assert any(f"the attachment record (byte {index.offset}) is damaged: its attachment record does not parse"
               in w for w in rec.warnings), rec.warnings
    assert _results(bad)[0] == _results(recording)[0]
