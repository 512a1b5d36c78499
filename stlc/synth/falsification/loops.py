"""Closed loops a falsifier attacks: a controller, the scenario's dynamics, its CBF filter and a
point of the search space in, the executed episode out.

``PlannerLoop`` runs a registered method (``direct``, ``mpc``, ...) as ``stlc synth`` does;
``RnnLoop`` a trained LSTM under the CBF filter (the paper's RNN+CBF), or the monitor-guarded
controller; ``CallableLoop`` a Python policy. Every simulation is the controller's own, exactly as
its episodes run elsewhere (the same filter, model and scoring), from draws the falsifier chooses.

``RnnLoop`` without the guard is also differentiable (``gradient``): the episode is replayed on
tensors from the point's initial state, obstacles and disturbance through the network, the model
and the spec, and each step the filter changed is differentiated at the control it applied by the implicit
function theorem on its problem's KKT conditions there (the active barriers' constraints, the
free controls' stationarity; the active-set linearisation of the CBF). States are pinned to the
executed ones (``x + (replay - replay.detach())``), so the values are exactly the simulation's
and only the derivatives come from the replay.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ...errors import input_error
from ..episodes.runner import EpisodeBatch, EpisodeDraw, EpisodeResult
from ..safety.cbf import BarrierSet

if TYPE_CHECKING:
    from ..episodes.runner import Synthesizer
    from ..learning.rnn import LstmPolicy
    from .space import SearchSpace

__all__ = ["ClosedLoop", "PlannerLoop", "RnnLoop", "CallableLoop", "objective", "load_callable"]

#: A policy of the Python API: ``policy(history, k) -> controls``; ``history (E, k + 1, n)`` holds
#: the states so far of E episodes (float64), the answer ``(E, m)`` is their reference controls at
#: step k (the scenario's CBF filter makes them safe, as it does every controller's).
Policy = Callable[[np.ndarray, int], Any]


def objective(result: EpisodeResult, semantics: str) -> float:
    """What a falsifier minimises: the executed trajectory's robustness in ``semantics``, or, where
    the episode left the safe set, the lower of that and its least barrier value (<= 0)."""
    value = float(result.robustness[semantics])
    if not result.safe and result.barriers.size:
        value = min(value, float(result.barriers.min()))
    return value


class ClosedLoop(ABC):
    """A controller in closed loop under a synthesizer's scenario."""

    name = "closed loop"
    #: ``gradient`` is available: the falsifier may follow the robustness's derivatives
    differentiable = False

    def __init__(self, synth: "Synthesizer"):
        self.synth = synth

    @abstractmethod
    def simulate(self, draws: list[EpisodeDraw], first: int, seed: int) -> list[EpisodeResult]:
        """Episodes from ``draws``, numbered ``first, first + 1, ...``."""

    def gradient(self, space: "SearchSpace", Z: np.ndarray, results: list[EpisodeResult],
                 semantics: str) -> np.ndarray:
        """The derivative of ``objective`` at points ``Z (B, d)`` whose episodes are ``results``
        (a loop with ``differentiable`` overrides this; the others have no derivatives)."""
        raise ValueError(f"{self.name} has no derivatives here: use an optimizer that needs none "
                         "(boundary, cma, uniform)")


class PlannerLoop(ClosedLoop):
    """Episodes of the synthesizer's method (``direct``, ``mpc``, ...), re-planned at every step."""

    def __init__(self, synth: "Synthesizer"):
        super().__init__(synth)
        self.name = synth.method

    def simulate(self, draws: list[EpisodeDraw], first: int, seed: int) -> list[EpisodeResult]:
        return self.synth.run_batch(list(range(first, first + len(draws))), seed, draws=draws)


class RnnLoop(ClosedLoop):
    """A trained policy under the CBF filter (``guard``: the monitor-guarded controller)."""

    def __init__(self, synth: "Synthesizer", policy: "LstmPolicy", *, guard: bool = False, margin: float = 0.0):
        from ..learning.rnn import RnnController

        super().__init__(synth)
        self.policy = policy.to(synth.device).eval()
        self.controller = RnnController(self.policy, synth, guard=guard, margin=margin)
        self.name = "guarded RNN+CBF" if guard else "RNN+CBF"
        self.differentiable = not guard

    def simulate(self, draws: list[EpisodeDraw], first: int, seed: int) -> list[EpisodeResult]:
        return self.controller.run_batch(list(range(first, first + len(draws))), seed, draws=draws)

    def gradient(self, space: "SearchSpace", Z: np.ndarray, results: list[EpisodeResult],
                 semantics: str) -> np.ndarray:
        if not self.differentiable:  # the guarded controller: its hand-overs have no derivatives
            return super().gradient(space, Z, results, semantics)
        synth, dyn, K = self.synth, self.synth.dynamics, self.synth.K
        f64, dev = torch.float64, synth.device
        z = torch.tensor(np.asarray(Z, dtype=float), dtype=f64, device=dev, requires_grad=True)
        true_states = torch.as_tensor(np.stack([r.states for r in results]), dtype=f64, device=dev)
        applied = torch.as_tensor(np.stack([r.applied for r in results]), dtype=f64, device=dev)
        changed = torch.as_tensor(np.stack([r.cbf_changed for r in results]), dtype=torch.bool, device=dev)
        with torch.enable_grad():
            q0, centers, radii, w = space.tensors(z)
            barrier = (BarrierSet(centers, radii, expressions=synth.barrier_exprs, margin=synth.scenario.cbf_margin)
                       if synth.cbf is not None else None)
            lo, hi = dyn.bounds(applied[:, 0])
            q = _pinned(q0, true_states[:, 0])
            states, controls, hidden = [q], [], None
            for k in range(K):
                u_ref, hidden = self.policy.step(q, hidden)
                u = torch.minimum(torch.maximum(u_ref.to(f64), lo), hi)
                rows = changed[:, k].nonzero().squeeze(-1)
                if rows.numel() and barrier is not None:
                    u_lin = self._implicit(q[rows], u_ref[rows].to(f64), applied[rows, k], barrier, rows, lo, hi)
                    filtered = torch.zeros_like(u).index_put((rows,), applied[rows, k] + (u_lin - u_lin.detach()))
                    u = torch.where(changed[:, k, None], filtered, u)
                controls.append(u)
                q = _pinned(dyn.step(q, u) + w[:, k], true_states[:, k + 1])
                states.append(q)
            X = torch.stack(states, dim=1)
            U = torch.stack(controls, dim=1)
            value = synth.final[semantics](synth.to_spec(X, U) if synth.reads_controls else synth.to_spec(X))
            unsafe = torch.as_tensor([not r.safe for r in results], device=dev)
            if barrier is not None and bool(unsafe.any()):  # (an unsafe run has a barrier: objective's rule)
                value = torch.where(unsafe, torch.minimum(value, barrier(X, None).amin(dim=(1, 2))), value)
            (grad,) = torch.autograd.grad(value.sum(), z, allow_unused=True)
        return np.zeros_like(Z, dtype=float) if grad is None else np.nan_to_num(grad.cpu().numpy(), nan=0.0)

    def _implicit(self, q: torch.Tensor, u_ref: torch.Tensor, u_star: torch.Tensor, barrier: BarrierSet,
                  rows: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
        """The filter's controls ``u_star (R, m)`` as functions of the states, the reference controls
        and the obstacles, by the implicit function theorem on the KKT conditions of its problem
        at ``u_star``: with the active barriers ``A`` and the free controls ``F`` (not at the box),
        ``W (u - u_ref) = J_A^T lam`` and ``c_A(u) = 0``. One Newton step on those conditions from
        the solution, the residual differentiable and the matrix (the Lagrangian's Hessian, the
        constraints' Jacobian) not, has the value ``u_star`` and the solution's derivatives."""
        dyn, cbf = self.synth.dynamics, self.synth.cbf
        m = u_star.shape[1]
        like = dict(dtype=q.dtype, device=q.device)
        weights = torch.as_tensor(cbf.weights, **like)
        b_now = barrier(q[:, None], rows)[:, 0]  # (R, L): in the states and the obstacles
        alphas = torch.as_tensor(cbf.alphas(b_now.shape[-1]), **like)
        need = (1.0 - alphas) * b_now

        L = need.shape[-1]
        # every constraint at once, L copies of each control (copy i differentiates c_i): c, its
        # Jacobian in u (differentiable in the states and obstacles) and its Hessian in u
        ua = u_star.detach()[:, None].expand(-1, L, -1).clone().requires_grad_(True)  # (R, L, m)
        c_all = barrier(dyn.step(q[:, None].expand(-1, L, -1), ua), rows) - need[:, None]  # (R, L, L)
        c_now = torch.diagonal(c_all, dim1=1, dim2=2)  # (R, L): c_i at u_star, in theta
        (J,) = torch.autograd.grad(c_now.sum(), ua, create_graph=True)  # (R, L, m)
        H = torch.stack([_grad_or_zero(J[..., j].sum(), ua) for j in range(m)], dim=2)  # (R, L, m, m)
        active = c_now.detach().abs() <= 1e-6 * (1.0 + need.detach().abs())  # (R, L)
        free = (u_star > lo + 1e-9) & (u_star < hi - 1e-9)  # (R, m)
        out = u_star.clone()
        # rows with the same active barriers and free controls: one batched Newton step
        patterns: dict[tuple, list[int]] = {}
        for i, key in enumerate(zip(map(tuple, active.tolist()), map(tuple, free.tolist()))):
            patterns.setdefault(key, []).append(i)
        for (act, fr), members in patterns.items():
            A, F = [i for i, v in enumerate(act) if v], [j for j, v in enumerate(fr) if v]
            if not A or not F:  # a lattice point, or the box decides: held
                continue
            at = torch.tensor(members, device=q.device)
            u0, ur = u_star[at], u_ref[at]
            Ja = J[at][:, A][:, :, F]  # (G, a, f): differentiable in theta
            Jd = Ja.detach()
            WF = weights[F]
            lam = torch.linalg.lstsq(Jd.transpose(1, 2), (WF * (u0 - ur.detach())[:, F])[..., None]).solution[..., 0]
            hess = -(lam[:, :, None, None] * H[at][:, A][:, :, F][:, :, :, F]).sum(1)  # (G, f, f)
            nF, nA = len(F), len(A)
            M = torch.zeros(len(members), nF + nA, nF + nA, **like)
            M[:, :nF, :nF] = torch.diag(WF) + hess
            M[:, :nF, nF:] = -Jd.transpose(1, 2)
            M[:, nF:, :nF] = Jd
            residual = torch.cat([WF * (u0 - ur)[:, F] - (Ja.transpose(1, 2) @ lam[..., None])[..., 0],
                                  c_now[at][:, A]], dim=1)
            step = (torch.linalg.pinv(M) @ residual[..., None])[..., 0]
            moved = u0.clone()
            moved[:, F] = u0[:, F] - step[:, :nF]
            out = out.index_put((at,), moved)
        return out


def _grad_or_zero(output: torch.Tensor, leaf: torch.Tensor) -> torch.Tensor:
    """d output / d leaf, detached (zero where output does not depend on it: a linear constraint)."""
    (g,) = torch.autograd.grad(output, leaf, retain_graph=True, allow_unused=True)
    return torch.zeros_like(leaf) if g is None else g.detach()


def _pinned(replayed: torch.Tensor, executed: torch.Tensor) -> torch.Tensor:
    """The executed values with the replay's derivatives."""
    return executed + (replayed - replayed.detach())


class CallableLoop(ClosedLoop):
    """A Python policy (``Policy``) under the scenario's CBF filter."""

    def __init__(self, synth: "Synthesizer", policy: Policy, name: str):
        super().__init__(synth)
        self.policy, self.name = policy, name

    def simulate(self, draws: list[EpisodeDraw], first: int, seed: int) -> list[EpisodeResult]:
        synth, m = self.synth, self.synth.dynamics.m
        E = len(draws)
        batch = EpisodeBatch(synth, list(range(first, first + E)), seed, draws)
        for k in range(synth.K):
            t0 = time.perf_counter()
            history = batch.states[:, : k + 1].cpu().numpy().copy()
            try:
                raw = self.policy(history, k)
            except Exception as exc:  # noqa: BLE001 (the user's code: its error, named, is not stlc's bug)
                raise input_error(f"the policy raised {type(exc).__name__} at step {k}: {exc}", self.name) from None
            try:
                u = np.asarray(raw, dtype=float)
            except (TypeError, ValueError) as exc:
                raise input_error(f"the policy's answer at step {k} is not an array of numbers ({exc})",
                                  self.name) from None
            if u.shape != (E, m):
                raise input_error(f"the policy answered shape {u.shape} at step {k}; expected ({E}, {m}): one "
                                  f"control ({', '.join(synth.dynamics.control_names)}) per episode", self.name)
            if not np.isfinite(u).all():
                e = int(np.argwhere(~np.isfinite(u))[0, 0])
                raise input_error(f"the policy answered a control that is not finite at step {k} (episode {e}): "
                                  f"{u[e].tolist()}", self.name)
            batch.step(k, torch.as_tensor(u, dtype=synth.dtype, device=synth.device), t0, time.perf_counter())
        return batch.results()


def load_callable(reference: str) -> Policy:
    """``module:function`` (an importable module, or a ``path/to/file.py``) -> the function; an input
    error naming the reference where it does not resolve."""
    module_name, sep, attr = reference.rpartition(":")
    if not sep or not module_name or not attr:
        raise input_error("expected MODULE:FUNCTION (or path/to/file.py:FUNCTION)", reference)
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            if not path.is_file():
                raise input_error("no such file", module_name)
            spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules.setdefault(path.stem, module)
            spec.loader.exec_module(module)
        else:
            if "" not in sys.path:
                sys.path.insert(0, "")  # a module beside the working directory, as `python -m` finds it
            module = importlib.import_module(module_name)
    except ImportError as exc:
        raise input_error(f"cannot import the module ({exc})", reference) from None
    except SyntaxError as exc:
        raise input_error(f"the module does not parse: {exc.msg} at line {exc.lineno}", exc.filename or reference
                          ) from None
    except Exception as exc:  # noqa: BLE001 (the module's own code failed while it was imported)
        raise input_error(f"importing the module raised {type(exc).__name__}: {exc}", reference) from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise input_error(f"the module has no function '{attr}'", reference)
    return fn
