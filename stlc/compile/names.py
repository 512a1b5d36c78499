"""The names of the quantitative semantics, of the end-of-trace policies and of the verdicts, without
importing torch (the command line's choices).

``semantics.SEMANTICS`` maps each name to its class and is checked against this tuple when it is
built, so the two cannot drift apart; ``ends.END_POLICIES`` is this tuple.
"""

SEMANTICS_NAMES: tuple[str, ...] = ("standard", "agm", "agm-unshifted", "smooth")

#: What a window that runs past a recorded trace's last sample reads (``stlc.compile.ends``).
END_POLICIES: tuple[str, ...] = ("interval", "truncate", "strict")

SATISFIED, VIOLATED, INCONCLUSIVE = "satisfied", "violated", "inconclusive"


def verdict_of(lower: float, upper: float) -> str:
    """``satisfied`` when the robustness is above 0 for every continuation, ``violated`` when it is
    at or below 0 for every one (a robustness of exactly 0 is a violation, as everywhere in stlc),
    ``inconclusive`` otherwise."""
    if lower > 0:
        return SATISFIED
    if upper <= 0:
        return VIOLATED
    return INCONCLUSIVE
