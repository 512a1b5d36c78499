"""Gradient ascent on a spec's robustness: move the 21 waypoints of a trajectory until it
satisfies case study 1's phi1 (visit A or B, then C, avoid Obs).

    python examples/optimize_trajectory.py

The robustness is a differentiable torch function of the trace, so any torch optimizer works.
From this start (a straight line that misses A and B and crosses Obs) the max/min and AGM
landscapes are flat or kinked; the smooth semantics (log-sum-exp, temperature 50) gives useful
gradients everywhere, and its maximiser satisfies phi1 under the other semantics too.
"""

from pathlib import Path

import torch

import stlc

doc = stlc.load(Path(__file__).resolve().parents[1] / "specs" / "cs1.stl")
phi1 = doc.spec("phi1")
smooth = stlc.compile(phi1, "smooth", temperature=50.0)
standard = stlc.compile(phi1, "standard")
agm = stlc.compile(phi1, "agm")

steps = smooth.horizon + 1
line = torch.linspace(0, 1, steps, dtype=torch.float64).unsqueeze(-1)
xy = (torch.tensor([1.0, 1.0]) * (1 - line) + torch.tensor([8.0, 8.0]) * line).requires_grad_(True)
theta = torch.zeros(steps, 1, dtype=torch.float64)  # phi1 does not read theta


def trace() -> torch.Tensor:
    return torch.cat([xy, theta], dim=-1)  # channels in doc.signals order: x, y, theta


optimizer = torch.optim.Adam([xy], lr=0.05)
for iteration in range(2000):
    if standard(trace().detach()).item() > 0.05:
        break
    optimizer.zero_grad()
    (-smooth(trace())).backward()
    optimizer.step()
final = trace().detach()
print(f"after {iteration} iterations: standard {standard(final).item():+.4f}, "
      f"AGM {agm(final).item():+.4f}, smooth {smooth(final).item():+.4f}")
for k in (0, 5, 10, 15, 20):
    print(f"  step {k:2d}: x = {final[k, 0]:.2f}, y = {final[k, 1]:.2f}")
