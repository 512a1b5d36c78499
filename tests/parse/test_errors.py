"""A corpus of malformed inputs, each with its exact message, code and position."""

from __future__ import annotations

from pathlib import Path

import pytest

from stlc.parse import StlError, StlFileError, StlSyntaxError, load, loads

CORPUS = [
    ('number-overflow', 'signal x\nspec a = always[0,2] x < 1e400\n',
     'number', 2, 26,
     "the number 1e400 is too large: numbers must be finite (at most about 1.8e308)"),
    ('integer-beyond-2-53', 'signal x\nspec a = always[0, 9007199254740993] x > 0\n',
     'number', 2, 20,
     "the integer 9007199254740993 is above 2^53 = 9007199254740992 and cannot be represented exactly; "
     "write it with a decimal point or an exponent if an approximation is meant"),
    ('constant-overflow', 'signal x\nspec a = x > 1.5e308 * 10\n',
     'number', 2, 14,
     "this constant expression does not evaluate to a finite number"),
    ('constant-complex-power', 'signal x\nspec a = x > (-8) ^ 0.5\n',
     'number', 2, 14,
     "this constant expression does not evaluate to a finite number"),
    ('builtin-overflow', 'signal x\nspec a = x > exp(1000)\n',
     'number', 2, 14,
     "'exp' of these constants does not evaluate to a finite number"),
    ('unbalanced-paren', 'signal x\nspec a = (x > 0 and\n  always[0,5] x < 1\nspec b = x > 1\n',
     'syntax', 4, 1,
     "unexpected 'spec'; expected ')'"),
    ('unbalanced-bracket', 'signal x\nspec a = always[0, 5 x > 0\n',
     'syntax', 2, 22,
     "unexpected name 'x'; expected an operator or ']'"),
    ('extra-paren', 'signal x\nspec a = x > 0)\n',
     'syntax', 2, 15,
     "unexpected ')'; expected a new statement ('signal', 'const', 'def' or 'spec')"),
    ('interval-reversed', 'signal x\nspec a = always[5,2] x > 0\n',
     'interval', 2, 16,
     "empty interval [5, 2] of 'always': the lower bound is above the upper bound"),
    ('interval-negative', 'signal x\nspec a = once[-1, 3] x > 1\n',
     'interval', 2, 15,
     "the lower bound of 'once' is negative (-1); intervals count steps from now, 0 <= a <= b"),
    ('interval-fraction', 'signal x\nspec a = always[0, 2.5] x > 1\n',
     'interval', 2, 20,
     "the upper bound of 'always' is 2.5, not a whole number of steps"),
    ('interval-signal', 'signal x\nspec a = always[0, x] x > 1\n',
     'not-constant', 2, 20,
     "the upper bound of 'always' must be a constant expression, but it depends on signal 'x'"),
    ('inf-lower-bound', 'signal x\nspec a = always[inf, 3] x > 1\n',
     'unknown-name', 2, 17,
     "unknown name 'inf'; 'inf' stands only as an interval's upper bound, as in always[2, inf)"),
    ('unknown-name', 'signal x, speed\nspec a = always[0,5] sped > 0\n',
     'unknown-name', 2, 22,
     "unknown name 'sped'; did you mean 'speed'?"),
    ('unknown-function', 'signal x\nspec a = sqr(x) > 0\n',
     'unknown-name', 2, 10,
     "unknown name 'sqr'; did you mean 'sqrt'?"),
    ('duplicate', 'signal x\nconst x = 1\nspec a = x > 0\n',
     'duplicate-name', 2, 1,
     "'x' is already declared (a signal at line 1)"),
    ('duplicate-spec', 'signal x\nspec a = x > 0\nspec a = x < 0\n',
     'duplicate-name', 3, 1,
     "'a' is already declared (a spec at line 2)"),
    ('builtin-redeclared', 'signal abs\nspec a = abs > 0\n',
     'duplicate-name', 1, 1,
     "'abs' is a built-in function and cannot be redeclared"),
    ('arity-def', 'signal x\ndef box(a, b) = x > a and x < b\nspec s = box(1)\n',
     'arity', 3, 10,
     "'box' takes 2 arguments (a, b), 1 given"),
    ('arity-missing', 'signal x\ndef box(a, b) = x > a and x < b\nspec s = box\n',
     'arity', 3, 10,
     "'box' takes 2 arguments (a, b), none given"),
    ('arity-builtin', 'signal x\nspec s = hypot(x) > 0\n',
     'arity', 2, 10,
     "'hypot' takes 2 arguments, 1 given"),
    ('formula-as-number', 'signal x\ndef A = x > 0\nspec s = A + 1 > 0\n',
     'type', 3, 10,
     "the left operand of '+' must be a number, but this is a formula"),
    ('number-as-formula', 'signal x\nspec s = always[0,2] x\n',
     'type', 2, 22,
     "the operand of 'always' must be a formula, but this is an arithmetic expression (compare it with a threshold, e.g. 'x > 0')"),
    ('spec-not-formula', 'signal x\nspec s = x + 1\n',
     'type', 2, 10,
     "spec 's' must be a formula, but its body is an arithmetic expression (compare it with a threshold, e.g. 'x > 0')"),
    ('and-operand-number', 'signal x\nspec s = x > 0 and x\n',
     'type', 2, 20,
     "each operand of 'and' must be a formula, but this is an arithmetic expression (compare it with a threshold, e.g. 'x > 0')"),
    ('const-depends-on-signal', 'signal x\nconst c = x + 1\nspec s = x > c\n',
     'not-constant', 2, 11,
     "the value of constant 'c' must be a constant expression, but it depends on signal 'x'"),
    ('division-by-zero', 'signal x\nconst Z = 0\nspec s = x / Z > 0\n',
     'division-by-zero', 3, 14,
     'division by zero: the divisor is a constant equal to 0'),
    ('division-by-zero-expr', 'signal x\nconst S = 10\nspec s = x / (S - 10) > 0\n',
     'division-by-zero', 3, 15,
     'division by zero: the divisor is a constant equal to 0'),
    ('recursion', 'signal x\ndef A = B and x > 0\ndef B = A\nspec s = A\n',
     'recursion', 3, 9,
     'recursive definition: A -> B -> A'),
    ('self-recursion', 'signal x\ndef A = A or x > 0\nspec s = A\n',
     'recursion', 2, 9,
     'recursive definition: A -> A'),
    ('const-recursion', 'const a = b + 1\nconst b = a\nsignal x\nspec s = x > a\n',
     'recursion', 2, 11,
     'recursive constant: a -> b -> a'),
    ('truncated', 'signal x\nspec a = always[0,',
     'syntax', 2, 19,
     "unexpected end of file; expected a formula or an expression or 'inf'"),
    ('truncated-statement', 'signal x\nspec a =',
     'syntax', 2, 9,
     'unexpected end of file; expected a formula or an expression'),
    ('empty', '',
     'empty', 1, 1,
     "the file has no statements; expected 'signal', 'const', 'def' or 'spec'"),
    ('only-comments', '# nothing here\n',
     'empty', 1, 1,
     "the file has no statements; expected 'signal', 'const', 'def' or 'spec'"),
    ('reserved-word', 'signal and\n',
     'reserved-word', 1, 8,
     "'and' is a reserved word and cannot be used as a name"),
    ('chained-comparison', 'signal x\nspec s = 0 <= x <= 10\n',
     'syntax', 2, 17,
     "unexpected '<='; expected an operator or a new statement ('signal', 'const', 'def' or 'spec')"),
    ('unicode-operator', 'signal x\nspec s = x ≥ 1\n',
     'syntax', 2, 12,
     "unexpected character '≥'; did you mean '>='?"),
    ('bad-character', 'signal x\nspec s = x > 1 @ 2\n',
     'syntax', 2, 16,
     "unexpected character '@'"),
    ('operator-letter', 'signal x\nspec a = G 1 > x\n',
     'syntax', 2, 12,
     "unexpected number 1; expected an operator or a new statement ('signal', 'const', 'def' or 'spec')"),
    ('missing-equals', 'signal x\nspec a x > 0\n',
     'syntax', 2, 8,
     "unexpected name 'x'; expected '='"),
    ('range-reversed', 'signal x in [10, 0]\nspec a = x > 0\n',
     'range', 1, 14,
     'empty signal range [10, 0]: the lower bound is above the upper bound'),
    ('range-signal', 'signal x, y in [0, x]\nspec a = x > 0\n',
     'not-constant', 1, 20,
     "a signal range bound must be a constant expression, but it depends on signal 'x'"),
    ('instantiation-negative', 'signal x\ndef r(T) = eventually[0, T] x > 0\nspec s = r(-1)\n',
     'interval', 3, 10,
     "the upper bound of 'eventually' is negative (-1); intervals count steps from now, 0 <= a <= b"),
    ('def-arg-formula', 'signal x\ndef r(T) = x > T\nspec s = r(x > 0)\n',
     'type', 3, 12,
     "argument 1 of 'r' must be a number, but this is a formula"),
    ('sqrt-negative', 'signal x\nspec s = x > sqrt(-1)\n',
     'domain', 2, 14,
     "'sqrt' of the constant -1 is undefined"),
    ('signal-called', 'signal x\nspec s = x(1) > 0\n',
     'type', 2, 10,
     "'x' is a signal, not a definition with parameters"),
    ('iff-chain', 'signal x\nspec s = x > 0 <-> x > 1 <-> x > 2\n',
     'syntax', 2, 26,
     "unexpected '<->'; expected a new statement ('signal', 'const', 'def' or 'spec')"),
]


@pytest.mark.parametrize("name, source, code, line, column, message", CORPUS, ids=[c[0] for c in CORPUS])
def test_malformed_input(name: str, source: str, code: str, line: int, column: int, message: str) -> None:
    with pytest.raises(StlError) as info:
        loads(source, "t.stl")
    first = info.value.diagnostics[0]
    assert (first.code, first.line, first.column, first.message) == (code, line, column, message)
    assert first.file == "t.stl"
    # The formatted message has the compiler shape, the source line and a caret under the column.
    text = first.format().splitlines()
    assert text[0] == f"t.stl:{line}:{column}: error: {message}"
    if first.source_line:
        assert text[1] == "  " + first.source_line
        assert text[2].index("^") == 2 + column - 1


def test_exception_mirrors_the_first_diagnostic() -> None:
    with pytest.raises(StlSyntaxError) as info:
        loads("signal x\nspec a = (x > 0\n", "f.stl")
    err = info.value
    assert (err.file, err.line, err.column, err.code) == ("f.stl", 2, 16, "syntax")
    assert "the '(' at line 2, column 10 is not closed" in err.diagnostics[0].notes


def test_several_errors_are_reported_at_once_in_source_order() -> None:
    with pytest.raises(StlError) as info:
        loads("signal x\nspec a = y > 0\nspec b = always[3, 1] x > 0\nspec c = x and x > 0\n", "m.stl")
    codes = [(d.line, d.code) for d in info.value.diagnostics]
    assert codes == [(2, "unknown-name"), (3, "interval"), (4, "type")]


def test_errors_in_an_expansion_name_the_definition() -> None:
    with pytest.raises(StlError) as info:
        loads("signal x\ndef r(T) = eventually[0, T] x > 0\nspec s = r(2) and r(-1)\n", "t.stl")
    (d,) = info.value.diagnostics
    assert (d.line, d.column) == (3, 19)
    assert d.notes == ("in the expansion of 'r' (defined at line 2)",)


def test_non_utf8_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.stl"
    path.write_bytes(b"signal x\nspec a = x \xff> 0\n")
    with pytest.raises(StlFileError) as info:
        load(path)
    d = info.value.diagnostics[0]
    assert (d.code, d.file, d.line, d.column) == ("encoding", str(path), 2, 12)
    assert d.message == "the file is not valid UTF-8: byte 0xff cannot be decoded"


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(StlFileError) as info:
        load(tmp_path / "nope.stl")
    assert info.value.code == "file" and info.value.message == "no such file"


def test_directory_is_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(StlFileError) as info:
        load(tmp_path)
    assert info.value.message == "is a directory, expected a .stl file"


def test_byte_order_mark_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "bom.stl"
    path.write_bytes("\ufeffsignal x\nspec a = x > 0\n".encode("utf-8"))
    assert load(path).signals == ("x",)


def test_spec_choice_errors() -> None:
    doc = loads("signal x\nspec a = x > 0\nspec b = x < 0\n", "t.stl")
    with pytest.raises(StlError, match=r"several specs \(a, b\); choose one by name"):
        doc.spec()
    with pytest.raises(StlError, match=r"no spec named 'c' \(the file has: a, b\)"):
        doc.spec("c")
    assert doc.spec("b").name == "b"


@pytest.mark.parametrize("ch", ["\r", "\x0b", "\x0c", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029"])
def test_line_breaks_other_than_newline_in_a_comment_do_not_shift_the_line_shown(ch: str) -> None:
    with pytest.raises(StlError) as info:
        loads(f"signal x # a{ch}b\nspec s = always[0,5] y > 0\n", "t.stl")
    d = info.value.diagnostics[0]
    assert (d.line, d.column, d.source_line) == (2, 22, "spec s = always[0,5] y > 0")


def test_control_characters_are_escaped_in_messages() -> None:
    with pytest.raises(StlSyntaxError) as info:
        loads("signal x\nspec s = x > 0 \x00\n", "t.stl")
    assert info.value.message == "unexpected character '\\x00'"
    assert "\x00" not in info.value.format()


def test_byte_order_mark_is_accepted_from_strings_and_standard_input(monkeypatch) -> None:
    import io
    import sys

    assert loads("\ufeffsignal x\nspec s = x > 0\n").signals == ("x",)
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO("\ufeffsignal x\nspec s = x > 0\n".encode())))
    from stlc.parse import load_input

    assert load_input("-").signals == ("x",)
