"""The thread policy (stlc/threads.py): the user's cap, one thread for small work, no more threads
than free cores, and the setting restored after each evaluation."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

import stlc
from stlc import threads
from stlc.compile.module import Robustness
from stlc.errors import StlInputError
from tests.support import run


@pytest.mark.parametrize("text, expected", [("", None), ("auto", None), ("3", 3), (" 1 ", 1)])
def test_stlc_threads_is_read_from_the_environment(monkeypatch, text: str, expected) -> None:
    monkeypatch.setenv(threads.ENV, text)
    assert threads.configured_threads() == expected


@pytest.mark.parametrize("text", ["0", "-2", "two", "1.5"])
def test_a_bad_stlc_threads_is_a_clear_error(monkeypatch, text: str) -> None:
    monkeypatch.setenv(threads.ENV, text)
    with pytest.raises(StlInputError, match="STLC_THREADS"):
        threads.configured_threads()


def test_small_work_gets_one_thread_and_large_work_the_free_cores(monkeypatch) -> None:
    monkeypatch.delenv(threads.ENV, raising=False)
    monkeypatch.setattr(threads, "available_cores", lambda: 4)
    monkeypatch.setattr(threads, "busy_cores", lambda: 0)
    big = threads.PARALLEL_MIN_ELEMENTS
    assert threads.threads_for(big - 1) == 1
    assert threads.threads_for(big) == 4
    assert threads.threads_for(big, requested=2) == 2
    monkeypatch.setenv(threads.ENV, "3")
    assert threads.threads_for(big) == 3 and threads.thread_budget() == 3
    monkeypatch.setattr(threads, "busy_cores", lambda: 3)  # another process on three of the four
    assert threads.threads_for(big) == 1 and threads.threads_for(big, requested=4) == 1
    monkeypatch.setattr(threads, "busy_cores", lambda: 9)
    assert threads.threads_for(big) == 1 and threads.thread_budget() == 3  # a cap the user set stands


def test_busy_cores_reads_the_machine() -> None:
    busy = threads.busy_cores()
    assert 0 <= busy


def test_limited_sets_and_restores() -> None:
    before = torch.get_num_threads()
    with threads.limited(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_each_evaluation_runs_under_the_policy(monkeypatch) -> None:
    seen: list[int] = []

    class Spy(Robustness):
        def _evaluate_graph(self, x):
            seen.append(torch.get_num_threads())
            return super()._evaluate_graph(x)

    spec = stlc.loads("signal x\nspec s = always[0, 3] x > 0").spec()
    monkeypatch.setattr(threads, "busy_cores", lambda: 0)
    monkeypatch.setattr(threads, "available_cores", lambda: 2)
    before = torch.get_num_threads()
    small = torch.zeros(1, 10, 1, dtype=torch.float64)
    large = torch.zeros(1, threads.PARALLEL_MIN_ELEMENTS, 1, dtype=torch.float64)
    Spy(spec, stlc.compile(spec).semantics)(small)
    Spy(spec, stlc.compile(spec).semantics, threads=1).signal(large)
    Spy(spec, stlc.compile(spec).semantics, threads=2).signal(large)
    assert seen == [1, 1, 2]
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_bad_threads_argument_is_refused(bad) -> None:
    spec = stlc.loads("signal x\nspec s = x > 0").spec()
    with pytest.raises(ValueError, match="threads must be a positive number"):
        stlc.compile(spec, threads=bad)


def test_cli_threads_option_and_a_bad_environment(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(threads.ENV, "auto")  # restored after the test: the CLI writes the variable
    spec = tmp_path / "s.stl"
    spec.write_text("signal x\nspec s = always[0, 2] x > 0\n")
    trace = tmp_path / "t.csv"
    trace.write_text("x\n" + "\n".join(str(v) for v in np.linspace(1, 2, 5)) + "\n")
    assert run("--threads", "1", "check", str(spec), str(trace)).exit_code == 0
    assert os.environ[threads.ENV] == "1"  # what spawned workers inherit
    os.environ[threads.ENV] = "lots"
    result = run("check", str(spec), str(trace))
    assert result.exit_code == 2 and "STLC_THREADS='lots'" in result.output
