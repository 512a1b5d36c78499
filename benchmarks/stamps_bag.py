"""A recording no one here wrote, checked on its own stamps and by the brute force from the
definitions (``tests/support/reference.py: rho_stamps``): MichaelGrupp/evo's
``test/data/nav2_turtlebot.mcap`` (a TurtleBot nav2 run, /odom at jittered wall-clock stamps).

    python benchmarks/stamps_bag.py PATH/TO/nav2_turtlebot.mcap

Prints, per spec, the samples, ``stlc check``'s bounds and wall time, and whether the brute force
gives the same bounds (it takes a minute: every window by a Python loop).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SPEC = '''signal v in [-1, 1] from "/odom:twist.twist.linear.x"
spec moving = always (abs(v) > 0.05 -> eventually[0s, 2s] abs(v) > 0.05)
spec settle = always[0s, 10s] (abs(v) < 0.3)
spec brisk = eventually[0s, 30s] (always[0s, 1.5s] (v > 0.2))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.setrecursionlimit(100_000)
    import stlc
    from stlc.compile import make_semantics
    from stlc.compile.ends import EndRobustness
    from stlc.monitor.files import CheckJob, check_file
    from stlc.parse.timing import resolve_durations
    from stlc.traces import read_traces
    from tests.support.reference import expr_value, rho_stamps

    spec_file = Path(tempfile.mkdtemp()) / "nav.stl"
    spec_file.write_text(SPEC)
    doc = stlc.load(spec_file)
    trace = read_traces(args.bag, signals=("v",), bindings={"v": doc.signal_info["v"].source})[0]
    steps = np.diff(trace.time)
    print(f"{args.bag}: /odom, {trace.samples} samples over {trace.time[-1]:.1f} s, steps {steps.min() * 1e3:.1f}-"
          f"{steps.max() * 1e3:.1f} ms (median {np.median(steps) * 1e3:.1f})")
    data = {"v": trace.column("v").tolist()}

    def value(p, u):
        left, right = expr_value(p.left, data, u), expr_value(p.right, data, u)
        return left - right if p.op in (">", ">=") else right - left

    stamps = np.round(trace.time * 1e9).astype(np.int64).tolist()
    for name in doc.specs:
        start = time.perf_counter()
        got = check_file(CheckJob(str(spec_file), args.bag, name)).results[0]
        seconds = time.perf_counter() - start
        resolved = resolve_durations(doc.spec(name), 1e-9)
        bounds = EndRobustness(resolved, make_semantics("standard"))._bounds
        want = rho_stamps(resolved.formula, value, lambda p: bounds[id(p)], 0, stamps, "interval")
        print(f"  {name}: {got.verdict}, [{got.lower:.6g}, {got.upper:.6g}] in {seconds:.2f} s; brute force "
              f"[{want[0]:.6g}, {want[1]:.6g}]: {'equal' if want == (got.lower, got.upper) else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
