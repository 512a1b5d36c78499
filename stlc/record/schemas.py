"""JSON Schemas of the channels that stlc writes (schema encoding ``jsonschema``).

The stlc schemas describe one step of one episode; ``foxglove.SceneUpdate`` is Foxglove's
well-known scene schema (the subset of fields stlc fills), so the 3D panel draws the scene with
no setup. Times are ``{sec, nsec}`` as Foxglove expects.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TOPICS", "state_schema", "control_schema", "cbf_schema", "monitor_schema", "episode_schema",
           "scene_schema", "time_value"]

#: Topic -> schema name, in the order the channels are registered.
TOPICS = {
    "/stlc/state": "stlc.State",
    "/stlc/control": "stlc.Control",
    "/stlc/cbf": "stlc.Barrier",
    "/stlc/monitor": "stlc.Monitor",
    "/stlc/episode": "stlc.Episode",
    "/stlc/scene": "foxglove.SceneUpdate",
}

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0,
                                                                       "maximum": 999_999_999}},
    "required": ["sec", "nsec"],
}
_NUMBER = {"type": "number"}
_HEAD = {"episode": {"type": "integer", "minimum": 0}, "step": {"type": "integer", "minimum": 0}, "time": _TIME}


def time_value(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _named(names: list[str]) -> dict[str, Any]:
    return {"type": "object", "properties": {n: _NUMBER for n in names}, "required": list(names),
            "additionalProperties": False}


def _schema(title: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": properties, "required": required}


def state_schema(state: list[str]) -> dict[str, Any]:
    """One sample of the state: a numeric field per state name (the spec's signal names)."""
    return _schema("stlc.State", {**_HEAD, **{n: _NUMBER for n in state}}, ["episode", "step", "time", *state])


def control_schema(control: list[str]) -> dict[str, Any]:
    return _schema("stlc.Control", {**_HEAD, "applied": _named(control), "reference": _named(control)},
                   ["episode", "step", "time", "applied"])


def cbf_schema() -> dict[str, Any]:
    return _schema("stlc.Barrier", {**_HEAD, "values": {"type": "object", "additionalProperties": _NUMBER},
                                    "changed": {"type": "boolean"}}, ["episode", "step", "time", "values", "changed"])


def monitor_schema() -> dict[str, Any]:
    bound = {"type": ["number", "null"], "description": "null: unbounded"}
    return _schema("stlc.Monitor", {**_HEAD, "lower": bound, "upper": bound,
                                    "verdict": {"enum": ["satisfied", "violated", "undecided"]}},
                   ["episode", "step", "time", "lower", "upper", "verdict"])


def guard_schema() -> dict[str, Any]:
    """The monitor-guarded controller's decision at a step: who made the reference control, and the
    look-ahead robustness it was decided on."""
    return _schema("stlc.Guard", {**_HEAD, "controller": {"enum": ["rnn", "planner"]},
                                  "lookahead": {"type": ["number", "null"], "description": "null: not computed"}},
                   ["episode", "step", "time", "controller", "lookahead"])


def episode_schema() -> dict[str, Any]:
    circle = {"type": "object", "properties": {"center": {"type": "array", "items": _NUMBER, "minItems": 2,
                                                           "maxItems": 2}, "radius": _NUMBER},
              "required": ["center", "radius"]}
    return _schema("stlc.Episode", {
        "episode": {"type": "integer", "minimum": 0}, "time": _TIME,
        "steps": {"type": "integer", "minimum": 0}, "seed": {"type": ["integer", "null"]},
        "initial_state": {"type": "object", "additionalProperties": _NUMBER},
        "obstacles": {"type": "array", "items": circle},
        "robustness": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
        "success": {"type": ["boolean", "null"]},
        "timings": {"type": "object", "additionalProperties": _NUMBER},
    }, ["episode", "time", "steps", "robustness"])


def scene_schema() -> dict[str, Any]:
    vec3 = {"type": "object", "properties": {k: _NUMBER for k in "xyz"}, "required": list("xyz")}
    quat = {"type": "object", "properties": {k: _NUMBER for k in "xyzw"}, "required": list("xyzw")}
    pose = {"type": "object", "properties": {"position": vec3, "orientation": quat},
            "required": ["position", "orientation"]}
    color = {"type": "object", "properties": {k: _NUMBER for k in "rgba"}, "required": list("rgba")}
    shape = {"type": "object", "properties": {"pose": pose, "size": vec3, "color": color},
             "required": ["pose", "size", "color"]}
    line = {"type": "object", "properties": {
        "type": {"type": "integer", "enum": [0, 1, 2]}, "pose": pose, "thickness": _NUMBER,
        "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": vec3}, "color": color,
        "colors": {"type": "array", "items": color}, "indices": {"type": "array", "items": {"type": "integer"}},
    }, "required": ["type", "pose", "thickness", "scale_invariant", "points", "color"]}
    text = {"type": "object", "properties": {"pose": pose, "billboard": {"type": "boolean"}, "font_size": _NUMBER,
                                             "scale_invariant": {"type": "boolean"}, "color": color,
                                             "text": {"type": "string"}},
            "required": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"]}
    entity = {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": {"type": "object", "properties": {
            "key": {"type": "string"}, "value": {"type": "string"}}}},
        "arrows": {"type": "array"}, "cubes": {"type": "array", "items": shape},
        "spheres": {"type": "array", "items": shape}, "cylinders": {"type": "array"},
        "lines": {"type": "array", "items": line}, "triangles": {"type": "array"},
        "texts": {"type": "array", "items": text}, "models": {"type": "array"},
    }, "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked"]}
    return _schema("foxglove.SceneUpdate", {
        "deletions": {"type": "array"}, "entities": {"type": "array", "items": entity}}, ["deletions", "entities"])
