"""Canonical text for trees and files: minimal parentheses, one spelling per operator, comments kept.

``format_node`` prints any raw or resolved node; ``format_module`` prints a whole file with its
comments. The output re-parses to an equal tree (``parse(fmt(t)) == t``) and formatting is
idempotent. Parentheses appear exactly where the tree differs from what the precedence and
associativity rules would build, so a nested ``(a and b) and c`` keeps its parentheses.
"""

from __future__ import annotations

from ..nesting import deep
from . import ast

__all__ = ["format_node", "format_module", "format_number", "format_text", "LINE_WIDTH"]

LINE_WIDTH = 100

# Precedence levels, lowest first (see grammar/stl.lark).
IFF, IMPLIES, OR, AND, BINARY, UNARY, COMPARE, SUM, PRODUCT, NEG, POWER, ATOM = range(1, 13)


def format_number(node: ast.Number) -> str:
    """The literal as written, or the shortest text that reads back as the same float."""
    if node.text is not None:
        return node.text
    v = node.value
    if v == int(v) and abs(v) < 1e16:
        return str(int(v))
    return repr(v)


def _level(node: ast.Node) -> int:
    if isinstance(node, ast.Iff):
        return IFF
    if isinstance(node, ast.Implies):
        return IMPLIES
    if isinstance(node, ast.Or):
        return OR
    if isinstance(node, ast.And):
        return AND
    if isinstance(node, (ast.Until, ast.Since)):
        return BINARY
    if isinstance(node, (ast.Not, ast.Next, ast.Prev) + ast.UNARY_TEMPORAL):
        return UNARY
    if isinstance(node, ast.Predicate):
        return COMPARE
    if isinstance(node, ast.BinOp):
        return {"+": SUM, "-": SUM, "*": PRODUCT, "/": PRODUCT, "^": POWER}[node.op]
    if isinstance(node, ast.Neg):
        return NEG
    return ATOM


def _interval(interval: ast.Interval | None) -> str:
    if interval is None or interval.end is None and _is_zero(interval.start):
        return ""
    if interval.end is None:
        return f"[{format_node(interval.start)}, inf)"
    return f"[{format_node(interval.start)}, {format_node(interval.end)}]"


def _is_zero(node: ast.Node) -> bool:
    return isinstance(node, ast.Number) and node.value == 0


def _wrap(node: ast.Node, minimum: int) -> str:
    text = _format(node)
    return f"({text})" if _level(node) < minimum else text


_UNARY_WORDS = {
    ast.Always: "always", ast.Eventually: "eventually", ast.Historically: "historically", ast.Once: "once",
}


def _format(node: ast.Node) -> str:
    """Canonical text of one formula or expression, raw or resolved."""
    if isinstance(node, ast.Number):
        return format_number(node)
    if isinstance(node, ast.Duration):
        return node.text or f"{node.seconds:g}s"
    if isinstance(node, (ast.Name, ast.Signal, ast.Constant)):
        return node.name
    if isinstance(node, ast.BoolConst):
        return "true" if node.value else "false"
    if isinstance(node, (ast.Call, ast.Builtin, ast.Ref)):
        name = node.func if isinstance(node, ast.Builtin) else node.name
        if isinstance(node, ast.Ref) and not node.args:
            return name
        return f"{name}({', '.join(_format(a) for a in node.args)})"
    if isinstance(node, ast.Neg):
        return "-" + _wrap(node.operand, POWER)
    if isinstance(node, ast.BinOp):
        if node.op == "^":
            return f"{_wrap(node.left, ATOM)}^{_wrap(node.right, NEG)}"
        level = _level(node)
        return f"{_wrap(node.left, level)} {node.op} {_wrap(node.right, level + 1)}"
    if isinstance(node, ast.Predicate):
        return f"{_wrap(node.left, SUM)} {node.op} {_wrap(node.right, SUM)}"
    if isinstance(node, ast.Not):
        return "not " + _wrap(node.operand, UNARY)
    if isinstance(node, (ast.Next, ast.Prev)):
        word = "next" if isinstance(node, ast.Next) else "prev"
        return f"{word} {_wrap(node.operand, UNARY)}"
    if isinstance(node, ast.UNARY_TEMPORAL):
        return f"{_UNARY_WORDS[type(node)]}{_interval(node.interval)} {_wrap(node.operand, UNARY)}"
    if isinstance(node, (ast.Until, ast.Since)):
        word = "until" if isinstance(node, ast.Until) else "since"
        return f"{_wrap(node.left, UNARY)} {word}{_interval(node.interval)} {_wrap(node.right, BINARY)}"
    if isinstance(node, ast.And):
        return " and ".join(_wrap(o, BINARY) for o in node.operands)
    if isinstance(node, ast.Or):
        return " or ".join(_wrap(o, AND) for o in node.operands)
    if isinstance(node, ast.Implies):
        return f"{_wrap(node.left, OR)} -> {_wrap(node.right, IMPLIES)}"
    if isinstance(node, ast.Iff):
        return f"{_wrap(node.left, IMPLIES)} <-> {_wrap(node.right, IMPLIES)}"
    raise TypeError(f"cannot format {type(node).__name__}")


@deep
def format_node(node: ast.Node) -> str:
    """Canonical text of an expression or formula (any depth)."""
    return _format(node)


def _statement_head(stmt: ast.Node) -> str:
    if isinstance(stmt, ast.ConstDecl):
        return f"const {stmt.name} ="
    if isinstance(stmt, ast.DefDecl):
        params = f"({', '.join(stmt.params)})" if stmt.params else ""
        return f"def {stmt.name}{params} ="
    if isinstance(stmt, ast.SpecDecl):
        return f"spec {stmt.name} ="
    raise TypeError(type(stmt).__name__)


def format_statement(stmt: ast.Node) -> list[str]:
    """One statement as one line, or, when too long, a chain of ``and``/``or`` over several."""
    if isinstance(stmt, ast.SignalDecl):
        text = "signal " + ", ".join(stmt.names)
        if stmt.bounds is not None:
            text += f" in [{format_node(stmt.bounds[0])}, {format_node(stmt.bounds[1])}]"
        if stmt.source is not None:
            text += f' from "{stmt.source}"'
        return [text]
    body = stmt.value if isinstance(stmt, ast.ConstDecl) else (
        stmt.body if isinstance(stmt, ast.DefDecl) else stmt.formula)  # type: ignore[attr-defined]
    head = _statement_head(stmt)
    one_line = f"{head} {format_node(body)}"
    if len(one_line) <= LINE_WIDTH or not isinstance(body, (ast.And, ast.Or)):
        return [one_line]
    word, minimum = ("and", BINARY) if isinstance(body, ast.And) else ("or", AND)
    parts = [_wrap(o, minimum) for o in body.operands]
    return [head] + ["    " + parts[0]] + [f"    {word} {p}" for p in parts[1:]]


@deep
def format_module(module: ast.Module) -> str:
    """A whole file in canonical form, keeping every comment.

    Comments before a statement stay before it; a comment on a statement's last line stays at
    its end, and such trailing comments on consecutive lines are aligned one column apart from
    the longest line; comments inside a statement move just above it. A run of blank lines
    between two items becomes one blank line.
    """
    comments = sorted(module.comments, key=lambda c: c.span.start if c.span else 0)
    out: list[list[str | None]] = []  # [code, trailing comment or None]
    last_line = 0  # last source line already emitted

    def emit_gap(source_line: int) -> None:
        if out and source_line > last_line + 1:
            out.append(["", None])

    ci = 0
    for stmt in module.statements:
        if stmt.span is None:  # a tree built in code: no comments or blank lines to place
            out.extend([line, None] for line in format_statement(stmt))
            continue
        start, end = stmt.span.start, stmt.span.end
        while ci < len(comments) and comments[ci].span.start < start:
            c = comments[ci]
            emit_gap(c.span.line)
            out.append([c.text, None])
            last_line = c.span.line
            ci += 1
        emit_gap(stmt.span.line)
        while ci < len(comments) and comments[ci].span.start < end:
            out.append([comments[ci].text, None])
            ci += 1
        lines: list[list[str | None]] = [[line, None] for line in format_statement(stmt)]
        last_line = stmt.span.end_line
        if ci < len(comments) and comments[ci].span.line == stmt.span.end_line:
            lines[-1][1] = comments[ci].text
            ci += 1
        out.extend(lines)
    while ci < len(comments):
        c = comments[ci]
        emit_gap(c.span.line)
        out.append([c.text, None])
        last_line = c.span.line
        ci += 1
    return "".join(line + "\n" for line in _align_trailing(out))


def _align_trailing(rows: list[list[str | None]]) -> list[str]:
    """Lines with trailing comments, aligned in runs of consecutive commented lines."""
    result: list[str] = []
    i = 0
    while i < len(rows):
        if rows[i][1] is None:
            result.append(rows[i][0] or "")
            i += 1
            continue
        j = i
        while j < len(rows) and rows[j][1] is not None:
            j += 1
        width = max(len(rows[k][0] or "") for k in range(i, j))
        result.extend(f"{(rows[k][0] or '').ljust(width)}  {rows[k][1]}" for k in range(i, j))
        i = j
    return result


@deep
def format_text(text: str, filename: str = "<string>") -> str:
    """``text`` in canonical form, guarded: the result must parse back to the same tree with the
    same comments, else ``RuntimeError`` (a bug of the formatter; nothing should be written)."""
    from .parser import parse_module  # the formatter needs the raw tree (comments): lark, not the cache

    module = parse_module(text, filename)
    result = format_module(module)
    again = parse_module(result, filename)
    if again != module or [c.text for c in again.comments] != [c.text for c in module.comments]:
        raise RuntimeError(f"the formatter changed the meaning of {filename}; nothing was written")
    return result
