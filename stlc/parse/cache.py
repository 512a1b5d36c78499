"""Checked documents kept on disk between processes, so that a command run again on the same spec
file starts without the parser (lark's import and its lexer's regular expressions are most of a
short check's start once torch is gone).

The key is the file's name and text and the parser's own source files (their sizes and times), so
that an edit to either is a miss; the value is the pickled ``Document``. The cache lives in
``STLC_CACHE_DIR``, else ``$XDG_CACHE_HOME/stlc``, else ``~/.cache/stlc``; ``STLC_CACHE=0`` turns it
off. Anything that goes wrong with it (no writable directory, a damaged entry, a tree too deep to
pickle) only means the file is parsed, as without a cache. Errors are never cached: a file with an
error is parsed every time, and the error is the parser's.
"""

from __future__ import annotations

import os
import pickle
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import env_flag

__all__ = ["cached", "cache_dir", "ENV", "DIR_ENV"]

ENV = "STLC_CACHE"
DIR_ENV = "STLC_CACHE_DIR"
#: Entries kept; past this the oldest are removed when one is written.
MAX_ENTRIES = 256
_PACKAGE = Path(__file__).resolve().parents[1]
#: What a checked document depends on besides its text: the parse stage, the grammar, the errors and
#: bindings it holds.
_SOURCES = [*sorted((_PACKAGE / "parse").glob("*.py")), *sorted((_PACKAGE / "parse").glob("*.lark")),
            _PACKAGE / "errors.py", _PACKAGE / "bindings.py", _PACKAGE / "__init__.py",
            _PACKAGE.parent / "grammar" / "stl.lark"]


def cache_dir() -> Path | None:
    """The cache directory, or None where the cache is off."""
    if not env_flag(ENV):
        return None
    if os.environ.get(DIR_ENV):
        return Path(os.environ[DIR_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "stlc"


def _key(filename: str, text: str) -> str:
    """Checksums of the parser's sources, the name and the text: a file name, not a proof (an entry is
    used only where its document's own name and text are these)."""
    stamps = []
    for path in _SOURCES:
        try:
            st = path.stat()
        except OSError:
            continue
        stamps.append(f"{path.name}:{st.st_size}:{st.st_mtime_ns}")
    body = (filename + "\0" + text).encode("utf-8", "surrogateescape")
    sources = ";".join(stamps).encode()
    return f"{zlib.crc32(sources):08x}{zlib.crc32(body):08x}{zlib.adler32(body):08x}{len(body):x}"


def cached(filename: str, text: str, build: Callable[[], Any]) -> Any:
    """``build()``'s document for ``filename`` with ``text``, from the cache where it has it."""
    folder = cache_dir()
    if folder is None:
        return build()
    path = folder / f"{_key(filename, text)}.pickle"
    try:
        with open(path, "rb") as f:
            document = pickle.load(f)
        if document.filename == filename and document.text == text:
            return document
    except FileNotFoundError:
        pass
    except Exception:  # noqa: BLE001 - a damaged or stale entry: parse, and write it anew
        pass
    document = build()
    _store(folder, path, document)
    return document


def _store(folder: Path, path: Path, document: Any) -> None:
    try:
        data = pickle.dumps(document, protocol=pickle.HIGHEST_PROTOCOL)
    except (RecursionError, pickle.PicklingError, TypeError, MemoryError):
        return  # a tree deeper than pickle walks: parsed each time
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)  # atomic: a reader sees the whole entry or none
        entries = sorted(folder.glob("*.pickle"), key=lambda p: p.stat().st_mtime)
        for old in entries[: max(0, len(entries) - MAX_ENTRIES)]:
            old.unlink(missing_ok=True)
    except OSError:
        return
