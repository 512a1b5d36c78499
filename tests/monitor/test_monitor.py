"""Online monitors: soundness and exactness of prefix intervals, stream values equal offline ones."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.cli import EXIT_INCONCLUSIVE, EXIT_INPUT, EXIT_OK, EXIT_VIOLATED, main
from stlc.compile import StlTraceError
from stlc.monitor import monitor
from stlc.parse import horizon, loads
from tests.support.strategies import HEADER, close, compound, leaves

SEMANTICS = ["standard", "agm", "agm-unshifted", "smooth"]
formulas = st.recursive(leaves, compound, max_leaves=6)
bounded_past = st.recursive(leaves, lambda c: compound(c, past_unbounded=False), max_leaves=6)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas, st.sampled_from(SEMANTICS), st.integers(0, 2**32 - 1))
def test_prefix_intervals_contain_the_final_robustness_and_end_exactly(formula, semantics, seed) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    rng = np.random.default_rng(seed)
    trace = rng.uniform(-1, 1, size=(3, h + 3, 3))  # inside the declared ranges [-1, 1]
    final = stlc.compile(spec, semantics)(torch.from_numpy(trace)).numpy()
    mon = monitor(spec, semantics, "prefix", batch=3)
    for k in range(h + 3):
        v = mon.update(trace[:, k])
        lower, upper = v.lower.numpy(), v.upper.numpy()
        assert np.all((lower <= final + 1e-12) | np.isclose(lower, final)), (formula, k, lower, final)
        assert np.all((upper >= final - 1e-12) | np.isclose(upper, final)), (formula, k, upper, final)
        if k >= h:  # the horizon: exactly the offline value
            assert close(lower, final, 0.0) and close(upper, final, 0.0), (formula, k, lower, upper, final)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data(), st.sampled_from(SEMANTICS), st.integers(0, 2**32 - 1), st.integers(1, 8))
def test_stream_values_equal_the_offline_robustness_signal(data, semantics, seed, extra) -> None:
    formula = data.draw(formulas if semantics == "standard" else bounded_past)
    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    length = h + extra
    trace = np.random.default_rng(seed).uniform(-1, 1, size=(2, length, 3))
    offline = stlc.compile(spec, semantics).signal(torch.from_numpy(trace)).numpy()
    one = monitor(spec, semantics, "stream")
    many = monitor(spec, semantics, "stream", batch=2)
    got_one, got_many = [], []
    for k in range(length):
        v = one.update(trace[0, k].tolist())
        assert all(t == len(got_one) + i for i, (t, _) in enumerate(v.values))  # in order, no gaps
        got_one += [x for _, x in v.values]
        got_many += [x.numpy() for _, x in many.update(trace[:, k]).values]
        assert len(got_one) == max(0, k + 1 - h)  # each value as soon as its samples are in
    tol = 0.0 if semantics == "standard" else 1e-9  # max/min: bit for bit
    assert close(np.array(got_one), offline[0], tol), (formula, got_one, offline[0])
    assert close(np.stack(got_many, 1), offline, tol)


def _run(text: str, values: list[float], mode: str = "prefix"):
    mon = monitor(loads(text).spec(), mode=mode)
    return [mon.update([v]) for v in values]


def test_eventually_is_satisfied_at_the_first_sample_above_the_threshold() -> None:
    out = _run("signal x in [0, 6]\nspec s = eventually[0, 5] x > 1", [0.5, 0.2, 1.5, 0.0])
    assert [v.verdict for v in out] == ["undecided", "undecided", "satisfied", "satisfied"]
    assert (out[0].lower, out[0].upper) == (-0.5, 5.0)  # the unseen samples may reach 6
    assert out[2].lower == 0.5 and out[3].decided_at == 2


def test_always_is_violated_at_the_first_sample_below_the_threshold() -> None:
    out = _run("signal x in [0, 6]\nspec s = always[0, 5] x > 1", [2.0, 3.0, 0.5, 2.0])
    assert [v.verdict for v in out] == ["undecided", "undecided", "violated", "violated"]
    assert out[2].upper == -0.5 and out[2].decided_at == 2


def test_signals_without_a_range_leave_the_interval_open() -> None:
    out = _run("signal x\nspec s = eventually[0, 2] x > 1", [0.0, 0.0, 0.0])
    assert (out[0].lower, out[0].upper) == (-1.0, math.inf)
    assert (out[2].lower, out[2].upper, out[2].verdict) == (-1.0, -1.0, "violated")


def test_prefix_at_the_horizon_and_after() -> None:
    out = _run("signal x in [0, 6]\nspec s = always[0, 2] x > 1", [2.0, 3.0, 4.0, 0.0, 0.0])
    assert [(v.lower, v.upper) for v in out[2:]] == [(1.0, 1.0)] * 3  # later samples do not matter
    assert out[-1].verdict == "satisfied" and out[-1].decided_at == 2


def test_stream_mode_emits_each_value_after_the_horizon() -> None:
    out = _run("signal x in [0, 6]\nspec s = always[0, 2] x > 1", [2.0, 3.0, 4.0, 0.0, 5.0], mode="stream")
    assert [v.values for v in out] == [(), (), ((0, 1.0),), ((1, -1.0),), ((2, -1.0),)]
    assert out[1].verdict == "undecided" and out[2].verdict == "satisfied" and out[2].lower == 1.0


def test_past_formulas_are_emitted_at_once() -> None:
    out = _run("signal x\nspec s = once[0, 2] x > 1", [0.0, 3.0, 0.0, 0.0, 0.0], mode="stream")
    assert [v.values for v in out] == [((0, -1.0),), ((1, 2.0),), ((2, 2.0),), ((3, 2.0),), ((4, -1.0),)]


def test_reset_starts_a_new_trace() -> None:
    mon = monitor(loads("signal x in [0, 6]\nspec s = eventually[0, 1] x > 1").spec())
    mon.update([2.0])
    mon.reset()
    v = mon.update([0.0])
    assert v.t == 0 and v.verdict == "undecided"


@pytest.mark.parametrize("semantics", ["standard", "agm"])
def test_long_streams_use_memory_bounded_by_the_horizon(semantics: str) -> None:
    from collections import deque

    spec = loads("signal x in [-1, 1]\nspec s = always[0, 50] eventually[0, 20] x > 0").spec()
    mon = monitor(spec, semantics, mode="stream")
    rng = np.random.default_rng(0)
    for v in rng.uniform(-1, 1, 5000).tolist():
        mon.update([v])
    if mon._fast is not None:  # the generated function keeps its state in deques of fixed length
        held = [len(q) for q in mon._fast.__globals__.values() if isinstance(q, deque)]
    else:
        held = [len(q) for n in mon._graph._cache.values() for q in getattr(n, "queues", [])]
        held += [len(n.push.__self__.block) for n in mon._graph._cache.values() if hasattr(n, "push")]
    assert held and max(held) <= 71


def test_unbounded_since_needs_a_bound_under_agm() -> None:
    with pytest.raises(ValueError, match="unbounded 'since' under agm depends on the whole history"):
        monitor(loads("signal x\nspec s = x > 0 since x > 1").spec(), "agm", "stream")


def test_bad_samples_name_the_signal_and_sample() -> None:
    mon = monitor(loads("signal x, y\nspec s = always[0, 1] x > y").spec(), mode="stream")
    mon.update([1.0, 0.0])
    with pytest.raises(StlTraceError, match="sample 1: signal 'y' is nan"):
        mon.update([1.0, math.nan])
    with pytest.raises(StlTraceError, match=r"sample 1: expected 2 values \(x, y\), got shape \(3,\)"):
        mon.update([1.0, 2.0, 3.0])
    many = monitor(loads("signal x, y\nspec s = x > y").spec(), batch=2)
    with pytest.raises(StlTraceError, match="sample 0 of stream 1: signal 'x' is inf"):
        many.update(np.array([[0.0, 0.0], [math.inf, 0.0]]))


def test_mapping_samples() -> None:
    mon = monitor(loads("signal x, y, unused\nspec s = eventually[0, 1] x > y").spec())
    assert mon.update({"x": 2.0, "y": 1.0}).verdict == "satisfied"


# ----------------------------------------------------------------------------- CLI


SPEC = "signal x in [0, 6]\nspec ev = eventually[0, 5] x > 1\n"


@pytest.fixture()
def spec_file(tmp_path: Path) -> str:
    path = tmp_path / "m.stl"
    path.write_text(SPEC)
    return str(path)


def test_cli_prints_a_line_per_sample_and_exits_with_the_verdict(spec_file: str) -> None:
    r = CliRunner().invoke(main, ["monitor", spec_file, "-"], input="x\n0.5\n0.2\n1.5\n0\n")
    assert r.exit_code == EXIT_OK
    assert r.output.splitlines() == ["0: [-0.5, 5] undecided", "1: [-0.5, 5] undecided", "2: [0.5, 5] satisfied",
                                     "3: [0.5, 5] satisfied", "3: [0.5, 5] satisfied (end of input)"]
    r = CliRunner().invoke(main, ["monitor", spec_file, "-"], input="x\n0\n0\n0\n0\n0\n0\n")
    assert r.exit_code == EXIT_VIOLATED


def test_cli_json_lines_and_stream_mode(spec_file: str) -> None:
    r = CliRunner().invoke(main, ["monitor", spec_file, "-", "--mode", "stream", "--json"],
                           input="t,x\n0,0.5\n1,0.2\n2,0\n3,0\n4,0\n5,0.3\n6,2\n")
    lines = [json.loads(s) for s in r.stdout.splitlines()]
    assert r.exit_code == EXIT_VIOLATED
    assert lines[0] == {"step": 0, "time": 0.0, "lower": None, "upper": None, "verdict": "undecided",
                        "decided_at": None, "final": False, "values": []}
    assert lines[5]["values"] == [[0, -0.5]] and lines[6]["values"] == [[1, 1.0]]
    assert len(lines) == 8 and lines[-1]["final"] and [v["final"] for v in lines[:-1]] == [False] * 7
    assert (lines[-1]["step"], lines[-1]["time"], lines[-1]["verdict"], lines[-1]["lower"]) == (6, 6.0, "violated", -0.5)


def test_cli_malformed_line_keeps_what_was_printed(spec_file: str) -> None:
    r = CliRunner().invoke(main, ["monitor", spec_file, "-"], input="x\n0.5\nabc\n2\n")
    assert r.exit_code == EXIT_INPUT
    assert r.stdout.splitlines() == ["0: [-0.5, 5] undecided"]
    assert "<stdin>:3:1: error: column 'x': 'abc' is not a number" in r.stderr


def test_cli_input_that_ends_undecided_is_answered_as_check_answers(spec_file: str, tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["monitor", spec_file, "-"], input="x\n0.5\n")
    assert r.exit_code == EXIT_INCONCLUSIVE
    assert r.stdout.splitlines()[-1] == "0: [-0.5, 5] inconclusive (end of input)"
    (tmp_path / "in.csv").write_text("x\n0.5\n")
    check = json.loads(CliRunner().invoke(main, ["check", spec_file, str(tmp_path / "in.csv"), "--json"]).stdout)
    assert (check["verdict"], check["lower"], check["upper"]) == ("inconclusive", -0.5, 5.0)
    for mode in ("prefix", "stream"):
        r = CliRunner().invoke(main, ["monitor", spec_file, "-", "--mode", mode, "--end", "strict"], input="x\n0.5\n")
        assert r.exit_code == EXIT_INPUT and "needs 6" in r.stderr, (mode, r.stderr)
    r = CliRunner().invoke(main, ["monitor", spec_file, "-", "--mode", "stream", "--json"], input="x\n0.5\n")
    last = json.loads(r.stdout.splitlines()[-1])
    assert r.exit_code == EXIT_INCONCLUSIVE and (last["lower"], last["upper"], last["final"]) == (-0.5, 5.0, True)


def test_cli_header_must_carry_the_signals(spec_file: str, tmp_path: Path) -> None:
    path = tmp_path / "in.csv"
    path.write_text("y\n1\n")
    r = CliRunner().invoke(main, ["monitor", spec_file, str(path)])
    assert r.exit_code == EXIT_INPUT
    assert f"{path}:1:1: error: the header lacks signal(s) x that spec 'ev' reads; it has: y" in r.stderr


@pytest.mark.parametrize("formula, mode", [("sqrt(x) > 1 and x ^ 0.5 > 0", "stream"),
                                           ("always[0, 3] (sqrt(x) > 1 and x ^ 0.5 > 0)", "prefix")])
@pytest.mark.parametrize("batch", [None, 2])
def test_undefined_expressions_in_a_stream(batch, formula, mode) -> None:
    """At the sample that makes a predicate undefined (prefix mode: the float monitor for one
    stream, the torch backend for two)."""
    mon = monitor(loads(f"signal x\nspec s = {formula}").spec(), mode=mode, batch=batch)
    good = [4.0] if batch is None else np.array([[4.0], [9.0]])
    bad = [-1.0] if batch is None else np.array([[4.0], [-9.0]])
    mon.update(good)
    where = "sample 1" if batch is None else "sample 1 of stream 1"
    with pytest.raises(StlTraceError, match=f"{where}: the robustness is undefined"):
        mon.update(bad)


@pytest.mark.parametrize("semantics", ["standard", "agm"])
def test_builtin_functions_in_stream_predicates(semantics: str) -> None:
    spec = loads(HEADER + "spec s = always[0, 2] (max(x, y, z) - hypot(x, y) / 2 > min(x, z, 0.1) "
                 "and sqrt(abs(y)) < 0.9)").spec()
    trace = np.random.default_rng(3).uniform(-1, 1, size=(2, 8, 3))
    offline = stlc.compile(spec, semantics).signal(torch.from_numpy(trace)).numpy()
    one, many = monitor(spec, semantics, "stream"), monitor(spec, semantics, "stream", batch=2)
    got_one = [x for k in range(8) for _, x in one.update(trace[0, k].tolist()).values]
    got_many = [x.numpy() for k in range(8) for _, x in many.update(trace[:, k]).values]
    assert close(np.array(got_one), offline[0], 1e-12)
    assert close(np.stack(got_many, 1), offline, 1e-12)


def test_a_prefix_monitor_that_would_not_fit_in_memory_is_refused_clearly() -> None:
    from stlc.errors import StlInputError

    spec = loads("signal x in [-1, 1]\nspec s = always[0, 1000000000000] x > 0\n", "huge.stl").spec()
    with pytest.raises(StlInputError, match="--mode stream") as info:
        monitor(spec, "standard", "prefix")
    assert info.value.file == "huge.stl"
    assert monitor(spec, "standard", "stream").update([0.5]).verdict == "undecided"  # the stream monitor copes


# ----------------------------------------------------------------------------- unbounded future operators

unbounded = st.recursive(leaves, lambda c: compound(c, future_unbounded=True), max_leaves=5)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(unbounded, st.integers(0, 2**32 - 1), st.integers(0, 3))
def test_unbounded_prefix_intervals_contain_every_continuation(formula, seed, more) -> None:
    """After each sample, the interval holds the offline robustness of the trace continued by any
    number of samples in the declared ranges (here: 0 to 3 more, at random or at the bounds), and
    ``finish()`` gives the offline robustness of the samples given."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    rng = np.random.default_rng(seed)
    trace = rng.uniform(-1, 1, size=(2, h + 4, 3))
    offline = stlc.compile(spec, "standard")
    mon = monitor(spec, "standard", "prefix", batch=2)
    for k in range(trace.shape[1]):
        v = mon.update(trace[:, k])
        lower, upper = v.lower.numpy(), v.upper.numpy()
        for tail in (rng.uniform(-1, 1, size=(2, more, 3)), np.full((2, more, 3), -1.0), np.full((2, more, 3), 1.0)):
            continued = np.concatenate([trace[:, : k + 1], tail], axis=1)
            if continued.shape[1] < h + 1:
                continue
            final = offline(torch.from_numpy(continued)).numpy()
            assert np.all(lower <= final + 1e-12) and np.all(upper >= final - 1e-12), (formula, k, lower, upper, final)
    done = mon.finish()
    assert close(done.lower.numpy(), offline(torch.from_numpy(trace)).numpy(), 0.0)
    assert done.lower.numpy().tolist() == done.upper.numpy().tolist()


def test_an_unbounded_always_is_violated_at_the_first_bad_sample_and_never_satisfied_early() -> None:
    spec = loads("signal x in [-1, 1]\nspec g = always x > 0\n").spec()
    mon = monitor(spec, "standard", "prefix")
    verdicts = [mon.update([v]) for v in (0.5, 0.2, -0.1, 0.4)]
    assert [v.verdict for v in verdicts] == ["undecided", "undecided", "violated", "violated"]
    assert (verdicts[1].lower, verdicts[1].upper) == (-1.0, 0.2)
    assert verdicts[2].decided_at == 2 and mon.finish().lower == pytest.approx(-0.1)


def test_unbounded_operators_are_refused_where_a_finite_horizon_is_needed() -> None:
    spec = loads("signal x in [-1, 1]\nspec g = G x > 0\n", "u.stl").spec()
    with pytest.raises(stlc.errors.StlError, match="stream mode emits rho\\(t\\) once the samples up to t \\+ horizon"):
        monitor(spec, "standard", "stream")
    with pytest.raises(stlc.errors.StlError, match="only under 'standard' semantics"):
        monitor(spec, "agm", "prefix")


def test_cli_monitor_of_an_unbounded_spec_ends_with_the_offline_value(tmp_path: Path) -> None:
    path = tmp_path / "g.stl"
    path.write_text("signal x in [-1, 1]\nspec g = always x > 0\n")
    r = CliRunner().invoke(main, ["monitor", str(path), "-"], input="x\n0.5\n0.2\n0.4\n")
    assert r.exit_code == EXIT_OK, r.output
    assert r.output.splitlines() == ["0: [-1, 0.5] undecided", "1: [-1, 0.2] undecided", "2: [-1, 0.2] undecided",
                                     "2: [0.2, 0.2] satisfied (end of input)"]
    r = CliRunner().invoke(main, ["monitor", str(path), "-", "--mode", "stream"], input="x\n0.5\n")
    assert r.exit_code == EXIT_INPUT and "use prefix mode (--mode prefix)" in r.output


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_a_past_lag_under_an_unbounded_always_keeps_the_interval_open(backend: str) -> None:
    """``always (historically[1, 1] x > 0)`` after x = 0.5: the next sample reaches the value only
    one step later, so nothing is decided yet (the continuation 0.5, -1, -1 has robustness -1).
    The unknown tail is horizon + 1 + the past lag long; it was horizon + 1, and said 'satisfied'.
    The interval also holds the answer if the trace ended at each sample (``always`` reads to the
    last sample): after 0.5 that is +inf (historically[1, 1] at step 0 reads before the trace), after
    0.5, -1 it is 0.5 (x(1) is read only from step 2 on); so the violation is certain at step 2."""
    spec = loads("signal x in [-1, 1]\nspec s = always (historically[1, 1] x > 0)\n").spec()
    mon = monitor(spec, "standard", "prefix", backend=backend)
    v = mon.update([0.5])
    assert (v.lower, v.upper, v.verdict) == (-1.0, math.inf, "undecided")
    offline = stlc.compile(spec, "standard")(torch.tensor([[[0.5], [-1.0], [-1.0]]], dtype=torch.float64))
    assert v.lower <= float(offline) <= v.upper
    v = mon.update([-1.0])
    assert (v.lower, v.upper, v.verdict) == (-1.0, 0.5, "undecided")
    v = mon.update([0.2])  # x(1) = -1 is the value at t = 2, now inside the trace: violated
    assert (v.upper, v.verdict, v.decided_at) == (-1.0, "violated", 2)
    assert mon.finish().upper == -1.0


# past operators without an upper bound but with a lower one: `since[a, inf)`, `once[a, inf)`
lagged_past = st.recursive(leaves, lambda c: st.one_of(
    compound(c, past_unbounded=False),
    st.builds(lambda a, x, y: f"({x}) since[{a}, inf) ({y})", st.integers(0, 3), c, c),
    st.builds(lambda a, x: f"once[{a}, inf) ({x})", st.integers(0, 3), c),
    st.builds(lambda a, x: f"historically[{a}, inf) ({x})", st.integers(0, 3), c)), max_leaves=5)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lagged_past, st.integers(0, 2**32 - 1), st.integers(1, 8))
def test_unbounded_past_operators_with_a_lower_bound_in_every_monitor(formula, seed, extra) -> None:
    """``since[a, inf)`` (and once/historically) with a > 0: the stream monitors (generated code
    for one stream, the graph for two) give the offline signal bit for bit, the offline signal is
    the brute-force reference, and the prefix monitor's backends agree. The stream monitors once
    ignored ``a`` of an unbounded since."""
    from tests.support.reference import STANDARD, rho

    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    length = h + extra
    trace = np.random.default_rng(seed).uniform(-1, 1, size=(2, length, 3))
    offline = stlc.compile(spec, "standard").signal(torch.from_numpy(trace)).numpy()
    signals = {name: trace[0, :, i].tolist() for i, name in enumerate("xyz")}
    ref = [rho(spec.formula, signals, t, STANDARD) for t in range(length - h)]
    assert close(offline[0], np.array(ref), 0.0), (formula, offline[0], ref)
    one, many = monitor(spec, "standard", "stream"), monitor(spec, "standard", "stream", batch=2)
    got_one = [x for k in range(length) for _, x in one.update(trace[0, k].tolist()).values]
    got_many = [x.numpy() for k in range(length) for _, x in many.update(trace[:, k]).values]
    assert close(np.array(got_one), offline[0], 0.0), (formula, got_one, offline[0])
    assert close(np.stack(got_many, 1), offline, 0.0)
    fast, slow = monitor(spec, "standard", "prefix"), monitor(spec, "standard", "prefix", backend="torch")
    for k in range(h + 1):
        a, b = fast.update(trace[0, k].tolist()), slow.update(trace[0, k].tolist())
        assert (a.lower, a.upper, a.verdict) == (b.lower, b.upper, b.verdict), (formula, k, a, b)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas, st.sampled_from(SEMANTICS), st.integers(0, 2**32 - 1), st.integers(0, 3), st.booleans())
def test_intervals_of_whole_traces_are_the_sample_by_sample_ones(formula, semantics, seed, extra, blocks) -> None:
    """``PrefixMonitor.intervals`` (every prefix in one pass, in blocks of rows or not) gives the
    intervals and verdicts of ``update`` fed sample by sample, bit for bit under max/min and AGM,
    samples outside the declared ranges and after the horizon included."""
    import stlc.monitor.online as monitors

    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    trace = np.random.default_rng(seed).uniform(-1.5, 1.5, size=(3, h + 1 + extra, 3))
    mon = monitor(spec, semantics, "prefix", batch=3)
    limit = monitors.INTERVAL_BLOCK_ELEMENTS
    monitors.INTERVAL_BLOCK_ELEMENTS = 2 * 3 * (h + 1) * 3 if blocks else limit  # two prefixes a block
    try:
        lower, upper, codes = mon.intervals(trace)
    finally:
        monitors.INTERVAL_BLOCK_ELEMENTS = limit
    names = {1: "satisfied", -1: "violated", 0: "undecided"}
    # smooth: torch's logsumexp rounds in the last bit by the batch's shape (seen: 1e-17)
    tolerance = 1e-12 if semantics == "smooth" else 0.0
    for k in range(trace.shape[1]):
        v = mon.update(trace[:, k])
        for got, want in ((v.lower.numpy(), lower[:, k]), (v.upper.numpy(), upper[:, k])):
            assert np.allclose(got, want, rtol=0, atol=tolerance, equal_nan=True), (formula, k, got, want)
        clear = (np.abs(lower[:, k]) > tolerance) & (np.abs(upper[:, k]) > tolerance)
        assert [names[c] for c in codes[clear, k]] == [x for x, ok in zip(v.verdict, clear) if ok], (formula, k)


def test_intervals_refuse_bad_traces_clearly() -> None:
    spec = loads(HEADER + "spec s = always[0, 3] x > 0").spec()
    mon = monitor(spec, "standard", "prefix", batch=2)
    trace = np.zeros((2, 4, 3))
    trace[1, 2, 0] = np.nan
    with pytest.raises(StlTraceError, match="sample 2 of stream 1: signal 'x' is nan"):
        mon.intervals(trace)
    with pytest.raises(StlTraceError, match="at least 4 samples"):
        mon.intervals(np.zeros((2, 3, 3)))
    unbounded = monitor(loads(HEADER + "spec s = always x > 0").spec(), "standard", "prefix", batch=2)
    with pytest.raises(ValueError, match="unbounded"):
        unbounded.intervals(np.zeros((2, 4, 3)))


def test_dividing_by_a_signal_that_is_zero_gives_the_offline_value_in_every_monitor() -> None:
    """``x / y`` at ``y = 0``: the float code of one stream divides as IEEE (an infinity, or NaN for
    0 / 0: the undefined-sample error), as the offline torch evaluation; it raised ZeroDivisionError
    until 2026-12-21."""
    from stlc.compile import Robustness
    from stlc.compile.semantics import make_semantics

    doc = loads("signal x, y\nspec low = always[0, 2] x / y >= -1\nspec high = eventually[0, 2] x / y <= -1\n")
    trace = [[2.0, 1.0], [-1.0, 0.0], [1.0, -0.0], [1.0, 2.0]]
    for name, expected in (("low", -math.inf), ("high", math.inf)):
        spec = doc.spec(name)
        for semantics in ("standard", "agm"):
            offline = Robustness(spec, make_semantics(semantics))(torch.tensor([trace], dtype=torch.float64)).item()
            assert offline == expected
            for mode in ("stream", "prefix"):
                mon = monitor(spec, semantics, mode)
                verdicts = [mon.update(sample) for sample in trace]
                got = dict(p for v in verdicts for p in v.values)[0] if mode == "stream" else verdicts[-1].lower
                assert got == offline, (name, semantics, mode, got)
    for mode in ("prefix", "stream"):  # at the sample itself (stream mode named sample 2, rho(0)'s, until 2026-12-21)
        with pytest.raises(StlTraceError, match="sample 0: the robustness is undefined"):
            monitor(doc.spec("low"), "standard", mode).update([0.0, 0.0])


@pytest.mark.parametrize("semantics, mode, formula", [
    *((semantics, mode, formula) for semantics in ("standard", "agm", "agm-unshifted", "smooth")
      for mode in ("stream", "prefix")
      for formula in ("always[0, 3] x / y >= 0", "eventually[1, 3] (x / y >= 0 and y <= 5)")),
    ("standard", "prefix", "eventually x / y >= 0")])  # unbounded: a prefix monitor under max/min only
@pytest.mark.parametrize("batch", [None, 3])
def test_an_undefined_predicate_is_reported_at_its_own_sample_in_every_monitor(semantics, mode, formula, batch) -> None:
    """0 / 0 at sample j (in stream 1 of a batch): the error names sample j (and the stream) in
    every mode, semantics and backend, where a value that depends on it is computed. AGM's and
    smooth's operators can hide a NaN: the prefix monitor on torch and the stream graph returned
    NaN bounds, or a number, for these until 2026-12-21. A prefix monitor of a bounded spec reads
    no sample after its horizon (3); stream mode and an unbounded spec read every sample."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # AGM's note on the predicates' ranges
        spec = loads(f"signal x, y\nspec s = {formula}").spec()
    reads_all = mode == "stream" or "[" not in formula
    for j in range(6):
        trace = np.ones((batch or 1, 6, 2))
        trace[-1 if batch is None else 1, j] = 0.0
        expected = f"sample {j}: " if batch is None else f"sample {j} of stream 1: "
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mon = monitor(spec, semantics, mode, batch=batch)
        try:
            for k in range(6):
                mon.update(trace[0, k].tolist() if batch is None else trace[:, k])
        except StlTraceError as error:
            assert expected + "the robustness is undefined" in str(error), (j, str(error))
            assert k == j
        else:
            assert not reads_all and j > 3, j
        if mode == "prefix" and batch is not None and "[" in formula:  # whole traces at once
            if j > 3:
                mon.intervals(trace)
            else:
                with pytest.raises(StlTraceError, match=expected + "the robustness is undefined"):
                    mon.intervals(trace)
