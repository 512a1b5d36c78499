"""The synthesis API: configs that travel, jobs and their reports, and methods added through the
registry (a new method is one factory and one entry)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from stlc.errors import StlDynamicsError, StlInputError, StlSynthError
from stlc.record import Recorder, read_recording
from stlc.synth import (METHODS, EpisodesJob, Method, Plan, SynthConfig, register_method, run_episodes)
from stlc.synth.scenario import loads_scenario
from tests.support import CS1, CS2


def test_config_reads_the_scenario_beside_the_spec_and_round_trips_through_json() -> None:
    config = SynthConfig.from_files(CS2)
    assert config.scenario_path == str(CS2.with_suffix(".toml")) and config.spec_name == "phi2"
    again = SynthConfig.from_json(json.loads(json.dumps(config.to_json())))
    assert again == config
    synth = again.build()
    assert (synth.method, synth.dynamics.name, synth.K) == ("mpc", "single-integrator", 10)


def test_config_errors_are_input_errors() -> None:
    with pytest.raises(StlInputError, match="not a torch device"):
        dataclasses.replace(SynthConfig.from_files(CS2), device="toaster").build()
    with pytest.raises(StlSynthError, match="unknown method 'simplex'; expected one of direct, mpc"):
        dataclasses.replace(SynthConfig.from_files(CS2), method="simplex").build()


def test_dynamics_errors_point_at_the_scenarios_dynamics_table(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text("name = 's'\n\n[dynamics]\nname = 'linear'\nA = [[1.0]]\nB = [[1.0], [2.0]]\n"
                        "low = [-1]\nhigh = [1]\n")
    with pytest.raises(StlDynamicsError) as info:
        SynthConfig.from_files(CS2, scenario).build()
    assert (info.value.file, info.value.line) == (str(scenario), 4) and "A has shape" in info.value.message


def test_episodes_are_reported_as_written_and_recorded_only_with_a_recorder(tmp_path: Path) -> None:
    config = SynthConfig.from_files(CS2)
    bare = run_episodes(EpisodesJob(config, episodes=2, seed=3, batch=2, out=str(tmp_path / "a")))
    assert bare.recording is None and not (tmp_path / "a" / "episodes.mcap").exists()
    assert json.loads((tmp_path / "a" / "summary.json").read_text()) == bare.to_json()
    seen = []
    recorded = run_episodes(EpisodesJob(config, episodes=2, seed=3, batch=1, out=str(tmp_path / "b")),
                            recorder=Recorder, progress=lambda what, done, total: seen.append((done, total)))
    assert seen[-1] == (2 * recorded.horizon, 2 * recorded.horizon)
    assert [r.robustness for r in recorded.results] == [r.robustness for r in bare.results]  # batch-independent
    assert len(read_recording(recorded.recording).episode_summaries()) == 2
    with pytest.raises(StlInputError, match="pass --force"):
        run_episodes(EpisodesJob(config, episodes=1, out=str(tmp_path / "b")), recorder=Recorder)


class _StraightPlanner:
    """A planner of its own: full speed towards the goal region's centre, no optimisation."""

    def __init__(self, spec, dynamics, scenario, *, dtype, device):
        from stlc.synth.planners.reference import DirectProblem

        self.problem = DirectProblem(spec, dynamics, semantics="standard")
        self.K, self.dynamics = self.problem.K, dynamics

    def to_spec(self, states):
        return self.problem.to_spec(states)

    def plan(self, history, k, warm, draws) -> Plan:
        steps = self.K - k
        lo, hi = self.dynamics.bounds(history)
        u = torch.zeros(history.shape[0], steps, self.dynamics.m, dtype=history.dtype).clamp(lo, hi)
        rho = self.problem.evaluator(history, k, 1)(u)[1]
        return Plan(u, rho, rho > 0, torch.zeros_like(rho, dtype=torch.bool))

    def shift(self, controls, k_next):
        return controls[:, 1:]


def test_a_registered_method_runs_everywhere_a_method_name_is_taken(tmp_path: Path) -> None:
    register_method(Method("stand-still", "plans zero controls", _StraightPlanner))
    try:
        assert loads_scenario("method = 'stand-still'\n", "s.toml").method == "stand-still"
        config = dataclasses.replace(SynthConfig.from_files(CS1), method="stand-still")
        report = run_episodes(EpisodesJob(config, episodes=2, batch=2, out=str(tmp_path / "r")))
        assert report.method == "stand-still" and report.to_json()["method"] == "stand-still"
        for r in report.results:  # standing still never reaches the regions: not satisfied, but safe
            assert not r.satisfied and r.safe and (r.reference == 0).all()
    finally:
        del METHODS["stand-still"]
