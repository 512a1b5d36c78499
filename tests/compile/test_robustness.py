"""The torch robustness compiler against the brute-force reference, rtamt, hand computations."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile import StlTraceError, StlWarning
from stlc.parse import StlError, ast, horizon, loads
from tests.support.reference import reference, rho
from tests.support.strategies import HEADER, close, formulas, rtamt_formulas, signals

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parents[2] / "tests" / "data"
SEMANTICS = ["standard", "agm", "agm-unshifted", "smooth"]

def _brute(spec: stlc.parse.Spec, trace: np.ndarray, sem: str, temperature: float = 10.0) -> np.ndarray:
    h = horizon(spec.formula)
    ref = reference(sem, temperature)
    out = np.empty((trace.shape[0], trace.shape[1] - h))
    for b in range(trace.shape[0]):
        data = {name: trace[b, :, i].tolist() for i, name in enumerate("xyz")}
        for t in range(trace.shape[1] - h):
            out[b, t] = rho(spec.formula, data, t, ref)
    return out


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas, st.sampled_from(SEMANTICS), st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_matches_brute_force_reference(formula: str, semantics: str, extra: int, seed: int) -> None:
    check_against_reference(formula, semantics, extra, seed)


def check_against_reference(formula: str, semantics: str, extra: int, seed: int) -> None:
    """The compiled signal, value at 0 and value at the last step against the brute-force reference."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    trace = signals(horizon(spec.formula) + extra, np.random.default_rng(seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StlWarning)
        f = stlc.compile(spec, semantics)
    got = f.signal(torch.from_numpy(trace)).numpy()
    want = _brute(spec, trace, semantics)
    assert got.shape == want.shape
    assert close(got, want), (formula, semantics, got, want)
    assert close(f(torch.from_numpy(trace)).numpy(), want[:, 0])
    assert close(f.at(torch.from_numpy(trace), got.shape[-1] - 1).numpy(), want[:, -1])


def _rtamt_text(node: ast.Node) -> str:
    """A resolved formula in rtamt's syntax."""
    from stlc.parse.format import format_node

    def iv(i: ast.Interval | None) -> str:
        return "" if i is None or i.hi is None else f"[{i.lo}:{i.hi}]"

    t = _rtamt_text
    if isinstance(node, ast.Predicate):
        return f"({format_node(node.left)} {node.op} {format_node(node.right)})"
    if isinstance(node, ast.Not):
        return f"(not {t(node.operand)})"
    if isinstance(node, (ast.And, ast.Or)):
        word = " and " if isinstance(node, ast.And) else " or "
        return "(" + word.join(t(o) for o in node.operands) + ")"
    if isinstance(node, ast.Implies):
        return f"({t(node.left)} implies {t(node.right)})"
    words = {ast.Always: "always", ast.Eventually: "eventually", ast.Historically: "historically", ast.Once: "once"}
    if type(node) in words:
        return f"({words[type(node)]}{iv(node.interval)}({t(node.operand)}))"
    if isinstance(node, (ast.Next, ast.Prev)):
        return f"({'next' if isinstance(node, ast.Next) else 'prev'}({t(node.operand)}))"
    if isinstance(node, (ast.Until, ast.Since)):
        word = "until" if isinstance(node, ast.Until) else "since"
        return f"({t(node.left)} {word}{iv(node.interval)} {t(node.right)})"
    raise TypeError(type(node).__name__)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rtamt_formulas, st.integers(2, 6), st.integers(0, 2**32 - 1))  # rtamt fails on 1 sample
def test_standard_matches_rtamt_discrete_time_offline(formula: str, extra: int, seed: int) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    trace = signals(h + extra, np.random.default_rng(seed))[0]
    want = rtamt_signal(spec, trace)[: trace.shape[0] - h]
    got = stlc.compile(spec, "standard").signal(torch.from_numpy(trace)).numpy()
    assert close(got, want, 1e-12), (formula, got, want)


def rtamt_signal(spec, trace: np.ndarray) -> np.ndarray:
    """rtamt's discrete-time offline robustness of ``spec`` on ``trace`` ``(T, 3)`` (signals x, y, z)."""
    import rtamt  # a test-only dependency, installed by the dev extra

    peer = rtamt.StlDiscreteTimeSpecification()
    for name in "xyz":
        peer.declare_var(name, "float")
    peer.spec = _rtamt_text(spec.formula)
    peer.parse()
    data = {"time": list(range(trace.shape[0]))}
    data.update({name: trace[:, i].tolist() for i, name in enumerate("xyz")})
    return np.array([v for _, v in peer.evaluate(data)])


# ----------------------------------------------------------------------------- hand-computed cases


def robustness(text: str, values: dict[str, list[float]], semantics: str, **options) -> float:
    doc = loads(text)
    f = stlc.compile(doc.spec(), semantics, **options)
    return float(f({k: torch.tensor([v], dtype=torch.float64) for k, v in values.items()})[0])


AGM_TEXT = "signal a, b, c in [-1, 1]\n"


@pytest.mark.parametrize(
    "formula, semantics, expected",
    [
        # all positive: (prod (1 + r))^(1/m) - 1
        ("a > 0 and b > 0 and c > 0", "agm", (1.5 * 1.2 * 1.1) ** (1 / 3) - 1),
        # unshifted: (prod r)^(1/m)
        ("a > 0 and b > 0 and c > 0", "agm-unshifted", (0.5 * 0.2 * 0.1) ** (1 / 3)),
        # nested pairs are not the flat conjunction (AGM is not associative)
        ("(a > 0 and b > 0) and c > 0", "agm", ((1.5 * 1.2) ** 0.5 * 1.1) ** 0.5 - 1),
    ],
)
def test_agm_conjunction_by_hand(formula: str, semantics: str, expected: float) -> None:
    got = robustness(AGM_TEXT + f"spec s = {formula}", {"a": [0.5], "b": [0.2], "c": [0.1]}, semantics)
    assert got == pytest.approx(expected, rel=1e-12)


def test_agm_branches_by_hand() -> None:
    values = {"a": [0.5], "b": [-0.2], "c": [-0.4]}
    # a violated conjunct: the mean of the negative parts over all m
    assert robustness(AGM_TEXT + "spec s = a > 0 and b > 0 and c > 0", values, "agm") == pytest.approx(-0.2)
    # a satisfied disjunct: the mean of the positive parts over all m
    assert robustness(AGM_TEXT + "spec s = a > 0 or b > 0 or c > 0", values, "agm") == pytest.approx(0.5 / 3)
    # all violated disjunction: 1 - (prod (1 - r))^(1/m)
    got = robustness(AGM_TEXT + "spec s = b > 0 or c > 0", values, "agm")
    assert got == pytest.approx(1 - (1.2 * 1.4) ** 0.5)
    got = robustness(AGM_TEXT + "spec s = b > 0 or c > 0", values, "agm-unshifted")
    assert got == pytest.approx(-((0.2 * 0.4) ** 0.5))


def test_agm_always_over_a_window_by_hand() -> None:
    xs = [0.1, 0.2, 0.4, -0.5, 0.3]
    got = robustness("signal a in [-1, 1]\nspec s = always[0, 2] a > 0", {"a": xs}, "agm")
    assert got == pytest.approx((1.1 * 1.2 * 1.4) ** (1 / 3) - 1)
    got = robustness("signal a in [-1, 1]\nspec s = always[1, 4] a > 0", {"a": xs}, "agm")
    assert got == pytest.approx(-0.5 / 4)
    got = robustness("signal a in [-1, 1]\nspec s = eventually[3, 4] a > 0", {"a": xs}, "agm")
    assert got == pytest.approx(0.3 / 2)


def test_standard_until_by_hand() -> None:
    # rho(p U[1,3] q, 0) = max over t' in [1, 3] of min(q(t'), min p on [0, t'-1])
    p = [0.9, 0.5, -0.2, 0.8]
    q = [-1.0, -0.3, 0.7, 0.6]
    got = robustness("signal p, q\nspec s = p > 0 until[1, 3] q > 0", {"p": p, "q": q}, "standard")
    assert got == pytest.approx(max(min(-0.3, 0.9), min(0.7, 0.9, 0.5), min(0.6, 0.9, 0.5, -0.2)))


def test_smooth_bounds_and_limit() -> None:
    text = "signal a, b in [-1, 1]\nspec s = always[0, 3] (a > 0 or b > 0)"
    rng = np.random.default_rng(3)
    values = {"a": rng.uniform(-1, 1, 4).tolist(), "b": rng.uniform(-1, 1, 4).tolist()}
    exact = robustness(text, values, "standard")
    for tau in (1.0, 10.0, 100.0):
        soft = robustness(text, values, "smooth", temperature=tau)
        # or over 2 adds at most log(2)/tau, always over 4 takes at most log(4)/tau
        assert exact - math.log(4) / tau - 1e-12 <= soft <= exact + math.log(2) / tau + 1e-12
    assert robustness(text, values, "smooth", temperature=1e4) == pytest.approx(exact, abs=1e-3)


def test_true_false_and_prev_conventions() -> None:
    doc = "signal a in [-1, 1]\n"
    assert robustness(doc + "spec s = true", {"a": [0.0]}, "standard") == math.inf
    assert robustness(doc + "spec s = false", {"a": [0.0]}, "agm") == -1.0
    assert robustness(doc + "spec s = prev a > 0", {"a": [-0.5, 0.2]}, "standard") == math.inf
    assert robustness(doc + "spec s = once[1, 2] a > 0", {"a": [0.5]}, "standard") == -math.inf


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("semantics", SEMANTICS)
def test_gradcheck(semantics: str) -> None:
    doc = loads("signal x, y in [-1, 1]\n"
                "spec s = eventually[0, 3] (x > 0.1 and y < 0.5) and always[1, 4] (x - y < 0.9) "
                "and (x > -0.5 until[0, 2] y > 0) and once[0, 2] y > -0.8")
    f = stlc.compile(doc.spec(), semantics)
    torch.manual_seed(0)
    # away from ties and branch switches, where the derivative exists
    trace = (torch.rand(2, 8, 2, dtype=torch.float64) * 1.6 - 0.8).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: f.signal(t), (trace,), eps=1e-7, atol=1e-6)


@pytest.mark.parametrize("semantics", ["agm", "agm-unshifted"])
def test_agm_gradients_are_finite_at_branch_boundaries(semantics: str) -> None:
    doc = loads("signal x, y in [-1, 1]\nspec s = always[0, 2] (x > 0 and y > 0) or eventually[0, 2] x > 0")
    f = stlc.compile(doc.spec(), semantics)
    trace = torch.tensor([[[0.0, 0.3], [0.2, 0.0], [-0.1, 0.0]]], dtype=torch.float64, requires_grad=True)
    f(trace).sum().backward()
    assert torch.isfinite(trace.grad).all()


# ----------------------------------------------------------------------------- the authors' data


@pytest.mark.parametrize("case, spec_file, spec_name, count", [
    ("case1", "cs1.stl", "phi1", 593), ("case2", "cs2.stl", "phi2", 1095)])
@pytest.mark.parametrize("semantics", ["standard", "agm", "agm-unshifted"])
def test_every_reference_trajectory_satisfies_its_spec(case, spec_file, spec_name, count, semantics) -> None:
    states = np.load(DATA / f"Q_{case}.npy")  # (N, n, K+1): the authors' satisfying trajectories
    assert states.shape[0] == count
    doc = stlc.load(ROOT / "specs" / spec_file)
    trace = torch.from_numpy(states[:, : len(doc.signals), :]).permute(0, 2, 1)
    values = stlc.compile(doc.spec(spec_name), semantics)(trace)
    assert values.shape == (count,)
    assert bool((values > 0).all()), f"{int((values <= 0).sum())} trajectories not satisfied"


# ----------------------------------------------------------------------------- long signals


@pytest.mark.parametrize("window", [10, 1000])
def test_million_samples_agree_with_numpy_brute_force(window: int) -> None:
    """10^6 samples, checked at 3000 random times against windows evaluated one by one."""
    rng = np.random.default_rng(7)
    x = rng.uniform(-1, 1, size=(1, 10**6))
    doc = loads(f"signal x in [-1, 1]\nspec g = always[0, {window - 1}] x > 0\n"
                f"spec f = eventually[0, {window - 1}] x > 0")
    trace = torch.from_numpy(x).unsqueeze(-1)
    times = rng.choice(x.shape[1] - window + 1, size=3000, replace=False)
    win = np.stack([x[0, t : t + window] for t in times])
    standard = stlc.compile(doc.spec("g"), "standard").signal(trace)[0].numpy()
    assert np.array_equal(standard[times], win.min(-1))
    agm = stlc.compile(doc.spec("g"), "agm").signal(trace)[0].numpy()
    pos = (win > 0).all(-1)
    want = np.where(pos, np.expm1(np.log1p(np.where(win > 0, win, 0)).mean(-1)), np.minimum(win, 0).mean(-1))
    assert np.max(np.abs(agm[times] - want)) < 1e-9
    soft = stlc.compile(doc.spec("f"), "smooth", temperature=5.0).signal(trace)[0].numpy()
    peak = win.max(-1, keepdims=True)
    want = peak[:, 0] + np.log(np.exp(5.0 * (win - peak)).sum(-1)) / 5.0
    assert np.max(np.abs(soft[times] - want)) < 1e-9


# ----------------------------------------------------------------------------- inputs and options


def test_mapping_input_needs_only_the_signals_read() -> None:
    doc = loads("signal x, y, unused\nspec s = always[0, 1] x > y")
    f = stlc.compile(doc.spec())
    out = f({"x": torch.tensor([[1.0, 2.0, 3.0]]), "y": torch.tensor([[0.5, 0.5, 0.5]])})
    assert out.tolist() == [0.5]
    assert f.signal({"x": [1.0, 2.0, 3.0], "y": [0.5, 0.5, 2.0]}).tolist() == [0.5, 1.0]


def test_unbatched_tensor_and_at() -> None:
    doc = loads("signal x\nspec s = eventually[0, 1] x > 0 and once[0, 3] x > 1")
    f = stlc.compile(doc.spec())
    trace = torch.tensor([[0.0], [2.0], [-1.0], [0.5], [-3.0]], dtype=torch.float64)
    assert f(trace).item() == -1.0
    assert f.signal(trace).shape == (4,)
    assert f.at(trace, 2).item() == pytest.approx(0.5)


def test_float32_and_dtype_default() -> None:
    doc = loads("signal x\nspec s = always[0, 2] x > 0")
    assert stlc.compile(doc.spec()).signal(torch.ones(1, 4, 1)).dtype == torch.float64
    assert stlc.compile(doc.spec(), dtype=torch.float32).signal(torch.ones(1, 4, 1)).dtype == torch.float32


def test_compile_accepts_a_document_with_one_spec() -> None:
    f = stlc.compile(loads("signal x\nspec s = x > 0"))
    assert f(torch.tensor([[[2.0]]])).item() == 2.0


@pytest.mark.parametrize(
    "trace, message",
    [
        (torch.ones(1, 2, 1), "the robustness at time 0 needs at least 3 samples (horizon 2), the trace has 2"),
        (torch.ones(1, 5, 2), "the trace has 2 channels but the spec declares 1 signals (x)"),
        (torch.ones(5), "a trace tensor has shape (batch, time, n) or (time, n), got (5,)"),
        (torch.tensor([[[1.0], [math.nan], [1.0]]]), "signal 'x' is nan at sample 1"),
        (torch.tensor([[[1.0]], [[1.0]], [[math.inf]]]).reshape(1, 3, 1).repeat(2, 1, 1).index_fill(0, torch.tensor([0]), 1.0),
         "signal 'x' is inf at sample 2 of trace 1"),
        ({"y": torch.ones(3)}, "missing signal(s) x (the trace has: y)"),
    ],
)
def test_bad_traces_get_clear_errors(trace, message: str) -> None:
    f = stlc.compile(loads("signal x\nspec s = always[0, 2] x > 0").spec())
    with pytest.raises(StlTraceError) as info:
        f(trace)
    assert info.value.message == message


def test_agm_warns_about_predicates_off_the_unit_range_and_normalises() -> None:
    doc = loads("signal x in [0, 10]\nsignal v\nspec s = always[0, 2] x >= 2 and eventually[0, 1] x < 9")
    with pytest.warns(StlWarning, match=r"predicate 'x >= 2' ranges over \[-2, 8\]"):
        stlc.compile(doc.spec(), "agm")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = stlc.compile(doc.spec(), "agm", normalize=True)
    # x >= 2 is divided by 8 and x < 9 by 9
    value = f({"x": torch.tensor([[4.0, 6.0, 10.0, 1.0]], dtype=torch.float64)})
    g = [2 / 8, 4 / 8, 8 / 8]
    e = [5 / 9, 3 / 9]
    want_g = math.exp(sum(math.log1p(v) for v in g) / 3) - 1
    want_e = sum(e) / 2
    assert value.item() == pytest.approx(math.exp((math.log1p(want_g) + math.log1p(want_e)) / 2) - 1)
    bad = loads("signal x in [0, 10]\nsignal v\nspec s = v > 0")
    with pytest.raises(StlError, match="signal 'v' has no declared range"):
        stlc.compile(bad.spec(), "agm", normalize=True)


def test_unknown_semantics() -> None:
    with pytest.raises(ValueError, match="unknown semantics 'fuzzy'; choose one of standard, agm"):
        stlc.compile(loads("signal x\nspec s = x > 0").spec(), "fuzzy")


def test_robustness_is_a_torch_module_that_moves_with_its_device() -> None:
    f = stlc.compile(loads("signal x\nspec s = x > 0").spec(), device="cpu")
    assert isinstance(f, torch.nn.Module)
    assert "horizon=0" in repr(f)


def test_undefined_expressions_are_reported_not_returned_as_nan() -> None:
    f = stlc.compile(loads("signal x\nspec s = always[0, 1] sqrt(x) > 0.5").spec())
    with pytest.raises(StlTraceError, match=r"the robustness at time 1 is undefined \(NaN\)"):
        f.signal(torch.tensor([[[1.0], [4.0], [-1.0]]], dtype=torch.float64))


@pytest.mark.parametrize("semantics", ["standard", "agm", "agm-unshifted", "smooth"])
@pytest.mark.parametrize("formula", [
    "historically[2, 1000000000] x > 0", "once[0, 1000000000] x > 0.3", "x > -0.5 since[1, 1000000000] y > 0.2",
    "historically[50, 60] x > 0", "once[30, 40] x > 0", "x > 0 since[25, 99] y > 0",
])
def test_past_windows_longer_than_the_trace_are_the_windows_cut_to_it(formula: str, semantics: str) -> None:
    """A past bound far beyond the trace costs the trace, not the bound, and means what the
    definitions say (windows reaching before the start are empty)."""
    spec = loads(HEADER + f"spec s = {formula}").spec()
    trace = signals(20, np.random.default_rng(7))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StlWarning)
        got = stlc.compile(spec, semantics).signal(torch.from_numpy(trace)).numpy()
    assert close(got, _brute(spec, trace, semantics)), (formula, semantics)
