"""Signals from the topics of any MCAP file: bindings, streaming decode, zero-order-hold alignment.

A signal is read from one field of one topic. A **binding** names it: ``x=/robot/pose:pose.position.x``
(``--signal``), or ``signal x from "/robot/pose:pose.position.x"`` in the spec file. A signal
without one takes the unique numeric field, on any topic (or on ``topic`` when one is given),
whose path is the signal's name or ends in ``.name``; several such fields are an error that
lists them.

The file is read once, record by record (``mcapscan``, every checksum checked). A channel is
decoded only when its first message holds a field that some signal may read; of those messages
only the bound numbers and their time stamps are kept, so memory grows with the samples of the
signals, not with the file.

Alignment (zero-order hold): every signal keeps its last value until its next sample. The trace
starts at the first time at which every signal has a value, and has one sample at every time
stamp of any bound topic from then on (several at one time stamp: the last one read holds), or,
with ``rate``, one every ``1/rate`` seconds from that start to the last time stamp. Time comes
from the log time, the publish time, or the message's own ``header.stamp`` (ROS) or
``timestamp`` (Foxglove's protobuf schemas).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from array import array
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Schema

from ..errors import Diagnostic, StlTraceFileError, input_error
from ..bindings import TIME_SOURCES, Binding, FieldPath
from .cdr import Unreadable, field_reader
from .decoding import ENCODINGS, UndecodableMessage, decoder_factories, fast_getter, field_value, numeric_leaves
from .mcapscan import McapScan, NotMcap, TimeBeyondRange
from .trace import Trace, grid_count

__all__ = ["read_topics", "header_time", "TIME_SOURCES"]


def _error(message: str, path: str) -> StlTraceFileError:
    return StlTraceFileError(Diagnostic("mcap", message, path, 0, 0))  # a binary file: no line, no column


def _bound_error(binding: Binding, message: str) -> StlTraceFileError:
    """An error about a binding, located where it was given: the spec file's ``from`` (its line and
    column) or the ``--signal`` option; the message names the recording."""
    return StlTraceFileError(Diagnostic("mcap", message, binding.origin, binding.line, binding.column))


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.9g} s"


def header_time(message: Any) -> int | None:
    """The message's own time stamp in ns: ROS 2 ``header.stamp.sec/nanosec``, ROS 1
    ``header.stamp.secs/nsecs``, protobuf ``timestamp.seconds/nanos``, Foxglove JSON
    ``timestamp.sec/nsec``, a top-level ``stamp.sec/nanosec`` (rcl's messages without a header);
    None when it has none."""
    for outer, inner, whole, part in (("header", "stamp", "sec", "nanosec"), ("header", "stamp", "secs", "nsecs"),
                                      (None, "timestamp", "seconds", "nanos"), (None, "timestamp", "sec", "nsec"),
                                      (None, "stamp", "sec", "nanosec")):
        try:
            value = message
            for step in (outer, inner):
                if step is not None:
                    value = value[step] if isinstance(value, dict) else getattr(value, step)
            get = (lambda k: value[k]) if isinstance(value, dict) else (lambda k: getattr(value, k))
            seconds, nanos = get(whole), get(part)
        except (AttributeError, KeyError, TypeError):
            continue
        if isinstance(seconds, int) and isinstance(nanos, int):
            return seconds * 1_000_000_000 + nanos
    return None


@dataclass
class _Column:
    """One field of one channel that a signal may read, and its samples so far."""

    path: FieldPath
    get: Any
    values: array = field(default_factory=lambda: array("d"))
    broken: str | None = None  # the first message that lacked it: where and why


@dataclass
class _Channel:
    """What the read keeps of one channel."""

    topic: str
    encoding: str
    schema: str
    decode: Any = None
    problem: str | None = None  # why its messages are not read (no decoder, schema or first message broken)
    fields: dict[str, float] | None = None  # its first message's numeric fields
    arrays: dict[str, int] = field(default_factory=dict)
    columns: list[_Column] = field(default_factory=list)
    times: array = field(default_factory=lambda: array("q"))
    log_times: array = field(default_factory=lambda: array("q"))
    messages: int = 0
    cdr_schema: Schema | None = None  # a ROS 2 channel's schema: its bound fields may be read from the bytes
    fast: Any = None  # that reader (``cdr.field_reader``), once checked against the decoder on a message
    appends: list = field(default_factory=list)  # its columns' ``values.append``, in order


def _matches(path: str, name: str) -> bool:
    return path == name or path.endswith("." + name)


def _listing(ch: _Channel, limit: int = 12) -> str:
    """The numeric fields (and arrays) of a channel, for errors."""
    names = list(ch.fields or {}) + [f"{a}[0..{n - 1}]" for a, n in ch.arrays.items() if n]
    shown = ", ".join(names[:limit]) + (f", ... ({len(names)} in all)" if len(names) > limit else "")
    return shown or "no numeric fields"


def read_topics(path: str | os.PathLike[str], signals: tuple[str, ...], bindings: dict[str, Binding] | None = None,
                *, topic: str | None = None, time: str = "log", rate: float | None = None) -> Trace:
    """One trace of ``signals`` from the file's topics (the module docstring gives the rules)."""
    source = os.fspath(path)
    bindings = dict(bindings or {})
    if time not in TIME_SOURCES:
        raise ValueError(f"time must be one of {', '.join(TIME_SOURCES)}, not {time!r}")
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise input_error(f"--rate: expected a finite number of samples per second above 0, got {rate!r}", "--rate")
    if not os.path.isfile(source):
        raise _error("no such file" if not os.path.exists(source) else "not a file", source)
    unbound = [s for s in signals if s not in bindings]
    factories = decoder_factories()
    schemas: dict[int, Schema] = {}
    channels: dict[int, _Channel] = {}
    records: dict[int, Channel] = {}
    scan = McapScan(source)
    orphans = 0
    try:
        for record in scan.records():
            if type(record) is Message:
                ch = channels.get(record.channel_id)
                if ch is not None and ch.fast is not None and _fast_take(ch, record, time):
                    continue  # the common case, a ROS 2 message whose bound numbers are read from its bytes
                if ch is None:
                    if record.channel_id not in records:
                        orphans += 1
                        continue
                    ch = channels[record.channel_id] = _open(records[record.channel_id], schemas, factories)
                if ch.problem is not None or (ch.fields is not None and not ch.columns):
                    ch.messages += 1
                    continue
                _take(ch, record, time, bindings, unbound, topic, source)
            elif isinstance(record, Channel):
                records[record.id] = record
            elif isinstance(record, Schema):
                schemas[record.id] = record
    except NotMcap as exc:
        raise _error(f"not a readable MCAP file: {exc}", source) from None
    except TimeBeyondRange as exc:
        raise _error(str(exc), source) from None
    except OSError as exc:
        raise _error(f"cannot read the file: {exc.strerror or exc}", source) from None
    warnings = list(scan.notes)  # each names the file already
    if orphans:
        warnings.append(f"{source}: {orphans} messages belong to channels the file never defines; left out")
    for record in records.values():  # channels without messages still name their topic in errors
        channels.setdefault(record.id, _Channel(record.topic, record.message_encoding, ""))
    try:
        columns = _resolve(source, signals, bindings, unbound, topic, channels)
    except StlTraceFileError as exc:  # what the damage took may be what is missing: say so
        d = exc.diagnostics[0]  # at the binding it is about (the spec file, --signal), else the file
        raise StlTraceFileError(Diagnostic("mcap", _with_damage(d.message, scan), d.file, d.line, d.column)) from None
    series = {}
    for name, pieces in columns.items():
        arrays = []
        for ch, col in pieces:
            if col.broken is not None:
                raise _error(f"signal '{name}' ({ch.topic}:{col.path.text}): {col.broken}", source)
            n = len(col.values)  # views of the read buffers, not copies: the read is over
            arrays.append((np.frombuffer(ch.times, dtype=np.int64)[:n], np.frombuffer(ch.log_times, dtype=np.int64)[:n],
                           np.frombuffer(col.values, dtype=np.float64)))
        merged = arrays[0] if len(arrays) == 1 else tuple(np.concatenate(a) for a in zip(*arrays))
        series[name] = (pieces[0][0], pieces[0][1], *merged)
    used = {id(ch) for pieces in columns.values() for ch, _ in pieces}
    used_ids = {cid for cid, ch in channels.items() if id(ch) in used}
    cut = None
    for damage in scan.damage:
        if damage.cut:
            warnings.append(f"{source}: {damage.text()}; read what came before it")
        elif damage.start_ns is not None and (damage.channels is None or damage.channels & used_ids):
            cut = damage.start_ns if cut is None else min(cut, damage.start_ns)
            warnings.append(f"{source}: {damage.text()}; the signals are read up to log time "
                            f"{_seconds(damage.start_ns)}, where it begins")
        elif damage.start_ns is None:
            warnings.append(f"{source}: {damage.text()}; left out")
    if not scan.complete and not any(d.cut for d in scan.damage):
        warnings.append(f"{source}: the file has no footer: the writer did not finish; read the messages it holds")
    for name, (ch, col, times, logs, values) in list(series.items()):
        if cut is not None:
            keep = logs < cut
            times, values = times[keep], values[keep]
        if times.size == 0:
            raise _error(f"signal '{name}' ({ch.topic}:{col.path.text}) has no sample before the damaged part of "
                         "the file" if cut is not None else _with_damage(f"topic '{ch.topic}' has no messages", scan),
                         source)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            k = int(bad[0])
            raise _error(f"signal '{name}' ({ch.topic}:{col.path.text}) is {values[k]} at {time} time "
                         f"{_seconds(int(times[k]))} (message {k + 1} of the topic); only finite numbers can be "
                         "checked", source)
        order = np.argsort(times, kind="stable")
        if np.any(order != np.arange(order.size)):
            times, values = times[order], values[order]
        series[name] = (ch, col, times, logs, values)
    return _align(source, series, signals, rate, time, warnings)


def _with_damage(message: str, scan: McapScan) -> str:
    """``message`` with the file's damage, where it has some (the records it cost may be the ones missing)."""
    if not scan.damage:
        return message
    return f"{message}. The file is damaged: {scan.damage[0].text()}; what it lost may be why"


def _open(record: Channel, schemas: dict[int, Schema], factories) -> _Channel:
    """A channel's decoder, or the reason it has none."""
    schema = schemas.get(record.schema_id) if record.schema_id else None
    ch = _Channel(record.topic, record.message_encoding, schema.name if schema else "")
    if record.schema_id and schema is None:
        ch.problem = f"its schema (id {record.schema_id}) is not in the file"
        return ch
    for factory in factories:
        said = io.StringIO()
        try:
            with contextlib.redirect_stderr(said):  # the ROS 2 schema parser prints "Error with: ..." lines
                decode = factory.decoder_for(record.message_encoding, schema)
        except Exception as exc:  # a schema the library cannot parse: only this channel is unreadable
            detail = " ".join(said.getvalue().split())
            ch.problem = f"its schema '{ch.schema}' cannot be read ({exc}{'; ' + detail if detail else ''})"
            return ch
        if decode is not None:
            ch.decode = decode
            if record.message_encoding == "cdr" and schema is not None and schema.encoding == "ros2msg":
                ch.cdr_schema = schema
            return ch
    ch.problem = (f"stlc cannot decode its encoding '{record.message_encoding}'"
                  + (f" with a '{schema.encoding}' schema" if schema is not None else "")
                  + f" (it reads {', '.join(ENCODINGS)})")
    return ch


def _decode(ch: _Channel, record: Message) -> Any:
    try:
        return ch.decode(bytes(record.data))
    except UndecodableMessage as exc:
        return _Undecodable(str(exc))
    except Exception as exc:  # the decoders raise many kinds on bad bytes (RecursionError: deep JSON)
        return _Undecodable(f"{type(exc).__name__}: {exc}")


@dataclass(frozen=True)
class _Undecodable:
    reason: str


def _take(ch: _Channel, record: Message, time: str, bindings: dict[str, Binding], unbound: list[str],
          topic: str | None, source: str) -> None:
    """Decode one message of a channel that may hold signals and keep the numbers that may be read
    (``read_topics`` reads them straight from the bytes where the channel's CDR reader is checked:
    ``_fast_take``)."""
    message = _decode(ch, record)
    at = f"log time {_seconds(record.log_time)}"
    if isinstance(message, _Undecodable) or message is None:
        why = message.reason if isinstance(message, _Undecodable) else "not valid JSON"
        if ch.fields is None:
            ch.problem = f"its first message ({at}) cannot be decoded: {why}"
            return
        # A later message that does not decode: an error if a signal reads this channel, else nothing.
        for col in ch.columns:
            col.broken = col.broken or (f"message {ch.messages + 1} of the topic ({at}) cannot be decoded as "
                                        f"'{ch.schema or ch.encoding}': {why}")
        ch.problem = f"its message at {at} cannot be decoded: {why}"
        return
    if ch.fields is None:  # the first message: which of its fields may be read
        ch.fields, ch.arrays = numeric_leaves(message)
        wanted: list[FieldPath] = []
        for b in bindings.values():
            if b.topic == ch.topic and b.path is not None:
                wanted.append(b.path)
            elif b.topic == ch.topic:
                wanted.extend(FieldPath.parse(p) for p in ch.fields if _matches(p, b.signal))
        if topic is None or topic == ch.topic:
            wanted.extend(FieldPath.parse(p) for p in ch.fields for s in unbound if _matches(p, s))
        seen: set[str] = set()
        for p in wanted:
            if p.text not in seen:
                seen.add(p.text)
                ch.columns.append(_Column(p, fast_getter(p)))
        if not ch.columns:
            ch.messages += 1
            return
    if time == "log":
        stamp = record.log_time
    elif time == "publish":
        stamp = record.publish_time
    else:
        stamp = header_time(message)
        if stamp is None:
            raise _error(f"topic '{ch.topic}': the message at {at} has no time stamp of its own (header.stamp or "
                         "timestamp); use --time log or --time publish", source)
    k = ch.messages
    ch.messages += 1
    ch.times.append(stamp)
    ch.log_times.append(record.log_time)
    for col in ch.columns:
        if col.broken is not None:
            continue
        try:
            value = col.get(message)
            if type(value) is not float and type(value) is not int:
                value = field_value(message, col.path)
        except (KeyError, AttributeError, IndexError, TypeError):
            try:
                value = field_value(message, col.path)
            except KeyError as exc:
                col.broken = f"message {k + 1} of the topic ({at}): {exc.args[0]}"
                continue
        if type(value) is not float:
            try:
                value = float(value)
            except OverflowError:  # an integer beyond float range: refused as not finite below
                value = math.inf if value > 0 else -math.inf
        col.values.append(value)
    if ch.cdr_schema is not None and time != "header":
        ch.fast = _checked_reader(ch, record)
        ch.appends = [c.values.append for c in ch.columns]
        ch.cdr_schema = None  # tried once


def _checked_reader(ch: _Channel, record: Message) -> Any:
    """The channel's CDR field reader where it reads this message's numbers exactly as the decoder
    did (else None: the decoder reads every message)."""
    try:
        read = field_reader(ch.cdr_schema.name, ch.cdr_schema.data.decode("utf-8"), [c.path for c in ch.columns])
        got = read(record.data)
    except (Unreadable, UnicodeDecodeError, KeyError, ValueError):
        return None
    want = tuple(c.values[-1] if len(c.values) == ch.messages else None for c in ch.columns)
    same = all(w is not None and (g == w or (g != g and w != w)) for g, w in zip(got, want))
    return read if same and not any(c.broken for c in ch.columns) else None


def _fast_take(ch: _Channel, record: Message, time: str) -> bool:
    """One message's bound numbers by the channel's CDR reader; False where it cannot follow the
    bytes (then the decoder reads this message, and says what is wrong with it)."""
    try:
        values = ch.fast(record.data)
    except Unreadable:
        return False
    ch.messages += 1
    ch.times.append(record.log_time if time == "log" else record.publish_time)
    ch.log_times.append(record.log_time)
    for append, value in zip(ch.appends, values):
        append(value)
    return True


def _candidates(channels: dict[int, _Channel], name: str, topic: str | None) -> list[tuple[_Channel, str]]:
    """The (channel, field) pairs a signal without a binding may read."""
    return [(ch, p) for ch in channels.values() if ch.fields and (topic is None or ch.topic == topic)
            for p in ch.fields if _matches(p, name)]


def _resolve(source: str, signals: tuple[str, ...], bindings: dict[str, Binding], unbound: list[str],
             topic: str | None, channels: dict[int, _Channel]) -> dict[str, list[tuple[_Channel, _Column]]]:
    """Each signal's column in every channel of its topic that holds it (a topic recorded from
    several publishers has a channel for each), or an error that says what is missing or ambiguous."""
    topics: dict[str, list[_Channel]] = {}
    for ch in channels.values():
        topics.setdefault(ch.topic, []).append(ch)

    def inventory(only: str | None = None) -> str:
        parts = []
        for t, chs in sorted(topics.items()):
            if only is not None and t != only:
                continue
            ch = next((c for c in chs if c.fields is not None), chs[0])
            if ch.problem:
                parts.append(f"{t} (not read: {ch.problem})")
            elif ch.fields is None:
                parts.append(f"{t} (no messages)")
            else:
                parts.append(f"{t} ({ch.schema or ch.encoding}): {_listing(ch)}")
        return "; ".join(parts) or "no topics"

    def column(ch: _Channel, path: str) -> _Column:
        return next(c for c in ch.columns if c.path.text == path)

    def parts(name_of_topic: str, path: str) -> list[tuple[_Channel, _Column]]:
        return [(c, column(c, path)) for c in topics[name_of_topic]
                if c.fields is not None and any(col.path.text == path for col in c.columns)]

    if topic is not None and topic not in topics:
        raise _error(f"no topic '{topic}' in the file; it has: {inventory()}", source)
    out: dict[str, list[tuple[_Channel, _Column]]] = {}
    for name in signals:
        b = bindings.get(name)
        if b is not None:
            where = f"signal '{name}' is bound to {b.text()}" + (" (--signal)" if b.origin == "--signal" else "")
            if b.topic not in topics:
                raise _bound_error(b, f"{where}, but {source} has no topic '{b.topic}'; it has: {inventory()}")
            chs = topics[b.topic]
            readable = [c for c in chs if c.fields is not None]
            if not readable:
                why = chs[0].problem or "it has no messages"
                raise _bound_error(b, f"{where}, but in {source} topic '{b.topic}' cannot be read: {why}")
            if b.path is not None:
                pieces = parts(b.topic, b.path.text)
                if not any(col.values for _, col in pieces):
                    ch, col = pieces[0]
                    raise _bound_error(b, f"{where}, but in {source} its messages have no number at {b.path.text} "
                                 f"({(col.broken or 'no value').split(': ', 1)[-1]}); topic '{b.topic}' has: "
                                 f"{_listing(ch)}")
                out[name] = pieces
                continue
            found = list(dict.fromkeys(p for c in readable for p in (c.fields or {}) if _matches(p, name)))
            pairs = [(b.topic, p) for p in found]
        else:
            pairs = list(dict.fromkeys((ch.topic, p) for ch, p in _candidates(channels, name, topic)))
            found = [f"{t}:{p}" for t, p in pairs]
            where = f"signal '{name}'"
        if len(found) == 1:
            out[name] = parts(*pairs[0])
            continue
        hint = (f"bind it with --signal {name}=TOPIC:FIELD.PATH, or in the spec file: "
                f"signal {name} from \"TOPIC:FIELD.PATH\"")
        def fail(message: str) -> StlTraceFileError:  # at the binding where there is one, else at the file
            return _error(message, source) if b is None else _bound_error(b, message)

        if found:
            of = f" of {source}" if b is not None else ""  # an error at the binding names the recording
            raise fail(f"{where} matches {len(found)} fields{of}: {', '.join(found)}; {hint}")
        scope = b.topic if b is not None else topic
        raise fail(f"{where}: no numeric field named '{name}' on "
                   f"{f'topic {scope!r}' if scope else 'any topic'}; {hint}. The file has: {inventory()}")
    return out


def _align(source: str, series: dict, signals: tuple[str, ...], rate: float | None, time: str,
           warnings: list[str]) -> Trace:
    """The signals on one time line by zero-order hold (the module docstring gives the rule)."""
    firsts = {name: int(s[2][0]) for name, s in series.items()}
    start = max(firsts.values())
    end = max(int(s[2][-1]) for s in series.values())
    if len({ch.topic for ch, *_ in series.values()}) > 1 and len(set(firsts.values())) > 1:
        late = max(firsts, key=firsts.get)
        warnings.append(f"{source}: the trace starts at {time} time {_seconds(start)}, when every signal has a "
                        f"value (the last to begin is '{late}' from {series[late][0].topic}); earlier samples are "
                        "not checked")
    if rate is not None:
        step = 1e9 / rate
        try:
            count = grid_count((end - start) / step)
        except ValueError as exc:
            raise _error(f"--rate {rate:g} over the {(end - start) / 1e9:g} s the signals span gives {exc}", source) from None
        timeline = start + np.round(np.arange(count) * step).astype(np.int64)
    else:
        stamps = np.concatenate([s[2] for s in series.values()])
        timeline = np.unique(stamps[stamps >= start])
    values = np.empty((timeline.size, len(signals)), dtype=np.float64)
    for j, name in enumerate(signals):
        _, _, times, _, vals = series[name]
        values[:, j] = vals[np.searchsorted(times, timeline, side="right") - 1]
    # seconds from the trace's start, from integer nanoseconds: exact steps whatever the epoch (absolute
    # float seconds near 1.7e9 s keep only ~2.4e-7 s)
    return Trace(source, tuple(signals), values, (timeline - timeline[0]).astype(np.float64) / 1e9, None,
                 tuple(warnings), start_ns=int(timeline[0]))
