"""The names of the quantitative semantics and of the end-of-trace policies, without importing torch
(the command line's choices).

``semantics.SEMANTICS`` maps each name to its class and is checked against this tuple when it is
built, so the two cannot drift apart; ``ends.END_POLICIES`` is this tuple.
"""

SEMANTICS_NAMES: tuple[str, ...] = ("standard", "agm", "agm-unshifted", "smooth")

#: What a window that runs past a recorded trace's last sample reads (``stlc.compile.ends``).
END_POLICIES: tuple[str, ...] = ("interval", "truncate", "strict")
