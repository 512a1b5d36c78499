"""Reading MCAP files: stlc's own recorded episodes, and signals from the topics of any other file.

``read_mcap_traces`` reads stlc's recordings (and JSON files whose signals lie on one topic) by
episode, here; everything else (ROS 2, protobuf, ROS 1, signals on several topics, bindings)
goes to ``topics.read_topics``.

The records come from ``mcapscan``, which checks every checksum: a file cut short (a killed run, a
partial copy) is read up to its last whole record, and a damaged chunk or attachment is left out;
each with a warning that names it. An episode (or the part of a trace) whose messages a damaged
chunk may have held is left out too, so damage never changes a verdict silently. Messages of JSON
channels are decoded; other encodings are skipped with a note.
"""

from __future__ import annotations

import bisect
import json
import math
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from ..errors import Diagnostic, StlTraceFileError
from .decoding import load_json
from .mcapscan import Damage, McapScan, NotMcap, TimeBeyondRange
from ..bindings import Binding
from .topics import read_topics
from .trace import Trace

__all__ = ["Recording", "read_recording", "read_mcap_traces", "flatten", "mcap_error", "STATE_TOPIC"]

STATE_TOPIC = "/stlc/state"
CONTROL_TOPIC = "/stlc/control"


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
    damage: list[Damage] = field(default_factory=list)  # parts that failed their checks (their messages lost)
    channel_ids: dict[str, set[int]] = field(default_factory=dict)  # topic -> its channel ids
    mixed: set[str] = field(default_factory=set)  # topics with a channel that is not JSON
    undecodable: dict[str, str] = field(default_factory=dict)  # topic -> its first message that does not decode
    _decoded: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict, repr=False)

    def decoded(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """The messages of ``topic`` as ``(log time ns, message)``, in log-time order."""
        if topic not in self._decoded:
            out = []
            for number, (ns, data) in enumerate(self.raw.get(topic, []), 1):
                msg, why = load_json(data)
                if why is not None:  # the same rule as the topic reader's: an error where it is read
                    self.undecodable.setdefault(topic, f"message {number} of topic '{topic}' (log time "
                                                       f"{ns / 1e9:.9g} s) cannot be decoded: {why}")
                    continue
                if isinstance(msg, dict):
                    out.append((ns, msg))
            self._decoded[topic] = out
        return self._decoded[topic]

    @property
    def messages(self) -> dict[str, list[tuple[int, dict[str, Any]]]]:
        """Every topic's decoded messages (a message that does not decode: left out, with a warning)."""
        out = {t: self.decoded(t) for t in self.raw}
        self.warnings.extend(f"{self.path}: {why}; left out" for why in self.undecodable.values()
                             if f"{self.path}: {why}; left out" not in self.warnings)
        return out

    @property
    def spec_text(self) -> str | None:
        data = self.attachments.get("spec.stl")
        return None if data is None else data.decode("utf-8", errors="replace")

    @property
    def scenario(self) -> dict[str, Any]:
        data = self.attachments.get("scenario.json")
        return {} if data is None else json.loads(data)

    @property
    def is_stlc(self) -> bool:
        return "stlc" in self.metadata

    def episode_summaries(self) -> dict[int, dict[str, Any]]:
        """Episode id -> its summary message, for the episodes that were finished."""
        return {m["episode"]: m for _, m in self.decoded("/stlc/episode") if _integer(m.get("episode"))}

    def steps(self, topic: str, episode: int) -> list[dict[str, Any]]:
        """The messages of ``episode`` on ``topic`` that carry a step number, in step order."""
        return sorted((m for _, m in self.decoded(topic) if m.get("episode") == episode and _integer(m.get("step"))),
                      key=lambda m: m["step"])


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _order(episode: int | str | None) -> tuple:
    """Episodes in order: numbers, then names, then the messages without an episode."""
    return (2, 0, "") if episode is None else (0, episode, "") if _integer(episode) else (1, 0, str(episode))


def _group_key(value: Any) -> int | str | None:
    """An ``episode`` field as a group: integers and strings; anything else is no episode."""
    return value if _integer(value) or isinstance(value, str) else None


def mcap_error(message: str, path: str) -> StlTraceFileError:
    """An MCAP file that cannot be read as asked."""
    return StlTraceFileError(Diagnostic("mcap", message, path, 0, 0))  # a binary file: no line, no column


def _file_error(rec: Recording, message: str) -> StlTraceFileError:
    """``message`` about ``rec``'s file, with its damage named: a damaged file says so in its errors."""
    damage = "".join(f"; {d.text()}" for d in rec.damage)
    return mcap_error(message + (f" (the file is damaged{damage})" if damage else ""), rec.path)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Decode ``path`` with every checksum checked (``mcapscan``): a truncated or unfinished file
    gives what it holds, a damaged chunk or attachment is left out; each with a warning that names it."""
    source = os.fspath(path)
    if not Path(source).is_file():
        raise mcap_error("no such file" if not Path(source).exists() else "not a file", source)
    rec = Recording(source)
    channels: dict[int, Channel] = {}
    schema_records: dict[int, Schema] = {}
    skipped: set[str] = set()
    orphans = 0  # messages of channels never defined (their definition was in a damaged chunk)
    scan = McapScan(source)
    try:
        for record in scan.records():
            if isinstance(record, Schema):
                schema_records[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                rec.channel_ids.setdefault(record.topic, set()).add(record.id)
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
                    orphans += 1
                    continue
                if channel.message_encoding != "json":
                    skipped.add(f"{channel.topic} ({channel.message_encoding})")
                    rec.mixed.add(channel.topic)
                    continue
                rec.raw.setdefault(channel.topic, []).append((record.log_time, bytes(record.data)))
            elif isinstance(record, Attachment):
                rec.attachments[record.name] = bytes(record.data)
            elif isinstance(record, Metadata):
                rec.metadata[record.name] = dict(record.metadata)
    except NotMcap as exc:
        raise mcap_error(f"not a readable MCAP file: {exc}", source) from None
    except TimeBeyondRange as exc:
        raise mcap_error(str(exc), source) from None
    except OSError as exc:
        raise mcap_error(f"cannot read the file: {exc.strerror or exc}", source) from None
    count = sum(len(m) for m in rec.raw.values())
    rec.complete = scan.complete
    rec.damage = list(scan.damage)
    for damage in scan.damage:
        if damage.cut:
            if scan.messages == 0 and not channels:
                raise mcap_error(f"not a readable MCAP file: {damage.text()}", source)
            rec.warnings.append(f"{source}: {damage.text()}; read the {count} messages before it")
        elif damage.start_ns is not None:
            rec.warnings.append(f"{source}: {damage.text()}; the messages in it are left out")
        else:
            rec.warnings.append(f"{source}: {damage.text()}; left out")
    rec.warnings.extend(scan.notes)
    if not rec.complete and not any(d.cut for d in scan.damage):
        rec.warnings.append(f"{source}: the file has no footer: the writer did not finish; read the {count} "
                            "messages it holds")
    if orphans:
        rec.warnings.append(f"{source}: {orphans} messages belong to channels the file never defines"
                            + (" (their definitions were in a damaged part)" if rec.damage else "") + "; left out")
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
            try:
                out[name] = float(value)
            except OverflowError:  # an integer beyond float range: refused as not finite by the reader
                out[name] = math.inf if value > 0 else -math.inf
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


def _spans(rec: Recording, groups: dict[Any, list], finished: dict[int, dict[str, Any]] | None
           ) -> dict[Any, tuple[float, float]]:
    """Each group's log-time span, widened to what a damaged chunk may have taken from it.

    A finished stlc episode knows its span: its summary's time, ``steps`` steps of the file's dt
    before it. Any other group reaches back to the previous group's last message and on to the
    next one's first (the first from time 0, the last to the end), since what was lost at its
    edges cannot be told apart from what it kept.
    """
    try:
        dt_ns = float(rec.metadata.get("stlc", {}).get("dt", "nan")) * 1e9
    except ValueError:
        dt_ns = math.nan
    known: dict[Any, tuple[float, float]] = {}
    if finished is not None and math.isfinite(dt_ns) and dt_ns > 0:
        for ns, m in rec.decoded("/stlc/episode"):
            eid, steps = m.get("episode"), m.get("steps")
            if eid in groups and _integer(steps) and steps >= 0:
                known[eid] = (ns - steps * dt_ns - 1, ns)
    extent = {e: (min(it[0] for it in items), max(it[0] for it in items)) for e, items in groups.items()}
    extent = {e: (min(lo, known[e][0]), max(hi, known[e][1])) if e in known else (lo, hi)
              for e, (lo, hi) in extent.items()}
    order = sorted(extent, key=lambda e: extent[e])
    spans = {}
    for i, eid in enumerate(order):
        if eid in known:
            spans[eid] = extent[eid]
        else:
            first = extent[order[i - 1]][1] + 1 if i > 0 else 0.0
            last = extent[order[i + 1]][0] - 1 if i + 1 < len(order) else math.inf
            spans[eid] = (min(first, extent[eid][0]), max(last, extent[eid][1]))
    return spans


def read_mcap_traces(path: str | os.PathLike[str], *, topic: str | None = None, episode: int | None = None,
                     signals: tuple[str, ...] | None = None, bindings: dict[str, Binding] | None = None,
                     time: str | None = None, rate: float | None = None) -> list[Trace]:
    """Traces of the signals in an MCAP file: one per episode of an stlc recording, else one.

    stlc's own recordings, and files whose JSON messages on one topic carry every signal, are
    read by episode: ``topic`` picks the channel (by default stlc's ``/stlc/state``, else the JSON
    topic whose messages carry the most of ``signals``); messages with an ``episode`` field are
    grouped by it (stlc files: unfinished episodes are left out with a warning); ``episode``
    keeps one. Any other file, and any read with ``bindings``, ``time`` or ``rate``, goes through
    ``topics.read_topics``: every encoding stlc decodes, signals bound to fields of several
    topics, aligned by zero-order hold.
    """
    wanted = list(signals or ())
    source = os.fspath(path)
    given = [o for o, v in (("--signal", any(b.origin == "--signal" for b in (bindings or {}).values())),
                            ("--time", time is not None), ("--rate", rate is not None)) if v]
    if bindings and _stlc_summary(source):
        if given:  # an stlc recording's episodes are read by episode, from /stlc/state's named fields
            raise mcap_error(f"{' and '.join(given)} {'is' if len(given) == 1 else 'are'} for other tools' "
                             "recordings; this is an stlc recording, whose episodes are checked from /stlc/state by "
                             "signal name (drop it)", source)
        bindings = None  # a spec's 'from' bindings are for other tools' recordings
    if bindings or time is not None or rate is not None:
        if episode is not None:
            raise mcap_error("--episode picks an episode of an stlc recording; it cannot be combined with signal "
                             "bindings, --time or --rate", source)
        return [read_topics(source, tuple(wanted), bindings, topic=topic, time=time or "log", rate=rate)]
    rec = read_recording(path)
    if not rec.is_stlc and episode is None and not _one_json_topic(rec, topic, wanted):
        return [read_topics(source, tuple(wanted), topic=topic)]
    if not rec.raw:
        raise _file_error(rec, "the file holds no JSON messages")
    return _episode_traces(rec, topic, episode, wanted)


def _stlc_summary(path: str) -> bool:
    """Whether the file's summary names stlc's metadata record (an stlc recording); False when it
    has no readable summary (the full read then decides)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # no summary, damage, not MCAP: the readers report it
        return False
    return summary is not None and any(m.name == "stlc" for m in summary.metadata_indexes)


def _first_fields(rec: Recording, topic: str) -> list[str] | None:
    """The numeric fields of the topic's first message (None where it does not decode to an object)."""
    message, _ = load_json(rec.raw[topic][0][1])
    try:
        return sorted(flatten(message)) if isinstance(message, dict) else None
    except RecursionError:  # decoded at the edge of the stack: too deep to walk
        return None


def _one_json_topic(rec: Recording, topic: str | None, wanted: list[str]) -> bool:
    """Whether one JSON topic (``topic``, when given) carries every wanted signal in its first message."""
    for t, messages in rec.raw.items():
        if (topic is not None and t != topic) or t in rec.mixed:  # a topic of several encodings: read them all
            continue
        fields = _first_fields(rec, t)
        if fields is not None and len(_resolve_fields(fields, wanted)) == len(wanted):
            return True
    return False


def _applied_controls(rec: Recording, topic: str, names: list[str]) -> dict[str, dict[Any, list[tuple[int, float]]]]:
    """For an stlc recording read from /stlc/state: the signals among ``names`` that are controls
    (``applied.NAME`` on /stlc/control), as ``{name: {episode: [(step, value), ...]}}``, sorted by
    step; empty otherwise. A control is a signal under a zero-order hold: the sample at step k is
    the control applied from k on, and the last state (no control after it) holds the last one."""
    if not names or not rec.is_stlc or topic != STATE_TOPIC or CONTROL_TOPIC not in rec.raw:
        return {}
    out: dict[str, dict[Any, list[tuple[int, float]]]] = {}
    for _, message in rec.decoded(CONTROL_TOPIC):
        flat = flatten(message)
        step = message.get("step")
        if not _integer(step):
            continue
        for n in names:
            if f"applied.{n}" in flat:
                out.setdefault(n, defaultdict(list))[_group_key(message.get("episode"))].append(
                    (int(step), flat[f"applied.{n}"]))
    for per_episode in out.values():
        for values in per_episode.values():
            values.sort()
    return out


def _held_at(held: dict[str, dict[Any, list[tuple[int, float]]]], episode: Any, step: int | None) -> dict[str, float]:
    """The applied controls in force at ``step`` of ``episode`` (the last at or before it)."""
    out = {}
    if step is None:
        return out
    for n, per_episode in held.items():
        values = per_episode.get(episode, [])
        i = bisect.bisect_right(values, (step, math.inf))  # sorted by step: the last at or before it
        if i:
            out[f"applied.{n}"] = values[i - 1][1]
    return out


def _episode_traces(rec: Recording, topic: str | None, episode: int | None, wanted: list[str]) -> list[Trace]:
    """The traces of ``rec`` by episode (``read_mcap_traces`` gives the rules)."""
    source = rec.path

    def first_fields(t: str) -> list[str]:
        return _first_fields(rec, t) or []

    if topic is None:
        if STATE_TOPIC in rec.raw:
            topic = STATE_TOPIC
        else:
            def score(t: str) -> int:
                fields = first_fields(t)
                return len(_resolve_fields(fields, wanted)) if wanted else len(fields)
            topic = max(rec.raw, key=score)
    elif topic not in rec.raw:
        raise _file_error(rec, f"no JSON messages on topic '{topic}'; the file has: {', '.join(sorted(rec.raw))}")
    messages = rec.decoded(topic)
    if topic in rec.undecodable:
        raise _file_error(rec, rec.undecodable[topic])
    flat = [(ns, flatten(m), _group_key(m.get("episode")), m.get("step") if _integer(m.get("step")) else None)
            for ns, m in messages]
    fields = sorted({f for _, fl, _, _ in flat for f in fl})
    resolved = _resolve_fields(fields, wanted) if wanted else {f: f for f in fields if f not in ("episode", "step")}
    missing = [n for n in wanted if n not in resolved]
    held = _applied_controls(rec, topic, missing)  # a spec on inputs: stlc's applied controls, held
    missing = [n for n in missing if n not in held]
    if missing:
        have = ", ".join(f for f in fields if not f.startswith("time.")) or "no numeric fields"
        others = {t: first_fields(t) for t in rec.raw if t != topic}
        hint = "".join(f"; topic '{t}' has: {', '.join(f)}" for t, f in others.items() if f)
        raise _file_error(rec, f"topic '{topic}' lacks the field(s) {', '.join(missing)} that the spec reads; "
                               f"its messages have: {have}{hint}")
    resolved.update({n: f"applied.{n}" for n in held})
    names = tuple(n for n in (wanted or resolved) if n in resolved)
    groups: dict[Any, list] = defaultdict(list)
    for item in flat:
        groups[item[2]].append(item)
    finished = rec.episode_summaries() if rec.is_stlc else None
    warnings = list(rec.warnings)
    if finished is not None:
        unfinished = [e for e in groups if e not in finished]
        if unfinished:
            listed = ", ".join(map(str, sorted(unfinished, key=_order)))
            warnings.append(f"{source}: episode(s) {listed} did not finish and are left out")
            for e in unfinished:
                del groups[e]
    lost = [d for d in rec.damage if d.start_ns is not None and not d.cut]
    if lost:
        read = set().union(*(rec.channel_ids.get(t, set()) for t in (topic, "/stlc/episode")))
        touched = []
        spans = _spans(rec, groups, finished)
        for d in lost:
            if (d.channels is None or d.channels & read) and not any(d.covers(*span) for span in spans.values()):
                until = "on" if d.end_ns is None else f"to {d.end_ns / 1e9:g} s"
                warnings.append(f"{source}: {d.what} held no message of an episode that was read: the episodes "
                                f"recorded from log time {d.start_ns / 1e9:g} s {until} are missing")
        for eid, (first, last) in spans.items():
            hits = [d for d in lost if d.covers(first, last, read)]
            if not hits:
                continue
            if eid is None:  # one trace without episodes: keep it up to the first damaged chunk it meets
                cut = min(d.start_ns for d in hits)
                kept = [it for it in groups[eid] if it[0] < cut]
                if not kept:
                    raise _file_error(rec, f"topic '{topic}': its first messages were in a damaged chunk; "
                                           "nothing is left to check")
                groups[eid] = kept
                warnings.append(f"{source}: topic '{topic}' is read up to log time {cut / 1e9:g} s, where a "
                                "damaged chunk begins")
            else:
                touched.append(eid)
                del groups[eid]
        if touched:
            warnings.append(f"{source}: episode(s) {', '.join(map(str, sorted(touched, key=_order)))} had messages "
                            "in a damaged chunk and are left out")
    if episode is not None:
        if episode not in groups:
            known = ", ".join(str(e) for e in sorted((k for k in groups if k is not None), key=_order)) or "none"
            raise _file_error(rec, f"no episode {episode} on topic '{topic}' (episodes: {known})")
        groups = {episode: groups[episode]}
    traces = []
    for eid in sorted(groups, key=_order):
        items = sorted(groups[eid], key=lambda it: (it[3] if it[3] is not None else 0, it[0]))
        rows = []
        for ns, fl, _, step in items:
            where = f"step {step}" if step is not None else f"time {ns / 1e9:g} s"
            where = f"topic '{topic}', {where}" + (f" of episode {eid}" if eid is not None else "")
            if held:
                fl = {**fl, **_held_at(held, eid, step)}
            absent = [n for n in names if resolved[n] not in fl]
            if absent:
                raise _file_error(rec, f"{where}: the message lacks a number for {', '.join(absent)}")
            row = [fl[resolved[n]] for n in names]
            bad = [f"{n} is {v}" for n, v in zip(names, row) if not math.isfinite(v)]
            if bad:
                raise _file_error(rec, f"{where}: {', '.join(bad)}; only finite numbers can be checked")
            rows.append(row)
        values = np.asarray(rows, dtype=np.float64)
        stamps = np.asarray([it[0] for it in items], dtype=np.int64)
        time = (stamps - stamps[0]).astype(np.float64) / 1e9  # from the start, exact (``topics._align``)
        label = None if eid is None else f"episode {eid}"
        traces.append(Trace(source, names, values, time, label, tuple(warnings), start_ns=int(stamps[0])))
        warnings = []
    if not traces:
        raise _file_error(rec, "no finished episode to read")
    return traces
