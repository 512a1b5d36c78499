"""Views of checked documents for people and tools: syntax trees as JSON or indented text, and
the summary that ``stlc info`` shows (signals, constants, definitions, specs, horizons)."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from . import ast
from .analysis import horizon, past_depth, signals_used
from .document import Document
from .format import format_node

__all__ = ["node_to_json", "tree_lines", "document_summary", "summary_text"]

_TEMPORAL = (ast.Always, ast.Eventually, ast.Historically, ast.Once, ast.Until, ast.Since)


def node_to_json(node: Any) -> Any:
    """A node as JSON: its ``type``, its fields (children nested) and its ``span``."""
    if isinstance(node, ast.Node):
        out: dict[str, Any] = {"type": type(node).__name__}
        for f in fields(node):
            if f.name != "span":
                out[f.name] = node_to_json(getattr(node, f.name))
        if isinstance(node, ast.Interval) and isinstance(node.start, ast.Number):
            out["lo"], out["hi"] = node.lo, node.hi
        if node.span is not None:
            out["span"] = node.span.to_json()
        return out
    if isinstance(node, tuple):
        return [node_to_json(v) for v in node]
    if isinstance(node, float) and math.isinf(node):
        return None
    return node


def _label(node: ast.Node) -> str:
    name = type(node).__name__
    if isinstance(node, _TEMPORAL):
        iv = node.interval
        return f"{name} [{iv.lo}, {'inf' if iv.hi is None else iv.hi}]" if iv is not None else name
    if isinstance(node, (ast.Predicate, ast.Ref, ast.BoolConst)):
        return f"{name} {format_node(node)}"
    return name


def tree_lines(node: ast.Node, depth: int = 0) -> list[str]:
    """The tree under ``node``, one node a line, indented two spaces a level (predicates are leaves)."""
    if isinstance(node, ast.Interval):
        return []
    lines = ["  " * depth + _label(node)]
    if not isinstance(node, ast.Predicate):
        for child in ast.children(node):
            lines.extend(tree_lines(child, depth + 1))
    return lines


def document_summary(doc: Document, names: list[str] | None = None) -> dict[str, Any]:
    """Signals with ranges, constants, definitions, and the specs ``names`` (default: all) with
    horizon, past depth (None: unbounded), signals read, canonical formula and line."""
    specs = []
    for n in (list(doc.specs) if names is None else names):
        s = doc.spec(n)
        pd = past_depth(s.formula)
        specs.append({"name": n, "horizon": horizon(s.formula), "past_depth": None if math.isinf(pd) else int(pd),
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
        out.append(f"  {s['name']}: horizon {s['horizon']}, past depth {pd}, reads {', '.join(s['signals']) or '-'}")
        out.append(f"    {s['formula']}")
    return "\n".join(out)
