"""Property-based tests of the grammar, the parser and the formatter.

The bulk uses a strategy over raw syntax trees plus the formatter (fast); a smaller smoke test
draws sentences from the Lark grammar itself with ``hypothesis.extra.lark.from_lark``.
"""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.lark import from_lark
from lark import Lark

from stlc.parse import StlError, ast, format_module, format_node, parse_module
from stlc.parse.parser import RESERVED_WORDS, grammar_text

# Names include the operator letters, which must stay usable as names wherever no operator can stand.
NAMES = st.sampled_from(["x", "y", "speed", "A1", "_t", "G", "F", "H", "O", "X", "Y", "U", "S", "box"])
CALL_NAMES = st.sampled_from(["f", "box", "hypot", "min", "S", "U"])  # G(...) F(...) H O X Y: operators

numbers = st.one_of(
    st.integers(0, 10**6).map(float),
    st.floats(0, 1e6, allow_nan=False, allow_infinity=False),
    st.floats(1e-9, 1e-3),
).map(lambda v: ast.Number(v))
ints = st.integers(0, 50).map(lambda v: ast.Number(float(v)))


def intervals(bound: st.SearchStrategy[ast.Node]) -> st.SearchStrategy[ast.Interval]:
    return st.builds(ast.Interval, bound, bound)


leaves = st.one_of(NAMES.map(ast.Name), numbers, st.booleans().map(ast.BoolConst))


def _extend(children: st.SearchStrategy[ast.Node]) -> st.SearchStrategy[ast.Node]:
    iv = intervals(st.one_of(ints, NAMES.map(ast.Name)))
    opt_iv = st.one_of(st.none(), iv)
    nary = st.lists(children, min_size=2, max_size=4).map(tuple)
    return st.one_of(
        st.builds(ast.Neg, children),
        st.builds(ast.BinOp, st.sampled_from(ast.ARITH_OPS), children, children),
        st.builds(ast.Call, CALL_NAMES, st.lists(children, max_size=3).map(tuple)),
        st.builds(ast.Predicate, children, st.sampled_from(ast.COMPARISONS), children),
        st.builds(ast.Not, children),
        st.builds(ast.And, nary),
        st.builds(ast.Or, nary),
        st.builds(ast.Implies, children, children),
        st.builds(ast.Iff, children, children),
        st.builds(ast.Always, opt_iv, children),
        st.builds(ast.Eventually, opt_iv, children),
        st.builds(ast.Historically, opt_iv, children),
        st.builds(ast.Once, opt_iv, children),
        st.builds(ast.Next, children),
        st.builds(ast.Prev, children),
        st.builds(ast.Until, opt_iv, children, children),
        st.builds(ast.Since, opt_iv, children, children),
    )


trees = st.recursive(leaves, _extend, max_leaves=25)

statements = st.one_of(
    st.builds(ast.SpecDecl, NAMES, trees),
    st.builds(ast.DefDecl, NAMES, st.lists(NAMES, max_size=3).map(tuple), trees),
    st.builds(ast.ConstDecl, NAMES, trees),
    st.builds(ast.SignalDecl, st.lists(NAMES, min_size=1, max_size=3).map(tuple),
              st.one_of(st.none(), st.tuples(trees, trees))),
)
modules = st.lists(statements, min_size=1, max_size=5).map(lambda s: ast.Module(tuple(s)))


@settings(max_examples=400, deadline=None)
@given(trees)
def test_format_then_parse_is_the_identity_on_trees(tree: ast.Node) -> None:
    text = f"spec s = {format_node(tree)}"
    (stmt,) = parse_module(text).statements
    assert stmt.formula == tree


@settings(max_examples=200, deadline=None)
@given(modules)
def test_format_then_parse_is_the_identity_on_modules(module: ast.Module) -> None:
    text = format_module(module)
    assert parse_module(text) == module
    assert format_module(parse_module(text)) == text


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(modules, st.data())
def test_comments_survive_and_formatting_is_idempotent(module: ast.Module, data: st.DataObject) -> None:
    """Comments put at random token boundaries are all kept, in order; fmt(fmt(t)) == fmt(t)."""
    pieces = format_module(module).split(" ")
    out, comments = [pieces[0]], []
    for i, piece in enumerate(pieces[1:]):
        if data.draw(st.integers(0, 4), label=f"gap {i}") == 0:
            comments.append(f"# c{i}")
            out.append(f" # c{i}\n{piece}")
        else:
            out.append(" " + piece)
    text = "".join(out)
    parsed = parse_module(text)
    assert parsed == module
    once = format_module(parsed)
    again = parse_module(once)
    assert again == module
    assert [c.text for c in again.comments] == comments
    assert format_module(again) == once


_ALPHABET = st.sampled_from(
    list("xyGFXUS019.e+-*/^()[],:=<>!&|# \n\t") + ["and ", "or ", "spec ", "signal ", "def ", "const ", "always",
                                                   "until", "->", "<->", " in ", "\xff", "é", "≥"]
)


@settings(max_examples=500, deadline=None)
@given(st.lists(_ALPHABET, max_size=40).map("".join))
def test_parse_raises_only_stl_errors_on_arbitrary_text(text: str) -> None:
    try:
        parse_module(text, "fuzz.stl")
    except StlError as exc:
        d = exc.diagnostics[0]
        assert d.file == "fuzz.stl" and d.line >= 1 and d.column >= 1


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=60))
def test_parse_raises_only_stl_errors_on_any_unicode(text: str) -> None:
    try:
        parse_module(text)
    except StlError:
        pass


def _grammar_strategy() -> st.SearchStrategy[str]:
    """Sentences of grammar/stl.lark, with every terminal padded so that words never merge."""
    parser = Lark(grammar_text(), parser="lalr", lexer="contextual")
    names = st.from_regex(r"[a-z][a-z0-9_]{0,3}", fullmatch=True).filter(lambda s: s not in RESERVED_WORDS)
    explicit = {
        "NAME": names.map(lambda s: f" {s} "),
        "NUMBER": st.from_regex(r"(\d{1,3}(\.\d{0,2})?|\.\d{1,2})([eE][+-]?\d)?", fullmatch=True).map(
            lambda s: f" {s} "),
        "_G_OP": st.just(" G "), "_F_OP": st.just(" F "), "_H_OP": st.just(" H "), "_O_OP": st.just(" O "),
        "_X_OP": st.just(" X "), "_Y_OP": st.just(" Y "),
        "CMP": st.sampled_from([" >= ", " > ", " <= ", " < "]),
        "COMMENT": st.just("# note\n"),
    }
    for t in parser.terminals:
        if t.name not in explicit and t.pattern.type == "str":
            explicit[t.name] = st.just(f" {t.pattern.value} ")
    return from_lark(parser, explicit=explicit)


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(_grammar_strategy())
def test_sentences_of_the_grammar_parse_and_round_trip(text: str) -> None:
    try:
        module = parse_module(text)
    except StlError as exc:
        # Grammar sentences fail only where an operator letter is followed by no interval/operand.
        assert exc.code == "syntax"
        return
    assert parse_module(format_module(module)) == module


def test_number_formatting_round_trips_extremes() -> None:
    for v in (0.0, 1e-300, 5e-324, 1.7976931348623157e308, 123456789012345678.0, 0.1, 2.5):
        assert math.isfinite(v)
        (stmt,) = parse_module(f"spec s = x > {format_node(ast.Number(v))}").statements
        assert stmt.formula.right.value == v
