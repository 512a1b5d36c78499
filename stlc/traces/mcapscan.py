"""Walking an MCAP file's records with every checksum checked, so that damage is found and named.

MCAP protects its parts with CRC-32s: each chunk's uncompressed records, each attachment, the
summary section (in the footer) and the whole data section (in the data-end record). The mcap
library's readers skip them by default and give up at the first damaged record, so a flipped
byte either changes the data silently or makes the whole file unreadable. This walk:

- reads a file with a sound summary by its index: every chunk, attachment and metadata record at
  the offset the index gives, each checked on its own, so one damaged chunk is reported (with its
  number, byte offset and log-time range from the checksummed index) and the others still read;
- reads a file without a summary (a run that was killed, a writer without an index, a damaged
  summary) from the start, record by record: a chunk whose checksum fails is skipped and reported,
  and at a record whose framing is broken the walk stops, as at a cut, with what came before;
- checks the data section's checksum, which covers the records no index names.

Records are yielded as they are read, one chunk at a time, so memory stays that of one chunk
whatever the file's size (messages outside chunks, which no index names, are read after the
indexed ones by a walk from the start).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Message,
                          Metadata, MetadataIndex, Schema, Statistics)

__all__ = ["Damage", "McapScan", "NotMcap", "MAGIC", "RECORD_LIMIT"]

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 1 << 30  # no record of a sound file stlc reads is larger; a larger length is damage
_FOOTER_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
_PARSERS = {
    Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read,
    Opcode.ATTACHMENT: Attachment.read, Opcode.METADATA: Metadata.read, Opcode.DATA_END: DataEnd.read,
    Opcode.FOOTER: Footer.read, Opcode.CHUNK_INDEX: ChunkIndex.read, Opcode.STATISTICS: Statistics.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read, Opcode.METADATA_INDEX: MetadataIndex.read,
}


class _Broken(Exception):
    """A record that cannot be parsed as its opcode says (the reason is the message)."""


class _ExactStream(ReadDataStream):
    """A record body; reading past its end is damage, not a short read."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise EndOfFile()
        return data


@dataclass(frozen=True)
class Damage:
    """A part of the file that failed its check; the messages logged in [start_ns, end_ns] may be lost.

    ``end_ns`` None: everything from ``start_ns`` on (the walk stopped there); both None: no
    messages were lost (an attachment, metadata or an index).
    """

    what: str
    offset: int
    reason: str
    start_ns: int | None = None
    end_ns: int | None = None
    cut: bool = False  # the walk stopped here: nothing after ``offset`` was read
    channels: frozenset[int] | None = None  # the channels it held messages of, from the index (None: unknown)

    def covers(self, first_ns: float, last_ns: float, channels: set[int] | None = None) -> bool:
        """Whether messages of ``channels`` (None: any) logged between ``first_ns`` and ``last_ns``
        may have been lost here."""
        if self.start_ns is None:
            return False
        if channels is not None and self.channels is not None and not self.channels & channels:
            return False
        return last_ns >= self.start_ns and (self.end_ns is None or first_ns <= self.end_ns)

    def text(self) -> str:
        if self.cut:
            return f"the file is truncated or damaged at byte {self.offset} ({self.reason})"
        when = ""
        if self.start_ns is not None:
            when = (f", log time {_seconds(self.start_ns)} on" if self.end_ns is None
                    else f", log time {_seconds(self.start_ns)} to {_seconds(self.end_ns)}")
        return f"{self.what} (byte {self.offset}{when}) is damaged: {self.reason}"


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:g} s"


def _parse(opcode: int, body: bytes):
    """The record that ``body`` holds; _Broken when it does not parse."""
    stream = _ExactStream(io.BytesIO(body))
    try:
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise EndOfFile()
            return Message.read(stream, len(body))
        parser = _PARSERS.get(opcode)
        return None if parser is None else parser(stream)
    except (EndOfFile, struct.error, UnicodeDecodeError, ValueError, OverflowError) as exc:
        raise _Broken(f"its {_name(opcode)} record does not parse ({type(exc).__name__})") from None


def _name(opcode: int) -> str:
    """``chunk``, ``metadata``, ``attachment index``, ... or ``opcode N`` for one MCAP does not define."""
    return Opcode(opcode).name.lower().replace("_", " ") if opcode in Opcode._value2member_map_ else f"opcode {opcode}"


def _attachment_crc_ok(body: bytes) -> bool:
    """An attachment's CRC follows its data and covers every byte before it; 0 means none was
    written. It is found by walking the fields (log and create time, name, media type, data):
    MCAP lets a record carry bytes after its fields, so the CRC need not be the body's last 4."""
    try:
        pos = 16
        for _ in range(2):  # name, media type: u32 length and bytes
            (n,) = struct.unpack_from("<I", body, pos)
            pos += 4 + n
        (n,) = struct.unpack_from("<Q", body, pos)
        pos += 8 + n
        (crc,) = struct.unpack_from("<I", body, pos)
    except struct.error:  # a field runs past the record
        return False
    return crc == 0 or zlib.crc32(body[:pos]) == crc


def _chunk_records(chunk: Chunk) -> list:
    """The records inside ``chunk``, after its checksum; _Broken with the reason when it fails."""
    if chunk.uncompressed_size > RECORD_LIMIT:
        raise _Broken(f"its header claims {chunk.uncompressed_size} bytes of records")
    try:
        if chunk.compression == "zstd":
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            data = lz4.frame.decompress(chunk.data)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise _Broken(f"unknown compression {chunk.compression!r}")
    except (zstandard.ZstdError, RuntimeError, ValueError) as exc:
        raise _Broken(f"its data does not decompress ({type(exc).__name__})") from None
    if len(data) != chunk.uncompressed_size:
        raise _Broken(f"it decompresses to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Broken("checksum mismatch")
    records = []
    pos, end = 0, len(data)
    header, message_header, message = _RECORD_HEADER, _MESSAGE_HEADER, _MESSAGE  # once per message of a file
    while pos < end:
        if pos + 9 > end:
            raise _Broken("it ends inside a record header")
        opcode, length = header(data, pos)
        stop = pos + 9 + length
        if stop > end:
            raise _Broken(f"a record at offset {pos} inside it runs past its end")
        if opcode == message:  # the bulk of a file: parsed in place
            if length < 22:
                raise _Broken(f"a message at offset {pos} inside it is shorter than its header")
            channel_id, sequence, log_time, publish_time = message_header(data, pos + 9)
            records.append(Message(channel_id, log_time, data[pos + 31:stop], publish_time, sequence))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            records.append(_parse(opcode, data[pos + 9:stop]))
        pos = stop
    return records


_RECORD_HEADER = struct.Struct("<BQ").unpack_from
_MESSAGE_HEADER = struct.Struct("<HIQQ").unpack_from
_MESSAGE = int(Opcode.MESSAGE)


@dataclass
class McapScan:
    """One walk over ``path``: ``records()`` yields schemas, channels, messages, attachments and
    metadata in file order; afterwards ``damage``, ``notes`` and ``complete`` say what was found."""

    path: str
    damage: list[Damage] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    complete: bool = False  # the footer was read (the writer finished)
    messages: int = 0
    last_ns: int | None = None

    def records(self) -> Iterator:
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if f.read(8) != MAGIC:
                raise NotMcap("it does not start with the MCAP magic bytes")
            summary = self._summary(f, size)
            if summary is not None:
                outside = yield from self._indexed(f, *summary)
                if outside:  # messages outside every chunk, which no index names: walk for them
                    yield from self._sequential(f, size, chunks=False)
                return
            yield from self._sequential(f, size)

    # -- the record layer

    def _record_at(self, f, offset: int, size: int) -> tuple[int, bytes]:
        """(opcode, body) of the record at ``offset``; _Broken when its framing cannot be right."""
        if offset + 9 > size:
            raise _Broken("the file ends inside its header")
        f.seek(offset)
        opcode, length = struct.unpack("<BQ", f.read(9))
        if length > RECORD_LIMIT or offset + 9 + length > size:
            raise _Broken(f"its length ({length} bytes) runs past the end of the file")
        return opcode, f.read(length)

    def _count(self, record) -> None:
        if isinstance(record, Message):
            self.messages += 1
            if record.log_time > LAST_NS or record.publish_time > LAST_NS:
                self._too_late([record])
            self.last_ns = record.log_time if self.last_ns is None else max(self.last_ns, record.log_time)

    def _too_late(self, messages: list[Message]) -> None:
        """Refuse a message stamped past what a signed 64-bit nanosecond count holds (MCAP's are
        unsigned; every time line of stlc, numpy's and ROS's among them, is signed)."""
        m = next(m for m in messages if m.log_time > LAST_NS or m.publish_time > LAST_NS)
        which, ns = ("log", m.log_time) if m.log_time > LAST_NS else ("publish", m.publish_time)
        raise TimeBeyondRange(f"a message on channel {m.channel_id} (sequence {m.sequence}) has {which} "
                              f"time {ns} ns, past {LAST_NS} ns (the year 2262), the latest time stamp stlc reads")

    # -- reading by the index

    def _summary(self, f, size: int):
        """(summary records, summary start) of a sound summary, else None (with a note)."""
        footer_at = size - 8 - _FOOTER_SIZE
        if footer_at < 8:
            return None
        f.seek(footer_at)
        tail = f.read(_FOOTER_SIZE + 8)
        if tail[-8:] != MAGIC or tail[0] != Opcode.FOOTER or struct.unpack_from("<Q", tail, 1)[0] != 20:
            return None  # no footer: an unfinished file, read from the start
        summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
        if summary_start == 0:
            return None
        if not 8 < summary_start <= footer_at:
            self.notes.append(f"{self.path}: the footer points outside the file (damaged); read from the start "
                              "without the index")
            return None
        f.seek(summary_start)
        section = f.read(footer_at - summary_start)
        if summary_crc != 0 and zlib.crc32(tail[:25], zlib.crc32(section)) != summary_crc:
            self.notes.append(f"{self.path}: the summary section is damaged (checksum mismatch); read from the "
                              "start without the index")
            return None
        records, pos = [], 0
        try:
            while pos < len(section):
                opcode, length = struct.unpack_from("<BQ", section, pos)
                if pos + 9 + length > len(section):
                    raise _Broken("a record runs past the summary")
                record = _parse(opcode, section[pos + 9:pos + 9 + length])
                if record is not None:
                    records.append(record)
                pos += 9 + length
        except (_Broken, struct.error):
            self.notes.append(f"{self.path}: the summary section does not parse; read from the start without "
                              "the index")
            return None
        if not any(isinstance(r, ChunkIndex) for r in records):
            return None  # an index without chunks: the walk from the start is as good
        return records, summary_start

    def _indexed(self, f, summary: list, data_end: int) -> Iterator:
        """The records the index names, each checked, chunk by chunk (memory: one chunk); returns
        True when the file holds messages outside its chunks (the walk from the start reads them)."""
        yield from (r for r in summary if isinstance(r, (Schema, Channel)))
        chunks = sorted((r for r in summary if isinstance(r, ChunkIndex)), key=lambda r: r.chunk_start_offset)
        stats = next((r for r in summary if isinstance(r, Statistics)), None)
        lost = 0
        for number, index in enumerate(chunks, 1):
            name = f"chunk {number} of {len(chunks)}"
            try:
                opcode, body = self._record_at(f, index.chunk_start_offset, data_end)
                if opcode != Opcode.CHUNK or 9 + len(body) != index.chunk_length:
                    raise _Broken("its header does not match the index")
                records = _chunk_records(_parse(opcode, body))
            except _Broken as exc:
                held = frozenset(index.message_index_offsets) or None  # no message index: unknown
                self.damage.append(Damage(name, index.chunk_start_offset, str(exc), index.message_start_time,
                                          index.message_end_time, channels=held))
                lost += 1
                continue
            messages = [r for r in records if type(r) is Message]
            if messages:
                self.messages += len(messages)
                last = max(m.log_time for m in messages)
                if last > LAST_NS or max(m.publish_time for m in messages) > LAST_NS:
                    self._too_late(messages)
                self.last_ns = last if self.last_ns is None else max(self.last_ns, last)
            yield from records
        for index in sorted((r for r in summary if isinstance(r, (AttachmentIndex, MetadataIndex))),
                            key=lambda r: r.offset):
            what = ("attachment" if isinstance(index, AttachmentIndex) else "metadata") + f" '{index.name}'"
            try:
                opcode, body = self._record_at(f, index.offset, data_end)
                expected = Opcode.ATTACHMENT if isinstance(index, AttachmentIndex) else Opcode.METADATA
                if opcode != expected or 9 + len(body) != index.length:
                    raise _Broken("its header does not match the index")
                if opcode == Opcode.ATTACHMENT and not _attachment_crc_ok(body):
                    raise _Broken("checksum mismatch")
                record = _parse(opcode, body)
                if record.name != index.name:
                    raise _Broken("its name does not match the index")
            except _Broken as exc:
                self.damage.append(Damage(what, index.offset, str(exc)))
                continue
            yield record
        self.complete = True
        if stats is not None and not lost and stats.message_count != self.messages:
            return True  # messages outside chunks; the walk from the start checks the data section
        if not self.damage:
            self._check_data_section(f, data_end)
        return False

    def _check_data_section(self, f, data_end: int) -> None:
        """Compare the data-end record's checksum with the data section's bytes (records outside chunks)."""
        at = data_end - 13
        if at < 8:
            return
        f.seek(at)
        head = f.read(13)
        if head[0] != Opcode.DATA_END or struct.unpack_from("<Q", head, 1)[0] != 4:
            return
        (expected,) = struct.unpack_from("<I", head, 9)
        if expected == 0:
            return
        f.seek(0)
        crc, remaining = 0, at
        while remaining:
            block = f.read(min(remaining, 1 << 20))
            crc = zlib.crc32(block, crc)
            remaining -= len(block)
        if crc != expected:
            self.damage.append(Damage("the data section", 0, "checksum mismatch outside every chunk and attachment "
                                      "(a metadata record, a schema, a channel or an index)"))

    # -- reading from the start

    def _sequential(self, f, size: int, chunks: bool = True) -> Iterator:
        """Every record from the start; ``chunks=False``: only the schemas, channels and messages
        outside chunks (after the index gave the rest)."""
        offset, crc = 8, zlib.crc32(MAGIC)
        while True:
            if offset == size:
                return  # ended between records, before a footer
            try:
                opcode, body = self._record_at(f, offset, size)
            except _Broken as exc:
                self._stop(offset, str(exc))
                return
            if opcode == Opcode.DATA_END:
                record = _try_parse(opcode, body)
                if record is not None and record.data_section_crc not in (0, crc) and not self.damage:
                    self.damage.append(Damage("the data section", 0, "checksum mismatch outside every chunk "
                                              "and attachment (a metadata record, a schema, a channel)"))
            crc = zlib.crc32(body, zlib.crc32(struct.pack("<BQ", opcode, len(body)), crc))
            if opcode not in Opcode._value2member_map_ and self.damage:
                self._stop(offset, f"unknown opcode {opcode} after damage: the framing is lost")
                return
            try:
                record = _parse(opcode, body)
            except _Broken as exc:
                if opcode == Opcode.MESSAGE:
                    self._stop(offset, str(exc))  # a message lost outside any chunk: its time is unknown
                    return
                if opcode == Opcode.CHUNK:  # its messages are lost: their times head the record
                    start, end = struct.unpack_from("<QQ", body) if len(body) >= 16 else (0, None)
                    self.damage.append(Damage(f"the chunk at byte {offset}", offset, str(exc), start, end))
                else:  # framing intact, nothing with a time in it lost: read on
                    self.damage.append(Damage(f"the {_name(opcode)} record", offset, str(exc)))
                offset += 9 + len(body)
                continue
            if opcode == Opcode.ATTACHMENT and not _attachment_crc_ok(body):
                self.damage.append(Damage(f"attachment '{record.name}'", offset, "checksum mismatch"))
                record = None
            elif isinstance(record, Chunk) and not chunks:
                record = None
            elif isinstance(record, Chunk):
                try:
                    records = _chunk_records(record)
                except _Broken as exc:
                    self.damage.append(Damage(f"the chunk at byte {offset}", offset, str(exc),
                                              record.message_start_time, record.message_end_time))
                    records = []
                for inner in records:
                    self._count(inner)
                    yield inner
                record = None
            if isinstance(record, Footer):
                self.complete = True
                f.seek(offset + 9 + len(body))
                if f.read(8) != MAGIC:
                    self.notes.append(f"{self.path}: the file does not end with the MCAP magic bytes")
                return
            if isinstance(record, (Schema, Channel, Message) if not chunks else
                          (Schema, Channel, Message, Attachment, Metadata)):
                self._count(record)
                yield record
            offset += 9 + len(body)

    def _stop(self, offset: int, reason: str) -> None:
        """The walk cannot go past ``offset``: whatever was logged after the last message read is lost."""
        start = 0 if self.last_ns is None else self.last_ns + 1
        self.damage.append(Damage("the file", offset, reason, start, None, cut=True))


def _try_parse(opcode: int, body: bytes):
    try:
        return _parse(opcode, body)
    except _Broken:
        return None


#: The latest time stamp in ns that stlc reads: a signed 64-bit count (2262-04-11).
LAST_NS = 2**63 - 1


class TimeBeyondRange(ValueError):
    """A message stamped past ``LAST_NS``: the message says which one."""


class NotMcap(Exception):
    """The file is not MCAP at all (the reason is the message)."""
