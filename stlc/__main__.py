"""``python -m stlc`` runs the command line."""

from .cli import main

main(prog_name="stlc")
