"""Stand-ins shared by the unit tests (each used only next to the real part it replaces).

One of each: a test that needs a variant passes a parameter instead of declaring its own.
"""

from __future__ import annotations

import errno
import io
import os
import struct
from collections.abc import Callable


class Recorder:
    """An I2C slave in a PSoC's place: keeps every write, answers a read with ``answer``."""

    def __init__(self, answer: bytes) -> None:
        self.answer = answer
        self.writes: list[bytes] = []

    def on_write(self, data: bytes) -> None:
        self.writes.append(bytes(data))

    def on_read(self, n: int) -> bytes:
        return self.answer[:n]


class MotorRecorder(Recorder):
    """An I2C slave in PSoC_MOTOR's place: records every write; a read answers 05 06 07."""

    def __init__(self) -> None:
        super().__init__(b"\x05\x06\x07")


class FakeAdc:
    """PSoC_APF's AdcMux: the code of the selected channel is ``code(channel, reads so far)``.

    The default reads 0 on every channel; ``FakeAdc(lambda ch, n: -1024)`` sees nothing in
    range; :meth:`cycling` plays a list of codes.
    """

    def __init__(self, code: Callable[[int | None, int], int] = lambda ch, n: 0) -> None:
        self.code = code
        self.selected: int | None = None
        self.selects: list[int] = []
        self.reads: list[tuple[int | None, int]] = []   # (channel, code) per read

    @classmethod
    def cycling(cls, codes: list[int]) -> "FakeAdc":
        """Codes in turn, from the second (as the fuzz tests drew them), whatever the channel."""
        codes = codes or [-1024]
        return cls(lambda ch, n: codes[(n + 1) % len(codes)])

    def select(self, channel: int) -> None:
        self.selected = channel
        self.selects.append(channel)

    def read(self) -> int:
        value = self.code(self.selected, len(self.reads))
        self.reads.append((self.selected, value))
        return value


class FakeRegs:
    """PSoC_MOTOR's MotorRegisters: settable encoder counts (read-and-clear), last pins and
    duties; a duty outside 0..255 or not an int fails the test."""

    def __init__(self) -> None:
        self.counts = {"DX": 0, "SX": 0}
        self.pins: dict[str, tuple[bool, bool] | None] = {"DX": None, "SX": None}
        self.duty: dict[str, int | None] = {"DX": None, "SX": None}
        self.pin_log: list[tuple[str, tuple[bool, bool]]] = []
        self.signed: dict[str, list[float]] = {"DX": [], "SX": []}   # plant only: signed ticks

    def read_encoder(self, side):
        n, self.counts[side] = self.counts[side], 0
        return n

    def write_pins(self, side, a, b):
        assert side in ("DX", "SX"), side
        self.pins[side] = (a, b)
        self.pin_log.append((side, (a, b)))

    def write_pulse_width(self, side, duty):
        assert isinstance(duty, int) and 0 <= duty <= 255, duty
        self.duty[side] = duty


class FakeTimer:
    """A PSoC timer: counts its starts and stops."""

    def __init__(self) -> None:
        self.running = False
        self.starts = 0
        self.stops = 0

    def start(self):
        self.running = True
        self.starts += 1

    def stop(self):
        self.running = False
        self.stops += 1


class FillingDisk(io.RawIOBase):
    """A file on a disk with ``room`` bytes left: it takes that much (the last write short, as
    write(2) is on a full disk), then refuses with ENOSPC."""

    def __init__(self, f, room: int) -> None:
        self.f, self.room = f, room

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = self.f.write(bytes(b[:self.room]))
        self.room -= n
        return n

    def fileno(self) -> int:
        return self.f.fileno()

    def seekable(self) -> bool:
        return True

    def seek(self, pos: int, whence: int = 0) -> int:
        return self.f.seek(pos, whence)

    def close(self) -> None:
        self.f.close()
        super().close()


def full_disk_after(monkeypatch, room: int) -> None:
    """Every run log opened from now on fills its disk after ``room`` bytes."""
    from rain_twin.runlog import writer

    real_init = writer._FlushingFile.__init__

    def init(self, path):
        real_init(self, path)
        self._f = FillingDisk(self._f, room)

    monkeypatch.setattr(writer._FlushingFile, "__init__", init)


# --- damaged MCAP logs (the fuzz and recovery tests) ----------------------------------------
def top_records(raw: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of the top-level records of an intact MCAP, up to its footer."""
    out, pos = [], 8
    while pos < len(raw) - 8:
        opcode, length = struct.unpack_from("<BQ", raw, pos)
        out.append((opcode, pos, pos + 9 + length))
        pos += 9 + length
    return out


def chunk_record(compression: str, data: bytes, uncompressed_size: int, t0: int = 0, t1: int = 0) -> bytes:
    """A chunk record (MCAP spec, "Chunk") holding ``data`` as it is, CRC 0 (not checked)."""
    c = compression.encode()
    body = struct.pack("<QQQII", t0, t1, uncompressed_size, 0, len(c)) + c + struct.pack("<Q", len(data)) + data
    return struct.pack("<BQ", 0x06, len(body)) + body


def chunk_messages(raw: bytes, at: int) -> int:
    """How many messages the chunk at byte ``at`` of an intact MCAP holds."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    _, length = struct.unpack_from("<BQ", raw, at)
    chunk = Chunk.read(ReadDataStream(io.BytesIO(raw[at + 9:at + 9 + length])))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk))


def damage_chunk(raw: bytes, how: str) -> tuple[bytes, int, int]:
    """``raw`` with its middle chunk damaged ``how``; (the bytes, the chunk's offset, its messages)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    chunks = [(s, e) for op, s, e in top_records(raw) if op == 0x06]
    assert len(chunks) >= 5
    s, e = chunks[len(chunks) // 2]
    rec = raw[s:e]
    chunk = Chunk.read(ReadDataStream(io.BytesIO(rec[9:])))
    n = chunk_messages(raw, s)
    head = 9 + 32 + len(chunk.compression)          # up to the records length field
    if how == "crc":                                 # the records' CRC off by one bit
        bad = bytearray(rec)
        bad[9 + 24] ^= 0x01
        rec = bytes(bad)
    elif how == "garbage":                           # the compressed bytes overwritten
        rec = rec[:head + 8] + bytes(range(256)) * (len(chunk.data) // 256) + b"\x00" * (len(chunk.data) % 256)
    elif how == "empty":                             # an lz4 chunk with no data (records length 0)
        rec = chunk_record("lz4", b"", chunk.uncompressed_size, chunk.message_start_time, chunk.message_end_time)
    elif how == "cut":                               # half its compressed bytes
        rec = chunk_record("lz4", chunk.data[:len(chunk.data) // 2], chunk.uncompressed_size,
                           chunk.message_start_time, chunk.message_end_time)
    elif how == "length":                            # the record's length: 2^62 (its framing broken)
        rec = rec[:1] + struct.pack("<Q", 2 ** 62) + rec[9:]
    elif how == "records_length":                    # the chunk's records length: 2^62
        rec = rec[:head] + struct.pack("<Q", 2 ** 62) + rec[head + 8:]
    return raw[:s] + rec + raw[e:], s, n


def footerless(raw: bytes) -> bytes:
    """``raw`` cut just before its data end record: a killed run's log, every chunk whole."""
    return raw[:next(s for op, s, _ in top_records(raw) if op == 0x0F)]
