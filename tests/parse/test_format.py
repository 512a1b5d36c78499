"""The formatter: canonical text, comments kept, round trip and idempotence on real files."""

from __future__ import annotations

from pathlib import Path

import pytest

from stlc.parse import format_module, format_node, parse_module

SPECS = sorted((Path(__file__).resolve().parents[2] / "specs").glob("*.stl"))


def fmt(text: str) -> str:
    return format_module(parse_module(text))


@pytest.mark.parametrize("path", SPECS, ids=[p.name for p in SPECS])
def test_shipped_specs_are_canonical(path: Path) -> None:
    text = path.read_text()
    assert fmt(text) == text


@pytest.mark.parametrize("path", SPECS, ids=[p.name for p in SPECS])
def test_round_trip_and_idempotence_on_shipped_specs(path: Path) -> None:
    module = parse_module(path.read_text())
    once = format_module(module)
    assert parse_module(once) == module
    assert fmt(once) == once


@pytest.mark.parametrize(
    "source, canonical",
    [
        ("spec a = G[0,5] !x>0 & y<1 | z>=2", "spec a = always[0, 5] not x > 0 and y < 1 or z >= 2"),
        ("spec a = (a>0 and b>0) and c>0", "spec a = (a > 0 and b > 0) and c > 0"),
        ("spec a = ((a > 0))", "spec a = a > 0"),
        ("spec a = a>0 implies b>0 implies c>0", "spec a = a > 0 -> b > 0 -> c > 0"),
        ("spec a = (a>0 -> b>0) -> c>0", "spec a = (a > 0 -> b > 0) -> c > 0"),
        ("spec a = a>0 iff (b>0 or c>0)", "spec a = a > 0 <-> b > 0 or c > 0"),
        ("spec a = F[1:2](a>0) U[0,3] historically b>0", "spec a = eventually[1, 2] a > 0 until[0, 3] historically b > 0"),
        ("spec a = (a>0 U[0,1] b>0) U[0,1] c>0", "spec a = (a > 0 until[0, 1] b > 0) until[0, 1] c > 0"),
        ("spec a = x-(y-z)>1-2-3", "spec a = x - (y - z) > 1 - 2 - 3"),
        ("spec a = (x^2)^3 > (-x)^2 + -x^2", "spec a = (x^2)^3 > (-x)^2 + -x^2"),
        ("spec a = X(a>0) and Y b>0 and next (c > 0)", "spec a = next a > 0 and prev b > 0 and next c > 0"),
        ("spec a = once x>0 since[1,2] y>0", "spec a = once x > 0 since[1, 2] y > 0"),
        ("def f(a,b)=hypot(x-a,y-b)", "def f(a, b) = hypot(x - a, y - b)"),
        ("signal x,y in[0,1e1]", "signal x, y in [0, 1e1]"),
        ("const c = 0.50", "const c = 0.50"),
    ],
)
def test_canonical_text(source: str, canonical: str) -> None:
    assert fmt(source) == canonical + "\n"


def test_comments_are_kept_in_place() -> None:
    source = (
        "# header\n"
        "\n"
        "\n"
        "signal x   # the position\n"
        "# about a\n"
        "spec a = always[0, 5] # inside\n"
        "   x > 0  # trailing\n"
        "# footer\n"
    )
    expected = (
        "# header\n"
        "\n"
        "signal x  # the position\n"
        "# about a\n"
        "# inside\n"
        "spec a = always[0, 5] x > 0  # trailing\n"
        "# footer\n"
    )
    assert fmt(source) == expected
    assert fmt(expected) == expected


def test_long_chains_wrap_one_operand_per_line() -> None:
    names = [f"signal_number_{i}" for i in range(8)]
    source = "spec long = " + " and ".join(f"{n} > 0" for n in names)
    out = fmt(source)
    lines = out.splitlines()
    assert lines[0] == "spec long ="
    assert lines[1] == "    signal_number_0 > 0"
    assert lines[2] == "    and signal_number_1 > 0"
    assert parse_module(out) == parse_module(source)
    assert fmt(out) == out


def test_empty_and_comment_only_files() -> None:
    assert fmt("") == ""
    assert fmt("# only\n\n# comments") == "# only\n\n# comments\n"


def test_format_node_prints_resolved_trees_with_definition_names() -> None:
    from stlc.parse import loads

    doc = loads("signal x\ndef A(a) = x > a\nspec s = always[0, 3] A(2) or not A(1)")
    assert format_node(doc.spec().formula) == "always[0, 3] A(2) or not A(1)"
