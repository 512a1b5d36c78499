"""The prefix monitor of one stream under the standard semantics, in plain Python floats.

The robust satisfaction interval after sample k is the formula at time 0 evaluated twice, with
every predicate value from sample k + 1 on replaced by the predicate's lower (upper) bound. Under
max/min both evaluations change, from one sample to the next, only at the entries whose reads
include sample k. So each sub-formula keeps its lower and upper values for the times at which
the root needs it (its *needed range*, fixed by the formula), and each sample recomputes only the
entries whose read range ``[t + lo, t + hi]`` contains k. Windows (``always``, ``eventually``,
``historically``, ``once``) split their operand's entries into *final* ones (every read known),
folded once into a running min/max per entry; *changing* ones, read from the operand's lists;
and *untouched* ones (no read known yet), which all hold one value, the operand evaluated at its
bounds. A sample then costs about the number of changing entries, whatever the window lengths
(``always[0, 1000] p``: two entries), instead of the whole horizon in torch's per-op overhead.

The values are the same floats as the torch interval monitor's (min and max are exact, the
predicates are the same IEEE operations), which the tests check sample by sample.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field

from ..compile.expression import expression_code, float_div, float_pow
from ..parse import ast
from .stream import FLOAT_OPS
from ..nesting import run_generated

__all__ = ["FloatPrefix", "NotFloatPrefix", "MAX_FLOAT_PREFIX_WORK", "MAX_FLOAT_PREFIX_BUILD"]

#: The most estimated element operations per sample for which the float monitor is used; beyond,
#: the torch monitor's vectorised pass over the horizon wins.
MAX_FLOAT_PREFIX_WORK = 20_000
#: What one torch operation costs in float operations of the generated code (its dispatch, about
#: 5 us, against 0.05 us): a formula of many small nodes stays in floats beyond the limit above.
TORCH_OP_WORK = 100
#: The most element operations the start (every entry evaluated at the predicates' bounds) may take.
MAX_FLOAT_PREFIX_BUILD = 5_000_000

_FAR = 1 << 62  # a read range without an end (unbounded past or future windows)

#: ``until`` windows up to this length are generated as straight-line code, longer ones loop.
UNROLL_UNTIL = 8
#: Instant sub-formulas (no temporal operator) up to this depth are one expression, deeper ones
#: a statement per operation (Python's parser refuses deeply nested expressions).
_SHALLOW_INSTANT = 16


class NotFloatPrefix(Exception):
    """The formula is outside what the float prefix monitor covers (the torch monitor is used)."""


@dataclass(eq=False)
class _Entry:
    """One sub-formula's state: its needed range ``[n0, n1]``, read range ``[dlo, dhi]`` (relative
    to its time) and current lower/upper values for the needed times."""

    node: ast.Node
    kind: str
    children: list["_Entry"] = field(default_factory=list)
    n0: int = 0
    n1: int = -1
    dlo: int = 0
    dhi: int = 0
    lo: list[float] = field(default_factory=list)
    hi: list[float] = field(default_factory=list)
    #: Under a future operator without an upper bound: the needed range has no end, so the lists
    #: hold ``[n0, n1]`` at the start and grow by one entry (the untouched value) per sample.
    open: bool = False


#: Formula node type -> the entry kind that evaluates it.
_KINDS: dict[type, str] = {
    ast.Predicate: "predicate", ast.BoolConst: "const", ast.Not: "not", ast.And: "and", ast.Or: "or",
    ast.Implies: "implies", ast.Iff: "iff", ast.Always: "window", ast.Eventually: "window",
    ast.Historically: "window", ast.Once: "window", ast.Next: "next", ast.Prev: "prev", ast.Until: "until",
    ast.Since: "since",
}


def _interval(node) -> tuple[int, int | None]:
    return node.interval.lo, node.interval.hi


class FloatPrefix:
    """``step(values)``: the ``(lower, upper)`` bounds of the robustness at time 0 after the next
    sample, whose predicate values (in ``predicates`` order) are ``values``."""

    def __init__(self, formula: ast.Node, horizon: int, bounds: dict[int, tuple[float, float]],
                 index: dict[str, int], scale: dict[int, float]):
        self.horizon = horizon
        self._entries: dict[int, _Entry] = {}
        self.root = self._build(formula)
        order = self._topological()
        self._reads(order[::-1])
        finite = [abs(v) for e in order for v in (e.dlo, e.dhi) if abs(v) < _FAR]
        self.margin = horizon + 2 + max(finite, default=0)  # how far ahead an open list reaches
        self._needed(order)
        for e in order:
            if e.open and not (-_FAR < e.dlo and e.dhi < _FAR):
                raise NotFloatPrefix("an unbounded window inside a future operator without an upper bound")
        work, build = self._work(order)
        #: Estimated element operations per sample (what compiling the step saves time on).
        self.work = work
        # the torch pass pays a per-operation overhead of about TORCH_OP_WORK float operations a node
        if work > max(MAX_FLOAT_PREFIX_WORK, TORCH_OP_WORK * len(order)) or build > MAX_FLOAT_PREFIX_BUILD:
            raise NotFloatPrefix(f"about {work:,} operations per sample and {build:,} to start")
        self.predicates = [e.node for e in order if e.kind == "predicate"]
        self._slot = {id(p): j for j, p in enumerate(self.predicates)}
        self._bounds = bounds
        self._initial(order[::-1])
        self._fresh = {id(e): (list(e.lo), list(e.hi)) for e in order}
        self.predicate_values = _predicate_function(self.predicates, index, scale)
        self._predicate_source = (index, scale)
        self.step = self._generate(order[::-1])
        #: The compiled step's packed state and its value at a reset (``compile``), None before.
        self._state = self._state0 = None
        #: Whether the compiled step computes the predicates itself (from the sample; a NaN result
        #: then means an undefined predicate) and ``predicate_values`` only makes the sample a tuple.
        self.fused = False
        self.reset()

    # -- structure (iterative: specs nest far deeper than Python's stack)
    @staticmethod
    def _resolve(node: ast.Node) -> ast.Node:
        while isinstance(node, ast.Ref):
            node = node.body
        return node

    @classmethod
    def _operands(cls, node: ast.Node) -> list[ast.Node]:
        """The formula operands of ``node``, definitions resolved."""
        if isinstance(node, (ast.And, ast.Or)):
            parts = list(node.operands)
        elif isinstance(node, (ast.Implies, ast.Iff, ast.Until, ast.Since)):
            parts = [node.left, node.right]
        elif isinstance(node, (ast.Not, ast.Always, ast.Eventually, ast.Historically, ast.Once, ast.Next, ast.Prev)):
            parts = [node.operand]
        elif isinstance(node, (ast.Predicate, ast.BoolConst)):
            parts = []
        else:
            raise NotFloatPrefix(f"node {type(node).__name__}")
        return [cls._resolve(p) for p in parts]

    def _build(self, formula: ast.Node) -> _Entry:
        """One entry per distinct sub-formula (shared definitions are one), children first."""
        root = self._resolve(formula)
        stack = [(root, False)]
        while stack:
            node, ready = stack.pop()
            if id(node) in self._entries:
                continue
            operands = self._operands(node)
            if not ready and operands:
                stack.append((node, True))
                stack.extend((c, False) for c in operands if id(c) not in self._entries)
                continue
            self._entries[id(node)] = _Entry(node, _KINDS[type(node)], [self._entries[id(c)] for c in operands])
        return self._entries[id(root)]

    def _topological(self) -> list[_Entry]:
        """Parents before children."""
        post: list[_Entry] = []
        seen: set[int] = set()
        stack = [(self.root, False)]
        while stack:
            e, ready = stack.pop()
            if ready:
                post.append(e)
                continue
            if id(e) in seen:
                continue
            seen.add(id(e))
            stack.append((e, True))
            stack.extend((c, False) for c in e.children if id(c) not in seen)
        return post[::-1]

    def _needed(self, order: list[_Entry]) -> None:
        """Each entry's needed range: the hull of what its parents read (root: time 0). Below a
        future operator without an upper bound the range is open; it starts ``margin`` long."""
        self.root.n0, self.root.n1 = 0, 0

        def need(c: _Entry, lo: int, hi: int, open_: bool = False) -> None:
            lo = max(lo, 0)
            c.open = c.open or open_ or e.open
            if hi < lo:
                return
            if c.n1 < c.n0:
                c.n0, c.n1 = lo, hi
            else:
                c.n0, c.n1 = min(c.n0, lo), max(c.n1, hi)

        for e in order:
            if e.n1 < e.n0:
                continue
            n0, n1, node = e.n0, e.n1, e.node
            if e.kind == "window":
                a, b = _interval(node)
                if isinstance(node, (ast.Always, ast.Eventually)):
                    if b is None:
                        need(e.children[0], n0 + a, n1 + a + self.margin, True)
                    else:
                        need(e.children[0], n0 + a, n1 + b)
                else:
                    need(e.children[0], 0 if b is None else n0 - b, n1 - a)
            elif e.kind == "next":
                need(e.children[0], n0 + 1, n1 + 1)
            elif e.kind == "prev":
                need(e.children[0], n0 - 1, n1 - 1)
            elif e.kind == "until":
                a, b = _interval(node)
                if b is None:
                    need(e.children[0], n0, n1 + a + self.margin, True)
                    need(e.children[1], n0 + a, n1 + a + self.margin, True)
                else:
                    need(e.children[0], n0, n1 + b)
                    need(e.children[1], n0 + a, n1 + b)
            elif e.kind == "since":
                a, b = _interval(node)
                need(e.children[0], 0 if b is None else n0 - b, n1)
                need(e.children[1], 0 if b is None else n0 - b, n1 - a)
            else:
                for c in e.children:
                    need(c, n0, n1)

    def _reads(self, order: list[_Entry]) -> None:
        """Each entry's read range relative to its time, children first (a superset is safe: it
        only recomputes an entry that does not change, or folds an entry late)."""
        for e in order:
            node = e.node
            cs = e.children
            if e.kind in ("predicate", "const"):
                e.dlo, e.dhi = 0, 0
            elif e.kind == "window":
                a, b = _interval(node)
                c = cs[0]
                if isinstance(node, (ast.Always, ast.Eventually)):
                    e.dlo, e.dhi = a + c.dlo, (_FAR if b is None else b + c.dhi)
                else:
                    e.dlo, e.dhi = (-_FAR if b is None else c.dlo - b), c.dhi - a
            elif e.kind == "next":
                e.dlo, e.dhi = cs[0].dlo + 1, cs[0].dhi + 1
            elif e.kind == "prev":
                e.dlo, e.dhi = cs[0].dlo - 1, cs[0].dhi - 1
            elif e.kind == "until":
                a, b = _interval(node)
                e.dlo = min(cs[0].dlo, a + cs[1].dlo)
                e.dhi = _FAR if b is None else b + max(cs[0].dhi, cs[1].dhi)
            elif e.kind == "since":
                a, b = _interval(node)
                e.dlo = -_FAR if b is None else min(cs[0].dlo, cs[1].dlo) - b
                e.dhi = max(cs[0].dhi, cs[1].dhi - a)
            else:
                e.dlo, e.dhi = min(c.dlo for c in cs), max(c.dhi for c in cs)
            e.dlo, e.dhi = max(e.dlo, -_FAR), min(e.dhi, _FAR)

    def _work(self, order: list[_Entry]) -> tuple[int, int]:
        """Estimated element operations per sample (changing entries times what each reads) and
        at the start (every entry once)."""
        total = build = 0
        for e in order:
            if e.n1 < e.n0:
                continue
            size = e.n1 - e.n0 + 1
            changing = min(size, e.dhi - e.dlo + 1)
            if e.kind == "window":
                a, b = _interval(e.node)
                c = e.children[0]
                width = (c.n1 - c.n0 + 1 if b is None else b - a + 1)
                total += changing * (2 + min(width, c.dhi - c.dlo + 1)) + min(size, width)
                build += size * width
            elif e.kind == "until" and _interval(e.node)[1] is None:  # the changing part of the window
                a = _interval(e.node)[0]
                l_, r_ = e.children
                per = 3 * (a + 2 + max(l_.dhi, r_.dhi) - min(l_.dlo, r_.dlo))
                total += changing * per
                build += size * 3 * (max(l_.n1, r_.n1) - e.n0 + 1)
            elif e.kind in ("until", "since"):
                a, b = _interval(e.node)
                per = 3 * (e.n1 + 1 if b is None else b + 1)
                total += changing * per
                build += size * per
            else:
                total += changing * (1 + len(e.children))
                build += size * (1 + len(e.children))
        return total, build

    # -- values before any sample: every predicate at its bounds
    def _initial(self, order: list[_Entry]) -> None:
        for e in order:
            size = max(0, e.n1 - e.n0 + 1)
            if e.kind == "predicate":
                lo, hi = self._bounds[id(e.node)]
                e.lo, e.hi = [lo] * size, [hi] * size
                continue
            e.lo, e.hi = [0.0] * size, [0.0] * size
            for t in range(e.n0, e.n1 + 1):
                e.lo[t - e.n0], e.hi[t - e.n0] = _value(e, t)
        # the untouched entries of a window's operand must all hold one value (no boundary reaches them)
        self._untouched: dict[int, tuple[float, float]] = {}
        for e in order:
            if e.kind != "window":
                continue
            c = e.children[0]
            start = max(c.n0, 1 - c.dlo)
            values = {(c.lo[s - c.n0], c.hi[s - c.n0]) for s in range(start, c.n1 + 1)}
            if len(values) > 1:
                raise NotFloatPrefix("an operand's initial values vary in time")
            self._untouched[id(e)] = values.pop() if values else (math.nan, math.nan)
        # an open list grows by its untouched value, which its last entries must already hold
        self._tail: dict[int, tuple[float, float]] = {}
        for e in order:
            if e.open and e.n1 >= e.n0:
                values = {(e.lo[s - e.n0], e.hi[s - e.n0]) for s in range(max(e.n0, 1 - e.dlo), e.n1 + 1)}
                if len(values) != 1:
                    raise NotFloatPrefix("an open operand's initial values vary in time")
                self._tail[id(e)] = values.pop()

    @property
    def compiled(self) -> bool:
        """Whether ``step`` is the compiled one (``compile``)."""
        return self._state is not None

    def compile(self, jit: bool = True) -> None:
        """From now on run the step compiled by numba (``prefix_jit.py``) on one packed array that
        takes over the current state (a trace may switch mid-way). ``step`` and ``predicate_values``
        are replaced (the latter returns a tuple of floats, what the compiled step takes). Raises
        NotCompiled where numba is not importable or the step calls back into Python. Predicates of
        plain arithmetic are computed in the compiled step too (``fused``). ``jit=False`` runs the
        translated source in Python (to check the translation without numba)."""
        if self._state is not None:
            return
        from . import prefix_jit

        fresh: dict[int, list] = {}
        for e in self._entries.values():
            fresh[id(e.lo)], fresh[id(e.hi)] = self._fresh[id(e)]
        for lo, hi, fin, empty, first, size in self._aggregates:
            fresh[id(lo)], fresh[id(hi)], fresh[id(fin)] = [empty] * size, [empty] * size, [first]
        offsets: dict[int, int] = {}
        current: list[float] = []
        start: list[float] = []
        for name, value in self._env.items():
            if isinstance(value, list) and id(value) not in offsets and re.fullmatch(r"[A-Z]+\d+", name):
                if id(value) not in fresh:
                    raise prefix_jit.NotCompiled(f"{name} has no value at a reset")
                offsets[id(value)] = len(current)
                current += value
                start += fresh[id(value)]
        predicates = _predicate_lines(self.predicates, *self._predicate_source)
        fused = prefix_jit.fusable(predicates)
        source = prefix_jit.translate(self.source, self._env, offsets, predicates if fused else None)
        import numpy as np

        state, state0 = np.array(current, dtype=np.float64), np.array(start, dtype=np.float64)
        if np.isnan(state).any() or np.isnan(state0).any():
            raise prefix_jit.NotCompiled("a bound is NaN (an expression undefined on the declared ranges)")
        if jit and not prefix_jit.available():  # (after what the formula itself rules out)
            raise prefix_jit.NotCompiled("numba is not importable (or STLC_JIT=0)")
        step = prefix_jit.compile_step(source, jit)
        width = len(self._predicate_source[0]) if fused else len(self.predicates)
        step(state0.copy(), 0, (0.0,) * width)  # numba compiles (or loads) here
        if jit:  # one signature: ints and bools in a sample are converted to it, never compiled anew
            step.disable_compile()
        self._state, self._state0 = state, state0
        self.compiled_source = source
        self.fused = fused
        self.step = functools.partial(step, state)
        self.predicate_values = tuple if fused else _predicate_function(self.predicates, *self._predicate_source,
                                                                          floats=True)

    def reset(self) -> None:
        """Back to no sample seen."""
        if self._state is not None:
            self._state[:] = self._state0
            return
        for e in self._entries.values():
            lo, hi = self._fresh[id(e)]
            e.lo[:], e.hi[:] = lo, hi
        for until in self._open_untils:
            until.reset()
        for lo, hi, fin, empty, first, size in self._aggregates:
            lo[:] = [empty] * size
            hi[:] = [empty] * size
            fin[0] = first

    # -- one sample: generated straight-line code, every constant inlined
    def _generate(self, children_first: list[_Entry]) -> Callable[[int, list[float]], tuple[float, float]]:
        env: dict[str, object] = {"inf": math.inf}
        names: dict[int, int] = {}
        lines: list[str] = []
        #: Each window's running lower/upper min or max, next operand entry to fold, its empty value
        #: and first operand time: what ``reset`` restores.
        self._aggregates: list[tuple[list, list, list, float, int, int]] = []

        def lists(e: _Entry) -> tuple[str, str]:
            j = names.setdefault(id(e), len(names))
            env[f"L{j}"], env[f"H{j}"] = e.lo, e.hi
            return f"L{j}", f"H{j}"

        def at(e: _Entry, t: str, shift: int = 0) -> tuple[str, str]:
            lo, hi = lists(e)
            offset = e.n0 - shift
            i = t if offset == 0 else (f"{t} - {offset}" if offset > 0 else f"{t} + {-offset}")
            return f"{lo}[{i}]", f"{hi}[{i}]"

        def changing(e: _Entry, first: int) -> str:
            """A loop header over the entry's times whose reads include sample k."""
            if e.n0 == e.n1:  # one time
                if first > e.n0:
                    lines.append("    if False:")
                else:
                    lines.append(f"    t = {e.n0}")
                    lines.append(f"    if {_plus(e.n0 + e.dlo)} <= k <= {_plus(e.n0 + e.dhi)}:")
                return "        "
            if e.dlo == e.dhi:  # one time: no loop
                lines.append(f"    t = k - {e.dhi}" if e.dhi >= 0 else f"    t = k + {-e.dhi}")
                lines.append(f"    if {first} <= t <= {_top(e)}:")
                return "        "
            lo = f"k - {e.dhi}" if e.dhi >= 0 else f"k + {-e.dhi}"
            hi = f"k - {e.dlo}" if e.dlo >= 0 else f"k + {-e.dlo}"
            lines.append(f"    for t in range(max({first}, {lo}), min({_top(e)}, {hi}) + 1):")
            return "        "

        self._open_untils: list[_OpenUntil] = []
        grow: list[str] = []  # open lists: one entry more per sample, first thing in the step
        self._temps = 0  # temporaries of deep instant expressions
        self._grow = grow
        instant = self._instants(children_first)
        read = {id(c) for e in children_first if id(e) not in instant for c in e.children} | {id(self.root)}
        for e in children_first:
            if e.n1 < e.n0:
                continue
            if e.open:
                L, H = lists(e)
                j = names[id(e)]
                env[f"TL{j}"], env[f"TH{j}"] = self._tail[id(e)]
                grow.append(f"    {L}.append(TL{j}); {H}.append(TH{j})")
            if e.kind == "const":
                continue
            if id(e) in instant:
                # no temporal operator below: its entry k changes once, at sample k, to the exact
                # value of an expression of the predicates (only where a temporal parent reads it)
                if id(e) in read:
                    setup, value = self._instant_code(e)
                    lines.append(f"    if {e.n0} <= k <= {_top(e)}:")
                    lines.extend(f"        {line}" for line in setup)
                    lines.append(f"        {at(e, 'k')[0]} = {at(e, 'k')[1]} = {value}")
                continue
            L, H = lists(e)
            me = at(e, "t")
            if e.kind == "window":
                self._window_code(e, lines, env, lists, at)
                continue
            pad = changing(e, max(e.n0, 1) if e.kind == "prev" else e.n0)
            cs = e.children
            if e.kind in ("and", "or"):
                f, op = ("min", "<") if e.kind == "and" else ("max", ">")
                for side in (0, 1):
                    parts = [at(c, "t")[side] for c in cs]
                    if len(parts) == 2:
                        lines.append(f"{pad}a = {parts[0]}; b = {parts[1]}; {me[side]} = a if a {op} b else b")
                    else:
                        lines.append(f"{pad}{me[side]} = {f}({', '.join(parts)})")
            elif e.kind == "not":
                c = at(cs[0], "t")
                lines.append(f"{pad}{me[0]} = -{c[1]}; {me[1]} = -{c[0]}")
            elif e.kind == "next":
                c = at(cs[0], "t", shift=1)
                lines.append(f"{pad}{me[0]} = {c[0]}; {me[1]} = {c[1]}")
            elif e.kind == "prev":
                c = at(cs[0], "t", shift=-1)
                lines.append(f"{pad}{me[0]} = {c[0]}; {me[1]} = {c[1]}")
            elif e.kind == "implies":
                (al, ah), (bl, bh) = at(cs[0], "t"), at(cs[1], "t")
                lines.append(f"{pad}{me[0]} = max(-{ah}, {bl}); {me[1]} = max(-{al}, {bh})")
            elif e.kind == "iff":
                (al, ah), (bl, bh) = at(cs[0], "t"), at(cs[1], "t")
                lines.append(f"{pad}{me[0]} = min(max(-{ah}, {bl}), max(-{bh}, {al}))")
                lines.append(f"{pad}{me[1]} = min(max(-{al}, {bh}), max(-{bl}, {ah}))")
            elif e.kind == "until" and _interval(e.node)[1] is None:
                j = names[id(e)]
                env[f"OU{j}"] = _OpenUntil(e)
                self._open_untils.append(env[f"OU{j}"])
                lines.append(f"{pad}OU{j}(k, t)")
            elif e.kind == "until" and _interval(e.node)[1] <= UNROLL_UNTIL:
                lines.extend(pad + line for line in _until_code(e, at))
            else:  # since, long until: the definition over the window, as a loop
                lines.extend(pad + line for line in _window_loop_code(e, at))
        rl, rh = at(self.root, "0")
        lines = grow + lines
        body = "\n".join(_tidy(line) for line in lines)
        # every list and constant a default argument: a local, not a global lookup, in the hot path
        used = set(re.findall(r"\b[A-Z]+\d+\b", body))
        bound = [name for name in env if name in used]
        source = (f"def step(k, values, {', '.join(f'{n}={n}' for n in bound)}):\n" + body
                  + ("\n" if lines else "") + f"    return {rl}, {rh}\n")
        self.source = source
        self._env = env  # the lists and constants it names, for the compiled step
        run_generated(source, "<stlc prefix monitor>", env)
        return env["step"]

    @staticmethod
    def _instants(children_first: list[_Entry]) -> set[int]:
        """The entries with no temporal operator below them (their reads: their own time)."""
        out: set[int] = set()
        for e in children_first:
            if e.kind in ("predicate", "const") or (
                    e.kind in ("and", "or", "not", "implies", "iff") and all(id(c) in out for c in e.children)):
                out.add(id(e))
        return out

    def _instant_code(self, e: _Entry) -> tuple[list[str], str]:
        """``(statements, expression)`` of ``values`` for an instant entry's exact value (min, max,
        minus): one expression where shallow; deep ones (any depth, without recursion) give each
        operation a temporary ``_i{N}`` in order, so that no line nests."""
        def combine(kind: str, node, parts: list[str]) -> str:
            if kind == "predicate":
                return f"values[{self._slot[id(node)]}]"
            if kind == "const":
                return "inf" if node.value else "-inf"
            if kind == "not":
                return f"-({parts[0]})"
            if kind in ("and", "or"):
                return f"{'min' if kind == 'and' else 'max'}({', '.join(parts)})"
            a, b = parts
            if kind == "implies":
                return f"max(-({a}), {b})"
            return f"min(max(-({a}), {b}), max(-({b}), {a}))"

        order, depth, stack = [], {}, [(e, False)]  # postorder over the instant sub-DAG
        while stack:
            node, done = stack.pop()
            if id(node) in depth:
                continue
            if done or not node.children:
                depth[id(node)] = 1 + max((depth[id(c)] for c in node.children), default=0)
                order.append(node)
            else:
                stack.append((node, True))
                stack.extend((c, False) for c in node.children if id(c) not in depth)
        shallow = depth[id(e)] <= _SHALLOW_INSTANT
        code: dict[int, str] = {}
        lines: list[str] = []
        for node in order:
            text = combine(node.kind, node.node, [code[id(c)] for c in node.children])
            if shallow or not node.children:
                code[id(node)] = text
            else:
                self._temps += 1
                lines.append(f"_i{self._temps} = {text}")
                code[id(node)] = f"_i{self._temps}"
        return lines, code[id(e)]

    def _window_code(self, e: _Entry, lines: list[str], env: dict, lists, at) -> None:
        """always/eventually/historically/once: fold each operand entry, once final, into the
        running min/max of every window that holds it; an entry's value is that, the changing
        operand entries in its window, and the untouched ones' common value."""
        node, c = e.node, e.children[0]
        a, b = _interval(node)
        if isinstance(node, (ast.Always, ast.Eventually)):
            wlo, whi = a, (_FAR if b is None else b)
        else:
            wlo, whi = (-_FAR if b is None else -b), -a
        is_min = isinstance(node, (ast.Always, ast.Historically))
        f, op = ("min", "<") if is_min else ("max", ">")
        size = e.n1 - e.n0 + 1
        j = len(self._aggregates)
        empty = math.inf if is_min else -math.inf
        agg = ([empty] * size, [empty] * size, [c.n0])
        self._aggregates.append((*agg, empty, c.n0, size))
        if e.open:  # one running value more per sample, as the entry lists
            self._grow.append(f"    AL{j}.append({empty!r}); AH{j}.append({empty!r})")
        env[f"AL{j}"], env[f"AH{j}"], env[f"FIN{j}"] = agg
        ul, uh = self._untouched[id(e)]
        env[f"UL{j}"], env[f"UH{j}"] = ul, uh
        me, cl, ch = at(e, "t"), *at(c, "s")
        L, H = lists(e)
        CL, CH = lists(c)
        i = f"t - {e.n0}" if e.n0 else "t"
        last = f"k - {c.dhi}" if c.dhi >= 0 else f"k + {-c.dhi}"
        fold_lo = f"s - {whi}" if whi >= 0 else f"s + {-whi}"
        fold_hi = f"s - {wlo}" if wlo >= 0 else f"s + {-wlo}"
        if e.n0 == e.n1:  # one entry (the root's window): fold if its window holds the operand entry
            targets, fold_pad = [f"        if {e.n0 + wlo} <= s <= {e.n0 + whi}:"], "            "
            i = "0"
        else:
            targets = [f"        for t in range(max({e.n0}, {fold_lo}), min({_top(e)}, {fold_hi}) + 1):"]
            fold_pad = "            "
        fold = [f"{fold_pad}if vl {op} AL{j}[{i}]: AL{j}[{i}] = vl",
                f"{fold_pad}if vh {op} AH{j}[{i}]: AH{j}[{i}] = vh"]
        if c.dlo == c.dhi >= 0:
            # Each operand entry is final at the sample it changes, and the entries whose windows
            # hold it are exactly the changing ones: fold and recompute in one pass.
            lines += [f"    s = {last}",
                      f"    if {c.n0} <= s <= {_top(c)}:",
                      f"        vl = {cl}; vh = {ch}", *targets,
                      f"{fold_pad}l = AL{j}[{i}]; h = AH{j}[{i}]",
                      f"{fold_pad}if vl {op} l: l = AL{j}[{i}] = vl",
                      f"{fold_pad}if vh {op} h: h = AH{j}[{i}] = vh",
                      f"{fold_pad}if {_shift('t', whi)} > s:",
                      f"{fold_pad}    l = UL{j} if UL{j} {op} l else l; h = UH{j} if UH{j} {op} h else h",
                      f"{fold_pad}{at(e, 't')[0]} = l; {at(e, 't')[1]} = h"]
            if e.n0 == e.n1:
                lines.insert(len(lines) - 5, f"{fold_pad}t = {e.n0}")
            return
        else:
            lines += [
                f"    s = FIN{j}[0]",
                f"    last = min({_top(c)}, {last})",
                "    while s <= last:",
                f"        vl = {cl}; vh = {ch}",
                *targets, *fold,
                "        s += 1",
                f"    FIN{j}[0] = s",
            ]
        reach = f"k - {c.dlo}" if c.dlo >= 0 else f"k + {-c.dlo}"
        future = wlo >= 0
        if c.dlo == c.dhi:  # the operand's entries are final as soon as they change: no changing part
            changing_part = []
        else:
            co = f" - {c.n0}" if c.n0 else ""
            changing_part = [
                "        s0 = w0 if w0 > s else s; s1 = w1 if w1 < reach else reach",
                "        if s0 <= s1:",
                f"            x = {f}(CL{j}[s0{co}:s1{co} + 1]); l = x if x {op} l else l",
                f"            x = {f}(CH{j}[s0{co}:s1{co} + 1]); h = x if x {op} h else h",
            ]
            env[f"CL{j}"], env[f"CH{j}"] = c.lo, c.hi
        w0 = "0" if wlo <= -_FAR // 2 else (f"t + {wlo}" if wlo >= 0 else f"t - {-wlo}")
        lo_t = f"k - {e.dhi}" if e.dhi >= 0 else f"k + {-e.dhi}"
        hi_t = f"k - {e.dlo}" if e.dlo >= 0 else f"k + {-e.dlo}"
        if e.n0 == e.n1:
            header = [f"    t = {e.n0}", f"    if {_plus(e.n0 + e.dlo)} <= k <= {_plus(e.n0 + e.dhi)}:"]
        else:
            header = [f"    for t in range(max({e.n0}, {lo_t}), min({_top(e)}, {hi_t}) + 1):"]
        lines += [
            f"    reach = {reach}",
            *header,
            f"        w0 = {w0}; w1 = t + {whi}" if whi >= 0 else f"        w0 = {w0}; w1 = t - {-whi}",
            *(["        if w0 < 0: w0 = 0"] if wlo < 0 else []),
            f"        l = AL{j}[{i}]; h = AH{j}[{i}]",
            *changing_part,
            "        if w1 > reach:" if future else "        if w1 > reach and w1 >= w0:",
            f"            l = UL{j} if UL{j} {op} l else l; h = UH{j} if UH{j} {op} h else h",
            f"        {me[0]} = l; {me[1]} = h",
        ]


def _until_code(e: _Entry, at) -> list[str]:
    """Straight-line ``until[a, b]`` at ``t`` for both bounds: max over j in [a, b] of
    min(right(t + j), left over [t, t + j)), as the offline definition."""
    a, b = _interval(e.node)
    left, right = e.children
    out = []
    for side, (best, reach) in enumerate((("bl", "rl"), ("bh", "rh"))):
        first = True
        for j in range(b + 1):
            if j >= a:
                r = at(right, "t", shift=j)[side]
                if j == 0:
                    out.append(f"x = {r}")
                else:
                    out.append(f"x = {r}; x = x if x < {reach} else {reach}")
                out.append(f"{best} = x" if first else f"{best} = x if x > {best} else {best}")
                first = False
            if j < b:
                v = at(left, "t", shift=j)[side]
                out.append(f"{reach} = {v}" if j == 0 else f"y = {v}; {reach} = y if y < {reach} else {reach}")
    me = at(e, "t")
    out.append(f"{me[0]} = bl; {me[1]} = bh")
    return out


def _window_loop_code(e: _Entry, at) -> list[str]:
    """``until[a, b]`` (bounded) or ``since[a, b]`` at ``t`` for both bounds as one loop over the
    window, the operations of ``_value`` in its order: until, s from t to t + b: the term
    min(right(s), reach) from t + a on, then left(s) into the reach (before t + b); since, s from t
    down to the window's first time: the term up to t - a, then left(s) into the reach (after the
    first time)."""
    a, b = _interval(e.node)
    left, right = e.children
    (ll, lh), (rl, rh) = at(left, "s"), at(right, "s")
    if e.kind == "until":
        header = [f"for s in range(t, t + {b + 1}):"]
        term, more = f"s >= t + {a}", f"s < t + {b}"
    else:
        first = "0" if b is None else f"max(0, t - {b})"
        header = [f"first = {first}", "for s in range(t, first - 1, -1):"]
        term, more = f"s <= t - {a}", "s > first"
    me = at(e, "t")
    return ["bl = -inf; bh = -inf; ql = inf; qh = inf", *header,
            f"    if {term}:",
            f"        x = {rl}; x = x if x < ql else ql; bl = x if x > bl else bl",
            f"        x = {rh}; x = x if x < qh else qh; bh = x if x > bh else bh",
            f"    if {more}:",
            f"        y = {ll}; ql = y if y < ql else ql",
            f"        y = {lh}; qh = y if y < qh else qh",
            f"{me[0]} = bl; {me[1]} = bh"]


def _top(e: _Entry) -> str:
    """The last time of an entry's lists in generated code (an open entry: no end)."""
    return str(_FAR if e.open else e.n1)


def _shift(name: str, offset: int) -> str:
    return name if offset == 0 else (f"{name} + {offset}" if offset > 0 else f"{name} - {-offset}")


def _plus(value: int) -> str:
    """An integer bound for generated code (a read range without a lower end: a big negative)."""
    return str(max(value, -_FAR))


class _OpenUntil:
    """``left until[a, inf) right`` at the times of one entry: pairs ``(left(s), right(s))`` fold
    into a running reach (min of left) and best term once both are final; the rest is read from
    the lists up to the first time both sides are untouched, whose term bounds every later one
    (the reach only falls and the right side keeps its untouched value)."""

    def __init__(self, e: _Entry):
        self.e, self.left, self.right = e, *e.children
        self.a = _interval(e.node)[0]
        self.final = max(self.left.dhi, self.right.dhi)  # s is final once k >= s + final
        self.fresh = min(self.left.dlo, self.right.dlo)  # s is untouched once s + fresh > k
        self.reset()

    def reset(self) -> None:
        # per entry: next s to fold, reach (lower, upper), best (lower, upper)
        self.state = [[t, math.inf, math.inf, -math.inf, -math.inf] for t in range(self.e.n0, self.e.n1 + 1)]

    def _pairs(self, s: int, end: int, first: int, reach_l: float, reach_h: float, best_l: float,
               best_h: float) -> tuple[float, float, float, float]:
        """Take the pairs ``s .. end - 1``: each term (from ``first`` on), then its left side into the reach."""
        ll, lh, l0 = self.left.lo, self.left.hi, self.left.n0
        rl, rh, r0 = self.right.lo, self.right.hi, self.right.n0
        for s in range(s, end):
            if s >= first:
                x = rl[s - r0]
                x = x if x < reach_l else reach_l
                best_l = x if x > best_l else best_l
                x = rh[s - r0]
                x = x if x < reach_h else reach_h
                best_h = x if x > best_h else best_h
            x = ll[s - l0]
            reach_l = x if x < reach_l else reach_l
            x = lh[s - l0]
            reach_h = x if x < reach_h else reach_h
        return reach_l, reach_h, best_l, best_h

    def __call__(self, k: int, t: int) -> None:
        e, right = self.e, self.right
        st = self.state[t - e.n0]
        s, first = st[0], t + self.a
        folded = k - self.final + 1  # pairs before this one are final
        if folded > s:
            st[1:] = self._pairs(s, folded, first, *st[1:])
            st[0] = s = folded
        last = max(first, k - self.fresh + 1, s)  # the first term with both sides untouched
        reach_l, reach_h, best_l, best_h = self._pairs(s, last, first, *st[1:])
        x, y = right.lo[last - right.n0], right.hi[last - right.n0]
        best_l = max(best_l, x if x < reach_l else reach_l)
        best_h = max(best_h, y if y < reach_h else reach_h)
        e.lo[t - e.n0], e.hi[t - e.n0] = best_l, best_h


def _tidy(line: str) -> str:
    """Drop the ``+ 0`` / ``- 0`` the templates leave (generated code is read when debugging)."""
    return re.sub(r" [-+] 0\b(?![.\d])", "", line)


def _at(e: _Entry, t: int) -> tuple[float, float]:
    return e.lo[t - e.n0], e.hi[t - e.n0]


def _value(e: _Entry, t: int) -> tuple[float, float]:
    """The entry's (lower, upper) at ``t`` from its children's current values: the definitions,
    one time point at a time (windows clipped at time 0, as offline)."""
    kind, node, cs = e.kind, e.node, e.children
    if kind == "const":
        v = math.inf if node.value else -math.inf
        return v, v
    if kind == "not":
        l_, h_ = _at(cs[0], t)
        return -h_, -l_
    if kind in ("and", "or"):
        pairs = [_at(c, t) for c in cs]
        f = min if kind == "and" else max
        return f(p[0] for p in pairs), f(p[1] for p in pairs)
    if kind == "implies":
        (al, ah), (bl, bh) = _at(cs[0], t), _at(cs[1], t)
        return max(-ah, bl), max(-al, bh)
    if kind == "iff":
        (al, ah), (bl, bh) = _at(cs[0], t), _at(cs[1], t)
        return min(max(-ah, bl), max(-bh, al)), min(max(-al, bh), max(-bl, ah))
    if kind == "next":
        return _at(cs[0], t + 1)
    if kind == "prev":
        return (math.inf, math.inf) if t == 0 else _at(cs[0], t - 1)
    if kind == "window":
        a, b = _interval(node)
        if isinstance(node, (ast.Always, ast.Eventually)):  # open: every materialised entry (then the tail)
            s0, s1 = t + a, (cs[0].n1 if b is None else t + b)
        else:
            s0, s1 = (0 if b is None else max(0, t - b)), t - a
        f = min if isinstance(node, (ast.Always, ast.Historically)) else max
        if s1 < s0:
            v = math.inf if f is min else -math.inf
            return v, v
        c = cs[0]
        return f(c.lo[s0 - c.n0: s1 - c.n0 + 1]), f(c.hi[s0 - c.n0: s1 - c.n0 + 1])
    if kind == "until":  # max over s in [t+a, t+b] of min(right(s), left over [t, s))
        a, b = _interval(node)
        left, right = cs
        if b is None:  # to the end of the materialised lists, which end in the untouched value
            b = min(left.n1 + 1, right.n1) - t
        out = []
        for side in (0, 1):
            best, reach = -math.inf, math.inf
            for s in range(t, t + b + 1):
                if s >= t + a:
                    r = (right.lo if side == 0 else right.hi)[s - right.n0]
                    term = r if r < reach else reach
                    best = term if term > best else best
                if s < t + b:
                    v = (left.lo if side == 0 else left.hi)[s - left.n0]
                    reach = v if v < reach else reach
            out.append(best)
        return out[0], out[1]
    if kind == "since":  # max over s in [t-b, t-a] of min(right(s), left over (s, t])
        a, b = _interval(node)
        left, right = cs
        first = 0 if b is None else max(0, t - b)
        out = []
        for side in (0, 1):
            best, reach = -math.inf, math.inf
            for s in range(t, first - 1, -1):
                if s <= t - a:
                    r = (right.lo if side == 0 else right.hi)[s - right.n0]
                    term = r if r < reach else reach
                    best = term if term > best else best
                if s > first:
                    v = (left.lo if side == 0 else left.hi)[s - left.n0]
                    reach = v if v < reach else reach
            out.append(best)
        return out[0], out[1]
    raise NotFloatPrefix(kind)


def _predicate_lines(predicates: list[ast.Predicate], index: dict[str, int], scale: dict[int, float]) -> list[str]:
    """Statements computing ``p{i}``, each predicate's value, from the sample ``s``."""
    lines: list[str] = []
    for i, p in enumerate(predicates):
        setup_l, left = expression_code(p.left, index, False, f"_l{i}_")
        setup_r, right = expression_code(p.right, index, False, f"_r{i}_")
        lines += setup_l + setup_r
        body = f"({left}) - ({right})" if p.op in (">=", ">") else f"({right}) - ({left})"
        if id(p) in scale:
            body = f"({body}) / {scale[id(p)]!r}"
        lines.append(f"p{i} = {body}")
    return lines


def _predicate_function(predicates: list[ast.Predicate], index: dict[str, int],
                        scale: dict[int, float], floats: bool = False) -> Callable[[list[float]], list[float]]:
    """``f(sample) -> [value of each predicate]``, or None where one is NaN (undefined): generated
    straight-line float code. ``floats``: a tuple instead, what the compiled step takes."""
    lines = _predicate_lines(predicates, index, scale)
    names = [f"p{i}" for i in range(len(predicates))]
    defined = " and ".join(f"{n} == {n}" for n in names) or "True"
    source = ("def predicate_values(s):\n" + "".join(f"    {line}\n" for line in lines)
              + f"    if not ({defined}):\n        return None\n"
              + (f"    return ({''.join(f'{n}, ' for n in names)})\n" if floats
                 else f"    return [{', '.join(names)}]\n"))
    env = {"inf": math.inf, "_pow": float_pow, "_div": float_div,
           **{f"_{k}": f for k, f in FLOAT_OPS.functions.items()}}
    run_generated(source, "<stlc prefix predicates>", env)
    return env["predicate_values"]
