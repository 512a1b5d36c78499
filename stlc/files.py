"""Writing files so that a reader never sees half of one: the one atomic-write helper of stlc,
and the one rule for floats in JSON output.

Every file stlc writes for its user (reports, dataset shards and metadata, models, a
reformatted spec) goes through ``atomic_path``: the content is written to a temporary file
beside the target and moved over it in one ``os.replace``, so that an interrupted run leaves
either the old file or the new one, never a torn one. An existing file keeps its permissions.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "write_atomic", "write_json", "json_number"]


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; moved over ``path`` when the block ends
    normally, removed when it raises. ``suffix`` ends the temporary name (``np.savez`` wants
    ``.npz``)."""
    target = Path(path)
    fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if target.exists():
            os.chmod(tmp, target.stat().st_mode & 0o7777)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Replace ``path`` by ``data`` (text is written as UTF-8, newlines untranslated)."""
    with atomic_path(path) as tmp:
        if isinstance(data, str):
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                f.write(data)
        else:
            tmp.write_bytes(data)


def json_number(v: float) -> float | str | None:
    """A float as JSON allows it: infinities as the strings "inf" and "-inf", NaN as null."""
    if math.isnan(v):
        return None
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")


def write_json(path: str | os.PathLike[str], value: Any) -> None:
    """``value`` as indented JSON with a final newline, written atomically."""
    write_atomic(path, json.dumps(value, indent=2) + "\n")
