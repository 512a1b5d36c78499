"""Robustness of the seed paper's authors' satisfying trajectories under every semantics.

    python examples/reference_data.py

The datasets (tests/data/Q_case*.npy, from the authors' STL-RNN repository) hold the state
trajectories the paper trained its RNN on. The paper reports a mean normalised robustness of
0.0423 for case study 1's dataset, computed with the unshifted AGM and with G applied from step 1
(specs/cs1.stl applies it from step 0, as the paper's formula reads).
"""

from pathlib import Path

import numpy as np
import torch

import stlc

ROOT = Path(__file__).resolve().parents[1]
CASES = [("case1", "cs1.stl", "phi1"), ("case2", "cs2.stl", "phi2")]

for case, spec_file, name in CASES:
    states = np.load(ROOT / "tests" / "data" / f"Q_{case}.npy")  # (N, n, K + 1)
    doc = stlc.load(ROOT / "specs" / spec_file)
    trace = torch.from_numpy(states).permute(0, 2, 1)  # (N, K + 1, n): channels in doc.signals order
    print(f"{spec_file} {name}: {trace.shape[0]} trajectories of {trace.shape[1]} steps")
    for semantics in ("standard", "agm", "agm-unshifted", "smooth"):
        values = stlc.compile(doc.spec(name), semantics)(trace)
        print(f"  {semantics:14s} mean {values.mean().item():+.4f}  min {values.min().item():+.4f}  "
              f"positive {int((values > 0).sum())}/{len(values)}")
