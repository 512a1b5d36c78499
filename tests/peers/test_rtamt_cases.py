"""rtamt's own discrete-time tests, case by case, as a differential test of stlc.

Each case is what one of rtamt's tests asserts (repository nickovic/rtamt, ``tests/python/``, the
file and test named with it): its spec, its input, rtamt's expected values. stlc's spec is the same
formula in stlc's language, with a signal used as a formula (rtamt's ``req and gnt``) written as the
predicate ``req > 0``, whose robustness is the signal itself, and an expression (``req + gnt``) as
``req + gnt > 0``. The cases were written from what the tests assert; no code of rtamt's is used.

The offline cases are checked at every step under ``--end truncate`` (rtamt's convention: windows
cut at the last sample; it decides only the last values of ``next``, ``always``, ``eventually``
and ``until``), and through ``stlc check`` at step 0 under both policies. rtamt's online cases are
its past operators and its running ``always``/``eventually`` (the robustness of the prefix so far):
stlc's offline past operators at the same step, and the bounds of stlc's prefix monitor. ``iff`` and
``xor`` are the one documented difference (docs/semantics.md): rtamt gives -|a - b| and |a - b|,
stlc the min/max of their Boolean definitions; their cases assert stlc's values and rtamt's as the
difference says.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from stlc.compile import make_semantics
from stlc.compile.ends import EndRobustness
from stlc.monitor import monitor
from stlc.parse import loads
from tests.support import run

INF = math.inf
REQ = [100, -1, -2, 5, -1]  # rtamt's 'a' / 'req' (semantics and api tests)
GNT = [20, -2, 10, 4, -1]  # 'b' / 'gnt'
OFF = "semantics/test_stl_discrete_time_offline_evaluation.py"
API = "api/test_stl_discrete_time_offline_specification.py"
ON = "semantics/test_stl_discrete_time_online_update.py"

#: (rtamt test, rtamt's spec, stlc's formula over signals a and b, inputs (a, b), rtamt's expected values).
OFFLINE = [
    (f"{OFF}::test_constant", "5.0", "5 > 0", None, [5, 5, 5, 5, 5]),
    (f"{API}::test_constant_1", "out = 5", "5 > 0", None, [5, 5, 5, 5, 5]),
    (f"{OFF}::test_addition", "a + b", "a + b > 0", None, [120, -3, 8, 9, -2]),
    (f"{OFF}::test_subtraction", "(a - b)", "(a - b) > 0", None, [80, 1, -12, 1, 0]),
    (f"{OFF}::test_multiplication", "a * b", "a * b > 0", None, [2000, 2, -20, 20, 1]),
    (f"{OFF}::test_division", "a / b", "a / b > 0", None, [100 / 20, -1 / -2, -2 / 10, 5 / 4, -1 / -1]),
    (f"{OFF}::test_abs", "abs(a)", "abs(a) > 0", None, [100, 1, 2, 5, 1]),
    (f"{OFF}::test_sqrt", "sqrt(a)", "sqrt(a) > 0", ([1, 2.2, 0.5], [0, 0, 0]),
     [math.sqrt(1), math.sqrt(2.2), math.sqrt(0.5)]),
    (f"{API}::test_sqrt", "out = sqrt(abs(req))", "sqrt(abs(a)) > 0", None, [math.sqrt(abs(v)) for v in REQ]),
    (f"{OFF}::test_exp", "exp(a)", "exp(a) > 0", ([1, 2.2, 0.5], [0, 0, 0]), [math.exp(1), math.exp(2.2), math.exp(0.5)]),
    (f"{API}::test_exp", "out = exp(req)", "exp(a) > 0", None, [math.exp(v) for v in REQ]),
    (f"{OFF}::test_pow", "pow(a, b)", "pow(a, b) > 0", ([1, 2.2, 0.5], [2, 0.3, 2]),
     [math.pow(1, 2), math.pow(2.2, 0.3), math.pow(0.5, 2)]),
    (f"{API}::test_pow", "out = pow(2.2,req)", "pow(2.2, a) > 0", None, [math.pow(2.2, v) for v in REQ]),
    (f"{OFF}::test_previous", "prev(a)", "prev (a > 0)", None, [INF, 100, -1, -2, 5]),
    (f"{API}::test_strong_previous", "out = s_prev req", "s_prev (a > 0)", None, [-INF, 100, -1, -2, 5]),
    (f"{OFF}::test_next", "next(a)", "next (a > 0)", None, [-1, -2, 5, -1, INF]),
    (f"{API}::test_strong_next", "out = s_next req", "s_next (a > 0)", None, [-1, -2, 5, -1, -INF]),
    (f"{OFF}::test_and", "a and b", "a > 0 and b > 0", None, [20, -2, -2, 4, -1]),
    (f"{OFF}::test_or", "a or b", "a > 0 or b > 0", None, [100, -1, 10, 5, -1]),
    (f"{OFF}::test_implies", "a -> b", "a > 0 -> b > 0", None, [20, 1, 10, 4, 1]),
    (f"{OFF}::test_always", "always(a)", "always (a > 0)", None, [-2, -2, -2, -1, -1]),
    (f"{OFF}::test_always_0_1", "always[0,1](a)", "always[0, 1] (a > 0)", None, [-1, -2, -2, -1, -1]),
    (f"{OFF}::test_historically", "historically(a)", "historically (a > 0)", None, [100, -1, -2, -2, -2]),
    (f"{OFF}::test_once", "once(a)", "once (a > 0)", None, [100, 100, 100, 100, 100]),
    (f"{OFF}::test_eventually", "eventually(a)", "eventually (a > 0)", None, [100, 5, 5, 5, -1]),
    (f"{OFF}::test_eventually_0_1", "eventually[0,1](a)", "eventually[0, 1] (a > 0)", None, [100, -1, 5, 5, -1]),
    (f"{OFF}::test_since", "a since b", "a > 0 since b > 0", None, [20, -1, 10, 5, -1]),
    (f"{OFF}::test_until", "a until b", "a > 0 until b > 0", None, [20, -1, 10, 4, -1]),
    (f"{OFF}::test_until_0_1", "a until[0,1] b", "a > 0 until[0, 1] b > 0", None, [20, -1, 10, 4, -1]),
    (f"{OFF}::test_once_0_1", "once[0,1](a)", "once[0, 1] (a > 0)", None, [100, 100, -1, 5, 5]),
    (f"{OFF}::test_once_1_2", "once[1,2](a)", "once[1, 2] (a > 0)", None, [-INF, 100, 100, -1, 5]),
    (f"{OFF}::test_historically_0_1", "historically[0,1](a)", "historically[0, 1] (a > 0)", None,
     [100, -1, -2, -2, -1]),
    (f"{OFF}::test_historically_1_2", "historically[1,2](a)", "historically[1, 2] (a > 0)", None,
     [INF, 100, -1, -2, -2]),
    (f"{OFF}::test_since_0_1", "a since[0,1] b", "a > 0 since[0, 1] b > 0", None, [20, -1, 10, 5, -1]),
    (f"{OFF}::test_not", "not(a)", "not (a > 0)", None, [-100, 1, 2, -5, 1]),
    (f"{OFF}::test_rise", "rise(a)", "rise(a > 0)", None, [100, -100, -2, 2, -5]),
    (f"{OFF}::test_fall", "fall(a)", "fall(a > 0)", None, [-100, 1, -1, -5, 1]),
    (f"{OFF}::test_predicate_leq", "a <= b", "a <= b", None, [-80, -1, 12, -1, 0]),
    (f"{OFF}::test_predicate_less", "a < b", "a < b", None, [-80, -1, 12, -1, 0]),
    (f"{OFF}::test_predicate_geq", "a >= b", "a >= b", None, [80, 1, -12, 1, 0]),
    (f"{OFF}::test_predicate_greater", "a > b", "a > b", None, [80, 1, -12, 1, 0]),
    (f"{OFF}::test_predicate_eq", "a == b", "a == b", None, [-80, -1, -12, -1, 0]),
    (f"{OFF}::test_predicate_neq", "a !== b", "a !== b", None, [80, 1, 12, 1, 0]),
]
#: The api file repeats each semantics case over req and gnt: the same values (its other tests above).
OFFLINE += [(f"{API}::test_{name}", spec, formula, None, want) for name, spec, formula, want in [
    ("addition", "out = req + gnt", "a + b > 0", [120, -3, 8, 9, -2]),
    ("previous", "out = prev req", "prev (a > 0)", [INF, 100, -1, -2, 5]),
    ("next", "out = next req", "next (a > 0)", [-1, -2, 5, -1, INF]),
    ("always", "out = always req", "always (a > 0)", [-2, -2, -2, -1, -1]),
    ("always_0_1", "out = always[0,1] req", "always[0, 1] (a > 0)", [-1, -2, -2, -1, -1]),
    ("eventually_0_1", "out = eventually[0,1] req", "eventually[0, 1] (a > 0)", [100, -1, 5, 5, -1]),
    ("until_0_1", "out = req until[0,1] gnt", "a > 0 until[0, 1] b > 0", [20, -1, 10, 4, -1]),
    ("historically_1_2", "out = historically[1,2] req", "historically[1, 2] (a > 0)", [INF, 100, -1, -2, -2]),
    ("rise", "out = rise(req)", "rise(a > 0)", [100, -100, -2, 2, -5]),
    ("fall", "out = fall(req)", "fall(a > 0)", [-100, 1, -1, -5, 1]),
]]

#: rtamt's iff and xor (-|a - b|, |a - b|) against stlc's (min/max of their Boolean definitions).
DIFFERENT = [
    (f"{OFF}::test_iff", "a iff b", "a > 0 <-> b > 0", [-80, -1, -12, -1, 0]),
    (f"{OFF}::test_xor", "a xor b", "a > 0 xor b > 0", [80, 1, 12, 1, 0]),
]

#: rtamt's online updates after each sample: (test, stlc formula, what of stlc gives it, rtamt's values).
#: 'offline': the formula at that step (past operators need nothing later); 'upper'/'lower': the
#: prefix monitor's bound after that sample (rtamt's online always / eventually of the prefix so far).
ONLINE = [
    (f"{ON}::test_previous", "prev (a > 0)", "offline", [INF, 100, -1, -2, 5]),
    (f"{ON}::test_and", "a > 0 and b > 0", "offline", [20, -2, -2, 4, -1]),
    (f"{ON}::test_or", "a > 0 or b > 0", "offline", [100, -1, 10, 5, -1]),
    (f"{ON}::test_implies", "a > 0 -> b > 0", "offline", [20, 1, 10, 4, 1]),
    (f"{ON}::test_always", "always (a > 0)", "upper", [100, -1, -2, -2, -2]),
    (f"{ON}::test_historically", "historically (a > 0)", "offline", [100, -1, -2, -2, -2]),
    (f"{ON}::test_once", "once (a > 0)", "offline", [100, 100, 100, 100, 100]),
    (f"{ON}::test_eventually", "eventually (a > 0)", "lower", [100, 100, 100, 100, 100]),
    (f"{ON}::test_since", "a > 0 since b > 0", "offline", [20, -1, 10, 5, -1]),
    (f"{ON}::test_once_0_1", "once[0, 1] (a > 0)", "offline", [100, 100, -1, 5, 5]),
    (f"{ON}::test_once_1_2", "once[1, 2] (a > 0)", "offline", [-INF, 100, 100, -1, 5]),
    (f"{ON}::test_historically_0_1", "historically[0, 1] (a > 0)", "offline", [100, -1, -2, -2, -1]),
    (f"{ON}::test_historically_1_2", "historically[1, 2] (a > 0)", "offline", [INF, 100, -1, -2, -2]),
    (f"{ON}::test_since_0_1", "a > 0 since[0, 1] b > 0", "offline", [20, -1, 10, 5, -1]),
    (f"{ON}::test_not", "not (a > 0)", "offline", [-100, 1, 2, -5, 1]),
    (f"{ON}::test_rise", "rise(a > 0)", "offline", [100, -100, -2, 2, -5]),
    (f"{ON}::test_fall", "fall(a > 0)", "offline", [-100, 1, -1, -5, 1]),
    (f"{ON}::test_predicate_eq", "a == b", "offline", [-80, -1, -12, -1, 0]),
    (f"{ON}::test_predicate_neq", "a !== b", "offline", [80, 1, 12, 1, 0]),
    (f"{ON}::test_predicate_leq", "a <= b", "offline", [-80, -1, 12, -1, 0]),
    (f"{ON}::test_predicate_geq", "a >= b", "offline", [80, 1, -12, 1, 0]),
]


def _spec(formula: str):
    return loads(f"signal a, b\nspec s = {formula}\n").spec()


def _trace(inputs) -> np.ndarray:
    a, b = inputs if inputs is not None else (REQ, GNT)
    return np.column_stack([np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)])


def _every_step(formula: str, trace: np.ndarray, end: str = "truncate") -> list[float]:
    f = EndRobustness(_spec(formula), make_semantics("standard"), end=end)
    return f.evaluate_padded(torch.from_numpy(trace)[None])[0, 0, : trace.shape[0]].tolist()


@pytest.mark.parametrize("case", OFFLINE, ids=[c[0].split("::")[1] + ("-api" if c[0].startswith("api") else "")
                                              for c in OFFLINE])
def test_rtamts_offline_cases(case) -> None:
    _, _, formula, inputs, want = case
    trace = _trace(inputs)
    assert _every_step(formula, trace) == pytest.approx(want, rel=1e-12), formula


def test_rtamts_cases_through_stlc_check(tmp_path: Path) -> None:
    """Step 0 of every offline case by the command line: truncate is rtamt's value; the default policy
    agrees wherever no window reads past the end, and bounds it otherwise."""
    for name, _, formula, inputs, want in OFFLINE:
        trace = _trace(inputs)
        (tmp_path / "s.stl").write_text(f"signal a, b\nspec s = {formula}\n")
        (tmp_path / "t.csv").write_text("a,b\n" + "".join(f"{float(r[0])!r},{float(r[1])!r}\n" for r in trace))
        got = json.loads(run("check", str(tmp_path / "s.stl"), str(tmp_path / "t.csv"), "--end", "truncate",
                             "--json").stdout)
        assert float(got["robustness"]) == pytest.approx(want[0], rel=1e-12), (name, got)  # JSON: "inf" as a string
        bounded = json.loads(run("check", str(tmp_path / "s.stl"), str(tmp_path / "t.csv"), "--json").stdout)
        lower, upper = float(bounded["lower"]), float(bounded["upper"])
        if bounded["exact"]:
            assert lower == upper == float(got["lower"]), name
        else:
            assert lower <= upper, name


@pytest.mark.parametrize("case", DIFFERENT, ids=[c[0].split("::")[1] for c in DIFFERENT])
def test_iff_and_xor_differ_from_rtamt_as_documented(case) -> None:
    _, _, formula, rtamt_values = case
    a, b = np.array(REQ, dtype=float), np.array(GNT, dtype=float)
    got = np.array(_every_step(formula, _trace(None)))
    iff = np.minimum(np.maximum(-a, b), np.maximum(-b, a))
    assert got.tolist() == (iff if "<->" in formula else -iff).tolist()
    assert np.abs(a - b).tolist() == (np.array(rtamt_values) * (-1 if "<->" in formula else 1)).tolist()


@pytest.mark.parametrize("case", ONLINE, ids=[c[0].split("::")[1] for c in ONLINE])
def test_rtamts_online_cases(case) -> None:
    _, formula, how, want = case
    trace = _trace(None)
    if how == "offline":
        got = _every_step(formula, trace)
    else:
        mon = monitor(_spec(formula), "standard")
        got = [getattr(mon.update(row.tolist()), how) for row in trace]
    assert got == pytest.approx(want, rel=1e-12), formula


def test_every_operator_rtamt_tests_is_covered() -> None:
    """The operators of the cases above: each of rtamt's discrete-time operators in one case at least."""
    written = " ".join(c[2] for c in OFFLINE) + " " + " ".join(c[2] for c in DIFFERENT)
    for word in ("+", "-", "*", "/", "abs(", "sqrt(", "exp(", "pow(", "prev", "s_prev", "next", "s_next", " and ",
                 " or ", "->", "<->", "xor", "always", "always[", "historically", "historically[", "once", "once[",
                 "eventually", "eventually[", "since", "since[", "until", "until[", "not", "rise(", "fall(", "<=",
                 " < ", ">=", " > ", "==", "!=="):
        assert word in written, word


@pytest.mark.parametrize("stlc_text, rtamt_text", [
    ("a > 0 unless[1, 3] b > 0", "(a > 0) unless[1:3] (b > 0)"),
    # rtamt's parser fails on an unless without an interval (it reads the missing interval): its definition
    ("a > 0 unless b > 0", "(always (a > 0)) or ((a > 0) until (b > 0))"),
    ("always[0, 2] (rise(a > 0) -> eventually[0, 2] fall(b > 0))", "always[0:2] (rise(a > 0) implies eventually[0:2] fall(b > 0))"),
    ("s_next (a > 0) or s_prev (b > 0.5)", "(s_next (a > 0)) or (s_prev (b > 0.5))"),
    ("always (a == b or a !== 0.5)", "always ((a == b) or (a !== 0.5))"),
    ("pow(abs(a), 2) < 0.25 until[0, 2] b > 0", "(pow(abs(a), 2) < 0.25) until[0:2] (b > 0)"),
])
@pytest.mark.parametrize("seed", range(4))
def test_rtamts_vocabulary_against_rtamt_itself(stlc_text: str, rtamt_text: str, seed: int) -> None:
    """The operators no rtamt test covers (unless) and the new ones in formulas: rtamt's offline
    monitor at every step, stlc under --end truncate."""
    import rtamt  # a test-only dependency, installed by the dev extra

    trace = np.round(np.random.default_rng(seed).uniform(-1, 1, size=(9, 2)), 2)
    trace[3, 1] = trace[3, 0]  # a == b somewhere
    peer = rtamt.StlDiscreteTimeSpecification()
    peer.declare_var("a", "float")
    peer.declare_var("b", "float")
    peer.spec = rtamt_text
    peer.parse()
    want = [v for _, v in peer.evaluate({"time": list(range(9)), "a": trace[:, 0].tolist(), "b": trace[:, 1].tolist()})]
    assert _every_step(stlc_text, trace) == pytest.approx(want, rel=1e-12, abs=1e-15), stlc_text
