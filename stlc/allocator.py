"""The C allocator's thresholds for the arrays stlc's numerical stages allocate.

glibc serves an allocation over its mmap threshold (128 KiB at start) from fresh pages and hands
freed memory at the top of its heap back to the system once over its trim threshold (twice the
mmap threshold). An evaluation of a long trace makes and frees dozens of such arrays (numpy
temporaries, torch tensors), so every call faults its pages in again: measured on these machines
(``python benchmarks/robustness.py --allocator``), case study 1's ``phi1`` on 10^5 samples took
15.6 ms in a fresh process with the system's thresholds and 4.0 ms with the ones below.
``tune()`` (run when the compile stage is imported) raises both once per process with ``mallopt``:
allocations up to ``MMAP_THRESHOLD`` come from the heap and are reused, and up to ``TRIM_THRESHOLD``
of free memory stays with the process. Set ``STLC_MALLOC=system`` to keep the system's settings;
other C libraries (macOS, Windows, musl) are left as they are.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

from .errors import input_error

__all__ = ["ENV", "MMAP_THRESHOLD", "TRIM_THRESHOLD", "tune", "tuned"]

ENV = "STLC_MALLOC"
#: glibc's largest mmap threshold on 64-bit systems (the bound of its own dynamic threshold).
MMAP_THRESHOLD = 32 << 20
#: Free memory the process keeps for reuse before the heap is trimmed.
TRIM_THRESHOLD = 128 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h

_state: dict[str, bool] = {}


def tune() -> bool:
    """Raise glibc's mmap and trim thresholds once per process (unless ``STLC_MALLOC=system``);
    whether they are raised."""
    if "tuned" in _state:
        return _state["tuned"]
    choice = os.environ.get(ENV, "tuned").strip().lower()
    if choice not in ("tuned", "system"):
        raise input_error(f"{ENV} must be 'tuned' or 'system', got {os.environ[ENV]!r}")
    done = False
    if choice == "tuned" and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            libc.gnu_get_libc_version.restype = ctypes.c_char_p  # glibc only (musl has none)
            done = bool(libc.gnu_get_libc_version()) and libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 \
                and libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        except (OSError, AttributeError):
            done = False
    _state["tuned"] = done
    return done


def tuned() -> bool:
    """Whether ``tune()`` has raised the thresholds in this process."""
    return _state.get("tuned", False)
