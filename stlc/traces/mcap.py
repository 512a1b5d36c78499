"""Reading MCAP files: stlc's own recorded episodes and any file with JSON messages.

The reader walks the file's records in order, so that a file cut short (a killed run, a partial
copy) is read up to its last whole chunk with a warning instead of failing or passing for
complete. Messages of JSON channels are decoded; other encodings are skipped with a note.
"""

from __future__ import annotations

import json
import os
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ..errors import Diagnostic, StlTraceFileError
from .trace import Trace

__all__ = ["Recording", "read_recording", "read_mcap_traces", "flatten", "mcap_error", "STATE_TOPIC"]

STATE_TOPIC = "/stlc/state"


@dataclass
class Recording:
    """Everything read from one MCAP file; JSON messages are decoded per topic on first use."""

    path: str
    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)  # topic -> (ns, JSON bytes)
    schemas: dict[str, tuple[str, dict[str, Any] | None]] = field(default_factory=dict)  # topic -> (name, schema)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    complete: bool = False
    _decoded: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict, repr=False)

    def decoded(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """The messages of ``topic`` as ``(log time ns, message)``, in log-time order."""
        if topic not in self._decoded:
            out = []
            for ns, data in self.raw.get(topic, []):
                try:
                    msg = json.loads(data)
                except ValueError:
                    self.warnings.append(f"{self.path}: a message on {topic} is not valid JSON; skipped")
                    continue
                if isinstance(msg, dict):
                    out.append((ns, msg))
            self._decoded[topic] = out
        return self._decoded[topic]

    @property
    def messages(self) -> dict[str, list[tuple[int, dict[str, Any]]]]:
        """Every topic's decoded messages."""
        return {t: self.decoded(t) for t in self.raw}

    @property
    def spec_text(self) -> str | None:
        data = self.attachments.get("spec.stl")
        return None if data is None else data.decode("utf-8")

    @property
    def scenario(self) -> dict[str, Any]:
        data = self.attachments.get("scenario.json")
        return {} if data is None else json.loads(data)

    @property
    def is_stlc(self) -> bool:
        return "stlc" in self.metadata

    def episode_summaries(self) -> dict[int, dict[str, Any]]:
        """Episode id -> its summary message, for the episodes that were finished."""
        return {m["episode"]: m for _, m in self.decoded("/stlc/episode")}

    def steps(self, topic: str, episode: int) -> list[dict[str, Any]]:
        return sorted((m for _, m in self.decoded(topic) if m.get("episode") == episode),
                      key=lambda m: m["step"])


def mcap_error(message: str, path: str) -> StlTraceFileError:
    """An MCAP file that cannot be read as asked."""
    return StlTraceFileError(Diagnostic("mcap", message, path, 1, 1))


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Decode ``path``; a truncated or unfinished file gives what it holds and a warning."""
    source = os.fspath(path)
    if not Path(source).is_file():
        raise mcap_error("no such file" if not Path(source).exists() else "not a file", source)
    rec = Recording(source)
    channels: dict[int, Channel] = {}
    schema_records: dict[int, Schema] = {}
    skipped: set[str] = set()
    count = 0
    with open(source, "rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schema_records[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    schema = schema_records.get(record.schema_id)
                    parsed = None
                    if schema is not None and schema.encoding == "jsonschema":
                        try:
                            parsed = json.loads(schema.data)
                        except ValueError:
                            parsed = None
                    rec.schemas[record.topic] = (schema.name if schema else "", parsed)
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        continue
                    if channel.message_encoding != "json":
                        skipped.add(f"{channel.topic} ({channel.message_encoding})")
                        continue
                    rec.raw.setdefault(channel.topic, []).append((record.log_time, bytes(record.data)))
                    count += 1
                elif isinstance(record, Attachment):
                    rec.attachments[record.name] = bytes(record.data)
                elif isinstance(record, Metadata):
                    rec.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    rec.complete = True
        except McapError as exc:
            if count == 0 and not channels:
                raise mcap_error(f"not a readable MCAP file ({type(exc).__name__})", source) from None
            rec.warnings.append(f"{source}: the file is truncated (it ends inside a record); read the {count} "
                                "messages before the cut")
        except (struct.error, EOFError, ValueError) as exc:
            if count == 0 and not channels:
                raise mcap_error(f"not a readable MCAP file ({exc})", source) from None
            rec.warnings.append(f"{source}: the file is truncated or damaged ({exc}); read the {count} "
                                "messages before the damage")
        except Exception as exc:  # decompression errors of a cut chunk (zstandard, lz4)
            if count == 0 and not channels:
                raise mcap_error(f"not a readable MCAP file ({type(exc).__name__}: {exc})", source) from None
            rec.warnings.append(f"{source}: the last chunk cannot be decoded ({type(exc).__name__}); read the "
                                f"{count} messages before it")
    if not rec.complete and not any("truncated" in w or "damaged" in w or "decoded" in w for w in rec.warnings):
        rec.warnings.append(f"{source}: the file has no footer: the writer did not finish; read the {count} "
                            "messages it holds")
    if skipped:
        rec.warnings.append(f"{source}: skipped channels that are not JSON: {', '.join(sorted(skipped))}")
    for messages in rec.raw.values():
        messages.sort(key=lambda item: item[0])
    return rec


def flatten(message: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a JSON message by dotted path (``pose.position.x``)."""
    out: dict[str, float] = {}
    for key, value in message.items():
        name = f"{prefix}{key}"
        if isinstance(value, bool):
            continue
        if isinstance(value, (int, float)):
            out[name] = float(value)
        elif isinstance(value, dict):
            out.update(flatten(value, name + "."))
    return out


def _resolve_fields(available: list[str], wanted: list[str]) -> dict[str, str]:
    """Signal name -> field path: the exact field, else the unique field whose last part matches."""
    mapping: dict[str, str] = {}
    for name in wanted:
        if name in available:
            mapping[name] = name
            continue
        leaves = [f for f in available if f.rsplit(".", 1)[-1] == name]
        if len(leaves) == 1:
            mapping[name] = leaves[0]
    return mapping


def read_mcap_traces(path: str | os.PathLike[str], *, topic: str | None = None, episode: int | None = None,
                     signals: tuple[str, ...] | None = None) -> list[Trace]:
    """Traces of the signals in an MCAP file, one per episode.

    ``topic`` picks the channel; by default stlc's ``/stlc/state``, else the JSON topic whose
    messages carry the most of ``signals``. Messages with an ``episode`` field are grouped by it
    (stlc files: unfinished episodes are left out with a warning); ``episode`` keeps one.
    """
    rec = read_recording(path)
    source = rec.path
    if not rec.raw:
        raise mcap_error("the file holds no JSON messages", source)
    wanted = list(signals or ())

    def first_fields(t: str) -> list[str]:
        try:
            return sorted(flatten(json.loads(rec.raw[t][0][1])))
        except (ValueError, AttributeError):
            return []

    if topic is None:
        if STATE_TOPIC in rec.raw:
            topic = STATE_TOPIC
        else:
            def score(t: str) -> int:
                fields = first_fields(t)
                return len(_resolve_fields(fields, wanted)) if wanted else len(fields)
            topic = max(rec.raw, key=score)
    elif topic not in rec.raw:
        raise mcap_error(f"no JSON messages on topic '{topic}'; the file has: {', '.join(sorted(rec.raw))}",
                     source)
    messages = rec.decoded(topic)
    flat = [(ns, flatten(m), m.get("episode"), m.get("step")) for ns, m in messages]
    fields = sorted({f for _, fl, _, _ in flat for f in fl})
    resolved = _resolve_fields(fields, wanted) if wanted else {f: f for f in fields if f not in ("episode", "step")}
    missing = [n for n in wanted if n not in resolved]
    if missing:
        have = ", ".join(f for f in fields if not f.startswith("time.")) or "no numeric fields"
        others = {t: first_fields(t) for t in rec.raw if t != topic}
        hint = "".join(f"; topic '{t}' has: {', '.join(f)}" for t, f in others.items() if f)
        raise mcap_error(f"topic '{topic}' lacks the field(s) {', '.join(missing)} that the spec reads; its messages "
                     f"have: {have}{hint}", source)
    names = tuple(resolved)
    groups: dict[Any, list] = defaultdict(list)
    for item in flat:
        groups[item[2]].append(item)
    finished = rec.episode_summaries() if rec.is_stlc else None
    warnings = list(rec.warnings)
    if finished is not None:
        unfinished = [e for e in groups if e not in finished]
        if unfinished:
            warnings.append(f"{source}: episode(s) {', '.join(map(str, sorted(unfinished)))} did not finish and "
                            "are left out")
            for e in unfinished:
                del groups[e]
    if episode is not None:
        if episode not in groups:
            known = ", ".join(str(e) for e in sorted(k for k in groups if k is not None)) or "none"
            raise mcap_error(f"no episode {episode} on topic '{topic}' (episodes: {known})", source)
        groups = {episode: groups[episode]}
    traces = []
    for eid in sorted(groups, key=lambda e: (e is None, e)):
        items = sorted(groups[eid], key=lambda it: (it[3] if it[3] is not None else 0, it[0]))
        rows = []
        for ns, fl, _, step in items:
            absent = [n for n in names if resolved[n] not in fl]
            if absent:
                where = f"step {step}" if step is not None else f"time {ns / 1e9:g} s"
                raise mcap_error(f"topic '{topic}', {where}" + (f" of episode {eid}" if eid is not None else "")
                             + f": the message lacks {', '.join(absent)}", source)
            rows.append([fl[resolved[n]] for n in names])
        values = np.asarray(rows, dtype=np.float64)
        time = np.asarray([it[0] for it in items], dtype=np.float64) / 1e9
        label = None if eid is None else f"episode {eid}"
        traces.append(Trace(source, names, values, time, label, tuple(warnings)))
        warnings = []
    if not traces:
        raise mcap_error("no finished episode to read", source)
    return traces
