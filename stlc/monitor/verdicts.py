"""What a monitor says after a sample, without importing torch (``stlc check`` and ``stlc monitor``
read it before they know whether they need torch)."""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Verdict", "SATISFIED", "VIOLATED", "UNDECIDED"]

SATISFIED, VIOLATED, UNDECIDED = "satisfied", "violated", "undecided"


class Verdict(NamedTuple):
    """The state of one stream after sample ``t`` (a named tuple: cheap to make per sample).

    ``decided_at`` is the first sample at which the verdict was known; ``values`` (stream mode)
    holds the ``(time, robustness)`` pairs completed by this sample.
    """

    t: int
    lower: float
    upper: float
    verdict: str
    decided_at: int | None
    values: tuple[tuple[int, float], ...] = ()
