"""stlc: Signal Temporal Logic specifications, robustness, monitors and controller synthesis.

Importing ``stlc`` is cheap: it loads the parser stage only. Stages that need torch import it
when they are first used.
"""

from .parse import (
    Document,
    StlCheckError,
    StlError,
    StlFileError,
    StlSyntaxError,
    format_module,
    format_node,
    horizon,
    load,
    loads,
    past_depth,
)

__version__ = "0.1.0"


def __getattr__(name: str):
    """``stlc.compile`` and friends import torch on first use only.

    ``stlc.compile`` is the compile stage's package, which is callable: ``stlc.compile(spec, ...)``
    is ``stlc.compile.compile(spec, ...)``.
    """
    if name in ("check_files", "CheckRow"):  # many recordings, many specs: one row each (no torch)
        from .monitor import fleet

        return getattr(fleet, name)
    if name in ("compile", "Robustness", "StlTraceError", "StlWarning", "SEMANTICS"):
        import importlib

        stage = importlib.import_module(".compile", __name__)
        return stage if name == "compile" else getattr(stage, name)
    raise AttributeError(f"module 'stlc' has no attribute {name!r}")

__all__ = [
    "Document", "StlCheckError", "StlError", "StlFileError", "StlSyntaxError", "format_module",
    "format_node", "horizon", "load", "loads", "past_depth", "__version__", "compile", "Robustness",
    "StlTraceError", "StlWarning", "SEMANTICS", "check_files", "CheckRow",
]
