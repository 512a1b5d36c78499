"""What many tests share: the project's paths and a command-line runner."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner, Result

from stlc.cli import main

ROOT = Path(__file__).resolve().parents[2]
SPECS = ROOT / "specs"
DATA = ROOT / "tests" / "data"
CS1, CS2 = SPECS / "cs1.stl", SPECS / "cs2.stl"


def run(*args: str, input: str | None = None) -> Result:
    """``stlc ARGS`` in-process; exceptions that escape stlc's own handling fail the test."""
    return CliRunner().invoke(main, list(args), input=input, catch_exceptions=False)
