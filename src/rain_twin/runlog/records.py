"""Reading an MCAP file record by record, as far as it is readable: the walk the analysis's reader
and the recovery share (a killed run's log has no footer; a damaged one stops at a bad chunk)."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile, InvalidMagic, RecordLengthLimitExceeded, UnsupportedCompressionError
from mcap.records import Chunk, Footer, McapRecord
from mcap.stream_reader import StreamReader, breakup_chunk

from rain_twin.core.errors import UserError
from rain_twin.core.units import NS_PER_S as NS  # noqa: F401  (MCAP's log times; re-exported)


@dataclass
class Walk:
    """What a walk over a file's records learnt besides the records (:func:`readable_records`)."""

    size: int                       # bytes in the file
    end: int = 8                    # offset just past the last record read whole (or the magic)
    records: int = 0                # records read whole (a chunk counts once)
    footer: bool = False            # it reached the footer
    problem: str | None = None      # why it stopped before the footer, if it did
    cut: bool = False               # ... because the file ends inside a record


def readable_records(path: Path, walk: Walk) -> Iterator[McapRecord]:
    """Every record of an MCAP file up to the first unreadable one, chunks broken up (CRC
    checked); ``walk`` says afterwards where and why it stopped. A file that ends inside a
    record (a cut, a killed run) is ``walk.cut``. UserError for a compression this Python lacks."""
    with open(path, "rb") as f:
        # a record longer than the file cannot be whole: stop there instead of reading 4 GiB
        records = StreamReader(f, emit_chunks=True, record_size_limit=max(walk.size, 1)).records
        while True:
            try:
                rec = next(records)
                recs = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]
            except StopIteration:
                return
            except UnsupportedCompressionError as exc:
                raise UserError(f"{path}: chunks use a compression this Python lacks ({exc}); "
                                f"`pip install lz4 zstandard`") from None
            except Exception as exc:  # noqa: BLE001 -- McapError, EndOfFile, CRC, struct, lz4/zstd errors
                # cut: a known record that claims more bytes than the file has, or a read past its end
                walk.cut = ((isinstance(exc, RecordLengthLimitExceeded) and not str(exc).startswith("unknown"))
                            or (isinstance(exc, (EndOfFile, struct.error)) and f.tell() >= walk.size))
                if walk.cut and walk.records and walk.end >= walk.size:    # nothing after the last whole record
                    walk.cut = False
                    walk.problem = f"truncated: no footer after the last record (byte {walk.end})"
                elif walk.cut:
                    walk.problem = (f"truncated: the file ends inside the record at byte {walk.end} "
                                    f"({walk.size} bytes in all)")
                elif isinstance(exc, InvalidMagic):
                    walk.problem = "not an MCAP file (it does not start with the MCAP magic)"
                else:
                    walk.problem = (f"unreadable after byte {walk.end} "
                                    f"({type(exc).__name__}{': ' + str(exc) if str(exc) else ''})")
                return
            walk.end = f.tell()
            walk.records += 1
            for r in recs:
                if isinstance(r, Footer):
                    walk.footer = True
                yield r
