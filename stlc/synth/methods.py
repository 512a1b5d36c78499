"""Reference-control methods behind one small protocol, and the registry that names them.

A *method* makes a *planner* for a spec, dynamics and scenario. The synthesizer asks the planner,
at every step ``k`` of a batch of episodes, for a plan of the remaining controls given the
history ``q_0 .. q_k``; it applies the plan's first control through the CBF filter and steps. The
planner owns everything about how plans are found (problem, guesses, solver, warm starts), so a
new method (an exact MILP, a sampling planner) is one module with a factory and one entry in
``METHODS``, and every command, scenario key and API that takes a method name takes it at once.

Built in: ``direct`` (Pb. 2.A over the rest of the horizon) and ``mpc`` (Pb. 2.B over a window),
both solved by batched gradient ascent (``stlc.synth.planners.gradient``), and ``milp``, the exact
mixed-integer program of the standard robustness for linear models (``stlc.synth.planners.milp``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import torch

    from ..parse.check import Spec
    from .dynamics import Dynamics
    from .scenario import Scenario

__all__ = ["Plan", "Planner", "Method", "METHODS", "register_method", "get_method", "method_names", "check_methods"]


@dataclass(frozen=True)
class Plan:
    """A batch of plans, one per episode: ``controls (E, H, m)``, their ``robustness (E,)`` (of the
    planning objective), whether each meets the spec as planned (``satisfied``), and which needed
    extra effort (``rescued``)."""

    controls: "torch.Tensor"
    robustness: "torch.Tensor"
    satisfied: "torch.Tensor"
    rescued: "torch.Tensor"


class Planner(Protocol):
    """What the synthesizer needs of a method, for one spec, dynamics and scenario."""

    K: int  #: the episode's length in steps
    reads_controls: bool  #: whether the spec has predicates on inputs (then ``plan`` needs ``past_controls``)

    def to_spec(self, states: "torch.Tensor", controls: "torch.Tensor | None" = None) -> "torch.Tensor":
        """States ``(..., T, n)`` and, where the spec reads them, the controls ``(..., T or T - 1, m)``
        applied at them (zero-order hold) as the spec's signals ``(..., T, len(spec.signals))``."""

    def plan(self, history: "torch.Tensor", k: int, warm: "torch.Tensor | None", draws: list[Any],
             past_controls: "torch.Tensor | None" = None) -> Plan:
        """Plans for the episodes whose states so far are ``history (E, k + 1, n)``. ``warm`` is the
        previous step's plans moved on (``shift``), or None; ``draws`` are the episodes' random
        draws (their ``generator`` seeds any randomness of the planner); ``past_controls (E, k, m)``
        are the controls applied so far, given where ``reads_controls``."""

    def shift(self, controls: "torch.Tensor", k_next: int) -> "torch.Tensor":
        """The plans made at step ``k_next - 1`` as a warm start for step ``k_next``."""


PlannerFactory = Callable[..., Planner]


@dataclass(frozen=True)
class Method:
    """A named way of making plans. ``factory`` is a callable ``(spec, dynamics, scenario, *,
    dtype, device) -> Planner``, or ``"module:function"`` imported on first use."""

    name: str
    summary: str
    factory: PlannerFactory | str

    def planner(self, spec: "Spec", dynamics: "Dynamics", scenario: "Scenario", *, dtype: "torch.dtype",
                device: "torch.device") -> Planner:
        factory = self.factory
        if isinstance(factory, str):
            module, _, name = factory.partition(":")
            factory = getattr(importlib.import_module(module), name)
        return factory(spec, dynamics, scenario, dtype=dtype, device=device)


#: Every method by name: the one list that commands, scenarios and the API read.
METHODS: dict[str, Method] = {
    "direct": Method("direct", "Pb. 2.A: the whole remaining horizon, re-planned at every step",
                     "stlc.synth.planners.gradient:direct_planner"),
    "mpc": Method("mpc", "Pb. 2.B: an MPC window for specs 'always[0, k1] psi'",
                  "stlc.synth.planners.gradient:mpc_planner"),
    "milp": Method("milp", "exact: the standard robustness as a MILP (linear dynamics and predicates; HiGHS)",
                   "stlc.synth.planners.milp:milp_planner"),
}


def register_method(method: Method) -> None:
    """Add (or replace) a method; it is then accepted wherever a method name is."""
    METHODS[method.name] = method


def method_names() -> tuple[str, ...]:
    return tuple(METHODS)


def check_methods(scenario: "Scenario") -> "Scenario":
    """``scenario`` where its ``method`` (or ``"rnn"``) and ``reference`` are registered names; an
    error at the key otherwise (what the scenario reader does for every other key: the names are
    checked here because the registry can grow after the file is read)."""
    from ..errors import Diagnostic, StlScenarioError

    for key, value, allowed in (("method", scenario.method, ("rnn", *METHODS)),
                                ("reference", scenario.reference, tuple(METHODS))):
        if value is not None and value not in allowed:
            line, column = scenario.where("", key)
            expected = " or ".join(f"'{n}'" for n in allowed)
            raise StlScenarioError(Diagnostic("scenario", f"'{key}': expected {expected}, got '{value}'",
                                              scenario.path, line, column))
    return scenario


def get_method(name: str, source: str = "<scenario>", line: int = 1, column: int = 1) -> Method:
    """The method called ``name``; an error at ``source`` naming the known ones otherwise."""
    from ..errors import Diagnostic, StlSynthError

    if name not in METHODS:
        raise StlSynthError(Diagnostic("synth", f"unknown method '{name}'; expected one of {', '.join(METHODS)}",
                                       source, line, column))
    return METHODS[name]
