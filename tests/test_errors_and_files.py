"""The shared pieces under every stage: the error family and atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from stlc.errors import (Diagnostic, StlDatasetError, StlDynamicsError, StlError, StlInputError, StlModelError,
                         StlRecordError, StlScenarioError, StlSynthError, StlTraceError, StlTraceFileError,
                         input_error)
from stlc.files import atomic_path, write_atomic


@pytest.mark.parametrize("cls", [StlDatasetError, StlDynamicsError, StlInputError, StlModelError, StlRecordError,
                                 StlScenarioError, StlSynthError, StlTraceError, StlTraceFileError])
def test_every_error_is_an_stl_error(cls: type) -> None:
    assert issubclass(cls, StlError) and not issubclass(cls, ValueError)


def test_a_diagnostic_without_a_position_names_only_its_place() -> None:
    assert input_error("exists; pass --force", "run/model.pt").format() == "run/model.pt: error: exists; pass --force"
    assert Diagnostic("x", "bad", "f.stl", 3, 7).format() == "f.stl:3:7: error: bad"


def test_atomic_writes_replace_keep_the_mode_and_leave_nothing_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "spec.stl"
    target.write_text("old")
    os.chmod(target, 0o640)
    write_atomic(target, "new\r\n")
    assert target.read_bytes() == b"new\r\n" and (target.stat().st_mode & 0o777) == 0o640
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_bytes() == b"new\r\n" and sorted(p.name for p in tmp_path.iterdir()) == ["spec.stl"]


def test_a_new_file_gets_the_mode_open_would_give_it(tmp_path: Path) -> None:
    """Not mkstemp's 0600: summary.json beside episodes.mcap reads like it (issue 37)."""
    old = os.umask(0o027)
    try:
        write_atomic(tmp_path / "a.json", "{}")
        os.umask(0o022)
        write_atomic(tmp_path / "b.json", "{}")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "b.json").stat().st_mode & 0o777 == 0o644
    plain = tmp_path / "plain"
    plain.write_text("x")
    assert (tmp_path / "b.json").stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


def test_file_names_that_are_not_utf8_are_printed_escaped() -> None:
    name = b"\xfe.csv".decode("utf-8", "surrogateescape")
    assert Diagnostic("x", "bad", name, 1, 1).format().startswith("\\xfe.csv:1:1: error: bad")


def test_a_directory_that_refuses_writes_is_an_input_error(tmp_path: Path, monkeypatch) -> None:
    """What a read-only directory does to an unprivileged user (the tests may run as root, whom
    permissions do not stop, so the refusal is the operating system's answer, simulated)."""
    import tempfile

    from tests.support import run

    spec = tmp_path / "s.stl"
    spec.write_text("signal x\nspec s  =  x>0\n")

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    r = run("fmt", "--write", str(spec))
    assert r.exit_code == 2 and f"{spec}: error: cannot write the file: Permission denied" in r.output
    assert spec.read_text() == "signal x\nspec s  =  x>0\n"
