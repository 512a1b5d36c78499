"""Scenario files: what a synthesis run needs besides the STL spec (a TOML file next to it).

A scenario fixes the dynamics, the initial-state distribution, the random circular obstacles and
the barrier functions with their rate alpha, the CBF cost weights, lambda, the disturbance, the
MPC settings, the solver's effort and the scene drawn in recordings. Every key is documented in
docs/synthesis.md; ``specs/cs1.toml`` and ``specs/cs2.toml`` are the seed paper's case studies.
Unknown keys and wrong types are errors naming the file, line and key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import Diagnostic, StlScenarioError

__all__ = ["Scenario", "Obstacle", "SolverSettings", "MilpSettings", "load_scenario", "StlScenarioError"]


@dataclass(frozen=True)
class Obstacle:
    """A random circle: centre ``center + spread * U`` (U uniform in [0, 1] per axis), radius ``radius``."""

    center: tuple[float, float]
    spread: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class SolverSettings:
    """The reference solver's effort (see docs/synthesis.md for what each buys)."""

    starts: int = 16
    iterations_first: int = 50
    iterations: int = 10
    rescue_starts: int = 64
    rescue_iterations: int = 40
    learning_rate: float = 0.15
    margin: float = 0.0  # predicates tightened by this much while planning (predicate units)
    patience: int = 0  # stop an episode's solve after this many iterations without gain (0: never)
    #: seed the first solve (and rescues) with an exact MILP plan: "auto" where the model is linear and
    #: every predicate affine (method direct), "on" (an error where it cannot), "off"
    milp_guess: str = "auto"
    milp_guess_seconds: float = 30.0  # the time limit of an exact seed, the budget of a linearised one (seconds)
    #: seconds each gradient ascent (a first solve, a rescue) may run before it stops with its best
    #: plan so far (0: no limit); the summary counts the ascents it cut
    time_limit: float = 0.0
    #: the margin stage of method direct: raise each satisfying plan's worst-case margin (standard
    #: robustness) by linear programs around it, keep a plan while the episode follows it, and
    #: run the MILP seed only where the cheap solve fails: "auto" where the predicates are affine,
    #: "on" (an error where they are not), "off" (every step re-planned, the seed first: the paper's)
    refine: str = "auto"


@dataclass(frozen=True)
class MilpSettings:
    """Method ``milp``'s solver: a cvxpy MILP solver by name, its time limit (seconds) per solve,
    its relative optimality gap, and the encoding (``fewer`` binaries, or the classic ``bigm``)."""

    solver: str = "HIGHS"
    time_limit: float = 300.0
    gap: float = 1e-4
    encoding: str = "fewer"


@dataclass(frozen=True)
class Scenario:
    path: str
    name: str
    spec: str | None = None
    #: what ``stlc synth`` runs without --method: "rnn" (the pipeline, its dataset made by
    #: ``reference``) or a method's episodes; None (the key not given) is the pipeline
    method: str | None = None
    reference: str | None = None  #: the method that makes plans where ``method`` is "rnn" or not given
    semantics: str = "agm"
    #: the planning objective's predicates divided by their largest magnitude over the declared
    #: signal ranges (AGM expects predicates in [-1, 1]); the standard robustness stays in the spec's units
    normalize: bool = False
    dynamics: str | None = None
    dynamics_options: dict[str, Any] = field(default_factory=dict)
    lam: float = 0.0
    initial: dict[str, tuple[float, float]] = field(default_factory=dict)
    obstacles: tuple[Obstacle, ...] = ()
    barriers: tuple[str, ...] = ()
    alpha: float = 0.7
    weights: tuple[float, ...] | None = None
    cbf_margin: float = 0.0
    disturbance: dict[str, tuple[float, float]] = field(default_factory=dict)
    h_p: int | None = None  #: [mpc] h_p; None: from the spec (``reference.auto_h_p``)
    solver: SolverSettings = SolverSettings()
    milp: MilpSettings = MilpSettings()
    #: state or control name -> (low, high): hard bounds while planning (method milp) and on the control box
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: [cost] Q and R: a diagonal (n numbers) or a matrix (n rows), symmetric positive semidefinite
    cost_q: tuple | None = None
    cost_r: tuple | None = None
    scene: dict[str, Any] = field(default_factory=dict)
    text: str = ""

    @property
    def planner_method(self) -> str:
        """The method that plans episodes and datasets: ``method``, or ``reference`` (default
        direct) where ``method`` is the pipeline or not given."""
        if self.method is None or self.method == "rnn":
            return self.reference or "direct"
        return self.method

    def where(self, table: str, key: str) -> tuple[int, int]:
        """The line and column where ``key`` is set in ``[table]`` (1, 1 when unknown)."""
        return _line_of(self.text, table, key) if self.text else (1, 1)

    def as_json(self) -> dict[str, Any]:
        """The scene and settings as the JSON the recorder attaches (docs/mcap.md)."""
        out = {"name": self.name, **self.scene}
        out["settings"] = {"method": self.planner_method, "semantics": self.semantics, "dynamics": self.dynamics,
                           "lambda": self.lam, "alpha": self.alpha, "barriers": list(self.barriers),
                           "h_p": "auto" if self.h_p is None else self.h_p, "cbf_margin": self.cbf_margin}
        return out


def _line_of(text: str, table: str, key: str) -> tuple[int, int]:
    """Where ``key`` is set in ``[table]`` (best effort: the first such line after the header)."""
    lines = text.splitlines()
    start = 0
    if table:
        for i, line in enumerate(lines):
            if re.match(rf"\s*\[+\s*{re.escape(table)}\s*\]+", line):
                start = i
                break
    for i in range(start, len(lines)):
        m = re.match(rf"(\s*){re.escape(key)}\s*=", lines[i])
        if m:
            return i + 1, len(m.group(1)) + 1
    return start + 1, 1


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario file."""
    name = os.fspath(path)
    try:
        text = Path(name).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StlScenarioError(Diagnostic("file", "no such scenario file", name, 1, 1)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StlScenarioError(Diagnostic("file", f"cannot read the scenario: {exc}", name, 1, 1)) from None
    return loads_scenario(text, name)


# ----------------------------------------------------------------------------- validation, table-driven


class _Reader:
    """Reads one scenario text: every value checked with the file, line and key of an error."""

    def __init__(self, text: str, name: str):
        self.text, self.name = text, name

    def fail(self, table: str, key: str, message: str) -> StlScenarioError:
        line, col = _line_of(self.text, table, key)
        where = f"{table}.{key}" if table else key
        return StlScenarioError(Diagnostic("scenario", f"'{where}': {message}", self.name, line, col))

    def typed(self, table: str, key: str, value: Any, kind: type | tuple[type, ...]) -> Any:
        bad_bool = isinstance(value, bool) and kind is not bool
        if not isinstance(value, kind) or bad_bool:
            raise self.fail(table, key, f"expected {_type_name(kind)}, got {value!r}")
        return value

    def pair(self, table: str, key: str, value: Any, ordered: bool = True) -> tuple[float, float]:
        what = "[low, high]" if ordered else "[x, y]"
        if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
            raise self.fail(table, key, f"expected {what} (two numbers), got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise self.fail(table, key, f"expected finite numbers, got [{lo}, {hi}]")
        if ordered and not lo <= hi:
            raise self.fail(table, key, f"expected finite low <= high, got [{lo}, {hi}]")
        return lo, hi


# A field reader: (reader, table, key, value) -> the dataclass value, raising with the place.
FieldRead = Callable[[_Reader, str, str, Any], Any]


def _text(r: _Reader, table: str, key: str, v: Any) -> str:
    return r.typed(table, key, v, str)


def _number(low: float | None = None, high: float | None = None, *, strictly: bool = False) -> FieldRead:
    def read(r: _Reader, table: str, key: str, v: Any) -> float:
        x = float(r.typed(table, key, v, (int, float)))
        if not math.isfinite(x):  # TOML has nan and inf
            raise r.fail(table, key, f"expected a finite number, got {v!r}")
        if low is not None and high is not None and not low <= x <= high:
            raise r.fail(table, key, f"expected a number in [{low:g}, {high:g}], got {x}")
        if low is not None and (x <= low if strictly else x < low):
            raise r.fail(table, key, f"expected a positive number, got {v!r}" if strictly
                         else f"expected a number >= {low:g}, got {x}")
        return x
    return read


def _integer(low: int, high: int) -> FieldRead:
    """An integer in ``[low, high]``: every integer of a scenario sizes an allocation or a loop, so
    each has a limit, checked with the rest of the scenario before any work."""
    def read(r: _Reader, table: str, key: str, v: Any) -> int:
        n = r.typed(table, key, v, int)
        if n < low:
            raise r.fail(table, key, f"expected a positive number, got {v!r}" if low > 0
                         else f"expected an integer >= {low}, got {n}")
        if n > high:
            raise r.fail(table, key, f"{n:,} is more than the limit of {high:,}")
        return n
    return read


#: The limits of the scenario's integers (see docs/synthesis.md): far above any useful setting,
#: low enough that the arrays they size fit in memory.
INTEGER_LIMITS = {"starts": 4096, "rescue_starts": 4096, "iterations_first": 100_000, "iterations": 100_000,
                  "rescue_iterations": 100_000, "patience": 100_000, "h_p": 10_000}
#: The largest magnitude of a model's numbers (control bounds, A and B, initial states, disturbances)
#: and of its sampling period: past them the solvers' arithmetic overflows (1e300 squared is inf).
MAGNITUDE_LIMIT = 1e9
DT_LIMIT = 1e6


def _magnitude(r: _Reader, table: str, key: str, values: list[float]) -> None:
    big = next((x for x in values if abs(x) > MAGNITUDE_LIMIT), None)
    if big is not None:
        raise r.fail(table, key, f"{big:g} is beyond the limit of +-{MAGNITUDE_LIMIT:g} on a model's numbers "
                     "(choose other units)")


def _choice(names: Callable[[], tuple[str, ...]], quoted: bool = False) -> FieldRead:
    def read(r: _Reader, table: str, key: str, v: Any) -> str:
        value, known = r.typed(table, key, v, str), names()
        if value not in known:
            expected = " or ".join(f"'{n}'" for n in known) if quoted else f"one of {', '.join(known)}"
            raise r.fail(table, key, f"expected {expected}, got '{value}'")
        return value
    return read


def _weights(r: _Reader, table: str, key: str, v: Any) -> tuple[float, ...]:
    r.typed(table, key, v, list)
    if not all(_is_number(w) and 0 < w < math.inf for w in v):
        raise r.fail(table, key, f"expected positive numbers, got {v!r}")
    return tuple(float(w) for w in v)


def _barrier_names(r: _Reader, table: str, key: str, v: Any) -> tuple[str, ...]:
    r.typed(table, key, v, list)
    if not all(isinstance(b, str) for b in v):
        raise r.fail(table, key, "expected names of expression definitions of the spec, e.g. [\"safe_disc\"]")
    return tuple(v)


def _any(kind: type | tuple[type, ...]) -> FieldRead:
    return lambda r, table, key, v: r.typed(table, key, v, kind)


def _box(r: _Reader, table: str, key: str, v: Any, what: str) -> list[float]:
    if not (isinstance(v, list) and len(v) == 4 and all(_is_number(x) and math.isfinite(x) for x in v)
            and v[0] < v[1] and v[2] < v[3]):
        raise r.fail(table, key, f"{what}: expected [x_low, x_high, y_low, y_high] (four finite numbers, lows "
                     f"below highs), got {v!r}")
    return [float(x) for x in v]


def _workspace(r: _Reader, table: str, key: str, v: Any) -> list[float]:
    return _box(r, table, key, v, "the workspace")


def _regions(r: _Reader, table: str, key: str, v: Any) -> list[dict[str, Any]]:
    """Boxes drawn in recordings and plots: ``{ name = "A", box = [...], kind = "goal" | "obstacle" }``."""
    r.typed(table, key, v, list)
    out = []
    for i, region in enumerate(v):
        what = f"region {i + 1}"
        if not isinstance(region, dict):
            raise r.fail(table, key, f"{what}: expected a table {{ name = ..., box = [...], kind = ... }}")
        unknown = set(region) - {"name", "box", "kind"}
        if unknown:
            raise r.fail(table, key, f"{what}: unknown key '{sorted(unknown)[0]}'; expected name, box, kind")
        if not isinstance(region.get("name", ""), str) or region.get("kind", "goal") not in ("goal", "obstacle"):
            raise r.fail(table, key, f"{what}: 'name' is a string and 'kind' is \"goal\" or \"obstacle\"")
        out.append({**region, "box": _box(r, table, key, region.get("box"), what)})
    return out


def _safe_set(r: _Reader, table: str, key: str, v: Any) -> dict[str, Any]:
    r.typed(table, key, v, dict)
    center, radius = v.get("center"), v.get("radius")
    if set(v) != {"center", "radius"} or not _is_number(radius) or not 0 < radius < math.inf:
        raise r.fail(table, key, f"expected {{ center = [x, y], radius = r }} with r > 0, got {v!r}")
    return {"center": list(r.pair(table, key, center, ordered=False)), "radius": float(radius)}


def _bounds(r: _Reader, table: str, key: str, v: Any) -> list:
    if not (isinstance(v, list) and v and all(_is_number(x) and math.isfinite(x) for x in v)):
        raise r.fail(table, key, f"expected finite numbers, one per control, got {v!r}")
    _magnitude(r, table, key, v)
    return v


def _matrix(r: _Reader, table: str, key: str, v: Any) -> list:
    """A matrix (rows of numbers; B may be one row per state as a flat array) of finite numbers."""
    rows = v if isinstance(v, list) and v and all(isinstance(row, list) for row in v) else [v]
    if not (isinstance(v, list) and v and all(isinstance(row, list) and row and len(row) == len(rows[0])
                                                and all(_is_number(x) and math.isfinite(x) for x in row)
                                                for row in rows)):
        raise r.fail(table, key, f"expected a matrix of finite numbers (an array of equal-length rows), got {v!r}")
    _magnitude(r, table, key, [x for row in rows for x in row])
    return v


def _names(r: _Reader, table: str, key: str, v: Any) -> list:
    if not (isinstance(v, list) and v and all(isinstance(x, str) and x.isidentifier() for x in v)
            and len(set(v)) == len(v)):
        raise r.fail(table, key, f"expected distinct names (strings such as \"x\"), got {v!r}")
    return v


def _limits(r: _Reader, table: str, key: str, v: Any) -> tuple[float, float]:
    """``[low, high]`` where either side may be -inf / inf (one-sided bounds), low < high."""
    if not (isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v)):
        raise r.fail(table, key, f"expected [low, high] (two numbers; -inf or inf for no bound), got {v!r}")
    lo, hi = float(v[0]), float(v[1])
    if math.isnan(lo) or math.isnan(hi) or not lo < hi or lo == math.inf or hi == -math.inf:
        raise r.fail(table, key, f"expected low < high, got [{lo}, {hi}]")
    return lo, hi


def _solver_name(r: _Reader, table: str, key: str, v: Any) -> str:
    name = r.typed(table, key, v, str).upper()
    from cvxpy.reductions.solvers.defines import INSTALLED_MI_SOLVERS

    if name not in INSTALLED_MI_SOLVERS:
        raise r.fail(table, key, f"'{v}' is not an installed cvxpy MILP solver; installed: "
                     f"{', '.join(INSTALLED_MI_SOLVERS)}")
    return name


def _cost_matrix(r: _Reader, table: str, key: str, v: Any) -> tuple:
    """A diagonal ``[q1, ..., qn]`` (numbers >= 0) or a symmetric PSD matrix ``[[...], ...]``."""
    import numpy as np

    if isinstance(v, list) and v and all(_is_number(x) for x in v):
        if not all(math.isfinite(x) and x >= 0 for x in v):
            raise r.fail(table, key, f"expected finite numbers >= 0 (a diagonal), got {v!r}")
        return tuple(float(x) for x in v)
    if (isinstance(v, list) and v and all(isinstance(row, list) and len(row) == len(v) for row in v)
            and all(_is_number(x) and math.isfinite(x) for row in v for x in row)):
        M = np.array(v, dtype=float)
        if not np.allclose(M, M.T) or np.linalg.eigvalsh(M).min() < -1e-12:
            raise r.fail(table, key, "expected a symmetric positive semidefinite matrix")
        return tuple(tuple(float(x) for x in row) for row in v)
    raise r.fail(table, key, f"expected n numbers >= 0 (a diagonal) or an n x n matrix, got {v!r}")


def _semantics_names() -> tuple[str, ...]:
    from ..compile.semantics import SEMANTICS_NAMES

    return SEMANTICS_NAMES


#: TOML table ("" for the top level) -> key -> (Scenario field, reader). ``solver`` is derived
#: from ``SolverSettings``' fields; ``initial``, ``disturbance``, ``obstacles`` and the options of
#: ``dynamics`` have keys of the user's choosing and are read below.
_FIELDS: dict[str, dict[str, tuple[str, FieldRead]]] = {
    # method names are checked against the registry where one is made (``methods.check_methods``):
    # the scenario does not import the methods, which import it
    "": {"name": ("name", _text), "spec": ("spec", _text), "method": ("method", _text),
         "reference": ("reference", _text),
         "semantics": ("semantics", _choice(_semantics_names)), "lambda": ("lam", _number(0)),
         "normalize": ("normalize", _any(bool))},
    "cbf": {"alpha": ("alpha", _number(0, 1)), "weights": ("weights", _weights),
            "barriers": ("barriers", _barrier_names), "margin": ("cbf_margin", _number(0))},
    "mpc": {"h_p": ("h_p", _integer(0, INTEGER_LIMITS["h_p"]))},
    "cost": {"Q": ("cost_q", _cost_matrix), "R": ("cost_r", _cost_matrix)},
    "milp": {"solver": ("solver", _solver_name), "time_limit": ("time_limit", _number(0, strictly=True)),
             "gap": ("gap", _number(0, 1)), "encoding": ("encoding", _choice(lambda: ("fewer", "bigm"), True))},
    "dynamics": {"name": ("dynamics", _text)},
}
#: Options of ``[dynamics]`` passed to the model (``make_dynamics``), with their checks.
_DYNAMICS_OPTIONS: dict[str, FieldRead] = {
    "low": _bounds, "high": _bounds, "A": _matrix, "B": _matrix, "continuous": _any(bool),
    "dt": _number(0, DT_LIMIT, strictly=True), "states": _names, "controls": _names, "bound": _number(-MAGNITUDE_LIMIT, MAGNITUDE_LIMIT),
}
_SCENE_KEYS: dict[str, FieldRead] = {"workspace": _workspace, "regions": _regions, "safe_set": _safe_set}
_PAIR_TABLES = {"initial": "initial", "disturbance": "disturbance"}  # table -> field: state name -> [lo, hi]


def _solver_reader(f: dataclasses.Field) -> FieldRead:
    if f.type in ("str", str):
        return _choice(lambda: ("auto", "on", "off"), True)
    zero_ok = f.name in ("margin", "patience", "time_limit")
    if f.type in ("int", int):
        return _integer(0 if zero_ok else 1, INTEGER_LIMITS[f.name])
    return _number(0, strictly=not zero_ok) if not zero_ok else _number(0)


_SOLVER_FIELDS = {f.name: _solver_reader(f) for f in dataclasses.fields(SolverSettings)}
_TABLES = ("dynamics", "initial", "cbf", "disturbance", "mpc", "milp", "bounds", "cost", "solver", "scene")


def loads_scenario(text: str, name: str = "<scenario>") -> Scenario:
    """Parse and validate scenario ``text`` (from file ``name``, for the messages)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        line, col = (int(m.group(1)), int(m.group(2))) if m else (1, 1)
        msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(exc))
        raise StlScenarioError(Diagnostic("toml", f"invalid TOML: {msg}", name, line, col)) from None
    r = _Reader(text, name)
    values: dict[str, Any] = {"path": name, "text": text}
    for key, value in data.items():
        if key == "obstacles" and isinstance(value, list):
            values["obstacles"] = _obstacles(r, value)
        elif isinstance(value, dict):
            _table(r, key, value, values)
        elif key in _FIELDS[""]:
            field_name, read = _FIELDS[""][key]
            values[field_name] = read(r, "", key, value)
        else:
            known = [*_FIELDS[""], *_TABLES, "obstacles"]
            raise r.fail("", key, f"unknown key; expected one of {', '.join(known)}")
    values.setdefault("name", Path(name).stem)
    return Scenario(**values)


def _table(r: _Reader, table: str, body: dict[str, Any], values: dict[str, Any]) -> None:
    """One ``[table]`` into ``values`` (Scenario fields)."""
    if table not in _TABLES:
        raise r.fail("", table, f"unknown table [{table}]; expected one of "
                     f"{', '.join('[' + k + ']' for k in _TABLES)} or [[obstacles]]")
    if table in _PAIR_TABLES:
        values[_PAIR_TABLES[table]] = {k: r.pair(table, k, v) for k, v in body.items()}
        for k, pair in values[_PAIR_TABLES[table]].items():
            _magnitude(r, table, k, list(pair))
        return
    if table == "bounds":
        values["bounds"] = {k: _limits(r, table, k, v) for k, v in body.items()}
        return
    if table == "milp":  # the settings' own fields, read into MilpSettings
        known = _FIELDS["milp"]
        collected_milp = {}
        for key, value in body.items():
            if key not in known:
                raise r.fail(table, key, f"unknown key in [milp]; expected one of {', '.join(known)}")
            collected_milp[known[key][0]] = known[key][1](r, table, key, value)
        values["milp"] = MilpSettings(**collected_milp)
        return
    fields = _FIELDS.get(table, {})
    options = {"dynamics": _DYNAMICS_OPTIONS, "solver": _SOLVER_FIELDS, "scene": _SCENE_KEYS}.get(table, {})
    collected: dict[str, Any] = {}
    for key, value in body.items():
        if key in fields:
            field_name, read = fields[key]
            values[field_name] = read(r, table, key, value)
        elif key in options:
            collected[key] = options[key](r, table, key, value)
        else:
            raise r.fail(table, key, f"unknown key in [{table}]; expected one of {', '.join([*fields, *options])}")
    if table == "dynamics":
        values["dynamics_options"] = collected
    elif table == "solver":
        values["solver"] = SolverSettings(**collected)
    elif table == "scene":
        values["scene"] = collected


def _obstacles(r: _Reader, raw: list[Any]) -> tuple[Obstacle, ...]:
    out = []
    for i, o in enumerate(raw):
        if not isinstance(o, dict):
            raise r.fail("", "obstacles", "expected an array of tables [[obstacles]]")
        unknown = set(o) - {"center", "spread", "radius"}
        if unknown:
            raise r.fail("obstacles", sorted(unknown)[0], f"unknown key in obstacle {i + 1}; expected center, spread, radius")
        center = r.pair("obstacles", "center", o.get("center"), ordered=False)
        spread = r.pair("obstacles", "spread", o.get("spread", [0.0, 0.0]), ordered=False)
        radius = o.get("radius")
        if not _is_number(radius) or not radius > 0:
            raise r.fail("obstacles", "radius", f"obstacle {i + 1}: expected a positive radius, got {radius!r}")
        out.append(Obstacle(center, spread, float(radius)))
    return tuple(out)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false", list: "an array",
             dict: "a table"}
    ts = t if isinstance(t, tuple) else (t,)
    if set(ts) == {int, float}:
        return "a number"
    return " or ".join(names.get(x, x.__name__) for x in ts)
