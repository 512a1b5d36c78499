"""Resolution and static analysis of well-formed specifications."""

from __future__ import annotations

import math

import pytest

from stlc.parse import ast, horizon, loads, past_depth, signals_used


def spec(text: str, name: str | None = None) -> ast.Node:
    return loads(text).spec(name).formula


def test_definition_reference_stays_one_node() -> None:
    f = spec("signal x, y\ndef A = x > 0 and y > 0\nspec s = A and x < 1 and y < 1")
    assert isinstance(f, ast.And) and len(f.operands) == 3
    ref = f.operands[0]
    assert isinstance(ref, ast.Ref) and ref.name == "A" and ref.args == ()
    assert isinstance(ref.body, ast.And) and len(ref.body.operands) == 2


def test_parameters_are_substituted_and_names_kept() -> None:
    f = spec("signal x\nconst W = 10\ndef above(a) = (x - a)/W >= 0\nspec s = above(3)")
    assert isinstance(f, ast.Ref) and f.name == "above"
    assert f.args == (ast.Number(3.0),)
    pred = f.body
    assert pred == ast.Predicate(
        ast.BinOp("/", ast.BinOp("-", ast.Signal("x"), ast.Number(3.0)), ast.Constant("W", 10.0)),
        ">=", ast.Number(0.0),
    )


def test_expression_definitions_and_builtins() -> None:
    doc = loads("signal x, y\ndef d2(cx, cy) = (x - cx)^2 + (y - cy)^2\nspec s = always[0, 3] sqrt(d2(1, 2)) <= hypot(1, 1)")
    assert doc.definitions["d2"].kind == "expression"
    f = doc.spec().formula
    pred = f.operand
    assert isinstance(pred.left, ast.Builtin) and pred.left.func == "sqrt"
    assert isinstance(pred.left.args[0], ast.Ref) and pred.left.args[0].name == "d2"
    assert pred.right == ast.Builtin("hypot", (ast.Number(1.0), ast.Number(1.0)))


def test_parametric_intervals() -> None:
    f = spec("signal x\nconst K = 4\ndef reach(T) = eventually[0, T] x > 0\nspec s = reach(K + 1) and always[1, K] x < 9")
    assert f.operands[0].body.interval.hi == 5
    assert f.operands[1].interval.lo == 1 and f.operands[1].interval.hi == 4
    assert horizon(f) == 5


def test_constants_may_refer_forward_and_fold() -> None:
    doc = loads("const b = a * 2\nconst a = sqrt(16) + max(1, 2, 3) - abs(-1)\nsignal x\nspec s = x > b")
    assert doc.constants == {"a": 6.0, "b": 12.0}


def test_signal_ranges_and_order() -> None:
    doc = loads("signal x, y in [0, 2 * 5]\nsignal theta\nsignal v in [-1, 1]\nspec s = x > 0")
    assert doc.signals == ("x", "y", "theta", "v")
    info = doc.signal_info
    assert (info["y"].lower, info["y"].upper, info["y"].index) == (0.0, 10.0, 1)
    assert not info["theta"].bounded and info["v"].bounded


def test_specs_may_refer_to_specs() -> None:
    doc = loads("signal x\nspec a = eventually[0, 2] x > 0\nspec b = always[0, 3] a")
    f = doc.spec("b").formula
    assert isinstance(f.operand, ast.Ref) and f.operand.name == "a"
    assert horizon(f) == 5


def test_past_intervals_default_to_unbounded() -> None:
    f = spec("signal x\nspec s = historically x > 0 and once[1, 3] x > 1 and x > 0 since x > 1")
    assert f.operands[0].interval.lo == 0 and f.operands[0].interval.hi is None
    assert past_depth(f) == math.inf


@pytest.mark.parametrize(
    "formula, hrz, depth",
    [
        ("x > 0", 0, 0),
        ("always[2, 7] x > 0", 7, 0),
        ("eventually[1, 10] (x > 0) and eventually[11, 20] x < 1 and always[0, 20] x < 5", 20, 0),
        ("always[0, 7] (eventually[0, 3] x > 0 and eventually[0, 3] x < 1)", 10, 0),
        ("x > 0 until[1, 5] always[0, 2] x < 1", 7, 0),
        ("always[0, 2] x > 0 until[0, 3] x < 1", 5, 0),
        ("next next x > 0", 2, 0),
        ("prev x > 0 and once[0, 4] x > 1", 0, 4),
        ("historically[0, 3] eventually[0, 2] x > 0", 2, 3),
        ("always[0, 5] (x > 0 since[1, 2] prev x < 1)", 5, 3),
        ("true", 0, 0),
    ],
)
def test_horizon_and_past_depth(formula: str, hrz: int, depth: int) -> None:
    f = spec(f"signal x\nspec s = {formula}")
    assert horizon(f) == hrz
    assert past_depth(f) == depth


def test_signals_used_in_order_of_first_use() -> None:
    f = spec("signal a, b, c, d\nspec s = c > 0 and a > b")
    assert signals_used(f) == ("c", "a", "b")


def test_case_study_specs_have_the_papers_horizons() -> None:
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "specs"
    cs1 = loads((root / "cs1.stl").read_text(), "cs1.stl")
    phi1 = cs1.spec("phi1").formula
    assert cs1.horizon("phi1") == 20
    assert isinstance(phi1, ast.And) and len(phi1.operands) == 3  # a conjunction of three
    assert cs1.signals == ("x", "y", "theta")
    cs2 = loads((root / "cs2.stl").read_text(), "cs2.stl")
    assert cs2.horizon("phi2") == 10
    assert cs2.definitions["psi"].kind == "formula"


def test_exponential_sharing_does_not_blow_up() -> None:
    lines = ["signal x", "def A0 = x > 0"]
    lines += [f"def A{i} = A{i - 1} and A{i - 1}" for i in range(1, 40)]
    lines.append("spec s = A39")
    f = loads("\n".join(lines)).spec().formula
    assert f.name == "A39"
