"""Explanations: the predicate and step that attain the standard robustness, checked against the
brute-force reference on random formulas, and by hand through the command line."""

from __future__ import annotations

import json

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile.explain import explain
from stlc.parse import ast, loads
from stlc.parse.analysis import horizon
from tests.support import run
from tests.support.reference import reference, rho
from tests.support.strategies import HEADER, unbounded_formulas


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(unbounded_formulas, st.integers(1, 6), st.integers(0, 2**32 - 1), st.integers(0, 3))
def test_the_witness_attains_the_robustness(formula: str, extra: int, seed: int, at: int) -> None:
    spec = loads(HEADER + f"spec s = {formula}").spec()
    h = horizon(spec.formula)
    trace = np.random.default_rng(seed).uniform(-1, 1, size=(h + extra + at, 3))
    f = stlc.compile(spec, "standard")
    at = min(at, trace.shape[0] - h - 1)
    why = explain(f, torch.from_numpy(trace), at)
    value = float(f.at(torch.from_numpy(trace), at))
    if why is None:  # a constant decides: true, false, or a window before the trace
        assert abs(value) == np.inf or value in (-np.inf, np.inf) or np.isinf(value)
        return
    assert why.value == value
    predicate = next(n for n in ast.walk(spec.formula) if isinstance(n, ast.Predicate)
                     and why.predicate == stlc.parse.format.format_node(n))
    data = {name: trace[:, i].tolist() for i, name in enumerate("xyz")}
    own = rho(predicate, data, why.step, reference("standard"))  # the predicate there, from scratch
    assert (-own if why.negated else own) == value
    assert dict(why.signals) == {n: trace[why.step, "xyz".index(n)] for n in dict(why.signals)}


def test_check_says_where_and_why(tmp_path) -> None:
    spec = tmp_path / "s.stl"
    spec.write_text("signal x, y\ndef near = eventually[0, 1] y >= 1.5\nspec s = always[0, 3] (x > 0 -> near)\n")
    trace = tmp_path / "t.csv"
    trace.write_text("t,x,y\n0,1,2\n0.5,1,1\n1,1,1.38\n1.5,-1,0\n2,1,1.6\n2.5,1,0\n")
    r = run("check", str(spec), str(trace))
    assert r.exit_code == 1
    # x > 0 at steps 1 and 2, where near is max(1 - 1.5, 1.38 - 1.5) = -0.12 at step 1; attained by y at step 2
    assert ("decided at step 2 (t = 1 s): y >= 1.5 [line 2] by -0.12 (y = 1.38), inside always[0, 3] > near > "
            "eventually[0, 1]") in r.output
    out = json.loads(run("check", str(spec), str(trace), "--json").stdout)["explanation"]
    assert out["step"] == 2 and out["time"] == 1.0 and out["predicate"] == "y >= 1.5" and out["signals"] == {"y": 1.38}
    assert json.loads(run("check", str(spec), str(trace), "--json", "--semantics", "agm").stdout)["explanation"] is None
