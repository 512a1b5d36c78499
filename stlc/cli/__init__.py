"""The ``stlc`` command line: thin commands over the library.

Each command parses its options, calls one library function and renders the result; progress
bars and tables live in ``render``. Exit codes (stable, documented in README.md):
  0  success (for ``check``: the specification is satisfied)
  1  checked and violated (``check``), not in canonical form (``fmt --check``), some episode or
     test failed (``synth``, ``eval``)
  2  error in the user's input: syntax, names, types, files, options (every ``StlError``)
  3  internal error of stlc (a bug: please report it)
  4  checked and inconclusive (``check``, ``monitor``): a window runs past the trace's end and the
     robustness bounds over every continuation straddle 0 (``--end``)
  130 interrupted (Ctrl-C)

Commands import only what they need, so ``stlc fmt`` and ``stlc parse`` start without torch.
"""

from __future__ import annotations

import json
import os
import sys
import traceback
import warnings
from typing import Any

import click

from .. import __version__
from ..errors import StlError

__all__ = ["main", "EXIT_OK", "EXIT_VIOLATED", "EXIT_INPUT", "EXIT_INTERNAL", "EXIT_INCONCLUSIVE", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_VIOLATED, EXIT_INPUT, EXIT_INTERNAL, EXIT_INCONCLUSIVE, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130


#: Each command's module (``stlc.cli.<module>.COMMANDS``), imported when the command runs: ``stlc check``
#: does not load the synthesis commands' options (their defaults read the synthesis configuration).
_COMMAND_MODULES = {"fmt": "spec", "parse": "spec", "info": "spec", "check": "traces", "monitor": "traces",
                    "plot": "traces", "synth": "synth", "dataset": "synth", "train": "synth", "eval": "synth",
                    "falsify": "falsify"}


class _Group(click.Group):
    """A click group that turns every exception into a message and a documented exit code, and
    loads each command's module on first use (``_COMMAND_MODULES``)."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(_COMMAND_MODULES)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in _COMMAND_MODULES:
            return None
        if name not in self.commands:
            import importlib

            module = importlib.import_module(f".{_COMMAND_MODULES[name]}", __name__)
            for command in module.COMMANDS:
                self.add_command(command)
        return self.commands.get(name)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except StlError as exc:
            for d in exc.diagnostics:
                click.echo(d.format(), err=True)
            if ctx.meta.get("stlc.json"):
                click.echo(json.dumps({"ok": False, "errors": [d.to_json() for d in exc.diagnostics]}))
            sys.exit(EXIT_INPUT)
        except (click.exceptions.Exit, click.ClickException, click.Abort, SystemExit):
            raise
        except KeyboardInterrupt:
            click.echo("stlc: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except BrokenPipeError:
            sys.stderr.close()
            sys.exit(EXIT_OK)
        except Exception as exc:  # a bug in stlc, never the user's fault
            if os.environ.get("STLC_DEBUG"):
                traceback.print_exc()
            click.echo(f"stlc: internal error: {type(exc).__name__}: {exc}\n"
                       "This is a bug in stlc; set STLC_DEBUG=1 to see the traceback.", err=True)
            sys.exit(EXIT_INTERNAL)


#: Warnings that reach the command line's catch-all (the commands gather most of their own) are
#: shown as ``warning:`` lines, each text once and at most this many, never with Python's source lines.
MAX_WARNINGS = 20
_shown: dict[str, None] = {}


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    text = str(message)
    if text in _shown:
        return
    _shown[text] = None
    if len(_shown) <= MAX_WARNINGS:
        click.echo(f"warning: {text}", err=True)
    elif len(_shown) == MAX_WARNINGS + 1:
        click.echo(f"warning: more warnings than {MAX_WARNINGS}; the rest are left out", err=True)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="stlc")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="Most threads (and default worker processes) to use; sets STLC_THREADS for the workers "
                   "too. Default: STLC_THREADS, else the cores not busy with other work.")
def main(threads: int | None) -> None:
    """stlc: Signal Temporal Logic specifications, robustness, monitoring and synthesis.

    Exit codes: 0 ok, 1 checked and violated (or not formatted, for fmt --check),
    2 error in the input, 3 internal error, 4 checked and inconclusive (check, monitor).
    """
    from ..threads import ENV, configured_threads

    if threads is not None:
        os.environ[ENV] = str(threads)
    configured_threads()  # a bad STLC_THREADS is an input error (exit 2) before any work
    warnings.showwarning = _show_warning
    _shown.clear()
    from ..errors import env_flag

    for switch in ("STLC_JIT", "STLC_CACHE"):  # the same for the on/off switches
        env_flag(switch)

