"""The synthesis API: run episodes, make a dataset, train, evaluate, and the whole pipeline.

Each function takes one frozen job object and returns a report object whose ``to_json()`` is
what ``stlc ... --json`` prints and what ``summary.json``/``report.json`` hold. The command line,
the benchmarks and the tests all call these. Progress is reported through an optional
``progress(what, done, total)`` callback; nothing here prints.

Recording: synthesis sits below the recording stage, so the functions that record episodes take
the recorder class as an argument (``recorder=stlc.record.Recorder``: MCAP files that Foxglove
opens); without it no MCAP file is written. Anything with ``Recorder``'s constructor and
``episode``/``step``/``finish`` methods will do.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import StlError, input_error
from ..files import json_number, output_directory, output_files, write_json
from .config import DAGGER_EPOCH_DIVISOR, DAGGER_POOL, DAGGER_ROUNDS, DAGGER_SIZE, VALIDATION_DRAWS, SynthConfig
from .learning.rnn import TrainConfig

__all__ = [
    "Progress", "EpisodesJob", "EpisodesReport", "run_episodes", "DatasetJob", "ImportJob", "DatasetReport",
    "make_dataset", "import_dataset", "TrainJob", "TrainReport", "train_model", "EvalJob", "EvalReport",
    "evaluate_model", "PipelineJob", "PipelineReport", "run_pipeline", "FalsifyJob", "FalsifyReport", "falsify",
]

#: ``progress(what, done, total)``: a stage's name and how far it is.
Progress = Callable[[str, float, float], None]
RecorderFactory = Callable[..., Any]


def _one_thread() -> None:
    """Measured: one torch thread is fastest for these small, overhead-bound problems."""
    import torch

    torch.set_num_threads(1)


# ----------------------------------------------------------------------------- episodes


@dataclass(frozen=True)
class EpisodesJob:
    """``episodes`` episodes in lockstep batches of ``batch``; episode i draws from ``(seed, i)``.
    ``out`` (default ``runs/<spec file stem>-<method>``) gets ``episodes.mcap`` and ``summary.json``."""

    synth: SynthConfig
    episodes: int = 20
    seed: int = 0
    batch: int = 32
    out: str | None = None
    force: bool = False

    def out_dir(self, method: str) -> Path:
        return Path(self.out) if self.out else Path("runs") / f"{Path(self.synth.spec_file).stem}-{method}"


@dataclass(frozen=True)
class EpisodesReport:
    """What ``run_episodes`` measured; ``results`` holds every episode (left out of the JSON)."""

    job: EpisodesJob
    spec: str
    scenario: str
    method: str
    dynamics: str
    semantics: str
    horizon: int
    summary: Any  # runner.RunSummary
    results: list = field(repr=False)
    recording: str | None
    summary_path: str

    @property
    def success(self) -> bool:
        return self.summary.success_rate == 1.0

    def to_json(self) -> dict[str, Any]:
        s, job = self.summary, self.job
        return {
            "spec": self.spec, "file": job.synth.spec_file, "scenario": self.scenario, "method": self.method,
            "dynamics": self.dynamics, "semantics": self.semantics, "seed": job.seed, "episodes": job.episodes,
            "batch": job.batch, "horizon": self.horizon,
            "success_rate": s.success_rate, "satisfied_rate": s.satisfied_rate, "safe_rate": s.safe_rate,
            "safety_violations": s.safety_violations, "steps_without_safe_control": s.unsafe_steps,
            "rescue_solves": s.rescues, "time_limited_solves": s.time_limited_solves,
            "mean_robustness_successful": {k: json_number(v) for k, v in s.mean_robustness_successful.items()},
            "median_reference_solve_seconds": s.median_reference_solve_seconds,
            "median_cbf_solve_seconds": s.median_cbf_solve_seconds,
            "median_episode_seconds": s.median_episode_seconds, "total_seconds": s.total_seconds,
            "failed_episodes": [r.index for r in self.results if not r.success],
            **({"certificates": [r.certificate for r in self.results]}
               if any(r.certificate is not None for r in self.results) else {}),
            "recording": self.recording, "summary": self.summary_path,
        }


def run_episodes(job: EpisodesJob, *, recorder: RecorderFactory | None = None,
                 progress: Progress | None = None) -> EpisodesReport:
    """Run the job's episodes with its method, record each (with ``recorder``), write the summary."""
    _one_thread()
    synth = job.synth.build()
    out = job.out_dir(synth.method)
    mcap_path, summary_path = output_files(out, ["episodes.mcap", "summary.json"], job.force)
    total = job.episodes * synth.K
    done = [0]

    def on_step(n: int) -> None:
        done[0] += n
        if progress is not None:
            progress(f"{synth.spec.name} {synth.method}", done[0], total)

    if recorder is not None:
        with recorder(mcap_path, state=synth.dynamics.state_names, control=synth.dynamics.control_names,
                      spec_text=job.synth.spec_text, spec_name=synth.spec.name, scenario=synth.scenario.as_json(),
                      force=job.force) as rec:
            results, summary = synth.run(job.episodes, seed=job.seed, batch=job.batch, recorder=rec, on_step=on_step)
    else:
        results, summary = synth.run(job.episodes, seed=job.seed, batch=job.batch, on_step=on_step)
    report = EpisodesReport(job, synth.spec.name, synth.scenario.path, synth.method, synth.dynamics.name,
                            synth.scenario.semantics, synth.K, summary, results,
                            str(mcap_path) if recorder is not None else None, str(summary_path))
    write_json(summary_path, report.to_json())
    return report


# ----------------------------------------------------------------------------- datasets


@dataclass(frozen=True)
class DatasetJob:
    """Direct-solution episodes until ``trajectories`` are safe and satisfying, in shards of
    ``batch`` on ``workers`` processes (or a Ray cluster at ``ray``: 'local' starts one); an
    interrupted job resumes in the same ``out``."""

    synth: SynthConfig
    out: str
    trajectories: int = 500
    seed: int = 0
    batch: int = 50
    workers: int = 1
    ray: str | None = None


@dataclass(frozen=True)
class ImportJob:
    """Trajectories made elsewhere: states ``(M, n, K+1)`` and reference controls ``(M, m, K)`` as
    ``.npy`` files; ``control_scale`` multiplies each control (default 1)."""

    synth: SynthConfig
    states_file: str
    controls_file: str
    out: str
    control_scale: tuple[float, ...] | None = None


@dataclass(frozen=True)
class DatasetReport:
    """A dataset on disk and its figures."""

    dataset: Any  # dataset.Dataset
    out: str
    seconds: float | None
    warnings: tuple[str, ...] = ()

    def text(self) -> str:
        data, fig = self.dataset, self.to_json()
        took = f" in {self.seconds:.1f} s" if self.seconds else ""
        return (f"{self.out}: {data.size} satisfying trajectories from {data.episodes_run} episodes{took}; mean "
                f"robustness agm {fig['mean_robustness_agm']:.4f}, agm-unshifted {fig['mean_robustness_agm_unshifted']:.4f}")

    def to_json(self) -> dict[str, Any]:
        data = self.dataset
        return {"dataset": self.out, "trajectories": data.size, "episodes_run": data.episodes_run,
                "satisfying_fraction": data.size / max(data.episodes_run, 1), "dataset_seconds": self.seconds,
                "dataset_controller_seconds": data.seconds,
                **{f"mean_robustness_{k.replace('-', '_')}": float(v.mean()) for k, v in data.robustness.items()}}


def make_dataset(job: DatasetJob, *, progress: Progress | None = None) -> DatasetReport:
    """Generate (or resume) the job's dataset."""
    from .learning.dataset import generate_dataset

    _one_thread()
    job.synth.build()  # input errors before any worker starts
    t0 = time.perf_counter()

    def shards_done(ok: int, episodes: int) -> None:
        if progress is not None:
            progress("dataset", min(ok, job.trajectories), job.trajectories)

    data = generate_dataset(job.synth, job.out, target=job.trajectories, seed=job.seed, batch=job.batch,
                            workers=job.workers, ray_address=job.ray, progress=shards_done)
    return DatasetReport(data, str(job.out), time.perf_counter() - t0)


def import_dataset(job: ImportJob) -> DatasetReport:
    """Store the job's arrays as a dataset (with their robustness under our semantics)."""
    from .learning.dataset import import_arrays
    from .learning.pipeline import authors_arrays

    synth = job.synth.build()
    arrays = []
    for name in (job.states_file, job.controls_file):
        try:
            arrays.append(np.load(name))
        except (OSError, ValueError) as exc:
            raise input_error(f"cannot read a .npy array: {exc}", name) from None
    scale = tuple(job.control_scale) if job.control_scale else (1.0,) * synth.dynamics.m
    try:
        states, reference, rob = authors_arrays(arrays[0], arrays[1], scale, synth)
    except ValueError as exc:
        raise input_error(str(exc), f"{job.states_file}, {job.controls_file}") from None
    dyn = synth.dynamics
    lo, hi = np.array(dyn.u_low), np.array(dyn.u_high)
    outside = int(((reference < lo - 1e-9) | (reference > hi + 1e-9)).any(axis=(1, 2)).sum())
    notes = (f"{outside} imported trajectories have controls outside the box; they are kept",) if outside else ()
    meta = {"imported_from": [str(Path(n).resolve()) for n in (job.states_file, job.controls_file)],
            "control_scale": list(scale), **{k: v for k, v in job.synth.to_json().items()
                                             if k not in ("dynamics", "method")},
            "dynamics": dyn.name, "method": "imported", "seed": None, "horizon": synth.K,
            "semantics": synth.scenario.semantics, "state_names": list(dyn.state_names),
            "control_names": list(dyn.control_names), "u_low": list(dyn.u_low), "u_high": list(dyn.u_high)}
    data = import_arrays(states, reference, meta, job.out, rob)
    return DatasetReport(data, str(job.out), None, notes)


# ----------------------------------------------------------------------------- training


@dataclass(frozen=True)
class TrainJob:
    """Imitation on a dataset's reference controls, then ``dagger_rounds`` rounds of DAgger (the RNN
    runs from ``dagger_pool`` new draws and the expert labels the ``dagger_size`` where it did worst,
    on ``workers`` processes); of these
    stages, the one whose RNN+CBF succeeds most often on ``validation_draws`` held-out draws is kept.
    ``model`` defaults to ``model.pt`` beside the dataset's directory."""

    dataset: str
    model: str | None = None
    network: TrainConfig = TrainConfig()
    consistent: bool = True
    dagger_rounds: int = DAGGER_ROUNDS
    dagger_size: int = DAGGER_SIZE
    workers: int = 1
    force: bool = False
    #: held-out draws each stage runs in closed loop; the best stage is kept (0: the last)
    validation_draws: int = VALIDATION_DRAWS
    dagger_pool: int = DAGGER_POOL
    #: counterexample-guided rounds after DAgger: falsify the policy (``falsify_optimizer``,
    #: ``falsify_budget`` simulations), have the expert label the ``falsify_size`` least robust
    #: runs found, train on
    falsify_rounds: int = 0
    falsify_budget: int = 1000
    falsify_size: int = 100
    falsify_optimizer: str = "boundary"

    def model_path(self) -> Path:
        return Path(self.model) if self.model else Path(self.dataset).resolve().parent / "model.pt"


@dataclass(frozen=True)
class TrainReport:
    model: str
    fit: dict[str, Any]
    network: TrainConfig
    dataset_size: int
    dagger_rounds: int

    def text(self) -> str:
        lines = [f"  {st['stage']}: {st['trajectories']} trajectories, {st['seconds']:.1f} s, validation MSE "
                 f"{st['validation_loss']:.3g}" + (f", RNN success on {st.get('new_draws', 'the')} new draws "
                                                   f"{st['rnn_success_on_new_draws']:.1%}, {st['labelled']} labelled"
                                                   if "rnn_success_on_new_draws" in st else "")
                 + (f", falsifier before it: {_searched(st['falsifier'])}, {st['labelled']} labelled"
                    if "falsifier" in st else "")
                 + (f", closed-loop validation {st['validation_success']:.1%}" if "validation_success" in st else "")
                 for st in self.fit["stages"]]
        if "falsifier_after" in self.fit:
            lines.append(f"  falsifier on the kept policy: {_searched(self.fit['falsifier_after'])}")
        return "\n".join([*lines, f"kept {self.fit['kept_stage']}; wrote {self.model}: "
                                  f"{self.fit['train_seconds']:.1f} s in all"])

    @property
    def kept(self) -> dict[str, Any]:
        """The stage whose policy was kept (its losses, validation success, seconds)."""
        return next(st for st in self.fit["stages"] if st["stage"] == self.fit["kept_stage"])

    def to_json(self) -> dict[str, Any]:
        fit = self.fit
        return {"model": self.model, "train_seconds": fit["train_seconds"], "epochs": self.network.epochs,
                "dataset_size": self.dataset_size, "consistent_size": fit["consistent_size"],
                "final_size": fit["final_size"], "dagger_rounds": self.dagger_rounds, "stages": fit["stages"],
                "kept_stage": fit["kept_stage"],
                "validation_loss": self.kept["validation_loss"],
                **({"falsifier_after": fit["falsifier_after"]} if "falsifier_after" in fit else {})}


def _searched(search: dict[str, Any]) -> str:
    """A counterexample round's falsification in a few words."""
    return (f"min robustness {search['min_robustness']:+.4g} in {search['simulations']} simulations, "
            f"{search['violations']} violations")


#: The falsifier's seeds in counterexample-guided training: round r searches with this + r.
FALSIFY_SEED = 7_000


def _dataset_config(meta: dict[str, Any]) -> SynthConfig:
    """The synthesis config a dataset was made with (imported datasets: the scenario's method)."""
    from .methods import METHODS

    return SynthConfig.from_json(meta, method=meta["method"] if meta.get("method") in METHODS else None)


def train_model(job: TrainJob, *, progress: Progress | None = None) -> TrainReport:
    """Train the LSTM policy; the model (and a checkpoint after every stage) is written atomically."""
    from .learning.dataset import TRAINING_META, load_dataset, require_meta
    from .learning.pipeline import fit_policy
    from .learning.rnn import save_policy

    _one_thread()
    model_path = job.model_path()
    if model_path.is_dir():
        raise input_error("is a directory; the model is a file (choose another --out)", str(model_path))
    if model_path.exists() and not job.force:
        raise input_error("exists; pass --force to overwrite it", str(model_path))
    data = load_dataset(job.dataset)
    require_meta(data, TRAINING_META, job.dataset)
    if data.size < 2:
        raise input_error(f"{data.size} trajectory; training needs at least 2", job.dataset)
    cfg = job.network
    config = _dataset_config(data.meta)
    synth = config.build()
    info = {**config.to_json(), "state_names": data.meta["state_names"], "control_names": data.meta["control_names"],
            "dataset": str(Path(job.dataset).resolve()), "dataset_size": data.size, "train": dataclasses.asdict(cfg)}
    info.pop("method")
    output_directory(model_path.parent)  # before the training, not at its first checkpoint
    per_round = max(1, cfg.epochs // DAGGER_EPOCH_DIVISOR)  # DAgger rounds continue from the current weights
    total = cfg.epochs + (job.dagger_rounds + job.falsify_rounds) * per_round
    where = {"offset": 0, "label": "imitation"}

    def on_stage(kind: str, r: int) -> None:
        where["offset"] = 0 if r == 0 else cfg.epochs + (r - 1) * per_round
        where["label"] = {"dagger": "DAgger: labelling", "falsify": "falsifying, labelling"}.get(kind, "imitation")
        if progress is not None:
            progress(where["label"], where["offset"], total)

    def on_epoch(e: int, train_loss: float, validation_loss: float) -> None:
        if progress is not None:
            progress("training", where["offset"] + e, total)

    policy, fit = fit_policy(data, synth, cfg, consistent=job.consistent, dagger_rounds=job.dagger_rounds,
                             dagger_size=job.dagger_size, dagger_pool=job.dagger_pool, dagger_epochs=per_round,
                             validation_draws=job.validation_draws if job.dagger_rounds or job.falsify_rounds else 0,
                             workers=job.workers, worker_config=config, on_stage=on_stage, on_epoch=on_epoch,
                             counterexamples=_counterexamples(job, synth), counterexample_rounds=job.falsify_rounds,
                             checkpoint=lambda pol, stages: save_policy(
                                 pol, model_path.with_suffix(".checkpoint.pt"), {**info, "stages": list(stages)}))
    info.update({"fit": fit, "train_seconds": fit["train_seconds"]})
    save_policy(policy, model_path, info)
    return TrainReport(str(model_path), fit, cfg, data.size, job.dagger_rounds)


def _counterexamples(job: TrainJob, synth):
    """``fit_policy``'s counterexamples: falsify a policy under the RNN+CBF filter; its
    ``falsify_size`` least robust runs (violations first), their draws, and the search's figures."""
    from .falsification.loops import RnnLoop
    from .falsification.search import run_falsifier
    from .falsification.space import SearchSpace

    space = SearchSpace(synth)

    def search(policy, r: int):
        found = run_falsifier(RnnLoop(synth, policy), space, job.falsify_optimizer, budget=job.falsify_budget,
                              seed=FALSIFY_SEED + r, batch=DEFAULT_BATCH, keep=job.falsify_size)
        runs = [f.result for f in found.worst]
        draws = space.draws(np.stack([f.point for f in found.worst]), FALSIFY_SEED + r, 0)
        whole = found.to_json()
        figures = {k: whole[k] for k in ("optimizer", "simulations", "seconds", "violations", "first_violation",
                                         "min_robustness")}
        return runs, draws, figures

    return search


# ----------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalJob:
    """``tests`` random tests (seed ``seed``, one the dataset did not use) of a model under the
    RNN+CBF controller (the paper's), with ``guard`` the monitor-guarded controller (RNN+CBF that
    hands steps to the planner when its look-ahead fails) and with ``direct`` the direct solution;
    ``out`` defaults to the model's folder and gets ``rnn_episodes.mcap``, ``guarded_episodes.mcap``
    (with the guard's decisions on ``/stlc/guard``) and ``report.json``."""

    model: str
    out: str | None = None
    tests: int = 1000
    seed: int = 1
    direct: bool = True
    force: bool = False
    guard: bool = True

    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path(self.model).resolve().parent


@dataclass(frozen=True)
class EvalReport:
    """The evaluation's figures (``to_json``), the RNN's test episodes and the paths written."""

    figures: dict[str, Any]
    rnn_results: list = field(repr=False)
    recording: str | None
    report: str
    guarded_results: list = field(default_factory=list, repr=False)

    @property
    def success(self) -> bool:
        """Every test safe and satisfying under the controller delivered: the guarded one when it
        was evaluated, else the plain RNN+CBF."""
        key = "guarded_success_rate" if "guarded_success_rate" in self.figures else "rnn_success_rate"
        return self.figures[key] == 1.0

    def to_json(self) -> dict[str, Any]:
        return dict(self.figures)


def evaluate_model(job: EvalJob, *, recorder: RecorderFactory | None = None,
                   progress: Progress | None = None) -> EvalReport:
    """Test a trained model; record its test episodes (with ``recorder``) and write the report."""
    from .learning.dataset import load_dataset
    from .learning.pipeline import evaluate
    from .learning.rnn import load_policy, require_info

    _one_thread()
    policy, info = load_policy(job.model)
    require_info(info, job.model)
    synth = SynthConfig.from_json(info, method=None).build()  # input errors before any output exists
    out = job.out_dir()
    names = ["rnn_episodes.mcap", "report.json"] + (["guarded_episodes.mcap"] if job.guard else [])
    mcap_path, report_path, *guarded_path = output_files(out, names, job.force)
    if tuple(info["state_names"]) != synth.dynamics.state_names:
        raise input_error(f"the model's states {info['state_names']} are not the dynamics' "
                          f"{list(synth.dynamics.state_names)}", job.model)
    try:
        dataset = load_dataset(info["dataset"])
    except (StlError, KeyError):  # the dataset may have moved: its figures are then left out
        dataset = None
    total = job.tests * (1 + job.direct + job.guard)
    counts = {"rnn": 0.0, "guarded": 0.0, "direct": 0.0}

    def on_progress(kind: str, n: int) -> None:
        counts[kind] = counts[kind] + n / synth.K if kind == "direct" else n
        if progress is not None:
            progress("evaluation", sum(counts.values()), total)

    figures, rnn, guarded, _ = evaluate(policy, synth, tests=job.tests, seed=job.seed, direct=job.direct,
                                        guard=job.guard, dataset=dataset, on_progress=on_progress)
    if recorder is not None:
        for path, results in ((mcap_path, rnn), *((p, guarded) for p in guarded_path)):
            with recorder(path, state=synth.dynamics.state_names, control=synth.dynamics.control_names,
                          spec_text=info["spec_text"], spec_name=info["spec_name"],
                          scenario=synth.scenario.as_json(), force=job.force) as rec:
                for r in results:
                    synth.record(rec, r)
    figures.update({"model": str(job.model), "recording": str(mcap_path) if recorder is not None else None,
                    "guarded_recording": str(guarded_path[0]) if recorder is not None and guarded_path else None,
                    "report": str(report_path), "spec": info["spec_name"], "dynamics": info["dynamics"]})
    write_json(report_path, figures)
    return EvalReport(figures, rnn, figures["recording"], str(report_path), guarded)


# ----------------------------------------------------------------------------- the whole pipeline


@dataclass(frozen=True)
class PipelineJob:
    """dataset -> training -> evaluation in one directory (default ``runs/<spec file stem>-rnn``):
    ``dataset/``, ``model.pt``, ``rnn_episodes.mcap``, ``report.json``."""

    synth: SynthConfig
    out: str | None = None
    trajectories: int = 500
    epochs: int = 300
    dagger_rounds: int = DAGGER_ROUNDS
    tests: int = 1000
    workers: int = 1
    seed: int = 0
    force: bool = False

    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path("runs") / f"{Path(self.synth.spec_file).stem}-rnn"


@dataclass(frozen=True)
class PipelineReport:
    dataset: DatasetReport
    training: TrainReport
    evaluation: EvalReport

    @property
    def success(self) -> bool:
        return self.evaluation.success

    def to_json(self) -> dict[str, Any]:
        ds, tr = self.dataset.to_json(), self.training.to_json()
        return {**{k if k.startswith("dataset") else f"dataset_{k}": v for k, v in ds.items()},
                **{k if k.startswith("train") else f"train_{k}": v for k, v in tr.items()},
                **self.evaluation.to_json()}


def run_pipeline(job: PipelineJob, *, recorder: RecorderFactory | None = None, progress: Progress | None = None,
                 log: Callable[[str], None] | None = None) -> PipelineReport:
    """The paper's pipeline with this project's defaults (DAgger rounds, consistent subset);
    ``log`` receives one line as each stage starts and ends."""
    say = log or (lambda line: None)
    out = job.out_dir()
    job.synth.build()  # input errors before any output exists
    output_files(out, ["report.json", "model.pt", "rnn_episodes.mcap", "guarded_episodes.mcap"], job.force)
    say(f"[1/3] dataset: {job.trajectories} satisfying trajectories -> {out / 'dataset'}")
    ds = make_dataset(DatasetJob(job.synth, str(out / "dataset"), job.trajectories, job.seed, 50, job.workers),
                      progress=progress)
    say(f"      {ds.dataset.size} from {ds.dataset.episodes_run} episodes in {ds.seconds:.1f} s")
    model = out / "model.pt"
    say(f"[2/3] training: {job.epochs} epochs, {job.dagger_rounds} DAgger rounds -> {model}")
    tr = train_model(TrainJob(str(out / "dataset"), str(model), TrainConfig(epochs=job.epochs, seed=job.seed),
                              dagger_rounds=job.dagger_rounds, workers=job.workers, force=True), progress=progress)
    kept = tr.kept
    say(f"      {tr.fit['train_seconds']:.1f} s; kept {tr.fit['kept_stage']}"
        + (f" (closed-loop validation {kept['validation_success']:.1%})" if "validation_success" in kept else ""))
    say(f"[3/3] evaluation: {job.tests} random tests (seed {job.seed + 1}) -> {out}")
    ev = evaluate_model(EvalJob(str(model), str(out), job.tests, job.seed + 1, True, True), recorder=recorder,
                        progress=progress)
    report = PipelineReport(ds, tr, ev)
    write_json(out / "report.json", report.to_json())
    return report


# ----------------------------------------------------------------------------- falsification


@dataclass(frozen=True)
class FalsifyJob:
    """Search the scenario's uncertainty for where ``controller`` breaks the spec.

    ``controller``: a method's name (``direct``, ``mpc``, ...), a trained model (``model.pt``;
    ``guard``: the monitor-guarded controller), or a Python policy ``module:function`` (or
    ``path/to/file.py:function``; ``falsification.loops.Policy``). ``synth`` says the spec and the
    scenario (the closed loop's draws, CBF and dynamics); None with a model: the model's own.
    ``optimizer``: ``boundary`` (bisection towards decision boundaries), ``gradient`` (through the
    differentiable RNN+CBF loop), ``cma`` or ``uniform``; ``budget`` simulations, at most
    ``seconds``; ``batch`` points per step (None: the optimizer's default); ``knots``: the
    disturbance's values per disturbed state (None: one per step). ``out`` (default
    ``runs/<spec>-falsify``) gets ``falsified.mcap`` (the ``keep`` least robust runs) and
    ``falsify.json``."""

    controller: str
    synth: SynthConfig | None = None
    guard: bool = False
    optimizer: str = "boundary"
    budget: int = 1000
    seconds: float | None = None
    seed: int = 0
    batch: int | None = None
    keep: int = 5
    semantics: str = "standard"
    knots: int | None = None
    stop_at_violation: bool = False
    out: str | None = None
    force: bool = False
    device: str | None = None  #: torch device of the closed loops (default: the config's, else cpu)

    def out_dir(self, spec_file: str) -> Path:
        return Path(self.out) if self.out else Path("runs") / f"{Path(spec_file).stem}-falsify"


#: Closed loops per step where ``FalsifyJob.batch`` is None (the boundary search starts with four
#: and grows to this; CMA-ES asks its population, at most this).
DEFAULT_BATCH = 64


@dataclass(frozen=True)
class FalsifyReport:
    """What the falsifier found (``falsification``: a ``search.Falsification``), where it is decided,
    and the files written."""

    falsification: Any
    controller: str
    spec: str
    scenario: str | None
    explanation: dict[str, Any] | None
    recording: str | None
    report: str

    @property
    def falsified(self) -> bool:
        return self.falsification.falsified

    def to_json(self) -> dict[str, Any]:
        return {"spec": self.spec, "scenario": self.scenario, **self.falsification.to_json(),
                "controller": self.controller, "explanation": self.explanation, "recording": self.recording,
                "report": self.report}


def closed_loop(job: FalsifyJob):
    """The config, the synthesizer and the closed loop a job attacks (input errors name the controller)."""
    from .falsification.loops import CallableLoop, PlannerLoop, RnnLoop, load_callable
    from .learning.rnn import load_policy, require_info
    from .methods import METHODS

    c = job.controller
    if c.endswith(".pt"):
        if not Path(c).is_file():
            raise input_error("no such model file", c)
        policy, info = load_policy(c)
        require_info(info, c)
        config = job.synth or SynthConfig.from_json(info, method=None)
        config = dataclasses.replace(config, device=job.device or config.device)
        synth = config.build()
        if tuple(info["state_names"]) != synth.dynamics.state_names:
            raise input_error(f"the model's states {info['state_names']} are not the dynamics' "
                              f"{list(synth.dynamics.state_names)}", c)
        return config, synth, RnnLoop(synth, policy, guard=job.guard)
    if job.guard:
        raise input_error("--guard applies to a trained model (MODEL.pt)", c)
    if job.synth is None:
        raise input_error("needs a spec and a scenario (only a model carries its own)", c)
    if c in METHODS:
        config = dataclasses.replace(job.synth, method=c, device=job.device or job.synth.device)
        synth = config.build()
        return config, synth, PlannerLoop(synth)
    if ":" in c:
        config = dataclasses.replace(job.synth, device=job.device or job.synth.device)
        synth = config.build()
        return config, synth, CallableLoop(synth, load_callable(c), c)
    raise input_error(f"expected a method ({', '.join(METHODS)}), a model (MODEL.pt) or a Python policy "
                      "(module:function)", c)


def explain_run(synth, result) -> dict[str, Any] | None:
    """Where a run's verdict is decided: the barrier and step where it left the safe set, or the
    predicate and step whose value its standard robustness is (``compile.explain``)."""
    import torch

    from ..compile.explain import explain

    if not result.safe:
        step, which = np.unravel_index(int(np.argmin(result.barriers)), result.barriers.shape)
        return {"kind": "unsafe", "barrier": result.barrier_names[which], "step": int(step),
                "value": float(result.barriers[step, which]), "state": result.states[step].tolist(),
                "line": f"step {int(step)}: {result.barrier_names[which]} = {float(result.barriers[step, which]):.6g} "
                        "(left the safe set)"}
    states = torch.as_tensor(result.states[None])
    trace = (synth.to_spec(states, torch.as_tensor(result.applied[None])) if synth.reads_controls
             else synth.to_spec(states))
    e = explain(synth.final["standard"], trace, 0)
    if e is None:
        return None
    values = ", ".join(f"{n} = {v:.6g}" for n, v in e.signals)
    inside = f", inside {' > '.join(e.inside)}" if e.inside else ""
    at = f" [line {e.line}]" if e.line is not None else ""
    return {"kind": "robustness", **e.to_json(),
            "line": f"step {e.step}: {e.counted}{at} by {e.value:.6g}" + (f" ({values})" if values else "") + inside}


def falsify(job: FalsifyJob, *, recorder: RecorderFactory | None = None,
            progress: Progress | None = None) -> FalsifyReport:
    """Run the falsifier; record its least robust runs (with ``recorder``) and write ``falsify.json``."""
    from .episodes.runner import REPORTED_SEMANTICS
    from .falsification.optimizers import OPTIMIZERS
    from .falsification.search import run_falsifier
    from .falsification.space import SearchSpace

    _one_thread()
    if job.optimizer not in OPTIMIZERS:
        raise input_error(f"unknown optimizer; expected one of {', '.join(OPTIMIZERS)}", job.optimizer)
    if job.semantics not in REPORTED_SEMANTICS:
        raise input_error(f"expected one of {', '.join(REPORTED_SEMANTICS)}", job.semantics)
    for name, value, low in (("budget", job.budget, 1), ("keep", job.keep, 1), ("batch", job.batch or 1, 1)):
        if value < low:
            raise input_error(f"must be at least {low}, got {value}", f"--{name}")
    config, synth, loop = closed_loop(job)
    if job.optimizer == "gradient" and not loop.differentiable:
        raise input_error(f"the gradient optimizer follows derivatives through the closed loop; {loop.name} has "
                          "no derivatives here (a plain RNN+CBF model has): use boundary, cma or uniform", "--optimizer")
    try:
        space = SearchSpace(synth, job.knots)
    except ValueError as exc:
        raise input_error(str(exc), "--knots") from None
    out = job.out_dir(config.spec_file)
    mcap_path, report_path = output_files(out, ["falsified.mcap", "falsify.json"], job.force)

    def on_batch(done: int, best: float, first: int | None) -> None:
        if progress is not None:
            progress(f"{job.optimizer}: min robustness {best:+.4g}" + (f", violated at {first}" if first else ""),
                     done, job.budget)

    result = run_falsifier(loop, space, job.optimizer, budget=job.budget, seconds=job.seconds, seed=job.seed,
                           batch=job.batch or DEFAULT_BATCH, keep=job.keep, semantics=job.semantics,
                           stop_at_violation=job.stop_at_violation, on_batch=on_batch)
    if recorder is not None:
        with recorder(mcap_path, state=synth.dynamics.state_names, control=synth.dynamics.control_names,
                      spec_text=config.spec_text, spec_name=synth.spec.name, scenario=synth.scenario.as_json(),
                      force=job.force) as rec:
            for found in result.worst:
                synth.record(rec, found.result)
    report = FalsifyReport(result, loop.name if not job.controller.endswith(".pt") else
                           f"{Path(job.controller).name} ({loop.name})", synth.spec.name, synth.scenario.path or None,
                           explain_run(synth, result.best.result), str(mcap_path) if recorder is not None else None,
                           str(report_path))
    write_json(report_path, report.to_json())
    return report
