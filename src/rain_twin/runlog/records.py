"""Reading an MCAP file record by record, as far as it is readable: the walk the analysis's reader
and the recovery share (a killed run's log has no footer; a damaged one has chunks that do not read).

The walk reads the record framing itself (MCAP spec, "Records": opcode uint8, length uint64,
then ``length`` bytes) and checks every length against the bytes left in the file (or, inside a
chunk, in the chunk) and against a named limit BEFORE it reads, decompresses or decodes:

* a record longer than :data:`MAX_RECORD_BYTES`, or a chunk declaring more than
  :data:`MAX_CHUNK_BYTES` uncompressed, is skipped unread;
* a chunk is decompressed with its output bounded by its declared ``uncompressed_size``
  (a decompression bomb stops there), its CRC checked;
* a chunk (or record) that does not read is skipped, noted in :attr:`Walk.damaged` (where,
  why, how many messages its message index records said it held, its time range); the walk
  goes on at the next record. When a length is wrong (the framing itself is damaged), it
  resynchronises: at the next chunk the summary's chunk indexes name (an intact footer), or
  else at the next offset whose framing is consistent (:func:`_resync`).

So one bad chunk costs only its own messages, and the walk's time and memory are bounded by
the file's size and MAX_CHUNK_BYTES, whatever the file claims.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from rain_twin.core.errors import UserError
from rain_twin.core.units import NS_PER_S as NS
from rain_twin.runlog.writer import CHUNK_SIZE

MAGIC = b"\x89MCAP0\r\n"
# The largest chunk the walk decompresses (its declared uncompressed_size). The run's writer
# closes a chunk once it passes CHUNK_SIZE (64 KiB, runlog/writer.py), so a chunk holds at most
# CHUNK_SIZE plus its last message (a JPEG frame: ~60 kB at 640x480, < 1 MB at any resolution
# the CLI takes); the mcap library's own writer defaults to 1 MiB chunks. 1024 x CHUNK_SIZE =
# 64 MiB leaves a wide margin for logs other tools re-chunked, and bounds a bomb's output.
MAX_CHUNK_BYTES = 1024 * CHUNK_SIZE
# The largest record read outside a chunk (a chunk's compressed bytes, metadata, the summary's
# records): the same bound plus the chunk record's own fields (MCAP spec, "Chunk": 3 x uint64,
# uint32, the compression string, uint64 records length).
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + 64
MAX_DAMAGE_LISTED = 3            # damaged chunks a message lists one by one (then a count)
_RESYNC_WINDOW = 1 << 20         # bytes scanned per read while resynchronising
# a record header whose length fits in 32 bits (every record under MAX_RECORD_BYTES does):
# the opcode byte, four bytes of length, four zero bytes
_HEADER_RE = re.compile(rb"(?=[\x01-\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.DOTALL)

_TOP_LEVEL = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.MESSAGE: Message,
              Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex,
              Opcode.CHUNK_INDEX: ChunkIndex, Opcode.DATA_END: DataEnd, Opcode.MESSAGE_INDEX: MessageIndex,
              Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex, Opcode.STATISTICS: Statistics,
              Opcode.FOOTER: Footer,
              Opcode.SUMMARY_OFFSET: SummaryOffset}
_KNOWN_OPCODES = {int(o) for o in Opcode}
_CHUNK_RECORDS = {int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)}   # what a chunk holds
_MESSAGE_FIELDS = struct.Struct("<HIQQ")   # a message record's channel_id, sequence, log_time, publish_time


@dataclass
class Damage:
    """One stretch of a file the walk skipped: a chunk that did not read, or bytes between two
    consistent records."""

    start: int                      # byte offset of the record (or the first unreadable byte)
    end: int                        # offset just past it
    why: str
    what: str = "chunk"             # "chunk", "record" (which kind), or "bytes"
    messages: int | None = None     # messages it held, from the message index records after it
    t0: int | None = None           # its messages' time range (ns), from the chunk's fields
    t1: int | None = None

    def describe(self) -> str:
        parts = [f"{self.what} at bytes {self.start}-{self.end}: {self.why}"]
        if self.messages is not None:
            parts.append(f"{self.messages} messages")
        if self.t0 is not None and self.t1 is not None and self.t0 <= self.t1 and self.t1 > 0:
            parts.append(f"t = {self.t0 / NS:.2f}-{self.t1 / NS:.2f} s")
        return ", ".join(parts)


@dataclass
class Walk:
    """What a walk over a file's records learnt besides the records (:func:`readable_records`)."""

    size: int                       # bytes in the file
    end: int = 8                    # offset just past the last record read whole (or the magic)
    records: int = 0                # records read whole (a chunk counts once)
    footer: bool = False            # it reached the footer
    problem: str | None = None      # why it stopped before the footer, if it did
    cut: bool = False               # ... because the file ends inside a record
    damaged: list[Damage] = field(default_factory=list)   # what it skipped and went on after

    def damage(self) -> str | None:
        """The skipped parts as one line (None if nothing was skipped)."""
        if not self.damaged:
            return None
        listed = "; ".join(d.describe() for d in self.damaged[:MAX_DAMAGE_LISTED])
        more = len(self.damaged) - MAX_DAMAGE_LISTED
        known = [d.messages for d in self.damaged if d.messages is not None]
        total = ("" if not known else f", {sum(known)} messages lost" if len(known) == len(self.damaged)
                 else f", at least {sum(known)} messages lost")
        return (f"{len(self.damaged)} damaged part{'s' if len(self.damaged) > 1 else ''} skipped{total} "
                f"({listed}{f'; and {more} more' if more > 0 else ''}); every other record read"
                f"{'; the footer is intact' if self.footer else ''}")

    def describe(self) -> str | None:
        """Everything the walk found wrong, as one line: the skipped parts, then why it stopped."""
        parts = [p for p in (self.damage(), self.problem) if p]
        return "; ".join(parts) if parts else None


class _ChunkError(Exception):
    """A chunk that does not read (its message says why; ``times``: its message time range, once
    its fields have been found consistent)."""

    def __init__(self, why: str, times: tuple[int, int] | None = None) -> None:
        super().__init__(why)
        self.times = times


class _NoCodec(Exception):
    """A chunk compressed with lz4 or zstd, and this Python lacks the module."""


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """A chunk's records, decompressed to at most ``size`` bytes (its declared uncompressed_size,
    already checked against MAX_CHUNK_BYTES); _ChunkError if it inflates to any other size."""
    if compression == "":
        out = data
    elif compression == "zstd":
        try:
            import zstandard
        except ImportError:
            raise _NoCodec("zstd") from None
        try:
            with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as r:
                parts, got = [], 0
                while got <= size:
                    part = r.read(size + 1 - got)
                    if not part:
                        break
                    parts.append(part)
                    got += len(part)
            out = b"".join(parts)
        except zstandard.ZstdError as exc:
            raise _ChunkError(f"bad zstd data ({exc})") from None
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _NoCodec("lz4") from None
        if not data:
            raise _ChunkError("no lz4 data")
        parts, got, rest = [], 0, data
        try:
            while rest and got <= size:       # frame after frame, never more than size + 1 bytes out
                d = lz4.frame.LZ4FrameDecompressor()
                part = d.decompress(rest, max_length=size + 1 - got)
                parts.append(part)
                got += len(part)
                if not d.eof:
                    break                     # the output bound reached, or the frame is cut short
                rest = d.unused_data
        except RuntimeError as exc:
            raise _ChunkError(f"bad lz4 data ({exc})") from None
        out = b"".join(parts)
    else:
        raise _ChunkError(f"unknown compression {compression[:16]!r}")
    if len(out) > size:
        raise _ChunkError(f"inflates past its declared {size} bytes (a decompression bomb?)")
    if len(out) != size:
        raise _ChunkError(f"inflates to {len(out)} bytes, not its declared {size}")
    return out


def _chunk_records(body: bytes) -> tuple[list[McapRecord], int, int]:
    """The records of a chunk record's body, every length checked before it is used; the chunk's
    (message_start_time, message_end_time) beside them. _ChunkError if any part does not read."""
    if len(body) < 32:
        raise _ChunkError("shorter than a chunk's fields")
    t0, t1, size, crc, clen = struct.unpack_from("<QQQII", body, 0)
    if 32 + clen + 8 > len(body):
        raise _ChunkError("its compression name overruns the record")
    try:
        compression = body[32:32 + clen].decode()
    except UnicodeDecodeError:
        raise _ChunkError("its compression name is not text") from None
    (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
    start = 40 + clen
    if dlen != len(body) - start:
        raise _ChunkError(f"its records length {dlen} does not match the record's {len(body) - start} bytes")
    try:
        if size > MAX_CHUNK_BYTES:
            raise _ChunkError(f"declares {size} uncompressed bytes, over the {MAX_CHUNK_BYTES}-byte limit; "
                              f"not decompressed")
        data = _decompress(compression, body[start:], size)
        if crc != 0 and zlib.crc32(data) != crc:
            raise _ChunkError("CRC mismatch")
        return _records_in(data), t0, t1
    except _ChunkError as exc:
        raise _ChunkError(str(exc), (t0, t1)) from None


def _records_in(data: bytes) -> list[McapRecord]:
    """The records of a chunk's decompressed bytes, each length checked against the bytes left."""
    records: list[McapRecord] = []
    pos, n = 0, len(data)
    while pos < n:
        if n - pos < 9:
            raise _ChunkError(f"a record header cut at byte {pos} of its {n}")
        opcode, length = struct.unpack_from("<BQ", data, pos)
        pos += 9
        if length > n - pos:
            raise _ChunkError(f"a record of {length} bytes at byte {pos - 9} overruns its {n}")
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise _ChunkError(f"a message record of {length} bytes, under the 22 of its fields")
            channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(data, pos)
            records.append(Message(channel_id=channel_id, log_time=log_time, data=data[pos + 22:pos + length],
                                   publish_time=publish_time, sequence=sequence))
            pos += length
            continue
        try:
            if opcode == Opcode.CHANNEL:
                records.append(Channel.read(ReadDataStream(BytesIO(data[pos:pos + length]))))
            elif opcode == Opcode.SCHEMA:
                records.append(Schema.read(ReadDataStream(BytesIO(data[pos:pos + length]))))
        except Exception as exc:  # noqa: BLE001 -- EndOfFile, struct, UnicodeDecodeError inside one record
            raise _ChunkError(f"a record at byte {pos - 9} does not decode ({type(exc).__name__})") from None
        pos += length
    return records


def _read_body(opcode: int, body: bytes) -> McapRecord | None:
    """A top-level record from its body (the mcap library's reader, on the body alone, so it
    cannot read past it); None for an opcode the MCAP specification leaves to others (skipped, as it says to)."""
    cls = _TOP_LEVEL.get(opcode)
    if cls is None:
        return None
    stream = ReadDataStream(BytesIO(body))
    rec = cls.read(stream, len(body)) if cls is Message else cls.read(stream)
    if stream.count > len(body):
        raise ValueError("overruns its record")
    return rec


def _summary_section(f: BinaryIO, size: int) -> list[McapRecord]:
    """The records of the summary section, when the file ends with an intact footer (its CRC
    holds, its offsets inside the file, the section under MAX_RECORD_BYTES); [] otherwise.
    A record there that does not read ends the list."""
    if size < 8 + 8 + 37:
        return []
    f.seek(size - 37)
    tail = f.read(37)
    if tail[-8:] != MAGIC or tail[0] != Opcode.FOOTER:
        return []
    length, start, _, crc = struct.unpack("<QQQI", tail[1:29])
    if length != 20 or not 8 <= start <= size - 37 or size - 37 - start > MAX_RECORD_BYTES:
        return []
    f.seek(start)
    data = f.read(size - 37 - start)
    if crc != 0 and zlib.crc32(tail[:25], zlib.crc32(data)) != crc:
        return []
    out: list[McapRecord] = []
    pos = 0
    while pos + 9 <= len(data):
        opcode, rlen = struct.unpack_from("<BQ", data, pos)
        if rlen > len(data) - pos - 9:
            break
        try:
            rec = _read_body(opcode, data[pos + 9:pos + 9 + rlen])
        except Exception:  # noqa: BLE001 -- a bad entry: what came before it still serves
            break
        if rec is not None:
            out.append(rec)
        pos += 9 + rlen
    return out


def summary_records(path: Path) -> list[McapRecord]:
    """The summary section's records (schemas, channels, statistics, indexes) of an MCAP file
    whose footer is intact, read within the walk's bounds; [] for a file without one."""
    with open(path, "rb") as f:
        return _summary_section(f, path.stat().st_size)


def _summary_chunks(f: BinaryIO, size: int) -> dict[int, ChunkIndex] | None:
    """The chunk indexes of the summary section by chunk offset (an intact footer); else None."""
    recs = _summary_section(f, size)
    if not recs:
        return None
    return {r.chunk_start_offset: r for r in recs if isinstance(r, ChunkIndex) and 8 <= r.chunk_start_offset < size}


def _indexed_messages(f: BinaryIO, ci: ChunkIndex, size: int) -> int | None:
    """How many messages a chunk held, from its message index records (where its chunk index
    says they are); None if they do not read."""
    n = 0
    for off in ci.message_index_offsets.values():
        if not 8 <= off <= size - 9:
            return None
        f.seek(off)
        opcode, length = struct.unpack("<BQ", f.read(9))
        if opcode != Opcode.MESSAGE_INDEX or length > min(size - off - 9, MAX_RECORD_BYTES) or length < 6:
            return None
        (count,) = struct.unpack("<I", f.read(length)[2:6])
        n += count // 16                  # (log_time, offset) pairs of 16 bytes (MCAP spec, "Message Index")
    return n


def _consistent(f: BinaryIO, p: int, size: int, inner: bool = False) -> bool:
    """Whether a record starts at ``p``: a known opcode, a length inside the file, and either the
    file's end (or the footer and closing magic) right after it, or a second record header
    with a known opcode and a length inside the file; a chunk's, a message index's and a data
    end's own lengths must add up too. The records a chunk holds (schema, channel, message)
    count only with ``inner``: a chunk's compressed bytes can hold them verbatim (an lz4
    literal run), framing and all, so a walk that has met chunks resynchronises on the
    records that live outside them."""
    f.seek(p)
    head = f.read(9 + 40)
    if len(head) < 9:
        return False
    opcode, length = struct.unpack_from("<BQ", head)
    if opcode not in _KNOWN_OPCODES or length > size - p - 9 or length > MAX_RECORD_BYTES:
        return False
    if not inner and opcode in _CHUNK_RECORDS:
        return False
    if opcode == Opcode.MESSAGE_INDEX:
        if length < 6 or len(head) < 15 or struct.unpack_from("<I", head, 11)[0] != length - 6 \
                or (length - 6) % 16:
            return False
    if opcode == Opcode.DATA_END and length != 4:
        return False
    if opcode == Opcode.CHUNK:
        if length < 40 or len(head) < 9 + 36:
            return False
        (clen,) = struct.unpack_from("<I", head, 9 + 28)
        if clen > 16 or 40 + clen > length:
            return False
        f.seek(p + 9 + 32 + clen)
        dlen_bytes = f.read(8)
        if len(dlen_bytes) < 8 or struct.unpack("<Q", dlen_bytes)[0] != length - 40 - clen:
            return False
    if opcode == Opcode.FOOTER:
        return length == 20 and p + 9 + 20 + 8 == size
    q = p + 9 + length
    if q == size:
        return True
    f.seek(q)
    nxt = f.read(9)
    if len(nxt) < 9:
        return False
    op2, len2 = struct.unpack("<BQ", nxt)
    return op2 in _KNOWN_OPCODES and len2 <= size - q - 9


def _resync(f: BinaryIO, start: int, size: int, chunks: dict[int, ChunkIndex] | None,
            inner: bool = False) -> int | None:
    """The first offset at or after ``start`` where a consistent record starts: the next chunk
    the summary indexes (when the footer is intact), else by scanning the bytes in windows of
    _RESYNC_WINDOW (a regular expression finds the candidate headers; each is checked with
    :func:`_consistent`). None if there is none before the end of the file."""
    if chunks:
        for off in sorted(chunks):
            if off >= start and _consistent(f, off, size):
                return off
    pos = start
    while pos < size - 9:
        f.seek(pos)
        window = f.read(_RESYNC_WINDOW + 8)
        for m in _HEADER_RE.finditer(window):
            k = m.start()
            if k >= _RESYNC_WINDOW:
                break
            opcode, length = struct.unpack_from("<BQ", window, k)
            if (opcode not in _KNOWN_OPCODES or length > size - (pos + k) - 9
                    or (not inner and opcode in _CHUNK_RECORDS)):
                continue                      # refused from the window alone, without a seek
            q = k + 9 + length                # the next record's header, when the window holds it
            if q + 9 <= len(window) and pos + q < size:
                op2, len2 = struct.unpack_from("<BQ", window, q)
                if op2 not in _KNOWN_OPCODES or len2 > size - (pos + q) - 9:
                    continue
            if _consistent(f, pos + k, size, inner):
                return pos + k
        pos += _RESYNC_WINDOW
    return None


def readable_records(path: Path, walk: Walk) -> Iterator[McapRecord]:
    """Every readable record of an MCAP file, chunks broken up (CRC checked), in file order;
    ``walk`` says afterwards what was skipped (:attr:`Walk.damaged`), and where and why the
    walk stopped before the footer, if it did. A file that ends inside a record (a cut, a
    killed run) is ``walk.cut``. UserError for a compression this Python lacks."""
    with open(path, "rb") as f:
        magic = f.read(8)
        if magic != MAGIC:
            if len(magic) < 8 and MAGIC.startswith(magic):
                walk.cut = True
                walk.problem = f"truncated: the file ends inside the magic ({walk.size} bytes in all)"
            else:
                walk.problem = "not an MCAP file (it does not start with the MCAP magic)"
            return
        size = walk.size
        chunks = _summary_chunks(f, size)
        pos = 8
        last: Damage | None = None       # the damage the message index records that follow describe ...
        follow = 0                       # ... as long as they start here
        seen_chunk = False               # a chunked file: resynchronise on records outside chunks
        resynced: tuple[int, int, int] | None = None   # the last resynchronisation: (offset, records, damaged)

        def cut_at(at: int, _records: int, damaged: int) -> None:
            """The file ends inside the record at ``at``: what was taken for damage after it was not."""
            del walk.damaged[damaged:]
            walk.cut = True
            walk.problem = f"truncated: the file ends inside the record at byte {at} ({size} bytes in all)"

        while True:
            left = size - pos
            if left == 0:
                if resynced is not None and walk.records == resynced[1]:
                    cut_at(*resynced)       # nothing whole after the resynchronisation: a cut after all
                elif walk.records == 0 and not walk.damaged:        # the magic and nothing after it
                    cut_at(pos, 0, 0)
                elif not walk.footer:
                    walk.problem = f"truncated: no footer after the last record (byte {walk.end})"
                return
            f.seek(pos)
            head = f.read(9)
            opcode, length = struct.unpack("<BQ", head) if len(head) == 9 else (None, 0)
            if opcode is None or opcode == 0 or length > left - 9:
                # a chunk's records may hold record framing verbatim: skip those once the file is chunked
                nxt = _resync(f, pos + 1, size, chunks, inner=not seen_chunk and opcode != Opcode.CHUNK)
                if nxt is None:
                    if resynced is not None and walk.records == resynced[1]:
                        cut_at(*resynced)
                    elif opcode in _KNOWN_OPCODES or opcode is None:
                        cut_at(pos, walk.records, len(walk.damaged))
                    else:
                        walk.problem = f"unreadable after byte {pos} (no record framing after it)"
                    return
                if resynced is None or walk.records > resynced[1]:
                    resynced = (pos, walk.records, len(walk.damaged))
                ci = chunks.get(pos) if chunks else None
                last = Damage(pos, nxt, f"its length ({length} bytes) overruns the file" if opcode == Opcode.CHUNK
                              else "no consistent record framing", "chunk" if opcode == Opcode.CHUNK else "bytes")
                if ci is not None:          # the summary knows this chunk: its end, times and messages
                    last.end = min(nxt, ci.chunk_start_offset + ci.chunk_length)
                    last.t0, last.t1 = ci.message_start_time, ci.message_end_time
                    last.messages = _indexed_messages(f, ci, size)
                walk.damaged.append(last)
                pos = follow = nxt
                continue
            end = pos + 9 + length
            limit = MAX_RECORD_BYTES
            if length > limit:
                last = Damage(pos, end, f"{length} bytes, over the {limit}-byte record limit; skipped unread",
                              "chunk" if opcode == Opcode.CHUNK else f"record (opcode 0x{opcode:02x})")
                walk.damaged.append(last)
                pos = follow = end
                continue
            body = f.read(length)
            if opcode == Opcode.CHUNK:
                seen_chunk = True
                try:
                    recs, t0, t1 = _chunk_records(body)
                except _ChunkError as exc:
                    t0, t1 = exc.times or (None, None)
                    ci = chunks.get(pos) if chunks else None
                    if ci is not None:
                        t0, t1 = ci.message_start_time, ci.message_end_time
                    last = Damage(pos, end, str(exc), "chunk", t0=t0, t1=t1)
                    walk.damaged.append(last)
                    pos = follow = end
                    continue
                except _NoCodec as exc:
                    raise UserError(f"{path}: chunks use a compression this Python lacks ({exc}); "
                                    f"`pip install lz4 zstandard`") from None
            else:
                try:
                    rec = _read_body(opcode, body)
                except Exception as exc:  # noqa: BLE001 -- EndOfFile, struct, UnicodeDecodeError, ValueError
                    name = Opcode(opcode).name.lower() if opcode in _KNOWN_OPCODES else f"0x{opcode:02x}"
                    walk.damaged.append(Damage(pos, end, f"does not decode ({type(exc).__name__})",
                                               f"{name} record"))
                    pos = end
                    continue
                if isinstance(rec, MessageIndex) and last is not None and follow == pos:
                    last.messages = (last.messages or 0) + len(rec.records)      # the damaged chunk's index
                    pos = follow = end
                    walk.end, walk.records = pos, walk.records + 1
                    continue
                recs = [rec] if rec is not None else []
            last = None
            pos = end
            walk.end = pos
            walk.records += 1
            if opcode == Opcode.FOOTER:
                walk.footer = True
                f.seek(end)
                tail = f.read(8)
                if tail != MAGIC:
                    walk.cut = MAGIC.startswith(tail)
                    walk.problem = (f"truncated: the file ends inside the closing magic at byte {end}" if walk.cut
                                    else f"no closing magic after the footer (byte {end})")
            yield from recs
            if walk.footer:
                return
