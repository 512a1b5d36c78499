"""The names of the quantitative semantics, without importing torch (the command line's choices).

``semantics.SEMANTICS`` maps each name to its class and is checked against this tuple when it is
built, so the two cannot drift apart.
"""

SEMANTICS_NAMES: tuple[str, ...] = ("standard", "agm", "agm-unshifted", "smooth")
