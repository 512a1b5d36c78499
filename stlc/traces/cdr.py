"""Bound fields of ROS 2 (CDR) messages read straight from their bytes, without decoding the message.

Decoding a whole message in Python (mcap-ros2-support) costs about a hundred microseconds; a
check reads one or two numbers of it. ``field_reader`` compiles, from the channel's ``ros2msg``
schema, the walk from the start of the message to each wanted field: fixed-size fields are
skipped by their size (with CDR's alignment), strings and sequences by their length prefix, and
nested messages are walked into. The reader returns the fields' numbers as floats, or raises
``Unreadable`` for bytes it cannot follow (then the caller decodes that message the slow way,
which says what is wrong). ``topics`` checks a channel's reader against the full decoder on its
first message before it uses it, and keeps the full decoder where the schema has what the reader
does not cover (``wstring``, bounded strings, nested sequences of messages are skipped, not read).

CDR (XCDR1, as ROS 2 writes): a 4-byte encapsulation header (byte 1: 0 big-endian, 1 little-
endian), then the fields in order; a primitive of size s is aligned to min(s, 8) bytes from the
end of the header; a string is a uint32 length (with its NUL) and the bytes; a sequence a uint32
count and its elements; a fixed array its elements.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Sequence

from ..bindings import FieldPath
from ..nesting import run_generated

__all__ = ["field_reader", "Unreadable"]

#: primitive type -> (size, struct format)
PRIMITIVES: dict[str, tuple[int, str]] = {
    "bool": (1, "?"), "byte": (1, "B"), "char": (1, "b"), "int8": (1, "b"), "uint8": (1, "B"),
    "int16": (2, "h"), "uint16": (2, "H"), "int32": (4, "i"), "uint32": (4, "I"), "int64": (8, "q"),
    "uint64": (8, "Q"), "float32": (4, "f"), "float64": (8, "d"),
}

_UINT32 = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}


class Unreadable(Exception):
    """The reader cannot follow these bytes (or this schema): decode the message instead."""


class _Field:
    __slots__ = ("name", "type", "array")

    def __init__(self, name: str, type_: str, array: int | None | bool):
        self.name, self.type, self.array = name, type_, array  # array: None scalar, True sequence, n fixed


def _parse(schema_name: str, text: str) -> dict[str, list[_Field]]:
    """Every message type of a ``ros2msg`` schema (the main one under ``schema_name``) -> its fields."""
    sections: list[tuple[str, list[str]]] = [(schema_name, [])]
    for line in text.splitlines():
        if line.startswith("=" * 10):
            continue
        if line.startswith("MSG: "):
            sections.append((line[5:].strip(), []))
            continue
        sections[-1][1].append(line)
    types: dict[str, list[_Field]] = {}
    for name, lines in sections:
        fields: list[_Field] = []
        for raw in lines:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            if len(parts) < 2:
                raise Unreadable(f"cannot read the schema line '{raw}'")
            type_text, field_name = parts[0], parts[1]
            if "=" in field_name or (len(parts) > 2 and parts[2].startswith("=")):
                continue  # a constant
            array: int | None | bool = None
            if type_text.endswith("]"):
                base, _, size = type_text[:-1].partition("[")
                if size == "":
                    array = True
                elif size.startswith("<="):
                    array = True  # a bounded sequence: a count prefix, as an unbounded one
                else:
                    array = int(size)
                type_text = base
            if "<=" in type_text:  # a bounded string: its length prefix is the same; the type is a string
                type_text = type_text.split("<=")[0]
            fields.append(_Field(field_name, type_text, array))
        types[name] = fields
    return types


def _resolve(types: dict[str, list[_Field]], type_name: str, within: str) -> list[_Field]:
    """A nested type's fields: ``Point`` in the enclosing package, ``geometry_msgs/Point`` or
    ``geometry_msgs/msg/Point``."""
    package = within.split("/")[0]
    candidates = [type_name, f"{package}/{type_name}", f"{package}/msg/{type_name}"]
    if type_name.count("/") == 1:
        a, b = type_name.split("/")
        candidates.append(f"{a}/msg/{b}")
    if type_name == "Header":
        candidates.append("std_msgs/Header")
        candidates.append("std_msgs/msg/Header")
    for c in candidates:
        if c in types:
            return types[c]
        short = c.replace("/msg/", "/")
        for key in types:
            if key.replace("/msg/", "/") == short:
                return types[key]
    raise Unreadable(f"the schema does not define '{type_name}'")


Reader = Callable[[bytes], tuple[float, ...]]


def field_reader(schema_name: str, schema_text: str, paths: Sequence[FieldPath]) -> Reader:
    """``read(data) -> (value, ...)``: the numbers at ``paths`` of one CDR message; ``Unreadable``
    when the schema has what the reader does not follow. The walk is generated as straight-line
    Python, once per byte order (a few microseconds a message), and kept for the next file with
    the same schema and fields (a fleet of bags)."""
    return _reader(schema_name, schema_text, tuple(p.text for p in paths))


@functools.lru_cache(maxsize=256)
def _reader(schema_name: str, schema_text: str, path_texts: tuple[str, ...]) -> Reader:
    types = _parse(schema_name, schema_text)
    wanted = [tuple(FieldPath.parse(p).steps) for p in path_texts]
    if schema_name not in types:
        raise Unreadable(f"the schema does not define '{schema_name}'")
    plan = _plan(types, types[schema_name], schema_name, wanted, (), whole=False)
    little, big = _compile(plan, wanted, "<"), _compile(plan, wanted, ">")

    def read(data: bytes) -> tuple[float, ...]:
        if len(data) < 4:
            raise Unreadable("shorter than the CDR header")
        try:
            return (little if data[1] else big)(data)
        except (struct.error, IndexError) as exc:
            raise Unreadable(str(exc)) from None

    return read


def _compile(plan: list[tuple], wanted: list[tuple], end: str) -> Callable[[bytes], tuple[float, ...]]:
    """The plan as generated Python for one byte order (``end``: '<' or '>')."""
    env: dict = {"Unreadable": Unreadable, "_U": struct.Struct(end + "I").unpack_from}
    order = {w: i for i, w in enumerate(wanted)}
    done = " return (" + "".join(f"v{i}, " for i in range(len(wanted))) + ")"
    functions: list[str] = []
    assigned: set[int] = set()

    def unpack(fmt: str) -> str:
        name = f"_S{ord(fmt)}"
        env[name] = struct.Struct(end + fmt).unpack_from
        return name

    def emit(steps: list[tuple], lines: list[str], pad: str) -> None:
        for step in steps:
            kind = step[0]
            if kind == "prim":
                _, size, fmt, key = step
                if size > 1:
                    lines.append(f"{pad}o += (4 - o) % {min(size, 8)}")
                if key is not None:
                    lines.append(f"{pad}v{order[key]} = float({unpack(fmt)}(d, o)[0])")
                    assigned.add(order[key])
                lines.append(f"{pad}o += {size}")
            elif kind == "string":
                lines += [f"{pad}o += (4 - o) % 4", f"{pad}o += 4 + _U(d, o)[0]"]
            elif kind == "seqstring":
                lines += [f"{pad}o += (4 - o) % 4", f"{pad}n = _U(d, o)[0]", f"{pad}o += 4",
                          f"{pad}if n > len(d):", f"{pad}    raise Unreadable('a sequence longer than the message')",
                          f"{pad}for _ in range(n):", f"{pad}    o += (4 - o) % 4", f"{pad}    o += 4 + _U(d, o)[0]"]
            elif kind in ("seq", "array"):
                if kind == "seq":
                    _, size, fmt, picks = step
                    lines += [f"{pad}o += (4 - o) % 4", f"{pad}n = _U(d, o)[0]", f"{pad}o += 4"]
                else:
                    _, n, size, fmt, picks = step
                    lines.append(f"{pad}n = {n}")
                if size > 1:
                    lines.append(f"{pad}o += (4 - o) % {min(size, 8)} if n else 0")
                for index, key in picks.items():
                    lines += [f"{pad}if {index} >= n:",
                              f"{pad}    raise Unreadable(f'index {index} is past the end of an array of {{n}}')",
                              f"{pad}v{order[key]} = float({unpack(fmt)}(d, o + {index * size})[0])"]
                    assigned.add(order[key])
                lines += [f"{pad}o += n * {size}", f"{pad}if o > len(d):",
                          f"{pad}    raise Unreadable('an array runs past the message')"]
            elif kind == "struct":
                emit(step[1], lines, pad)
            elif kind in ("seqstruct", "arraystruct"):
                name = f"_skip{len(functions)}"
                body: list[str] = []
                emit(step[-1], body, "    ")
                functions.append(f"def {name}(d, o):\n" + "\n".join(body or ["    pass"]) + "\n    return o\n")
                if kind == "seqstruct":
                    lines += [f"{pad}o += (4 - o) % 4", f"{pad}n = _U(d, o)[0]", f"{pad}o += 4",
                              f"{pad}if n > len(d):", f"{pad}    raise Unreadable('a sequence longer than the message')"]
                else:
                    lines.append(f"{pad}n = {step[1]}")
                lines += [f"{pad}for _ in range(n):", f"{pad}    o = {name}(d, o)"]
            else:  # stop: every wanted field is read
                lines.append(pad + done.strip())
                return

    lines: list[str] = []
    emit(plan, lines, "    ")
    if len(assigned) < len(wanted):
        missing = next(w for w, i in order.items() if i not in assigned)
        raise Unreadable(f"the schema has no number at {'.'.join(map(str, missing))}")
    source = "".join(functions) + "def read(d):\n    o = 4\n" + "\n".join(lines) + "\n   " + done + "\n"
    run_generated(source, "<stlc cdr reader>", env)
    return env["read"]


# A plan: a list of steps (kind, data). Kinds: 'prim' (size, fmt, key or None), 'string', 'seq' (size,
# fmt, {index: key}) for primitives, 'array' (n, size, fmt, {index: key}), 'struct' (plan), 'seqstruct'
# (plan to skip one element), 'arraystruct' (n, plan), 'stop' (every wanted field read). ``whole``: walk
# every field (what comes after the message is read too), else stop after the last wanted one.
def _plan(types, fields: list[_Field], within: str, wanted: list[tuple], prefix: tuple, whole: bool) -> list[tuple]:
    steps: list[tuple] = []
    remaining = [w for w in wanted if w[: len(prefix)] == prefix]
    for f in fields:
        if not remaining and not whole:
            steps.append(("stop",))
            break
        here = prefix + (f.name,)
        hit = [w for w in remaining if w[: len(here)] == here]
        if f.type in PRIMITIVES:
            size, fmt = PRIMITIVES[f.type]
            if f.array is None:
                steps.append(("prim", size, fmt, here if here in hit else None))
            else:
                picks = {w[len(here)]: w for w in hit if len(w) == len(here) + 1 and isinstance(w[len(here)], int)}
                steps.append(("seq", size, fmt, picks) if f.array is True else ("array", f.array, size, fmt, picks))
        elif f.type == "string":
            if hit:
                raise Unreadable("a string is not a number")
            if f.array is None:
                steps.append(("string",))
            elif f.array is True:
                steps.append(("seqstring",))
            else:
                steps.extend([("string",)] * f.array)
        elif f.type == "wstring":
            raise Unreadable("wstring fields are decoded, not skipped")
        else:
            inner = _resolve(types, f.type, within)
            inner_name = next((k for k, v in types.items() if v is inner), f.type)
            if f.array is None:
                later = any(w[: len(here)] != here for w in remaining)  # read after it: walk all of it
                steps.append(("struct", _plan(types, inner, inner_name, hit, here, whole or later or not hit)))
            else:
                if hit:
                    raise Unreadable("fields inside arrays of messages are decoded")
                skip = _plan(types, inner, inner_name, [], here, True)
                steps.append(("seqstruct", skip) if f.array is True else ("arraystruct", f.array, skip))
        remaining = [w for w in remaining if w[: len(here)] != here]
    return steps
