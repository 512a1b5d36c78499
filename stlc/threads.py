"""The thread policy: how many torch threads one evaluation uses.

Torch's default (one intra-op thread per core) is right for large work on an idle machine and
wrong elsewhere: small inputs pay for waking the threads, and on a busy machine a thread that the
scheduler parks stalls the others at every barrier (measured with a spinning process on each
core: 5-133 times the idle single-threaded time; ``python benchmarks/robustness.py --small``).
So each evaluation asks
``threads_for(elements)``:

* below ``PARALLEL_MIN_ELEMENTS`` input elements: one thread;
* otherwise the cores this process may run on (its CPU affinity) that are not already running
  other work (runnable threads of other processes, from ``/proc/loadavg`` and this process's own
  threads, sampled at most every ``SAMPLE_SECONDS``), at least one;
* never more than the user's cap: ``threads=`` where the API takes it, else the ``STLC_THREADS``
  environment variable (a positive integer, or ``auto``), which the CLI's ``--threads`` sets so
  that worker processes inherit it.

``limited(n)`` runs a block with torch set to ``n`` threads and restores the previous setting.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import input_error

__all__ = ["ENV", "PARALLEL_MIN_ELEMENTS", "configured_threads", "available_cores", "busy_cores", "threads_for",
           "limited", "thread_budget"]

ENV = "STLC_THREADS"
#: Inputs below this many elements run on one thread: below it a second thread gains at most ~1.25x on
#: these CPUs (the threads table of ``python benchmarks/robustness.py --small``).
PARALLEL_MIN_ELEMENTS = 1 << 17
#: How long a sample of the machine's load is reused.
SAMPLE_SECONDS = 0.25

_sample: tuple[float, int] = (-1.0, 0)


def configured_threads() -> int | None:
    """The cap from ``STLC_THREADS`` (None: unset or ``auto``); a clear error for anything else."""
    text = os.environ.get(ENV, "").strip()
    if text in ("", "auto"):
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise input_error(f"{ENV}={text!r}: expected a positive number of threads or 'auto'")
    return value


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _own_running_threads() -> int:
    count = 0
    for stat in Path("/proc/self/task").glob("*/stat"):
        try:
            text = stat.read_text()
        except OSError:  # the thread ended meanwhile
            continue
        if text[text.rfind(")") + 2 :][:1] == "R":
            count += 1
    return count


def busy_cores() -> int:
    """Cores running other processes' work now (0 where the system does not say)."""
    global _sample
    now = time.monotonic()
    if now - _sample[0] < SAMPLE_SECONDS:
        return _sample[1]
    try:
        running = int(Path("/proc/loadavg").read_text().split()[3].split("/")[0])
        others = max(0, running - _own_running_threads())
        # the count is machine-wide: the share of it that falls on this process's cores
        busy = round(others * available_cores() / max(os.cpu_count() or 1, available_cores()))
    except (OSError, IndexError, ValueError):
        busy = 0
    _sample = (now, busy)
    return busy


def _free_cores() -> int:
    return max(1, available_cores() - busy_cores())


def thread_budget(requested: int | None = None) -> int:
    """The most threads (or worker processes) stlc uses: ``requested``, else ``STLC_THREADS`` (a cap
    the user set stands on a busy machine), else the free cores; never more than the cores available."""
    return min(requested or configured_threads() or _free_cores(), available_cores())


def threads_for(elements: int, requested: int | None = None) -> int:
    """Threads for one evaluation over ``elements`` input elements (see the module docstring)."""
    if elements < PARALLEL_MIN_ELEMENTS:
        return 1
    return min(_free_cores(), requested or configured_threads() or available_cores())


@contextmanager
def limited(threads: int) -> Iterator[None]:
    """Torch runs the block on ``threads`` intra-op threads; the previous number is restored."""
    import torch

    before = torch.get_num_threads()
    if before == threads:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
