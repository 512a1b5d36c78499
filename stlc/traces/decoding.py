"""Decoding MCAP messages of any common encoding, and reading numbers out of them by field path.

The decoders are the mcap library's decoder factories: ROS 2 (``cdr`` messages with ``ros2msg``
schemas, mcap-ros2-support), protobuf (mcap-protobuf-support), ROS 1 (mcap-ros1-support) and
JSON (a small factory here, since the mcap library has none). A decoded message is a dict (JSON),
an object with ``__slots__`` (ROS 1 and 2) or a protobuf message; ``numeric_leaves`` and
``FieldPath`` read all three the same way, so a binding such as ``pose.position.x`` or
``ranges[3]`` means the same in every encoding.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.records import Schema

from ..bindings import FieldPath

__all__ = ["JsonDecoderFactory", "UndecodableMessage", "load_json", "decoder_factories", "numeric_leaves",
           "field_value", "fast_getter", "ENCODINGS"]

#: Message encodings stlc decodes (the mcap library's names), for messages that name the others.
ENCODINGS = ("json", "cdr (ROS 2)", "protobuf", "ros1")


class JsonDecoderFactory(DecoderFactory):
    """``json`` messages (any schema, or none): the decoded object, or ``None`` for text that is not JSON."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None

        def decode(data: bytes) -> Any:
            value, why = load_json(data)
            if why is not None:
                raise UndecodableMessage(why)
            return value
        return decode


class UndecodableMessage(ValueError):
    """A message whose bytes do not decode; the text says why, in the user's terms."""


def load_json(data: bytes) -> tuple[Any, str | None]:
    """``(value, None)`` for a JSON message, else ``(None, why)``: the one rule of every reader of
    JSON messages (the topic reader, stlc recordings, the plot), whatever is wrong with the text."""
    try:
        return json.loads(data), None
    except RecursionError:
        return None, "it nests deeper than the JSON decoder follows"
    except ValueError as exc:  # not UTF-8, or not JSON
        return None, f"not valid JSON ({exc})"


def decoder_factories() -> list[DecoderFactory]:
    """A fresh factory for each encoding (factories cache their generated types per schema id)."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [JsonDecoderFactory(), Ros2Factory(), ProtobufFactory(), Ros1Factory()]


def _children(message: Any) -> Iterator[tuple[str, Any]] | None:
    """``(field name, value)`` of a structured value, or ``None`` for a leaf or an array."""
    if isinstance(message, dict):
        return ((str(k), v) for k, v in message.items())
    descriptor = getattr(message, "DESCRIPTOR", None)
    if descriptor is not None and hasattr(message, "ListFields"):  # protobuf: every field, set or not
        return ((f.name, getattr(message, f.name)) for f in descriptor.fields)
    slots = getattr(type(message), "__slots__", None)
    if slots and not isinstance(message, (str, bytes)):
        return ((s, getattr(message, s, None)) for s in slots if not s.startswith("_"))
    return None


def _is_array(value: Any) -> bool:
    if isinstance(value, (str, bytes, bytearray, dict)):
        return False
    return isinstance(value, (list, tuple)) or (hasattr(value, "__len__") and hasattr(value, "__getitem__")
                                                 and _children(value) is None)


def _number(value: Any) -> float | None:
    """A numeric leaf as a float (an integer beyond float range becomes +-inf, refused later), else None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        try:
            return float(value)
        except OverflowError:
            return math.inf if value > 0 else -math.inf
    if isinstance(value, (np.integer, np.floating)):  # numpy scalars, as some decoders give arrays' items
        return float(value)
    return None


def numeric_leaves(message: Any, prefix: str = "", depth: int = 0) -> tuple[dict[str, float], dict[str, int]]:
    """The message's numeric fields by dotted path, and its arrays (path -> length).

    Array elements are not listed one by one (a laser scan has thousands); a binding reaches them
    as ``path[i]``. Booleans and strings are not signals and are left out.
    """
    numbers: dict[str, float] = {}
    arrays: dict[str, int] = {}
    children = _children(message)
    if children is None or depth > 32:
        return numbers, arrays
    for name, value in children:
        path = f"{prefix}{name}"
        number = _number(value)
        if number is not None:
            numbers[path] = number
        elif _is_array(value):
            arrays[path] = len(value)
        else:
            inner, inner_arrays = numeric_leaves(value, path + ".", depth + 1)
            numbers.update(inner)
            arrays.update(inner_arrays)
    return numbers, arrays


def _lookup(value: Any, step: str | int) -> Any:
    if isinstance(step, int):
        if not _is_array(value):
            raise KeyError("not an array")
        if step >= len(value):
            raise KeyError(f"index {step} is past the end of an array of {len(value)}")
        return value[step]
    if isinstance(value, dict):
        if step not in value:
            raise KeyError("no such field")
        return value[step]
    children = _children(value)
    if children is None:
        raise KeyError("no such field")
    for name, child in children:
        if name == step:
            return child
    raise KeyError("no such field")


def field_value(message: Any, path: FieldPath) -> float:
    """The number at ``path`` in ``message``; ``KeyError`` (with the reason) when it is absent or not a number."""
    value = message
    for step in path.steps:
        value = _lookup(value, step)
    number = _number(value)
    if number is None:
        if isinstance(value, (bool, np.bool_)):
            raise KeyError(f"a boolean ({str(bool(value)).lower()}), not a number: stlc's signals are numbers")
        raise KeyError("not a number" if not _is_array(value) else f"an array of {len(value)}; index it")
    return number


def fast_getter(path: FieldPath) -> Callable[[Any], Any]:
    """A getter for ``path`` without checks, for the messages after one that ``field_value`` read:
    item access for dicts and arrays, attribute access otherwise. Anything it raises (or a value
    that is not a number) is re-read with ``field_value`` for its reason."""
    steps = path.steps

    def get(message: Any) -> Any:
        value = message
        for step in steps:
            if isinstance(step, int) or isinstance(value, dict):
                value = value[step]
            else:
                value = getattr(value, step)
        return value
    return get
