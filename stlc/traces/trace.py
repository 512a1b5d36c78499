"""The ``Trace``: samples of named signals over time, as every reader returns them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trace", "RESAMPLED_LIMIT", "grid_count"]

#: The most samples resampling may make (``--rate``): a typo such as 1e9 is an error, not gigabytes.
RESAMPLED_LIMIT = 50_000_000


@dataclass(frozen=True)
class Trace:
    """Samples of named signals: ``values[k, j]`` is signal ``names[j]`` at step ``k``; ``time[k]`` its
    time stamp in seconds (an MCAP trace's from its start, made from integer nanoseconds, the start's
    log time in ``start_ns``; a CSV trace's as its time column says)."""

    source: str
    names: tuple[str, ...]
    values: np.ndarray
    time: np.ndarray | None = None
    label: str | None = None
    warnings: tuple[str, ...] = field(default=())
    start_ns: int | None = None

    @property
    def samples(self) -> int:
        return int(self.values.shape[0])

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]

    def period(self) -> float:
        """The sampling period in seconds of a uniformly sampled trace (every step within 1e-6 of
        the mean, relatively); ``ValueError`` saying why when there is none."""
        if self.time is None:
            raise ValueError("the trace has no time stamps (a CSV file needs a t or time column in seconds)")
        steps = np.diff(self.time)
        if steps.size == 0:
            raise ValueError("the trace has one sample: no sampling period")
        mean = float(self.time[-1] - self.time[0]) / steps.size
        # within 1e-6 of the mean, or of what stamps of this magnitude can say (wall-clock seconds in a
        # CSV column: about 2.4e-7 s near 1.7e9 s)
        rounding = 8 * float(np.spacing(np.max(np.abs(self.time[[0, -1]]))))
        off = np.flatnonzero(np.abs(steps - mean) > 1e-6 * abs(mean) + rounding)
        if not mean > 0 or off.size:
            k = int(off[0]) if off.size else 0
            raise ValueError(f"its time stamps are not uniformly spaced (the step after sample {k} is "
                             f"{float(steps[k]):.9g} s, the mean {mean:.9g} s); intervals in seconds need a "
                             "uniform trace: resample it with --rate HZ")
        # the mean is known to within the stamps' rounding over the span: the shortest decimal there is the
        # period (0.1000000059 s from wall-clock stamps is 0.1 s, so 2 s is 20 periods, not 19.99999)
        return _shortest(mean, 2 * rounding / steps.size)

    def resampled(self, rate: float) -> Trace:
        """The trace on ``start, start + 1/rate, ...`` up to its last time stamp, each signal at its
        last value at or before each grid time (zero-order hold, as MCAP topics are aligned)."""
        if self.time is None:
            raise ValueError("the trace has no time stamps to resample (a CSV file needs a t or time column in "
                             "seconds)")
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"expected a finite number of samples per second above 0, got {rate!r}")
        start, end = float(self.time[0]), float(self.time[-1])
        try:
            count = grid_count((end - start) * rate)
        except ValueError as exc:
            raise ValueError(f"{rate:g} samples a second over {end - start:g} s gives {exc}") from None
        grid = np.arange(count) / rate  # from the start: exact multiples of the period, whatever the epoch
        index = np.searchsorted(self.time - start, grid + 1e-9 * max(1.0, end - start), side="right") - 1
        notes = tuple(w for w in self.warnings if "not uniformly spaced" not in w)  # no longer true
        return Trace(self.source, self.names, self.values[index], grid, self.label, notes, self.start_ns)

    def mapping(self, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """``name -> (samples,)`` for ``names`` (default: all columns)."""
        return {n: self.column(n) for n in (names or self.names)}


def grid_count(periods: float) -> int:
    """The samples of a uniform grid ``periods`` sampling periods long (a float: 1e300 s at 1e9 Hz
    is beyond any integer), or ``ValueError`` where they are more than ``RESAMPLED_LIMIT``."""
    if not periods < RESAMPLED_LIMIT:
        count = f"{math.floor(periods + 1e-9) + 1:,}" if periods < 1e18 else f"{periods:.3g}"
        raise ValueError(f"{count} samples, more than the {RESAMPLED_LIMIT:,} a resampled trace may have; "
                         "choose a lower rate")
    return math.floor(periods + 1e-9) + 1


def _shortest(value: float, within: float) -> float:
    """The number with the fewest significant digits within ``within`` of ``value`` (``value`` itself
    where none is closer than full precision)."""
    for digits in range(1, 18):
        candidate = float(f"{value:.{digits}g}")
        if abs(candidate - value) <= within:
            return candidate
    return value
