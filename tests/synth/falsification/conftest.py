"""A small problem to falsify: a single integrator that must reach x >= 1 within 5 steps from
x0 in [0, 1], y0 in [0, 1], under a disturbance; and case study 1's scenario for the RNN loops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stlc.synth import SynthConfig

REACH_STL = """signal x, y
spec reach = eventually[0, 5] x >= 1
"""
REACH_TOML = """name = "reach"
[dynamics]
name = "single-integrator"
low = [-0.3, -0.3]
high = [0.3, 0.3]
[initial]
x = [0.0, 1.0]
y = [0.0, 1.0]
[disturbance]
x = [-0.01, 0.01]
"""

#: A Python policy (the falsifier's policy API): full speed where x0 > 0.4, else a crawl, so that
#: exactly the starts x0 <~ 0.4 fail (the disturbance moves the boundary a little).
POLICY_PY = """import numpy as np

def policy(history, k):
    fast = history[:, 0, 0] > 0.4
    return np.stack([np.where(fast, 0.3, 0.05), np.zeros(len(history))], axis=1)

def wrong_shape(history, k):
    return np.zeros(3)

def not_finite(history, k):
    return np.full((len(history), 2), np.nan)

def raising(history, k):
    return 1 / 0
"""


@pytest.fixture
def reach(tmp_path: Path) -> tuple[Path, Path, Path]:
    spec, scenario, policy = tmp_path / "reach.stl", tmp_path / "reach.toml", tmp_path / "reach_policy.py"
    spec.write_text(REACH_STL)
    scenario.write_text(REACH_TOML)
    policy.write_text(POLICY_PY)
    return spec, scenario, policy


@pytest.fixture
def reach_synth(reach):
    spec, scenario, _ = reach
    return SynthConfig.from_files(spec, scenario, method="direct").build()


def small_policy(synth, seed: int = 0, hidden: int = 8, double: bool = True):
    """A random float64 LSTM over the synthesizer's model (fast, and exactly differentiable)."""
    import torch

    from stlc.synth.learning.rnn import LstmPolicy

    torch.manual_seed(seed)
    n = synth.dynamics.n
    policy = LstmPolicy(n, synth.dynamics.m, synth.dynamics.u_low, synth.dynamics.u_high, np.full(n, 3.0),
                        np.full(n, 2.0), hidden, 1, 0.0)
    return policy.double().eval() if double else policy.eval()
