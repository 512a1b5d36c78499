"""Raw syntax tree to checked, resolved tree: names, types, arities, intervals, recursion.

The checker collects every problem it finds (up to a limit) before raising one
``StlCheckError``, so a user sees all mistakes of a file at once. It resolves identifiers to
``Signal``/``Constant``/``Builtin``/``Ref`` nodes, expands definitions (keeping their names),
and turns interval bounds into integer ``Number`` nodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from . import ast
from ..bindings import Binding, BindingError, parse_source
from ..errors import Diagnostic, Span, StlCheckError, diagnostic_at
from ..nesting import deep

__all__ = ["SignalInfo", "Definition", "Spec", "CheckedModule", "check_module", "const_value"]

MAX_ERRORS = 50

FORMULA, NUMBER, BAD = "formula", "number", "bad"


@dataclass(frozen=True)
class SignalInfo:
    """A declared signal: its name, optional closed range and position in declaration order."""

    name: str
    index: int
    lower: float | None
    upper: float | None
    span: Span | None = field(default=None, compare=False)
    source: Binding | None = None  # ``from "TOPIC:FIELD"``: where a recording holds it

    @property
    def bounded(self) -> bool:
        return self.lower is not None and self.upper is not None


@dataclass(frozen=True)
class Definition:
    """A ``def``: its parameters, whether it is a formula or an expression, its raw body."""

    name: str
    params: tuple[str, ...]
    kind: str
    body: ast.Node
    span: Span | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Spec:
    """A checked ``spec``: its resolved formula and the file's signals, ready for the compiler."""

    name: str
    formula: ast.Node
    span: Span | None = field(default=None, compare=False)
    signals: tuple[SignalInfo, ...] = field(default=(), compare=False)
    filename: str = field(default="<string>", compare=False)


@dataclass(frozen=True)
class CheckedModule:
    signals: dict[str, SignalInfo]
    constants: dict[str, float]
    definitions: dict[str, Definition]
    specs: dict[str, Spec]
    #: resolved bodies of the definitions without parameters (names and calls replaced by nodes)
    resolved: dict[str, ast.Node] = field(default_factory=dict)


@dataclass(frozen=True)
class _Param(ast.Node):
    """A parameter of a definition checked on its own: a number of unknown value."""

    name: str


@dataclass(frozen=True)
class _Scope:
    params: dict[str, ast.Node]
    expanding: tuple[str, ...] = ()
    call_site: Span | None = None
    notes: tuple[str, ...] = ()


class _TooManyErrors(Exception):
    pass


def const_value(node: ast.Node, memo: dict[int, tuple[ast.Node, float | None]] | None = None) -> float | None:
    """The value of a resolved arithmetic expression that depends on no signal, else ``None``.

    ``memo`` (node identity -> (node, value); the node is kept so that its identity is not reused)
    makes repeated questions about sub-expressions cost nothing: the checker asks at every level.
    """
    if memo is not None:
        hit = memo.get(id(node))
        if hit is not None:
            return hit[1]
    value = _const_value(node, memo)
    if memo is not None:
        memo[id(node)] = (node, value)
    return value


def _const_value(node: ast.Node, memo) -> float | None:
    if isinstance(node, ast.Number):
        return node.value
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Ref):
        return const_value(node.body, memo)
    if isinstance(node, ast.Neg):
        v = const_value(node.operand, memo)
        return None if v is None else -v
    if isinstance(node, ast.BinOp):
        a, b = const_value(node.left, memo), const_value(node.right, memo)
        if a is None or b is None:
            return None
        try:
            return _apply_binop(node.op, a, b)
        except (ZeroDivisionError, OverflowError, ValueError):
            return None
    if isinstance(node, ast.Builtin):
        vals = [const_value(a, memo) for a in node.args]
        if any(v is None for v in vals):
            return None
        try:
            return _apply_builtin(node.func, vals)  # type: ignore[arg-type]
        except (ValueError, OverflowError):
            return None
    return None


def _apply_binop(op: str, a: float, b: float) -> float:
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "/":
        return a / b
    result = a ** b
    if isinstance(result, complex):
        raise ValueError("complex power")
    return float(result)


def _apply_builtin(func: str, vals: list[float]) -> float:
    if func == "abs":
        return abs(vals[0])
    if func == "min":
        return min(vals)
    if func == "max":
        return max(vals)
    if func == "hypot":
        return math.hypot(vals[0], vals[1])
    return float(getattr(math, func)(vals[0]))


def _describe(kind: str) -> str:
    return "a formula" if kind == FORMULA else "a number"


class _Reporting:
    """Reports problems with file, line, column and the expansion that led there."""


    def error(self, code: str, message: str, span: Span | None, scope: _Scope | None = None,
              notes: tuple[str, ...] = ()) -> None:
        if scope is not None and scope.call_site is not None:
            notes = notes + scope.notes
            span = scope.call_site
        if span is None:
            span = Span(self.filename, 1, 1, 1, 1)
        self.errors.append(diagnostic_at(code, message, span, self.text, notes))
        if len(self.errors) >= MAX_ERRORS:
            raise _TooManyErrors


    def const(self, node: ast.Node) -> float | None:
        """``const_value`` of ``node``, remembered for the whole check."""
        return const_value(node, self.const_memo)

    def _line_of(self, name: str) -> str:
        decl = self.decls.get(name)
        if decl is not None and decl.span is not None:
            return f"line {decl.span.line}"
        return "an earlier line"


class _Declarations:
    """Signals, constants and signal ranges: names declared once, constants folded."""


    def collect(self) -> None:
        index = 0
        for stmt in self.module.statements:
            names = stmt.names if isinstance(stmt, ast.SignalDecl) else (stmt.name,)  # type: ignore[attr-defined]
            for name in names:
                if name in ast.BUILTINS:
                    self.error("duplicate-name", f"'{name}' is a built-in function and cannot be redeclared", stmt.span)
                    continue
                if name in self.decls:
                    first = self.decls[name]
                    kind = _statement_kind(first)
                    self.error("duplicate-name", f"'{name}' is already declared ({kind} at {self._line_of(name)})",
                               stmt.span)
                    continue
                self.decls[name] = stmt
                if isinstance(stmt, ast.SignalDecl):
                    self.signals[name] = SignalInfo(name, index, None, None, stmt.span, self.source(stmt, name))
                    index += 1
            if isinstance(stmt, ast.DefDecl):
                seen: set[str] = set()
                for p in stmt.params:
                    if p in seen:
                        self.error("duplicate-name", f"parameter '{p}' of '{stmt.name}' is given twice", stmt.span)
                    if p in ast.BUILTINS:
                        self.error("duplicate-name", f"parameter '{p}' of '{stmt.name}' hides the built-in function",
                                   stmt.span)
                    seen.add(p)


    def source(self, stmt: ast.SignalDecl, name: str) -> Binding | None:
        """The binding of ``from "TOPIC[:FIELD]"`` for ``name``; a malformed one is an error at the string."""
        if stmt.source is None:
            return None
        span = stmt.source_span or stmt.span
        try:
            binding = parse_source(name, stmt.source, span.file, span.line, span.column)
        except BindingError as exc:
            if name == stmt.names[0]:
                self.error("binding", str(exc), span)
            return None
        if binding.path is not None and len(stmt.names) > 1:
            if name == stmt.names[0]:
                self.error("binding", f"'{stmt.source}' names one field, but {len(stmt.names)} signals are declared "
                           "here; declare each signal with its own field, or name only the topic (each signal then "
                           "reads the field named like it)", span)
            return None
        return binding

    def signal_range(self, stmt: ast.SignalDecl) -> None:
        assert stmt.bounds is not None
        values = []
        for bound in stmt.bounds:
            node, kind = self.expr(bound, _Scope({}))
            values.append(self.require_constant(node, kind, bound, "a signal range bound"))
        lo, hi = values
        if lo is not None and hi is not None:
            if lo > hi:
                self.error("range", f"empty signal range [{_fmt_num(lo)}, {_fmt_num(hi)}]: the lower bound is above "
                           "the upper bound", stmt.bounds[0].span)
                return
            for name in stmt.names:
                info = self.signals.get(name)
                if info is not None and self.decls.get(name) is stmt:
                    self.signals[name] = replace(info, lower=lo, upper=hi)


    def require_constant(self, node: ast.Node, kind: str, raw: ast.Node, what: str,
                         scope: _Scope | None = None) -> float | None:
        if kind == BAD:
            return None
        if kind == FORMULA:
            self.error("type", f"{what} must be a number, but this is a formula", raw.span, scope)
            return None
        depends = _first_dependency(node)
        if depends is not None:
            self.error("not-constant", f"{what} must be a constant expression, but it depends on {depends}",
                       raw.span, scope)
            return None
        value = self.const(node)
        if value is None or not math.isfinite(value):
            self.error("not-constant", f"{what} does not evaluate to a finite number", raw.span, scope)
            return None
        return value


    def constant(self, name: str, chain: tuple[str, ...] = ()) -> float | None:
        state = self.const_state.get(name)
        if state == "done":
            return self.constants.get(name)
        if state == "busy":
            return None
        stmt = self.decls[name]
        assert isinstance(stmt, ast.ConstDecl)
        self.const_state[name] = "busy"
        node, kind = self.expr(stmt.value, _Scope({}, expanding=chain + (name,)))
        value = self.require_constant(node, kind, stmt.value, f"the value of constant '{name}'")
        self.const_state[name] = "done"
        if value is not None:
            self.constants[name] = value
        return value


class _Names:
    """Names and calls: definitions checked once on their own, instantiated per argument tuple, recursion refused."""


    def definition_kind(self, name: str, use_span: Span | None, scope: _Scope | None = None) -> str:
        """Check a definition on its own (parameters unknown) once; its kind, or BAD."""
        state = self.def_state.get(name)
        if state == "done":
            return self.def_kind[name]
        stmt = self.decls[name]
        if state == "busy":
            chain = " -> ".join((scope.expanding if scope else ()) + (name,))
            self.error("recursion", f"recursive definition: {chain}", use_span)
            return BAD
        self.def_state[name] = "busy"
        if isinstance(stmt, ast.DefDecl):
            params = {p: _Param(p, span=stmt.span) for p in stmt.params}
            n_before = len(self.errors)
            chain = (scope.expanding if scope else ()) + (name,)
            _, kind = self.expr(stmt.body, _Scope(params, expanding=chain))
            if len(self.errors) > n_before:
                kind = BAD
        else:
            assert isinstance(stmt, ast.SpecDecl)
            _, kind = self.spec_formula(name)
        self.def_state[name] = "done"
        self.def_kind[name] = kind
        return kind


    def spec_formula(self, name: str) -> tuple[ast.Node, str]:
        key = (name, ())
        if key in self.instances:
            return self.instances[key]
        stmt = self.decls[name]
        assert isinstance(stmt, ast.SpecDecl)
        was = self.def_state.get(name)
        self.def_state[name] = "busy"
        node, kind = self.expr(stmt.formula, _Scope({}, expanding=(name,)))
        if kind == NUMBER:
            self.error("type", f"spec '{name}' must be a formula, but its body is an arithmetic expression "
                       "(compare it with a threshold, e.g. 'x > 0')", stmt.formula.span)
            kind = BAD
        self.def_state[name] = was if was is not None else "done"
        self.def_kind.setdefault(name, kind)
        self.instances[key] = (node, kind)
        return node, kind


    def _all_names(self, scope: _Scope) -> list[str]:
        return list(scope.params) + list(self.decls) + list(ast.BUILTINS)


    def _unknown(self, name: str, span: Span | None, scope: _Scope) -> tuple[ast.Node, str]:
        import difflib  # for a misspelt name only

        close = difflib.get_close_matches(name, self._all_names(scope), n=1, cutoff=0.6)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        if name == "inf":
            hint = "; 'inf' stands only as an interval's upper bound, as in always[2, inf)"
        self.error("unknown-name", f"unknown name '{name}'{hint}", span, scope)
        return ast.BoolConst(False, span=span), BAD


    def _Name(self, node: ast.Name, scope: _Scope):
        name = node.name
        if name in scope.params:
            return scope.params[name], NUMBER
        if name in ast.BUILTINS:
            self.error("arity", f"built-in function '{name}' needs arguments, e.g. {name}(x)", node.span, scope)
            return node, BAD
        decl = self.decls.get(name)
        if decl is None:
            return self._unknown(name, node.span, scope)
        if isinstance(decl, ast.SignalDecl):
            return ast.Signal(name, span=node.span), NUMBER
        if isinstance(decl, ast.ConstDecl):
            if name in scope.expanding or self.const_state.get(name) == "busy":
                chain = " -> ".join(scope.expanding + (name,))
                self.error("recursion", f"recursive constant: {chain}", node.span, scope)
                return node, BAD
            value = self.constant(name, scope.expanding)
            if value is None:
                return node, BAD
            return ast.Constant(name, value, span=node.span), NUMBER
        return self.instantiate(name, (), node.span, scope)


    def _Call(self, node: ast.Call, scope: _Scope):
        name = node.name
        if name in scope.params:
            self.error("type", f"parameter '{name}' is a number, not a function", node.span, scope)
            return node, BAD
        if name in ast.BUILTINS:
            arity = ast.BUILTINS[name]
            args = []
            for i, a in enumerate(node.args):
                res = self.number(a, scope, f"argument {i + 1} of '{name}'")
                args.append(res)
            if arity is not None and len(node.args) != arity:
                self.error("arity", f"'{name}' takes {_plural(arity, 'argument')}, {len(node.args)} given",
                           node.span, scope)
                return node, BAD
            if arity is None and len(node.args) < 2:
                self.error("arity", f"'{name}' takes at least 2 arguments, {len(node.args)} given", node.span, scope)
                return node, BAD
            if any(a is None for a in args):
                return node, BAD
            result = ast.Builtin(name, tuple(args), span=node.span)  # type: ignore[arg-type]
            if not self._check_domain(result, scope):
                return node, BAD
            if all(self.const(a) is not None for a in args):
                value = self.const(result)
                if value is None or not math.isfinite(value):
                    self.error("number", f"'{name}' of these constants does not evaluate to a finite number",
                               node.span, scope)
                    return node, BAD
            return result, NUMBER
        decl = self.decls.get(name)
        if decl is None:
            return self._unknown(name, node.span, scope)
        if isinstance(decl, (ast.SignalDecl, ast.ConstDecl)):
            what = "a signal" if isinstance(decl, ast.SignalDecl) else "a constant"
            self.error("type", f"'{name}' is {what}, not a definition with parameters", node.span, scope)
            return node, BAD
        args = []
        for i, a in enumerate(node.args):
            res = self.number(a, scope, f"argument {i + 1} of '{name}'")
            args.append(res)
        if any(a is None for a in args):
            return node, BAD
        return self.instantiate(name, tuple(args), node.span, scope)  # type: ignore[arg-type]


    def instantiate(self, name: str, args: tuple[ast.Node, ...], span: Span | None, scope: _Scope):
        decl = self.decls[name]
        params = decl.params if isinstance(decl, ast.DefDecl) else ()
        if len(args) != len(params):
            plist = f" ({', '.join(params)})" if params else ""
            given = "none" if not args else str(len(args))
            self.error("arity", f"'{name}' takes {_plural(len(params), 'argument')}{plist}, {given} given",
                       span, scope)
            return ast.Name(name, span=span), BAD
        if name in scope.expanding:
            chain = " -> ".join(scope.expanding + (name,))
            self.error("recursion", f"recursive definition: {chain}", span, scope)
            return ast.Name(name, span=span), BAD
        kind = self.definition_kind(name, span, scope)
        if kind == BAD:
            return ast.Name(name, span=span), BAD
        if isinstance(decl, ast.SpecDecl):
            body, kind = self.spec_formula(name)
            return ast.Ref(name, (), body, span=span), kind
        key = (name, args)
        if key not in self.instances and not any(isinstance(a, _Param) for a in ast_walk_args(args)):
            inner = _Scope(
                dict(zip(params, args)),
                expanding=scope.expanding + (name,),
                call_site=scope.call_site or span,
                notes=scope.notes + (f"in the expansion of '{name}' (defined at {self._line_of(name)})",),
            )
            n_before = len(self.errors)
            body, kind = self.expr(decl.body, inner)
            self.instances[key] = (body, kind if len(self.errors) == n_before else BAD)
        elif key not in self.instances:
            # Inside a definition checked on its own: arguments are unknown numbers. The same call
            # expands the same way (its errors, if any, were reported the first time), so it is
            # expanded once: definitions that call each other twice cost their text, not 2^depth.
            if key not in self.param_instances:
                inner = _Scope(dict(zip(params, args)), expanding=scope.expanding + (name,),
                               call_site=scope.call_site, notes=scope.notes)
                self.param_instances[key] = self.expr(decl.body, inner)
            body, kind = self.param_instances[key]
            return ast.Ref(name, args, body, span=span), kind
        body, kind = self.instances[key]
        return ast.Ref(name, args, body, span=span), kind


class _Arithmetic:
    """Arithmetic: numbers, operators, built-in functions and their constant domains."""


    def expr(self, node: ast.Node, scope: _Scope) -> tuple[ast.Node, str]:
        method = getattr(self, "_" + type(node).__name__)
        return method(node, scope)


    def formula(self, node: ast.Node, scope: _Scope, where: str) -> ast.Node | None:
        res, kind = self.expr(node, scope)
        if kind == NUMBER:
            self.error("type", f"{where} must be a formula, but this is an arithmetic expression "
                       "(compare it with a threshold, e.g. 'x > 0')", node.span, scope)
            return None
        return res if kind == FORMULA else None


    def number(self, node: ast.Node, scope: _Scope, where: str) -> ast.Node | None:
        res, kind = self.expr(node, scope)
        if kind == FORMULA:
            self.error("type", f"{where} must be a number, but this is a formula", node.span, scope)
            return None
        return res if kind == NUMBER else None


    def _Number(self, node: ast.Number, scope: _Scope):
        if not math.isfinite(node.value):
            self.error("number", f"the number {node.text} is too large: numbers must be finite (at most about "
                       "1.8e308)", node.span, scope)
            return node, BAD
        if node.text and node.text.isdigit() and int(node.text) > 2**53:
            self.error("number", f"the integer {node.text} is above 2^53 = 9007199254740992 and cannot be "
                       "represented exactly; write it with a decimal point or an exponent if an approximation "
                       "is meant", node.span, scope)
            return node, BAD
        return node, NUMBER


    def _BoolConst(self, node: ast.BoolConst, scope: _Scope):
        return node, FORMULA


    def _Neg(self, node: ast.Neg, scope: _Scope):
        operand = self.number(node.operand, scope, "the operand of unary '-'")
        if operand is None:
            return node, BAD
        return ast.Neg(operand, span=node.span), NUMBER


    def _BinOp(self, node: ast.BinOp, scope: _Scope):
        left = self.number(node.left, scope, f"the left operand of '{node.op}'")
        right = self.number(node.right, scope, f"the right operand of '{node.op}'")
        if left is None or right is None:
            return node, BAD
        if node.op == "/" and self.const(right) == 0.0:
            self.error("division-by-zero", "division by zero: the divisor is a constant equal to 0",
                       node.right.span, scope)
            return node, BAD
        if node.op == "^":
            base, exponent = self.const(left), self.const(right)
            if base == 0.0 and exponent is not None and exponent < 0:
                self.error("division-by-zero", "0 raised to a negative power", node.span, scope)
                return node, BAD
        result = ast.BinOp(node.op, left, right, span=node.span)
        if self.const(left) is not None and self.const(right) is not None:
            value = self.const(result)
            if value is None or not math.isfinite(value):
                self.error("number", "this constant expression does not evaluate to a finite number",
                           node.span, scope)
                return node, BAD
        return result, NUMBER


    def _check_domain(self, node: ast.Builtin, scope: _Scope) -> bool:
        """False (and an error) for sqrt or log of a constant outside their domain."""
        if node.func in ("sqrt", "log"):
            v = self.const(node.args[0])
            if v is not None and (v < 0 or (node.func == "log" and v == 0)):
                self.error("domain", f"'{node.func}' of the constant {_fmt_num(v)} is undefined", node.span, scope)
                return False
        return True


    def _Param(self, node, scope):
        return node, NUMBER


class _Formulas:
    """Formulas: Boolean and temporal operators, and their intervals (whole, non-negative steps)."""


    def _Predicate(self, node: ast.Predicate, scope: _Scope):
        left = self.number(node.left, scope, f"the left side of '{node.op}'")
        right = self.number(node.right, scope, f"the right side of '{node.op}'")
        if left is None or right is None:
            return node, BAD
        return ast.Predicate(left, node.op, right, span=node.span), FORMULA


    def _Not(self, node: ast.Not, scope: _Scope):
        operand = self.formula(node.operand, scope, "the operand of 'not'")
        return (ast.Not(operand, span=node.span), FORMULA) if operand is not None else (node, BAD)


    def _nary(self, node, scope: _Scope, word: str):
        ops = [self.formula(o, scope, f"each operand of '{word}'") for o in node.operands]
        if any(o is None for o in ops):
            return node, BAD
        return type(node)(tuple(ops), span=node.span), FORMULA


    def _And(self, node: ast.And, scope: _Scope):
        return self._nary(node, scope, "and")


    def _Or(self, node: ast.Or, scope: _Scope):
        return self._nary(node, scope, "or")


    def _binary(self, node, scope: _Scope, word: str):
        left = self.formula(node.left, scope, f"the left side of '{word}'")
        right = self.formula(node.right, scope, f"the right side of '{word}'")
        if left is None or right is None:
            return node, BAD
        return type(node)(left, right, span=node.span), FORMULA


    def _Implies(self, node: ast.Implies, scope: _Scope):
        return self._binary(node, scope, "->")


    def _Iff(self, node: ast.Iff, scope: _Scope):
        return self._binary(node, scope, "<->")


    def interval(self, interval: ast.Interval | None, word: str, future: bool, span: Span | None,
                 scope: _Scope) -> ast.Interval | None | bool:
        """The resolved interval; ``False`` on error. No interval, or ``[a, inf)``, is unbounded
        (``end`` None): a future one reaches to the end of a finite trace, a past one to its start."""
        if interval is None:
            return ast.Interval(ast.Number(0.0, "0"), None, span=span)
        if isinstance(interval.start, ast.Duration) or isinstance(interval.end, ast.Duration):
            return self.interval_seconds(interval, word, scope)
        bounds: list[int | None] = []
        unknown = False
        for which, raw in (("lower", interval.start), ("upper", interval.end)):
            if raw is None:
                bounds.append(None)
                continue
            res, kind = self.expr(raw, scope)
            if kind == NUMBER and _has_param(res):
                unknown = True
                bounds.append(None)
                continue
            value = self.require_constant(res, kind, raw, f"the {which} bound of '{word}'", scope)
            if value is None:
                return False
            if value != math.floor(value):
                self.error("interval", f"the {which} bound of '{word}' is {_fmt_num(value)}, not a whole number of "
                           "steps", raw.span, scope)
                return False
            if value < 0:
                self.error("interval", f"the {which} bound of '{word}' is negative ({_fmt_num(value)}); intervals "
                           "count steps from now, 0 <= a <= b", raw.span, scope)
                return False
            bounds.append(int(value))
        lo, hi = bounds
        if lo is not None and hi is not None and lo > hi:
            self.error("interval", f"empty interval [{lo}, {hi}] of '{word}': the lower bound is above the upper "
                       "bound", interval.span, scope)
            return False
        if unknown:
            return interval
        end = None if hi is None else ast.Number(float(hi), str(hi))
        return ast.Interval(ast.Number(float(lo), str(lo)), end, span=interval.span)


    def interval_seconds(self, interval: ast.Interval, word: str, scope: _Scope) -> ast.Interval | bool:
        """An interval in seconds (``[0, 2s]``, ``[500ms, inf)``): both bounds durations (a bare 0 is
        0 s); it becomes steps when a sampling period is known (``parse.timing``)."""
        seconds: list[float | None] = []
        for which, raw in (("lower", interval.start), ("upper", interval.end)):
            if raw is None:
                seconds.append(None)
            elif isinstance(raw, ast.Duration):
                if not math.isfinite(raw.seconds):
                    self.error("number", f"the {which} bound of '{word}' ({raw.text}) is too large", raw.span, scope)
                    return False
                seconds.append(raw.seconds)
            elif isinstance(raw, ast.Number) and raw.value == 0:
                seconds.append(0.0)
            else:
                self.error("interval", f"the interval of '{word}' mixes steps and seconds: write both bounds with a "
                           "unit (us, ms, s, min), as in [0, 2s] or [500ms, 1.5s], or neither", raw.span, scope)
                return False
        lo, hi = seconds
        assert lo is not None
        if hi is not None and lo > hi:
            self.error("interval", f"empty interval [{_fmt_num(lo)} s, {_fmt_num(hi)} s] of '{word}': the lower bound "
                       "is above the upper bound", interval.span, scope)
            return False
        start = interval.start if isinstance(interval.start, ast.Duration) else ast.Duration(0.0, "0s")
        return ast.Interval(start, interval.end, span=interval.span)

    def _Duration(self, node: ast.Duration, scope: _Scope):
        self.error("type", f"a duration ({node.text}) stands only as an interval bound, as in always[0, 2s]",
                   node.span, scope)
        return node, BAD

    def _unary_temporal(self, node, scope: _Scope, word: str, future: bool):
        interval = self.interval(node.interval, word, future, node.span, scope)
        operand = self.formula(node.operand, scope, f"the operand of '{word}'")
        if interval is False or operand is None:
            return node, BAD
        return type(node)(interval, operand, span=node.span), FORMULA


    def _Always(self, node, scope):
        return self._unary_temporal(node, scope, "always", True)


    def _Eventually(self, node, scope):
        return self._unary_temporal(node, scope, "eventually", True)


    def _Historically(self, node, scope):
        return self._unary_temporal(node, scope, "historically", False)


    def _Once(self, node, scope):
        return self._unary_temporal(node, scope, "once", False)


    def _step(self, node, scope, word):
        operand = self.formula(node.operand, scope, f"the operand of '{word}'")
        return (type(node)(operand, span=node.span), FORMULA) if operand is not None else (node, BAD)


    def _Next(self, node, scope):
        return self._step(node, scope, "next")


    def _Prev(self, node, scope):
        return self._step(node, scope, "prev")


    def _binary_temporal(self, node, scope: _Scope, word: str, future: bool):
        interval = self.interval(node.interval, word, future, node.span, scope)
        left = self.formula(node.left, scope, f"the left side of '{word}'")
        right = self.formula(node.right, scope, f"the right side of '{word}'")
        if interval is False or left is None or right is None:
            return node, BAD
        return type(node)(interval, left, right, span=node.span), FORMULA


    def _Until(self, node, scope):
        return self._binary_temporal(node, scope, "until", True)


    def _Since(self, node, scope):
        return self._binary_temporal(node, scope, "since", False)


class _Checker(_Reporting, _Declarations, _Names, _Arithmetic, _Formulas):
    """Checks a module and resolves it: each base class holds one job; this one the state and the order."""

    def __init__(self, module: ast.Module, text: str, filename: str):
        self.module = module
        self.text = text
        self.filename = filename
        self.errors: list[Diagnostic] = []
        self.decls: dict[str, ast.Node] = {}
        self.signals: dict[str, SignalInfo] = {}
        self.constants: dict[str, float] = {}
        self.const_state: dict[str, str] = {}
        self.def_state: dict[str, str] = {}
        self.def_kind: dict[str, str] = {}
        self.instances: dict[tuple[str, tuple[ast.Node, ...]], tuple[ast.Node, str]] = {}
        self.param_instances: dict[tuple[str, tuple[ast.Node, ...]], tuple[ast.Node, str]] = {}
        self.const_memo: dict[int, tuple[ast.Node, float | None]] = {}


    def check(self) -> CheckedModule:
        self.collect()
        for stmt in self.module.statements:
            if isinstance(stmt, ast.ConstDecl) and self.decls.get(stmt.name) is stmt:
                self.constant(stmt.name)
        for stmt in self.module.statements:
            if isinstance(stmt, ast.SignalDecl) and stmt.bounds is not None:
                self.signal_range(stmt)
        definitions: dict[str, Definition] = {}
        for stmt in self.module.statements:
            if isinstance(stmt, ast.DefDecl) and self.decls.get(stmt.name) is stmt:
                kind = self.definition_kind(stmt.name, stmt.span)
                if kind != BAD:
                    kind_name = "formula" if kind == FORMULA else "expression"
                    definitions[stmt.name] = Definition(stmt.name, stmt.params, kind_name, stmt.body, stmt.span)
        specs: dict[str, Spec] = {}
        signals = tuple(self.signals.values())
        for stmt in self.module.statements:
            if isinstance(stmt, ast.SpecDecl) and self.decls.get(stmt.name) is stmt:
                node, kind = self.spec_formula(stmt.name)
                if kind == FORMULA:
                    specs[stmt.name] = Spec(stmt.name, node, stmt.span, signals, self.filename)
        resolved: dict[str, ast.Node] = {}
        for name, definition in definitions.items():
            if not definition.params:
                body, kind = self.instantiate(name, (), definition.span, _Scope({}))
                if kind != BAD and isinstance(body, ast.Ref):
                    resolved[name] = body.body
        return CheckedModule(dict(self.signals), dict(self.constants), definitions, specs, resolved)


def ast_walk_args(args: tuple[ast.Node, ...]):
    for a in args:
        yield from ast.walk(a)


def _has_param(node: ast.Node) -> bool:
    return any(isinstance(n, _Param) for n in ast.walk(node))


def _first_dependency(node: ast.Node) -> str | None:
    for n in ast.walk(node):
        if isinstance(n, ast.Signal):
            return f"signal '{n.name}'"
    return None


def _statement_kind(stmt: ast.Node) -> str:
    return {ast.SignalDecl: "a signal", ast.ConstDecl: "a constant", ast.DefDecl: "a definition",
            ast.SpecDecl: "a spec"}[type(stmt)]


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _fmt_num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(v)


@deep
def check_module(module: ast.Module, text: str, filename: str) -> CheckedModule:
    """Check and resolve ``module``; raise ``StlCheckError`` listing every problem found."""
    checker = _Checker(module, text, filename)
    try:
        result = checker.check()
    except _TooManyErrors:
        result = None
    if checker.errors:
        errors = sorted(checker.errors, key=lambda d: (d.line, d.column))
        raise StlCheckError(_dedupe(errors))
    assert result is not None
    return result


def _dedupe(errors: list[Diagnostic]) -> list[Diagnostic]:
    seen = set()
    out = []
    for d in errors:
        key = (d.line, d.column, d.message)
        if key not in seen:
            seen.add(key)
            out.append(d)
    return out
