"""How deep a specification stlc handles, and at what cost: ``stlc info`` and ``stlc check`` on N
nested operators, as separate processes (wall time and the exit code).

    python benchmarks/nesting.py [N ...]        # default: 10000 100000 150000 400000
    python benchmarks/nesting.py --contract [N] # the contract's table (tests/test_nesting_contract.py)
                                                # at N operands and levels (default 10000)
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORMS = {"not": lambda n: "not " * n + "x > 0", "parentheses": lambda n: "(" * n + "x > 0" + ")" * n,
         "always": lambda n: "always[0, 1] " * n + "x > 0"}


def contract(n: int) -> None:
    """The nesting contract's table at the documented size: every command, semantics and evaluator."""
    import os

    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "tests/test_nesting_contract.py"], cwd=ROOT, env={**os.environ, "STLC_CONTRACT_N": str(n)})
    print(f"contract at N = {n:,}: exit {proc.returncode} in {time.perf_counter() - t0:.0f} s")


def main() -> None:
    if sys.argv[1:2] == ["--contract"]:
        return contract(int(sys.argv[2]) if len(sys.argv) > 2 else 10_000)
    sizes = [int(a) for a in sys.argv[1:]] or [10_000, 100_000, 150_000, 400_000]
    work = Path(tempfile.mkdtemp(prefix="stlc-nesting-"))
    print("| form | levels | command | exit | seconds |\n|---|---:|---|---:|---:|")
    for form, text in FORMS.items():
        for n in sizes:
            spec = work / f"{form}-{n}.stl"
            spec.write_text(f"signal x in [-1, 1]\nspec s = {text(n)}\n")
            trace = work / f"trace-{n}.csv"
            trace.write_text("x\n" + "0.5\n" * ((n if form == "always" else 0) + 1))
            for command in (["info", str(spec)], ["check", str(spec), str(trace)]):
                t0 = time.perf_counter()
                proc = subprocess.run([sys.executable, "-m", "stlc", *command], capture_output=True, cwd=ROOT)
                print(f"| {form} | {n:,} | {command[0]} | {proc.returncode} | {time.perf_counter() - t0:.1f} |",
                      flush=True)


if __name__ == "__main__":
    main()
