"""Checked specs to vectorized, differentiable torch robustness functions.

``compile(spec, semantics=...)`` returns a ``Robustness`` module. Semantics: ``standard``
(max/min), ``agm`` (arithmetic-geometric mean, ACC 2019), ``agm-unshifted`` (the seed paper's
code) and ``smooth`` (log-sum-exp with a temperature); see docs/semantics.md.
"""

from __future__ import annotations

import sys
import types

import torch

from ..parse.check import Spec
from ..parse.document import Document
from .module import Robustness, StlTraceError, StlWarning
from .semantics import SEMANTICS, Agm, AgmUnshifted, Semantics, Smooth, Standard, make_semantics

__all__ = [
    "compile", "Robustness", "StlTraceError", "StlWarning", "SEMANTICS", "Semantics", "Standard",
    "Agm", "AgmUnshifted", "Smooth", "make_semantics",
]


def compile(  # noqa: A001 - the natural name; shadows the builtin only inside this module
    spec: Spec | Document,
    semantics: str | Semantics = "standard",
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    normalize: bool = False,
    check_finite: bool = True,
    temperature: float = 10.0,
) -> Robustness:
    """The robustness function of ``spec`` (a ``Spec``, or a ``Document`` with one spec).

    ``normalize=True`` divides every predicate by its largest magnitude over the declared signal
    ranges, so that it lies in [-1, 1] (what AGM needs); without it, AGM warns about predicates that
    can leave [-1, 1]. ``temperature`` is the ``smooth`` semantics' sharpness. ``check_finite``
    rejects NaN and infinite samples with an error that names the signal and sample.
    """
    if isinstance(spec, Document):
        spec = spec.spec()
    sem = semantics if isinstance(semantics, Semantics) else make_semantics(semantics, temperature=temperature)
    return Robustness(spec, sem, dtype=dtype, device=device, normalize=normalize, check_finite=check_finite)


class _CallableStage(types.ModuleType):
    """Lets ``stlc.compile(spec)`` call ``compile`` although ``stlc.compile`` names this package."""

    def __call__(self, *args, **kwargs) -> Robustness:
        return compile(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableStage
