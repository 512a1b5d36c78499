"""Precedence, associativity, n-ary chains, aliases and names, written out by hand."""

from __future__ import annotations

import pytest

from stlc.parse import ast, loads, parse_module
from stlc.parse.format import format_module
from stlc.parse.ast import (
    Always,
    And,
    BinOp,
    BoolConst,
    Call,
    Eventually,
    Historically,
    Iff,
    Implies,
    Interval,
    Name,
    Neg,
    Next,
    Not,
    Number,
    Once,
    Or,
    Predicate,
    Prev,
    Since,
    Until,
)


def formula(text: str) -> ast.Node:
    """The raw formula of ``spec s = TEXT``."""
    module = parse_module(f"spec s = {text}")
    (stmt,) = module.statements
    assert isinstance(stmt, ast.SpecDecl)
    return stmt.formula


def n(v: float) -> Number:
    return Number(float(v))


def p(name: str, op: str = ">", v: float = 0) -> Predicate:
    return Predicate(Name(name), op, n(v))


def iv(a: int, b: int) -> Interval:
    return Interval(n(a), n(b))


a, b, c, d = p("a"), p("b"), p("c"), p("d")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("a > 0 and b > 0 and c > 0", And((a, b, c))),
        ("(a > 0 and b > 0) and c > 0", And((And((a, b)), c))),
        ("a > 0 and (b > 0 and c > 0)", And((a, And((b, c))))),
        ("a > 0 or b > 0 and c > 0", Or((a, And((b, c))))),
        ("a > 0 or b > 0 or c > 0 and d > 0", Or((a, b, And((c, d))))),
        ("a > 0 -> b > 0 -> c > 0", Implies(a, Implies(b, c))),
        ("(a > 0 -> b > 0) -> c > 0", Implies(Implies(a, b), c)),
        ("a > 0 or b > 0 -> c > 0", Implies(Or((a, b)), c)),
        ("a > 0 <-> b > 0 -> c > 0", Iff(a, Implies(b, c))),
        ("a > 0 iff b > 0", Iff(a, b)),
        ("a > 0 implies b > 0", Implies(a, b)),
        ("not a > 0 and b > 0", And((Not(a), b))),
        ("!a > 0 & b > 0 | c > 0", Or((And((Not(a), b)), c))),
        ("always[0, 5] a > 0 and b > 0", And((Always(iv(0, 5), a), b))),
        ("always[0:5] (a > 0 and b > 0)", Always(iv(0, 5), And((a, b)))),
        ("G[0,5] F[1,2] a > 0", Always(iv(0, 5), Eventually(iv(1, 2), a))),
        ("not always[0, 1] not a > 0", Not(Always(iv(0, 1), Not(a)))),
        ("a > 0 until[0, 5] b > 0", Until(iv(0, 5), a, b)),
        ("a > 0 U[0, 5] b > 0 U[1, 2] c > 0", Until(iv(0, 5), a, Until(iv(1, 2), b, c))),
        ("a > 0 until[0, 5] b > 0 and c > 0", And((Until(iv(0, 5), a, b), c))),
        ("a > 0 and b > 0 until[0, 5] c > 0", And((a, Until(iv(0, 5), b, c)))),
        ("not a > 0 until[0, 2] b > 0", Until(iv(0, 2), Not(a), b)),
        ("a > 0 since b > 0", Since(None, a, b)),
        ("a > 0 S[1, 3] b > 0", Since(iv(1, 3), a, b)),
        ("historically a > 0", Historically(None, a)),
        ("once[2, 4] a > 0", Once(iv(2, 4), a)),
        ("H[0, 3] a > 0 and O[1, 1] b > 0", And((Historically(iv(0, 3), a), Once(iv(1, 1), b)))),
        ("next a > 0", Next(a)),
        ("X X a > 0", Next(Next(a))),
        ("prev a > 0 or Y b > 0", Or((Prev(a), Prev(b)))),
        ("true and false", And((BoolConst(True), BoolConst(False)))),
    ],
)
def test_formula_structure(text: str, expected: ast.Node) -> None:
    assert formula(text) == expected


x, y = Name("x"), Name("y")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("x - 1 - 2", BinOp("-", BinOp("-", x, n(1)), n(2))),
        ("x - (1 - 2)", BinOp("-", x, BinOp("-", n(1), n(2)))),
        ("x + 2 * y", BinOp("+", x, BinOp("*", n(2), y))),
        ("(x + 2) * y", BinOp("*", BinOp("+", x, n(2)), y)),
        ("x / 2 / y", BinOp("/", BinOp("/", x, n(2)), y)),
        ("x ^ 2 ^ 3", BinOp("^", x, BinOp("^", n(2), n(3)))),
        ("-x ^ 2", Neg(BinOp("^", x, n(2)))),
        ("(-x) ^ 2", BinOp("^", Neg(x), n(2))),
        ("x ^ -2", BinOp("^", x, Neg(n(2)))),
        ("-x * y", BinOp("*", Neg(x), y)),
        ("x * -y", BinOp("*", x, Neg(y))),
        ("- -x", Neg(Neg(x))),
        ("1.5e-3 + .5 + 2. + 3E+2", BinOp("+", BinOp("+", BinOp("+", n(1.5e-3), n(0.5)), n(2.0)), n(300.0))),
        ("hypot(x - 1, y) + abs(x)", BinOp("+", Call("hypot", (BinOp("-", x, n(1)), y)), Call("abs", (x,)))),
        ("f()", Call("f", ())),
    ],
)
def test_arithmetic_structure(text: str, expected: ast.Node) -> None:
    assert formula(f"{text} > 0") == Predicate(expected, ">", n(0))


def test_all_comparison_operators() -> None:
    for op in (">=", ">", "<=", "<"):
        assert formula(f"x {op} 1") == Predicate(x, op, n(1))


def test_single_letter_aliases_remain_names_where_no_operator_can_stand() -> None:
    text = """
    signal x, G, F, S, U, X
    const S2 = 10
    def box(x1) = (x - x1)/S >= 0 and G + F > 0 and X > 0 and U * S < 1
    spec s = G[0, 2] box(1) and F[0,1] (X > 1) and x > 0 U[0, 1] X x > 0
    """
    doc = loads(text)
    assert doc.signals == ("x", "G", "F", "S", "U", "X")
    spec = doc.spec("s").formula
    assert isinstance(spec, ast.And)
    assert isinstance(spec.operands[0], ast.Always)
    assert isinstance(spec.operands[1], ast.Eventually)
    assert isinstance(spec.operands[2], ast.Until)
    assert isinstance(spec.operands[2].right, ast.Next)


def test_const_s_and_division_by_s() -> None:
    doc = loads("signal x\nconst S = 10\ndef box(x1) = (x - x1)/S >= 0\nspec s = box(1)")
    assert doc.constants == {"S": 10.0}


def test_whitespace_and_newlines_are_free() -> None:
    one = formula("eventually[1,10] (a > 0 or b > 0) and always[0,2] c > 0")
    many = formula("eventually [ 1 ,\n 10 ]\n (a > 0\n  or b > 0) # comment\n and\n always[0,\n2] c > 0")
    assert one == many


def test_several_statements_on_one_line() -> None:
    module = parse_module("signal x spec a = x > 0 spec b = x < 1")
    assert [type(s).__name__ for s in module.statements] == ["SignalDecl", "SpecDecl", "SpecDecl"]


def test_spans_point_into_the_source() -> None:
    module = parse_module("signal x\nspec a =\n  always[0, 5] x > 1", "f.stl")
    spec = module.statements[1]
    assert spec.span.file == "f.stl"
    assert (spec.span.line, spec.span.column) == (2, 1)
    g = spec.formula
    assert (g.span.line, g.span.column) == (3, 3)
    assert (g.operand.span.line, g.operand.span.column) == (3, 16)


def test_equality_ignores_spans_and_number_spelling() -> None:
    assert formula("x > 1.0") == formula("  x >  1")
    assert formula("x > 1.0").right.text == "1.0"


def test_comments_are_collected() -> None:
    module = parse_module("# head\nsignal x  # tail\nspec a = x > 0 # end")
    assert [c.text for c in module.comments] == ["# head", "# tail", "# end"]
    assert [c.span.line for c in module.comments] == [1, 2, 3]


def test_future_operators_without_an_upper_bound() -> None:
    doc = loads("signal x, y\nspec a = always x > 0\nspec b = G (x > 0)\nspec c = F[2, inf) x > 0\n"
                "spec d = x > 0 until[1, inf] y > 0\nspec e = !G !F x > 0\nspec f = H[2, inf) x > 0\n")
    for name in "abcdef":
        node = doc.spec(name).formula
        while isinstance(node, ast.Not):
            node = node.operand
        assert node.interval.hi is None, name
    assert doc.spec("c").formula.interval.lo == 2 and doc.spec("d").formula.interval.lo == 1
    assert format_module(parse_module("spec c = F[2, inf] x > 0\nspec a = G x > 0\n")) == (
        "spec c = eventually[2, inf) x > 0\nspec a = always x > 0\n")


def test_a_signal_bound_to_a_recorded_field() -> None:
    doc = loads('signal x in [0, 1] from "/robot/pose:pose.position.x"\nsignal y, z from "/odom"\nspec s = x > y\n')
    x, y = doc.signal_info["x"], doc.signal_info["y"]
    assert (x.lower, x.upper, x.source.topic, x.source.path.text) == (0.0, 1.0, "/robot/pose", "pose.position.x")
    assert (y.source.topic, y.source.path, doc.signal_info["z"].source.signal) == ("/odom", None, "z")
    text = 'signal x in [0, 1] from "/robot/pose:pose.position.x"\n'
    assert format_module(parse_module(text)) == text
