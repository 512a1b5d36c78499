"""The seed paper's contribution: an LSTM trained by imitation, made safe by the CBF filter.

``LstmPolicy`` maps the state sequence ``q_0 .. q_k`` to the reference control ``u_k^ref`` (the
hidden state carries the history, which STL satisfaction needs); its output is ``tanh`` scaled to
the control box. ``train_policy`` fits it to a dataset's reference controls (MSE over whole
sequences, Adam, a seeded validation split, the best checkpoint kept). ``RnnController`` runs it in
closed loop: at each step the LSTM predicts the reference control from the current state, the CBF
filter makes it safe against the obstacles of the moment (never seen in training), the system
steps. A saved model (``model.pt``) carries the spec, the scenario and the normalisation, so that
it loads and runs alone.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ...errors import Diagnostic, StlModelError
from ...files import atomic_path

__all__ = ["LstmPolicy", "TrainConfig", "train_policy", "save_policy", "load_policy", "RnnController",
           "StlModelError"]

MODEL_FORMAT = "stlc-lstm-policy"


class LstmPolicy(nn.Module):
    """``u_k = mid + half * tanh(W h_k)``, ``h_k = LSTM((q_k - mean) / std, h_{k-1})``."""

    def __init__(self, n_states: int, n_controls: int, u_low, u_high, mean, std, hidden: int = 64,
                 layers: int = 2, dropout: float = 0.5):
        super().__init__()
        self.config = {"n_states": n_states, "n_controls": n_controls, "hidden": hidden, "layers": layers,
                       "dropout": dropout}
        self.lstm = nn.LSTM(n_states, hidden, layers, batch_first=True, dropout=dropout if layers > 1 else 0.0)
        self.head = nn.Linear(hidden, n_controls)
        as64 = lambda v: torch.as_tensor(np.asarray(v, dtype=np.float64))  # noqa: E731
        self.register_buffer("mean", as64(mean))
        self.register_buffer("std", as64(std))
        self.register_buffer("u_mid", (as64(u_high) + as64(u_low)) / 2)
        self.register_buffer("u_half", (as64(u_high) - as64(u_low)) / 2)

    def forward(self, states: torch.Tensor, hidden=None):
        """Controls ``(B, T, m)`` for states ``(B, T, n)``; also the final hidden state."""
        x = (states - self.mean) / self.std
        h, hidden = self.lstm(x.to(self.head.weight.dtype), hidden)
        return self.u_mid + self.u_half * torch.tanh(self.head(h)).to(self.u_mid.dtype), hidden

    def step(self, state: torch.Tensor, hidden=None):
        """One closed-loop step: controls ``(B, m)`` for states ``(B, n)``."""
        u, hidden = self.forward(state[:, None], hidden)
        return u[:, 0], hidden

    def stepper(self) -> "NumpyStepper":
        """A float64 numpy copy for one robot at a time: a step is a few small matrix products,
        without torch's per-call overhead."""
        return NumpyStepper(self)


class NumpyStepper:
    """``u = stepper(q)`` for one state ``(n,)``, carrying the LSTM's state between calls: one
    compiled call a step (``rnn_jit``) where numba runs, else a few small numpy products."""

    def __init__(self, policy: LstmPolicy):
        from .rnn_jit import compiled_step

        sd = {k: v.detach().double().cpu().numpy() for k, v in policy.state_dict().items()}
        layers = policy.config["layers"]
        self.W = [np.concatenate([sd[f"lstm.weight_ih_l{i}"], sd[f"lstm.weight_hh_l{i}"]], axis=1) for i in range(layers)]
        self.b = [sd[f"lstm.bias_ih_l{i}"] + sd[f"lstm.bias_hh_l{i}"] for i in range(layers)]
        self.head_W, self.head_b = sd["head.weight"], sd["head.bias"]
        self.mean, self.inv_std = sd["mean"], 1.0 / sd["std"]
        self.mid, self.half = sd["u_mid"], sd["u_half"]
        self.hidden = policy.config["hidden"]
        self._compiled = compiled_step()
        if self._compiled is not None:  # the compiled step's layout: weights transposed, biases stacked
            H = self.hidden
            # a float32 network's weights stay float32 (exactly its values; half the memory to stream
            # per step); the arithmetic is float64 either way
            kind = np.float32 if policy.head.weight.dtype == torch.float32 else np.float64
            self._weights = (np.ascontiguousarray(self.W[0].T, dtype=kind),
                             np.ascontiguousarray(np.stack([W.T for W in self.W[1:]]) if layers > 1
                                                  else np.zeros((0, 2 * H, 4 * H)), dtype=kind),
                             np.ascontiguousarray(np.stack(self.b)), np.ascontiguousarray(self.head_W.T),
                             self.head_b, self.mean, self.inv_std, self.mid, self.half)
            self._gates = np.empty((4, max(4 * H, len(self.mean))))  # the step's work rows
        self.reset()

    def reset(self) -> None:
        self.memory = np.zeros((2, len(self.W), self.hidden))  # the hidden states, then the cells, per layer

    def copy(self) -> "NumpyStepper":
        """A stepper in the same state that runs on alone (the weights are shared, never written)."""
        other = object.__new__(NumpyStepper)
        other.__dict__.update(self.__dict__)  # a step makes new state arrays, never writes them
        return other  # (the gates' scratch is shared: a step uses it only while it runs)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        memory = np.empty_like(self.memory)
        if self._compiled is not None:
            u = np.empty(self.mid.shape[0])
            self._compiled(*self._weights, q if q.dtype == np.float64 and q.flags.c_contiguous
                           else np.ascontiguousarray(q, dtype=np.float64), self.memory, memory, self._gates, u)
            self.memory = memory
            return u
        x = (q - self.mean) * self.inv_std
        H = self.hidden
        (h0, c0), (h, c) = self.memory, memory
        for i, (W, b) in enumerate(zip(self.W, self.b)):
            g = W @ np.concatenate([x, h0[i]]) + b  # gates i, f, g, o (torch's order)
            s = 1.0 / (1.0 + np.exp(-g))  # elementwise: the same numbers as gate by gate, in fewer calls
            c[i] = s[H:2 * H] * c0[i] + s[:H] * np.tanh(g[2 * H:3 * H])
            h[i] = x = s[3 * H:] * np.tanh(c[i])
        self.memory = memory
        return self.mid + self.half * np.tanh(self.head_W @ x + self.head_b)


class _Steps:
    """The policy in closed loop for a batch: ``steps(states (E, n)) -> controls (E, m)``, carrying the
    LSTM's state; ``copy()`` continues from the same state on its own (a look-ahead)."""

    def __init__(self, policy: LstmPolicy, one: bool):
        self.policy = policy
        self.numpy = policy.stepper() if one else None  # one robot: numpy, no torch overhead
        self.hidden = None

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        if self.numpy is not None:
            return torch.from_numpy(self.numpy(states[0].cpu().numpy())).to(states)[None]
        with torch.no_grad():
            u, self.hidden = self.policy.step(states, self.hidden)
        return u

    def copy(self) -> "_Steps":
        other = object.__new__(_Steps)
        other.policy, other.hidden = self.policy, self.hidden  # torch's LSTM never writes its state in place
        other.numpy = self.numpy.copy() if self.numpy is not None else None
        return other


@dataclass(frozen=True)
class TrainConfig:
    """The network and its optimisation (``stlc train``'s options)."""

    epochs: int = 300
    hidden: int = 64
    layers: int = 2
    dropout: float = 0.5
    learning_rate: float = 0.01
    batch: int = 128
    validation: float = 0.1
    seed: int = 0
    dtype: str = "float32"  # the network; inputs and outputs stay float64


@dataclass
class TrainResult:
    policy: LstmPolicy
    train_loss: list[float] = field(default_factory=list)
    validation_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0
    seconds: float = 0.0


def train_policy(states: np.ndarray, reference: np.ndarray, u_low, u_high, config: TrainConfig,
                 on_epoch: Callable[[int, float, float], None] | None = None,
                 checkpoint: Callable[[LstmPolicy, int, float], None] | None = None,
                 init: LstmPolicy | None = None, epochs: int | None = None,
                 labelled: np.ndarray | None = None) -> TrainResult:
    """Fit an ``LstmPolicy`` to ``reference (M, K, m)`` from ``states (M, K+1, n)`` (the last state is unused).

    The input at step k is ``q_k`` and the target ``u_k^ref``. A seeded fraction ``validation``
    of the trajectories is held out; the weights of the epoch with the least validation loss are
    kept (and passed to ``checkpoint``). ``init`` continues training a policy (its weights and
    normalisation) for ``epochs`` (default ``config.epochs``). ``labelled (M, K)`` bools, where
    given, says which steps have a target: the loss is the mean over those only (the network still
    reads every step's state).
    """
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    M = states.shape[0]
    order = rng.permutation(M)
    n_val = int(round(config.validation * M)) if M > 1 else 0
    val_idx, train_idx = order[:n_val], order[n_val:]
    inputs = torch.as_tensor(states[:, :-1], dtype=torch.float64)
    targets = torch.as_tensor(reference, dtype=torch.float64)
    if labelled is not None and np.shape(labelled) != reference.shape[:2]:
        raise ValueError(f"labelled must be {tuple(reference.shape[:2])} (trajectories, steps), got {np.shape(labelled)}")
    weight = None if labelled is None or bool(np.all(labelled)) else torch.as_tensor(labelled, dtype=torch.float64)

    def error(pred: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        square = (pred - targets[rows]) ** 2
        if weight is None:
            return square.mean()
        w = weight[rows]
        return (square * w[..., None]).sum() / (w.sum().clamp(min=1.0) * square.shape[-1])
    flat = inputs[train_idx].reshape(-1, inputs.shape[-1])
    mean = flat.mean(0)
    std = flat.std(0).clamp(min=1e-6) if flat.shape[0] > 1 else torch.ones_like(mean)
    if init is not None:
        policy = init
    else:
        policy = LstmPolicy(inputs.shape[-1], targets.shape[-1], u_low, u_high, mean, std, config.hidden,
                            config.layers, config.dropout)
        policy.lstm.to(getattr(torch, config.dtype))
        policy.head.to(getattr(torch, config.dtype))
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
    result = TrainResult(policy)
    best_state, best_val = None, math.inf
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(config.seed)
    for epoch in range(1, (epochs or config.epochs) + 1):
        policy.train()
        perm = torch.as_tensor(train_idx)[torch.randperm(len(train_idx), generator=gen)]
        total, count = 0.0, 0
        for start in range(0, len(perm), config.batch):
            rows = perm[start : start + config.batch]
            pred, _ = policy(inputs[rows])
            loss = error(pred, rows)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(rows)
            count += len(rows)
        train_loss = total / max(count, 1)
        policy.eval()
        with torch.no_grad():
            rows = torch.as_tensor(val_idx if n_val else train_idx)
            pred, _ = policy(inputs[rows])
            val_loss = float(error(pred, rows))
        result.train_loss.append(train_loss)
        result.validation_loss.append(val_loss)
        if val_loss < best_val:
            best_val, result.best_epoch = val_loss, epoch
            best_state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
            if checkpoint is not None:
                checkpoint(policy, epoch, val_loss)
        if on_epoch is not None:
            on_epoch(epoch, train_loss, val_loss)
    if best_state is not None:
        policy.load_state_dict(best_state)
    policy.eval()
    result.seconds = time.perf_counter() - t0
    return result


def save_policy(policy: LstmPolicy, path: str | os.PathLike[str], info: dict[str, Any]) -> None:
    """Write the model with everything needed to run it alone (``info``: spec, scenario, dynamics...)."""
    payload = {"format": MODEL_FORMAT, "config": dict(policy.config), "state_dict": policy.state_dict(),
               "info": info}
    target = Path(path)
    with atomic_path(target) as tmp:
        torch.save(payload, tmp)


def load_policy(path: str | os.PathLike[str]) -> tuple[LstmPolicy, dict[str, Any]]:
    name = os.fspath(path)
    try:
        payload = torch.load(name, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise StlModelError(Diagnostic("model", "no such model file", name, 1, 1)) from None
    except Exception as exc:  # noqa: BLE001 - a foreign or damaged file; torch's advice is not repeated
        raise StlModelError(Diagnostic("model", f"not a model file stlc can read (as plain weights: "
                                       f"{type(exc).__name__})", name, 0, 0)) from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise StlModelError(Diagnostic("model", "not an stlc model (made by 'stlc train')", name, 0, 0))
    cfg, sd, info = _checked_payload(payload, name)
    policy = LstmPolicy(cfg["n_states"], cfg["n_controls"], np.zeros(cfg["n_controls"]), np.ones(cfg["n_controls"]),
                        np.zeros(cfg["n_states"]), np.ones(cfg["n_states"]), cfg["hidden"], cfg["layers"], cfg["dropout"])
    dtype = sd["head.weight"].dtype
    policy.lstm.to(dtype)
    policy.head.to(dtype)
    try:
        policy.load_state_dict(sd)
    except RuntimeError:
        raise StlModelError(Diagnostic("model", "the weights do not fit the network the file describes", name,
                                       0, 0)) from None
    policy.eval()
    return policy, info


#: What a model file must say about its network before anything is allocated (a hostile or damaged
#: file must not make stlc allocate terabytes): key -> (type, lowest, highest).
_NETWORK = {"n_states": (int, 1, 1024), "n_controls": (int, 1, 1024), "hidden": (int, 1, 8192),
            "layers": (int, 1, 64), "dropout": ((int, float), 0, 1)}
_INFO = ("spec_text", "spec_file", "spec_name", "scenario_path", "dynamics", "state_names", "control_names")


def _checked_payload(payload: dict[str, Any], name: str) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    def bad(what: str) -> StlModelError:
        return StlModelError(Diagnostic("model", f"a damaged stlc model: {what}", name, 0, 0))

    cfg, sd, info = payload.get("config"), payload.get("state_dict"), payload.get("info")
    if not isinstance(cfg, dict) or not isinstance(sd, dict) or not isinstance(info, dict):
        raise bad("it lacks its network description, weights or metadata")
    for key, (kind, lo, hi) in _NETWORK.items():
        v = cfg.get(key)
        if not isinstance(v, kind) or isinstance(v, bool) or not lo <= v <= hi:
            raise bad(f"'{key}' is {v!r}, expected a number in [{lo}, {hi}]")
    if not all(isinstance(t, torch.Tensor) for t in sd.values()) or "head.weight" not in sd:
        raise bad("its weights are not tensors of an LSTM policy")
    return cfg, sd, info


def require_info(info: dict[str, Any], name: str) -> None:
    """An error naming the model when its metadata lacks what running it needs."""
    missing = [k for k in _INFO if k not in info]
    if missing:
        raise StlModelError(Diagnostic("model", f"a damaged stlc model: its metadata lacks {', '.join(missing)}",
                                       name, 0, 0))


class RnnController:
    """The RNN+CBF feedback controller over a synthesizer's dynamics, barriers and draws.

    ``guard=True`` makes it the monitor-guarded controller (beyond the paper): at every step the
    RNN's proposal is checked by a look-ahead, a rollout of the RNN+CBF loop itself from the current
    state to the end of the horizon on the nominal model (no disturbance: the controller does not
    know it), scored with the scenario's semantics on the whole trajectory, the executed past
    included. Where the look-ahead's robustness is at most ``margin`` the spec is about to be
    lost, and that step's reference control comes from the synthesizer's planner instead (the direct
    solution's re-plan from the current state with the past fixed, warm-started from the rollout's
    controls); the CBF filters it as it filters the RNN's. The RNN keeps reading the states, so it
    takes the next step back as soon as its own look-ahead satisfies again.
    """

    def __init__(self, policy: LstmPolicy, synth, *, guard: bool = False, margin: float = 0.0):
        self.policy = policy
        self.synth = synth
        self.guard = guard
        self.margin = float(margin)

    #: Steps whose states are what the last look-ahead predicted replay its controls, filter
    #: results, next states and network states (the same computation on the same numbers) instead
    #: of running the network, the filter and the model again; False recomputes them (for tests).
    replay = True
    #: One robot runs on floats (the numpy network, the filter's one-robot path, the float model, no
    #: tensor per step); False runs it on tensors as a batch (for comparisons).
    floats = True

    def run_batch(self, indices: list[int], seed: int, draws: list | None = None):
        """Episodes ``indices`` (draws of ``synth`` for ``seed``, or ``draws`` where given) under the
        RNN+CBF controller.

        ``reference_seconds`` of the results are the network's time per step (with the guard: the
        look-ahead and any re-plan too; a replayed step's filter ran in the look-ahead, and its
        time is counted there).
        """
        from ..episodes.runner import EpisodeBatch

        batch = EpisodeBatch(self.synth, indices, seed, draws)
        K = self.synth.K
        if self.guard:
            batch.handovers = torch.zeros(len(indices), K, dtype=torch.bool)
            batch.predicted = torch.full((len(indices), K), math.nan, dtype=torch.float64)
        steps = _Steps(self.policy, one=len(indices) == 1)
        if not self.floats:
            batch.one_on_floats = False
        floats = self._floats(batch, steps)  # one robot: numpy states and controls, no tensor per step
        if floats and self.guard:
            batch.predicted_view = batch.predicted.numpy()
        states = batch.states.numpy() if floats else None
        forecast: _Forecast | None = None  # the last look-ahead
        for k in range(K):
            t0 = time.perf_counter()
            if self.guard and self.replay and forecast is not None and forecast.holds(batch, k, self.margin):
                j = k - forecast.k
                steps = forecast.steps[j - 1]
                forecast.predict(batch, k)
                batch.step(k, forecast.control(k), t0, time.perf_counter(), safe=forecast.safe[j],
                           nominal=forecast.nominal(k))
                continue
            u_ref = steps.numpy(states[0, k])[None] if floats else steps(batch.states[:, k])
            safe = None
            if self.guard:
                u_ref, forecast, safe = self._guarded(batch, k, u_ref, steps, forecast)
            if safe is None or not self.replay:
                batch.step(k, u_ref, t0, time.perf_counter())
            else:  # the look-ahead stepped the model with this control from this state: its next state
                batch.step(k, u_ref, t0, time.perf_counter(), safe=safe, nominal=forecast.nominal(k))
        return batch.results()

    def lookahead(self, batch, k: int, u_first: torch.Tensor, steps: _Steps) -> "_Forecast":
        """The RNN+CBF loop rolled out from step ``k`` (first control ``u_first``; ``steps``, the
        policy after reading ``q_k``, is copied, not advanced) on the nominal model: its robustness
        on the whole trajectory ``(E,)``, its reference controls, filter results, network states
        and states ``(E, K + 1, n)``. Each step is filtered and stepped exactly as
        ``EpisodeBatch.step`` does."""
        synth, dyn, K = self.synth, self.synth.dynamics, self.synth.K
        if self._floats(batch, steps):
            return self._lookahead_one(batch, k, u_first, steps)
        steps = steps.copy()
        after: list[_Steps] = []
        with torch.no_grad():
            states = batch.states.clone()
            view = states.numpy() if states.device.type == "cpu" else None  # writes without torch's indexing
            controls, safe = [], []
            u = u_first
            for j in range(k, K):
                q = states[:, j]
                if j > k:
                    u = steps(q)
                    after.append(steps.copy())
                controls.append(u)
                safe.append(batch.safe_control(q, u))
                nxt = dyn.step(q, safe[-1][0])
                if view is not None:
                    view[:, j + 1] = nxt.numpy()
                else:
                    states[:, j + 1] = nxt
            semantics = synth.scored_semantics
            executed = (torch.cat([batch.applied[:, :k], torch.stack([a for a, _, _ in safe], dim=1).to(batch.applied)],
                                  dim=1) if synth.reads_controls else None)
            robustness = synth.final[semantics](synth.to_spec(states, executed))
        return _Forecast(k, states, robustness, torch.stack(controls, dim=1), safe, after)

    def _floats(self, batch, steps: _Steps) -> bool:
        """Whether a look-ahead can run on floats (``_lookahead_one``): one robot on the CPU in
        float64 with the numpy network, a model with a float step, the filter's one-robot path (or
        no barriers), a spec on the states alone."""
        return batch.one_on_floats and steps.numpy is not None and not self.synth.reads_controls

    def _lookahead_one(self, batch, k: int, u_first: "torch.Tensor | np.ndarray", steps: _Steps) -> "_Forecast":
        """``lookahead`` for one robot on floats: the compiled loop while the filter does not act
        (``lookahead_jit``) and the filter's one-robot path where it does (``CbfFilter.one``, which
        ``EpisodeBatch`` runs for one robot too), else every step in Python; the whole trajectory's
        robustness by the anchored kernel where it covers the spec (``Synthesizer.score_one``). The
        executed steps take their next states from the look-ahead (``nominal``), so that the
        controller computes every step one way."""
        synth, dyn, K = self.synth, self.synth.dynamics, self.synth.K
        steps = steps.copy()
        states = batch.states_view[0].copy()
        controls = np.empty((K - k, dyn.m))
        applied = np.empty((K - k, dyn.m))
        flags: list[tuple[Any, Any]] = []
        u = u_first[0] if isinstance(u_first, np.ndarray) else u_first[0].numpy()
        if batch.rollout is False:  # made once per batch: the barriers are the batch's
            batch.rollout = self._compiled_rollout(batch, steps.numpy)
        if batch.rollout is not None:
            after = self._rollout(batch.rollout, batch, k, u, steps, states, controls, applied, flags)
        else:
            after = self._rollout_floats(batch, k, u, steps, states, controls, applied, flags)
        value = synth.score_array(states)
        robustness = None
        if value is None:
            robustness = synth.score_one(torch.from_numpy(states)[None])
            value = float(robustness[0])
        safe = [(applied[i: i + 1], c, f) for i, (c, f) in enumerate(flags)]  # what EpisodeBatch._step_one reads
        return _Forecast(k, None, robustness, None, safe, after, value, states, controls)

    def _rollout_floats(self, batch, k: int, u: np.ndarray, steps: _Steps, states: np.ndarray, controls: np.ndarray,
                        applied: np.ndarray, flags: list) -> list[_Steps]:
        """The look-ahead's steps in Python: the network, ``CbfFilter.one`` (or the clip), the
        float model; the network after each step, for replays."""
        synth, dyn, K = self.synth, self.synth.dynamics, self.synth.K
        stepper = steps.numpy
        after: list[_Steps] = []
        cbf = synth.cbf
        barriers = batch.barrier.floats(0) if cbf is not None else None
        for j in range(k, K):
            q = states[j]
            if j > k:
                u = stepper(q)
                after.append(steps.copy())
            controls[j - k] = u
            q_list = q.tolist()
            if cbf is not None:
                r = cbf.one(q_list, u.tolist(), barriers)
                a, changed, feasible = r.control, r.changed, r.feasible
            else:
                a, changed, feasible = dyn.clip_floats(u.tolist()), None, None
            applied[j - k] = a
            flags.append((changed, feasible))
            states[j + 1] = dyn.next_floats(q_list, a)
        return after

    def _compiled_rollout(self, batch, stepper: NumpyStepper) -> tuple | None:
        """The compiled look-ahead (``lookahead_jit``) and its arguments for this batch's barriers,
        or None where it does not cover the network, the model or the barriers."""
        synth, dyn = self.synth, self.synth.dynamics
        from ..safety.cbf_jit import model_arguments

        model = model_arguments(dyn)
        if stepper._compiled is None or model is None:
            return None
        barriers = batch.barrier.floats(0) if synth.cbf is not None else None
        expressions = batch.barrier.expressions if barriers is not None else ()
        key = tuple(id(e) for e in expressions)
        cache = self.__dict__.setdefault("_rollouts", {})
        if key not in cache:  # per set of expression barriers (the synthesizer's, shared by every batch)
            from .lookahead_jit import BarrierProgram, NotCompiled, compiled_rollout

            fn = compiled_rollout()
            try:
                program = BarrierProgram([e.node for e in expressions], dyn.state_names) if fn is not None else None
            except NotCompiled:
                program = None
            cache[key] = None if program is None else (fn, program)
        if cache[key] is None:
            return None
        fn, program = cache[key]
        lo, hi = np.array(dyn.u_low, dtype=float), np.array(dyn.u_high, dtype=float)
        L = len(barriers) if barriers is not None else 0
        alphas = np.array(synth.cbf.alphas(L) if synth.cbf is not None else [], dtype=float)
        if barriers is None:
            fixed = (*model, lo, hi, np.zeros((0, 3)), 1.0, 0, 0, 0.0, alphas, program.ops, program.consts,
                     program.roots)
        else:
            fixed = (*model, lo, hi, barriers.array(), float(barriers.sign), barriers.position[0],
                     barriers.position[1], float(barriers.margin), alphas, program.ops, program.consts, program.roots)
        scratch = np.empty((4, max(dyn.n, dyn.m, L, program.ops.shape[0], 1)))  # (the loop's work rows)
        return fn, fixed, scratch, (False, True) if barriers is not None else (None, None)

    def _rollout(self, compiled: tuple, batch, k: int, u: np.ndarray, steps: _Steps, states: np.ndarray,
                 controls: np.ndarray, applied: np.ndarray, flags: list) -> "_NetworkStates":
        """The look-ahead's steps by the compiled loop, and in Python (``CbfFilter.one``) each step
        where the filter acts; the network's states after each step, for replays."""
        fn, fixed, scratch, passed = compiled
        synth, dyn, K = self.synth, self.synth.dynamics, self.synth.K
        stepper = steps.numpy
        memories = np.empty((max(K - k - 1, 0), *stepper.memory.shape))
        memory = stepper.memory
        barriers = batch.barrier.floats(0) if synth.cbf is not None else None
        u_first = np.ascontiguousarray(u, dtype=np.float64)
        j = k
        while j < K:
            stop = fn(*stepper._weights, memory, *fixed, states, k, j, K, u_first, controls, applied, memories,
                      stepper._gates, scratch)
            flags.extend([passed] * (stop - j))
            if stop >= K:
                break
            # the filter acts at step `stop` (or its check was not finite): the Python filter there
            q = states[stop].tolist()
            r = synth.cbf.one(q, controls[stop - k].tolist(), barriers)
            applied[stop - k] = r.control
            flags.append((r.changed, r.feasible))
            states[stop + 1] = dyn.next_floats(q, r.control)
            if stop > k:
                memory = memories[stop - k - 1]
            j = stop + 1
        return _NetworkStates(steps, memories)

    def _guarded(self, batch, k: int, u_rnn: torch.Tensor, steps: _Steps, forecast: "_Forecast | None"):
        """The reference control of step ``k`` (the RNN's, or the planner's where the look-ahead
        fails), the look-ahead it was decided on, and the filter's result for that control where
        the look-ahead already has it (else None).

        When every state so far is exactly what the last look-ahead predicted (no disturbance, no
        hand-over since), the look-ahead from here is that same computation (the same network state,
        filter and model on the same numbers), so its result is reused instead of rolled out again.
        """
        synth = self.synth
        if forecast is not None and forecast.follows(batch, k) and not forecast.at_risk(self.margin):
            forecast.predict(batch, k)
            return u_rnn, forecast, forecast.safe[k - forecast.k]
        forecast = self.lookahead(batch, k, u_rnn, steps)
        forecast.predict(batch, k)
        if not forecast.at_risk(self.margin):
            return u_rnn, forecast, forecast.safe[0]
        risky = (forecast.robustness <= self.margin).nonzero().squeeze(-1)
        u_rnn = torch.as_tensor(u_rnn)  # (one robot's is an array)
        rows = risky.tolist()
        planner = synth.planner
        warm = _fit(forecast.controls[risky], planner.problem.steps(k)) if hasattr(planner, "problem") else None
        plan = synth.plan(batch.states[risky, : k + 1], k, warm, [batch.draws[r] for r in rows], batch.applied[risky])
        u = u_rnn.clone()
        u[risky] = plan.controls[:, 0].to(u)
        batch.handovers[risky.cpu(), k] = True
        batch.planned[risky.cpu(), k] = plan.robustness.cpu().to(batch.planned.dtype)
        return u, forecast, None


class _NetworkStates:
    """The network after each look-ahead step ``j > k`` as ``_Steps`` (``[j - k - 1]``), made on
    demand from the compiled look-ahead's memories."""

    def __init__(self, steps: _Steps, memories: np.ndarray):
        self.steps, self.memories = steps, memories

    def __len__(self) -> int:
        return self.memories.shape[0]

    def __getitem__(self, i: int) -> _Steps:
        other = self.steps.copy()
        other.numpy.memory = self.memories[i]  # (a step never writes its memory: it makes a new one)
        return other


class _Forecast:
    """A look-ahead from step ``k``: the nominal states ``(E, K + 1, n)``, the whole trajectory's
    robustness ``(E,)``, and per step ``j >= k`` the reference controls ``controls[:, j - k]``, the
    filter's ``safe[j - k]`` (applied control, changed, feasible) and, for ``j > k``, the network
    after reading ``q_j`` (``steps[j - k - 1]``). One robot's look-ahead on floats keeps arrays
    (``array``: states ``(K + 1, n)``, ``control_array``: ``(K - k, m)``) and its robustness as a
    float (``value``); its tensors are made only where something asks for them (a hand-over)."""

    __slots__ = ("k", "safe", "steps", "value", "array", "control_array", "_states", "_robustness", "_controls")

    def __init__(self, k: int, states: torch.Tensor | None, robustness: torch.Tensor | None,
                 controls: torch.Tensor | None, safe: list, steps, value: float | None = None,
                 array: np.ndarray | None = None, control_array: np.ndarray | None = None):
        self.k, self.safe, self.steps = k, safe, steps
        self.value, self.array, self.control_array = value, array, control_array
        self._states, self._robustness, self._controls = states, robustness, controls

    @property
    def states(self) -> torch.Tensor:
        if self._states is None:
            self._states = torch.from_numpy(self.array)[None]
        return self._states

    @property
    def robustness(self) -> torch.Tensor:
        if self._robustness is None:
            self._robustness = torch.tensor([self.value], dtype=torch.float64)
        return self._robustness

    @property
    def controls(self) -> torch.Tensor:
        if self._controls is None:
            self._controls = torch.from_numpy(self.control_array)[None]
        return self._controls

    def nominal(self, k: int) -> "torch.Tensor | np.ndarray":
        """The predicted state after step ``k`` ``(E, n)`` (one robot on floats: an array row)."""
        return self.array[k + 1: k + 2] if self.array is not None else self.states[:, k + 1]

    def control(self, k: int) -> "torch.Tensor | np.ndarray":
        """The reference control of step ``k`` ``(E, m)`` (one robot on floats: an array row)."""
        j = k - self.k
        return self.control_array[j: j + 1] if self.control_array is not None else self.controls[:, j]

    def holds(self, batch, k: int, margin: float) -> bool:
        """Whether step ``k`` is this look-ahead's own step: every state so far as it predicted, and
        no episode's prediction at or below ``margin`` (which the guard would act on)."""
        return k > self.k and not self.at_risk(margin) and self.follows(batch, k)

    def follows(self, batch, k: int) -> bool:
        """Whether every state up to step ``k`` is what this look-ahead predicted."""
        if self.array is not None:  # one robot: its own predictions (the rows before were copied from
            # the batch, which never rewrites a past state) as lists, without torch's or numpy's call overhead
            return self.array[self.k + 1: k + 1].tolist() == batch.states_view[0, self.k + 1: k + 1].tolist()
        return torch.equal(self.states[:, : k + 1], batch.states[:, : k + 1])

    def at_risk(self, margin: float) -> bool:
        """Whether some episode's predicted robustness is at most ``margin`` (NaN is not)."""
        if self.value is not None:
            return self.value <= margin
        return bool((self.robustness <= margin).any())

    def predict(self, batch, k: int) -> None:
        """Record this look-ahead's prediction as step ``k``'s."""
        if self.value is not None:
            batch.predicted_view[0, k] = self.value
        else:
            batch.predicted[:, k] = self.robustness.cpu().double()


def _fit(controls: torch.Tensor, steps: int) -> torch.Tensor:
    """Controls ``(E, S, m)`` cut or padded (with the last) to ``steps`` steps: a planner's warm start."""
    if controls.shape[1] >= steps:
        return controls[:, :steps]
    return torch.cat([controls, controls[:, -1:].expand(-1, steps - controls.shape[1], -1)], dim=1)
