"""Recording simulated episodes to MCAP: one file per run, an episode id on every message.

Each step of an episode writes the state (one field per state name), the applied and reference
controls, the barrier values and whether the CBF filter changed the control, the online monitor's
interval and verdict, and a Foxglove scene; the end of an episode writes its summary (seed,
initial state, obstacles, robustness per semantics, success, timings). The spec text and the
scenario are attachments, so a file is self-describing. Log times follow the step index and the
time step ``dt``; episodes follow each other in time.

The writer flushes a chunk at the end of every episode: a run that is interrupted leaves all
finished episodes readable. An existing file is never overwritten unless ``force=True``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from .. import __version__
from ..errors import Diagnostic, StlRecordError
from . import schemas

__all__ = ["Recorder", "EpisodeRecord", "StlRecordError"]


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _record_error(message: str, path: str) -> StlRecordError:
    return StlRecordError(Diagnostic("record", message, path, 1, 1))


def _finite(value: Any, what: str, path: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise _record_error(f"{what} is {v}: only finite numbers can be recorded", path)
    return v


def _bound(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


class Recorder:
    """Writes the episodes of one run to one MCAP file.

    ``state`` and ``control`` name the vector components (the state names should be the spec's
    signal names, so that ``stlc check`` finds them). ``scenario`` is a JSON-able description of
    the workspace (see docs/mcap.md); ``pose`` names the state fields drawn as the robot's
    position and heading in the scene (default: ``x``, ``y``, ``theta`` where present).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        state: Sequence[str],
        control: Sequence[str] = (),
        spec_text: str | None = None,
        spec_name: str | None = None,
        scenario: Mapping[str, Any] | None = None,
        dt: float = 1.0,
        force: bool = False,
        chunk_size: int = 128 * 1024,
        pose: tuple[str, str, str | None] | None = None,
        compression: str = "zstd",
    ):
        self.path = os.fspath(path)
        if Path(self.path).exists() and not force:
            raise _record_error("the file exists; pass force=True (on the command line: --force) to overwrite it",
                                self.path)
        if not state:
            raise _record_error("a recording needs at least one state name", self.path)
        if compression not in _COMPRESSION:
            raise _record_error(f"unknown compression '{compression}'; expected one of {', '.join(_COMPRESSION)}",
                                self.path)
        if not (dt > 0 and math.isfinite(dt)):
            raise _record_error(f"the time step dt must be positive, got {dt}", self.path)
        self.state = list(state)
        self.control = list(control)
        self.dt = float(dt)
        self.scenario = dict(scenario or {})
        if pose is None:
            pose = ("x", "y", "theta") if {"x", "y"} <= set(self.state) else None
            if pose is not None and "theta" not in self.state:
                pose = ("x", "y", None)
        self.pose = pose
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise _record_error(f"cannot write the file: {exc.strerror or exc}", self.path) from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile="", library=f"stlc {__version__}")
        self._channels: dict[str, int] = {}
        self._register("/stlc/state", schemas.state_schema(self.state))
        self._register("/stlc/control", schemas.control_schema(self.control))
        self._register("/stlc/cbf", schemas.cbf_schema())
        self._register("/stlc/monitor", schemas.monitor_schema())
        self._register("/stlc/episode", schemas.episode_schema())
        if self.pose is not None:
            self._register("/stlc/scene", schemas.scene_schema())
        self._writer.add_metadata("stlc", {
            "version": __version__, "spec_name": spec_name or "", "dt": repr(self.dt),
            "state": json.dumps(self.state), "control": json.dumps(self.control),
        })
        if spec_text is not None:
            self._writer.add_attachment(0, 0, "spec.stl", "text/plain", spec_text.encode("utf-8"))
        self._writer.add_attachment(0, 0, "scenario.json", "application/json",
                                    json.dumps(self.scenario, allow_nan=False).encode("utf-8"))
        self._writer.flush()
        self._next_id = 0
        self._next_step_time = 0  # in steps: where the next episode starts
        self._open: EpisodeRecord | None = None
        self._closed = False

    def _register(self, topic: str, schema: dict[str, Any]) -> None:
        schema_id = self._writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)

    def _write(self, topic: str, log_steps: float, payload: dict[str, Any], stamp: bool = True) -> None:
        """One JSON message at ``log_steps`` steps; stlc messages also carry their time as a field."""
        ns = self._ns(log_steps)
        if stamp:
            payload = {**payload, "time": schemas.time_value(ns)}
        try:
            data = json.dumps(payload, allow_nan=False).encode("utf-8")
        except ValueError as exc:
            raise _record_error(f"{topic}: {exc}", self.path) from None
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns)

    def _ns(self, log_steps: float) -> int:
        return int(round(log_steps * self.dt * 1e9))

    def episode(self, episode_id: int | None = None, *, seed: int | None = None,
                initial_state: Sequence[float] | Mapping[str, float] | None = None,
                obstacles: Sequence[Mapping[str, Any]] = ()) -> "EpisodeRecord":
        """Start an episode (the previous one must be finished)."""
        if self._closed:
            raise _record_error("the recorder is closed", self.path)
        if self._open is not None:
            raise _record_error(f"episode {self._open.id} is not finished", self.path)
        eid = self._next_id if episode_id is None else int(episode_id)
        self._next_id = max(self._next_id, eid + 1)
        self._open = EpisodeRecord(self, eid, seed, initial_state, obstacles, self._next_step_time)
        return self._open

    def _episode_done(self, record: "EpisodeRecord") -> None:
        self._open = None
        self._next_step_time = record.start + record.steps + 1
        self._writer.flush()  # a finished episode is on disk even if the run dies later
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Finish the file (summary and index). An unfinished episode stays unfinished."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class EpisodeRecord:
    """The steps of one episode; ``finish`` writes its summary."""

    def __init__(self, recorder: Recorder, episode_id: int, seed, initial_state, obstacles, start: int):
        self.recorder = recorder
        self.id = episode_id
        self.seed = seed
        self.start = start
        self.steps = 0
        self.initial_state = None if initial_state is None else self._named(initial_state, recorder.state, "state")
        self.obstacles = [{"center": [float(o["center"][0]), float(o["center"][1])], "radius": float(o["radius"])}
                          for o in obstacles]
        self._path: list[tuple[float, float]] = []
        self._last_step = -1

    def _named(self, values, names: list[str], what: str) -> dict[str, float]:
        path = self.recorder.path
        if isinstance(values, Mapping):
            missing = [n for n in names if n not in values]
            if missing:
                raise _record_error(f"episode {self.id}: {what} lacks {', '.join(missing)}", path)
            return {n: _finite(values[n], f"episode {self.id}: {what} '{n}'", path) for n in names}
        values = [float(v) for v in values]
        if len(values) != len(names):
            raise _record_error(f"episode {self.id}: {what} has {len(values)} components, expected "
                                f"{len(names)} ({', '.join(names)})", path)
        return {n: _finite(v, f"episode {self.id}: {what} '{n}'", path) for n, v in zip(names, values)}

    def step(self, k: int | None = None, *, state, control=None, reference=None, cbf=None,
             cbf_changed: bool = False, monitor: tuple[float | None, float | None, str] | None = None,
             guard: tuple[str, float | None] | None = None) -> None:
        """Record step ``k`` (default: the next one): the state at k, the controls applied at k;
        ``guard``: (``rnn`` or ``planner``, the look-ahead robustness) of a guarded controller."""
        rec = self.recorder
        k = self._last_step + 1 if k is None else int(k)
        if k <= self._last_step:
            raise _record_error(f"episode {self.id}: step {k} comes after step {self._last_step}", rec.path)
        self._last_step = k
        self.steps = k
        t = self.start + k
        head = {"episode": self.id, "step": k}
        named_state = self._named(state, rec.state, "state")
        rec._write("/stlc/state", t, {**head, **named_state})
        if control is not None or reference is not None:
            payload = {**head}
            if control is not None:
                payload["applied"] = self._named(control, rec.control, "control")
            if reference is not None:
                payload["reference"] = self._named(reference, rec.control, "reference control")
            if "applied" not in payload:
                payload["applied"] = payload["reference"]
            rec._write("/stlc/control", t, payload)
        if cbf is not None:
            values = cbf if isinstance(cbf, Mapping) else {f"b{i}": v for i, v in enumerate(cbf)}
            rec._write("/stlc/cbf", t, {**head, "values": {str(n): _finite(v, f"episode {self.id}: barrier "
                                                                              f"'{n}'", rec.path)
                                                          for n, v in values.items()},
                                        "changed": bool(cbf_changed)})
        if monitor is not None:
            lower, upper, verdict = monitor
            if verdict not in ("satisfied", "violated", "undecided"):
                raise _record_error(f"episode {self.id}: unknown verdict '{verdict}'", rec.path)
            rec._write("/stlc/monitor", t, {**head, "lower": _bound(lower), "upper": _bound(upper),
                                            "verdict": verdict})
        if guard is not None:
            controller, lookahead = guard
            if controller not in ("rnn", "planner"):
                raise _record_error(f"episode {self.id}: unknown controller '{controller}'", rec.path)
            if "/stlc/guard" not in rec._channels:  # only files of a guarded controller have the topic
                rec._register("/stlc/guard", schemas.guard_schema())
            rec._write("/stlc/guard", t, {**head, "controller": controller, "lookahead": _bound(lookahead)})
        if rec.pose is not None:
            self._scene(t, named_state, first=(k == 0 or not self._path))

    def _scene(self, t: float, state: dict[str, float], first: bool) -> None:
        rec = self.recorder
        xname, yname, thname = rec.pose
        x, y = state[xname], state[yname]
        theta = state[thname] if thname is not None else 0.0
        self._path.append((x, y))
        stamp = schemas.time_value(rec._ns(t))
        entities = []
        if first:
            entities.extend(_scenario_entities(rec.scenario, stamp))
            for i, o in enumerate(self.obstacles):
                entities.append(_entity(stamp, f"obstacle/{i}", spheres=[_disc(o["center"], o["radius"],
                                                                              (0.85, 0.2, 0.2, 0.8))]))
        entities.append(_entity(stamp, "robot", spheres=[{
            "pose": _pose(x, y, theta), "size": {"x": 0.3, "y": 0.3, "z": 0.3}, "color": _color(0.1, 0.3, 0.9, 1)}]))
        entities.append(_entity(stamp, "path", lines=[{
            "type": 0, "pose": _pose(0, 0, 0), "thickness": 0.05, "scale_invariant": False,
            "points": [{"x": px, "y": py, "z": 0.0} for px, py in self._path], "color": _color(0.1, 0.3, 0.9, 1),
            "colors": [], "indices": []}]))
        rec._write("/stlc/scene", t, {"deletions": [], "entities": entities}, stamp=False)

    def finish(self, *, robustness: Mapping[str, float] | None = None, success: bool | None = None,
               timings: Mapping[str, float] | None = None) -> None:
        """Write the episode summary and flush it to disk."""
        rec = self.recorder
        if rec._open is not self:
            raise _record_error(f"episode {self.id} is already finished", rec.path)
        payload = {
            "episode": self.id, "steps": self.steps, "seed": self.seed,
            "initial_state": self.initial_state or {}, "obstacles": self.obstacles,
            "robustness": {str(k): _bound(v) for k, v in (robustness or {}).items()},
            "success": success,
            "timings": {str(k): _finite(v, f"timing '{k}'", rec.path) for k, v in (timings or {}).items()},
        }
        rec._write("/stlc/episode", self.start + self.steps, payload)
        rec._episode_done(self)


# ----------------------------------------------------------------------------- Foxglove scene helpers


def _color(r: float, g: float, b: float, a: float) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float, y: float, theta: float) -> dict[str, Any]:
    return {"position": {"x": float(x), "y": float(y), "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}


def _disc(center, radius: float, rgba) -> dict[str, Any]:
    return {"pose": _pose(center[0], center[1], 0.0), "size": {"x": 2 * radius, "y": 2 * radius, "z": 0.02},
            "color": _color(*rgba)}


def _entity(stamp, entity_id: str, **primitives) -> dict[str, Any]:
    out = {"timestamp": stamp, "frame_id": "world", "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
           "frame_locked": False, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        out[kind] = primitives.get(kind, [])
    return out


def _scenario_entities(scenario: Mapping[str, Any], stamp) -> list[dict[str, Any]]:
    entities = []
    for region in scenario.get("regions", []):
        x1, x2, y1, y2 = (float(v) for v in region["box"])
        obstacle = region.get("kind") == "obstacle"
        rgba = (0.3, 0.3, 0.3, 0.8) if obstacle else (0.2, 0.7, 0.3, 0.5)
        cube = {"pose": _pose((x1 + x2) / 2, (y1 + y2) / 2, 0.0), "size": {"x": x2 - x1, "y": y2 - y1, "z": 0.01},
                "color": _color(*rgba)}
        label = {"pose": _pose((x1 + x2) / 2, (y1 + y2) / 2, 0.0), "billboard": True, "font_size": 14.0,
                 "scale_invariant": True, "color": _color(0, 0, 0, 1), "text": str(region.get("name", ""))}
        entities.append(_entity(stamp, f"region/{region.get('name', len(entities))}", cubes=[cube], texts=[label]))
    safe = scenario.get("safe_set")
    if safe:
        entities.append(_entity(stamp, "safe_set", spheres=[_disc(safe["center"], safe["radius"],
                                                                    (0.2, 0.8, 0.2, 0.15))]))
    return entities
