"""The online monitors: ``PrefixMonitor`` (robust satisfaction intervals after each sample),
``StreamMonitor`` (the robustness signal of an endless stream) and ``monitor``, which picks one; the
package docstring (``stlc.monitor``) says what each gives. One stream under the standard semantics
(the float prefix monitor, the generated stream monitor) runs without torch, which is imported where
another path (a batch, AGM, smooth) first needs it."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..compile.arrays import ArrayRobustness, future_operands
from ..errors import StlTraceError, input_error, trace_error
from ..nesting import deep
from ..parse.analysis import past_lag, unbounded_future, unbounded_nodes
from ..parse.timing import has_durations, resolve_durations
from ..parse.check import Spec
from ..parse.document import Document
from .fast import compile_standard_monitor
from ..compile.names import END_POLICIES, INCONCLUSIVE, verdict_of
from .prefix_float import FloatPrefix, NotFloatPrefix
from .prefix_jit import NotCompiled
from .stream import StreamGraph
from .verdicts import SATISFIED, UNDECIDED, VIOLATED, Verdict

if TYPE_CHECKING:
    import torch

__all__ = ["monitor", "PrefixMonitor", "StreamMonitor", "Verdict", "BatchVerdict"]


#: The most memory a prefix monitor's sample buffer may take (it keeps ``horizon + 1`` samples).
PREFIX_MEMORY_LIMIT = 1 << 30
#: One stream's float prefix monitor compiles its step (numba) after this many samples over all its
#: traces: compiling costs 0.2-2 s (the first also imports numba), the compiled step saved 4.7-9.6 us a
#: sample on the case studies (``benchmarks/online.py``).
COMPILE_AFTER = 200_000
#: ... and when its estimated work per sample is at least this: below, numba's call costs what the
#: Python step does (``always[0, 1000] x > 0``, work 5: 3.6 us compiled, 1.8 us in Python).
COMPILE_WORK = 30

#: ``PrefixMonitor.intervals`` bounds this many trace elements (prefixes x samples x signals) per pass.
INTERVAL_BLOCK_ELEMENTS = 1 << 22


@dataclass(frozen=True)
class BatchVerdict:
    """The state of B streams after sample ``t``: tensors ``(B,)``; ``decided_at`` is -1 while
    undecided; ``values`` pairs a time with a tensor ``(B,)``."""

    t: int
    lower: torch.Tensor
    upper: torch.Tensor
    verdict: tuple[str, ...]
    decided_at: torch.Tensor
    values: tuple[tuple[int, torch.Tensor], ...] = ()


def _verdicts(lower: np.ndarray, upper: np.ndarray, complete: bool) -> np.ndarray:
    """0 undecided, 1 satisfied, -1 violated (a complete trace is satisfied only when > 0)."""
    if complete:
        return np.where(lower > 0, 1, -1)
    return np.where(lower > 0, 1, np.where(upper < 0, -1, 0))


_NAMES = {1: SATISFIED, -1: VIOLATED, 0: UNDECIDED, 2: INCONCLUSIVE}


class _Monitor:
    def __init__(self, spec: Spec, semantics: str, batch: int | None, normalize: bool, temperature: float):
        self.spec = spec
        self.semantics = semantics
        self.batch = batch
        #: The spec's channels, predicates and horizon (numpy's evaluator where torch is not needed).
        self._offline = (ArrayRobustness(spec, normalize=normalize, check_finite=False) if semantics == "standard"
                         else _torch_robustness(spec, semantics, temperature, normalize))
        self.horizon = self._offline.horizon
        self.signal_names = self._offline.signal_names
        self._n = len(self.signal_names)
        self.reset()

    def reset(self) -> None:
        """Forget every sample: the monitor starts a new trace."""
        self.t = -1
        self._decided = np.full(self.batch or 1, -1, dtype=np.int64)
        self._code = np.zeros(self.batch or 1, dtype=np.int64)

    def _sample(self, sample: Any) -> np.ndarray:
        """The sample as floats ``(n,)`` or ``(B, n)`` in signal order, checked."""
        where = f"sample {self.t + 1}"
        if isinstance(sample, Mapping):
            missing = [s for s in self._offline.used if s not in sample]
            if missing:
                raise trace_error(f"{where}: missing signal(s) {', '.join(missing)}")
            rows = [sample.get(name, 0.0) for name in self.signal_names]
            values = np.stack([np.asarray(_to_numpy(r), dtype=np.float64) for r in rows], axis=-1)
        else:
            values = np.asarray(_to_numpy(sample), dtype=np.float64)
        shape = (self._n,) if self.batch is None else (self.batch, self._n)
        if values.shape != shape:
            raise trace_error(f"{where}: expected {shape[-1]} values ({', '.join(self.signal_names)})"
                               + (f" for each of {self.batch} streams" if self.batch else "")
                               + f", got shape {values.shape}")
        used = [self._offline.signal_index[s] for s in self._offline.used]
        bad = ~np.isfinite(values[..., used])
        if bad.any():
            idx = np.argwhere(bad)[0]
            name = self._offline.used[idx[-1]]
            stream = f" of stream {idx[0]}" if self.batch is not None else ""
            raise trace_error(f"{where}{stream}: signal '{name}' is {values[tuple(idx[:-1]) + (used[idx[-1]],)]}")
        return values

    def _record(self, lower: np.ndarray, upper: np.ndarray, complete: bool) -> np.ndarray:
        code = _verdicts(lower, upper, complete)
        newly = (self._decided < 0) & (code != 0)
        self._decided[newly] = self.t
        self._code = code
        return code


def _undefined(t: int, stream: int | None = None) -> StlTraceError:
    where = f"sample {t}" if stream is None else f"sample {t} of stream {stream}"
    return trace_error(f"{where}: the robustness is undefined (NaN): an expression of the spec is undefined on "
                        "these values (sqrt or log of a negative number, 0 / 0, a negative base to a fractional "
                        "power, ...)")


def _finite_sum(values) -> bool:
    """True when every value is a finite number (a huge sum overflowing is sent to the full check)."""
    try:
        return math.isfinite(sum(values))
    except TypeError:
        return False


def _to_numpy(x: Any) -> Any:
    torch = sys.modules.get("torch")  # a tensor can only come from a caller that imported torch
    if torch is not None and isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return x


def _torch_robustness(spec: Spec, semantics: str, temperature: float, normalize: bool, kind: str = "plain",
                      **options: Any) -> Any:
    """A torch evaluator of ``spec``: the plain ``Robustness``, the ``IntervalRobustness`` or the
    ``EndRobustness`` (``kind``), imported here (torch) on first need."""
    from ..compile.ends import EndRobustness
    from ..compile.intervals import IntervalRobustness
    from ..compile.module import Robustness
    from ..compile.semantics import make_semantics

    cls = {"plain": Robustness, "interval": IntervalRobustness, "end": EndRobustness}[kind]
    return cls(spec, make_semantics(semantics, temperature=temperature), normalize=normalize, check_finite=False,
               **options)


class PrefixMonitor(_Monitor):
    """Robust satisfaction intervals of ``rho(phi, 0)`` after every sample."""

    @deep
    def __init__(self, spec: Spec, semantics: str = "standard", *, batch: int | None = None,
                 normalize: bool = False, temperature: float = 10.0, dtype: Any = None,
                 device: Any = None, backend: str = "auto",
                 compile_after: int | None = COMPILE_AFTER, end: str = "interval"):
        """``dtype`` (a torch dtype, default float64) and ``device`` are the torch pass's; the float
        monitor (one stream, standard semantics) computes in Python floats."""
        if backend not in ("auto", "float", "compiled", "torch"):
            raise ValueError(f"unknown prefix backend '{backend}'; choose 'auto', 'float', 'compiled' or 'torch'")
        if end not in END_POLICIES:
            raise ValueError(f"unknown end policy {end!r}; choose one of {', '.join(END_POLICIES)}")
        #: What ``finish()`` answers for windows that run past the last sample (``stlc.compile.ends``):
        #: the same bounds as ``stlc check`` on the same samples.
        self.end = end
        self._torch_args = (spec, semantics, temperature, normalize, dtype, device)
        self._torch_parts: tuple | None = None
        info = (ArrayRobustness(spec, normalize=normalize, check_finite=False) if semantics == "standard"
                else self._interval)
        float64 = dtype is None or str(dtype) == "torch.float64"
        #: A future operator reaches to the end of the trace: the verdict waits for ``finish()`` unless
        #: the samples so far decide it; the buffer keeps every sample.
        self.unbounded = info.unbounded
        if self.unbounded and semantics != "standard":
            raise input_error(f"spec '{spec.name}' has a future operator without an upper bound: a prefix monitor "
                              f"can bound its robustness only under 'standard' semantics (min and max do not depend "
                              f"on how many samples are still to come; {semantics} does); check the recorded trace "
                              "offline (stlc check), or give the operator a bound", spec.filename)
        size = (batch or 1) * (info.horizon + 1) * len(info.signal_names) * (8 if float64 else dtype.itemsize)
        if size > PREFIX_MEMORY_LIMIT:
            raise input_error(f"spec '{spec.name}' has horizon {info.horizon:,}: a prefix monitor keeps "
                              f"that many samples ({size / 2**30:,.1f} GiB here, more than the "
                              f"{PREFIX_MEMORY_LIMIT / 2**30:g} GiB it allows); the stream monitor (--mode stream) "
                              "keeps only what its windows need", spec.filename)
        #: One stream under max/min: the float monitor (prefix_float.py), None otherwise.
        self._float: FloatPrefix | None = None
        #: Whether the interval after each sample also holds the answer if the trace ended there: where
        #: a past operator inside an unbounded future one reads known samples from steps after the last
        #: one (``always (prev x > 0)``), continuing the trace can lower the value that ending it gives.
        self._hull_end = end == "interval" and any(
            past_lag(o) > 0 for n in unbounded_nodes(spec.formula) for o in future_operands(n))
        if batch is None and semantics == "standard" and float64 and backend != "torch" and not self._hull_end:
            try:
                self._float = FloatPrefix(spec.formula, info.horizon, {id(p): info.scaled_range(p) for p in
                                                                        info.predicates()},
                                          info.signal_index, info.predicate_scale)
            except NotFloatPrefix:
                self._float = None
        if backend in ("float", "compiled") and self._float is None:
            raise ValueError("the float prefix monitor covers one stream in float64 under 'standard' semantics, "
                             "without unbounded operators nested in unbounded future ones, at a moderate cost per "
                             "sample; use backend='auto'")
        #: Samples (over every trace) after which the float monitor's step is compiled (numba,
        #: ``prefix_jit.py``): a list shared by the update functions of successive resets.
        self._countdown = [-1]
        if self._float is not None and backend != "float" and compile_after is not None:
            if backend == "compiled" or compile_after <= 0:
                try:
                    self._float.compile()
                except NotCompiled as e:
                    if backend == "compiled":
                        raise ValueError(f"the prefix monitor of spec '{spec.name}' cannot be compiled: {e}; use "
                                         "backend='auto' or 'float'") from None
            elif self._float.work >= COMPILE_WORK:  # numba is imported only then (a short stream never pays)
                self._countdown[0] = compile_after
        elif backend == "compiled":
            raise ValueError("backend='compiled' needs compile_after (None turns compiling off)")
        super().__init__(spec, semantics, batch, normalize, temperature)

    def _parts(self) -> tuple:
        """The torch pass's evaluators (interval, exact, end policy's) and its dtype and device, made on
        first use: the float monitor never needs them."""
        if self._torch_parts is None:
            import torch

            spec, semantics, temperature, normalize, dtype, device = self._torch_args
            dtype = torch.float64 if dtype is None else dtype
            options = {"dtype": dtype, "device": device}
            interval = _torch_robustness(spec, semantics, temperature, normalize, "interval", **options)
            exact = _torch_robustness(spec, semantics, temperature, normalize, "plain", **options)
            ends = None if self.end == "strict" else _torch_robustness(spec, semantics, temperature, normalize, "end",
                                                                      end=self.end, **options)
            self._torch_parts = (interval, exact, ends, dtype, interval.device)
        return self._torch_parts

    @property
    def _interval(self) -> Any:
        return self._parts()[0]

    @property
    def _exact(self) -> Any:
        return self._parts()[1]

    @property
    def _ends(self) -> Any:
        return self._parts()[2]

    @property
    def _dtype(self) -> Any:
        return self._parts()[3]

    @property
    def _device(self) -> Any:
        return self._parts()[4]

    @property
    def backend(self) -> str:
        """'float' (one stream, max/min: plain Python floats), 'compiled' (the float monitor's step
        compiled by numba) or 'torch' (the vectorised pass)."""
        if self._float is None:
            return "torch"
        return "compiled" if self._float.compiled else "float"

    def _compile_now(self) -> None:
        """The countdown reached zero: compile the float monitor's step (state carried over); where
        it cannot be compiled the Python step stays."""
        try:
            self._float.compile()
        except NotCompiled:
            pass

    def reset(self) -> None:
        super().reset()
        if getattr(self, "_float", None) is not None:
            self._float.reset()
            self._final = None
            self._samples: list[list[float]] = []  # an unbounded spec's samples, for finish()
            self.update = self._float_update()  # an instance attribute: the per-sample hot path
            return
        #: An unbounded spec is evaluated on the samples so far and this many unknown ones: enough
        #: for every window to read unknown samples only (more would change nothing under max/min).
        self._tail = self.horizon + 1 + past_lag(self.spec.formula)
        capacity = self.horizon + 1 + (64 + self._tail if self.unbounded else 0)
        import torch  # the torch pass (not the float monitor's)

        self._buffer = torch.zeros(self.batch or 1, capacity, len(self._interval.signal_names),
                                   dtype=self._dtype, device=self._device)
        self._final: tuple[np.ndarray, np.ndarray] | None = None

    def update(self, sample: Any) -> Verdict | BatchVerdict:
        """Take the next sample (signal order, or a mapping name -> value); the new interval."""
        import torch  # the torch pass (not the float monitor's)

        values = self._sample(sample)
        self.t += 1
        if self.unbounded:
            return self._update_unbounded(values)
        if self._final is None:
            self._buffer[:, self.t] = torch.as_tensor(values, dtype=self._dtype, device=self._device).reshape(
                self._buffer.shape[0], -1)
            complete = self.t >= self.horizon
            with torch.no_grad():
                if complete:  # every sample is in: the offline value itself, bit for bit
                    value = self._exact(self._buffer).cpu().numpy()
                    lower, upper = value, value.copy()
                    if self.semantics != "standard":  # the last sample's predicates, checked as every other's
                        self._interval.bounds(self._buffer, self.t + 1)
                else:
                    bounds = self._interval.bounds(self._buffer, self.t + 1).cpu().numpy()
                    lower, upper = bounds[0], bounds[1]
            self._check_defined(lower, upper, complete)
            if complete:
                self._final = (lower, upper)
            self._record(lower, upper, complete)
        else:
            lower, upper = self._final
        return self._result(lower, upper)

    def intervals(self, trace: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The interval after every sample of whole traces ``(B, T, n)`` (``T`` at least ``horizon +
        1``), as ``update`` would give them sample by sample from a reset, in one vectorised pass:
        lower and upper bounds ``(B, T)`` and verdict codes ``(B, T)`` (1 satisfied, -1 violated,
        0 undecided). A recorder that keeps every step's interval calls this once per batch instead
        of the monitor once per step. The monitor's own state is left as it was."""
        if self.unbounded:
            raise ValueError(f"spec '{self.spec.name}' has an unbounded future operator: its intervals depend on "
                             "the trace's end; feed the samples to update() and call finish()")
        values = np.asarray(_to_numpy(trace), dtype=np.float64)
        if values.ndim != 3 or values.shape[2] != self._n or values.shape[1] < self.horizon + 1:
            raise trace_error(f"expected traces (batch, at least {self.horizon + 1} samples, {self._n} signals: "
                              f"{', '.join(self.signal_names)}), got shape {values.shape}")
        used = [self._offline.signal_index[s] for s in self._offline.used]
        bad = ~np.isfinite(values[..., used])
        if bad.any():
            where = np.argwhere(bad)
            b, k, j = (int(i) for i in where[np.argmin(where[:, 1])])  # the earliest sample
            raise trace_error(f"sample {k} of stream {b}: signal '{self._offline.used[j]}' is {values[b, k, used[j]]}")
        B, T, H = values.shape[0], values.shape[1], self.horizon
        import torch  # the torch pass (not the float monitor's)

        x = torch.as_tensor(values[:, : H + 1], dtype=self._dtype, device=self._device)
        lower, upper = np.empty((B, T)), np.empty((B, T))
        with torch.no_grad():
            final = self._exact(x).cpu().numpy()  # (B,): every sample in, the offline value
            # the prefixes of 1 .. H samples, a row each, in blocks of rows of bounded memory
            per_block = max(1, INTERVAL_BLOCK_ELEMENTS // max(1, (H + 1) * self._n * B))
            for start in range(0, H, per_block):
                ks = list(range(start, min(H, start + per_block)))
                rows = x.repeat(len(ks), 1, 1)  # (len(ks) * B, H + 1, n): prefix k's rows together
                known = torch.tensor(ks, device=self._device).repeat_interleave(B) + 1
                bounds = self._interval.bounds(rows, known).cpu().numpy().reshape(2, len(ks), B)
                first = self._interval.first_undefined(B)  # rows prefix by prefix: row i * B + b is stream b
                if first is not None:
                    raise _undefined(*first)
                lower[:, ks], upper[:, ks] = bounds[0].T, bounds[1].T
            if self.semantics == "standard":
                if np.isnan(final).any():  # samples 0 .. H - 1 were checked in their prefixes: sample H
                    raise _undefined(H, int(np.flatnonzero(np.isnan(final))[0]))
            else:
                self._interval.bounds(x, H + 1)
                first = self._interval.first_undefined(B)
                if first is not None:
                    raise _undefined(*first)
        lower[:, H:] = final[:, None]
        upper[:, H:] = final[:, None]
        codes = np.where(lower > 0, 1, np.where(upper < 0, -1, 0))
        codes[:, H:] = np.where(lower[:, H:] > 0, 1, -1)
        return lower, upper, codes

    def _check_defined(self, lower: np.ndarray, upper: np.ndarray, complete: bool = False) -> None:
        """An undefined (NaN) predicate at a sample is an error naming the sample (and the stream),
        as in stream mode and the float monitor: the interval's evaluation marks the samples where a
        predicate is NaN, since AGM's and smooth's operators may hide a NaN. (Under max/min a NaN
        bound, or the complete value, comes only from one; earlier samples were checked before.)"""
        if complete and self.semantics == "standard":
            if np.isnan(lower).any():
                raise _undefined(self.t, int(np.flatnonzero(np.isnan(lower))[0]) if self.batch is not None else None)
            return
        first = self._interval.first_undefined(self.batch or 1)
        if first is not None:
            raise _undefined(first[0], first[1] if self.batch is not None else None)

    def _float_update(self):
        """``update`` for the float monitor: plain floats from the sample to the verdict."""
        fp, n = self._float, self._n
        horizon = math.inf if self.unbounded else self.horizon  # unbounded: decided early, or by finish()
        keep = self._samples.append  # finish() of a trace that ends before the horizon (or never reaches it) reads them
        step, predicate_values = fp.step, fp.predicate_values
        check, isfinite, new, names = self._sample, math.isfinite, tuple.__new__, _NAMES
        countdown = self._countdown
        fused = fp.fused  # the compiled step computes the predicates: NaN bounds mean an undefined one
        # the final Verdict once the horizon is in, decided_at, the verdict code: Python values in the
        # hot path, copied into the verdict arrays by finish()
        state = self._float_state = [None, None, 0]

        def update(sample: Any) -> Verdict:
            nonlocal step, predicate_values, fused
            try:
                ok = type(sample) in (tuple, list) and len(sample) == n and isfinite(sum(sample))
            except TypeError:
                ok = False
            if not ok:
                sample = check(sample).tolist()  # checked, with a clear error for bad samples
            k = self.t = self.t + 1
            done, decided, last = state
            if done is not None:
                return new(Verdict, (k, done[1], done[2], done[3], done[4], ()))
            countdown[0] -= 1
            if not countdown[0]:  # enough samples: the compiled step from here on
                self._compile_now()
                step, predicate_values, fused = fp.step, fp.predicate_values, fp.fused
            values = predicate_values(sample)
            if values is None:
                raise _undefined(k)
            if k <= horizon:
                keep(sample)
            lower, upper = step(k, values)
            if fused and lower != lower:
                raise _undefined(k)
            if k >= horizon:  # every sample is in: the offline value (lower == upper)
                code = 1 if lower > 0 else -1
            else:
                code = 1 if lower > 0 else (-1 if upper < 0 else 0)
            if code != last:
                state[2] = code
                if decided is None:
                    state[1] = decided = k
            verdict = new(Verdict, (k, lower, upper, names[code], decided, ()))
            if k >= horizon:
                state[0] = verdict
                self._final = ([lower], [upper])
            return verdict

        return update

    def _update_unbounded(self, values: np.ndarray) -> Verdict | BatchVerdict:
        """Every sample is kept; the interval is that of the samples so far followed by ``horizon + 1``
        unknown ones (each predicate at its bounds). O(t) per sample: the whole prefix is evaluated."""
        import torch  # the torch pass (not the float monitor's)

        need = self.t + 1 + self._tail
        if need > self._buffer.shape[1]:
            grown = torch.zeros(self._buffer.shape[0], 2 * need, self._buffer.shape[2], dtype=self._dtype,
                                device=self._device)
            grown[:, : self._buffer.shape[1]] = self._buffer
            self._buffer = grown
        self._buffer[:, self.t] = torch.as_tensor(values, dtype=self._dtype, device=self._device).reshape(
            self._buffer.shape[0], -1)
        with torch.no_grad():
            bounds = self._interval.bounds(self._buffer[:, :need], self.t + 1).cpu().numpy()
            self._check_defined(bounds[0], bounds[1])
            if self._hull_end:  # and the answer if the trace ends here (finish())
                now = self._ends.at(self._buffer[:, : self.t + 1], 0).cpu().numpy()
                bounds = np.stack([np.minimum(bounds[0], now[0]), np.maximum(bounds[1], now[1])])
        self._record(bounds[0], bounds[1], False)
        return self._result(bounds[0], bounds[1])

    def finish(self) -> Verdict | BatchVerdict:
        """The trace has ended: ``stlc check``'s answer on the samples given, under this monitor's end
        policy. Where every window fitted (a bounded spec past its horizon) that is the value as it
        stands; otherwise the bounds over every continuation (``end='interval'``, within every
        interval given before), rtamt's windows cut at the last sample (``'truncate'``) or, with
        ``'strict'``, the unbounded operators' values where their operands' windows fit."""
        if self._float is not None:  # the float monitor's verdict so far, into the verdict arrays
            _, decided, code = self._float_state
            self._decided[0], self._code[0] = (-1 if decided is None else decided), code
        if self.t < 0:
            raise trace_error(f"the trace ended before its first sample; spec '{self.spec.name}' needs one")
        if not self.unbounded and self._final is not None:
            return self._result(*self._final)
        if self.end == "strict" and self.t + 1 < self.horizon + 1:
            what = "reads at least" if self.unbounded else "needs"
            raise trace_error(f"the trace ended after {self.t + 1} samples; spec '{self.spec.name}' {what} "
                              f"{self.horizon + 1} (end='strict': only whole windows)")
        if self._float is not None:  # stlc check's numpy evaluator on the samples kept
            trace = np.asarray([self._samples], dtype=np.float64)
            if self.end == "strict":
                lower = np.atleast_1d(ArrayRobustness(self.spec, normalize=self._torch_args[3]).at(trace, 0))
                upper = lower.copy()
            else:
                ends = ArrayRobustness(self.spec, self.end, normalize=self._torch_args[3], check_finite=False)
                lower, upper = (np.asarray(b) for b in ends.at(trace, 0))
        else:
            import torch

            trace = self._buffer[:, : self.t + 1]
            with torch.no_grad():
                if self._ends is None:
                    value = self._exact(trace).cpu().numpy()
                    lower, upper = value, value.copy()
                else:
                    lower, upper = (b.cpu().numpy() for b in self._ends.at(trace, 0))
        codes = np.array([{"satisfied": 1, "violated": -1}.get(verdict_of(lo, hi), 2)
                          for lo, hi in zip(lower.tolist(), upper.tolist())])
        newly = (self._decided < 0) & (codes != 2)
        self._decided[newly] = self.t
        self._code = codes
        self._final = (lower, upper)
        return self._result(lower, upper)

    def _result(self, lower, upper, values=()):
        if self.batch is None:
            decided = int(self._decided[0])
            return Verdict(self.t, float(lower[0]), float(upper[0]), _NAMES[int(self._code[0])],
                           None if decided < 0 else decided, values)
        import torch  # the torch pass (not the float monitor's)

        return BatchVerdict(self.t, torch.from_numpy(np.array(lower)), torch.from_numpy(np.array(upper)),
                            tuple(_NAMES[int(c)] for c in self._code), torch.from_numpy(self._decided.copy()),
                            values)


class StreamMonitor(_Monitor):
    """The robustness signal of an endless stream, each value as soon as it is determined."""

    @deep
    def __init__(self, spec: Spec, semantics: str = "standard", *, batch: int | None = None,
                 normalize: bool = False, temperature: float = 10.0):
        if unbounded_future(spec.formula):
            raise input_error(f"spec '{spec.name}' has a future operator without an upper bound: stream mode emits "
                              "rho(t) once the samples up to t + horizon are in, and this spec's value at t waits "
                              "for the end of the stream; use prefix mode (--mode prefix), or give the operator a "
                              "bound", spec.filename)
        super().__init__(spec, semantics, batch, normalize, temperature)
        self._normalize, self._temperature = normalize, temperature
        self._make_graph()

    def _make_graph(self) -> None:
        self._fast = None
        if self.batch is None and self.semantics == "standard":
            # One stream, max/min: the whole monitor as one generated function (see fast.py).
            def check(sample: Any, k: int) -> list[float]:
                self.t = k
                return self._sample(sample).tolist()

            self._fast, self._delay, _ = compile_standard_monitor(
                self.spec.formula, self._offline.signal_index, self._offline.predicate_scale, self._n, check, _undefined, Verdict)
            self.update = self._fast  # an instance attribute: the generated per-sample hot path
        else:
            self._graph = StreamGraph(self.spec.formula, self._offline.signal_index, self.semantics, batch=self.batch,
                                      scale=self._offline.predicate_scale, temperature=self._temperature,
                                      undefined=_undefined)
        self._emitted = 0
        self._first: Any = None
        self._first_verdict = UNDECIDED
        self._decided_at: int | None = None

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "_emitted"):
            self._make_graph()

    def update(self, sample: Any) -> Verdict | BatchVerdict:
        """Take the next sample; the verdict on ``rho(phi, 0)`` and the newly completed values."""
        if self.batch is None:
            if not (type(sample) in (tuple, list) and len(sample) == self._n and _finite_sum(sample)):
                sample = self._sample(sample).tolist()  # checked, with a clear error for bad samples
            return self._update_one(sample)
        return self._update_batch(self._sample(sample))

    def _update_one(self, sample) -> Verdict:
        """One stream: plain floats all the way (this is the per-sample hot path)."""
        self.t += 1
        out = self._graph.push(sample)
        start = self._emitted
        for v in out:
            if v != v:
                raise _undefined(self.t)
        if not out:
            if self._first is None:
                return Verdict(self.t, -math.inf, math.inf, UNDECIDED, None, ())
            pairs = ()
        else:
            self._emitted = start + len(out)
            pairs = ((start, out[0]),) if len(out) == 1 else tuple((start + i, v) for i, v in enumerate(out))
            if self._first is None:
                self._first = first = float(out[0])
                self._first_verdict = SATISFIED if first > 0 else VIOLATED
                self._decided_at = self.t
        first = self._first
        return Verdict(self.t, first, first, self._first_verdict, self._decided_at, pairs)

    def _update_batch(self, values: np.ndarray) -> BatchVerdict:
        self.t += 1
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # NaN is reported below
            out = self._graph.push(values)
        if any(np.isnan(v).any() for v in out):
            raise _undefined(self.t)
        start = self._emitted
        self._emitted += len(out)
        if out and self._first is None:
            self._first = np.asarray(out[0], dtype=np.float64).copy()
            self._record(self._first, self._first, True)
        import torch  # the torch pass (not the float monitor's)

        pairs = tuple((start + i, torch.from_numpy(np.asarray(v, dtype=np.float64))) for i, v in enumerate(out))
        if self._first is None:
            inf = np.full(self.batch, math.inf)
            return BatchVerdict(self.t, torch.from_numpy(-inf), torch.from_numpy(inf),
                                (UNDECIDED,) * self.batch, torch.from_numpy(self._decided.copy()), pairs)
        first = torch.from_numpy(self._first)
        return BatchVerdict(self.t, first, first, tuple(_NAMES[int(c)] for c in self._code),
                            torch.from_numpy(self._decided.copy()), pairs)


def monitor(spec: Spec | Document, semantics: str = "standard", mode: str = "prefix", *, batch: int | None = None,
            normalize: bool = False, temperature: float = 10.0, dt: float | None = None,
            **options) -> PrefixMonitor | StreamMonitor:
    """An online monitor of ``spec``: ``update(sample)`` after every sample, ``reset()`` to restart.

    ``batch=B`` steps B streams at once (samples ``(B, n)``, results as tensors ``(B,)``). ``dt``
    is the stream's sampling period in seconds: it turns intervals written in seconds into steps.
    """
    if isinstance(spec, Document):
        spec = spec.spec()
    if has_durations(spec.formula):
        if dt is None:
            raise input_error(f"spec '{spec.name}' has intervals in seconds: a monitor counts samples, so it needs "
                              "the stream's sampling period (dt=SECONDS; stlc monitor --dt SECONDS)", spec.filename)
        spec = resolve_durations(spec, dt)
    if mode == "prefix":
        return PrefixMonitor(spec, semantics, batch=batch, normalize=normalize, temperature=temperature, **options)
    if mode == "stream":
        return StreamMonitor(spec, semantics, batch=batch, normalize=normalize, temperature=temperature)
    raise ValueError(f"unknown monitor mode '{mode}'; choose 'prefix' or 'stream'")


__all__ += ["StlTraceError"]
