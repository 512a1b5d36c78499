"""The package's shape: data flows one way (no module imports a stage above its own) and no module
imports another package's private names."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "stlc"
#: Each stage may import the stages of lower rank (and its own); monitor and synth share a rank,
#: and synth runs the prefix monitor in its episodes, never the other way round.
RANK = {"errors": 0, "files": 0, "nesting": 0, "threads": 0, "allocator": 0, "bindings": 0, "parse": 1, "traces": 1, "compile": 2, "monitor": 3, "synth": 4, "record": 5,
        "cli": 6, "__main__": 7}


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """``(absolute module, names, line)`` for every import of a stlc module in ``path``."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    package = list(parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - (node.level - 1)] if node.level else []
            module = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module or ""
            out.append((module, [a.name for a in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            out.extend((a.name, [], node.lineno) for a in node.names)
    return [(m, names, line) for m, names, line in out if m == "stlc" or m.startswith("stlc.")]


def _stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


SOURCES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(PACKAGE)) for p in SOURCES])
def test_no_module_imports_a_higher_stage(path: Path) -> None:
    own = _stage(".".join(path.relative_to(ROOT).with_suffix("").parts))
    if own in (None, "__init__"):
        return
    for module, names, line in _imports(path):
        stage = _stage(module)
        targets = [stage] if stage else [n for n in names if n in RANK]  # "from .. import record"
        for target in targets:
            assert RANK[target] <= RANK[own], f"{path.name}:{line}: {own} imports {module} ({target})"


@pytest.mark.parametrize("path", [*SOURCES, *sorted((ROOT / "benchmarks").glob("*.py")),
                                  *sorted((ROOT / "examples").glob("*.py"))],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_is_imported_from_another_package(path: Path) -> None:
    here = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    for module, names, line in _imports(path):
        source_package = module if (ROOT / Path(*module.split("."))).is_dir() else module.rpartition(".")[0]
        private = [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not (private and source_package != here), f"{path.name}:{line}: imports {private} from {module}"


def test_the_ranks_cover_every_stage() -> None:
    stages = {p.name if p.is_dir() else p.stem for p in PACKAGE.iterdir()
              if (p.is_dir() and (p / "__init__.py").exists()) or (p.suffix == ".py" and p.stem != "__init__")}
    assert stages == set(RANK)
