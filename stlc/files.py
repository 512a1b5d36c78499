"""Writing files so that a reader never sees half of one: the one atomic-write helper of stlc,
and the one rule for floats in JSON output.

Every file stlc writes for its user (reports, dataset shards and metadata, models, a
reformatted spec) goes through ``atomic_path``: the content is written to a temporary file
beside the target and moved over it in one ``os.replace``, so that an interrupted run leaves
either the old file or the new one, never a torn one. An existing file keeps its permissions; a
new one gets the mode ``open`` would give it (0666 less the umask).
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

from .errors import input_error

__all__ = ["atomic_path", "write_atomic", "write_json", "json_number", "output_directory", "output_files"]


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; moved over ``path`` when the block ends
    normally, removed when it raises. ``suffix`` ends the temporary name (``np.savez`` wants
    ``.npz``)."""
    target = Path(os.path.realpath(path))  # a symlink is written through, not replaced by a file
    try:
        fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{suffix}")
    except OSError as exc:
        raise _cannot_write(path, exc) from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        # an existing file keeps its mode; a new one gets what open() would give it (mkstemp's is 0600)
        os.chmod(tmp, target.stat().st_mode & 0o7777 if target.exists() else 0o666 & ~_umask())
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _cannot_write(path, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask() -> int:
    """The process's umask (read by setting it and setting it back: there is no getter)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Replace ``path`` by ``data`` (text is written as UTF-8, newlines untranslated)."""
    with atomic_path(path) as tmp:
        if isinstance(data, str):
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                f.write(data)
        else:
            tmp.write_bytes(data)


def _cannot_write(path: str | os.PathLike[str], exc: OSError) -> Exception:
    return input_error(f"cannot write the file: {exc.strerror or exc}", os.fspath(path))


def output_directory(path: str | os.PathLike[str]) -> Path:
    """``path`` as a directory for outputs, made (with its parents) if missing; an error naming it
    when it is a file or cannot be made."""
    directory = Path(path)
    if directory.exists() and not directory.is_dir():
        raise input_error("is not a directory; outputs go into a directory (choose another --out)", str(path))
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise input_error(f"cannot make the output directory: {exc.strerror or exc}", str(path)) from None
    return directory


def output_files(directory: str | os.PathLike[str], names: list[str], force: bool) -> list[Path]:
    """The paths ``names`` in ``directory``, checked before any work starts: none may be a
    directory, and none may exist unless ``force``. The directory is made only then."""
    base = Path(directory)
    if base.exists() and not base.is_dir():
        raise input_error("is not a directory; outputs go into a directory (choose another --out)", str(base))
    paths = [base / n for n in names]
    for p in paths:
        if p.is_dir():
            raise input_error("is a directory; it cannot be overwritten by an output file", str(p))
    existing = [str(p) for p in paths if p.exists()]
    if existing and not force:
        raise input_error(f"{', '.join(existing)} exist(s); pass --force to overwrite, or choose another --out",
                          existing[0])
    output_directory(base)
    return paths


def json_number(v: float) -> float | str | None:
    """A float as JSON allows it: infinities as the strings "inf" and "-inf", NaN as null."""
    if math.isnan(v):
        return None
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")


def write_json(path: str | os.PathLike[str], value: Any) -> None:
    """``value`` as indented JSON with a final newline, written atomically."""
    write_atomic(path, json.dumps(value, indent=2) + "\n")
