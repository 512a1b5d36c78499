"""The scenario's uncertainty as a unit cube: what a falsifier searches.

Every quantity a scenario draws at random becomes one coordinate ``z in [0, 1]``: each initial
state with a range (``[initial] x = [lo, hi]``: ``lo + (hi - lo) z``), each axis of an obstacle's
centre that has a spread (``center + spread z``, as ``Synthesizer.draw`` draws it), and the
disturbance sequence of each disturbed state (``[disturbance] x = [lo, hi]``), piecewise constant
over ``knots`` equal runs of steps (the default, one knot per step, is the whole sequence: the
scenario's own draws are i.i.d. per step). Radii are not random in a scenario, so they are not
searched. A point of the cube maps to an ``EpisodeDraw`` (what the controllers run) and, on
tensors, to the same numbers with their derivatives (what the gradient falsifier follows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..episodes.runner import EpisodeDraw

if TYPE_CHECKING:
    from ..episodes.runner import Synthesizer

__all__ = ["Dimension", "SearchSpace"]


@dataclass(frozen=True)
class Dimension:
    """One searched quantity: ``low + (high - low) z`` for ``z`` in [0, 1]."""

    name: str  # e.g. "x0", "obstacle2.x", "w.y[5:10]" (steps 5..9)
    low: float
    high: float
    kind: str  # "initial", "obstacle" or "disturbance"
    index: tuple[int, ...]  # initial: (state,); obstacle: (obstacle, axis); disturbance: (state, first, stop)


class SearchSpace:
    """The unit cube of a synthesizer's scenario (``knots``: disturbance values per disturbed state;
    None: one per step)."""

    def __init__(self, synth: "Synthesizer", knots: int | None = None):
        self.synth = synth
        dyn, sc, K = synth.dynamics, synth.scenario, synth.K
        if knots is not None and not 1 <= knots <= K:
            raise ValueError(f"disturbance knots must lie in 1..{K} (the horizon), got {knots}")
        self.knots = K if knots is None else knots
        dims: list[Dimension] = []
        self.q_fixed = np.zeros(dyn.n)
        for i, name in enumerate(dyn.state_names):
            if name in sc.initial:
                lo, hi = sc.initial[name]
                self.q_fixed[i] = lo
                if hi > lo:
                    dims.append(Dimension(f"{name}0", lo, hi, "initial", (i,)))
        for j, o in enumerate(sc.obstacles):
            for axis, label in enumerate("xy"):
                if o.spread[axis] != 0:
                    c = o.center[axis]
                    lo, hi = sorted((c, c + o.spread[axis]))
                    dims.append(Dimension(f"obstacle{j}.{label}", lo, hi, "obstacle", (j, axis)))
        self.w_fixed = np.zeros((K, dyn.n))
        cuts = [round(r * K / self.knots) for r in range(self.knots + 1)]
        for i, name in enumerate(dyn.state_names):
            if name in sc.disturbance:
                lo, hi = sc.disturbance[name]
                self.w_fixed[:, i] = lo
                if hi > lo:
                    for a, b in zip(cuts[:-1], cuts[1:]):
                        label = f"w.{name}[{a}]" if b == a + 1 else f"w.{name}[{a}:{b}]"
                        dims.append(Dimension(label, lo, hi, "disturbance", (i, a, b)))
        self.dimensions = tuple(dims)
        self.low = np.array([d.low for d in dims], dtype=float)
        self.span = np.array([d.high - d.low for d in dims], dtype=float)

    @property
    def d(self) -> int:
        """The number of searched quantities."""
        return len(self.dimensions)

    def physical(self, z: np.ndarray) -> np.ndarray:
        """The quantities (``(..., d)``) at points ``z`` of the cube."""
        return self.low + self.span * np.clip(z, 0.0, 1.0)

    def describe(self, z: np.ndarray) -> dict[str, float]:
        """One point as ``{name: value}``, in the scenario's units."""
        return {d.name: float(v) for d, v in zip(self.dimensions, self.physical(np.asarray(z, dtype=float)))}

    def draws(self, Z: np.ndarray, seed: int, first: int) -> list[EpisodeDraw]:
        """The episodes at points ``Z (B, d)``; the planner's randomness of candidate ``first + b``
        comes from ``(seed, first + b)``, so that a run is reproducible from the seed."""
        values = self.physical(np.asarray(Z, dtype=float).reshape(-1, self.d))
        out = []
        sc = self.synth.scenario
        for b, v in enumerate(values):
            q0, w = self.q_fixed.copy(), self.w_fixed.copy()
            centers = [np.asarray(o.center, dtype=float).copy() for o in sc.obstacles]
            for dim, x in zip(self.dimensions, v):
                if dim.kind == "initial":
                    q0[dim.index[0]] = x
                elif dim.kind == "obstacle":
                    centers[dim.index[0]][dim.index[1]] = x
                else:
                    i, a, stop = dim.index
                    w[a:stop, i] = x
            rng = np.random.default_rng([seed, first + b])
            generator = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
            out.append(EpisodeDraw(q0, tuple((c, o.radius) for c, o in zip(centers, sc.obstacles)), w, generator))
        return out

    def tensors(self, Z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``draws`` on tensors, differentiable in ``Z (B, d)``: initial states ``(B, n)``, obstacle
        centres ``(B, L, 2)`` and radii ``(B, L)``, disturbances ``(B, K, n)``."""
        sc, B = self.synth.scenario, Z.shape[0]
        like = dict(dtype=Z.dtype, device=Z.device)
        v = torch.as_tensor(self.low, **like) + torch.as_tensor(self.span, **like) * Z.clamp(0.0, 1.0)
        q0 = torch.as_tensor(self.q_fixed, **like).expand(B, -1).clone()
        w = torch.as_tensor(self.w_fixed, **like).expand(B, -1, -1).clone()
        centers = torch.as_tensor(np.array([o.center for o in sc.obstacles], dtype=float).reshape(-1, 2),
                                  **like).expand(B, -1, -1).clone()
        radii = torch.as_tensor([o.radius for o in sc.obstacles], **like).expand(B, -1)
        for c, dim in enumerate(self.dimensions):
            if dim.kind == "initial":
                q0[:, dim.index[0]] = v[:, c]
            elif dim.kind == "obstacle":
                centers[:, dim.index[0], dim.index[1]] = v[:, c]
            else:
                i, a, stop = dim.index
                w[:, a:stop, i] = v[:, c, None]
        return q0, centers, radii, w
