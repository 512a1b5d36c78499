"""Recording throughput: messages per second written by stlc.record, and the read-back time.

    python benchmarks/record.py [--episodes 500]

Episodes of case study 1's shape (21 steps: state, controls, four barriers, monitor interval,
scene) are written to a temporary file, with a chunk flush and fsync per episode as in real runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stlc.record import Recorder, read_mcap_traces  # noqa: E402

SCENARIO = {"name": "case study 1", "workspace": [0, 10, 0, 10],
            "regions": [{"name": "A", "box": [1, 3, 7, 9]}, {"name": "Obs", "box": [4, 6, 4, 6], "kind": "obstacle"}]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=500)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        start = time.perf_counter()
        messages = 0
        with Recorder(path, state=["x", "y", "theta"], control=["v", "omega"], scenario=SCENARIO) as rec:
            for e in range(args.episodes):
                ep = rec.episode(seed=e, obstacles=[{"center": [4.0, 1.5], "radius": 0.5}])
                for k in range(21):
                    ep.step(state=[0.3 * k, 0.2 * k, 0.01 * k], control=[0.5, 0.1], reference=[0.6, 0.0],
                            cbf=[1.0, 2.0, 3.0, 4.0], cbf_changed=False, monitor=(-0.5, 0.5, "undecided"))
                    messages += 6
                ep.finish(robustness={"agm": 0.04}, success=True, timings={"seconds": 0.1})
                messages += 1
        write = time.perf_counter() - start
        start = time.perf_counter()
        traces = read_mcap_traces(path, signals=("x", "y"))
        read = time.perf_counter() - start
        size = os.path.getsize(path)
    print(f"wrote {messages} messages ({args.episodes} episodes, {size / 1e6:.1f} MB) in {write:.2f} s: "
          f"{messages / write:,.0f} messages/s")
    print(f"read back {len(traces)} episodes of states in {read:.2f} s")


if __name__ == "__main__":
    main()
