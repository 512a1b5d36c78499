"""Text to checked syntax tree: the first stage of stlc.

``load``/``loads`` give a ``Document``; ``parse_module`` gives the raw tree of a file (what the
formatter needs); ``format_node``/``format_module`` print canonical text.
"""

from . import ast
from .analysis import horizon, past_depth, signals_used
from .check import Definition, SignalInfo, Spec, const_value
from .document import Document, load, load_input, loads, read_source
from ..errors import Diagnostic, Span, StlCheckError, StlError, StlFileError, StlSyntaxError
from .format import format_module, format_node


__all__ = [
    "ast", "horizon", "past_depth", "signals_used", "Definition", "SignalInfo", "Spec", "const_value",
    "Document", "load", "load_input", "loads", "read_source", "Diagnostic", "Span", "StlCheckError", "StlError",
    "StlFileError", "StlSyntaxError", "format_module", "format_node", "OPERATOR_LETTERS",
    "RESERVED_WORDS", "parse_module",
]


def __getattr__(name: str):
    """The parser (``parse_module`` and its word lists) imports lark: on first use, since a document
    checked before comes from the cache (``cache``) without it."""
    if name in ("OPERATOR_LETTERS", "RESERVED_WORDS", "parse_module"):
        from . import parser

        return getattr(parser, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
