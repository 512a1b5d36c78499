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

__all__ = [
    "Document", "StlCheckError", "StlError", "StlFileError", "StlSyntaxError", "format_module",
    "format_node", "horizon", "load", "loads", "past_depth", "__version__",
]
