"""Text to raw syntax tree: the Lark LALR parser, the tree transformer and syntax errors.

The grammar lives in ``grammar/stl.lark`` at the top of the repository and is shipped inside the
wheel as ``stlc/parse/stl.lark``. The parser is built once per process (and cached on disk by
Lark), with the contextual lexer so that single-letter operator aliases (``G``, ``S``, ...) remain
usable as ordinary names wherever no operator can stand.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken, VisitError

from . import ast
from ..errors import Diagnostic, Span, StlSyntaxError, source_line_at
from ..nesting import deep

__all__ = ["parse_module", "grammar_path", "grammar_text", "RESERVED_WORDS", "OPERATOR_LETTERS"]

#: Words that can never be names.
RESERVED_WORDS = frozenset(
    "signal const def spec in from true false and or not implies iff until since "
    "always eventually next historically once prev xor unless s_next s_prev rise fall".split()
)
#: Single letters that are operators where an operator can stand, and names elsewhere.
OPERATOR_LETTERS = ("G", "F", "H", "O", "X", "Y", "U", "W", "S")


def grammar_path() -> Path:
    """The grammar file: inside the installed package, else in the source checkout."""
    here = Path(__file__).resolve().parent
    packaged = here / "stl.lark"
    if packaged.is_file():
        return packaged
    checkout = here.parents[1] / "grammar" / "stl.lark"
    if checkout.is_file():
        return checkout
    raise FileNotFoundError(f"stlc grammar not found at {packaged} or {checkout}: the installation is broken")


@lru_cache(maxsize=1)
def grammar_text() -> str:
    return grammar_path().read_text(encoding="utf-8")


class _ReservedWordUsed(Exception):
    """Raised from the lexer when a reserved word appears where only a name can stand."""

    def __init__(self, token: Token):
        super().__init__(token.value)
        self.token = token


def _check_name(token: Token) -> Token:
    if token.value in RESERVED_WORDS:
        raise _ReservedWordUsed(token)
    return token


@lru_cache(maxsize=1)
def _parser() -> Lark:
    return Lark(
        grammar_text(),
        parser="lalr",
        lexer="contextual",
        propagate_positions=True,
        maybe_placeholders=True,
        cache=True,
        lexer_callbacks={"NAME": _check_name},
    )


# ----------------------------------------------------------------------------- transformer


class _ToAst(Transformer):
    """Lark parse tree to raw ``ast`` nodes, with spans."""

    def __init__(self, filename: str):
        super().__init__()
        self.filename = filename

    def _span(self, meta) -> Span:
        return Span(self.filename, meta.line, meta.column, meta.end_line, meta.end_column,
                    meta.start_pos, meta.end_pos)

    def _tok_span(self, tok: Token) -> Span:
        return Span(self.filename, tok.line, tok.column, tok.end_line, tok.end_column,
                    tok.start_pos, tok.end_pos)

    @v_args(meta=True)
    def start(self, meta, items):
        span = self._span(meta) if not meta.empty else Span(self.filename, 1, 1, 1, 1, 0, 0)
        return ast.Module(tuple(items), span=span)

    @v_args(meta=True)
    def signal_decl(self, meta, items):
        names = tuple(str(t) for t in items if isinstance(t, Token) and t.type == "NAME")
        bounds = next((i for i in items if isinstance(i, tuple)), None)
        string = next((t for t in items if isinstance(t, Token) and t.type == "STRING"), None)
        source = None if string is None else str(string)[1:-1]
        source_span = None if string is None else self._tok_span(string)
        return ast.SignalDecl(names, bounds, source, source_span, span=self._span(meta))

    def signal_range(self, items):
        return (items[0], items[1])

    @v_args(meta=True)
    def const_decl(self, meta, items):
        return ast.ConstDecl(str(items[0]), items[1], span=self._span(meta))

    @v_args(meta=True)
    def def_decl(self, meta, items):
        name, *rest = items
        body = rest[-1]
        params = rest[0] if len(rest) == 2 else ()
        return ast.DefDecl(str(name), params, body, span=self._span(meta))

    def def_params(self, items):
        return tuple(str(t) for t in items if t is not None)

    @v_args(meta=True)
    def spec_decl(self, meta, items):
        return ast.SpecDecl(str(items[0]), items[1], span=self._span(meta))

    # formulas
    @v_args(meta=True)
    def iff(self, meta, items):
        return ast.Iff(items[0], items[1], span=self._span(meta))

    # rtamt's vocabulary, written in the operators above (``stlc fmt`` prints the expansion)
    @v_args(meta=True)
    def xor(self, meta, items):
        """``a xor b``: ``not (a <-> b)``, max(min(a, -b), min(-a, b)) (rtamt: |a - b|)."""
        span = self._span(meta)
        return ast.Not(ast.Iff(items[0], items[1], span=span), span=span)

    @v_args(meta=True)
    def unless(self, meta, items):
        """``p unless[a, b] q`` (weak until): ``always[0, b] p or p until[a, b] q``, as rtamt defines it."""
        span = self._span(meta)
        left, interval, right = items if len(items) == 3 else (items[0], None, items[1])
        if interval is None:
            holds = ast.Always(None, left, span=span)
        else:
            holds = ast.Always(ast.Interval(ast.Number(0.0, "0", span=interval.span), interval.end, span=interval.span),
                               left, span=span)
        return ast.Or((holds, ast.Until(interval, left, right, span=span)), span=span)

    @v_args(meta=True)
    def strong_next(self, meta, items):
        """``s_next p``: ``not next not p``, -inf where ``next`` has no sample (rtamt's strong next)."""
        span = self._span(meta)
        return ast.Not(ast.Next(ast.Not(items[0], span=span), span=span), span=span)

    @v_args(meta=True)
    def strong_prev(self, meta, items):
        """``s_prev p``: ``not prev not p``, -inf at the first sample (rtamt's strong previous)."""
        span = self._span(meta)
        return ast.Not(ast.Prev(ast.Not(items[0], span=span), span=span), span=span)

    @v_args(meta=True)
    def rise(self, meta, items):
        """``rise(p)``: ``p and prev not p``, p now and not before (at the first sample: p), as rtamt."""
        span = self._span(meta)
        return ast.And((items[0], ast.Prev(ast.Not(items[0], span=span), span=span)), span=span)

    @v_args(meta=True)
    def fall(self, meta, items):
        """``fall(p)``: ``not p and prev p`` (at the first sample: not p), as rtamt."""
        span = self._span(meta)
        return ast.And((ast.Not(items[0], span=span), ast.Prev(items[0], span=span)), span=span)

    @v_args(meta=True)
    def implies(self, meta, items):
        return ast.Implies(items[0], items[1], span=self._span(meta))

    @v_args(meta=True)
    def disj(self, meta, items):
        return ast.Or(tuple(items), span=self._span(meta))

    @v_args(meta=True)
    def conj(self, meta, items):
        return ast.And(tuple(items), span=self._span(meta))

    def _binary_temporal(self, cls, meta, items):
        if len(items) == 3:
            left, interval, right = items
        else:
            (left, right), interval = items, None
        return cls(interval, left, right, span=self._span(meta))

    @v_args(meta=True)
    def until(self, meta, items):
        return self._binary_temporal(ast.Until, meta, items)

    @v_args(meta=True)
    def since(self, meta, items):
        return self._binary_temporal(ast.Since, meta, items)

    def _unary_temporal(self, cls, meta, items):
        interval = items[0] if len(items) == 2 else None
        return cls(interval, items[-1], span=self._span(meta))

    @v_args(meta=True)
    def always(self, meta, items):
        return self._unary_temporal(ast.Always, meta, items)

    @v_args(meta=True)
    def eventually(self, meta, items):
        return self._unary_temporal(ast.Eventually, meta, items)

    @v_args(meta=True)
    def historically(self, meta, items):
        return self._unary_temporal(ast.Historically, meta, items)

    @v_args(meta=True)
    def once(self, meta, items):
        return self._unary_temporal(ast.Once, meta, items)

    @v_args(meta=True)
    def negation(self, meta, items):
        return ast.Not(items[0], span=self._span(meta))

    @v_args(meta=True)
    def next(self, meta, items):
        return ast.Next(items[0], span=self._span(meta))

    @v_args(meta=True)
    def prev(self, meta, items):
        return ast.Prev(items[0], span=self._span(meta))

    @v_args(meta=True)
    def interval(self, meta, items):
        return ast.Interval(items[0], items[1], span=self._span(meta))

    @v_args(meta=True)
    def unbounded_interval(self, meta, items):
        return ast.Interval(items[0], None, span=self._span(meta))

    @v_args(meta=True)
    def predicate(self, meta, items):
        op, span = str(items[1]), self._span(meta)
        if op == "==":  # -|a - b|, as rtamt
            return ast.And((ast.Predicate(items[0], "<=", items[2], span=span),
                            ast.Predicate(items[0], ">=", items[2], span=span)), span=span)
        if op in ("!=", "!=="):  # |a - b|, as rtamt's !==
            return ast.Or((ast.Predicate(items[0], ">", items[2], span=span),
                           ast.Predicate(items[0], "<", items[2], span=span)), span=span)
        return ast.Predicate(items[0], op, items[2], span=span)

    # arithmetic
    def _binop(self, op, meta, items):
        return ast.BinOp(op, items[0], items[1], span=self._span(meta))

    @v_args(meta=True)
    def add(self, meta, items):
        return self._binop("+", meta, items)

    @v_args(meta=True)
    def sub(self, meta, items):
        return self._binop("-", meta, items)

    @v_args(meta=True)
    def mul(self, meta, items):
        return self._binop("*", meta, items)

    @v_args(meta=True)
    def div(self, meta, items):
        return self._binop("/", meta, items)

    @v_args(meta=True)
    def pow(self, meta, items):
        return self._binop("^", meta, items)

    @v_args(meta=True)
    def neg(self, meta, items):
        return ast.Neg(items[0], span=self._span(meta))

    @v_args(meta=True)
    def number(self, meta, items):
        tok = items[0]
        return ast.Number(float(tok), str(tok), span=self._tok_span(tok))

    @v_args(meta=True)
    def duration(self, meta, items):
        tok = items[0]
        text = str(tok)
        unit = next(u for u in ("us", "ms", "min", "s") if text.endswith(u))
        return ast.Duration(float(text[: -len(unit)]) * ast.TIME_UNITS[unit], text, span=self._tok_span(tok))

    @v_args(meta=True)
    def true(self, meta, items):
        return ast.BoolConst(True, span=self._span(meta))

    @v_args(meta=True)
    def false(self, meta, items):
        return ast.BoolConst(False, span=self._span(meta))

    @v_args(meta=True)
    def name(self, meta, items):
        tok = items[0]
        return ast.Name(str(tok), span=self._tok_span(tok))

    @v_args(meta=True)
    def call(self, meta, items):
        name, *args = items
        args = tuple(a for a in args if a is not None)
        if str(name) == "pow" and len(args) == 2:  # rtamt's pow(a, b): a ^ b
            return ast.BinOp("^", args[0], args[1], span=self._span(meta))
        return ast.Call(str(name), args, span=self._span(meta))


# ----------------------------------------------------------------------------- errors

_OPERAND_START = {
    "NAME", "NUMBER", "DURATION", "LPAR", "TRUE", "FALSE", "NOT", "BANG", "ALWAYS", "EVENTUALLY", "NEXT",
    "HISTORICALLY", "ONCE", "PREV", "S_NEXT", "S_PREV", "RISE", "FALL", "_G_OP", "_F_OP", "_H_OP", "_O_OP", "_X_OP",
    "_Y_OP",
}
_BINARY_OPERATORS = {
    "PLUS", "STAR", "SLASH", "CIRCUMFLEX", "CMP", "EQCMP", "AND", "AMPERSAND", "OR", "VBAR", "IMPLIES",
    "IFF", "XOR", "UNTIL", "U", "UNLESS", "W", "SINCE", "S", "__ANON_0", "__ANON_1",
}
_STATEMENT_KEYWORDS = {"SIGNAL", "CONST", "DEF", "SPEC"}
_DISPLAY = {"NAME": "a name", "NUMBER": "a number", "CMP": "a comparison", "$END": "the end of the file"}
_UNICODE_HINTS = {
    "≥": ">=", "≤": "<=", "∧": "and", "∨": "or", "¬": "not", "→": "->", "↔": "<->",
    "□": "always", "◇": "eventually", "−": "-", "×": "*", "÷": "/",
}


def _describe_terminal(name: str) -> str:
    if name in _DISPLAY:
        return _DISPLAY[name]
    try:
        pattern = _parser().get_terminal(name).pattern
    except KeyError:
        return name
    if pattern.type == "str":
        return f"'{pattern.value}'"
    return name.strip("_").lower()


def _describe_expected(expected: set[str]) -> str:
    parts: list[str] = []
    rest = set(expected)
    if {"NAME", "NUMBER"} <= rest:
        parts.append("a formula or an expression")
        rest -= _OPERAND_START | {"MINUS"}
    if rest & _BINARY_OPERATORS and len(rest & _BINARY_OPERATORS) > 2:
        parts.append("an operator")
        rest -= _BINARY_OPERATORS | {"MINUS", "LPAR"}
    if rest & _STATEMENT_KEYWORDS:
        parts.append("a new statement ('signal', 'const', 'def' or 'spec')")
        rest -= _STATEMENT_KEYWORDS | {"$END"}
    parts.extend(sorted(_describe_terminal(t) for t in rest))
    if not parts:
        return ""
    if len(parts) == 1:
        return parts[0]
    return ", ".join(parts[:-1]) + " or " + parts[-1]


def _describe_token(tok: Token) -> str:
    if tok.type == "$END":
        return "end of file"
    if tok.type == "NAME":
        return f"name '{tok.value}'"
    if tok.type == "NUMBER":
        return f"number {tok.value}"
    return f"'{tok.value}'"


def _strip_comments(text: str) -> str:
    return re.sub(r"#[^\n]*", lambda m: " " * len(m.group()), text)


def _line_col(text: str, offset: int) -> tuple[int, int]:
    line = text.count("\n", 0, offset) + 1
    column = offset - (text.rfind("\n", 0, offset) + 1) + 1
    return line, column


def _unclosed_bracket(text: str, offset: int) -> tuple[str, int] | None:
    """The innermost bracket still open at ``offset`` (comments ignored), with its offset."""
    stack: list[tuple[str, int]] = []
    pairs = {")": "(", "]": "["}
    for i, ch in enumerate(_strip_comments(text[:offset])):
        if ch in "([":
            stack.append((ch, i))
        elif ch in ")]" and stack and stack[-1][0] == pairs[ch]:
            stack.pop()
    return stack[-1] if stack else None


def _syntax_error(text: str, filename: str, err: UnexpectedInput) -> StlSyntaxError:
    notes: list[str] = []
    if isinstance(err, UnexpectedToken):
        tok = err.token
        if tok.type == "$END":
            offset = len(_strip_comments(text).rstrip())
            line, column = _line_col(text, offset)
        else:
            line, column, offset = tok.line, tok.column, tok.start_pos
        expected = set(err.accepts or err.expected)
        message = f"unexpected {_describe_token(tok)}"
        wanted = _describe_expected(expected)
        if wanted:
            message += f"; expected {wanted}"
        if expected & {"RPAR", "RSQB"}:
            opened = _unclosed_bracket(text, offset)
            if opened is not None:
                oline, ocol = _line_col(text, opened[1])
                notes.append(f"the '{opened[0]}' at line {oline}, column {ocol} is not closed")
        previous = (err.token_history or [None])[-1]
        if previous is not None and previous.type == "NAME" and previous.value in OPERATOR_LETTERS:
            letter = previous.value
            if letter in "GFHOXY":
                hint = "a formula right after it"
            else:
                hint = "a formula on each side"
            notes.append(f"'{letter}' is read as a name here; as an operator it needs {hint}")
        if tok.type in ("__ANON_0", "IFF"):
            notes.append("'<->' does not chain: add parentheses, e.g. (a <-> b) <-> c")
        if tok.type == "XOR":
            notes.append("'xor' does not chain, and stands between formulas: add parentheses, e.g. (a xor b) xor c")
        if tok.value == "=" and text[tok.start_pos: tok.start_pos + 2] == "=>":
            notes.append("'=>' is not an operator: implication is '->' (or 'implies')")
        elif tok.value == "=" and "EQUAL" not in expected:
            notes.append("equality is '==' (a comparison, as rtamt writes it); '=' only names a statement")
        if tok.type in ("CMP", "EQCMP") and "AND" in expected:
            notes.append("comparisons do not chain: write 'a <= x and x <= b'")
        end_column = tok.end_column if tok.type != "$END" and tok.end_line == line else None
    elif isinstance(err, UnexpectedCharacters):
        line, column = err.line, err.column
        ch = text[err.pos_in_stream] if 0 <= err.pos_in_stream < len(text) else "?"
        shown = ch if ch.isprintable() else ascii(ch)[1:-1]  # NUL, VT, ... as \x00, \x0b
        message = f"unexpected character '{shown}'"
        if ch in _UNICODE_HINTS:
            message += f"; did you mean '{_UNICODE_HINTS[ch]}'?"
        end_column = column + 1
    else:  # pragma: no cover - LALR raises only the two above
        line, column = max(err.line, 1), max(err.column, 1)
        message = "syntax error"
        end_column = None
    return StlSyntaxError(
        Diagnostic("syntax", message, filename, line, column, source_line_at(text, line), end_column, tuple(notes))
    )


@deep
def parse_module(text: str, filename: str = "<string>") -> ast.Module:
    """Parse ``text`` into a raw ``ast.Module`` with spans and comments.

    Raises ``StlSyntaxError`` (and nothing else) when the text is not in the language.
    """
    try:
        tree = _parser().parse(text)
    except _ReservedWordUsed as exc:
        tok = exc.token
        raise StlSyntaxError(
            Diagnostic(
                "reserved-word",
                f"'{tok.value}' is a reserved word and cannot be used as a name",
                filename, tok.line, tok.column, source_line_at(text, tok.line), tok.end_column,
            )
        ) from None
    except UnexpectedInput as exc:
        raise _syntax_error(text, filename, exc) from None
    try:
        module = _ToAst(filename).transform(tree)
    except VisitError as exc:  # pragma: no cover - a bug in the transformer, not in the input
        raise exc.orig_exc
    comments = []
    for m in re.finditer(r"#[^\n]*", text):
        line, column = _line_col(text, m.start())
        comments.append(
            ast.Comment(m.group().rstrip(), span=Span(filename, line, column, line, column + len(m.group()), m.start(), m.end()))
        )
    return ast.Module(module.statements, tuple(comments), span=module.span)
