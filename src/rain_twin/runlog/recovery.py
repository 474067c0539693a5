"""Recover a run that was killed outright (SIGKILL, OOM, power cut): ``rain-twin recover RUN_DIR``.

Such a run leaves a run.mcap without its summary and footer: :func:`~rain_twin.analysis.read_log`
streams it, but indexed readers (Foxglove's, mcap's ``make_reader``) refuse it. A log with a
damaged chunk (a bad CRC, bad compression bytes) stops them too.
:func:`recover_mcap` copies every readable record -- schemas, channels, metadata, messages,
byte for byte, those after a damaged chunk too (runlog/records.py skips only the chunk) --
into a complete, indexed MCAP, adds a metadata record ``recovery`` saying what was recovered
and what was lost where, and keeps the original beside it as ``run.mcap.partial``.

The copy is written beside the original (``run.mcap.recovering``), read back and checked
(its footer, every message), and only then takes the original's name (``os.replace``); the
original keeps its bytes under ``run.mcap.partial``. A disk too full for the copy is one
:class:`UserError` and the original is left as it was.
:func:`recover_run` also rebuilds video.mp4 from the logged frames (the /overhead/image
JPEGs) and writes summary.json if the run never did. ``rain-twin replay`` recovers a
footerless log in the same way before it analyses it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import Writer

from rain_twin.core.errors import UserError, disk_full
from rain_twin.runlog.records import NS, Walk, readable_records
from rain_twin.runlog.writer import (
    CHUNK_SIZE,
    IMAGE_CODEC,
    IMAGE_TOPIC,
    LIBRARY,
    RECOVERY_METADATA,
    _best_compression,
    dumps,
)

PARTIAL_SUFFIX = ".partial"       # the original file, kept beside its recovered copy
DEFAULT_FPS = 10.0                # a log whose scenario lacks camera_hz: the thesis's webcam rate


@dataclass
class Recovery:
    """What :func:`recover_mcap` / :func:`recover_run` did."""

    mcap: Path
    recovered: bool                   # False: the log was complete, nothing rewritten
    messages: int = 0
    t_end_s: float = 0.0              # the last message kept (simulated s)
    problem: str | None = None        # why the original stopped where it did
    original: Path | None = None      # the original, kept as <name>.partial
    video: Path | None = None
    video_frames: int = 0
    summary: Path | None = None

    def report(self) -> list[str]:
        """One line per thing done, for the CLI."""
        if not self.recovered:
            lines = [f"{self.mcap}: complete (it has its footer and every part reads); nothing to recover"]
        else:
            lines = [f"{self.mcap}: recovered {self.messages} messages up to t = {self.t_end_s:.1f} s "
                     f"({self.problem}); the original is kept as {self.original}"]
        if self.video is not None:
            lines.append(f"{self.video}: rebuilt from the log's {self.video_frames} frames")
        if self.summary is not None:
            lines.append(f"{self.summary}: written from the {'recovered ' if self.recovered else ''}log")
        return lines


def _free_name(path: Path) -> Path:
    """``path`` + .partial, or .partial.1, .partial.2 ... if that exists: never overwrite a kept original."""
    candidate, k = path.with_name(path.name + PARTIAL_SUFFIX), 0
    while candidate.exists():
        k += 1
        candidate = path.with_name(f"{path.name}{PARTIAL_SUFFIX}.{k}")
    return candidate


def _needs_recovery(path: Path) -> bool:
    """True when the file does not end in a footer, or a part of it does not read (read
    sequentially, so a long log costs a pass)."""
    walk = Walk(size=path.stat().st_size)
    for _ in readable_records(path, walk):
        pass
    return not walk.footer or bool(walk.damaged)


def _write_error(path: Path, tmp: Path, exc: OSError) -> UserError:
    """The one line for a recovered copy that could not be written: the original is untouched."""
    if disk_full(exc):
        return UserError(f"{path}: cannot recover it: no space left on the device for the recovered copy "
                         f"beside it ({tmp}); the original is untouched")
    return UserError(f"{tmp}: cannot write the recovered log ({exc.strerror or exc}); the original is untouched")


def write_text_replacing(path: Path, text: str) -> None:
    """``path.write_text(text)`` that never leaves a partial file: written beside, flushed to the
    disk, then renamed over ``path`` (a full disk leaves the old file, or none, never an empty one)."""
    tmp = path.with_name(path.name + ".writing")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _check_copy(tmp: Path, messages: int) -> None:
    """The recovered copy read back: it must end in its footer, read whole, and hold every message."""
    walk = Walk(size=tmp.stat().st_size)
    n = sum(isinstance(rec, Message) for rec in readable_records(tmp, walk))
    if not walk.footer or walk.damaged or n != messages:
        raise UserError(f"{tmp}: the recovered copy does not read back whole ({n} of {messages} messages"
                        f"{'; ' + walk.describe() if walk.describe() else ''}); the original is untouched")


class _FrameSink:
    """Decodes the logged JPEGs into a video at the camera's rate, opened at the first frame."""

    def __init__(self, path: Path | None, fps: float) -> None:
        self.path, self.fps = path, fps
        self.tmp = path.with_name(path.name + ".recovering") if path is not None else None
        self.writer = None
        self.frames = 0

    def add(self, data: bytes) -> None:
        if self.tmp is None:
            return
        bgr = cv2.imdecode(np.frombuffer(IMAGE_CODEC.decode(data), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            return                                   # an undecodable frame: skip it, keep the rest
        if self.writer is None:
            from rain_twin.runlog.video import VideoWriter
            self.writer = VideoWriter(self.tmp, self.fps, (bgr.shape[1], bgr.shape[0]))
        self.writer.write(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        self.frames += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _camera_fps(scenario_json: str | None) -> float:
    try:
        fps = float(json.loads(scenario_json or "{}").get("camera_hz", DEFAULT_FPS))
    except (ValueError, TypeError, AttributeError):
        return DEFAULT_FPS
    return fps if math.isfinite(fps) and 0 < fps <= 1000 else DEFAULT_FPS


def recover_mcap(path: Path | str, video: Path | str | None = None) -> Recovery:
    """Rewrite a footerless MCAP into a complete, indexed one holding every readable record.

    The messages keep their bytes, channels, topics and times; the summary, indexes and
    footer are written anew. The original is renamed to ``<name>.partial`` (never
    overwritten). With ``video``, the /overhead/image frames become that mp4 (replacing
    it, the old one kept as ``<video>.partial``). A complete log is left alone.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such run log")
    if not _needs_recovery(path):
        return Recovery(path, recovered=False)
    walk = Walk(size=path.stat().st_size)
    tmp = path.with_name(path.name + ".recovering")
    schemas: dict[int, Schema] = {}
    channel_ids: dict[int, int] = {}            # old channel id -> new one
    schema_ids: dict[int, int] = {}             # old schema id -> new one
    image_channels: set[int] = set()
    n = 0
    t_end = 0
    scenario_ok = False                         # a scenario record that decodes
    frames: _FrameSink | None = None
    try:
        out = open(tmp, "wb")                   # noqa: SIM115 -- closed in finally
    except OSError as exc:
        raise _write_error(path, tmp, exc) from None
    try:
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression=_best_compression())
        started = False
        for rec in readable_records(path, walk):
            if isinstance(rec, Header):
                writer.start(profile=rec.profile, library=rec.library or LIBRARY)
                started = True
                continue
            if not started:
                writer.start(library=LIBRARY)
                started = True
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id in channel_ids or (rec.schema_id and rec.schema_id not in schema_ids):
                    continue
                channel_ids[rec.id] = writer.register_channel(rec.topic, rec.message_encoding,
                                                              schema_ids.get(rec.schema_id, 0), rec.metadata)
                schema = schemas.get(rec.schema_id)
                if rec.topic == IMAGE_TOPIC and schema is not None and schema.name == IMAGE_CODEC.schema_name:
                    image_channels.add(rec.id)
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, rec.metadata)
                if rec.name == "scenario":
                    try:
                        scenario_ok = scenario_ok or isinstance(json.loads(rec.metadata.get("json", "")), dict)
                    except ValueError:
                        pass
                if rec.name == "scenario" and frames is None:
                    frames = _FrameSink(Path(video) if video is not None else None,
                                        _camera_fps(rec.metadata.get("json")))
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                writer.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                   rec.sequence)
                n += 1
                t_end = max(t_end, rec.log_time)
                if rec.channel_id in image_channels:
                    if frames is None:
                        frames = _FrameSink(Path(video) if video is not None else None, DEFAULT_FPS)
                    try:
                        frames.add(rec.data)
                    except Exception:        # noqa: BLE001 -- a bad frame does not stop the recovery
                        pass
        if n == 0 and (not scenario_ok or walk.damaged):
            # no scenario and no message: nothing a replay could read (a run killed before its
            # first record, or not a run log); leave the file as it is
            raise UserError(f"{path}: nothing readable to recover ({walk.size} bytes"
                            f"{'' if not walk.describe() else '; ' + walk.describe()})")
        if not started:
            writer.start(library=LIBRARY)
        problem = walk.describe() or f"truncated: no footer after the last record (byte {walk.end})"
        writer.add_metadata(RECOVERY_METADATA, {"json": dumps({
            "problem": problem, "messages": n, "t_end_s": t_end / NS, "original_bytes": walk.size,
            "readable_bytes": walk.end, "damaged": [
                {"start": d.start, "end": d.end, "why": d.why, "messages": d.messages, "t0_ns": d.t0, "t1_ns": d.t1}
                for d in walk.damaged]}), "problem": problem})
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
        out.close()
        _check_copy(tmp, n)
        original = _free_name(path)
        try:
            os.link(path, original)             # the original keeps its bytes under .partial ...
        except OSError:
            os.replace(path, original)          # (a file system without hard links)
        os.replace(tmp, path)                   # ... and the checked copy takes its name at once
    except BaseException as exc:
        out.close()
        tmp.unlink(missing_ok=True)
        if frames is not None:
            frames.close()
            if frames.tmp is not None:
                frames.tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise _write_error(path, tmp, exc) from None
        raise
    result = Recovery(path, recovered=True, messages=n, t_end_s=t_end / NS, problem=problem, original=original)
    if frames is not None:
        frames.close()
        if frames.frames and frames.path is not None:
            if frames.path.exists():
                os.replace(frames.path, _free_name(frames.path))
            os.replace(frames.tmp, frames.path)
            result.video, result.video_frames = frames.path, frames.frames
    return result


def recover_run(run: Path | str, summarize: Callable[[Path], dict] | None = None) -> Recovery:
    """Recover a run folder (or its run.mcap): the MCAP completed, video.mp4 rebuilt from the
    logged frames, and summary.json written by ``summarize(mcap)`` (the CLI passes
    analysis.summarize_mcap) if the run did not get to write it."""
    run = Path(run)
    mcap = run / "run.mcap" if run.is_dir() else run
    if not mcap.is_file():
        raise UserError(f"{run}: no run.mcap there (give a run folder or its run.mcap)")
    try:
        result = recover_mcap(mcap, mcap.parent / "video.mp4")
        summary = mcap.parent / "summary.json"
        if not summary.exists() and summarize is not None:     # a complete log whose run stopped before it
            write_text_replacing(summary, json.dumps(summarize(mcap), indent=2, default=str))
            result.summary = summary
    except OSError as exc:
        raise UserError(f"{mcap}: cannot recover it ({exc.strerror or exc})") from None
    return result
