"""``stlc.traces.cdr``: bound fields read from CDR bytes are the numbers the full ROS 2 decoder
(mcap-ros2-support) gives, whatever comes before them (strings, sequences, nested and fixed arrays,
alignment), in both byte orders; bytes the reader cannot follow raise ``Unreadable``."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from stlc.bindings import FieldPath
from stlc.traces.cdr import Unreadable, field_reader
from tests.support.foreign import POSE_STAMPED, pose

MIXED = "\n".join([
    "uint8 KIND_A=1", "string label", "bool flag", "int16[] counts", "float32[3] triple", "Inner inner",
    "Inner[] many", "string[] names", "uint64 big", "float64 value 0.5", "int8 small", "float64[<=4] tail",
    "=" * 80, "MSG: test_msgs/Inner", "uint8 tag", "float64 depth", "string note", "int32 level",
])
PATHS = ["flag", "counts[1]", "triple[2]", "inner.depth", "inner.level", "big", "value", "small", "tail[0]"]


def _message(rng: np.random.Generator, label: str, n: int) -> dict:
    inner = lambda: {"tag": int(rng.integers(0, 255)), "depth": float(rng.normal()), "note": "x" * int(rng.integers(0, 7)),  # noqa: E731
                     "level": int(rng.integers(-100, 100))}
    return {"label": label, "flag": bool(rng.integers(0, 2)), "counts": [int(v) for v in rng.integers(-9, 9, n + 2)],
            "triple": [float(v) for v in rng.normal(size=3).astype(np.float32)], "inner": inner(),
            "many": [inner() for _ in range(n)], "names": ["n" * k for k in range(n)], "big": int(rng.integers(0, 2**62)),
            "value": float(rng.normal()), "small": int(rng.integers(-128, 127)),
            "tail": [float(v) for v in rng.normal(size=1 + n % 4)]}


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=9), st.integers(0, 5), st.integers(0, 2**32 - 1))
def test_fields_after_strings_sequences_and_nested_messages(label: str, n: int, seed: int) -> None:
    encode = serialize_dynamic("test_msgs/Mixed", MIXED)["test_msgs/Mixed"]
    decode = generate_dynamic("test_msgs/Mixed", MIXED)["test_msgs/Mixed"]
    data = encode(_message(np.random.default_rng(seed), label, n))
    message = decode(data)
    read = field_reader("test_msgs/Mixed", MIXED, [FieldPath.parse(p) for p in PATHS])
    want = []
    for p in PATHS:
        value = message
        for step in FieldPath.parse(p).steps:
            value = value[step] if isinstance(step, int) else getattr(value, step)
        want.append(float(value))
    assert read(data) == tuple(want)
    for cut in (3, len(data) // 2):
        with pytest.raises(Unreadable):
            read(data[:cut])


def test_big_endian_messages_and_a_pose() -> None:
    encode = serialize_dynamic("geometry_msgs/msg/PoseStamped", POSE_STAMPED)["geometry_msgs/msg/PoseStamped"]
    data = encode(pose(1_700_000_000_123_456_789, 1.25, -3.5))
    read = field_reader("geometry_msgs/msg/PoseStamped", POSE_STAMPED,
                        [FieldPath.parse("pose.position.y"), FieldPath.parse("header.stamp.nanosec"),
                         FieldPath.parse("pose.orientation.w")])
    assert read(data) == (-3.5, 123456789.0, 1.0)
    # the same fields in big-endian CDR: header byte 1 is 0, every number swapped
    swapped = bytearray(data)
    swapped[1] = 0
    swapped[4:8] = data[4:8][::-1]  # sec (int32)
    swapped[8:12] = data[8:12][::-1]  # nanosec
    swapped[12:16] = data[12:16][::-1]  # the string's length
    start = 16 + int.from_bytes(data[12:16], "little")
    start += (-(start - 4)) % 8
    for k in range(start, len(data), 8):  # seven float64s
        swapped[k: k + 8] = data[k: k + 8][::-1]
    assert read(bytes(swapped)) == (-3.5, 123456789.0, 1.0)


def test_what_the_reader_does_not_follow_is_refused() -> None:
    with pytest.raises(Unreadable):
        field_reader("test_msgs/Mixed", MIXED, [FieldPath.parse("many[0].depth")])
    with pytest.raises(Unreadable):
        field_reader("test_msgs/Mixed", MIXED, [FieldPath.parse("label")])
    read = field_reader("test_msgs/Mixed", MIXED, [FieldPath.parse("counts[50]")])
    encode = serialize_dynamic("test_msgs/Mixed", MIXED)["test_msgs/Mixed"]
    with pytest.raises(Unreadable, match="past the end"):
        read(encode(_message(np.random.default_rng(0), "a", 2)))
