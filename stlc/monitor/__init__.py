"""Online monitors: feed samples one at a time (or B streams at once) and read, after each, how
the specification stands.

``mode="prefix"``: after sample k, an interval ``[lower, upper]`` that contains the robustness at
time 0 that the complete trace will have, whatever the samples still to come within the declared
signal ranges; the verdict is ``satisfied`` once lower > 0, ``violated`` once upper < 0. At the
horizon lower == upper == the offline robustness.

``mode="stream"``: the robustness signal ``rho(phi, t)`` of a long or endless stream, each value
emitted as soon as the samples up to ``t + horizon`` have arrived, with amortised per-sample cost
independent of window lengths and memory bounded by the horizon. Its interval for time 0 is
``(-inf, inf)`` until ``rho(phi, 0)`` is out, then that value.

The monitors live in ``online`` (which imports torch); this package imports it on first use, so
that ``stlc.monitor.files`` (``stlc check``) and ``verdicts`` load without it.
"""

from __future__ import annotations

import importlib
from typing import Any

from .verdicts import Verdict

__all__ = ["monitor", "PrefixMonitor", "StreamMonitor", "Verdict", "BatchVerdict"]


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    return getattr(importlib.import_module(".online", __name__), name)
