"""Mutations of valid inputs into hostile ones, shared by the fuzz tests (a few hundred cases in the
test run) and ``benchmarks/fuzz.py`` (the long run): specs, CSV traces and MCAP recordings.

Each mutation is a plain function of the input and a ``random.Random``, so that a case is
reproducible from its seed; hypothesis drives them in tests, the long run draws seeds.
"""

from __future__ import annotations

import random

#: Pieces of the spec language and of what breaks parsers: operators, brackets, numbers at the
#: edges of float and integer range, names, control characters and line breaks of every kind.
SPEC_PIECES = [
    "always", "eventually", "historically", "once", "until", "since", "not", "and", "or", "implies",
    "prev", "next", "G", "F", "U", "->", "<->", "(", ")", "[", "]", ",", "[0, 5]", "[3, 1]", "[0, inf)",
    "[0, 9007199254740993]", "1e400", "-1e400", "nan", "inf", "0x10", "1_0", "\u0665", "1e-400", "-0",
    "x", "y", "theta", "W", "A", "def", "spec", "signal", "const", "=", "==", ">=", "<=", "<", ">",
    "+", "-", "*", "/", "^", "abs", "min", "max", ".", ";", "#", "\n", "\r", "\r\n", "\x0b", "\x0c",
    "\x00", "\x1c", "\x85", "\u2028", "\ufeff", " ", "\t", "é", "🙂",
    # units and bindings
    "s", "ms", "us", "ns", "0.3s", "1us", "[1us, 5us]", "[0, 2s]", "[0.5s, 1e300s]", "from", '"/odom:pose.position.x"',
    '"/odom:ranges[3]"', '"/:"', '":x"', '"/odom:a..b"', '"/odom:x[99999999999999999999]"', "in [-1, 1]",
]


def mutate_text(text: str, rng: random.Random, rounds: int) -> str:
    """``rounds`` edits of ``text``: insert a piece, delete, duplicate, swap or nest a span."""
    for _ in range(rounds):
        n = len(text)
        i = rng.randrange(n + 1)
        j = min(n, i + rng.choice([1, 2, 5, 20, 100]))
        op = rng.randrange(6)
        if op == 0:
            text = text[:i] + rng.choice(SPEC_PIECES) + text[i:]
        elif op == 1:
            text = text[:i] + text[j:]
        elif op == 2:
            text = text[:j] + text[i:j] + text[j:]
        elif op == 3 and n:
            k = rng.randrange(n)
            text = text[:i] + text[k:k + (j - i)] + text[i:]
        elif op == 4:
            depth = rng.choice([10, 200, 1000])
            wrap = rng.choice(["not ", "always[0,1] ", "-", "("])
            closing = ")" * depth if wrap == "(" else ""
            text = text[:i] + wrap * depth + text[i:j] + closing + text[j:]
        else:
            text = text[:i] + chr(rng.choice([0, 9, 10, 13, 0x7F, 0xA0, 0x2029, rng.randrange(32, 0x3000)])) + text[j:]
    return text


def mutate_bytes(data: bytes, rng: random.Random, rounds: int) -> bytes:
    """``rounds`` byte-level edits: flip bits, overwrite, insert, delete, duplicate or cut."""
    out = bytearray(data)
    for _ in range(rounds):
        n = len(out)
        i = rng.randrange(max(n, 1))
        op = rng.randrange(6)
        if op == 0 and n:
            out[i] ^= 1 << rng.randrange(8)
        elif op == 1 and n:
            out[i] = rng.choice([0, 0xFF, 0x2C, 0x0A, 0x22, 0x2D, 0x2E, 0x65, rng.randrange(256)])
        elif op == 2:
            out[i:i] = rng.choice([b",", b"\n", b"-", b"e999", b"nan", b"1_0", b"\xff", b"\x00", b'"', b",,,,"])
        elif op == 3:
            del out[i:i + rng.choice([1, 4, 64])]
        elif op == 4:
            j = min(n, i + rng.choice([8, 64, 512]))
            out[j:j] = out[i:j]
        else:
            del out[max(1, int(n * rng.random())):]
    return bytes(out)
