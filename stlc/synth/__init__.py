"""Controller synthesis for STL specs (the seed paper): dynamics, reference control, CBF filter,
datasets, the LSTM policy and the RNN+CBF controller.

The public API (``api``): ``SynthConfig`` says what to synthesize for; ``run_episodes``,
``make_dataset``, ``import_dataset``, ``train_model``, ``evaluate_model`` and ``run_pipeline`` each
take one frozen job and return a report with ``to_json()``. Methods (``direct``, ``mpc``, ...) are
registered in ``methods.METHODS``. Names are imported on first use, so the registry and the
config load without torch.

Layout: at the top the API (``api``, ``config``), the scenario files (``scenario``), the models
(``dynamics``) and the registry of methods (``methods``); below it ``planners`` (the reference
problems, the gradient, MILP and margin stages), ``safety`` (the CBF filter), ``episodes`` (the
runner and worker processes) and ``learning`` (datasets, the LSTM, DAgger, the pipeline).
"""

import importlib
from typing import Any

_EXPORTS = {
    **{n: ".api" for n in ("DatasetJob", "DatasetReport", "EpisodesJob", "EpisodesReport", "EvalJob", "EvalReport",
                           "FalsifyJob", "FalsifyReport", "ImportJob", "PipelineJob", "PipelineReport", "Progress", "TrainJob", "TrainReport",
                           "evaluate_model", "falsify", "import_dataset", "make_dataset", "run_episodes", "run_pipeline",
                           "train_model")},
    "SynthConfig": ".config", "default_scenario": ".config",
    **{n: ".methods" for n in ("METHODS", "Method", "Plan", "Planner", "get_method", "method_names",
                               "register_method")},
    "TrainConfig": ".learning.rnn",
    **{n: ".episodes.runner" for n in ("REPORTED_SEMANTICS", "EpisodeResult", "RunSummary", "Synthesizer")},
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    """The API's names, from their modules on first use (``stlc.synth.methods`` needs no torch)."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
