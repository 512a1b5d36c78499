"""Checked specs to vectorized, differentiable torch robustness functions.

``compile(spec, semantics=...)`` returns a ``Robustness`` module. Semantics: ``standard``
(max/min), ``agm`` (arithmetic-geometric mean, ACC 2019), ``agm-unshifted`` (the seed paper's
code) and ``smooth`` (log-sum-exp with a temperature); see docs/semantics.md. Torch is imported
on first use of anything but ``SEMANTICS_NAMES``.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from ..errors import StlTraceError, StlWarning
from .names import SEMANTICS_NAMES

if TYPE_CHECKING:
    import torch

    from ..parse.check import Spec
    from ..parse.document import Document
    from .module import Robustness
    from .semantics import Semantics

__all__ = [
    "compile", "Robustness", "StlTraceError", "StlWarning", "SEMANTICS", "SEMANTICS_NAMES", "Semantics", "Monoid",
    "Standard", "Agm", "AgmUnshifted", "Smooth", "make_semantics",
]

_LAZY = {"Robustness": ".module", **{n: ".semantics" for n in (
    "SEMANTICS", "Semantics", "Monoid", "Standard", "Agm", "AgmUnshifted", "Smooth", "make_semantics")}}


def compile(  # noqa: A001 - the natural name; shadows the builtin only inside this module
    spec: "Spec | Document",
    semantics: "str | Semantics" = "standard",
    *,
    dtype: "torch.dtype | None" = None,
    device: "torch.device | str | None" = None,
    normalize: bool = False,
    check_finite: bool = True,
    temperature: float = 10.0,
    fused: bool = True,
    threads: int | None = None,
    dt: float | None = None,
) -> "Robustness":
    """The robustness function of ``spec`` (a ``Spec``, or a ``Document`` with one spec).

    ``dtype`` defaults to float64. ``normalize=True`` divides every predicate by its largest
    magnitude over the declared signal ranges, so that it lies in [-1, 1] (what AGM needs);
    without it, AGM warns about predicates that can leave [-1, 1]. ``temperature`` is the
    ``smooth`` semantics' sharpness. ``check_finite`` rejects NaN and infinite samples with an
    error that names the signal and sample. ``fused=False`` keeps small inputs on the torch graph
    too (by default they run one generated numpy kernel: same values, less overhead). ``threads``
    caps the torch threads of one evaluation (default: ``STLC_THREADS``, else the free cores;
    inputs below ``stlc.threads.PARALLEL_MIN_ELEMENTS`` run on one). ``dt`` (seconds) turns
    intervals written in seconds (``always[0, 2s]``) into steps of that sampling period
    (``stlc.parse.timing``); a spec with such intervals needs it.
    """
    import torch

    from ..parse.document import Document
    from .module import Robustness
    from .semantics import Semantics, make_semantics

    if isinstance(spec, Document):
        spec = spec.spec()
    if dt is not None:
        from ..parse.timing import resolve_durations

        spec = resolve_durations(spec, dt)
    sem = semantics if isinstance(semantics, Semantics) else make_semantics(semantics, temperature=temperature)
    return Robustness(spec, sem, dtype=dtype or torch.float64, device=device, normalize=normalize,
                      check_finite=check_finite, fused=fused, threads=threads)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _CallableStage(types.ModuleType):
    """Lets ``stlc.compile(spec)`` call ``compile`` although ``stlc.compile`` names this package."""

    def __call__(self, *args, **kwargs) -> "Robustness":
        return compile(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableStage
