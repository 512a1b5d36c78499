"""Recordings stlc did not write: ROS 2, protobuf and ROS 1 MCAP files written with the mcap
project's writers; signals bound to fields, several topics aligned by zero-order hold, and each
kind of bad binding a clear exit-2 error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from stlc.bindings import parse_binding
from stlc.cli import EXIT_INPUT, EXIT_OK, EXIT_VIOLATED
from stlc.errors import StlError
from stlc.traces.mcap import read_mcap_traces
from stlc.traces.topics import read_topics
from tests.support import run
from tests.support.foreign import SCAN, pose, write_protobuf, write_ros1, write_ros2

MS = 1_000_000


def _spec(tmp_path: Path, text: str, name: str = "spec.stl") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.fixture
def poses(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    """30 PoseStamped messages at 10 Hz on /robot/pose; header stamps 7 ms after the log times."""
    x = 0.2 + 0.1 * np.arange(30)
    y = 1.0 + 0.05 * np.arange(30)
    path = tmp_path / "bag.mcap"
    write_ros2(path, {"/robot/pose": [(k * 100 * MS, pose(k * 100 * MS, x[k], y[k], k * 100 * MS + 7 * MS))
                                      for k in range(30)]})
    return path, x, y


def test_a_ros2_bag_is_checked_through_bindings(poses, tmp_path: Path) -> None:
    path, x, y = poses
    spec = _spec(tmp_path, 'signal x from "/robot/pose:pose.position.x"\nsignal y\n'
                           "spec safe = always[0, 10] (x >= 0 and y > 0.5)\n")
    r = run("check", spec, str(path), "--signal", "y=/robot/pose:pose.position.y", "--json")
    assert r.exit_code == EXIT_OK, r.output
    out = json.loads(r.stdout)
    assert out["samples"] == 30
    assert out["robustness"] == pytest.approx(min(np.min(x[:11]), np.min(y[:11] - 0.5)))
    (trace,) = read_mcap_traces(path, signals=("x", "y"), bindings={
        "x": parse_binding("x=/robot/pose:pose.position.x"), "y": parse_binding("y=/robot/pose:pose.position.y")})
    assert np.array_equal(trace.values, np.stack([x, y], axis=1))
    assert np.array_equal(trace.time, np.arange(30) * 100 * MS / 1e9)


def test_an_ambiguous_field_is_an_error_that_lists_the_candidates(poses, tmp_path: Path) -> None:
    path, _, _ = poses
    spec = _spec(tmp_path, "signal x, y\nspec p = always[0, 3] y > 0\n")
    r = run("check", spec, str(path))
    assert r.exit_code == EXIT_INPUT
    assert "signal 'y' matches 2 fields: /robot/pose:pose.position.y, /robot/pose:pose.orientation.y" in r.output
    assert "--signal y=TOPIC:FIELD.PATH" in r.output and "Traceback" not in r.output


def test_time_from_the_log_the_publisher_or_the_header(poses) -> None:
    path, x, _ = poses
    bindings = {"x": parse_binding("x=/robot/pose:pose.position.x")}
    # seconds from the trace's start, from integer nanoseconds; the start's stamp in start_ns
    traces = {source: read_topics(path, ("x",), bindings, **({"time": source} if source != "log" else {}))
              for source in ("log", "publish", "header")}
    log, publish, header = (traces[s].time for s in ("log", "publish", "header"))
    assert [traces[s].start_ns for s in ("log", "publish", "header")] == [0, 1000, 7 * MS]
    k = np.arange(30)
    assert np.array_equal(log, k * 100 * MS / 1e9)
    assert np.array_equal(publish, k * 100 * MS / 1e9)
    assert np.array_equal(header, k * 100 * MS / 1e9)


def test_protobuf_fields_arrays_and_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "odom.mcap"
    write_protobuf(path, [(k * 50 * MS, 0.5 * k, -1.0, [1.0, 2.0 + k]) for k in range(8)], stamp_offset_ns=3 * MS)
    trace = read_topics(path, ("x", "r"), {"r": parse_binding("r=/odom:ranges[1]")}, time="header")
    assert np.array_equal(trace.values[:, 0], 0.5 * np.arange(8))
    assert np.array_equal(trace.values[:, 1], 2.0 + np.arange(8))
    assert np.array_equal(trace.time, np.arange(8) * 50 * MS / 1e9) and trace.start_ns == 3 * MS
    spec = _spec(tmp_path, "signal x, r\nspec p = eventually[0, 7] r - x > 6\n")
    r = run("check", spec, str(path), "--signal", "r=/odom:ranges[1]", "--json")
    assert r.exit_code == EXIT_VIOLATED and json.loads(r.stdout)["robustness"] == pytest.approx(-0.5)


def test_ros1_messages(tmp_path: Path) -> None:
    path = tmp_path / "ros1.mcap"
    write_ros1(path, [(k * 100 * MS, float(k), 2.0) for k in range(5)])
    trace = read_topics(path, ("x", "y"))
    assert np.array_equal(trace.values, [[k, 2.0] for k in range(5)])


def test_array_elements_of_a_ros2_message(tmp_path: Path) -> None:
    path = tmp_path / "scan.mcap"
    write_ros2(path, {"/scan": [(k * 100 * MS, {"angle_min": 0.5, "ranges": [1.0, 2.0 * k]}) for k in range(3)]},
               types={"/scan": ("sensor_msgs/msg/LaserScan", SCAN)})
    trace = read_topics(path, ("d",), {"d": parse_binding("d=/scan:ranges[1]")})
    assert np.array_equal(trace.values[:, 0], [0.0, 2.0, 4.0])
    with pytest.raises(StlError, match=r"no number at ranges\[5\] \(index 5 is past the end of an array of 2\)"):
        read_topics(path, ("d",), {"d": parse_binding("d=/scan:ranges[5]")})


def _json_topics(path: Path, topics: dict[str, list[tuple[int, dict]]], encoding: str = "json") -> None:
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        ids = {t: writer.register_channel(t, encoding, writer.register_schema(t, "jsonschema", b"{}")) for t in topics}
        for ns, t, m in sorted((ns, t, m) for t, ms in topics.items() for ns, m in ms):
            writer.add_message(ids[t], log_time=ns, publish_time=ns, data=json.dumps(m).encode())
        writer.finish()


def test_two_topics_at_different_rates_are_aligned_by_zero_order_hold(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    _json_topics(path, {"/a": [(k * 100 * MS, {"x": float(k + 1)}) for k in range(5)],  # 0..400 ms: x = 1..5
                        "/b": [(150 * MS, {"y": 10.0}), (350 * MS, {"y": 20.0})]})
    # The trace starts at 150 ms, when y has its first value; then at every stamp of either topic.
    trace = read_topics(path, ("x", "y"))
    assert np.array_equal(trace.time * 1e3, [0, 50, 150, 200, 250]) and trace.start_ns == 150 * MS  # from the start
    assert np.array_equal(trace.values, [[2, 10], [3, 10], [4, 10], [4, 20], [5, 20]])
    with pytest.raises(StlError, match=r"--rate 1e\+09 over the 0.25 s the signals span gives 250,000,001 samples"):
        read_topics(path, ("x", "y"), rate=1e9)
    grid = read_topics(path, ("x", "y"), rate=10.0)  # every 100 ms from 150 ms to the last stamp
    assert np.array_equal(grid.time * 1e3, [0, 100, 200])  # from the start, 150 ms
    assert np.array_equal(grid.values, [[2, 10], [3, 10], [4, 20]])
    assert any("starts at log time 0.15 s" in w and "'y' from /b" in w for w in trace.warnings)
    spec = _spec(tmp_path, "signal x, y\nspec p = always[0, 4] y - x > 5\n")
    r = run("check", spec, str(path), "--json")
    assert r.exit_code == EXIT_OK and json.loads(r.stdout)["robustness"] == 1.0, r.output  # min(8,7,6,16,15) - 5


@pytest.mark.parametrize("args, message", [
    (("--signal", "x"), "'x' is not a binding; expected NAME=TOPIC:FIELD.PATH"),
    (("--signal", "x=/robot/pose:pose..x"), "'pose..x' is not a field path"),
    (("--signal", "q=/robot/pose:pose.position.x"), "binds 'q', which is not a signal of"),
    (("--signal", "x=/nowhere:x"), "has no topic '/nowhere'; it has: /robot/pose "
                                   "(geometry_msgs/msg/PoseStamped): header.stamp.sec"),
    (("--signal", "x=/robot/pose:pose.position.w"), "its messages have no number at pose.position.w (no such "
                                                    "field); topic '/robot/pose' has: header.stamp.sec"),
    (("--signal", "x=/robot/pose:header.frame_id"), "no number at header.frame_id (not a number)"),
    (("--signal", "x=/robot/pose:pose.position.x", "--episode", "1"), "cannot be combined with signal bindings"),
    (("--topic", "/elsewhere"), "no topic '/elsewhere' in the file"),
])
def test_bad_bindings_are_exit_2_errors_that_say_what_is_wrong(poses, tmp_path: Path, args, message) -> None:
    path, _, _ = poses
    spec = _spec(tmp_path, "signal x\nspec p = always[0, 3] x > 0\n")
    r = run("check", spec, str(path), *args)
    assert r.exit_code == EXIT_INPUT and message in r.output, r.output
    assert "Traceback" not in r.output


def test_a_header_time_where_messages_have_none(tmp_path: Path) -> None:
    path = tmp_path / "ros1.mcap"
    write_ros1(path, [(k * 100 * MS, float(k), 2.0) for k in range(5)])
    spec = _spec(tmp_path, "signal x\nspec p = always[0, 3] x >= 0\n")
    r = run("check", spec, str(path), "--time", "header")
    assert r.exit_code == EXIT_INPUT and "has no time stamp of its own (header.stamp or timestamp)" in r.output


def test_options_for_recordings_are_refused_for_csv(tmp_path: Path) -> None:
    trace = tmp_path / "t.csv"
    trace.write_text("x\n1\n2\n3\n4\n")
    spec = _spec(tmp_path, 'signal x from "/a:b"\nspec p = always[0, 3] x > 0\n')
    assert run("check", spec, str(trace)).exit_code == EXIT_OK  # a spec's bindings are for recordings only
    r = run("check", spec, str(trace), "--time", "header")
    assert r.exit_code == EXIT_INPUT and "--time apply to MCAP recordings" in r.output
    r = run("check", spec, str(trace), "--rate", "10")  # resampling needs time stamps
    assert r.exit_code == EXIT_INPUT and "--rate: the trace has no time stamps to resample" in r.output


def test_a_topic_stlc_cannot_decode_is_named_when_bound(tmp_path: Path) -> None:
    path = tmp_path / "odd.mcap"
    _json_topics(path, {"/fb": [(0, {"x": 1.0})]}, encoding="flatbuffer")
    spec = _spec(tmp_path, 'signal x from "/fb:x"\nspec p = x > 0\n')
    r = run("check", spec, str(path))
    assert r.exit_code == EXIT_INPUT
    assert "topic '/fb' cannot be read: stlc cannot decode its encoding 'flatbuffer'" in r.output


def test_a_malformed_binding_in_a_spec_file_is_an_error_at_its_string(tmp_path: Path) -> None:
    spec = _spec(tmp_path, 'signal x, y from "/odom:pose.x"\nspec p = x > 0\n')
    r = run("check", spec, str(tmp_path / "any.mcap"))
    assert r.exit_code == EXIT_INPUT and "spec.stl:1:18: error: '/odom:pose.x' names one field, but 2 signals" in r.output


def test_a_damaged_chunk_cuts_the_signals_where_it_begins(tmp_path: Path) -> None:
    path = tmp_path / "bag.mcap"
    write_ros2(path, {"/robot/pose": [(k * 100 * MS, pose(k * 100 * MS, float(k), 1.0)) for k in range(60)]},
               chunk_size=2000)
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[middle.chunk_start_offset + middle.chunk_length - 20] ^= 0xFF
    path.write_bytes(bytes(data))
    trace = read_topics(path, ("x",), {"x": parse_binding("x=/robot/pose:pose.position.x")})
    cut = middle.message_start_time
    assert np.array_equal(trace.values[:, 0], [float(k) for k in range(60) if k * 100 * MS < cut])
    assert any("the signals are read up to log time" in w for w in trace.warnings)


def test_plot_draws_a_recording_without_episodes_against_a_spec(poses, tmp_path: Path) -> None:
    path, _, _ = poses
    spec = _spec(tmp_path, 'signal x from "/robot/pose:pose.position.x"\nspec p = always (x > 0.5)\n')
    figure = tmp_path / "fig.png"
    r = run("plot", str(path), "-o", str(figure))
    assert r.exit_code == EXIT_INPUT and "not an stlc recording" in r.output and "--check SPEC.stl" in r.output
    r = run("plot", str(path), "-o", str(figure), "--check", spec)
    assert r.exit_code == EXIT_OK and "wrote" in r.output and figure.stat().st_size > 10_000, r.output
    r = run("plot", str(path), "-o", str(figure), "--check", spec)
    assert r.exit_code == EXIT_INPUT and "exists; pass --force" in r.output


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bag") / "bag.mcap"
    write_ros2(path, {"/robot/pose": [(k * 100 * MS, pose(k * 100 * MS, 0.1 * k, 1.0)) for k in range(40)]},
               chunk_size=1500)
    return path


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.sampled_from([1 << b for b in range(8)])),
                      min_size=1, max_size=3), cut=st.floats(0.2, 1.0))
def test_a_damaged_ros2_bag_never_changes_a_trace_silently(small_bag: Path, tmp_path: Path, flips, cut) -> None:
    """Flipped bytes anywhere and a cut anywhere: the read either fails with a clear error, or gives
    the samples as written (a prefix of them, with a warning, when damage cut it short)."""
    data = bytearray(small_bag.read_bytes())
    for where, mask in flips:
        data[8 + int(where * (len(data) - 8))] ^= mask
    data = data[: max(9, int(cut * len(data)))]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    binding = {"x": parse_binding("x=/robot/pose:pose.position.x")}
    whole = read_topics(small_bag, ("x",), binding).values[:, 0]
    try:
        trace = read_topics(bad, ("x",), binding)
    except StlError:
        return
    got = trace.values[:, 0]
    assert np.array_equal(got, whole[: got.size]), (flips, cut, trace.warnings)
    if got.size < whole.size:
        assert trace.warnings, (flips, cut)


def test_an_stlc_recording_is_read_by_episode_whatever_the_spec_binds(tmp_path: Path) -> None:
    from tests.support.recordings import record

    path = tmp_path / "run.mcap"
    record(path, episodes=2)
    spec = _spec(tmp_path, 'signal x from "/robot/pose:pose.position.x"\nspec s = always[0, 3] x > -100\n')
    r = run("check", spec, str(path))
    assert r.exit_code == EXIT_OK and "2 of 2 episodes satisfied" in r.output, r.output
    r = run("check", spec, str(path), "--signal", "x=/stlc/state:x")
    assert r.exit_code == EXIT_INPUT and "--signal is for other tools' recordings; this is an stlc recording" in r.output


def test_a_message_that_does_not_decode_is_an_error_only_for_the_signals_that_read_it(tmp_path: Path) -> None:
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        a = writer.register_channel("/a", "json", writer.register_schema("a", "jsonschema", b"{}"))
        b = writer.register_channel("/b", "json", writer.register_schema("b", "jsonschema", b"{}"))
        for k in range(6):
            writer.add_message(a, log_time=k * MS, publish_time=k * MS, data=b'{"x": 1.0}')
            writer.add_message(b, log_time=k * MS, publish_time=k * MS, data=b'{"y": 2.0}' if k != 3 else b"{oops")
        writer.finish()
    assert read_topics(path, ("x",)).samples == 6
    with pytest.raises(StlError, match=r"signal 'y' \(/b:y\): message 4 of the topic \(log time 0.003 s\) cannot be "
                                       r"decoded as 'b': not valid JSON"):
        read_topics(path, ("x", "y"))


def test_the_example_robot_bag_against_numpy_on_the_mcap_readers_own_decoding() -> None:
    """specs/robot_bag.stl on examples/robot_bag.mcap, against the same values computed here from the
    messages as the mcap library itself decodes them (its reader, not stlc's)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from tests.support import ROOT

    bag, spec = ROOT / "examples" / "robot_bag.mcap", ROOT / "specs" / "robot_bag.stl"
    stamps, x, y, vt, v = [], [], [], [], []
    with open(bag, "rb") as f:
        for _, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/robot/pose":
                stamps.append(message.log_time)
                x.append(decoded.pose.position.x)
                y.append(decoded.pose.position.y)
            else:
                vt.append(message.log_time)
                v.append(decoded.voltage)
    x, y, v = np.array(x), np.array(y), np.array(v)
    held = v[np.searchsorted(vt, stamps, side="right") - 1]  # zero-order hold onto the pose's stamps
    corridor = float(np.min(np.minimum(0.5 - np.abs(y), held - 9.5)))
    out = json.loads(run("check", str(spec), str(bag), "--spec", "corridor", "--json").stdout)
    assert out["robustness"] == pytest.approx(corridor, abs=1e-12) and out["satisfied"]
    # steady reads v alone: its trace is the 1 Hz battery topic; 10 s is 10 of its samples
    steady = min(max(12 - v[t], float(np.min(v[t:t + 11] - 11.5))) for t in range(len(v) - 10))
    r = run("check", str(spec), str(bag), "--spec", "steady", "--json")
    assert r.exit_code == EXIT_VIOLATED and json.loads(r.stdout)["robustness"] == pytest.approx(steady, abs=1e-12)


def test_a_topic_recorded_from_two_publishers_is_read_from_both_channels(tmp_path: Path) -> None:
    """ROS 1 bags converted to MCAP have a channel per connection: one topic, several channels."""
    path = tmp_path / "two.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("p", "jsonschema", b"{}")
        first, second = (writer.register_channel("/pose", "json", schema) for _ in range(2))
        for k in range(6):
            writer.add_message(first if k % 2 else second, log_time=k * MS, publish_time=k * MS,
                               data=json.dumps({"x": float(k)}).encode())
        writer.finish()
    trace = read_topics(path, ("x",))
    assert trace.values[:, 0].tolist() == [0, 1, 2, 3, 4, 5]
    bound = read_topics(path, ("x",), {"x": parse_binding("x=/pose:x")})
    assert bound.values[:, 0].tolist() == [0, 1, 2, 3, 4, 5]


def test_a_bound_topic_lost_to_damage_names_the_damage(tmp_path: Path) -> None:
    """A bag cut inside its only chunk keeps no message: the error says the file is damaged (it
    said only "no topic '/pose'; it has: no topics")."""
    path = tmp_path / "cut.mcap"
    write_ros2(path, {"/pose": [(k * 10**8, pose(k * 10**8, 0.1 * k, 0.0)) for k in range(50)]})
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) * 3 // 10])
    with pytest.raises(StlError, match=r"no topic '/pose'.*The file is damaged: .*truncated"):
        read_mcap_traces(path, signals=("x",), bindings={"x": parse_binding("x=/pose:pose.position.x")})


def test_ros2_messages_after_the_first_are_read_from_their_bytes(tmp_path: Path, monkeypatch) -> None:
    """The CDR reader (``stlc.traces.cdr``) reads the bound fields of every message after a channel's
    first, which the decoder reads (and checks the reader against); the values are the decoder's."""
    import stlc.traces.topics as topics

    path = tmp_path / "poses.mcap"
    rng = np.random.default_rng(3)
    write_ros2(path, {"/pose": [(k * 10**8, pose(k * 10**8, float(rng.normal()), float(rng.normal())))
                                for k in range(40)]})
    bindings = {"x": parse_binding("x=/pose:pose.position.x"), "y": parse_binding("y=/pose:pose.position.y")}
    fast = read_topics(path, ("x", "y"), bindings)
    decoded = []
    real = topics._decode
    monkeypatch.setattr(topics, "_decode", lambda ch, record: decoded.append(1) or real(ch, record))
    read_topics(path, ("x", "y"), bindings)
    assert len(decoded) == 1
    monkeypatch.setattr(topics, "_checked_reader", lambda ch, record: None)  # every message decoded
    slow = read_topics(path, ("x", "y"), bindings)
    assert len(decoded) == 41 and np.array_equal(fast.values, slow.values) and np.array_equal(fast.time, slow.time)
