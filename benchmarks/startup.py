"""The check people run most, as whole processes: ``stlc check specs/cs1.stl examples/cs1_reference.csv``
(21 samples) against the same check in a short rtamt script (``benchmarks/startup/rtamt_cs1.py``), and
``stlc info`` and a bare ``python -c pass`` for scale; interleaved, median of ``--runs``, with each
process's peak memory (max RSS). The robustness both print must be equal.

    python3 benchmarks/startup.py --runs 7     # the table in benchmarks/results/startup.md
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CSV = str(ROOT / "examples" / "cs1_reference.csv")
COMMANDS = {
    "stlc check specs/cs1.stl examples/cs1_reference.csv": [shutil.which("stlc") or "stlc", "check",
                                                             str(ROOT / "specs" / "cs1.stl"), CSV, "--json"],
    "rtamt script (the same check)": [sys.executable, str(ROOT / "benchmarks" / "startup" / "rtamt_cs1.py"), CSV],
    "stlc info specs/cs1.stl": [shutil.which("stlc") or "stlc", "info", str(ROOT / "specs" / "cs1.stl")],
    "python3 -c pass": [sys.executable, "-c", "pass"],
}


def measure(command: list[str]) -> tuple[float, float, str]:
    """Wall seconds, peak RSS (MiB) and standard output of one process."""
    with tempfile.TemporaryFile("w+") as out:
        start = time.perf_counter()
        child = subprocess.Popen(command, stdout=out, stderr=subprocess.DEVNULL, text=True)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        if os.waitstatus_to_exitcode(status) not in (0, 1):
            raise SystemExit(f"{' '.join(command)} failed")
        out.seek(0)
        return wall, usage.ru_maxrss / 1024, out.read()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    for command in COMMANDS.values():  # warm the file cache and the .pyc files once
        measure(command)
    walls: dict[str, list[float]] = {name: [] for name in COMMANDS}
    peaks: dict[str, list[float]] = {name: [] for name in COMMANDS}
    outputs: dict[str, str] = {}
    for _ in range(args.runs):
        for name, command in COMMANDS.items():
            wall, peak, out = measure(command)
            walls[name].append(wall)
            peaks[name].append(peak)
            outputs[name] = out
    import json

    ours = json.loads(outputs["stlc check specs/cs1.stl examples/cs1_reference.csv"])["robustness"]
    theirs = float(outputs["rtamt script (the same check)"])
    assert abs(ours - theirs) <= 1e-12, (ours, theirs)
    rtamt = statistics.median(walls["rtamt script (the same check)"])
    print(f"| process | median wall (s), {args.runs} runs | vs the rtamt script | peak RSS (MiB) |\n|---|---|---|---|")
    for name in COMMANDS:
        wall = statistics.median(walls[name])
        print(f"| {name} | {wall:.3f} | {wall / rtamt:.2f}x | {max(peaks[name]):.0f} |")
    print(f"\nrobustness: stlc {ours!r}, rtamt {theirs!r}")


if __name__ == "__main__":
    main()
