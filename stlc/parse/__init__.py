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
from .parser import OPERATOR_LETTERS, RESERVED_WORDS, parse_module

__all__ = [
    "ast", "horizon", "past_depth", "signals_used", "Definition", "SignalInfo", "Spec", "const_value",
    "Document", "load", "load_input", "loads", "read_source", "Diagnostic", "Span", "StlCheckError", "StlError",
    "StlFileError", "StlSyntaxError", "format_module", "format_node", "OPERATOR_LETTERS",
    "RESERVED_WORDS", "parse_module",
]
