"""Episodes: plan -> CBF filter -> step, batched over episodes, under any registered method.

At each step k of an episode: the method's planner (``methods``; ``direct`` and ``mpc`` are in
``gradient``) plans the remaining controls with the history fixed, the first control is made safe
by the CBF filter (Pb. 3) and applied plus the scenario's disturbance, and so on. Episodes run in
lockstep batches (one tensor program for all their starts); an episode's random draws
(``EpisodeDraw``) come from its own generator, seeded by ``(seed, episode index)``, so its result
does not depend on the batch it ran in. ``EpisodeBatch`` is shared with the RNN controller, which
differs only in how it makes the reference control.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ...compile import compile as compile_spec
from ...compile.anchored import MAX_ANCHORED_WORK, MAX_COMPILED_WORK, AnchoredKernel, NotAnchored
from ...compile.expression import Expression
from ...errors import StlDynamicsError, StlSynthError, StlWarning
from ...nesting import deep
from ...parse.document import Document
from ...parse.timing import resolve_durations
from ..safety.cbf import BarrierSet, CbfFilter
from ..dynamics import Dynamics, make_dynamics
from ..methods import Plan, check_methods, get_method
from ..planners.reference import require_bounded, synth_error
from ..scenario import Scenario

__all__ = ["Synthesizer", "EpisodeBatch", "EpisodeDraw", "EpisodeResult", "RunSummary", "summarize",
           "REPORTED_SEMANTICS"]

#: The semantics every executed episode is scored in (results, datasets, reports). ``smooth`` is
#: left out: it needs a temperature and says nothing these do not.
REPORTED_SEMANTICS = ("agm", "agm-unshifted", "standard")


@dataclass(frozen=True)
class EpisodeDraw:
    """The random draws of one episode: initial state ``q0 (n,)``, circular obstacles ``(centre,
    radius)``, disturbance ``w (K, n)``, and the generator that seeds the planner's randomness."""

    q0: np.ndarray
    obstacles: tuple[tuple[np.ndarray, float], ...]
    w: np.ndarray
    generator: torch.Generator


@dataclass
class EpisodeResult:
    """One executed episode: states ``(K + 1, n)``, controls ``(K, m)`` and what was measured."""

    index: int
    seed: list[int]
    states: np.ndarray
    reference: np.ndarray
    applied: np.ndarray
    barrier_names: tuple[str, ...]
    barriers: np.ndarray  # (K + 1, L): b_i(q_k)
    cbf_changed: np.ndarray  # (K,) bool
    cbf_feasible: np.ndarray  # (K,) bool: a safe control existed and was applied
    obstacles: list[dict[str, Any]]
    robustness: dict[str, float]
    planned_robustness: np.ndarray  # (K,): the robustness of the best plan at each step
    rescues: int
    monitor: list[tuple[float, float, str]]
    safe: bool
    satisfied: bool
    reference_seconds: list[float] = field(default_factory=list)  # per step, amortised over the batch
    cbf_seconds: list[float] = field(default_factory=list)
    episode_seconds: float = 0.0  # the controller's time: solves, filter and steps (not monitor, recording)
    handovers: np.ndarray | None = None  # (K,) bool: the guard gave step k to the planner (guarded RNN only)
    predicted: np.ndarray | None = None  # (K,): the guard's look-ahead robustness at step k
    certificate: dict[str, Any] | None = None  # method milp: the last solve's bound, gap and status

    @property
    def success(self) -> bool:
        return self.safe and self.satisfied


@dataclass
class RunSummary:
    episodes: int
    success_rate: float
    satisfied_rate: float
    safe_rate: float
    safety_violations: int  # episodes with some b_i(q_k) <= 0
    unsafe_steps: int  # steps where no safe control existed (least-violating control applied)
    mean_robustness_successful: dict[str, float]
    median_reference_solve_seconds: float
    median_cbf_solve_seconds: float
    median_episode_seconds: float
    total_seconds: float
    rescues: int
    batch: int
    time_limited_solves: int = 0  # gradient ascents and margin stages that [solver] time_limit stopped early

    def as_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        out["mean_robustness_successful"] = dict(self.mean_robustness_successful)
        return out


@contextlib.contextmanager
def _at_scenario(scenario: Scenario):
    """Errors of the planners and solvers, which know no file ("<scenario>"), at the scenario file."""
    try:
        yield
    except StlSynthError as exc:
        if not scenario.path or any(d.file != "<scenario>" for d in exc.diagnostics):
            raise
        raise StlSynthError([dataclasses.replace(d, file=scenario.path, line=0, column=0)
                             for d in exc.diagnostics]) from None


def summarize(results: list[EpisodeResult], total_seconds: float, batch: int, time_limited_solves: int = 0
              ) -> RunSummary:
    n = len(results)
    ok = [r for r in results if r.success]
    mean_rob = {s: (float(np.mean([r.robustness[s] for r in ok])) if ok else math.nan) for s in REPORTED_SEMANTICS}
    ref = [t for r in results for t in r.reference_seconds]
    cbf = [t for r in results for t in r.cbf_seconds]
    return RunSummary(
        episodes=n, success_rate=len(ok) / n if n else math.nan,
        satisfied_rate=sum(r.satisfied for r in results) / n if n else math.nan,
        safe_rate=sum(r.safe for r in results) / n if n else math.nan,
        safety_violations=sum(not r.safe for r in results),
        unsafe_steps=int(sum((~r.cbf_feasible).sum() for r in results)),
        mean_robustness_successful=mean_rob,
        median_reference_solve_seconds=float(np.median(ref)) if ref else math.nan,
        median_cbf_solve_seconds=float(np.median(cbf)) if cbf else math.nan,
        median_episode_seconds=float(np.median([r.episode_seconds for r in results])) if n else math.nan,
        total_seconds=total_seconds, rescues=sum(r.rescues for r in results), batch=batch,
        time_limited_solves=time_limited_solves)


class EpisodeBatch:
    """Episodes in lockstep under some controller: their draws, states, controls, CBF activity,
    monitor intervals and timings, and the results at the end (shared by the direct solution and
    the RNN controller, which differ only in how they make the reference control)."""

    def __init__(self, synth: "Synthesizer", indices: list[int], seed: int,
                 draws: "list[EpisodeDraw] | None" = None):
        from ...monitor import PrefixMonitor

        self.synth, self.indices, self.seed = synth, indices, seed
        dyn, K, E = synth.dynamics, synth.K, len(indices)
        dtype, device = synth.dtype, synth.device
        #: the episodes' draws: the scenario's random ones for ``(seed, index)``, or given (a falsifier's)
        self.draws = list(draws) if draws is not None else [synth.draw(i, seed) for i in indices]
        if len(self.draws) != E:
            raise ValueError(f"{len(self.draws)} draws for {E} episodes")
        self.states = torch.zeros(E, K + 1, dyn.n, dtype=dtype, device=device)
        self.states[:, 0] = torch.tensor(np.array([d.q0 for d in self.draws]), dtype=dtype, device=device)
        self.w = torch.tensor(np.array([d.w for d in self.draws]), dtype=dtype, device=device)
        self.barrier = synth.barrier_fn(self.draws) if synth.cbf is not None else None
        self.reference = torch.zeros(E, K, dyn.m, dtype=dtype, device=device)
        self.applied = torch.zeros_like(self.reference)
        self.changed = torch.zeros(E, K, dtype=torch.bool)
        self.feasible = torch.ones(E, K, dtype=torch.bool)
        self._changed, self._feasible = self.changed.numpy(), self.feasible.numpy()  # views, written per step
        self._views = ((self.reference.numpy(), self.applied.numpy(), self.states.numpy())
                       if self.states.device.type == "cpu" else None)
        self._w = self.w.numpy() if self._views is not None else None
        self.states_view = self._views[2] if self._views is not None else None  #: ``states``' memory (CPU)
        #: one robot on the CPU in float64 with a float model and the filter's one-robot path (or no
        #: barriers): ``step`` filters and steps on floats, without building tensors
        self.one_on_floats = (E == 1 and self._views is not None and dtype == torch.float64
                              and dyn.float_step is not None
                              and (synth.cbf is None or synth.cbf.takes_fast_path(self.reference[:, 0], self.barrier)))
        self.planned = torch.zeros(E, K, dtype=dtype)
        self.rescues = torch.zeros(E, dtype=torch.long)
        self.handovers: torch.Tensor | None = None  # (E, K) bool, set by a guarded controller
        self.predicted: torch.Tensor | None = None  # (E, K)
        self.predicted_view: np.ndarray | None = None  # its memory as an array (one robot on floats)
        #: the guard's compiled look-ahead and its arguments for this batch's barriers (``RnnController``):
        #: False until first asked, None where there is none
        self.rollout: Any = False
        self.reference_seconds: list[float] = []
        self.cbf_seconds: list[float] = []
        self.control_seconds = 0.0  # what the controller costs: solves, filter, steps (not the monitor)
        if synth.monitor is None:  # compiled once, for every batch
            synth.monitor = PrefixMonitor(synth.spec, synth.scenario.semantics, batch=1, backend="torch")

    def intervals(self, trace: torch.Tensor) -> list[list[tuple[float, float, str]]]:
        """The prefix monitor's interval and verdict after every sample of each episode's trace (a
        spec on inputs sees sample k with its control u_k; the last sample holds u_{K-1}): what a
        monitor fed step by step would say, computed once for the batch at its end."""
        lower, upper, codes = self.synth.monitor.intervals(trace.cpu())
        names = {1: "satisfied", -1: "violated", 0: "undecided"}
        return [[(lo, hi, names[c]) for lo, hi, c in zip(lower[e].tolist(), upper[e].tolist(), codes[e].tolist())]
                for e in range(trace.shape[0])]

    def safe_control(self, q: torch.Tensor, u_ref: torch.Tensor) -> tuple[torch.Tensor, Any, Any]:
        """The control to apply at states ``q`` for ``u_ref``: the CBF filter's, with its changed and
        feasible flags (arrays ``(E,)``), or, without barriers, ``u_ref`` clipped to the box (flags ``None``)."""
        synth = self.synth
        if synth.cbf is None:
            lo, hi = synth.dynamics.bounds(u_ref)
            return torch.minimum(torch.maximum(u_ref, lo), hi), None, None
        if q.shape[0] == 1 and synth.cbf.takes_fast_path(u_ref, self.barrier):
            # one robot: the filter on floats without building a batch's tensors
            r = synth.cbf.one(q[0].tolist(), u_ref[0].tolist(), self.barrier.floats(0))
            return torch.tensor([r.control], dtype=u_ref.dtype), r.changed, r.feasible
        res = synth.cbf(q, u_ref, self.barrier)
        return res.control.detach(), res.changed.cpu().numpy(), res.feasible.cpu().numpy()

    def step(self, k: int, u_ref: torch.Tensor, t0: float, t1: float, safe: tuple | None = None,
             nominal: torch.Tensor | None = None) -> None:
        """Filter ``u_ref`` (made between ``t0`` and ``t1``), apply it, step; record everything.
        ``safe``: the filter's result for ``u_ref`` at this state where the caller already has it
        (``safe_control``'s three values), and ``nominal``: the model's next state under it (before
        the disturbance), where known (a look-ahead computed both), else None."""
        dyn, E = self.synth.dynamics, len(self.indices)
        if self.one_on_floats:
            self._step_one(k, u_ref, t0, t1, safe, nominal)
            return
        u, changed, feasible = self.safe_control(self.states[:, k], u_ref) if safe is None else safe
        if changed is not None:
            self._changed[:, k], self._feasible[:, k] = changed, feasible
        t2 = time.perf_counter()
        with torch.no_grad():
            nxt = (dyn.step(self.states[:, k], u) if nominal is None else nominal) + self.w[:, k]
        if self._views is not None:  # CPU: numpy views of the same memory, without torch's indexing overhead
            reference, applied, states = self._views
            reference[:, k], applied[:, k], states[:, k + 1] = u_ref.detach().numpy(), u.detach().numpy(), nxt.numpy()
        else:
            self.reference[:, k], self.applied[:, k], self.states[:, k + 1] = u_ref, u, nxt
        self.control_seconds += time.perf_counter() - t0
        self.reference_seconds.append((t1 - t0) / E)
        self.cbf_seconds.append((t2 - t1) / E)

    def _step_one(self, k: int, u_ref: "torch.Tensor | np.ndarray", t0: float, t1: float, safe: tuple | None,
                  nominal: "torch.Tensor | np.ndarray | None") -> None:
        """``step`` for one robot on floats: the filter's one-robot path (``CbfFilter.one``, what
        ``safe_control`` runs for one robot) and the model's float step."""
        synth, dyn = self.synth, self.synth.dynamics
        reference, applied, states = self._views
        q = states[0, k].tolist()
        u_list = u_ref[0].tolist()
        if safe is not None:
            u, changed, feasible = safe[0][0].tolist(), safe[1], safe[2]
        elif synth.cbf is not None:
            r = synth.cbf.one(q, u_list, self.barrier.floats(0))
            u, changed, feasible = r.control, r.changed, r.feasible
        else:
            u, changed, feasible = dyn.clip_floats(u_list), None, None
        if changed is not None:
            self._changed[0, k], self._feasible[0, k] = changed, feasible
        t2 = time.perf_counter()
        if nominal is not None:
            nxt = nominal[0] if isinstance(nominal, np.ndarray) else nominal[0].numpy()
        else:
            nxt = dyn.next_floats(q, u)
        reference[0, k], applied[0, k] = u_list, u
        states[0, k + 1] = nxt
        states[0, k + 1] += self._w[0, k]
        self.control_seconds += time.perf_counter() - t0
        self.reference_seconds.append(t1 - t0)
        self.cbf_seconds.append(t2 - t1)

    def results(self) -> list[EpisodeResult]:
        """One ``EpisodeResult`` per episode: robustness of the executed trajectory, safety, timings."""
        synth, E, K = self.synth, len(self.indices), self.synth.K
        with torch.no_grad():
            trace = synth.to_spec(self.states, self.applied)
            rob = {s: f(trace).cpu().numpy() for s, f in synth.final.items()}
            intervals = self.intervals(trace)
            b_values = (self.barrier(self.states, None).cpu().numpy() if self.barrier is not None
                        else np.zeros((E, K + 1, 0)))
        sem = synth.scored_semantics
        out = []
        for e, index in enumerate(self.indices):
            out.append(EpisodeResult(
                index=index, seed=[self.seed, index], states=self.states[e].cpu().numpy(),
                reference=self.reference[e].cpu().numpy(), applied=self.applied[e].cpu().numpy(),
                barrier_names=synth.barrier_names, barriers=b_values[e], cbf_changed=self.changed[e].numpy(),
                cbf_feasible=self.feasible[e].numpy(),
                obstacles=[{"center": [float(c[0]), float(c[1])], "radius": float(r)}
                           for c, r in self.draws[e].obstacles],
                robustness={s: float(v[e]) for s, v in rob.items()}, planned_robustness=self.planned[e].numpy(),
                rescues=int(self.rescues[e]), monitor=intervals[e], safe=bool((b_values[e] > 0).all()),
                satisfied=bool(rob[sem][e] > 0), reference_seconds=list(self.reference_seconds),
                cbf_seconds=list(self.cbf_seconds), episode_seconds=self.control_seconds / E,
                handovers=None if self.handovers is None else self.handovers[e].numpy(),
                predicted=None if self.predicted is None else self.predicted[e].numpy()))
        return out

class Synthesizer:
    """Runs episodes of ``document``'s spec under ``scenario`` with a registered method
    (``direct``, ``mpc``, ...): plans, the CBF filter, the dynamics and the scenario's draws."""

    @deep
    def __init__(self, document: Document, scenario: Scenario, *, dynamics: str | Dynamics | None = None,
                 method: str | None = None, device: torch.device | str | None = None,
                 dtype: torch.dtype = torch.float64):
        self.document = document
        self.scenario = scenario = check_methods(scenario)
        self.spec = document.spec(scenario.spec)
        require_bounded(self.spec)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.method = method or scenario.planner_method
        self.dynamics = dynamics if isinstance(dynamics, Dynamics) else self._make_dynamics(dynamics)
        self.scenario = scenario = self._with_declared_ranges(scenario, self.dynamics)
        self.dynamics = self._bounded_controls(self.dynamics)
        self.spec = resolve_durations(self.spec, self.dynamics.dt)  # intervals in seconds: steps of dt
        line, column = ((scenario.where("", "reference") if scenario.planner_method != scenario.method
                         else scenario.where("", "method")) if method is None else (0, 0))
        with _at_scenario(scenario):
            self.planner = get_method(self.method, scenario.path if method is None else "--method", line,
                                      column).planner(self.spec, self.dynamics, scenario, dtype=dtype, device=self.device)
        self.K = self.planner.K
        self._check_scenario()
        self.barrier_exprs = [Expression(self.document.expression(b), self.dynamics.state_names, b)
                              for b in scenario.barriers]
        self.barrier_names = tuple([*(f"obstacle{i}" for i in range(len(scenario.obstacles))), *scenario.barriers])
        n_barriers = len(self.barrier_names)
        self.cbf = (CbfFilter(self.dynamics, alpha=scenario.alpha, weights=scenario.weights) if n_barriers else None)
        self.final = {s: self._reported(s) for s in REPORTED_SEMANTICS}
        self.monitor: Any = None  # the prefix monitor whose intervals every episode records (EpisodeBatch)
        self._score_kernel: Any = False  # score_one's anchored kernel (None: it has none); made on first use
        self._states_are_signals: bool | None = None  # score_array's question, answered on first use

    def _reported(self, semantics: str):
        """A semantics the episodes are scored in; its warnings (AGM's predicate ranges) only when it
        is the scenario's own: the others are reported for comparison, not asked for."""
        normalize = self.scenario.normalize and semantics != "standard"  # the margin stays in the spec's units
        if semantics == self.scenario.semantics:
            return compile_spec(self.spec, semantics, check_finite=False, normalize=normalize)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", StlWarning)
            return compile_spec(self.spec, semantics, check_finite=False, normalize=normalize)

    def _make_dynamics(self, name: str | None) -> Dynamics:
        """The named model with the scenario's options; errors point at the scenario's [dynamics]."""
        sc = self.scenario
        name = name or sc.dynamics
        if name is None:
            raise synth_error("no dynamics: give --dynamics NAME or set [dynamics] name in the scenario", sc.path)
        options = sc.dynamics_options if name == sc.dynamics else {}
        try:
            return make_dynamics(name, options)
        except StlDynamicsError as exc:
            line, column = sc.where("dynamics", "name") if sc.dynamics is not None else (0, 0)
            raise StlDynamicsError([dataclasses.replace(d, file=sc.path, line=line, column=column)
                                    for d in exc.diagnostics]) from None

    def _with_declared_ranges(self, sc: Scenario, dyn: Dynamics) -> Scenario:
        """The scenario with the spec's declared signal ranges (``signal x in [0, 10]``) as bounds
        while planning, where ``[bounds]`` does not set them: a control's narrows the control box
        (every method), a state's bounds the planned states (methods milp and direct, which take
        state bounds; MPC and the others leave it to the spec)."""
        declared = {}
        for info in self.spec.signals:
            if not info.bounded or info.name in sc.bounds:
                continue
            lo, hi = float(info.lower), float(info.upper)
            if info.name in dyn.control_names:
                i = dyn.control_names.index(info.name)
                if not max(lo, dyn.u_low[i]) < min(hi, dyn.u_high[i]):
                    span = info.span
                    raise synth_error(f"signal '{info.name}' is declared in [{lo:g}, {hi:g}], which leaves no control "
                                      f"in the {dyn.name} model's box [{dyn.u_low[i]:g}, {dyn.u_high[i]:g}]",
                                      span.file if span else self.spec.filename, span.line if span else 1,
                                      span.column if span else 1)
                declared[info.name] = (lo, hi)
            elif info.name in dyn.state_names and self.method in ("milp", "direct") and lo < hi:
                declared[info.name] = (lo, hi)
        merged = {**declared, **sc.bounds}
        # [-inf, inf] in [bounds] sets no bound: how a scenario declines a declared range
        merged = {name: (lo, hi) for name, (lo, hi) in merged.items() if (lo, hi) != (-math.inf, math.inf)}
        return sc if merged == sc.bounds else dataclasses.replace(sc, bounds=merged)

    def _bounded_controls(self, dyn: Dynamics) -> Dynamics:
        """The model with the scenario's ``[bounds]`` on controls narrowing its control box; state
        bounds are for planners that take them (milp, direct), an error for the others."""
        sc = self.scenario
        method = self.method
        for name, (lo, hi) in sc.bounds.items():
            where = sc.where("bounds", name)
            if name in dyn.state_names:
                if method not in ("milp", "direct"):
                    raise synth_error(f"[bounds] '{name}': bounds on states are enforced by methods milp and direct; "
                                      f"method {method} does not take them", sc.path, *where)
            elif name not in dyn.control_names:
                raise synth_error(f"[bounds] '{name}' is neither a state nor a control of the {dyn.name} dynamics "
                                  f"(states: {', '.join(dyn.state_names)}; controls: {', '.join(dyn.control_names)})",
                                  sc.path, *where)
        if not any(n in dyn.control_names for n in sc.bounds):
            return dyn
        low, high = list(dyn.u_low), list(dyn.u_high)
        for i, name in enumerate(dyn.control_names):
            if name in sc.bounds:
                lo, hi = max(low[i], sc.bounds[name][0]), min(high[i], sc.bounds[name][1])
                if not lo < hi:
                    raise synth_error(f"[bounds] '{name}' = [{sc.bounds[name][0]}, {sc.bounds[name][1]}] leaves no "
                                      f"control inside the model's [{low[i]}, {high[i]}]", sc.path,
                                      *sc.where("bounds", name))
                low[i], high[i] = lo, hi
        return dyn.with_bounds(low, high)

    @property
    def scored_semantics(self) -> str:
        """The semantics an episode is judged in: the scenario's, where it is reported, else standard."""
        return self.scenario.semantics if self.scenario.semantics in self.final else "standard"

    def score_one(self, states: torch.Tensor) -> torch.Tensor:
        """The robustness ``(1,)`` of one whole trajectory ``(1, K + 1, n)`` (CPU float64, a spec on
        the states) in ``scored_semantics``: by the anchored kernel's compiled sweeps where they
        cover the spec (one call, a few microseconds; the values agree with ``final``'s to
        rounding), else by ``final``. A guarded controller scores a look-ahead at every step."""
        kernel = self._score_kernel if self._score_kernel is not False else self._make_score_kernel()
        trace = self.to_spec(states)
        if kernel is None or trace.shape[1] != kernel.length:
            return self.final[self.scored_semantics](trace)
        values, _ = kernel.forward(trace.numpy())
        return torch.from_numpy(values[:, 0])

    def score_array(self, states: np.ndarray) -> float | None:
        """``score_one`` of one whole trajectory ``(K + 1, n)`` given as an array, as a float, by the
        anchored kernel alone (no tensor); None where ``score_one`` has no kernel or the spec's signals
        are not the states in order (then ``score_one`` serves)."""
        kernel = self._score_kernel if self._score_kernel is not False else self._make_score_kernel()
        if kernel is None or states.shape[0] != kernel.length:
            return None
        if self._states_are_signals is None:  # to_spec hands back its input where the states are the signals
            probe = torch.zeros(1, 1, self.dynamics.n, dtype=torch.float64)
            self._states_are_signals = self.to_spec(probe) is probe
        if not self._states_are_signals:
            return None
        values, _ = kernel.forward(states[None])
        return float(values[0, 0])

    def _make_score_kernel(self) -> AnchoredKernel | None:
        """``score_one``'s kernel (None where the anchored kernel does not cover the spec, or the
        trace is above its limit): it runs its numpy levels where numba does not, still ahead of the graph."""
        f = self.final[self.scored_semantics]
        try:
            kernel = AnchoredKernel(f.spec.formula, f.semantics, f.signal_index, self.K + 1, (0,), f.predicate_scale)
        except NotAnchored:
            kernel = None
        limit = MAX_COMPILED_WORK if kernel is not None and kernel.compiled else MAX_ANCHORED_WORK
        self._score_kernel = kernel if kernel is not None and kernel.edges <= limit else None
        return self._score_kernel

    def to_spec(self, states: torch.Tensor, controls: torch.Tensor | None = None) -> torch.Tensor:
        """States ``(..., n)`` (and the controls ``(..., m)`` applied at them, where the spec reads
        controls) as the spec's signals, in the document's order."""
        if not self.reads_controls:  # (a registered planner may take the states alone)
            return self.planner.to_spec(states)
        return self.planner.to_spec(states, controls)

    @property
    def reads_controls(self) -> bool:
        """Whether the spec has predicates on inputs (the model's controls)."""
        return bool(getattr(self.planner, "reads_controls", False))

    def plan(self, history: torch.Tensor, k: int, warm: torch.Tensor | None, draws: list,
             applied: torch.Tensor | None) -> Plan:
        """The planner's plans at step ``k``; ``applied (E, >= k, m)``, the controls applied so far,
        go with them where the spec reads controls (a registered planner without predicates on
        inputs may take the four arguments alone)."""
        if not self.reads_controls:
            return self.planner.plan(history, k, warm, draws)
        if applied is None:
            raise ValueError("the spec reads controls: planning needs the controls applied so far")
        return self.planner.plan(history, k, warm, draws, applied[:, :k])

    # -- set-up checks
    def _check_scenario(self) -> None:
        sc, dyn = self.scenario, self.dynamics
        for label, table in (("initial", sc.initial), ("disturbance", sc.disturbance)):
            for name in table:
                if name not in dyn.state_names:
                    raise synth_error(f"[{label}] '{name}' is not a state of the {dyn.name} dynamics "
                                      f"(states: {', '.join(dyn.state_names)})", sc.path, *sc.where(label, name))
        if sc.weights is not None and len(sc.weights) != dyn.m:
            raise synth_error(f"[cbf] weights has {len(sc.weights)} entries, the {dyn.name} dynamics have "
                              f"{dyn.m} controls ({', '.join(dyn.control_names)})", sc.path, *sc.where("cbf", "weights"))
        if sc.obstacles and not {"x", "y"} <= set(dyn.state_names):
            raise synth_error(f"circular obstacles need states named x and y; the {dyn.name} dynamics have "
                              f"{', '.join(dyn.state_names)}", sc.path, *sc.where("obstacles", "center"))

    # -- random draws of one episode
    def draw(self, index: int, seed: int) -> EpisodeDraw:
        """Episode ``index``'s draws for ``seed``: the same whatever batch it runs in."""
        rng = np.random.default_rng([seed, index])
        dyn, sc = self.dynamics, self.scenario
        q0 = np.zeros(dyn.n)
        for i, name in enumerate(dyn.state_names):
            if name in sc.initial:
                lo, hi = sc.initial[name]
                q0[i] = rng.uniform(lo, hi)
        obstacles = tuple((np.asarray(o.center) + np.asarray(o.spread) * rng.uniform(0, 1, 2), o.radius)
                          for o in sc.obstacles)
        w = np.zeros((self.K, dyn.n))
        for i, name in enumerate(dyn.state_names):
            if name in sc.disturbance:
                lo, hi = sc.disturbance[name]
                w[:, i] = rng.uniform(lo, hi, self.K)
        generator = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
        return EpisodeDraw(q0, obstacles, w, generator)

    def barrier_fn(self, draws: list[EpisodeDraw]) -> BarrierSet:
        """``b(q, rows) -> (..., L)``: every barrier of the episodes ``draws`` (obstacles, then the
        scenario's barrier expressions, less the CBF margin) at states ``q``."""
        n_obs = len(self.scenario.obstacles)
        centers = torch.tensor(np.array([[c for c, _ in d.obstacles] for d in draws]).reshape(len(draws), n_obs, 2),
                               dtype=self.dtype, device=self.device)
        radii = torch.tensor([[r for _, r in d.obstacles] for d in draws], dtype=self.dtype,
                             device=self.device).reshape(len(draws), n_obs)
        return BarrierSet(centers, radii, expressions=self.barrier_exprs, margin=self.scenario.cbf_margin)

    def _finite(self, batch: EpisodeBatch, k: int, indices: list[int]) -> None:
        """An error naming the scenario where a state left the floats at step ``k`` (a model whose
        numbers drive its states past 1e308), before a monitor or a recording meets it."""
        states = batch.states[:, k]
        bad = ~torch.isfinite(states).all(dim=-1)
        if bool(bad.any()):
            e = int(bad.nonzero()[0, 0])
            i = int((~torch.isfinite(states[e])).nonzero()[0, 0])
            raise synth_error(f"episode {indices[e]}: state '{self.dynamics.state_names[i]}' is {float(states[e, i])} "
                              f"at step {k}: the model's numbers ([dynamics] A, B, dt, low and high) or the "
                              "[disturbance] drive the states past the range of floats; choose other units or a "
                              "stable model", self.scenario.path or "<scenario>", 0, 0)

    # -- episodes
    def run_batch(self, indices: list[int], seed: int, on_step: Callable[[int], None] | None = None,
                  draws: list[EpisodeDraw] | None = None) -> list[EpisodeResult]:
        """Run the episodes ``indices`` in lockstep (from ``draws`` where given, else the scenario's
        random draws for ``(seed, index)``)."""
        batch = EpisodeBatch(self, indices, seed, draws)
        warm = None
        for k in range(self.K):
            t0 = time.perf_counter()
            plan = self.plan(batch.states[:, : k + 1], k, warm, batch.draws, batch.applied)
            t1 = time.perf_counter()
            batch.planned[:, k] = plan.robustness.cpu()
            batch.rescues += plan.rescued.long().cpu()
            batch.step(k, plan.controls[:, 0], t0, t1)
            self._finite(batch, k + 1, indices)
            warm = self.planner.shift(plan.controls, k + 1) if k + 1 < self.K else None
            if on_step is not None:
                on_step(len(indices))
        results = batch.results()
        certificate = getattr(self.planner, "result", None)
        if certificate is not None:
            for r, d in zip(results, batch.draws):
                got = certificate(d)
                r.certificate = got.to_json() if got is not None else None
        return results

    def relabel(self, states: np.ndarray, indices: list[int], seed: int,
                applied: np.ndarray | None = None, draws: list[EpisodeDraw] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """The expert's reference controls along given trajectories ``(E, K + 1, n)`` (DAgger), whose
        applied controls ``(E, K, m)`` a spec on inputs reads as the history.

        At every step k the reference problem is solved with the given ``q_0 .. q_k`` as history,
        exactly as in an episode (warm start, aimed guesses, rescue). Returns the controls
        ``(E, K, m)`` and the robustness of each step's best plan ``(E, K)``. ``draws``: the
        episodes' draws where they are not the scenario's for ``(seed, index)`` (a falsifier's).
        """
        draws = list(draws) if draws is not None else [self.draw(i, seed) for i in indices]
        hist = torch.as_tensor(states, dtype=self.dtype, device=self.device)
        past = None if applied is None else torch.as_tensor(applied, dtype=self.dtype, device=self.device)
        E, K = hist.shape[0], self.K
        controls = torch.zeros(E, K, self.dynamics.m, dtype=self.dtype)
        planned = torch.zeros(E, K, dtype=self.dtype)
        warm = None
        for k in range(K):
            plan = self.plan(hist[:, : k + 1], k, warm, draws, past)
            controls[:, k] = plan.controls[:, 0].cpu()
            planned[:, k] = torch.where(plan.satisfied, plan.robustness,
                                        torch.full_like(plan.robustness, -1.0)).cpu()
            warm = self.planner.shift(plan.controls, k + 1) if k + 1 < K else None
        return controls.numpy(), planned.numpy()

    def run(self, episodes: int, seed: int = 0, batch: int = 32, recorder=None,
            on_step: Callable[[int], None] | None = None) -> tuple[list[EpisodeResult], RunSummary]:
        """Run ``episodes`` episodes in batches of ``batch``; record each to ``recorder`` if given."""
        if episodes < 1:
            raise synth_error(f"the number of episodes must be at least 1, got {episodes}")
        if batch < 1:
            raise synth_error(f"the batch size must be at least 1, got {batch}")
        t0 = time.perf_counter()
        cut_before = self._ascents_cut()
        results: list[EpisodeResult] = []
        for start in range(0, episodes, batch):
            with _at_scenario(self.scenario):
                chunk = self.run_batch(list(range(start, min(start + batch, episodes))), seed, on_step)
            if recorder is not None:
                for r in chunk:
                    self.record(recorder, r)
            results.extend(chunk)
        return results, summarize(results, time.perf_counter() - t0, batch, self._ascents_cut() - cut_before)

    def _ascents_cut(self) -> int:
        """The gradient ascents and margin stages ``[solver] time_limit`` has stopped so far (a planner
        without any: 0)."""
        return (int(getattr(getattr(self.planner, "optimizer", None), "cut", 0))
                + int(getattr(self.planner, "refine_cut", 0)))

    def record(self, recorder, r: EpisodeResult) -> None:
        """Write one episode to an open ``stlc.record.Recorder``."""
        ep = recorder.episode(r.index, seed=r.seed[0] * 1_000_003 + r.seed[1], initial_state=r.states[0].tolist(),
                              obstacles=r.obstacles)
        K = r.applied.shape[0]
        for k in range(K + 1):
            lower, upper, verdict = r.monitor[k]
            cbf = {n: float(v) for n, v in zip(r.barrier_names, r.barriers[k])} if r.barrier_names else None
            if k < K:
                guard = (None if r.handovers is None else
                         ("planner" if r.handovers[k] else "rnn", float(r.predicted[k])))
                ep.step(k, state=r.states[k].tolist(), control=r.applied[k].tolist(),
                        reference=r.reference[k].tolist(), cbf=cbf, cbf_changed=bool(r.cbf_changed[k]),
                        monitor=(lower, upper, verdict), guard=guard)
            else:
                ep.step(k, state=r.states[k].tolist(), cbf=cbf, monitor=(lower, upper, verdict))
        ep.finish(robustness=r.robustness, success=r.success,
                  timings={"episode_seconds": r.episode_seconds,
                           "reference_solve_seconds_median": float(np.median(r.reference_seconds)),
                           "cbf_solve_seconds_median": float(np.median(r.cbf_seconds))})
