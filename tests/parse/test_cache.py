"""The cache of checked documents (``stlc.parse.cache``): a hit is the document parsing gives, an
edit of the text is a miss, a damaged entry is parsed again, errors are never cached, and a check
run again on the same spec starts without lark."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import stlc
from stlc.parse import cache

ROOT = Path(__file__).resolve().parents[2]
TEXT = "signal x, y in [0, 10]\ndef near = x < 2\nspec s = always[0, 3] (near or y > 5)\n"


@pytest.fixture()
def folder(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv(cache.DIR_ENV, str(tmp_path / "cache"))
    monkeypatch.delenv(cache.ENV, raising=False)
    return tmp_path / "cache"


def test_a_hit_is_the_parsed_document(folder: Path) -> None:
    first = stlc.loads(TEXT, "a.stl")
    assert len(list(folder.glob("*.pickle"))) == 1
    again = stlc.loads(TEXT, "a.stl")
    assert again is not first and again.spec().formula == first.spec().formula
    assert again.spec().formula.span == first.spec().formula.span and again.signals == first.signals
    stlc.loads(TEXT, "b.stl")  # another file name: its own spans, its own entry
    stlc.loads(TEXT + "spec t = x > 1\n", "a.stl")  # an edit: a miss
    assert len(list(folder.glob("*.pickle"))) == 3


def test_damaged_entries_are_parsed_and_errors_never_cached(folder: Path) -> None:
    stlc.loads(TEXT, "a.stl")
    (entry,) = folder.glob("*.pickle")
    entry.write_bytes(b"not a pickle")
    assert stlc.loads(TEXT, "a.stl").spec().name == "s"
    for _ in range(2):
        with pytest.raises(stlc.StlError, match="unknown name 'z'"):
            stlc.loads("signal x\nspec s = z > 0\n", "bad.stl")
    assert len(list(folder.glob("*.pickle"))) == 1


def test_the_cache_can_be_turned_off(folder: Path, monkeypatch) -> None:
    monkeypatch.setenv(cache.ENV, "0")
    stlc.loads(TEXT, "a.stl")
    assert not folder.exists()


def test_deep_documents_are_parsed_when_they_do_not_pickle(folder: Path) -> None:
    text = "signal x\nspec s = " + "not " * 20000 + "x > 0\n"
    assert stlc.loads(text, "deep.stl").spec().name == "s"
    assert stlc.loads(text, "deep.stl").spec().name == "s"


def test_a_check_run_again_does_not_import_the_parser(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), cache.DIR_ENV: str(tmp_path / "cache")}
    code = ("import sys\nfrom stlc.cli import main\n"
            f"sys.argv = ['stlc', 'check', {str(ROOT / 'specs' / 'cs1.stl')!r}, "
            f"{str(ROOT / 'examples' / 'cs1_reference.csv')!r}]\n"
            "try:\n    main()\nexcept SystemExit as exit:\n    print('EXIT', exit.code, 'LARK', 'lark' in sys.modules, "
            "file=sys.stderr)\n")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env) for _ in range(2)]
    assert "EXIT 0 LARK True" in runs[0].stderr, runs[0].stderr
    assert "EXIT 0 LARK False" in runs[1].stderr, runs[1].stderr
    assert runs[0].stdout == runs[1].stdout
