"""Hypothesis strategies for random formulas over signals x, y, z in [-1, 1], random signals, and
a tolerant comparison of robustness arrays (infinities equal when their signs are)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

HEADER = "signal x, y, z in [-1, 1]\n"


predicates = st.one_of(
    st.builds(lambda s, op, c: f"{s} {op} {c}", st.sampled_from("xyz"), st.sampled_from([">", ">=", "<", "<="]),
              st.sampled_from(["0", "0.25", "-0.3", "0.5"])),
    st.builds(lambda a, b: f"{a} - {b} >= 0.1", st.sampled_from("xyz"), st.sampled_from("xyz")),
    st.builds(lambda a: f"abs({a}) < 0.6", st.sampled_from("xyz")),
    st.builds(lambda a, b: f"0.5 * {a} + {b} / 2 > 0", st.sampled_from("xyz"), st.sampled_from("xyz")),
)


def intervals(max_hi: int = 4):
    return st.tuples(st.integers(0, max_hi), st.integers(0, max_hi)).map(lambda p: f"[{min(p)}, {max(p)}]")


def unbounded_intervals(max_lo: int = 3):
    """No interval, ``[a, inf)`` or ``[a, inf]``: to the end of the trace."""
    return st.one_of(st.just(""), st.integers(0, max_lo).map(lambda a: f"[{a}, inf)"),
                     st.integers(0, max_lo).map(lambda a: f"[{a}, inf]"))


def compound(children, past_unbounded: bool = True, iff: bool = True, consts: bool = True,
             future_unbounded: bool = False, window=None):
    """One operator over ``children``; ``window``: the strategy of bounded intervals (default: in steps)."""
    window = intervals() if window is None else window
    past_iv = st.one_of(st.just(""), window) if past_unbounded else window
    future_iv = st.one_of(window, unbounded_intervals()) if future_unbounded else window
    options = [
        st.builds(lambda a: f"not ({a})", children),
        st.lists(children, min_size=2, max_size=3).map(lambda xs: " and ".join(f"({x})" for x in xs)),
        st.lists(children, min_size=2, max_size=3).map(lambda xs: " or ".join(f"({x})" for x in xs)),
        st.builds(lambda a, b: f"({a}) -> ({b})", children, children),
        st.builds(lambda i, a: f"always{i} ({a})", future_iv, children),
        st.builds(lambda i, a: f"eventually{i} ({a})", future_iv, children),
        st.builds(lambda i, a, b: f"({a}) until{i} ({b})", future_iv, children, children),
        st.builds(lambda i, a: f"historically{i} ({a})", past_iv, children),
        st.builds(lambda i, a: f"once{i} ({a})", past_iv, children),
        st.builds(lambda i, a, b: f"({a}) since{i} ({b})", past_iv, children, children),
        st.builds(lambda a: f"next ({a})", children),
        st.builds(lambda a: f"prev ({a})", children),
    ]
    if iff:
        options.append(st.builds(lambda a, b: f"({a}) <-> ({b})", children, children))
    return st.one_of(options)


#: Predicates divided by positive constants (the fused kernel divides them once, after the formula).
divided_predicates = st.one_of(
    st.builds(lambda s, a, w, op: f"({s} - {a}) / {w} {op} 0", st.sampled_from("xyz"), st.sampled_from(["0", "0.3", "-0.5"]),
              st.sampled_from(["2", "10", "0.3"]), st.sampled_from([">", ">="])),
    st.builds(lambda s, a, w: f"0 <= ({a} - {s}) / {w}", st.sampled_from("xyz"), st.sampled_from(["0.2", "1"]),
              st.sampled_from(["2", "10"])),
    st.builds(lambda s, w: f"{s} / {w} > 0", st.sampled_from("xyz"), st.sampled_from(["4", "10"])),
    predicates,
)

leaves = st.one_of(predicates, st.sampled_from(["true", "false"]))
divided_formulas = st.recursive(st.one_of(divided_predicates, st.sampled_from(["true", "false"])), compound,
                                max_leaves=6)
formulas = st.recursive(leaves, compound, max_leaves=6)
rtamt_formulas = st.recursive(predicates, lambda c: compound(c, iff=False), max_leaves=6)
#: Formulas with future operators that reach to the end of the trace.
unbounded_formulas = st.recursive(leaves, lambda c: compound(c, future_unbounded=True), max_leaves=6)


def signals(length: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1, 1, size=(2, length, 3))


def close(got: np.ndarray, want: np.ndarray, tol: float = 1e-9) -> bool:
    both_inf = np.isinf(got) & np.isinf(want) & (np.sign(got) == np.sign(want))
    with np.errstate(invalid="ignore"):  # inf - inf where both are the same infinity
        near = np.abs(got - want) <= tol * np.maximum(1.0, np.abs(want))
    return bool(np.all(both_inf | near))
