"""Every shipped spec loads; the wheel ships the grammar and works outside the checkout."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from stlc.parse import load
from stlc.parse.parser import grammar_path

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.stl"))


@pytest.mark.parametrize("path", SPECS, ids=[p.name for p in SPECS])
def test_every_shipped_spec_loads_and_needs_exactly_its_horizon(path: Path) -> None:
    import torch

    import stlc
    from stlc.errors import StlTraceError
    from stlc.parse.analysis import horizon
    from stlc.parse.timing import resolve_durations

    doc = load(path)
    assert doc.specs, f"{path.name} declares no spec"
    for name in doc.specs:
        spec = resolve_durations(doc.spec(name), 0.1)  # intervals in seconds: steps of 0.1 s
        h = horizon(spec.formula)
        robustness = stlc.compile(spec, "standard")
        mid = [0.5 * (s.lower + s.upper) if s.bounded else 0.5 for s in doc.signal_info.values()]
        trace = torch.tensor(mid, dtype=torch.float64).expand(h + 1, -1)
        assert robustness(trace).shape == ()  # h + 1 samples are enough ...
        with pytest.raises(StlTraceError, match=f"needs at least {h + 1} samples"):
            robustness(trace[:h])  # ... and h are not


def test_grammar_is_read_from_the_checkout_in_development() -> None:
    assert grammar_path().read_text() == (ROOT / "grammar" / "stl.lark").read_text()


def test_wheel_ships_the_grammar_and_runs_outside_the_checkout(tmp_path: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", "__pycache__", ".hypothesis", "*.egg-info"))
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(src)],
        check=True, capture_output=True,
    )
    (wheel,) = wheels.glob("stlc-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        assert zf.read("stlc/parse/stl.lark").decode() == (ROOT / "grammar" / "stl.lark").read_text()
    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        zf.extractall(target)
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = (
        "import stlc, stlc.parse.parser as p; "
        f"assert p.grammar_path().is_relative_to({str(target)!r}), p.grammar_path(); "
        f"print(stlc.load({str(ROOT / 'specs' / 'cs1.stl')!r}).horizon('phi1'))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "20"
