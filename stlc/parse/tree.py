"""Views of checked documents for people and tools: syntax trees as JSON or indented text, and
the summary that ``stlc info`` shows (signals, constants, definitions, specs, horizons)."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from typing import Any

from ..nesting import deep
from . import ast
from .analysis import horizon, past_depth, signals_used, unbounded_future
from .timing import has_durations, horizon_seconds, past_seconds
from .document import Document
from .format import format_node

__all__ = ["node_to_json", "json_text", "tree_lines", "document_summary", "summary_text"]

_TEMPORAL = (ast.Always, ast.Eventually, ast.Historically, ast.Once, ast.Until, ast.Since)


def _to_json(node: Any, seen: set[int]) -> Any:
    """A node as JSON: its ``type``, its fields (children nested) and its ``span``.

    A definition used more than once is one node: its body is given at its first occurrence, and
    later ones have ``"body": null, "shared": true``, so the output grows with the text.
    """
    if isinstance(node, ast.Node):
        out: dict[str, Any] = {"type": type(node).__name__}
        repeated = isinstance(node, ast.Ref) and id(node.body) in seen
        if isinstance(node, ast.Ref):
            seen.add(id(node.body))
        for f in fields(node):
            if f.name == "span":
                continue
            if f.name == "body" and repeated:
                out["body"], out["shared"] = None, True
                continue
            out[f.name] = _to_json(getattr(node, f.name), seen)
        if isinstance(node, ast.Interval) and isinstance(node.start, ast.Number) and not node.in_seconds:
            out["lo"], out["hi"] = node.lo, node.hi
        if node.span is not None:
            out["span"] = node.span.to_json()
        return out
    if isinstance(node, tuple):
        return [_to_json(v, seen) for v in node]
    if isinstance(node, float) and math.isinf(node):
        return None
    return node


@deep
def node_to_json(node: Any) -> Any:
    """``_to_json`` of ``node`` (any depth)."""
    return _to_json(node, set())


#: JSON nested deeper than this is printed compact: indenting it would grow as the square of its depth.
INDENT_DEPTH = 100


def _json_depth(value: Any) -> int:
    deepest, stack = 0, [(value, 1)]
    while stack:
        current, depth = stack.pop()
        deepest = max(deepest, depth)
        children = current.values() if isinstance(current, dict) else current if isinstance(current, list) else ()
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list)))
    return deepest


@deep
def json_text(value: Any, indent: int | None = 2) -> str:
    """``json.dumps`` of ``value`` at any depth (the trees of deeply nested specs); compact past
    ``INDENT_DEPTH`` levels."""
    return json.dumps(value, indent=indent if _json_depth(value) <= INDENT_DEPTH else None)


def _label(node: ast.Node) -> str:
    name = type(node).__name__
    if isinstance(node, _TEMPORAL):
        iv = node.interval
        if iv is not None and iv.in_seconds:
            end = "inf" if iv.end is None else format_node(iv.end)
            return f"{name} [{format_node(iv.start)}, {end}]"
        return f"{name} [{iv.lo}, {'inf' if iv.hi is None else iv.hi}]" if iv is not None else name
    if isinstance(node, (ast.Predicate, ast.Ref, ast.BoolConst)):
        return f"{name} {format_node(node)}"
    return name


def tree_lines(node: ast.Node, depth: int = 0) -> list[str]:
    """The tree under ``node``, one node a line, indented two spaces a level (predicates are leaves).

    Iterative (any depth); a definition's body is shown at its first use only, later uses say
    ``(shown above)``.
    """
    lines: list[str] = []
    seen: set[int] = set()
    stack = [(node, depth)]
    while stack:
        current, level = stack.pop()
        if isinstance(current, ast.Interval):
            continue
        label = "  " * level + _label(current)
        if isinstance(current, ast.Ref) and id(current.body) in seen:
            lines.append(label + " (shown above)")
            continue
        lines.append(label)
        if isinstance(current, ast.Ref):
            seen.add(id(current.body))
        if not isinstance(current, ast.Predicate):
            stack.extend((child, level + 1) for child in reversed(list(ast.children(current))))
    return lines


def document_summary(doc: Document, names: list[str] | None = None) -> dict[str, Any]:
    """Signals with ranges, constants, definitions, and the specs ``names`` (default: all) with
    horizon and past depth (None: unbounded; for a spec with intervals in seconds, None and the
    ``horizon_seconds`` / ``past_depth_seconds`` keys), signals read, canonical formula and line."""
    specs = []
    for n in (list(doc.specs) if names is None else names):
        s = doc.spec(n)
        if has_durations(s.formula):  # intervals in seconds: their steps depend on the sampling period
            hs, ps = horizon_seconds(s.formula), past_seconds(s.formula)
            # seconds, "unbounded", or null where intervals in steps make it depend on the sampling period
            seconds = {"horizon_seconds": "unbounded" if unbounded_future(s.formula) else hs,
                       "past_depth_seconds": "unbounded" if ps is not None and math.isinf(ps) else ps}
            h, pd = None, math.inf
        else:
            pd = past_depth(s.formula)
            h = None if unbounded_future(s.formula) else horizon(s.formula)
            seconds = {}
        specs.append({"name": n, "horizon": h, **seconds, "past_depth": None if math.isinf(pd) else int(pd),
                      "signals": list(signals_used(s.formula)), "formula": format_node(s.formula),
                      "line": s.span.line if s.span else None})
    return {
        "file": doc.filename,
        "signals": [{"name": s.name, "lower": s.lower, "upper": s.upper} for s in doc.signal_info.values()],
        "constants": doc.constants,
        "definitions": [{"name": d.name, "params": list(d.params), "kind": d.kind} for d in doc.definitions.values()],
        "specs": specs,
    }


def _number(v: float | None) -> str:
    if v is None:
        return "-"
    return str(int(v)) if float(v).is_integer() else repr(v)


def summary_text(summary: dict[str, Any]) -> str:
    """``document_summary`` for people: what ``stlc info`` prints."""
    out = [summary["file"], f"signals ({len(summary['signals'])}, in channel order):"]
    w = max((len(s["name"]) for s in summary["signals"]), default=0)
    for s in summary["signals"]:
        bounded = s["lower"] is not None and s["upper"] is not None
        rng = f"[{_number(s['lower'])}, {_number(s['upper'])}]" if bounded else "unbounded"
        out.append(f"  {s['name'].ljust(w)}  {rng}")
    if summary["constants"]:
        out.append("constants:")
        out.extend(f"  {k} = {_number(v)}" for k, v in summary["constants"].items())
    if summary["definitions"]:
        out.append("definitions:")
        heads = [d["name"] + (f"({', '.join(d['params'])})" if d["params"] else "") for d in summary["definitions"]]
        w = max(len(h) for h in heads)
        out.extend(f"  {h.ljust(w)}  {d['kind']}" for h, d in zip(heads, summary["definitions"]))
    out.append("specs:")
    for s in summary["specs"]:
        pd = "unbounded" if s["past_depth"] is None else s["past_depth"]
        h = "unbounded (to the end of the trace)" if s["horizon"] is None else s["horizon"]
        if "horizon_seconds" in s:
            unknown = "in steps of the sampling period"
            shown = {None: unknown, "unbounded": "unbounded"}
            hs, ps = s["horizon_seconds"], s["past_depth_seconds"]
            h = shown[hs] if hs is None or isinstance(hs, str) else f"{hs:g} s"
            pd = shown[ps] if ps is None or isinstance(ps, str) else f"{ps:g} s"
        out.append(f"  {s['name']}: horizon {h}, past depth {pd}, reads {', '.join(s['signals']) or '-'}")
        out.append(f"    {s['formula']}")
    return "\n".join(out)
