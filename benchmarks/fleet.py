"""A fleet of ROS 2 bags checked in one call: stlc (one process, --workers 2, --ray local) against
rtamt in a loop over the same bags (its own decoding through mcap-ros2-support), results compared.

Each bag is 60 s of a robot: /pose (geometry_msgs/msg/PoseStamped) at 50 Hz and /speed
(std_msgs/msg/Float64) at 10 Hz, log times jittered by +-20 % of the period; one bag in 20 breaks
the position limit, one in 50 is cut short (damaged). ``benchmarks/fleet.stl`` holds two specs with
windows in samples; both tools read them with rtamt's convention at the trace's end (``--end
truncate``), so their robustness at step 0 must be equal on every bag both read whole.

    python3 benchmarks/fleet.py --files 2000            # the table in benchmarks/results/fleet.md
    python3 benchmarks/fleet.py --files 200 --rtamt 50  # a quick run

Whole processes are timed (start-up included): ``stlc check SPEC DIR --spec all --report ...`` and
a Python process running rtamt's loop; rtamt runs on the first ``--rtamt`` bags (its throughput is
files per second over those), stlc on all of them. Peak memory is each process's maximum RSS.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.support.foreign import POSE_STAMPED as POSE  # noqa: E402 - rosbag2's PoseStamped schema text
SPEC = ROOT / "benchmarks" / "fleet.stl"
RTAMT_SPECS = {"bounded": "always(x < 9)", "reactive": "always((v > 2.4) implies (eventually[0:100](v < 2)))"}


def _pose_bytes(ns: int, x: float, y: float) -> bytes:
    """A PoseStamped in little-endian CDR with frame_id 'map' (the layout mcap-ros2-support writes)."""
    return (b"\x00\x01\x00\x00" + struct.pack("<iI", ns // 10**9, ns % 10**9) + struct.pack("<I", 4) + b"map\x00"
            + struct.pack("<7d", x, y, 0.0, 0.0, 0.0, 0.0, 1.0))


def write_bag(path: Path, seed: int, violate: bool, damaged: bool) -> None:
    from mcap.writer import Writer

    rng = np.random.default_rng(seed)
    start = 1_700_000_000 * 10**9 + seed * 10**9
    items = []
    for k, t in enumerate(np.arange(3000) * 0.02 + rng.uniform(-0.004, 0.004, 3000)):
        x = 5 + 3 * np.sin(k / 200 + seed) + (1.5 if violate and 1500 <= k < 1510 else 0.0)
        items.append((start + int(t * 1e9) + 10**7, 1, _pose_bytes(start + int(t * 1e9), float(x), float(np.cos(k / 90)))))
    for k, t in enumerate(np.arange(600) * 0.1 + rng.uniform(-0.02, 0.02, 600)):
        items.append((start + int(t * 1e9) + 2 * 10**7, 2, b"\x00\x01\x00\x00" + struct.pack("<d", 1.5 + np.sin(k / 30 + seed))))
    items.sort(key=lambda i: i[0])
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=32 * 1024)  # several chunks: a cut bag keeps the ones before the cut
        writer.start(profile="ros2", library="stlc benchmarks/fleet.py")
        pose = writer.register_schema("geometry_msgs/msg/PoseStamped", "ros2msg", POSE.encode())
        speed = writer.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data")
        channels = {1: writer.register_channel("/pose", "cdr", pose), 2: writer.register_channel("/speed", "cdr", speed)}
        for ns, ch, data in items:
            writer.add_message(channels[ch], log_time=ns, data=data, publish_time=ns)
        writer.finish()
    if damaged:
        whole = path.read_bytes()
        path.write_bytes(whole[: int(len(whole) * 0.6)])


def make_fleet(root: Path, files: int) -> list[Path]:
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(files):
        path = root / f"robot{i % 10}" / f"run{i:05d}.mcap"
        path.parent.mkdir(exist_ok=True)
        if not path.exists():
            write_bag(path, i, violate=i % 20 == 7, damaged=i % 50 == 13)
        paths.append(path)
    return paths


def rtamt_loop(paths: list[str]) -> dict[str, dict[str, float | None]]:
    """rtamt on each bag: mcap-ros2-support decodes every message, the two topics are aligned by zero-
    order hold on the union of their stamps (stlc's rule), rtamt evaluates both specs at step 0."""
    import rtamt
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, dict[str, float | None]] = {}
    for path in paths:
        try:
            with open(path, "rb") as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                series: dict[str, tuple[list[int], list[float]]] = {"x": ([], []), "v": ([], [])}
                for _, channel, message, decoded in reader.iter_decoded_messages(topics=["/pose", "/speed"]):
                    name, value = ("x", decoded.pose.position.x) if channel.topic == "/pose" else ("v", decoded.data)
                    series[name][0].append(message.log_time)
                    series[name][1].append(float(value))
        except Exception as exc:  # noqa: BLE001 - a damaged bag: rtamt's loop gives it no answer
            out[path] = {"error": f"{type(exc).__name__}"}
            continue
        times = {k: np.asarray(v[0]) for k, v in series.items()}
        start = max(t[0] for t in times.values())
        stamps = np.unique(np.concatenate(list(times.values())))
        timeline = stamps[stamps >= start]
        data = {"time": list(range(timeline.size))}
        for name, (t, v) in series.items():
            data[name] = np.asarray(v)[np.searchsorted(times[name], timeline, side="right") - 1].tolist()
        values = {}
        for spec_name, text in RTAMT_SPECS.items():
            spec = rtamt.StlDiscreteTimeSpecification()
            spec.declare_var("x", "float")
            spec.declare_var("v", "float")
            spec.spec = text
            spec.parse()
            values[spec_name] = float(spec.evaluate(data)[0][1])
        out[path] = values
    return out


def _timed(command: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    """Wall seconds and peak RSS (MiB) of one process (the largest of it and the workers it waited for)."""
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        child = subprocess.Popen(command, stdout=out, stderr=err, text=True)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        proc = subprocess.CompletedProcess(command, child.returncode, out.read(), err.read())
    return wall, usage.ru_maxrss / 1024, proc


def _stlc(paths: list[str], report: Path, *extra: str) -> tuple[float, float, list[dict]]:
    if report.exists():
        report.unlink()
    wall, peak, proc = _timed(["stlc", "check", str(SPEC), *paths, "--spec", "all", "--end", "truncate",
                               "--report", str(report), *extra])
    if proc.returncode not in (0, 1, 2, 4):
        raise SystemExit(f"stlc check failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall, peak, list(csv.DictReader(report.open()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--files", type=int, default=200)
    ap.add_argument("--rtamt", type=int, default=100, help="bags rtamt's loop checks (its throughput is over these)")
    ap.add_argument("--dir", default=None, help="where the bags are made (kept; default: a temporary directory)")
    ap.add_argument("--ray", action="store_true", help="also time --ray local")
    ap.add_argument("--rtamt-worker", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rtamt_worker:
        print(json.dumps(rtamt_loop(args.rtamt_worker)))
        return
    root = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="stlc-fleet-"))
    start = time.perf_counter()
    paths = [str(p) for p in make_fleet(root, args.files)]
    print(f"{args.files} bags in {root} ({time.perf_counter() - start:.1f} s to make, "
          f"{sum(os.path.getsize(p) for p in paths) / 2**20:.1f} MiB)", flush=True)
    report = root.parent / f"{root.name}-report.csv"
    rows = []
    one_wall, one_peak, one = _stlc([str(root)], report)
    rows.append(("stlc check, 1 process", args.files, one_wall, one_peak))
    tenth = [str(root / "robot0")]  # a tenth of the files: memory must not grow with their number
    small_wall, small_peak, _ = _stlc(tenth, report)
    rows.append(("stlc check, 1 process, a tenth of the bags", args.files // 10, small_wall, small_peak))
    two_wall, two_peak, two = _stlc([str(root)], report, "--workers", "2")
    rows.append(("stlc check --workers 2", args.files, two_wall, two_peak))
    assert [(r["file"], r["spec"], r["verdict"], r["lower"]) for r in two] == [
        (r["file"], r["spec"], r["verdict"], r["lower"]) for r in one], "--workers 2 changed a row"
    if args.ray:
        ray_wall, ray_peak, ray_rows = _stlc([str(root)], report, "--ray", "local")
        rows.append(("stlc check --ray local", args.files, ray_wall, ray_peak))
        assert [(r["file"], r["verdict"], r["lower"]) for r in ray_rows] == [(r["file"], r["verdict"], r["lower"])
                                                                           for r in one], "--ray changed a row"
    sample = paths[: args.rtamt]  # the first made: their violations and damage in the fleet's proportions
    rt_wall, rt_peak, proc = _timed([sys.executable, __file__, "--rtamt-worker", *sample])
    if proc.returncode:
        raise SystemExit(proc.stderr[-2000:])
    rtamt_values = json.loads(proc.stdout)
    rows.append(("rtamt in a loop (mcap-ros2-support decoding)", len(sample), rt_wall, rt_peak))
    # the same numbers on every bag both read whole
    stlc_values = {(r["file"], r["spec"]): r for r in one}
    equal = compared = 0
    for path, values in rtamt_values.items():
        if "error" in values:
            continue
        for name, value in values.items():
            row = stlc_values[(path, name)]
            compared += 1
            equal += row["verdict"] != "error" and abs(float(row["lower"]) - value) <= 1e-9 * max(1.0, abs(value))
    errors = sum(r["verdict"] == "error" for r in one)
    damaged_read = sum(1 for r in one if "damaged" in r["warnings"] and r["verdict"] != "error")
    rate = {name: n / wall for name, n, wall, _ in rows}
    base = rate["rtamt in a loop (mcap-ros2-support decoding)"]
    print("\n| run | bags | wall (s) | bags/s | vs rtamt | peak RSS (MiB) |\n|---|---|---|---|---|---|")
    for name, n, wall, peak in rows:
        print(f"| {name} | {n} | {wall:.1f} | {n / wall:.1f} | {rate[name] / base:.1f}x | {peak:.0f} |")
    print(f"\n--workers 2 over 1 process: {rate['stlc check --workers 2'] / rate['stlc check, 1 process']:.2f}x; "
          f"robustness equal to rtamt's on {equal} of {compared} (bag, spec) pairs both read whole; "
          f"{errors} error rows, {damaged_read} rows of damaged bags read up to the damage (rtamt's reader: "
          f"{sum('error' in v for v in rtamt_values.values())} of its {len(sample)} bags refused)")
    if not args.dir:
        shutil.rmtree(root)
    report.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
