"""The monitor agrees with ``stlc check``: its answer at the end of input is check's answer on the same
rows under the same end policy, and every interval it gave before contains it (``interval``)."""

from __future__ import annotations

import math
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlc.compile import StlWarning
from stlc.errors import StlInputError
from stlc.monitor import monitor
from stlc.monitor.files import CheckJob, check_file
from stlc.parse import loads
from stlc.parse.analysis import unbounded_future
from tests.support.strategies import HEADER, formulas, unbounded_formulas

#: The property's examples per run: a few hundred in the suite; ``STLC_PROPERTY_EXAMPLES=10000`` for the full run.
EXAMPLES = int(os.environ.get("STLC_PROPERTY_EXAMPLES", "200"))


def _check(text: str, trace: np.ndarray, semantics: str, end: str) -> tuple[float, float, str]:
    with tempfile.TemporaryDirectory() as d:
        spec, csv = Path(d) / "s.stl", Path(d) / "t.csv"
        spec.write_text(text)
        csv.write_text("x,y,z\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in trace))
        r = check_file(CheckJob(str(spec), str(csv), semantics=semantics, end=end)).results[0]
    return r.lower, r.upper, r.verdict


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(formulas, unbounded_formulas), st.sampled_from(["standard", "standard", "agm", "smooth"]),
       st.sampled_from(["interval", "interval", "truncate", "strict"]), st.integers(1, 10), st.integers(0, 2**32 - 1))
def test_the_monitors_last_answer_is_checks_and_its_intervals_contain_it(formula: str, semantics: str, end: str,
                                                                        length: int, seed: int) -> None:
    text = HEADER + f"spec s = {formula}\n"
    spec = loads(text).spec()
    if semantics != "standard" and (unbounded_future(spec.formula) or end == "truncate"):
        return  # a prefix monitor bounds unbounded operators under max/min only; truncate is rtamt's (standard)
    trace = np.random.default_rng(seed).uniform(-1, 1, size=(length, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StlWarning)
        mon = monitor(spec, semantics, end=end)
        seen = [mon.update(row.tolist()) for row in trace]
        try:
            final = mon.finish()
        except Exception as error:  # strict on a short trace: check refuses it too
            assert end == "strict"
            try:
                _check(text, trace, semantics, end)
            except Exception as refused:
                assert "needs" in str(refused) or "reads at least" in str(refused), refused
                return
            raise AssertionError(f"the monitor refused what check answered: {error}")
        lower, upper, verdict = _check(text, trace, semantics, end)
    assert _same(final.lower, lower) and _same(final.upper, upper), (formula, semantics, end, final, lower, upper)
    assert final.verdict == verdict
    if end == "interval":
        for v in seen:
            assert v.lower <= final.lower + 1e-12 and final.upper <= v.upper + 1e-12, (formula, v, final)


@settings(max_examples=max(50, EXAMPLES // 2), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(__import__("tests.compile.test_stamps", fromlist=["timed_formulas"]).timed_formulas,
       st.sampled_from(["interval", "interval", "truncate", "strict"]), st.booleans(), st.integers(1, 9),
       st.integers(0, 2**32 - 1), st.sampled_from(["prefix", "prefix", "stream"]))
def test_stlc_monitor_on_a_time_column_ends_with_checks_answer(formula: str, end: str, jitter: bool, length: int,
                                                              seed: int, mode: str) -> None:
    """``stlc monitor`` of a CSV with a t column, even or jittered stamps and intervals in seconds: its
    line at the end of input is check's answer on the file, and under ``interval`` every interval
    it printed before contains it."""
    from stlc.monitor.files import monitor_csv

    text = HEADER + f"spec s = {formula}\n"
    spec = loads(text).spec()
    rng = np.random.default_rng(seed)
    trace = rng.uniform(-1, 1, size=(length, 3))
    steps = rng.integers(60, 140, size=length) if jitter else np.full(length, 100)
    stamps = np.concatenate([[0], np.cumsum(steps[1:])]) / 1000  # seconds
    rows = "t,x,y,z\n" + "".join(f"{t!r},{r[0]!r},{r[1]!r},{r[2]!r}\n" for t, r in zip(stamps.tolist(), trace.tolist()))
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "s.stl").write_text(text)
        (Path(d) / "t.csv").write_text(rows)
        try:
            lines = list(monitor_csv(spec, rows.splitlines(), "t.csv", end=end, mode=mode))
        except StlInputError as error:
            if mode == "stream" and "without" in str(error) and "bound" in str(error):
                return  # stream mode: no unbounded operators
            assert end == "strict", error  # only whole windows: check refuses it too
            with pytest.raises(Exception):
                check_file(CheckJob(str(Path(d) / "s.stl"), str(Path(d) / "t.csv"), end=end))
            return
        except Exception as error:
            assert end == "strict", error  # only whole windows: check refuses it too
            with pytest.raises(Exception):
                check_file(CheckJob(str(Path(d) / "s.stl"), str(Path(d) / "t.csv"), end=end))
            return
        r = check_file(CheckJob(str(Path(d) / "s.stl"), str(Path(d) / "t.csv"), end=end)).results[0]
    final = lines[-1].verdict
    assert lines[-1].final and (final.lower, final.upper, final.verdict) == (r.lower, r.upper, r.verdict), (
        formula, end, final, r)
    if end == "interval":
        for line in lines[:-1]:
            v = line.verdict
            assert v.lower <= final.lower + 1e-12 and final.upper <= v.upper + 1e-12, (formula, v, final)
    if end == "interval":
        for line in lines[:-1]:
            v = line.verdict
            assert v.lower <= final.lower + 1e-12 and final.upper <= v.upper + 1e-12, (formula, v, final)


def test_a_sample_outside_its_declared_range_is_named_once() -> None:
    from stlc.monitor.files import monitor_csv

    spec = loads("signal d in [0, 100]\nsignal v in [0, 40]\nspec s = always[0, 5] (d < 10 -> v < 20)\n").spec()
    notes: list[str] = []
    lines = list(monitor_csv(spec, ["d,v", "50,10", "5,45", "5,46", "-1,10"], "in.csv", warn=notes.append))
    assert lines[-1].final and len(notes) == 2
    assert notes[0].startswith("in.csv:3: signal 'v' is 45, outside its declared range [0, 40]")
    assert notes[1].startswith("in.csv:5: signal 'd' is -1, outside its declared range [0, 100]")
