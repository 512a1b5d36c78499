"""The ``Trace``: samples of named signals over time, as every reader returns them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trace"]


@dataclass(frozen=True)
class Trace:
    """Samples of named signals: ``values[k, j]`` is signal ``names[j]`` at step ``k``."""

    source: str
    names: tuple[str, ...]
    values: np.ndarray
    time: np.ndarray | None = None
    label: str | None = None
    warnings: tuple[str, ...] = field(default=())

    @property
    def samples(self) -> int:
        return int(self.values.shape[0])

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]

    def mapping(self, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """``name -> (samples,)`` for ``names`` (default: all columns)."""
        return {n: self.column(n) for n in (names or self.names)}
