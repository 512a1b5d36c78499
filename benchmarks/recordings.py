"""Reading robot recordings: ``stlc check``'s reader against the mcap library's own decoding loop.

    python benchmarks/recordings.py [--messages 1000000] [--out benchmarks/results/recordings.md]

A ROS 2 bag as rosbag2 writes it (CDR, written with mcap-ros2-support): geometry_msgs/PoseStamped
on /robot/pose at 100 Hz (``--messages`` of them), a battery voltage on /battery at 10 Hz, and
10 kB camera frames on /camera at 1 Hz that no signal reads. Each reader runs in a fresh process
(time, and how much its peak resident memory grows while reading):

- ``stlc``: ``read_topics`` with x, y bound to the pose and v to the voltage: every checksum
  checked, only the two bound topics decoded, aligned by zero-order hold, finite values checked;
- ``mcap loop``: what a user writes with the mcap library itself, ``iter_decoded_messages`` over
  the two topics into Python lists (no checks, no alignment), the floor for decoding in Python.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.foreign import pose  # noqa: E402

BATTERY = "float32 voltage"
CAMERA = "uint8[] data"

STLC = """
import resource, sys, time
sys.path.insert(0, {root!r})
from stlc.bindings import parse_binding
from stlc.traces.topics import read_topics
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
start = time.perf_counter()
trace = read_topics({path!r}, ("x", "y", "v"), {{n: parse_binding(n + "=" + s) for n, s in (
    ("x", "/robot/pose:pose.position.x"), ("y", "/robot/pose:pose.position.y"), ("v", "/battery:voltage"))}})
seconds = time.perf_counter() - start
print(seconds, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before, trace.samples)
"""

MCAP_LOOP = """
import resource, sys, time
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
start = time.perf_counter()
xs, ys, vs = [], [], []
with open({path!r}, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _, channel, message, decoded in reader.iter_decoded_messages(topics=["/robot/pose", "/battery"]):
        if channel.topic == "/robot/pose":
            xs.append(decoded.pose.position.x)
            ys.append(decoded.pose.position.y)
        else:
            vs.append(decoded.voltage)
seconds = time.perf_counter() - start
print(seconds, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before, len(xs))
"""

def write_bag(path: Path, messages: int) -> float:
    """The bag described in the module docstring; returns the seconds it took."""
    from mcap_ros2.writer import Writer

    from tests.support.foreign import POSE_STAMPED

    start = time.perf_counter()
    frame = bytes(10_000)
    with open(path, "wb") as f:
        writer = Writer(f)
        schemas = {"/robot/pose": writer.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED),
                   "/battery": writer.register_msgdef("sensor_msgs/msg/BatteryState", BATTERY),
                   "/camera": writer.register_msgdef("sensor_msgs/msg/CompressedImage", CAMERA)}
        for k in range(messages):
            ns = k * 10_000_000  # 100 Hz
            writer.write_message("/robot/pose", schemas["/robot/pose"], pose(ns, 0.001 * k, 1.0), log_time=ns,
                                 publish_time=ns)
            if k % 10 == 5:
                writer.write_message("/battery", schemas["/battery"], {"voltage": 12.0 - 1e-6 * k}, log_time=ns,
                                     publish_time=ns)
            if k % 100 == 50:
                writer.write_message("/camera", schemas["/camera"], {"data": frame}, log_time=ns, publish_time=ns)
        writer.finish()
    return time.perf_counter() - start


def run(code: str) -> tuple[float, float, int]:
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1]) / 1024, int(out[2])  # ru_maxrss is in kB on Linux


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--messages", type=int, default=1_000_000, help="PoseStamped messages in the bag")
    parser.add_argument("--repeat", type=int, default=2, help="runs of each reader (the best is kept)")
    parser.add_argument("--out", default=None, help="also write the table as Markdown here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bag.mcap"
        wrote = write_bag(path, args.messages)
        size = path.stat().st_size
        rows = []
        for name, code in (("stlc read_topics", STLC), ("mcap loop (decode only)", MCAP_LOOP)):
            best = min((run(code.format(root=str(ROOT), path=str(path))) for _ in range(args.repeat)),
                       key=lambda r: r[0])
            rows.append((name, *best))
    floor = rows[1][1]
    lines = [f"# Reading a ROS 2 bag: {args.messages:,} PoseStamped + {args.messages // 10:,} battery + "
             f"{args.messages // 100:,} camera messages",
             "", f"File: {size / 1e6:.1f} MB (zstd chunks), written in {wrote:.1f} s with mcap-ros2-support. "
             f"Best of {args.repeat} runs, each in a fresh process; memory is how much the peak resident "
             "set grew while reading (after the imports). Command: `python benchmarks/recordings.py "
             f"--messages {args.messages}`.", "",
             "| reader | seconds | messages/s | x stlc | memory growth MB | samples |", "|---|---|---|---|---|---|"]
    decoded = args.messages + args.messages // 10
    for name, seconds, peak, samples in rows:
        lines.append(f"| {name} | {seconds:.2f} | {decoded / seconds:,.0f} | {seconds / rows[0][1]:.2f} | "
                     f"{peak:.0f} | {samples:,} |")
    lines += ["", f"stlc / mcap loop: {rows[0][1] / floor:.2f}x the time of decoding alone."]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
