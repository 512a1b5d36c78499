"""A checked spec as a batched, differentiable torch robustness function.

``Robustness`` evaluates a resolved formula over traces ``(batch, time, n)`` (channels in the
document's signal order) or a mapping ``name -> (batch, time)``. Each sub-formula yields a tensor
``(batch, T - horizon(sub))``: its robustness at every time where its horizon fits, so that the
robustness signal of the whole spec has ``T - horizon`` samples and ``forward`` (time 0) evaluates
only the first ``horizon + 1`` samples.

Extension hooks (public, for subclasses): ``predicate_values`` (a predicate's values at every
sample), ``constant`` (``true``/``false``) and ``negate`` decide what flows through the formula, so
a subclass can carry other values through the same kernels: the prefix monitor carries
``[lower, upper]`` intervals, the planner tightens predicates by a margin.
``evaluate_unchecked`` runs the formula on a trace tensor without input checks;
``predicates``, ``predicate_range``, ``predicate_scale`` and ``signal_index`` describe the spec's
predicates and channels.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..parse import ast
from .. import allocator
from ..parse.check import Spec
from ..errors import StlTraceError, StlWarning, trace_error
from ..nesting import deep
from ..threads import limited, threads_for
from .arrays import FUTURE_OPERATORS, SpecPredicates, future_operands, past_window_bounds
from .expression import evaluate_expression
from .semantics import Agm, Semantics
from .fused import FUSED_MAX_ELEMENTS, SEGMENT_ELEMENTS, Kernel, NotFused, fused_kernel, run_segmented

__all__ = ["Robustness", "StlTraceError", "StlWarning"]


class Robustness(torch.nn.Module, SpecPredicates):
    """The robustness of one spec under one semantics.

    ``module(trace)`` is the robustness at time 0, shape ``(batch,)``; ``module.signal(trace)`` the
    robustness at every time where the horizon fits, shape ``(batch, T - horizon)``;
    ``module.at(trace, t)`` the robustness at time ``t``. An unbatched trace ``(T, n)`` gives
    unbatched results.
    """

    def __init__(self, spec: Spec, semantics: Semantics, *, dtype: torch.dtype = torch.float64,
                 device: torch.device | str | None = None, normalize: bool = False, check_finite: bool = True,
                 fused: bool = True, threads: int | None = None):
        super().__init__()
        allocator.tune()  # once per process: long traces' arrays reuse memory instead of faulting pages in
        if not isinstance(spec, Spec):
            raise TypeError(f"expected a checked Spec (doc.spec(name)), got {type(spec).__name__}")
        if dtype not in (torch.float64, torch.float32, torch.float16, torch.bfloat16):
            raise TypeError(f"robustness needs a floating-point dtype, got {dtype}")
        self._read_spec(spec)
        self.semantics = semantics
        self.dtype = dtype
        self.device = None if device is None else torch.device(device)
        self.check_finite = check_finite
        self._numbers: dict[tuple[float, torch.dtype, torch.device], torch.Tensor] = {}
        #: Whether small float64 CPU inputs without autograd may run the fused numpy kernel (``fused``).
        self.fused = fused
        self._kernel: Kernel | None | bool = False  # False: not generated yet; None: the formula is not fused
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be a positive number of threads or None, got {threads!r}")
        #: The most torch threads one evaluation uses (None: ``STLC_THREADS`` or the free cores; ``stlc.threads``).
        self.threads = threads
        if normalize:
            self._normalise()
        elif isinstance(semantics, Agm):
            self._warn_off_unit_range()

    # -- predicates and normalisation (``SpecPredicates``: predicates, predicate_range, _normalise, _where)
    def _warn_off_unit_range(self) -> None:
        """One warning for each of the first ``SHOWN_RANGE_WARNINGS`` predicates off [-1, 1], then one
        that counts the rest (a spec of 10^4 predicates gets a few lines, not 10^4)."""
        off = []
        for p in self.predicates():
            lo, hi = self.predicate_range(p)
            if lo < -1 or hi > 1:
                off.append((p, lo, hi))
        for p, lo, hi in off[:SHOWN_RANGE_WARNINGS]:
            self._warn(f"{self._where(p)} ranges over [{lo:g}, {hi:g}] on the declared signal ranges; AGM expects "
                       "predicates in [-1, 1]: scale it in the spec, or normalise (normalize=True in Python, "
                       "normalize = true in a synthesis scenario)")
        if len(off) > SHOWN_RANGE_WARNINGS:
            self._warn(f"{len(off) - SHOWN_RANGE_WARNINGS:,} more predicates range beyond [-1, 1] on the declared "
                       "signal ranges")

    def _warn(self, msg: str) -> None:
        self.warnings.append(msg)
        warnings.warn(msg, StlWarning, stacklevel=_caller_level())

    # -- inputs
    def _as_tensor(self, trace: Any, samples: int | None = None) -> tuple[torch.Tensor, bool]:
        """``(batch, time, n)`` in this module's dtype and device; only the first ``samples``."""
        if isinstance(trace, Mapping):
            missing = [s for s in self.used if s not in trace]
            if missing:
                have = ", ".join(map(str, trace)) or "none"
                raise trace_error(f"missing signal(s) {', '.join(missing)} (the trace has: {have})")
            present = [s for s in self.signal_names if s in trace]
            first = torch.as_tensor(trace[present[0]]) if present else None
            shape = first.shape if first is not None else None
            columns = []
            for name in self.signal_names:
                if name in trace:
                    col = torch.as_tensor(trace[name])
                    if shape is not None and col.shape != shape:
                        raise trace_error(f"signal '{name}' has shape {tuple(col.shape)}, others {tuple(shape)}")
                    columns.append((col[..., :samples] if samples is not None else col).to(self.dtype))
                else:  # not read by this spec: any value will do
                    columns.append(None)
            if shape is None:
                raise trace_error(f"the trace has none of the signals {', '.join(self.signal_names)}")
            device = self.device or first.device
            like = next(c for c in columns if c is not None)
            columns = [torch.zeros_like(like) if c is None else c for c in columns]
            x = torch.stack([c.to(device) for c in columns], dim=-1)
        else:
            if isinstance(trace, np.ndarray):
                trace = torch.from_numpy(trace)
            if not isinstance(trace, torch.Tensor):
                raise TypeError(f"a trace is a tensor (batch, time, n) or a mapping name -> (batch, time), "
                                f"got {type(trace).__name__}")
            x = trace
            if x.dim() not in (2, 3):
                raise trace_error(f"a trace tensor has shape (batch, time, n) or (time, n), got {tuple(x.shape)}")
            if x.shape[-1] != len(self.signal_names):
                raise trace_error(f"the trace has {x.shape[-1]} channels but the spec declares "
                                   f"{len(self.signal_names)} signals ({', '.join(self.signal_names)})")
            if samples is not None and samples < x.shape[-2]:
                x = x[..., :samples, :]
            if x.dtype != self.dtype or (self.device is not None and x.device != self.device):
                x = x.to(dtype=self.dtype, device=self.device or x.device)
        unbatched = x.dim() == 2
        if unbatched:
            x = x.unsqueeze(0)
        if self.check_finite and not _all_finite(x):
            used_idx = [self.signal_index[s] for s in self.used]
            part = x[..., used_idx]
            bad = ~torch.isfinite(part)
            if bool(bad.any()):
                b, t, c = (int(v) for v in bad.nonzero()[0])
                raise trace_error(f"signal '{self.used[c]}' is {part[b, t, c].item()} at sample {t}"
                                   + (f" of trace {b}" if x.shape[0] > 1 else ""))
        return x, unbatched

    def _need(self, x: torch.Tensor, samples: int, what: str) -> None:
        if x.shape[1] < samples:
            raise trace_error(f"{what} needs at least {samples} samples (horizon {self.horizon}), "
                               f"the trace has {x.shape[1]}")

    # -- public evaluation
    def forward(self, trace: Any) -> torch.Tensor:
        """Robustness at time 0: ``(batch,)``, or a scalar for an unbatched trace.

        Only the first ``horizon + 1`` samples are read (and checked), or all of them when the spec
        has an unbounded future operator.
        """
        reads = None if self.unbounded else self.horizon + 1
        fast = self._fused_signal(trace, reads, first=True)
        if fast is not None:
            return fast
        x, unbatched = self._as_tensor(trace, samples=reads)
        self._need(x, self.horizon + 1, "the robustness at time 0")
        out = self._evaluate(x)[:, 0]
        return out[0] if unbatched else out

    def signal(self, trace: Any) -> torch.Tensor:
        """Robustness at every time where the horizon fits: ``(batch, T - horizon)``."""
        fast = self._fused_signal(trace, None)
        if fast is not None:
            return fast
        x, unbatched = self._as_tensor(trace)
        self._need(x, self.horizon + 1, "the robustness signal")
        out = self._evaluate(x)
        return out[0] if unbatched else out

    def at(self, trace: Any, t: int) -> torch.Tensor:
        """Robustness at time ``t`` (past operators see samples 0..t)."""
        if t < 0:
            raise trace_error(f"time {t} is negative")
        x, unbatched = self._as_tensor(trace, samples=None if self.unbounded else t + self.horizon + 1)
        self._need(x, t + self.horizon + 1, f"the robustness at time {t}")
        out = self._evaluate(x)[:, t]
        return out[0] if unbatched else out

    def _fused_signal(self, trace: Any, samples: int | None, first: bool = False) -> torch.Tensor | None:
        """The robustness signal of the first ``samples`` samples (its first value where ``first``)
        by the fused kernel, where the trace is a CPU tensor of this module's float64 that passes
        every input check at a glance; None for anything else (the general path then checks it and
        says what is wrong). This path is hot on small inputs: each step is the cheapest form of
        its check (measured: ``benchmarks/robustness.py --small``)."""
        if type(trace) is not torch.Tensor or not trace.is_cpu or trace.dtype is not torch.float64:
            return None
        shape = trace.shape
        if len(shape) not in (2, 3) or shape[-1] != len(self.signal_names):
            return None
        if trace.requires_grad:
            if torch.is_grad_enabled():
                return None
            trace = trace.detach()
        if not self.fused or self.dtype is not torch.float64 or self.device not in (None, _CPU):
            return None
        kernel = self._kernel if self._kernel is not False else self._fused_kernel_for_dtype()
        if kernel is None:
            return None
        values = trace.numpy()
        if len(shape) == 2:
            values = values[None]
        if samples is not None and samples < values.shape[1]:
            values = values[:, :samples]
        if values.shape[1] <= self.horizon:
            return None
        if values.size <= FUSED_MAX_ELEMENTS and self.check_finite and kernel.quiet:  # type: ignore[attr-defined]
            out = kernel(values.transpose(0, 2, 1), True)  # one call; it warns on no input: no errstate
        elif values.size > FUSED_MAX_ELEMENTS and not self._segments(values.shape):
            return None
        else:
            out = self._checked_kernel(kernel, values)
        if out is None:
            return None
        if first:
            out = out[:, 0]
        if len(shape) == 2:  # numpy's indexing is cheaper than torch's; a 0-d array, not a numpy scalar
            out = out.reshape(out.shape[1:])
        # contiguous: a kernel that ends in a time reversal (since) returns a view with negative strides
        return torch.from_numpy(_positive_strides(out))

    def _checked_kernel(self, kernel: Kernel, values: np.ndarray) -> np.ndarray | None:
        """The kernel on ``values`` ``(batch, T, n)`` under numpy's silence, with the input and NaN
        checks (by its predicate values where it can); None where a check fails."""
        h, back = self.horizon, self.past_depth
        if self.check_finite and kernel.quiet:  # type: ignore[attr-defined]
            return run_segmented(kernel, values, h, back, True)  # it warns on no input: no errstate
        with np.errstate(all="ignore"):  # one context for the checks and the kernel
            if not self.check_finite:
                return run_segmented(kernel, values, h, back)
            if kernel.checks_finite:  # type: ignore[attr-defined]
                return run_segmented(kernel, values, h, back, True)  # its predicate values decide both checks
            if not _finite(values):
                return None
            out = run_segmented(kernel, values, h, back)
            return None if _has_nan(out) else out

    def _segments(self, shape: tuple[int, ...]) -> bool:
        """Whether an input of ``shape`` ``(batch, T, n)`` over ``FUSED_MAX_ELEMENTS`` still runs the kernel, in
        pieces: under the standard semantics (exact whatever the cuts) where a row fits one piece or the past
        depth is finite."""
        return self._kernel.segmentable and (  # type: ignore[union-attr]
            shape[-2] * shape[-1] <= SEGMENT_ELEMENTS or math.isfinite(self.past_depth))

    def _fused_kernel_for_dtype(self) -> Kernel | None:
        """The kernel, generated on first use (None where the formula is not fused)."""
        if self._kernel is False:
            self._kernel = self._generate_kernel()
        return self._kernel  # type: ignore[return-value]

    #: Traces are evaluated in groups of about this many samples, so that intermediate results
    #: stay in cache (measured: 3-10 times faster than one pass over a large batch).
    chunk_samples = 1 << 20

    def _evaluate(self, x: torch.Tensor) -> torch.Tensor:
        per_chunk = max(1, self.chunk_samples // max(1, x.shape[1]))
        if x.shape[0] <= per_chunk:
            out = self.evaluate_unchecked(x)
        else:
            out = torch.cat([self.evaluate_unchecked(part) for part in x.split(per_chunk)], dim=0)
        if self.check_finite and _any_nan(out):
            b, t = (int(v) for v in torch.isnan(out).nonzero()[0][-2:])
            raise trace_error(f"the robustness at time {t}" + (f" of trace {b}" if out.shape[-2] > 1 else "")
                               + f" is undefined (NaN): {self._undefined_predicate(x, b)}")
        return out

    def _undefined_predicate(self, x: torch.Tensor, b: int) -> str:
        """Which predicate is undefined first in trace ``b`` of ``x`` ``(batch, T, n)``, and at which sample."""
        channels = x[b : b + 1].transpose(1, 2).contiguous()
        first: tuple[int, ast.Predicate] | None = None
        with torch.no_grad():
            for p in self.predicates():
                nan = torch.isnan(Robustness.predicate_values(self, p, channels)[0]).nonzero()
                if len(nan) and (first is None or int(nan[0, 0]) < first[0]):
                    first = (int(nan[0, 0]), p)
        what = "(sqrt or log of a negative number, 0 / 0, a negative base to a fractional power, ...)"
        if first is None:
            return f"an expression of the spec is undefined on the trace {what}"
        return f"{self._where(first[1])} is undefined at sample {first[0]} {what}"

    def evaluate_unchecked(self, x: torch.Tensor) -> torch.Tensor:
        """The robustness signal of ``x`` ``(batch, T, n)``, without the input and NaN checks."""
        kernel = self.fused_kernel(x)
        if kernel is not None:
            with np.errstate(all="ignore"):  # as torch, 0/0 is NaN (reported by the caller), not a warning
                # contiguous: a kernel that ends in a time reversal (since) returns a view with negative strides
                return torch.from_numpy(_positive_strides(
                    run_segmented(kernel, x.detach().numpy(), self.horizon, self.past_depth)))
        if x.device.type != "cpu":
            return self._evaluate_graph(x)
        with limited(threads_for(x.numel(), self.threads)):
            return self._evaluate_graph(x)

    def fused_kernel(self, x: torch.Tensor) -> Kernel | None:
        """The generated numpy kernel (``fused.py``) where it may evaluate ``x``: a float64 module and input on the CPU,
        no autograd, at most ``FUSED_MAX_ELEMENTS`` elements (or any number, in pieces: ``_segments``), a formula
        it covers, and this class's own extension hooks (a subclass that changes what flows through the formula
        gets the graph)."""
        if not (self.fused and self.dtype == x.dtype == torch.float64 and x.device.type == "cpu"
                and not (x.requires_grad and torch.is_grad_enabled())):
            return None
        kernel = self._fused_kernel_for_dtype()
        if kernel is None or x.numel() > FUSED_MAX_ELEMENTS and not self._segments(x.shape[-3:]):
            return None
        return kernel

    def _generate_kernel(self) -> Kernel | None:
        if any(getattr(type(self), hook) is not getattr(Robustness, hook) for hook in _HOOKS):
            return None
        try:
            kernel, _ = fused_kernel(self.spec.formula, self.semantics, self.signal_index, self.predicate_scale,
                                     self._torch_predicate)
        except NotFused:
            return None
        except (SyntaxError, RecursionError, MemoryError):  # code nested deeper than Python compiles: the graph
            return None
        return kernel

    def _torch_predicate(self, node: ast.Predicate, s: np.ndarray) -> np.ndarray:
        """A predicate by torch, on the graph's layout: torch's vectorized ``sin`` and the like may
        round differently on strided inputs, so the channels are made contiguous first."""
        return self.predicate_values(node, torch.from_numpy(np.ascontiguousarray(s))).numpy()

    @deep
    def _evaluate_graph(self, x: torch.Tensor) -> torch.Tensor:
        """The torch graph's robustness signal (differentiable, any device and dtype)."""
        channels = x.transpose(1, 2).contiguous()  # (batch, n, T): each signal contiguous in time
        memo: dict[int, torch.Tensor] = {}
        out = self._formula(self.spec.formula, channels, memo)
        return out.expand(*out.shape[:-2], x.shape[0], x.shape[1] - self.horizon)

    @deep
    def node_signals(self, trace: Any) -> tuple[dict[int, np.ndarray], np.ndarray]:
        """The robustness signal of every sub-formula of one trace, by ``id(node)``, and the trace as
        ``(T, n)`` floats: what ``explain`` walks to find where the robustness is attained."""
        x, _ = self._as_tensor(trace)
        x = x[:1]
        self._need(x, self.horizon + 1, "the robustness signal")
        memo: dict[int, torch.Tensor] = {}
        with torch.no_grad():
            self._formula(self.spec.formula, x.transpose(1, 2).contiguous(), memo)
        return {k: v.detach().cpu().double().numpy().reshape(-1) for k, v in memo.items()}, \
            x[0].detach().cpu().double().numpy()

    # -- extension hooks: what flows through the formula (overridden by the prefix monitor, the planner)
    def predicate_values(self, node: ast.Predicate, x: torch.Tensor) -> torch.Tensor:
        """The predicate's robustness at every sample: ``(batch, T)``."""
        left, right = self._expr(node.left, x), self._expr(node.right, x)
        value = left - right if node.op in (">=", ">") else right - left
        scale = self.predicate_scale.get(id(node))
        if scale is not None:
            value = value / scale
        return value.expand(x.shape[0], x.shape[2])

    def constant(self, value: float, x: torch.Tensor) -> torch.Tensor:
        """The values of ``true``/``false`` (``value`` is ``top``/``bottom``) at every sample."""
        return torch.full((x.shape[0], x.shape[2]), value, dtype=x.dtype, device=x.device)

    def negate(self, values: torch.Tensor) -> torch.Tensor:
        """The values of ``not`` applied to ``values``."""
        return -values

    # -- formulas: (batch, L) tensors, L = T - horizon(node)
    def _formula(self, node: ast.Node, x: torch.Tensor, memo: dict[int, torch.Tensor]) -> torch.Tensor:
        key = id(node)
        if key in memo:
            return memo[key]
        out = self._formula_uncached(node, x, memo)
        memo[key] = out
        return out

    def _formula_uncached(self, node: ast.Node, x: torch.Tensor, memo) -> torch.Tensor:
        """The robustness of ``node``: ``(batch, L)``; ``x`` is ``(batch, n, T)``."""
        sem = self.semantics
        f = lambda n: self._formula(n, x, memo)  # noqa: E731
        if isinstance(node, ast.Ref):
            return f(node.body)
        if isinstance(node, ast.Predicate):
            return self.predicate_values(node, x)
        if isinstance(node, ast.BoolConst):
            return self.constant(sem.top if node.value else sem.bottom, x)
        if isinstance(node, ast.Not):
            return self.negate(f(node.operand))
        if isinstance(node, (ast.And, ast.Or)):
            parts = [f(o) for o in node.operands]
            length = min(p.shape[-1] for p in parts)
            parts = [p[..., :length] for p in parts]
            return sem.conj_many(parts) if isinstance(node, ast.And) else sem.disj_many(parts)
        if isinstance(node, ast.Implies):
            left, right = _align(self.negate(f(node.left)), f(node.right))
            return sem.disj_many([left, right])
        if isinstance(node, ast.Iff):
            a, b = _align(f(node.left), f(node.right))
            neg = self.negate
            return sem.conj_many([sem.disj_many([neg(a), b]), sem.disj_many([neg(b), a])])
        if isinstance(node, FUTURE_OPERATORS):
            return self.future_values(node, [f(o) for o in future_operands(node)])
        if isinstance(node, (ast.Historically, ast.Once)):
            child = f(node.operand)
            conj = isinstance(node, ast.Historically)
            lo, hi = past_window_bounds(node.interval.lo, node.interval.hi, child.shape[-1])
            if lo is None:  # the window starts before the trace does, at every sample
                return self.constant(sem.top if conj else sem.bottom, x)[..., : child.shape[-1]]
            return sem.past_window_conj(child, lo, hi) if conj else sem.past_window_disj(child, lo, hi)
        if isinstance(node, ast.Prev):
            child = f(node.operand)
            head = torch.full_like(child[..., :1], sem.prev_fill())
            return torch.cat([head, child[..., :-1]], dim=-1)
        if isinstance(node, ast.Since):
            left, right = _align(f(node.left), f(node.right))
            lo, hi = past_window_bounds(node.interval.lo, node.interval.hi, left.shape[-1])
            if lo is None:
                return self.constant(sem.bottom, x)[..., : left.shape[-1]]
            return sem.since(left, right, lo, hi)
        raise TypeError(f"not a resolved formula node: {type(node).__name__}")

    def future_values(self, node: ast.Node, operands: list[torch.Tensor]) -> torch.Tensor:
        """A future operator (``FUTURE_OPERATORS``) applied to its operands' values (``future_operands``
        order): a subclass that changes what a window reads past the trace's end calls it with its own."""
        sem = self.semantics
        if isinstance(node, ast.Next):
            return operands[0][..., 1:]
        if isinstance(node, ast.Until):
            left, right = _align(*operands)
            if node.interval.hi is None:
                return sem.until_unbounded(left, right, node.interval.lo)
            return sem.until(left, right, node.interval.lo, node.interval.hi)
        lo, hi = node.interval.lo, node.interval.hi
        shifted = operands[0][..., lo:]
        if hi is None:  # to the end of the trace
            return sem.suffix_conj(shifted) if isinstance(node, ast.Always) else sem.suffix_disj(shifted)
        w = hi - lo + 1
        return sem.window_conj(shifted, w) if isinstance(node, ast.Always) else sem.window_disj(shifted, w)

    # -- arithmetic: tensors broadcastable to (batch, T); ``x`` is (batch, n, T)
    def _expr(self, node: ast.Node, x: torch.Tensor) -> torch.Tensor:
        index = self.signal_index
        return evaluate_expression(node, lambda name: x[:, index[name]], lambda value: self._number(value, x))

    def _number(self, value: float, x: torch.Tensor) -> torch.Tensor:
        key = (value, x.dtype, x.device)
        tensor = self._numbers.get(key)
        if tensor is None:  # made once: a tensor per number per call is a measurable cost
            tensor = self._numbers[key] = torch.tensor(value, dtype=x.dtype, device=x.device)
        return tensor

    def extra_repr(self) -> str:
        return (f"spec={self.spec.name!r}, semantics={self.semantics.describe()!r}, horizon={self.horizon}, "
                f"dtype={self.dtype}")


def _caller_level() -> int:
    """The ``stacklevel`` that makes a warning point at the first frame outside the stlc package."""
    import sys

    package = str(Path(__file__).resolve().parents[1])
    frame, level = sys._getframe(1), 1
    while frame is not None and str(Path(frame.f_code.co_filename).resolve()).startswith(package):
        frame, level = frame.f_back, level + 1
    return level


_CPU = torch.device("cpu")

#: Predicates off AGM's [-1, 1] named one warning each; the rest are counted in one more.
SHOWN_RANGE_WARNINGS = 5

#: What a subclass may override to change the values flowing through the formula (then: no fused kernel).
_HOOKS = ("predicate_values", "constant", "negate", "_formula", "_formula_uncached", "future_values", "_expr",
          "_evaluate_graph")


def _positive_strides(values: np.ndarray) -> np.ndarray:
    """``values`` as torch can take it: a copy where a stride is negative (a time reversal's view; numpy
    calls a length-1 reversed axis contiguous, torch refuses it)."""
    return values.copy() if any(s < 0 for s in values.strides) else values


def _small_cpu_values(x: torch.Tensor) -> np.ndarray | None:
    """``x`` as a numpy view where numpy scans it faster than a torch call would (small, CPU)."""
    if x.device.type == "cpu" and x.numel() <= FUSED_MAX_ELEMENTS and x.dtype in (torch.float64, torch.float32):
        return x.detach().numpy()
    return None


def _finite(values: np.ndarray) -> bool:
    """Every value finite: the sum is, unless it overflows (then look at each). Call under errstate.
    (numpy's own reductions, not BLAS: its threads would oversubscribe a busy machine.)"""
    return math.isfinite(values.sum()) or bool(np.isfinite(values).all())


def _has_nan(values: np.ndarray) -> bool:
    """Some value NaN: then the sum is (so it is for +inf and -inf: then look). Call under errstate."""
    return math.isnan(values.sum()) and bool(np.isnan(values).any())


def _scan(x: torch.Tensor, on_tensor, on_values) -> bool:
    """``on_values`` on a small CPU tensor's numpy view (cheaper than torch's reductions), else ``on_tensor``."""
    values = _small_cpu_values(x)
    if values is None:
        return bool(on_tensor(x))
    with np.errstate(all="ignore"):
        return on_values(values)


def _all_finite(x: torch.Tensor) -> bool:
    return _scan(x, lambda t: torch.isfinite(t).all(), _finite)


def _any_nan(x: torch.Tensor) -> bool:
    return _scan(x, lambda t: torch.isnan(t).any(), _has_nan)


def _align(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    n = min(a.shape[-1], b.shape[-1])
    return a[..., :n], b[..., :n]
