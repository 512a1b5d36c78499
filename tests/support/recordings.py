"""A recording that tests of the MCAP writer, reader and commands share: case-study-1 states of the
paper authors' dataset, written with stlc's ``Recorder``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from stlc.record import Recorder
from tests.support import CS1, DATA

STATES = np.load(DATA / "Q_case1.npy")  # (593, 3, 21)
SCENARIO = {
    "name": "case study 1", "workspace": [0, 10, 0, 10],
    "regions": [{"name": "A", "box": [1, 3, 7, 9]}, {"name": "B", "box": [7, 9, 1, 3]},
                {"name": "C", "box": [7, 9, 7, 9]}, {"name": "Obs", "box": [4, 6, 4, 6], "kind": "obstacle"}],
}


def record(path: Path, episodes: int = 3, finish_last: bool = True, **options) -> None:
    """``episodes`` episodes of 21 steps (the last unfinished unless ``finish_last``) at dt = 0.5."""
    rng = np.random.default_rng(0)
    with Recorder(path, state=["x", "y", "theta"], control=["v", "omega"], spec_text=CS1.read_text(),
                  spec_name="phi1", scenario=SCENARIO, dt=0.5, **options) as rec:
        for e in range(episodes):
            obstacles = [{"center": [3.5 + 3 * rng.uniform(), 1.5], "radius": 0.5}]
            ep = rec.episode(seed=e, initial_state=STATES[e, :, 0], obstacles=obstacles)
            for k in range(21):
                ep.step(state=STATES[e, :, k], control=[0.5, 0.1 * k / 20], reference=[0.6, -0.1],
                        cbf=[1.0 + k, 2.5], cbf_changed=k % 3 == 0,
                        monitor=(-math.inf if k < 20 else 0.05, math.inf if k < 3 else 0.2, "undecided"),
                        guard=("planner" if k % 4 == 0 else "rnn", 0.01 * k))
            if e < episodes - 1 or finish_last:
                ep.finish(robustness={"standard": 0.08, "agm": 0.05}, success=True, timings={"seconds": 0.01})
