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


#: Inside ``stlc.synth``: the scenario and models, the registry of methods, the planners and the
#: safety filter, the episode runner, the config that builds one, the worker processes that run
#: configs, learning, and the API on top. A module imports only lower ranks and its own package.
SYNTH_RANK = {"scenario": 0, "dynamics": 0, "methods": 1, "planners": 2, "safety": 2, "episodes.runner": 3,
              "config": 4, "episodes.workers": 5, "episodes": 5, "learning": 6, "falsification": 7, "api": 8,
              "__init__": 9}


def _synth_part(module: str) -> str:
    """``stlc.synth.planners.milp`` -> ``planners``; ``stlc.synth.episodes.runner`` -> itself."""
    rest = module.split(".")[2:]
    if not rest:
        return "__init__"
    if rest[0] == "episodes" and len(rest) > 1 and ".".join(rest[:2]) in SYNTH_RANK:
        return ".".join(rest[:2])
    return rest[0]


SYNTH_SOURCES = sorted((PACKAGE / "synth").rglob("*.py"))


@pytest.mark.parametrize("path", SYNTH_SOURCES, ids=[str(p.relative_to(PACKAGE)) for p in SYNTH_SOURCES])
def test_synthesis_modules_import_down_only(path: Path) -> None:
    me = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    if path.name == "__init__.py" and path.parent.name != "synth":
        return  # a subpackage's docstring
    own = _synth_part(me)
    for module, names, line in _imports(path):
        if not module.startswith("stlc.synth"):
            continue
        targets = [f"{module}.{n}" for n in names] if module.count(".") < 3 and names and all(
            (PACKAGE / Path(*module.split(".")[1:]) / f"{n}.py").exists() for n in names) else [module]
        for target in targets:
            part = _synth_part(target)
            if part == own or (part.split(".")[0] == own.split(".")[0] and own != "__init__"):
                continue  # its own package
            assert SYNTH_RANK[part] < SYNTH_RANK[own], f"{path.relative_to(ROOT)}:{line}: {own} imports {target}"


def test_the_synthesis_ranks_cover_every_module() -> None:
    parts = {_synth_part(".".join(p.relative_to(ROOT).with_suffix("").parts)) for p in SYNTH_SOURCES}
    assert parts <= set(SYNTH_RANK) and {"planners", "safety", "episodes.runner", "learning"} <= parts
