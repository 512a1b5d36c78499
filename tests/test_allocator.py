"""The allocator thresholds (stlc/allocator.py): in a process that evaluates long traces, freed
arrays are reused instead of being faulted in again on every call; STLC_MALLOC chooses."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import stlc
from stlc import allocator

PROBE = """
import resource, sys
import numpy as np
import stlc
from stlc import allocator
if sys.argv[1] == "compile":
    stlc.compile(stlc.loads("signal x\\nspec s = always[0, 3] x > 0").spec())
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
x = np.ones(1 << 18)
def work():
    ys = [x + float(i) for i in range(8)]  # eight 2 MiB temporaries alive at once, then freed
    del ys
work()
before = faults()
for _ in range(20):
    work()
print(allocator.tuned(), faults() - before)
"""


def _probe(mode: str, **env: str) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True,
                         env={**os.environ, **env}).stdout.split()
    return out[0] == "True", int(out[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_compiling_a_spec_stops_the_page_faults_of_freed_arrays() -> None:
    tuned, faults = _probe("compile")
    assert tuned and faults < 500  # without the thresholds: 512 pages per array, 8 arrays, 20 times
    untouched, system_faults = _probe("compile", STLC_MALLOC="system")
    assert not untouched and system_faults > 20 * 512
    importing, _ = _probe("import")
    assert not importing  # importing stlc changes nothing; compiling the first spec does


def test_a_bad_setting_is_an_input_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(allocator.ENV, "fast")
    monkeypatch.setattr(allocator, "_state", {})
    with pytest.raises(stlc.StlError, match="STLC_MALLOC must be 'tuned' or 'system', got 'fast'"):
        allocator.tune()
