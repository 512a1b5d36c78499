"""The long fuzzing run: many mutated specs, CSV traces and MCAP recordings through the commands,
each case in a worker process under a time and a memory limit.

    python benchmarks/fuzz.py [--cases N] [--seed S] [--timeout SECONDS] [--memory GIB]

Kinds of case (the same mutations as the tests', from ``tests/support/mutations.py``):
- ``spec``: a spec file of ``specs/`` mutated, through ``parse``, ``info``, ``fmt`` or ``check``;
- ``scenario``: ``specs/cs1.toml`` or ``cs2.toml`` mutated, read and built into a synthesizer that
  draws an episode (every check that comes before work and output);
- ``csv``: ``examples/cs1_reference.csv`` mutated, through ``check`` or ``monitor`` (standard or agm);
- ``bindings``: a spec with ``from`` bindings and windows in seconds, mutated, with mutated
  ``--signal``, ``--time`` and ``--rate`` options, through ``check`` on a ROS 2 bag (sub-second
  stamps); the bag itself sometimes mutated too;
- ``mcap``: a recording of five episodes (zstd or uncompressed chunks, with or without its index)
  with bytes flipped, overwritten, inserted, deleted or cut, through ``check`` and ``plot``; the
  traces read are compared with the ones written, so that a silent change is found.

Outcomes: exit 0, 1, 2 or 4 are answers; exit 3, a traceback, a time-out, the memory limit and a
silent change (an MCAP episode read with other samples than were written, or missing with no
warning) are failures, listed with the seed that reproduces them. Figures go to stdout and to
``benchmarks/results/fuzz.md``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import random
import struct
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FAILURES = ("exit 3", "traceback", "timeout", "memory", "silent change")
#: The base of the ``bindings`` cases and the --signal texts they mutate.
BINDINGS_SPEC = ('signal x in [-1, 1] from "/odom:pose.position.x"\nsignal y in [-1, 1] from "/odom:pose.position.y"\n'
                 'signal v in [-1, 1] from "/cmd:pose.position.x"\n'
                 'spec s = eventually[0, 0.3s] x > 0 and always[100ms, 2s] (y < 1 or v > -0.5)\n')
BINDINGS = ["x=/odom:pose.position.x", "y=/odom:pose.orientation.w", "v=/cmd:header.stamp.sec",
            "x=/odom:pose.position.x[3]", "y=/cmd", "v=/odom:pose.position.z"]


def _invoke(args: list[str]) -> tuple[str, str]:
    from click.testing import CliRunner

    from stlc.cli import main

    result = CliRunner().invoke(main, args)
    if "Traceback" in result.output:
        return "traceback", result.output[-300:]
    return f"exit {result.exit_code}", result.output.splitlines()[-1][:160] if result.output else ""


def _worker(conn, work: str) -> None:
    """Runs cases sent by the parent; answers (outcome, detail) for each."""
    import torch

    from stlc.traces.mcap import read_mcap_traces
    from tests.support import SPECS
    from tests.support.recordings import record

    torch.set_num_threads(1)
    base = Path(work)
    specs = sorted(p.read_text() for p in SPECS.glob("*.stl"))
    csv = (ROOT / "examples" / "cs1_reference.csv").read_bytes()
    from tests.support.foreign import pose, write_ros2

    bag = base / "bag.mcap"
    if not bag.exists():
        write_ros2(bag, {"/odom": [(k * 10**8 + 7 * (k % 3) * 10**6, pose(k * 10**8, 0.01 * k, 0.3, k * 10**8 + 5))
                                   for k in range(40)],
                         "/cmd": [(k * 2 * 10**8, pose(k * 2 * 10**8, -0.2, 0.1)) for k in range(20)]}, chunk_size=4000)
    recordings = {"bag": bag.read_bytes()}
    for compression in ("zstd", "none"):
        path = base / f"run-{compression}.mcap"
        if not path.exists():
            record(path, episodes=5, compression=compression)
        data = path.read_bytes()
        summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
        whole = {t.label: t.values for t in read_mcap_traces(path, signals=("x", "y"))}
        recordings[compression] = (data, data[:summary_start], whole)
    while True:
        case = conn.recv()
        if case is None:
            return
        kind, seed = case
        try:
            conn.send(_case(kind, seed, base, specs, csv, recordings))
        except Exception as exc:  # a bug of stlc's readers, found outside the CLI's own handling
            conn.send(("exit 3", f"{type(exc).__name__}: {exc}"[:300]))


def _case(kind: str, seed: int, base: Path, specs: list[str], csv: bytes, recordings: dict) -> tuple[str, str]:
    """One case: its outcome and a detail (the last line of output, or what changed)."""
    import numpy as np

    from stlc.errors import StlError
    from stlc.traces.mcap import read_mcap_traces
    from tests.support import CS1
    from tests.support.mutations import mutate_bytes, mutate_text

    rng = random.Random(seed)
    rounds = rng.randint(1, 6)
    if kind == "spec":
        spec = base / "case.stl"
        spec.write_text(mutate_text(rng.choice(specs), rng, rounds), encoding="utf-8")
        command = rng.choice(["parse", "info", "fmt", "check"])
        extra = [str(ROOT / "examples" / "cs1_reference.csv")] if command == "check" else []
        return _invoke([command, str(spec), *extra])
    if kind == "scenario":  # through the checks that come before any work: build and draw
        from stlc.synth.config import SynthConfig
        from tests.support import SPECS

        name = rng.choice(["cs1", "cs2"])
        scenario = base / "case.toml"
        scenario.write_text(mutate_text((SPECS / f"{name}.toml").read_text(), rng, rounds), encoding="utf-8")
        try:
            SynthConfig.from_files(SPECS / f"{name}.stl", scenario).build().draw(0, seed)
        except StlError as exc:
            return "exit 2", str(exc).splitlines()[0][:160]
        return "exit 0", ""
    if kind == "csv":
        trace = base / "case.csv"
        trace.write_bytes(mutate_bytes(csv, rng, rounds))
        return _invoke([rng.choice(["check", "monitor"]), str(CS1), str(trace), "--semantics",
                        rng.choice(["standard", "agm"])])
    if kind == "bindings":
        spec = base / "case.stl"
        spec.write_text(mutate_text(BINDINGS_SPEC, rng, rng.randint(0, 2)), encoding="utf-8")  # most still parse
        bag = base / "case.mcap"
        bag.write_bytes(recordings["bag"] if rng.random() < 0.7 else mutate_bytes(recordings["bag"], rng, rounds))
        options = []
        for _ in range(rng.randint(0, 3)):
            options += ["--signal", mutate_text(rng.choice(BINDINGS), rng, rng.randint(0, 2))]
        if rng.random() < 0.4:
            options += ["--time", rng.choice(["log", "publish", "header"])]
        if rng.random() < 0.3:
            options += ["--rate", rng.choice(["10", "1e9", "0.001", "3.3", "1e-300", "25"])]
        return _invoke(["check", str(spec), str(bag), *options])
    data, cut, whole = recordings[rng.choice(["zstd", "none"])]
    path = base / "case.mcap"
    path.write_bytes(mutate_bytes(rng.choice([data, cut]), rng, rounds))
    try:
        traces = read_mcap_traces(path, signals=("x", "y"))
    except StlError:
        traces = None
    if traces is not None:
        read = {t.label: t.values for t in traces}
        notes = [n for t in traces for n in t.warnings]
        changed = [e for e in read if e not in whole or not np.array_equal(read[e], whole[e])]
        if changed or (set(read) != set(whole) and not notes):
            return "silent change", f"episodes {changed or sorted(set(whole) - set(read))}"
    outcome = _invoke(["check", str(CS1), str(path)])
    if outcome[0] in ("exit 0", "exit 1", "exit 2", "exit 4"):
        figure = base / "case.png"
        figure.unlink(missing_ok=True)
        plotted = _invoke(["plot", str(path), "-o", str(figure)])
        if plotted[0] not in ("exit 0", "exit 2"):
            outcome = (plotted[0], "plot: " + plotted[1])
    return outcome


def _rss(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=2000, help="cases of each kind")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds a case may take")
    parser.add_argument("--memory", type=float, default=4.0, help="GiB a worker may hold")
    parser.add_argument("--kinds", default="spec,scenario,csv,bindings,mcap")
    args = parser.parse_args()
    work = tempfile.mkdtemp(prefix="stlc-fuzz-")
    ctx = mp.get_context("spawn")
    counts: dict[str, Counter] = {}
    failures: list[tuple[str, int, str, str]] = []
    worker = conn = None
    started = time.perf_counter()

    def start():
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, work), daemon=True)
        proc.start()
        return proc, parent

    for kind in args.kinds.split(","):
        counts[kind] = Counter()
        seeds = random.Random(f"{args.seed}-{kind}").sample(range(2**32), args.cases)
        t0 = time.perf_counter()
        for seed in seeds:
            if worker is None:
                worker, conn = start()
            conn.send((kind, seed))
            deadline = time.perf_counter() + args.timeout + (60 if counts[kind].total() == 0 else 0)  # warm-up
            outcome = None
            while outcome is None:
                if conn.poll(0.05):
                    try:
                        outcome = conn.recv()
                    except EOFError:
                        outcome = ("exit 3", f"the worker died (exit code {worker.exitcode})")
                elif _rss(worker.pid) > args.memory * 2**30:
                    outcome = ("memory", f"over {args.memory:g} GiB")
                elif time.perf_counter() > deadline:
                    outcome = ("timeout", f"over {args.timeout:g} s")
                elif not worker.is_alive():
                    outcome = ("exit 3", f"the worker died (exit code {worker.exitcode})")
            if outcome[0] in ("memory", "timeout") or not worker.is_alive():
                worker.kill()
                worker.join()
                worker = None
            counts[kind][outcome[0]] += 1
            if outcome[0] in FAILURES:
                failures.append((kind, seed, outcome[0], outcome[1]))
        print(f"{kind}: {args.cases} cases in {time.perf_counter() - t0:.0f} s: {dict(counts[kind])}", flush=True)
    if worker is not None:
        conn.send(None)
        worker.join(10)
    lines = [f"# Fuzzing: `python benchmarks/fuzz.py --cases {args.cases} --seed {args.seed}`", "",
             f"{time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores, {time.perf_counter() - started:.0f} s in all; "
             f"limits {args.timeout:g} s and {args.memory:g} GiB a case.", "",
             "| kind | cases | exit 0 | exit 1 | exit 2 | exit 4 | failures |", "|---|---:|---:|---:|---:|---:|---:|"]
    for kind, c in counts.items():
        failed = sum(c[f] for f in FAILURES)
        lines.append(f"| {kind} | {c.total()} | {c['exit 0']} | {c['exit 1']} | {c['exit 2']} | {c['exit 4']} | {failed} |")
    lines += ["", f"Failures ({len(failures)}):" if failures else "No failures."]
    lines += [f"- {kind} seed {seed}: {outcome}: {detail}" for kind, seed, outcome, detail in failures[:100]]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.kinds == parser.get_default("kinds"):
        (ROOT / "benchmarks" / "results" / "fuzz.md").write_text(text)


if __name__ == "__main__":
    main()
