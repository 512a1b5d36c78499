"""Deeply nested specifications: the recursive passes get a bigger stack when they need one.

Parsing, checking, formatting and compiling walk the formula recursively, which is the clearest
way to write them, and Python's default stack ends near a few hundred levels of nesting. Machine-
written specs nest far deeper. ``deep`` runs a pass as usual and, only when it runs out of stack
(``RecursionError``), runs it again on a thread with a large stack and a high recursion limit; the
passes it wraps are pure, so the retry changes nothing but the depth they can reach. Shallow
inputs pay nothing. Past ``MAX_NESTING`` levels (about what that stack holds) the error is a
clear ``StlInputError`` instead of a crash.
"""

from __future__ import annotations

import functools
import inspect
import os
import sys
import threading
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

from .errors import input_error

__all__ = ["deep", "MAX_NESTING", "GENERATED", "run_generated", "generated_used"]

F = TypeVar("F", bound=Callable[..., Any])

#: Nesting levels (operators inside operators) that every pass handles; documented in docs/language.md.
MAX_NESTING = 100_000
_STACK_BYTES = 2 << 30  # virtual memory: only the pages a deep pass touches are used
_RECURSION_LIMIT = 1_000_000  # frames; the stack holds them with room for C frames (json, hashing)
#: The stacks tried in turn: a process under an address-space limit may not map 2 GiB for one
#: (the recursion limit shrinks with the stack, so that the depth it allows still fits).
_STACK_CHOICES = (_STACK_BYTES, _STACK_BYTES // 4, _STACK_BYTES // 16, _STACK_BYTES // 64)
_LOCK = threading.Lock()
_DEEP = threading.local()


def _depth() -> int:
    """The calling thread's number of Python frames."""
    frame, depth = sys._getframe(1), 0
    while frame is not None:
        frame, depth = frame.f_back, depth + 1
    return depth


def _run_on_big_stack(fn: Callable[..., Any], args: tuple, kwargs: dict) -> Any:
    outcome: dict[str, Any] = {}

    def target() -> None:
        _DEEP.active = True
        try:
            outcome["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - handed back to the caller's thread
            outcome["error"] = exc

    with _LOCK:  # the stack size and the recursion limit are process-wide settings
        old_size, old_limit = threading.stack_size(), sys.getrecursionlimit()
        try:
            for size in _STACK_CHOICES:  # a smaller stack where the address space is limited (ulimit -v)
                threading.stack_size(size)
                sys.setrecursionlimit(int(_RECURSION_LIMIT * size / _STACK_BYTES))
                worker = threading.Thread(target=target, name="stlc-deep")
                try:
                    worker.start()
                except RuntimeError:  # "can't start new thread": no room for a stack this big
                    continue
                worker.join()
                break
            else:
                raise _NoBigStack()
        finally:
            threading.stack_size(old_size)
            # the caller may itself be deep (near the old limit): never set a limit below its depth
            sys.setrecursionlimit(max(old_limit, _depth() + 50))
    if "error" in outcome:
        if isinstance(outcome["error"], RecursionError) and size < _STACK_BYTES:
            raise _NoBigStack() from None  # deeper than the smaller stack this process could have
        raise outcome["error"]
    return outcome["value"]


class _NoBigStack(RecursionError):
    """The pass needs a bigger stack than this process can map (an address-space limit)."""


def _source(fn: Callable[..., Any], args: tuple, kwargs: dict) -> str:
    try:
        bound = inspect.signature(fn).bind_partial(*args, **kwargs)
    except TypeError:
        return "stlc"
    name = bound.arguments.get("filename")
    return name if isinstance(name, str) else "stlc"


def deep(fn: F) -> F:
    """``fn`` as usual; on ``RecursionError``, again on a big stack; a clear error past that."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if getattr(_DEEP, "active", False):  # already on the big stack: nothing more to give
            return fn(*args, **kwargs)
        try:
            return fn(*args, **kwargs)
        except RecursionError:
            pass
        try:
            return _run_on_big_stack(fn, args, kwargs)
        except _NoBigStack:
            raise input_error("the specification nests deeper than this process's stack holds, and no bigger stack "
                              "could be mapped (is the address space limited, as by ulimit -v?); split it with "
                              "definitions, or allow more memory", _source(fn, args, kwargs)) from None
        except RecursionError:
            if os.environ.get("STLC_DEBUG"):
                traceback.print_exc(limit=12)
            raise input_error(f"the specification nests deeper than stlc handles (about {MAX_NESTING:,} levels "
                              "of operators inside operators); split it with definitions",
                              _source(fn, args, kwargs)) from None

    return wrapper  # type: ignore[return-value]


# ----------------------------------------------------------------------------- generated code

#: Every kind of Python source that stlc generates and runs, by the file name its code objects
#: carry. Generated code is where nesting breaks silently (Python's parser refuses 200 nested
#: parentheses, numba compiles a statement per operation), so each kind must be registered here
#: to run at all (``run_generated``), and tests/test_nesting_contract.py runs its table of
#: hostile shapes until every registered kind has been generated: a new kernel that is not
#: registered cannot run, and one that is registered is held to the documented limits.
GENERATED: dict[str, str] = {
    "<stlc fused kernel>": "compile/fused.py: the numpy kernel of the offline robustness (CPU float64 traces)",
    "<stlc expression gradient>": "compile/expression.py: an expression's value and gradient (CBF barriers)",
    "<stlc stream monitor>": "monitor/fast.py: the float stream monitor of the standard semantics",
    "<stlc stream predicate>": "monitor/stream.py: the predicates of the batched and AGM stream monitors",
    "<stlc prefix monitor>": "monitor/prefix_float.py: the float prefix monitor's step",
    "<stlc prefix predicates>": "monitor/prefix_float.py: the float prefix monitor's predicates",
    "<stlc prefix monitor, translated>": "monitor/prefix_jit.py: the compiled step's source run by Python (STLC_JIT=0)",
    "<stlc prefix monitor, numba>": "monitor/prefix_jit.py: the prefix monitor's step compiled by numba",
    "<stlc cdr reader>": "traces/cdr.py: a ROS 2 message's field reader (from its schema)",
    "<stlc linear step>": "synth/dynamics.py: a linear model's step (from its matrices)",
}
_used: set[str] = set()


def generated_used(label: str) -> None:
    """Note that generated code of kind ``label`` runs (an error where the kind is not registered)."""
    if label not in GENERATED:
        raise RuntimeError(f"generated code {label!r} is not registered in stlc/nesting.py's GENERATED "
                           "(and so not held to the nesting contract)")
    _used.add(label)


def run_generated(source: str, label: str, namespace: dict[str, Any]) -> dict[str, Any]:
    """Compile and run generated ``source`` of the registered kind ``label`` in ``namespace``."""
    generated_used(label)
    exec(compile(source, label, "exec"), namespace)  # noqa: S102 - stlc's own generated code
    return namespace


def kinds_generated() -> frozenset[str]:
    """The registered kinds generated so far in this process (what the contract test covers)."""
    return frozenset(_used)
