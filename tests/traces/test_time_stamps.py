"""Time stamps as recorded: wall-clock CSV columns, units, the period of rounded stamps, and
``stlc monitor --rate`` against ``stlc check --rate``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stlc.cli import EXIT_INPUT, EXIT_OK
from stlc.traces import Trace
from tests.support import run

SPEC = ("signal d in [0, 100]\nsignal v in [0, 40]\n"
        "spec b = always[0, 1s] (d < 10 -> eventually[0, 2s] v < 20)\n"
        "spec tail = always (d < 10 -> eventually[0, 2s] v < 20)\n")


def _csv(path: Path, header: str, times, d, v) -> str:
    path.write_text(f"{header},d,v\n" + "".join(f"{t},{a},{b}\n" for t, a, b in zip(times, d, v)))
    return str(path)


def test_the_period_of_rounded_wall_clock_stamps_is_the_decimal_they_round() -> None:
    stamps = np.array([float(f"{1740566240.0 + k * 0.1:.6f}") for k in range(40)])
    trace = Trace("t.csv", ("d",), np.zeros((40, 1)), stamps)
    assert trace.period() == 0.1  # not 0.1000000059: 2 s is 20 periods
    assert Trace("t.csv", ("d",), np.zeros((3, 1)), np.array([0.0, 0.1, 0.2])).period() == 0.1
    with pytest.raises(ValueError, match="not uniformly spaced"):
        Trace("t.csv", ("d",), np.zeros((3, 1)), np.array([0.0, 0.1, 0.25])).period()


def test_wall_clock_stamps_check_as_steps_of_their_period(tmp_path: Path) -> None:
    spec = tmp_path / "s.stl"
    spec.write_text(SPEC)
    times = [f"{1740566240.0 + k * 0.1:.6f}" for k in range(40)]
    trace = _csv(tmp_path / "w.csv", "t", times, [50] * 40, [10] * 40)
    got = json.loads(run("check", str(spec), trace, "--spec", "b", "--json").stdout)
    assert got["horizon"] == 30 and got["robustness"] == 40.0 and got["exact"]


def test_time_units_by_name_and_by_option(tmp_path: Path) -> None:
    spec = tmp_path / "s.stl"
    spec.write_text(SPEC)
    d, v = [50] * 31 + [5] * 9, [10] * 31 + [25] * 9
    seconds = json.loads(run("check", str(spec), _csv(tmp_path / "s.csv", "t", [k / 10 for k in range(40)], d, v),
                             "--spec", "tail", "--json").stdout)
    named = json.loads(run("check", str(spec), _csv(tmp_path / "m.csv", "t_ms", [100 * k for k in range(40)], d, v),
                           "--spec", "tail", "--json").stdout)
    plain_ms = _csv(tmp_path / "p.csv", "t", [100 * k for k in range(40)], d, v)
    told = json.loads(run("check", str(spec), plain_ms, "--spec", "tail", "--time-unit", "ms", "--json").stdout)
    assert (seconds["lower"], seconds["upper"]) == (named["lower"], named["upper"]) == (told["lower"], told["upper"])
    assert seconds["verdict"] == "inconclusive"
    r = run("check", str(spec), plain_ms, "--spec", "tail")  # milliseconds read as seconds: said so
    assert "its time stamps step by 100 s, more than the longest interval bound" in r.output
    r = run("check", str(spec), str(tmp_path / "m.csv"), "--spec", "tail", "--time-unit", "us")
    assert r.exit_code == EXIT_INPUT and "column 't_ms' names its unit, and --time-unit us says another" in r.output


@pytest.mark.parametrize("name", ["b", "tail"])
def test_monitor_rate_ends_with_check_rates_answer(tmp_path: Path, name: str) -> None:
    spec = tmp_path / "s.stl"
    spec.write_text(SPEC)
    rng = np.random.default_rng(3)
    times = 1740566240.0 + np.cumsum(rng.uniform(0.07, 0.13, 40))
    d = np.where(times - times[0] > 3.0, 5, 50)
    trace = _csv(tmp_path / "j.csv", "t", [f"{t:.6f}" for t in times], d, np.where(d == 5, 25, 10))
    check = json.loads(run("check", str(spec), trace, "--spec", name, "--rate", "10", "--json").stdout)
    r = run("monitor", str(spec), trace, "--spec", name, "--rate", "10", "--json")
    lines = [json.loads(s) for s in r.stdout.splitlines()]
    assert lines[-1]["final"] and lines[-1]["step"] + 1 == check["samples"]
    assert (lines[-1]["lower"], lines[-1]["upper"], lines[-1]["verdict"]) == (check["lower"], check["upper"],
                                                                              check["verdict"])
    assert [v["time"] for v in lines[:3]] == pytest.approx([0.0, 0.1, 0.2])
    assert run("monitor", str(spec), trace, "--rate", "10", "--dt", "0.1").exit_code == EXIT_INPUT
