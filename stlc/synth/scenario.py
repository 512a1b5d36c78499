"""Scenario files: what a synthesis run needs besides the STL spec (a TOML file next to it).

A scenario fixes the dynamics, the initial-state distribution, the random circular obstacles and
the barrier functions with their rate alpha, the CBF cost weights, lambda, the disturbance, the
MPC settings, the solver's effort and the scene drawn in recordings. Every key is documented in
docs/synthesis.md; ``specs/cs1.toml`` and ``specs/cs2.toml`` are the seed paper's case studies.
Unknown keys and wrong types are errors naming the file, line and key.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..parse.errors import Diagnostic, StlError

__all__ = ["Scenario", "Obstacle", "SolverSettings", "load_scenario", "StlScenarioError"]


#: the robustness semantics a reference solve can maximise (stlc.compile's registry)
SEMANTIC_NAMES = ("agm", "agm-unshifted", "standard", "smooth")


class StlScenarioError(StlError):
    """A scenario file that cannot be used: TOML syntax, unknown keys, wrong types or values."""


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


@dataclass(frozen=True)
class Scenario:
    path: str
    name: str
    spec: str | None = None
    method: str = "direct"
    semantics: str = "agm"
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
    h_p: int = 0
    solver: SolverSettings = SolverSettings()
    scene: dict[str, Any] = field(default_factory=dict)
    text: str = ""

    def where(self, table: str, key: str) -> tuple[int, int]:
        """The line and column where ``key`` is set in ``[table]`` (1, 1 when unknown)."""
        return _line_of(self.text, table, key) if self.text else (1, 1)

    def as_json(self) -> dict[str, Any]:
        """The scene and settings as the JSON the recorder attaches (docs/mcap.md)."""
        out = {"name": self.name, **self.scene}
        out["settings"] = {"method": self.method, "semantics": self.semantics, "dynamics": self.dynamics,
                           "lambda": self.lam, "alpha": self.alpha, "barriers": list(self.barriers),
                           "h_p": self.h_p, "cbf_margin": self.cbf_margin}
        return out


_KEYS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "": {"name": str, "spec": str, "method": str, "semantics": str, "lambda": (int, float)},
    "dynamics": {"name": str, "low": list, "high": list, "A": list, "B": list, "continuous": bool,
                 "dt": (int, float), "states": list, "controls": list, "bound": (int, float)},
    "initial": {},  # state name -> [lo, hi]
    "cbf": {"alpha": (int, float), "weights": list, "barriers": list, "margin": (int, float)},
    "disturbance": {},  # state name -> [lo, hi]
    "mpc": {"h_p": int},
    "solver": {"starts": int, "iterations_first": int, "iterations": int, "rescue_starts": int,
               "rescue_iterations": int, "learning_rate": (int, float), "margin": (int, float),
               "patience": int},
    "scene": {"workspace": list, "regions": list, "safe_set": dict},
}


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


def loads_scenario(text: str, name: str = "<scenario>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        line, col = (int(m.group(1)), int(m.group(2))) if m else (1, 1)
        msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(exc))
        raise StlScenarioError(Diagnostic("toml", f"invalid TOML: {msg}", name, line, col)) from None

    def fail(table: str, key: str, message: str) -> StlScenarioError:
        line, col = _line_of(text, table, key)
        where = f"{table}.{key}" if table else key
        return StlScenarioError(Diagnostic("scenario", f"'{where}': {message}", name, line, col))

    def number_pair(table: str, key: str, value: Any, ordered: bool = True) -> tuple[float, float]:
        what = "[low, high]" if ordered else "[x, y]"
        if not (isinstance(value, list) and len(value) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise fail(table, key, f"expected {what} (two numbers), got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise fail(table, key, f"expected finite numbers, got [{lo}, {hi}]")
        if ordered and not lo <= hi:
            raise fail(table, key, f"expected finite low <= high, got [{lo}, {hi}]")
        return lo, hi

    for key, value in data.items():
        if isinstance(value, dict) or (key == "obstacles" and isinstance(value, list)):
            continue
        allowed = _KEYS[""]
        if key not in allowed:
            raise fail("", key, f"unknown key; expected one of {', '.join([*allowed, *[k for k in _KEYS if k], 'obstacles'])}")
        if not isinstance(value, allowed[key]) or isinstance(value, bool):
            raise fail("", key, f"expected {_type_name(allowed[key])}, got {value!r}")
    for table, body in data.items():
        if not isinstance(body, dict):
            continue
        if table not in _KEYS or not table:
            raise fail("", table, f"unknown table [{table}]; expected one of "
                       f"{', '.join('[' + k + ']' for k in _KEYS if k)} or [[obstacles]]")
        allowed = _KEYS[table]
        for key, value in body.items():
            if table in ("initial", "disturbance"):
                continue
            if key not in allowed:
                raise fail(table, key, f"unknown key in [{table}]; expected one of {', '.join(allowed)}")
            if not isinstance(value, allowed[key]) or (isinstance(value, bool) and allowed[key] is not bool):
                raise fail(table, key, f"expected {_type_name(allowed[key])}, got {value!r}")

    top = {k: v for k, v in data.items() if not isinstance(v, (dict, list))}
    method = top.get("method", "direct")
    if method not in ("direct", "mpc"):
        raise fail("", "method", f"expected 'direct' or 'mpc', got '{method}'")
    semantics = top.get("semantics", "agm")
    if semantics not in SEMANTIC_NAMES:
        raise fail("", "semantics", f"expected one of {', '.join(SEMANTIC_NAMES)}, got '{semantics}'")
    dyn = dict(data.get("dynamics", {}))
    dyn_name = dyn.pop("name", None)
    for key in ("low", "high"):
        value = dyn.get(key)
        if value is not None and not (value and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                    and math.isfinite(v) for v in value)):
            raise fail("dynamics", key, f"expected finite numbers, one per control, got {value!r}")
    initial = {k: number_pair("initial", k, v) for k, v in data.get("initial", {}).items()}
    disturbance = {k: number_pair("disturbance", k, v) for k, v in data.get("disturbance", {}).items()}
    obstacles = []
    raw_obstacles = data.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        raise fail("", "obstacles", "expected an array of tables [[obstacles]]")
    for i, o in enumerate(raw_obstacles):
        if not isinstance(o, dict):
            raise fail("", "obstacles", "expected an array of tables [[obstacles]]")
        unknown = set(o) - {"center", "spread", "radius"}
        if unknown:
            raise fail("obstacles", sorted(unknown)[0], f"unknown key in obstacle {i + 1}; expected center, spread, radius")
        center = number_pair("obstacles", "center", o.get("center"), ordered=False)
        spread = number_pair("obstacles", "spread", o.get("spread", [0.0, 0.0]), ordered=False)
        radius = o.get("radius")
        if not isinstance(radius, (int, float)) or isinstance(radius, bool) or not radius > 0:
            raise fail("obstacles", "radius", f"obstacle {i + 1}: expected a positive radius, got {radius!r}")
        obstacles.append(Obstacle(center, spread, float(radius)))
    cbf = data.get("cbf", {})
    alpha = float(cbf.get("alpha", 0.7))
    if not 0.0 <= alpha <= 1.0:
        raise fail("cbf", "alpha", f"expected a number in [0, 1], got {alpha}")
    weights = cbf.get("weights")
    if weights is not None:
        if not all(isinstance(w, (int, float)) and not isinstance(w, bool) and w > 0 for w in weights):
            raise fail("cbf", "weights", f"expected positive numbers, got {weights!r}")
        weights = tuple(float(w) for w in weights)
    barriers = cbf.get("barriers", [])
    if not all(isinstance(b, str) for b in barriers):
        raise fail("cbf", "barriers", "expected names of expression definitions of the spec, e.g. [\"safe_disc\"]")
    margin = float(cbf.get("margin", 0.0))
    if margin < 0:
        raise fail("cbf", "margin", f"expected a number >= 0, got {margin}")
    solver_raw = data.get("solver", {})
    for key, value in solver_raw.items():
        if not (value > 0 or (key in ("margin", "patience") and value == 0)):
            raise fail("solver", key, f"expected a positive number, got {value!r}")
    solver = SolverSettings(**solver_raw)
    h_p = data.get("mpc", {}).get("h_p", 0)
    if h_p < 0:
        raise fail("mpc", "h_p", f"expected an integer >= 0, got {h_p}")
    lam = float(top.get("lambda", 0.0))
    if lam < 0:
        raise fail("", "lambda", f"expected a number >= 0, got {lam}")
    return Scenario(
        path=name, name=str(top.get("name", Path(name).stem)), spec=top.get("spec"), method=method,
        semantics=semantics, dynamics=dyn_name, dynamics_options=dyn, lam=lam,
        initial=initial, obstacles=tuple(obstacles), barriers=tuple(barriers), alpha=alpha, weights=weights,
        cbf_margin=margin, disturbance=disturbance, h_p=int(h_p), solver=solver,
        scene=dict(data.get("scene", {})), text=text)


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false", list: "an array",
             dict: "a table"}
    ts = t if isinstance(t, tuple) else (t,)
    if set(ts) == {int, float}:
        return "a number"
    return " or ".join(names.get(x, x.__name__) for x in ts)
