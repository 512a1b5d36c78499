"""The float prefix monitor's step compiled by numba (``FloatPrefix.compile``).

``FloatPrefix`` generates one Python function per formula that updates the sub-formulas' lower and
upper lists after each sample (``prefix_float.py``). In CPython that costs some 60-100 ns per
statement: 5-20 us a sample for the case studies. Here the same source is rewritten for numba:
every list (entries, window aggregates, fold counters) becomes a slice of one packed float64 array
at a fixed offset, every constant a literal, and the function takes ``(state, k, values)``; the
statements, comparisons and their order are unchanged, so the values are the Python function's
(min and max are exact and no NaN reaches them: a formula whose initial values hold a NaN is not
compiled). Compiling takes a second or two; the source is written once to a cache directory
(``STLC_CACHE_DIR``, else ``$XDG_CACHE_HOME/stlc`` or ``~/.cache/stlc``) so that numba's own cache
serves the next process. Formulas whose step calls back into Python (open lists that grow, long
``until``/``since`` evaluated by definition, unbounded ``until``) are not compiled.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import re
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..compile.anchored_jit import numba_allowed
from ..nesting import generated_used, run_generated

__all__ = ["available", "NotCompiled", "compile_step", "cache_directory"]


class NotCompiled(Exception):
    """The formula's step cannot be compiled (it calls back into Python, or holds NaN)."""


def available() -> bool:
    """numba importable and ``STLC_JIT`` not off (without compiling anything)."""
    return numba_allowed() is not None


def cache_directory() -> Path | None:
    """Where generated monitors are kept for numba's cache, or None where none is writable."""
    base = os.environ.get("STLC_CACHE_DIR")
    try:
        if base:
            root = Path(base)
        else:
            root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "stlc"
        root = root / "prefix-monitors"
        root.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError):  # (no home directory, or none writable)
        return None
    return root if os.access(root, os.W_OK) else None


#: A list reference in the generated source: ``NAME<j>[index]`` (indices hold no brackets).
_REFERENCE = re.compile(r"\b(L|H|AL|AH|CL|CH|FIN)(\d+)\[([^\[\]]*)\]")
#: A constant of the generated source: a window's untouched value.
_CONSTANT = re.compile(r"\b(UL|UH)(\d+)\b")


#: What predicate statements may name to be computed in the compiled step: the sample, the
#: predicate values and temporaries, division (IEEE, as ``float_div``) and ``abs``.
_FUSABLE = re.compile(r"s|p\d+|_[lr]\d+_\d+|_div|_abs|inf")


def fusable(predicate_lines: list[str]) -> bool:
    """Whether the predicate statements are plain arithmetic that numba computes as Python does
    (``+ - * /``, ``abs``; not ``^``, ``sqrt``, ``min``, ...: their float code's domain handling)."""
    for line in predicate_lines:
        text = re.sub(r"(?<![\w.])\d+\.?\d*(e[-+]?\d+)?", "", line)  # numbers, whatever their exponent
        if not all(_FUSABLE.fullmatch(name) for name in re.findall(r"[A-Za-z_]\w*", text)):
            return False
    return True


def translate(source: str, env: dict[str, object], offsets: dict[int, int],
              predicate_lines: list[str] | None = None) -> str:
    """The generated Python ``step(k, values, L0=L0, ...)`` as numba source ``step(F, k, values)``:
    ``NAME[i]`` -> ``F[offset + (i)]`` (slices likewise), fold counters read as ints, constants
    inlined. With ``predicate_lines`` (``fusable``), ``step(F, k, sample)`` computes the
    predicates first and returns ``(nan, nan)``, the state untouched, where one is NaN. Raises
    NotCompiled where the step needs Python objects."""
    lines = source.splitlines()
    if not lines or not lines[0].startswith("def step("):
        raise NotCompiled("not a generated step")
    body = "\n".join(lines[1:])
    for needed in ("_value(", "OU", ".append("):
        if needed in body:
            raise NotCompiled(f"the step calls back into Python ({needed.rstrip('(')})")

    def offset(name: str, j: str) -> int:
        value = env.get(f"{name}{j}")
        if not isinstance(value, list) or id(value) not in offsets:
            raise NotCompiled(f"{name}{j} is not a packed list")
        return offsets[id(value)]

    def reference(match: re.Match) -> str:
        name, j, index = match.groups()
        o = offset(name, j)
        if name == "FIN":
            return f"F[{o}]"
        if ":" in index:
            a, b = (part.strip() for part in index.split(":"))
            return f"F[{o} + ({a}):{o} + ({b})]"
        return f"F[{o} + ({index})]"

    def constant(match: re.Match) -> str:
        value = env[match.group(0)]
        if not isinstance(value, float):
            raise NotCompiled(f"constant {match.group(0)} is {value!r}")
        # NaN: a window without untouched entries, where every comparison with it is false
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else repr(value))

    out = []
    for line in body.splitlines():
        stripped = line.strip()
        fin = re.fullmatch(r"(\w+) = FIN(\d+)\[0\]", stripped)
        if fin:  # a fold counter: an int in the packed floats (exact below 2**53)
            line = line[: len(line) - len(stripped)] + f"{fin.group(1)} = int(F[{offset('FIN', fin.group(2))}])"
        line = _CONSTANT.sub(constant, _REFERENCE.sub(reference, line))
        # min/max of a slice: numpy's (the same value on a slice without NaN)
        line = re.sub(r"\b(min|max)\((F\[[^\[\]]*:[^\[\]]*\])\)", r"np.\1(\2)", line)
        out.append(line)
    if re.search(r"\b[A-Z]+\d+\b", "\n".join(out)):
        raise NotCompiled("a name of the generated step is not packed")
    head, argument = [], "values"
    if predicate_lines is not None:
        argument = "sample"  # the body's own ``s`` is a time
        head = ["    " + re.sub(r"\bs\[", "sample[", line) for line in predicate_lines]
        names = [m.group(1) for line in predicate_lines if (m := re.match(r"(p\d+) = ", line))]
        if names:
            head.append(f"    if not ({' and '.join(f'{n} == {n}' for n in names)}):")
            head.append("        return nan, nan")
        out = [re.sub(r"\bvalues\[(\d+)\]", r"p\1", line) for line in out]
    jit = '@numba.njit(cache=True, nogil=True, error_model="numpy")\n'
    return ("import math\nimport numba\nimport numpy as np\n\ninf = math.inf\nnan = math.nan\n\n\n"
            f"{jit}def _div(a, b):\n    return a / b\n\n\n{jit}def _abs(a):\n    return abs(a)\n\n\n"
            f"{jit}def step(F, k, {argument}):\n" + "\n".join(head + out) + "\n")


def compile_step(numba_source: str, jit: bool = True) -> Callable:
    """The compiled ``step`` of ``numba_source``: from a module in the cache directory (numba's cache
    next to it), or compiled in memory where there is none. ``jit=False``: the translated source
    run by Python on the packed array (slow; it checks the translation without numba)."""
    if not jit:
        import numpy as np

        env = {"math": math, "np": np, "inf": math.inf, "nan": math.nan}
        source = re.sub(r"^(import .*|@numba\.njit.*)$", "", numba_source, flags=re.M)
        run_generated(source, "<stlc prefix monitor, translated>", env)
        from ..compile.expression import float_div

        env["_div"] = float_div  # Python's / raises at zero; numba's (error_model numpy) is IEEE, as this
        return env["step"]
    digest = hashlib.sha256(numba_source.encode()).hexdigest()[:20]
    name = f"stlc_prefix_{digest}"
    module = sys.modules.get(name)
    if module is not None:
        return module.step
    directory = cache_directory()
    if directory is None:
        env: dict[str, object] = {}
        run_generated(numba_source.replace("cache=True, ", ""), "<stlc prefix monitor, numba>", env)
        return env["step"]
    generated_used("<stlc prefix monitor, numba>")  # imported from the cache directory below
    path = directory / f"{name}.py"
    if not path.exists():  # written once (atomically): its stamp keys numba's cache
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(numba_source)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # numba's cache finds the function's module by name
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module.step
