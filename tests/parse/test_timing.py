"""Intervals in seconds: the same values as the step form on uniformly sampled traces, the rule
for bounds between samples, and each way a trace or stream cannot support them."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.errors import StlError, StlWarning
from stlc.parse import loads
from stlc.parse.analysis import horizon
from stlc.parse.timing import has_durations, resolve_durations
from tests.support import run
from tests.support.strategies import HEADER, formulas


def _in_seconds(formula: str, dt: float, unit: str) -> str:
    """Every ``[a, b]`` of ``formula`` as a duration at ``dt`` seconds per step."""
    scale = {"s": 1.0, "ms": 1e3, "us": 1e6}[unit]

    def bound(k: str) -> str:
        return f"{int(k) * dt * scale:g}{unit}"
    return re.sub(r"\[(\d+), (\d+)\]", lambda m: f"[{bound(m.group(1))}, {bound(m.group(2))}]", formula)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas, st.sampled_from([0.1, 0.25, 0.05, 0.02, 1.0]), st.sampled_from(["s", "ms", "us"]),
       st.sampled_from(["standard", "agm", "smooth"]), st.integers(0, 2**32 - 1))
def test_intervals_in_seconds_equal_the_step_form_on_a_uniform_trace(formula, dt, unit, semantics, seed) -> None:
    steps = loads(HEADER + f"spec s = {formula}").spec()
    timed = loads(HEADER + f"spec s = {_in_seconds(formula, dt, unit)}").spec()
    resolved = resolve_durations(timed, dt)
    assert resolved.formula == steps.formula
    trace = torch.from_numpy(np.random.default_rng(seed).uniform(-1, 1, size=(2, horizon(steps.formula) + 3, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StlWarning)  # AGM's note on predicate ranges
        got = stlc.compile(timed, semantics, dt=dt).signal(trace)
        want = stlc.compile(steps, semantics).signal(trace)
    assert torch.equal(got, want)


def test_bounds_between_samples_take_the_samples_inside() -> None:
    doc = loads("signal x\nspec a = always[0, 0.25s] x > 0\nspec b = eventually[150ms, 0.35s] x > 0\n"
                "spec c = always[0.15s, 0.18s] x > 0\nspec d = G[1.5s, inf) x > 0\n", "t.stl")
    iv = lambda name, dt: resolve_durations(doc.spec(name), dt).formula.interval  # noqa: E731
    assert (iv("a", 0.1).lo, iv("a", 0.1).hi) == (0, 2)  # samples at 0, 0.1, 0.2 s
    assert (iv("b", 0.1).lo, iv("b", 0.1).hi) == (2, 3)  # 0.2 and 0.3 s
    assert (iv("d", 0.5).lo, iv("d", 0.5).hi) == (3, None)
    assert (iv("c", 0.05).lo, iv("c", 0.05).hi) == (3, 3)
    with pytest.raises(StlError, match=r"t.stl:4:16: error: the interval \[0.15s, 0.18s\] holds no sample at a "
                                       r"sampling period of 0.1 s"):
        resolve_durations(doc.spec("c"), 0.1)
    with pytest.raises(ValueError, match="is in seconds"):
        stlc.compile(doc.spec("a"))
    with pytest.raises(StlError, match=r"the bound 0.25s is 2.5e\+299 sampling periods of 1e-300 s: more steps"):
        resolve_durations(doc.spec("a"), 1e-300)


@pytest.mark.parametrize("text, message", [
    ("spec a = always[1, 2s] x > 0", "mixes steps and seconds"),
    ("spec a = x > 2s", "a duration (2s) stands only as an interval bound"),
    ("spec a = always[3s, 2s] x > 0", "empty interval [3 s, 2 s]"),
])
def test_malformed_durations(text: str, message: str) -> None:
    with pytest.raises(StlError, match=re.escape(message)):
        loads("signal x\n" + text)


def _write(tmp_path: Path, name: str, text: str) -> str:
    (tmp_path / name).write_text(text)
    return str(tmp_path / name)


def test_check_and_monitor_turn_seconds_into_steps_of_the_trace(tmp_path: Path) -> None:
    spec = _write(tmp_path, "s.stl", "signal x, y in [-1, 1]\nspec s = always[0, 0.2s] (x > 0 -> eventually[0, 100ms] "
                                     "y > 0)\nspec k = always[0, 2] (x > 0 -> eventually[0, 1] y > 0)\n")
    rows = "t,x,y\n0,0.5,-0.1\n0.1,0.3,0.2\n0.2,0.7,-0.3\n0.3,0.1,0.4\n0.4,-0.2,0.9\n"
    trace = _write(tmp_path, "t.csv", rows)
    seconds = json.loads(run("check", spec, trace, "--spec", "s", "--json").stdout)
    steps = json.loads(run("check", spec, trace, "--spec", "k", "--json").stdout)
    assert seconds["robustness"] == steps["robustness"] == pytest.approx(0.2) and seconds["horizon"] == 3
    assert seconds["explanation"]["inside"] == ["always[0 s, 0.2 s]", "eventually[0 s, 0.1 s]"]
    uneven = _write(tmp_path, "u.csv", rows.replace("0.2,0.7", "0.25,0.7"))
    # uneven stamps are read as they are: always[0, 0.2s] holds the rows at 0 and 0.1 s (not 0.25 s)
    r = run("check", spec, uneven, "--spec", "s", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["robustness"] == pytest.approx(0.2), r.output
    assert "on the trace's own time stamps" in run("check", spec, uneven, "--spec", "s").output
    r = run("check", spec, uneven, "--spec", "s", "--semantics", "agm")
    assert r.exit_code == 2 and "time stamps are not uniformly spaced (the step after sample 1 is 0.15 s" in r.output
    bare = _write(tmp_path, "b.csv", "x,y\n1,1\n1,1\n1,1\n1,1\n")
    r = run("check", spec, bare, "--spec", "s")
    assert r.exit_code == 2 and "the trace has no time stamps" in r.output
    r = run("check", spec, uneven, "--spec", "s", "--rate", "10", "--json")  # held: 0.2 s takes the 0.1 s row
    assert r.exit_code == 0 and json.loads(r.stdout)["robustness"] == pytest.approx(0.2), r.output
    assert "not uniformly spaced" not in r.output
    r = run("monitor", spec, trace, "--spec", "s", "--json")  # the period from the t column's first step
    assert r.exit_code == 0 and json.loads(r.stdout.splitlines()[-1])["lower"] == pytest.approx(0.2), r.output
    r = run("monitor", spec, trace, "--spec", "s", "--dt", "0.1", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout.splitlines()[-1])["lower"] == pytest.approx(0.2)
    r = run("monitor", spec, uneven, "--spec", "s", "--dt", "0.1")
    assert r.exit_code == 2 and "u.csv:4:1: error: column 't' steps by 0.15 s here" in r.output
    info = json.loads(run("info", spec, "--json").stdout)["specs"][0]
    assert info["horizon_seconds"] == pytest.approx(0.3) and info["past_depth_seconds"] == 0


def test_a_csv_trace_resampled_by_zero_order_hold() -> None:
    from stlc.traces import Trace

    trace = Trace("t.csv", ("x",), np.array([[1.0], [2.0], [3.0], [4.0]]), np.array([0.0, 0.1, 0.25, 0.3]))
    grid = trace.resampled(10)
    assert np.allclose(grid.time, [0, 0.1, 0.2, 0.3]) and grid.values[:, 0].tolist() == [1, 2, 2, 4]
    with pytest.raises(ValueError, match="more than the 50,000,000"):
        trace.resampled(1e9)


def test_a_recording_resampled_onto_a_grid_takes_intervals_in_seconds(tmp_path: Path) -> None:
    from tests.support.foreign import pose, write_ros2

    ms = 1_000_000
    jitter = [0, 3, -2, 4, 1, -3, 2, 0, -1, 3, 2]  # ms: a real 10 Hz publisher
    bag = tmp_path / "bag.mcap"
    write_ros2(bag, {"/robot/pose": [((100 * k + j) * ms + 10 * ms, pose(0, 0.1 * k, 1.0))
                                     for k, j in enumerate(jitter)]})
    spec = _write(tmp_path, "s.stl", 'signal x from "/robot/pose:pose.position.x"\nspec s = eventually[0, 0.5s] '
                                     "x > 0.45\n")
    r = run("check", spec, str(bag), "--json")  # on the stamps: [10 ms, 510 ms] holds x = 0.5 at 507 ms
    assert r.exit_code == 0 and json.loads(r.stdout)["robustness"] == pytest.approx(0.05), r.output
    r = run("check", spec, str(bag), "--semantics", "agm")
    assert r.exit_code == 2 and "not uniformly spaced" in r.output and "--rate HZ" in r.output
    r = run("check", spec, str(bag), "--rate", "10", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["robustness"] == pytest.approx(0.05)  # x = 0.5 at 0.5 s


def test_synthesis_turns_seconds_into_steps_of_its_dynamics() -> None:
    from tests.support import CS1
    from stlc.synth.episodes.runner import Synthesizer
    from stlc.synth.scenario import load_scenario

    root = Path(__file__).resolve().parents[2]
    scenario = load_scenario(root / "specs" / "cs1.toml")
    text = CS1.read_text()
    steps = Synthesizer(stlc.loads(text, "cs1.stl"), scenario)
    dt = steps.dynamics.dt
    timed_text = re.sub(r"(always|eventually)\[(\d+), ?(\d+)\]",
                        lambda m: f"{m.group(1)}[{int(m.group(2)) * dt:g}s, {int(m.group(3)) * dt:g}s]", text)
    timed = stlc.loads(timed_text, "cs1.stl")
    assert has_durations(timed.spec("phi1").formula)
    assert Synthesizer(timed, scenario).spec.formula == steps.spec.formula
