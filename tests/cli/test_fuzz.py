"""Mutation fuzzing of the commands: hostile specs and CSV traces end in exit 0, 1 or 2, never in
exit 3 (a bug) or a traceback. MCAP corruption is fuzzed in tests/traces/test_mcap.py; the long
run, with its figures, is ``benchmarks/fuzz.py``."""

from __future__ import annotations

import random
from pathlib import Path

from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlc.cli import EXIT_INPUT, EXIT_OK, EXIT_VIOLATED, main
from tests.support import CS1, ROOT, SPECS
from tests.support.mutations import mutate_bytes, mutate_text

SPEC_TEXTS = sorted(p.read_text() for p in SPECS.glob("*.stl"))
CSV = (ROOT / "examples" / "cs1_reference.csv").read_bytes()
SETTINGS = settings(max_examples=120, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _invoke(*args: str) -> int:
    result = CliRunner().invoke(main, list(args))
    assert result.exit_code in (EXIT_OK, EXIT_VIOLATED, EXIT_INPUT), (args, result.output)
    assert "Traceback" not in result.output and "internal error" not in result.output, result.output
    return result.exit_code


@SETTINGS
@given(base=st.sampled_from(SPEC_TEXTS), seed=st.integers(0, 2**32 - 1), rounds=st.integers(1, 6),
       command=st.sampled_from(["parse", "info", "fmt", "check"]))
def test_mutated_specs_get_an_answer_or_a_clear_error(tmp_path: Path, base: str, seed: int, rounds: int,
                                                      command: str) -> None:
    spec = tmp_path / "fuzzed.stl"
    spec.write_text(mutate_text(base, random.Random(seed), rounds), encoding="utf-8", errors="surrogatepass")
    args = [command, str(spec)]
    if command == "check":
        args.append(str(ROOT / "examples" / "cs1_reference.csv"))
    _invoke(*args)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), rounds=st.integers(1, 6), command=st.sampled_from(["check", "monitor"]),
       semantics=st.sampled_from(["standard", "agm"]))
def test_mutated_csv_traces_get_an_answer_or_a_clear_error(tmp_path: Path, seed: int, rounds: int, command: str,
                                                           semantics: str) -> None:
    trace = tmp_path / "fuzzed.csv"
    trace.write_bytes(mutate_bytes(CSV, random.Random(seed), rounds))
    _invoke(command, str(CS1), str(trace), "--semantics", semantics)
