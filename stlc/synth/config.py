"""``SynthConfig``: what a synthesis run is about, as texts, so that it travels.

A config holds the spec and scenario *texts* (with the file names they came from, for error
messages), the spec's name, and the dynamics and method asked for (None: the scenario's). It is
what worker processes and Ray actors receive to rebuild the same ``Synthesizer``, what datasets
and models store in their metadata, and what every function of the synthesis API takes.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import input_error
from ..parse.document import Document, load, loads
from .methods import check_methods
from .scenario import Scenario, load_scenario, loads_scenario

if TYPE_CHECKING:
    from .episodes.runner import Synthesizer

__all__ = ["SynthConfig", "default_scenario", "BUILT_IN_DYNAMICS", "DAGGER_ROUNDS", "DAGGER_SIZE", "DAGGER_POOL", "DAGGER_EPOCH_DIVISOR",
           "VALIDATION_DRAWS"]


#: DAgger's defaults: rounds, trajectories the expert labels per round, and each round's epochs as
#: the imitation's divided by this (a round continues from the current weights). Measured on case
#: study 1 (docs/rnn.md): 8 rounds of 300 at 50 epochs reach the RNN success of 5 rounds of 500 at
#: 100 epochs (or better) in three quarters of the training time.
DAGGER_ROUNDS, DAGGER_SIZE, DAGGER_EPOCH_DIVISOR = 8, 300, 6
#: Draws the network runs from in each DAgger round; the expert labels the ``DAGGER_SIZE`` of them
#: where it did worst (its failures, then its least robust runs). Closed-loop runs are cheap and
#: the expert's labels are not: the labels go where the network is weak (docs/rnn.md, measured
#: with ``benchmarks/dagger_stages.py``).
DAGGER_POOL = 1000
#: Draws on which every stage's policy is run in closed loop to pick the one to keep (0: keep the
#: last stage). They are the dataset seed's draws from ``VALIDATION_OFFSET``: no dataset episode,
#: DAgger round or test uses them.
VALIDATION_DRAWS, VALIDATION_OFFSET = 1000, 900_000_000

#: The models every install has (``dynamics.DYNAMICS`` and ``linear``), named here without torch
#: for the command line's help (tests check the two lists agree).
BUILT_IN_DYNAMICS = ("unicycle", "single-integrator", "double-integrator", "double-integrator-euler", "linear")

_KEYS = ("spec_text", "spec_file", "spec_name", "scenario_text", "scenario_path", "dynamics", "method")


def default_scenario(spec_file: str | os.PathLike[str]) -> str | None:
    """``SPEC.toml`` beside ``SPEC.stl``, when it exists."""
    candidate = Path(spec_file).with_suffix(".toml")
    return str(candidate) if candidate.is_file() else None


@dataclass(frozen=True)
class SynthConfig:
    """The spec and scenario of a synthesis run, and the dynamics and method asked for."""

    spec_text: str
    spec_file: str
    spec_name: str
    scenario_text: str | None = None
    scenario_path: str | None = None
    dynamics: str | None = None
    method: str | None = None
    device: str | None = None

    @classmethod
    def from_files(cls, spec_file: str | os.PathLike[str], scenario_file: str | os.PathLike[str] | None = None, *,
                   spec: str | None = None, dynamics: str | None = None, method: str | None = None,
                   device: str | None = None) -> "SynthConfig":
        """Read and check the spec file and the scenario (default: ``SPEC.toml`` beside the spec);
        ``spec`` picks a spec by name (default: the scenario's, or the only one)."""
        doc = load(Path(spec_file))
        scenario_path = os.fspath(scenario_file) if scenario_file is not None else default_scenario(spec_file)
        scenario_text = None
        if scenario_path is not None:
            scenario = check_methods(load_scenario(scenario_path))
            scenario_text = scenario.text
            spec = spec or scenario.spec
        return cls(doc.text, doc.filename, doc.spec(spec).name, scenario_text, scenario_path, dynamics, method,
                   device)

    @classmethod
    def from_json(cls, data: dict[str, Any], **overrides: Any) -> "SynthConfig":
        """A config from a dataset's or model's metadata (``to_json``'s keys), with ``overrides``."""
        return cls(**{**{k: data.get(k) for k in _KEYS}, **overrides})

    def to_json(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in _KEYS}

    def with_time_limit(self, seconds: float) -> "SynthConfig":
        """This config with ``[solver] time_limit = seconds`` (``--time-limit``): the scenario text
        gains the key (or has it replaced), so that workers, datasets and models carry it too."""
        import tomllib

        text = self.scenario_text or f"name = {json.dumps(Path(self.spec_file).stem)}\n"
        data = tomllib.loads(text)
        lines = text.splitlines()
        key = f"time_limit = {float(seconds)!r}  # --time-limit"
        if "solver" not in data:
            lines += ["", "[solver]", key]
        else:
            start = next(i for i, line in enumerate(lines) if line.strip().startswith("[solver]"))
            end = next((i for i in range(start + 1, len(lines)) if lines[i].strip().startswith("[")), len(lines))
            body = [i for i in range(start + 1, end) if lines[i].split("=")[0].strip() == "time_limit"]
            if body:
                lines[body[0]] = key
            else:
                lines.insert(start + 1, key)
        return dataclasses.replace(self, scenario_text="\n".join(lines) + "\n",
                                   scenario_path=self.scenario_path or "<--time-limit>")

    def document(self) -> Document:
        return loads(self.spec_text, self.spec_file)

    def scenario(self) -> Scenario:
        """The scenario, set to this config's spec (an empty one when there is no scenario file)."""
        if self.scenario_text is not None:
            base = check_methods(loads_scenario(self.scenario_text, self.scenario_path or "<scenario>"))
        else:
            base = Scenario(path="<no scenario>", name=Path(self.spec_file).stem)
        return dataclasses.replace(base, spec=self.spec_name)

    def build(self) -> "Synthesizer":
        """The synthesizer this config describes (input errors are ``StlError``s)."""
        from .episodes.runner import Synthesizer

        return Synthesizer(self.document(), self.scenario(), dynamics=self.dynamics, method=self.method,
                           device=_device(self.device))


def _device(device: str | None):
    """A torch device from a user's text, or a clear error."""
    if device is None:
        return None
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError:
        raise input_error(f"{device}: not a torch device (e.g. cpu, cuda, cuda:1)", "--device") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise input_error(f"{device}: CUDA is not available on this machine", "--device")
    return dev
