"""Intervals in seconds on irregular time stamps (``stlc.compile.stamps``): against the definitions
on random stamps, against the step form on uniform ones, and through ``stlc check`` on a ROS 2 bag
with jittered stamps."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile.ends import EndRobustness
from stlc.compile import make_semantics
from stlc.compile.stamps import StampedRobustness
from stlc.parse import ast, loads
from stlc.parse.timing import resolve_durations
from tests.support.reference import expr_value, rho_stamps
from tests.support.strategies import HEADER, compound, predicates

#: Windows in seconds (bounds in tenths of a second) and in steps, mixed.
def _timed_intervals():
    tenths = st.tuples(st.integers(0, 6), st.integers(0, 6)).map(lambda p: f"[{min(p) / 10:g}s, {max(p) / 10:g}s]")
    return st.one_of(tenths, tenths, st.tuples(st.integers(0, 2), st.integers(0, 2)).map(
        lambda p: f"[{min(p)}, {max(p)}]"))


def _timed(children):
    return compound(children, future_unbounded=True, window=_timed_intervals())


timed_formulas = st.recursive(predicates, _timed, max_leaves=5)


def _stamped(spec, end: str) -> StampedRobustness:
    return StampedRobustness(stlc.compile(resolve_durations(spec, 1e-9) if spec is not None else spec, "standard"), end)


def _values(trace: np.ndarray):
    data = {name: trace[:, i].tolist() for i, name in enumerate("xyz")}

    def value(p: ast.Predicate, u: int) -> float:
        left, right = expr_value(p.left, data, u), expr_value(p.right, data, u)
        return left - right if p.op in (">", ">=") else right - left

    return value


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(timed_formulas, st.sampled_from(["interval", "truncate"]), st.integers(1, 9), st.integers(0, 2**32 - 1))
def test_windows_in_seconds_hold_the_samples_whose_stamps_lie_in_them(formula: str, end: str, length: int,
                                                                      seed: int) -> None:
    spec = resolve_durations(loads(HEADER + f"spec s = {formula}").spec(), 1e-9)  # bounds kept in seconds too
    rng = np.random.default_rng(seed)
    trace = rng.uniform(-1, 1, size=(length, 3))
    stamps = np.cumsum(np.concatenate([[0], rng.integers(20, 180, size=length - 1)])) * 1_000_000  # 20-180 ms
    f = _stamped(spec, end)
    bounds = EndRobustness(spec, make_semantics("standard"))._bounds  # the predicates' ranges (monitor's, tested there)
    value = _values(trace)
    for t in range(length):
        got = f.at(trace, stamps, t)
        want = rho_stamps(spec.formula, value, lambda p: bounds[id(p)], t, stamps.tolist(), end)
        assert np.allclose(got, want, rtol=1e-12, atol=0) or got == want, (formula, end, t, got, want)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(timed_formulas, st.integers(0, 2**32 - 1))
def test_on_uniform_stamps_the_windows_that_fit_give_the_step_forms_values(formula: str, seed: int) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    rng = np.random.default_rng(seed)
    stepped = resolve_durations(spec, 0.1)
    plain = stlc.compile(stepped, "standard")
    length = plain.horizon + 4
    trace = rng.uniform(-1, 1, size=(length, 3))
    stamps = np.arange(length) * 100_000_000
    if plain.unbounded:
        return
    want = float(plain.at(trace, 0))
    for end in ("interval", "truncate", "strict"):
        f = _stamped(spec, end)
        assert f.at(trace, stamps, 0) == (want, want) and f.complete(0), (formula, end)
    truncated = EndRobustness(stepped, make_semantics("standard"), end="truncate").evaluate_padded(
        __import__("torch").from_numpy(trace)[None])[0, 0, :length].numpy()
    f = _stamped(spec, "truncate")
    assert [f.at(trace, stamps, t)[0] for t in range(length)] == truncated.tolist()


def test_a_ros2_bag_with_jittered_stamps_checks_without_rate_as_the_stamps_say(tmp_path) -> None:
    """Two topics at about 10 and 50 Hz with jittered wall-clock log times (1.74e9 s): a spec in
    seconds checks without --rate, each window holding the samples its stamps put there, equal to
    the brute force on the aligned trace's stamps."""
    from stlc.cli import EXIT_INCONCLUSIVE, EXIT_OK, EXIT_VIOLATED
    from stlc.monitor.files import CheckJob, check_file
    from tests.support import run
    from tests.support.foreign import pose, write_ros2

    rng = np.random.default_rng(7)
    epoch = 1_740_566_240_000_000_000

    def stamps(rate: float, count: int) -> list[int]:
        period = 10**9 / rate
        return [epoch + int(k * period + rng.integers(-period // 5, period // 5)) for k in range(count)]

    fast, slow = stamps(50, 300), stamps(10, 60)  # 6 s of each
    x = lambda ns: float(np.sin((ns - epoch) / 1e9))  # noqa: E731
    write_ros2(tmp_path / "bag.mcap", {"/fast": [(ns, pose(ns, x(ns), 0.0)) for ns in fast],
                                       "/slow": [(ns, pose(ns, 0.0, 1.0 + 0.1 * x(ns))) for ns in slow]})
    spec = tmp_path / "s.stl"
    spec.write_text('signal x in [-1, 1] from "/fast:pose.position.x"\nsignal y in [0, 2] from "/slow:pose.position.y"\n'
                    "spec s = always[0s, 3s] (x > -0.9 -> eventually[0.2s, 0.5s] y > 0.95)\n"
                    "spec whole = historically[0s, 0.5s] (y > 0.5) and always (x < 1.5)\n")
    for name, want_exit in (("s", (EXIT_OK, EXIT_VIOLATED)), ("whole", (EXIT_OK,))):
        r = run("check", str(spec), str(tmp_path / "bag.mcap"), "--spec", name, "--json")
        assert r.exit_code in want_exit, r.output
        got = json.loads(r.stdout)
        report = check_file(CheckJob(str(spec), str(tmp_path / "bag.mcap"), name))
        trace = stlc.traces.read_traces(str(tmp_path / "bag.mcap"), signals=("x", "y"),
                                        bindings={n: stlc.load(spec).signal_info[n].source for n in "xy"})[0]
        assert trace.samples == len(set(fast) | set(slow)) - sum(1 for ns in fast if ns < slow[0]) - sum(
            1 for ns in slow if ns < fast[0])
        stamped = resolve_durations(stlc.load(spec).spec(name), 1e-9)
        bounds = EndRobustness(stamped, make_semantics("standard"))._bounds
        ns = np.round(trace.time * 1e9).astype(np.int64).tolist()
        want = rho_stamps(stamped.formula, _values(np.column_stack([trace.column("x"), trace.column("y"),
                                                                    np.zeros(trace.samples)])),
                          lambda p: bounds[id(p)], 0, ns, "interval")
        assert (got["lower"], got["upper"]) == pytest.approx(want, rel=1e-12) and got["exact"] is True
        assert report.results[0].lower == got["lower"]
    # a window that runs past the last stamp: bounded, not refused
    r = run("check", str(spec), str(tmp_path / "bag.mcap"), "--spec", "s", "--at", str(trace.samples - 3))
    assert r.exit_code in (EXIT_OK, EXIT_VIOLATED, EXIT_INCONCLUSIVE) and "robustness" in r.output, r.output


def test_a_verdict_on_irregular_stamps_says_where_it_is_decided(tmp_path) -> None:
    from tests.support import run

    stamps = [0.0, 0.09, 0.21, 0.3, 0.38, 0.52, 0.6, 0.71, 0.8, 0.93, 1.0, 1.12, 1.2]
    rows = "".join(f"{t},{5 if 0.5 <= t < 0.9 else 50},{25 if t >= 0.5 else 10}\n" for t in stamps)
    (tmp_path / "t.csv").write_text("t,d,v\n" + rows)
    (tmp_path / "s.stl").write_text("signal d in [0, 100]\nsignal v in [0, 40]\n"
                                    "spec s = always (d < 10 -> eventually[0s, 0.25s] v < 20)\n")
    got = json.loads(run("check", str(tmp_path / "s.stl"), str(tmp_path / "t.csv"), "--json").stdout)
    # d = 5 first at 0.52 s (sample 5), where v = 25 for the whole window [0.52, 0.77]: violated by -5
    assert (got["verdict"], got["upper"]) == ("violated", -5.0)
    e = got["explanation"]
    assert (e["step"], e["predicate"], e["negated"], e["time"]) == (5, "d < 10", True, pytest.approx(0.52))


bounded_timed = st.recursive(predicates, lambda c: compound(c, past_unbounded=False, window=_timed_intervals()),
                             max_leaves=5)


@settings(max_examples=int(__import__("os").environ.get("STLC_PROPERTY_EXAMPLES", "150")), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(bounded_timed, st.integers(1, 14), st.integers(0, 2**32 - 1))
def test_stream_mode_on_stamps_emits_each_value_once_its_windows_are_in(formula: str, length: int, seed: int) -> None:
    """The stamped stream monitor (which forgets what no pending value reads) against the whole trace's
    evaluation: the same values, in order, each as soon as the whole trace says it is complete."""
    from stlc.monitor.stamped import StampedStream

    spec = loads(HEADER + f"spec s = {formula}").spec()
    rng = np.random.default_rng(seed)
    trace = rng.uniform(-1, 1, size=(length, 3))
    stamps = np.cumsum(np.concatenate([[0], rng.integers(20, 180, size=length - 1)])) * 1_000_000
    stream = StampedStream(spec)
    emitted = []
    for k in range(length):
        got = stream.update(trace[k].tolist(), int(stamps[k]))
        # what is complete given the samples so far, by the whole prefix's evaluation
        lower, _, complete = _stamped(spec, "interval").evaluate(trace[: k + 1], stamps[: k + 1])
        ready = int(np.argmin(complete)) if not complete.all() else k + 1
        emitted += got
        assert [i for i, _ in emitted] == list(range(ready)), (formula, k)
    whole = _stamped(spec, "interval").evaluate(trace, stamps)
    assert [v for _, v in emitted] == [float(whole[0][i]) for i, _ in emitted], formula
