"""Discrete-time dynamics ``q' = f(q, u)`` as batched torch functions with named states and controls.

A ``Dynamics`` steps a batch of states ``(B, n)`` with controls ``(B, m)`` and rolls out a whole
control sequence ``(B, H, m)`` in one call (vectorised over time where the model allows it, which is
what makes the reference-control optimisation cheap). State names are matched to the spec's signals
by name. Models: ``unicycle`` (exact discretisation, smooth at omega = 0), ``single-integrator``,
``double-integrator`` and any linear system from python-control (``linear_system``; continuous
systems are discretised with ``control.c2d``). ``register_dynamics`` adds a model to ``DYNAMICS``,
which is what ``--dynamics NAME`` looks up (see docs/synthesis.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from ..errors import Diagnostic, StlDynamicsError
from ..nesting import run_generated

__all__ = ["Dynamics", "DYNAMICS", "register_dynamics", "make_dynamics", "unicycle", "single_integrator",
           "double_integrator", "double_integrator_euler", "linear_system", "StlDynamicsError"]


def _error(message: str) -> StlDynamicsError:
    """A model that cannot be built; the synthesizer puts the scenario's file and line on it."""
    return StlDynamicsError(Diagnostic("dynamics", message, "<dynamics>", 0, 0))


StepFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
RolloutFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
#: ``(q, u) -> (q', dq'/du)`` for one state and control as Python floats: the next state ``(n,)`` and
#: its Jacobian in the controls, ``n`` rows of ``m`` (the CBF filter's one-robot fast path).
FloatStepFn = Callable[[Sequence[float], Sequence[float]], tuple[list[float], list[list[float]]]]


@dataclass(frozen=True)
class Dynamics:
    """A discrete-time model with box-bounded controls.

    ``step(q, u)`` maps ``(B, n)``, ``(B, m)`` to ``(B, n)``. ``rollout(q0, u)`` maps ``(B, n)`` and
    ``(B, H, m)`` to the states ``(B, H + 1, n)`` including ``q0``. ``matrices`` holds ``(A, B)``
    for linear models (the next state is then affine in ``u``). ``float_step``, where a model has
    one, is the same step for one robot on Python floats with its exact Jacobian in ``u``: a
    controller for one robot runs on it without torch's per-call overhead.
    """

    name: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    u_low: tuple[float, ...]
    u_high: tuple[float, ...]
    step_fn: StepFn = field(repr=False)
    rollout_fn: RolloutFn | None = field(default=None, repr=False)
    matrices: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)
    dt: float = 1.0
    description: str = ""
    float_step: FloatStepFn | None = field(default=None, repr=False, compare=False)
    #: ``(q, u) -> q'`` on floats without the Jacobian, the same numbers as ``float_step``'s first
    #: value (the filter's safety tests need no Jacobian); None: ``float_step`` serves.
    float_next: Callable[[Sequence[float], Sequence[float]], list[float]] | None = field(
        default=None, repr=False, compare=False)
    #: the rollout the planner's numpy loop has compiled (``fastplan``): "unicycle" (``dt`` scales
    #: the controls), "linear" (``matrices``), or None (the torch loop)
    fused: str | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = len(self.control_names)
        if len(self.u_low) != m or len(self.u_high) != m:
            raise _error(f"{self.name}: {m} controls ({', '.join(self.control_names)}) but "
                                   f"{len(self.u_low)} lower and {len(self.u_high)} upper bounds")
        for name, lo, hi in zip(self.control_names, self.u_low, self.u_high):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise _error(f"{self.name}: control '{name}' needs finite bounds lo < hi, got [{lo}, {hi}]")

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.control_names)

    def bounds(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The control box as tensors of ``like``'s dtype and device."""
        lo = torch.tensor(self.u_low, dtype=like.dtype, device=like.device)
        hi = torch.tensor(self.u_high, dtype=like.dtype, device=like.device)
        return lo, hi

    def next_floats(self, q: Sequence[float], u: Sequence[float]) -> list[float]:
        """The next state of one robot on floats (``float_next``, else ``float_step``'s first value)."""
        return self.float_next(q, u) if self.float_next is not None else self.float_step(q, u)[0]

    def clip_floats(self, u: Sequence[float]) -> list[float]:
        """Controls ``u`` clipped to the box on floats, as Python's ``min`` and ``max`` pick."""
        return [min(max(v, a), b) for v, a, b in zip(u, self.u_low, self.u_high)]

    def with_bounds(self, low: Sequence[float], high: Sequence[float]) -> "Dynamics":
        """The same model with another control box."""
        return replace(self, u_low=tuple(float(v) for v in low), u_high=tuple(float(v) for v in high))

    def step(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step_fn(q, u)

    def rollout(self, q0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """States ``(B, H + 1, n)`` from ``q0`` ``(B, n)`` under ``u`` ``(B, H, m)``."""
        if self.rollout_fn is not None:
            return self.rollout_fn(q0, u)
        states = [q0]
        for k in range(u.shape[1]):
            states.append(self.step_fn(states[-1], u[:, k]))
        return torch.stack(states, dim=1)


# ----------------------------------------------------------------------------- unicycle


def _check_dt(name: str, dt: Any) -> None:
    if not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
        raise _error(f"{name}: dt must be a positive number, got {dt!r}")


def _unicycle_increments(theta: torch.Tensor, v: torch.Tensor, omega: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact position increments over one step of constant (v, omega).

    ``v/omega (sin(theta + omega) - sin(theta)) = v cos(theta + omega/2) sinc(omega/2)`` (and the
    same for y with sin), so nothing divides by omega: smooth, with exact gradients, at omega = 0.
    ``torch.sinc`` is the normalised sinc, hence the division by pi.
    """
    half = 0.5 * omega
    s = torch.sinc(half / math.pi)
    mid = theta + half
    return v * torch.cos(mid) * s, v * torch.sin(mid) * s


def _unicycle_step(q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    theta, v, omega = q[..., 2], u[..., 0], u[..., 1]
    dx, dy = _unicycle_increments(theta, v, omega)
    return torch.stack([q[..., 0] + dx, q[..., 1] + dy, theta + omega], dim=-1)


def _unicycle_rollout(q0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    # theta_k = theta_0 + sum of omegas; positions are cumulative sums of the increments.
    v, omega = u[..., 0], u[..., 1]
    theta_next = q0[:, 2:3] + torch.cumsum(omega, dim=1)
    theta_prev = theta_next - omega
    dx, dy = _unicycle_increments(theta_prev, v, omega)
    x = torch.cat([q0[:, 0:1], q0[:, 0:1] + torch.cumsum(dx, dim=1)], dim=1)
    y = torch.cat([q0[:, 1:2], q0[:, 1:2] + torch.cumsum(dy, dim=1)], dim=1)
    theta = torch.cat([q0[:, 2:3], theta_next], dim=1)
    return torch.stack([x, y, theta], dim=-1)


def _unicycle_float_step(q: Sequence[float], u: Sequence[float]) -> tuple[list[float], list[list[float]]]:
    """The unicycle step for one robot with its Jacobian in ``(v, omega)``.

    ``s(h) = sin(h)/h`` at ``h = omega/2``; ``s'(h) = (h cos h - sin h)/h^2`` cancels for small
    ``h``, where its series ``-h/3 + h^3/30 - h^5/840`` is used (exact to rounding below 0.01).
    """
    x, y, theta = q
    v, omega = u
    h = 0.5 * omega
    if h == 0.0:
        s, ds = 1.0, 0.0
    else:
        s = math.sin(h) / h
        h2 = h * h
        ds = (h * math.cos(h) - math.sin(h)) / h2 if abs(h) > 1e-2 else h * (h2 * (1.0 / 30.0 - h2 / 840.0) - 1.0 / 3.0)
    c, sn = math.cos(theta + h), math.sin(theta + h)
    nxt = [x + v * c * s, y + v * sn * s, theta + omega]
    jac = [[c * s, 0.5 * v * (c * ds - sn * s)], [sn * s, 0.5 * v * (sn * ds + c * s)], [0.0, 1.0]]
    return nxt, jac


def _unicycle_float_next(q: Sequence[float], u: Sequence[float]) -> list[float]:
    """``_unicycle_float_step``'s next state alone: the same operations, so the same numbers."""
    x, y, theta = q
    v, omega = u
    h = 0.5 * omega
    s = 1.0 if h == 0.0 else math.sin(h) / h
    return [x + v * math.cos(theta + h) * s, y + v * math.sin(theta + h) * s, theta + omega]


def unicycle(v: tuple[float, float] = (0.0, 1.0), omega: tuple[float, float] = (-0.5, 0.5),
             dt: float = 1.0) -> Dynamics:
    """Case study 1's unicycle, ``q = (x, y, theta)``, ``u = (v, omega)``, time step ``dt`` (1 there;
    stlpy's unicycle benchmark uses 0.1): the exact step of constant ``(v, omega)`` for ``dt``."""
    _check_dt("unicycle", dt)
    description = "x' = x + v/w (sin(th + w) - sin th), y' = y + v/w (cos th - cos(th + w)), th' = th + w"
    if dt == 1.0:
        return Dynamics("unicycle", ("x", "y", "theta"), ("v", "omega"), (v[0], omega[0]), (v[1], omega[1]),
                        _unicycle_step, _unicycle_rollout, float_step=_unicycle_float_step,
                        float_next=_unicycle_float_next, description=description, fused="unicycle")
    h = float(dt)

    def float_step(q: Sequence[float], u: Sequence[float]) -> tuple[list[float], list[list[float]]]:
        nxt, jac = _unicycle_float_step(q, (h * u[0], h * u[1]))
        return nxt, [[h * a for a in row] for row in jac]

    return Dynamics("unicycle", ("x", "y", "theta"), ("v", "omega"), (v[0], omega[0]), (v[1], omega[1]),
                    lambda q, u: _unicycle_step(q, h * u), lambda q0, u: _unicycle_rollout(q0, h * u), dt=h,
                    float_step=float_step, float_next=lambda q, u: _unicycle_float_next(q, (h * u[0], h * u[1])),
                    description=f"{description}, with v dt and w dt for v and w (dt = {h:g})", fused="unicycle")


# ----------------------------------------------------------------------------- linear systems


def _linear_functions(A: np.ndarray, B: np.ndarray) -> tuple[StepFn, RolloutFn]:
    cache: dict[tuple[Any, Any, int], tuple[torch.Tensor, torch.Tensor]] = {}

    def mats(like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (like.dtype, like.device, 0)
        if key not in cache:
            cache[key] = (torch.as_tensor(A, dtype=like.dtype, device=like.device),
                          torch.as_tensor(B, dtype=like.dtype, device=like.device))
        return cache[key]

    def step(q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        At, Bt = mats(q)
        return q @ At.T + u @ Bt.T

    powers: dict[tuple[Any, Any, int], tuple[torch.Tensor, torch.Tensor]] = {}

    def rollout(q0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        # q_k = A^k q0 + sum_j A^(k-1-j) B u_j: two matrix products for the whole horizon.
        H = u.shape[1]
        key = (q0.dtype, q0.device, H)
        if key not in powers:
            n, m = B.shape
            Ak = [np.eye(n)]
            for _ in range(H):
                Ak.append(A @ Ak[-1])
            free = np.stack(Ak)  # (H+1, n, n)
            forced = np.zeros((H + 1, n, H, m))
            for k in range(1, H + 1):
                for j in range(k):
                    forced[k, :, j, :] = Ak[k - 1 - j] @ B
            # one matrix maps [q0, u_0 .. u_{H-1}] to all states: (n + H m) -> (H + 1) n
            both = np.concatenate([free, forced.reshape(H + 1, n, H * m)], axis=2).reshape((H + 1) * n, n + H * m)
            powers[key] = (torch.as_tensor(both.T.copy(), dtype=q0.dtype, device=q0.device), None)
        matrix, _ = powers[key]
        stacked = torch.cat([q0, u.reshape(u.shape[0], -1)], dim=1) if H else q0
        return (stacked @ matrix).reshape(q0.shape[0], H + 1, q0.shape[1])

    return step, rollout


def _linear(name: str, A, B, states: Sequence[str], controls: Sequence[str], low, high, dt: float,
            description: str) -> Dynamics:
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    n, m = B.shape
    if A.shape != (n, n):
        raise _error(f"{name}: A has shape {A.shape}, expected ({n}, {n}) to match B {B.shape}")
    if len(states) != n or len(controls) != m:
        raise _error(f"{name}: {n} states and {m} controls, but names {list(states)} and {list(controls)}")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise _error(f"{name}: A and B must be finite")
    step, rollout = _linear_functions(A, B)
    float_step, float_next = _linear_float_functions(A, B)
    return Dynamics(name, tuple(states), tuple(controls), tuple(float(v) for v in low), tuple(float(v) for v in high),
                    step, rollout, matrices=(A, B), dt=dt, description=description,
                    float_step=float_step, float_next=float_next, fused="linear")


def _linear_float_functions(A: np.ndarray, B: np.ndarray) -> tuple[FloatStepFn, Callable]:
    """``float_step`` and ``float_next`` of ``q' = A q + B u`` for one robot on floats (the Jacobian
    is ``B``): generated code, one sum per row over its nonzero terms (for finite values the same
    sums as over every term: a zero term adds nothing), ``A``'s terms then ``B``'s, in column order."""
    def terms(row: np.ndarray, name: str) -> str:
        parts = [f"{name}[{j}]" if a == 1 else f"{float(a)!r} * {name}[{j}]" for j, a in enumerate(row) if a != 0]
        return "(" + " + ".join(parts) + ")" if parts else "0.0"

    rows = ", ".join(f"{terms(ar, 'q')} + {terms(br, 'u')}" for ar, br in zip(A, B))
    namespace: dict[str, Any] = {}
    run_generated(f"def after(q, u):\n    return [{rows}]\n", "<stlc linear step>", namespace)
    after = namespace["after"]
    jac = [[float(b) for b in br] for br in B]

    def step(q: Sequence[float], u: Sequence[float]) -> tuple[list[float], list[list[float]]]:
        return after(q, u), jac

    return step, after


def single_integrator(bound: float = 0.6, states: Sequence[str] = ("x", "y"),
                      controls: Sequence[str] | None = None, dt: float = 1.0) -> Dynamics:
    """``q' = q + dt u`` with ``u`` in ``[-bound, bound]^n`` (case study 2: two dimensions, bound 0.6, dt 1)."""
    _check_dt("single-integrator", dt)
    n = len(states)
    controls = tuple(controls) if controls is not None else tuple(f"u{s}" for s in states)
    return _linear("single-integrator", np.eye(n), float(dt) * np.eye(n), states, controls, [-bound] * n, [bound] * n,
                   float(dt), "q' = q + u" if dt == 1 else f"q' = q + {dt:g} u")


def double_integrator(bound: float = 1.0, positions: Sequence[str] = ("x", "y"), dt: float = 1.0) -> Dynamics:
    """Position and velocity per axis, acceleration controls, exact zero-order-hold discretisation.

    Built as a continuous python-control system and discretised with ``control.c2d``:
    ``p' = p + dt v + dt^2/2 a``, ``v' = v + dt a``. States ``x, y, vx, vy``; controls ``ax, ay``.
    """
    import control

    k = len(positions)
    A = np.block([[np.zeros((k, k)), np.eye(k)], [np.zeros((k, k)), np.zeros((k, k))]])
    B = np.vstack([np.zeros((k, k)), np.eye(k)])
    states = [*positions, *(f"v{p}" for p in positions)]
    controls = [f"a{p}" for p in positions]
    system = control.ss(A, B, np.eye(2 * k), np.zeros((2 * k, k)), states=states, inputs=controls)
    dyn = linear_system(system, dt=dt, low=[-bound] * k, high=[bound] * k)
    return replace(dyn, name="double-integrator", description="p' = p + dt v + dt^2/2 a, v' = v + dt a")


def double_integrator_euler(bound: float = 1.0, positions: Sequence[str] = ("x", "y"), dt: float = 1.0) -> Dynamics:
    """The textbook (forward-Euler) double integrator: ``p' = p + dt v``, ``v' = v + dt a``.

    This is stlpy's ``DoubleIntegrator`` at ``dt = 1`` (the system of its planning benchmarks). It
    differs from ``double_integrator``, the exact discretisation, by the ``dt^2/2 a`` term in the
    position. States ``x, y, vx, vy``; controls ``ax, ay``.
    """
    k = len(positions)
    _check_dt("double-integrator-euler", dt)
    A = np.block([[np.eye(k), dt * np.eye(k)], [np.zeros((k, k)), np.eye(k)]])
    B = np.vstack([np.zeros((k, k)), dt * np.eye(k)])
    states = [*positions, *(f"v{p}" for p in positions)]
    controls = [f"a{p}" for p in positions]
    return _linear("double-integrator-euler", A, B, states, controls, [-bound] * k, [bound] * k, float(dt),
                   "p' = p + dt v, v' = v + dt a (forward Euler)")


def linear_system(system, *, dt: float | None = None, low: Sequence[float], high: Sequence[float],
                  states: Sequence[str] | None = None, controls: Sequence[str] | None = None,
                  name: str = "linear") -> Dynamics:
    """A python-control ``StateSpace`` as ``Dynamics`` (continuous systems discretised by ``c2d``, ZOH)."""
    import control

    if not isinstance(system, control.StateSpace):
        raise _error(f"{name}: expected a control.StateSpace, got {type(system).__name__}")
    if system.isctime(strict=True):
        if dt is None or not dt > 0:
            raise _error(f"{name}: a continuous-time system needs a time step dt > 0 to be discretised")
        system = control.c2d(system, dt, method="zoh")
    elif dt is not None and system.dt not in (True, None) and not math.isclose(float(system.dt), dt):
        raise _error(f"{name}: the system is discrete with dt = {system.dt}, but dt = {dt} was asked")
    step_dt = float(system.dt) if system.dt not in (True, None) else 1.0
    states = list(states) if states is not None else list(system.state_labels)
    controls = list(controls) if controls is not None else list(system.input_labels)
    return _linear(name, system.A, system.B, states, controls, low, high, step_dt,
                   f"linear system with {system.nstates} states and {system.ninputs} inputs")


def sinc_and_slope(half: float) -> tuple[float, float]:
    """``sin(h)/h`` and its derivative at ``h`` (``_unicycle_float_step``'s): the derivative's
    quotient cancels for small ``h``, where its series is used (exact to rounding below 0.01).
    Plain float code, which the compiled loops of the planner and the filter compile."""
    if half == 0.0:
        return 1.0, 0.0
    s = math.sin(half) / half
    h2 = half * half
    if abs(half) > 1e-2:
        return s, (half * math.cos(half) - math.sin(half)) / h2
    return s, half * (h2 * (1.0 / 30.0 - h2 / 840.0) - 1.0 / 3.0)


# ----------------------------------------------------------------------------- registry


DYNAMICS: dict[str, Callable[..., Dynamics]] = {
    "unicycle": unicycle,
    "single-integrator": single_integrator,
    "double-integrator": double_integrator,
    "double-integrator-euler": double_integrator_euler,
}


def register_dynamics(name: str, factory: Callable[..., Dynamics]) -> None:
    """Make ``factory`` available as ``--dynamics name`` (it is called with the scenario's options)."""
    if not name or not all(c.isalnum() or c in "-_" for c in name):
        raise _error(f"a dynamics name is letters, digits, '-' and '_', got {name!r}")
    DYNAMICS[name] = factory


def make_dynamics(name: str, options: dict[str, Any] | None = None) -> Dynamics:
    """The model called ``name``, built with ``options`` (a scenario's ``[dynamics]`` table).

    ``linear`` builds a python-control system from ``A``, ``B`` (and ``continuous``, ``dt``,
    ``states``, ``controls``); every model accepts ``low`` and ``high`` control bounds.
    """
    options = dict(options or {})
    low, high = options.pop("low", None), options.pop("high", None)
    if name == "linear":
        import control

        try:
            A = np.atleast_2d(np.asarray(options.pop("A"), dtype=float))
            B = np.asarray(options.pop("B"), dtype=float)
        except KeyError as exc:
            raise _error(f"linear dynamics need the matrix {exc.args[0]} in the scenario's [dynamics] table") from None
        except (TypeError, ValueError):
            raise _error("linear dynamics: A and B must be matrices of numbers (arrays of equal-length rows)") from None
        B = B.reshape(-1, 1) if B.ndim == 1 else B
        if A.ndim != 2 or B.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] != B.shape[0]:
            raise _error(f"linear: A has shape {A.shape} and B {B.shape}; expected A (n, n) and B (n, m)")
        continuous = bool(options.pop("continuous", False))
        dt = options.pop("dt", None)
        states = options.pop("states", None)
        controls = options.pop("controls", None)
        if options:
            raise _error(f"linear dynamics: unknown option(s) {', '.join(sorted(options))}")
        if low is None or high is None:
            raise _error("linear dynamics need control bounds 'low' and 'high'")
        n, m = B.shape
        states = states or [f"q{i}" for i in range(n)]
        controls = controls or [f"u{i}" for i in range(m)]
        system = control.ss(A, B, np.eye(n), np.zeros((n, m)), dt=0 if continuous else (dt or True),
                            states=list(states), inputs=list(controls))
        return linear_system(system, dt=dt if continuous else None, low=low, high=high)
    if name not in DYNAMICS:
        raise _error(f"unknown dynamics '{name}'; choose one of {', '.join([*DYNAMICS, 'linear'])}")
    try:
        dyn = DYNAMICS[name](**options)
    except TypeError as exc:
        raise _error(f"{name}: bad option in the scenario's [dynamics] table: {exc}") from None
    if low is not None or high is not None:
        dyn = dyn.with_bounds(low if low is not None else dyn.u_low, high if high is not None else dyn.u_high)
    return dyn
