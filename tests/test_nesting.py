"""Deeply nested and exponentially shared specifications (``stlc/nesting.py``, DAG-aware passes):
every stage handles 10,000 levels, and definitions used twice at every level cost their text."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

import stlc
from stlc.monitor import monitor
from stlc.parse.analysis import horizon, signals_used
from stlc.parse.format import format_text
from stlc.parse.tree import document_summary, json_text, node_to_json, tree_lines

N = 10_000
HEADER = "signal x in [-1, 1]\n"
DEEP = {
    "and": "(x > 0.1 and " * N + "x > 0.2" + ")" * N,
    "not": "not " * N + "x > 0.1",
    "neg": "-" * N + "x < 0.1",
    "plus": "x " + "+ x " * N + "> 0",
    "parentheses": "(" * N + "x > 0.1" + ")" * N,
}


@pytest.mark.parametrize("name", list(DEEP))
def test_ten_thousand_levels_parse_check_evaluate_and_monitor(name: str) -> None:
    doc = stlc.loads(HEADER + f"spec s = {DEEP[name]}\n", "deep.stl")
    spec = doc.spec()
    trace = torch.full((3, 1), 0.5, dtype=torch.float64)
    value = float(stlc.compile(spec, "standard")(trace))
    assert value > 0 if name != "neg" else value < 0  # x = 0.5: each of these is decided at once
    stream = monitor(spec, "standard", "stream")
    assert stream.update([0.5]).values[0][1] == pytest.approx(value)
    batched = monitor(spec, "agm", "stream", batch=2)  # the numpy graph: no recursion per sample
    assert batched.update(np.full((2, 1), 0.5)).values[0][1].shape == (2,)
    prefix = monitor(spec, "standard", "prefix")  # the float monitor: a statement per operation
    assert prefix.backend == "float" and prefix.update([0.5]).lower == pytest.approx(value)


def test_ten_thousand_temporal_levels_and_every_view_of_them() -> None:
    text = HEADER + "spec s = " + "always[0, 1] " * N + "x > 0\n"  # canonical already
    doc = stlc.loads(text, "deep.stl")
    assert horizon(doc.spec().formula) == N
    assert format_text(text, "deep.stl") == text
    assert len(tree_lines(doc.spec().formula)) == N + 1
    assert json_text(node_to_json(doc.module)).count('"Always"') == N
    assert document_summary(doc)["specs"][0]["horizon"] == N


def test_definitions_that_double_cost_their_text() -> None:
    lines = [HEADER.strip(), "def d0 = x > 0.5"] + [f"def d{i} = d{i - 1} and d{i - 1}" for i in range(1, 41)]
    params = ["def p0(a) = x > a"] + [f"def p{i}(a) = p{i - 1}(a) and p{i - 1}(a + 0.01)" for i in range(1, 41)]
    t0 = time.perf_counter()
    doc = stlc.loads("\n".join([*lines, *params, "spec s = d40", "spec p = p40(0)"]) + "\n")
    for name in ("s", "p"):
        spec = doc.spec(name)
        assert signals_used(spec.formula) == ("x",) and horizon(spec.formula) == 0
        assert float(stlc.compile(spec)(torch.tensor([[0.9]], dtype=torch.float64))) > 0
    assert len(tree_lines(doc.spec("s").formula)) < 200  # shared bodies shown once
    assert time.perf_counter() - t0 < 60  # a loose bound: the doubling used to take hours (2^40)


def test_beyond_what_the_stack_holds_is_a_clear_error_naming_the_file(monkeypatch) -> None:
    import stlc.nesting

    monkeypatch.setattr(stlc.nesting, "_RECURSION_LIMIT", 3_000)  # the real stack holds ~10^5 levels
    with pytest.raises(stlc.StlError) as info:
        stlc.loads(HEADER + "spec s = " + "not " * N + "x > 0\n", "deep.stl")
    assert info.value.file == "deep.stl" and "nests deeper than stlc handles" in info.value.message
    assert stlc.loads(HEADER + "spec s = not x > 0\n").spec()  # and the limit is back to normal after


def test_a_smaller_stack_where_the_address_space_is_limited_and_a_clear_error_without_any(monkeypatch) -> None:
    """Under an address-space limit (ulimit -v) the 2 GiB stack cannot be mapped: a smaller one
    is tried (with a recursion limit it holds); where no thread starts, the error says why."""
    import sys
    import threading

    import stlc.nesting

    text = HEADER + "spec s = " + "not " * 3_000 + "x > 0\n"
    sizes = []
    start = threading.Thread.start

    def refuse_big(self):
        if self.name != "stlc-deep":
            return start(self)
        sizes.append(sys.getrecursionlimit())  # set with each stack size (threading.stack_size() would reset it)
        if sizes[-1] > stlc.nesting._RECURSION_LIMIT // 4:
            raise RuntimeError("can't start new thread")
        return start(self)

    monkeypatch.setattr(threading.Thread, "start", refuse_big)
    assert stlc.loads(text, "deep.stl").spec()  # on the quarter-size stack
    assert sizes[:2] == [stlc.nesting._RECURSION_LIMIT, stlc.nesting._RECURSION_LIMIT // 4]
    monkeypatch.setattr(threading.Thread, "start", lambda self: (_ for _ in ()).throw(RuntimeError("no thread")))
    with pytest.raises(stlc.StlError) as info:
        stlc.loads(text + "spec t = not x > 0\n", "deep.stl")
    assert "no bigger stack could be mapped" in info.value.message and info.value.file == "deep.stl"
