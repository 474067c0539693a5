"""Read a run log back, even a truncated one: :func:`read_log` gives a :class:`Log`.

The reader streams the MCAP record by record (runlog/records.py's bounded walk, no index
needed), so a file without summary or footer -- a run killed outright -- still gives every
chunk written before the cut, and a damaged chunk costs only its own messages; it reports
``truncated=True`` and raises :class:`~rain_twin.core.errors.UserError` only when nothing
readable is left (no scenario and no message, or damaged chunks and no message). Messages are
decoded by the topic's codec in :mod:`rain_twin.runlog.writer` (the same table the writer
encodes with). :func:`readable_records` is that tolerant walk, for
:mod:`rain_twin.runlog.recovery` too.
"""

from __future__ import annotations

import json
import math
import sys
import xml.etree.ElementTree as ET
from array import array
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Metadata, Schema

from rain_twin.core import names
from rain_twin.core.errors import UserError
from rain_twin.engine.sensing import CONTACT_PERIOD_S, CONTACT_REPEAT_S
from rain_twin.engine.task import GOAL_THRESHOLD_M
from rain_twin.scenario.keys import shorten as _shown
from rain_twin.runlog.records import NS, Walk, readable_records  # noqa: F401  (NS, Walk: re-exported)
from rain_twin.runlog.writer import (
    FIXES_TOPIC,
    IMAGE_TOPIC,
    JSON_CODEC,
    RECOVERY_METADATA,
    codec_for_topic,
    obstacle_dict,
    scenario_goals,
    split_robot_topic,
)


# --- what a log holds -------------------------------------------------------------------
@dataclass
class PoseTrack:
    """A robot's true poses: time (s), x, y (m), theta (rad, unwrapped so it interpolates)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def at(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose at time(s) ``t`` by linear interpolation, held constant outside the logged span."""
        return (np.interp(t, self.t, self.x), np.interp(t, self.t, self.y), np.interp(t, self.t, self.theta))


class Rows(Sequence):
    """The records of a compact :class:`Series`, read back as dicts: each access builds a fresh
    dict from the columns (the columns are what the log's reader keeps in memory: a long
    run's records cost a few bytes per field, not a dict each)."""

    def __init__(self, keys: tuple[str, ...], cols: list[tuple[str, Any]], n: int) -> None:
        self._keys, self._cols, self._n = keys, cols, n

    def __len__(self) -> int:
        return self._n

    def _row(self, i: int) -> dict:
        return {k: _value(kind, col, i) for k, (kind, col) in zip(self._keys, self._cols)}

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self._row(j) for j in range(*i.indices(self._n))]
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(i)
        return self._row(i)

    def __iter__(self) -> Iterator[dict]:
        return (self._row(i) for i in range(self._n))


def _value(kind: str, col: Any, i: int) -> Any:
    if kind == "i":
        return int(col[i])
    if kind == "f":
        return float(col[i])
    if kind == "b":
        return bool(col[i])
    if kind == "l":
        return col[i].tolist()
    return col[i]                      # "o": the decoded object itself (a str, None, ...)


def _int_array(values: Any) -> np.ndarray:
    """Integers in the narrowest dtype that holds them all (the IR bytes fit in one byte)."""
    a = np.array(values, dtype=np.int64)
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        for dt in (np.uint8, np.int16, np.int32):
            info = np.iinfo(dt)
            if info.min <= lo and hi <= info.max:
                return a.astype(dt)
    return a


def _column(values: list) -> tuple[str, Any]:
    """The compact form of one field's values: integer (narrowest dtype), float64 and bool
    arrays, a 2-D integer array for equal-length integer lists (the IR bytes), else a list
    (strings interned: a few state names, shared)."""
    kinds = {type(v) for v in values}
    if kinds == {bool}:
        return "b", np.array(values, dtype=bool)
    if kinds == {int} and all(-2 ** 62 < v < 2 ** 62 for v in values):
        return "i", _int_array(values)
    if kinds <= {float} and kinds:
        return "f", np.array(values, dtype=float)
    if kinds == {list} and len({len(v) for v in values}) == 1 and values[0] \
            and all(type(x) is int and -2 ** 62 < x < 2 ** 62 for v in values for x in v):
        return "l", _int_array(values)
    if kinds <= {str, type(None)}:
        return "o", [sys.intern(v) if v is not None else None for v in values]
    return "o", values


def _concat(parts: list[tuple[str, Any]]) -> tuple[str, Any]:
    """One column from the compact blocks of a long topic (the blocks' kinds may differ)."""
    kinds = {k for k, _ in parts}
    if len(kinds) == 1 and kinds <= {"i", "l"}:
        return parts[0][0], _int_array(np.concatenate([np.asarray(c, dtype=np.int64) for _, c in parts]))
    if len(kinds) == 1 and kinds <= {"f", "b"}:
        return parts[0][0], np.concatenate([c for _, c in parts])
    values: list = []
    for k, c in parts:
        values.extend(_value(k, c, i) for i in range(len(c)))
    return _column(values)


class _SeriesBuilder:
    """Collects one JSON topic while the log is read: columns while every record has the same
    keys (the log's topics do), dicts for a topic whose records differ (faults, events).
    Every BLOCK records the columns so far are packed into arrays, so a long log never holds
    its records as Python objects."""

    BLOCK = 4096

    def __init__(self) -> None:
        self.t = array("q")
        self.keys: tuple[str, ...] | None = None
        self.cols: list[list] = []
        self.blocks: list[list[tuple[str, Any]]] = []      # packed columns, one list per block
        self.dicts: list[dict] | None = None

    def add(self, t_ns: int, row: dict) -> None:
        self.t.append(t_ns)
        if self.dicts is not None:
            self.dicts.append(row)
            return
        keys = tuple(row)
        if self.keys is None:
            self.keys, self.cols = keys, [[] for _ in keys]
        elif keys != self.keys:
            n = len(self.t) - 1
            packed = self._unpacked()
            self.dicts = [dict(zip(self.keys, vals)) for vals in zip(*packed)] if self.keys else [{}] * n
            self.dicts.append(row)
            self.cols, self.blocks = [], []
            return
        for col, v in zip(self.cols, row.values()):
            col.append(v)
        if self.cols and len(self.cols[0]) >= self.BLOCK:
            self.blocks.append([_column(c) for c in self.cols])
            self.cols = [[] for _ in self.keys]

    def _unpacked(self) -> list[list]:
        """Every column as a list of values again (a topic found irregular after some blocks)."""
        out = [[] for _ in (self.keys or ())]
        for block in self.blocks:
            for col, (kind, c) in zip(out, block):
                col.extend(_value(kind, c, i) for i in range(len(c)))
        for col, c in zip(out, self.cols):
            col.extend(c)
        return out

    def series(self) -> "Series":
        t = np.array(self.t, dtype=np.int64)
        order = np.argsort(t, kind="stable")         # records in log-time order, ties as logged
        in_order = bool(np.all(order == np.arange(len(t))))
        ts = t[order].astype(float) / NS
        if self.dicts is not None or self.keys is None:
            rows = self.dicts or []
            return Series(ts, rows if in_order else [rows[i] for i in order])
        if self.cols and self.cols[0]:
            self.blocks.append([_column(c) for c in self.cols])
            self.cols = [[] for _ in self.keys]
        cols = []
        for k in range(len(self.keys)):
            kind, col = _concat([block[k] for block in self.blocks]) if len(self.blocks) != 1 else self.blocks[0][k]
            if not in_order:
                if kind == "o":
                    col = [col[i] for i in order]
                else:
                    col = col[order]
            cols.append((kind, col))
        return Series(ts, Rows(self.keys, cols, len(t)))


@dataclass
class Series:
    """The records of one JSON topic in time order: ``t`` (s) and the decoded records
    (``rows``: a list of dicts, or the reader's compact :class:`Rows` with the same face)."""

    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rows: Sequence = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, key: str, default: float = math.nan) -> np.ndarray:
        """One field of every record as a float array (missing -> ``default``)."""
        rows = self.rows
        if isinstance(rows, Rows):
            if key not in rows._keys:
                return np.full(len(rows), default, dtype=float)
            kind, col = rows._cols[rows._keys.index(key)]
            if kind in ("i", "f", "b"):
                return np.asarray(col, dtype=float)
        return np.array([float(r.get(key, default)) if r.get(key) is not None else default for r in rows])

    def take(self, index: Sequence[int] | np.ndarray) -> "Series":
        """The records at ``index`` (in that order) as a Series of their own; a compact one
        stays compact (no dict per record)."""
        idx = np.asarray(index, dtype=np.int64)
        rows = self.rows
        if isinstance(rows, Rows):
            cols = [(kind, [col[i] for i in idx.tolist()] if kind == "o" else col[idx]) for kind, col in rows._cols]
            return Series(self.t[idx], Rows(rows._keys, cols, len(idx)))
        return Series(self.t[idx], [rows[i] for i in idx.tolist()])

    def values(self, key: str, default: Any = None) -> list:
        """One field of every record, as the records hold it (``default`` where a record lacks it)."""
        rows = self.rows
        if isinstance(rows, Rows):
            if key not in rows._keys:
                return [default] * len(rows)
            kind, col = rows._cols[rows._keys.index(key)]
            return [_value(kind, col, i) for i in range(len(rows))]
        return [r.get(key, default) for r in rows]

    def matrix(self, key: str, width: int) -> np.ndarray:
        """A field holding equal-length number lists (the IR bytes) as an (N, width) float array."""
        rows = self.rows
        if isinstance(rows, Rows) and key in rows._keys:
            kind, col = rows._cols[rows._keys.index(key)]
            if kind == "l":
                return np.asarray(col, dtype=float).reshape(-1, width)
        return np.array([r[key] for r in rows], dtype=float).reshape(-1, width)


@dataclass
class Log:
    """A run log as read back: scenario and run metadata, poses, and every JSON topic."""

    path: Path
    scenario: dict
    run: dict | None
    truncated: bool
    problem: str | None                    # why the log is incomplete (a cut, a CRC error...), if it is
    footer: bool                           # the file ends with its footer (a closed or recovered log)
    recovered: dict | None                 # the metadata record `recovery` of a log `rain-twin recover` rewrote
    poses: dict[int, PoseTrack]
    topics: dict[str, Series]              # every JSON topic
    topic_counts: dict[str, int]
    image_t: np.ndarray                    # times (s) of the overhead frames
    images: list[bytes] | None             # their JPEG bytes, when read with images=True
    t_end: float                           # last message time (s)
    damaged: int = 0                       # damaged chunks skipped (the others read; ``problem`` says where)

    @property
    def robot_ids(self) -> list[int]:
        """Every robot the log knows: from the scenario, the poses and the per-robot topics."""
        ids = set(self.poses) | set(scenario_goals(self.scenario)) | scenario_ids(self.scenario)
        ids |= {s[0] for s in map(split_robot_topic, self.topics) if s is not None}
        return sorted(ids)

    def robot_series(self, robot_id: int, kind: str) -> Series:
        """The JSON topic ``/rain<id>/<kind>`` (empty if never logged)."""
        return self.topics.get(f"/{names.robot_prefix(robot_id)}/{kind}", Series())

    def states(self, robot_id: int) -> Series:
        """COAC state timeline (/rain<id>/coac/state)."""
        return self.robot_series(robot_id, "coac/state")

    def localizations(self, robot_id: int) -> Series:
        """Localisation datagrams as robot ``robot_id``'s radio saw them."""
        return self.robot_series(robot_id, "localization")

    def ir(self, robot_id: int) -> tuple[np.ndarray, np.ndarray]:
        """IR bytes: times (s) and an (N, 5) array S1..S5."""
        s = self.robot_series(robot_id, "ir")
        return s.t, s.matrix("bytes", 5)

    def wheels(self, robot_id: int) -> Series:
        """PSoC_MOTOR samples: ref/ticks/duty for DX (right) and SX (left)."""
        return self.robot_series(robot_id, "wheels")

    def contacts(self, robot_id: int) -> Series:
        """Contact records of the robot's chassis."""
        return self.robot_series(robot_id, "contacts")

    @property
    def fixes(self) -> Series:
        """Visual-server recognitions (/vision/fixes)."""
        return self.topics.get(FIXES_TOPIC, Series())

    @property
    def contact_sampling(self) -> tuple[float, float]:
        """How /rain<id>/contacts was sampled: (period, repeat) s, from the scenario metadata."""
        return (float(self.scenario.get("contact_period_s", CONTACT_PERIOD_S)),
                float(self.scenario.get("contact_repeat_s", CONTACT_REPEAT_S)))

    @property
    def duration_s(self) -> float:
        """How long the run ran (simulated s): the run record's ``sim_time_s``, else (a log
        cut before its end) the last message's time. Every time axis spans this."""
        sim = _f((self.run or {}).get("sim_time_s"))
        return sim if sim is not None else self.t_end

    @property
    def goal_threshold_m(self) -> float:
        """The scenario's ``goal_threshold_m`` (default 0.10 m)."""
        return float(self.scenario.get("goal_threshold_m", GOAL_THRESHOLD_M))


# --- small helpers ----------------------------------------------------------------------------
def _f(v: Any) -> float | None:
    """A JSON-safe float (NaN/inf -> None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


# --- scenario helpers -------------------------------------------------------------------------
def scenario_obstacles(scenario: Mapping[str, Any]) -> list[dict]:
    """Obstacles of a scenario as dicts name, cx, cy, size_x, size_y, yaw (m, rad); see runlog.obstacle_dict."""
    return [obstacle_dict(ob, k) for k, ob in enumerate(scenario.get("obstacles", []) or [])]


def scenario_ids(scenario: Mapping[str, Any]) -> set[int]:
    """The ids of ``robots[i]`` (key ``id`` or ``robot_id``)."""
    return {int(r.get("id", r.get("robot_id"))) for r in scenario.get("robots", []) or []
            if r.get("id", r.get("robot_id")) is not None}


def scenario_starts(scenario: Mapping[str, Any]) -> dict[int, tuple[float, float, float]]:
    """Robot id -> start pose (x m, y m, theta rad) from ``robots[i].start``.

    ``start`` is ``[x, y, heading_deg]`` as in scenario files (degrees CCW from east),
    or a mapping ``{x, y, theta}`` with theta in radians.
    """
    out = {}
    for r in scenario.get("robots", []) or []:
        rid, s = r.get("id", r.get("robot_id")), r.get("start")
        if rid is None or s is None:
            continue
        if isinstance(s, Mapping):
            out[int(rid)] = (float(s["x"]), float(s["y"]), float(s.get("theta", 0.0)))
        else:
            out[int(rid)] = (float(s[0]), float(s[1]), math.radians(float(s[2])) if len(s) > 2 else 0.0)
    return out




# --- reading ------------------------------------------------------------------------------
def _metadata_json(rec: Metadata) -> dict:
    """The record's ``json`` key decoded (or its plain keys); ValueError if it is not a JSON object."""
    if "json" in rec.metadata:
        value = json.loads(rec.metadata["json"])
        if not isinstance(value, dict):
            raise ValueError(f"a JSON {type(value).__name__}, not an object")
        return value
    return dict(rec.metadata)


# What the analysis reads from the two metadata records, by key. Metadata sits outside the
# CRC-checked chunks, so a damaged byte there can leave valid JSON of the wrong shape.
_SCENARIO_PROBES: dict[str, Any] = {
    "robots": lambda s: (scenario_ids(s), scenario_goals(s), scenario_starts(s)),
    "obstacles": lambda s: scenario_obstacles(s),
    "goal_threshold_m": lambda s: float(s["goal_threshold_m"]),
    "contact_period_s": lambda s: float(s["contact_period_s"]),
    "contact_repeat_s": lambda s: float(s["contact_repeat_s"]),
}
_RUN_PROBES: dict[str, Any] = {k: (lambda r, k=k: _f(r[k]))
                               for k in ("sim_time_s", "wall_time_s", "setup_s", "loop_wall_s", "rtf",
                                         "real_time_factor")}


def _drop_unreadable(meta: dict, record: str, probes: dict[str, Any]) -> list[str]:
    """Remove (in place) the keys of a metadata record the analysis cannot read; their names."""
    dropped = []
    for key, probe in probes.items():
        if key in meta:
            try:
                probe(meta)
            except (KeyError, IndexError, TypeError, ValueError, AttributeError, OverflowError):
                del meta[key]
                dropped.append(f"{record}.{key}")
    return dropped


_SKIP = object()      # the decoder slot of a topic that is counted, not kept


def _decoder(channel: Channel, schema: Schema | None) -> Any:
    """The codec to decode a channel's messages with: the topic's own (runlog's table) when the
    channel matches it, any JSON topic as JSON, and None (count, do not decode) otherwise."""
    codec = codec_for_topic(channel.topic)
    if channel.message_encoding == "json":
        return codec if codec is not None and codec.message_encoding == "json" else JSON_CODEC
    if (codec is not None and schema is not None and schema.name == codec.schema_name
            and channel.message_encoding == codec.message_encoding):
        return codec
    return None


# Topics kept as decoded rows only when asked (``read_log(..., bulk=True)``): the I2C
# transfers are about half of a run's messages and nothing in the summary reads them, so a
# long run's analysis does not hold them in memory (benchmarks/bench_memory.py). They are
# still counted in ``topic_counts``.
BULK_KINDS = ("i2c",)


class LogSink:
    """Where :func:`walk_log` hands what it decodes, record by record in file order (a topic's
    records in log-time order only as far as the file is): the :class:`Log` that
    :func:`read_log` builds, or the summary folded as the file is read (analysis.summary).
    Times are the MCAP ``log_time`` (ns)."""

    def scenario(self, scenario: dict) -> None:
        """The scenario metadata record (its unreadable keys already dropped)."""

    def json_topic(self, topic: str) -> None:
        """A JSON topic's first message, before it is decoded: a log whose records on a topic
        all fail to decode still has the topic (its robot is one of the log's robots)."""

    def json(self, topic: str, t_ns: int, row: dict) -> None:
        """A decoded record of a JSON topic (always a JSON object)."""

    def pose(self, robot_id: int, t_ns: int, x: float, y: float, theta: float) -> None:
        """A true pose, theta as logged (wrapped)."""

    def image(self, t_ns: int, jpeg: bytes) -> None:
        """An overhead frame (its JPEG only when read with ``images=True``, else b"")."""


@dataclass
class Walked:
    """What :func:`walk_log` learnt besides the messages it handed on."""

    scenario: dict | None
    run: dict | None
    recovered: dict | None
    problem: str | None            # why the log is incomplete, if it is
    footer: bool
    counts: dict[str, int]         # messages per topic (those that decoded, and the skipped bulk ones)
    n_messages: int
    damaged: int = 0               # damaged parts (chunks) the walk skipped


def walk_log(path: Path | str, sink: LogSink, images: bool = False, bulk: bool = False) -> Walked:
    """Walk an MCAP run log (:func:`readable_records`: no seeking, a cut or corrupt tail
    tolerated) and hand each decoded message to ``sink``. Raises UserError (naming the
    file) only if neither the scenario nor a single message could be read. Undecodable
    messages are skipped; ``bulk=False`` counts the BULK_KINDS topics without decoding them.
    """
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: a directory, not a run log (give its run.mcap)")
    if not path.is_file():
        raise UserError(f"{path}: no such run log")
    walk = Walk(size=path.stat().st_size)
    if walk.size == 0:
        raise UserError(f"{path}: an empty file, not a run log")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    scenario: dict | None = None
    run: dict | None = None
    recovered: dict | None = None
    dropped: dict[str, list[str]] = {"scenario": [], "run": []}
    problem: str | None = None
    json_topics: set[str] = set()
    counts: dict[str, int] = {}
    n_messages = 0
    lacking = 0                                  # JSON records without a key their schema requires
    first_lacking: str | None = None             # the first of them, named

    for rec in readable_records(path, walk):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            decoders.pop(rec.id, None)
        elif isinstance(rec, Metadata):
            try:
                if rec.name == "scenario":
                    scenario = _metadata_json(rec)
                    dropped["scenario"] = _drop_unreadable(scenario, "scenario", _SCENARIO_PROBES)
                    sink.scenario(scenario)
                elif rec.name == "run":
                    run = _metadata_json(rec)
                    dropped["run"] = _drop_unreadable(run, "run", _RUN_PROBES)
                elif rec.name == RECOVERY_METADATA:
                    recovered = _metadata_json(rec)
            except ValueError as exc:   # a corrupt metadata record: keep reading the messages
                problem = problem or f"metadata '{rec.name}' is unreadable ({exc})"
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue
            if rec.channel_id not in decoders:
                skip = not bulk and (split := split_robot_topic(ch.topic)) is not None and split[1] in BULK_KINDS
                decoders[rec.channel_id] = _SKIP if skip else _decoder(ch, schemas.get(ch.schema_id))
            codec = decoders[rec.channel_id]
            if codec is _SKIP:
                counts[ch.topic] = counts.get(ch.topic, 0) + 1
                n_messages += 1
                continue
            if ch.topic == IMAGE_TOPIC:
                try:
                    value = codec.decode(rec.data) if images and codec else b""
                except Exception:     # noqa: BLE001 -- one undecodable message does not spoil the log
                    continue
                sink.image(rec.log_time, value)
            elif codec is not None and codec.message_encoding == "json":
                if ch.topic not in json_topics:
                    json_topics.add(ch.topic)
                    sink.json_topic(ch.topic)
                try:
                    row = codec.decode(rec.data)
                except Exception:     # noqa: BLE001
                    continue
                if not isinstance(row, dict):       # valid JSON, but not a record
                    continue
                if not codec.required <= row.keys():
                    # the analysis reads every key the topic's schema requires (runlog/writer.py): a
                    # record without one is skipped whole, not half-read
                    lacking += 1
                    if first_lacking is None:
                        missing = ", ".join(sorted(codec.required - row.keys()))
                        first_lacking = (f"the {_shown(ch.topic)} record at t = {rec.log_time / NS:.3f} s "
                                         f"lacks {missing}")
                    continue
                sink.json(ch.topic, rec.log_time, row)
            elif codec is not None and codec.schema_name == "foxglove.PoseInFrame":
                try:
                    x, y, th = codec.decode(rec.data)
                    rid = split_robot_topic(ch.topic)[0]
                except Exception:     # noqa: BLE001
                    continue
                sink.pose(rid, rec.log_time, x, y, th)
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            n_messages += 1

    if scenario is None and n_messages == 0:
        if walk.cut:
            raise UserError(f"{path}: truncated: the file ({walk.size} bytes) ends before its first "
                            f"complete record; nothing to read")
        why = walk.describe() or problem or "no scenario and no messages"
        raise UserError(f"{path}: not a readable rain-twin run log ({why})")
    if n_messages == 0 and walk.damaged:        # a scenario, and chunks that do not read (a bomb, say)
        raise UserError(f"{path}: no readable messages ({walk.describe()})")
    problem = walk.describe() or problem
    if problem is None and not walk.footer:
        problem = f"truncated: no footer after the last record (byte {walk.end})"
    if recovered is not None:
        problem = problem or f"recovered by `rain-twin recover` ({recovered.get('problem', '?')})"
    unreadable = (dropped["scenario"] if scenario is not None else []) + (dropped["run"] if run is not None else [])
    if unreadable:
        problem = problem or f"unreadable metadata ignored: {', '.join(unreadable)}"
    if lacking:
        problem = problem or (f"{lacking} JSON record{'s' if lacking > 1 else ''} without a field the analysis "
                              f"reads, skipped (the first: {first_lacking})")
    return Walked(scenario, run, recovered, problem, walk.footer, counts, n_messages, len(walk.damaged))


class _LogBuilder(LogSink):
    """The sink that keeps everything: poses in typed buffers, each JSON topic a _SeriesBuilder."""

    def __init__(self) -> None:
        self.poses: dict[int, tuple[array, array, array, array]] = {}    # robot -> t (ns), x, y, theta
        self.topics: dict[str, _SeriesBuilder] = {}
        self.images: list[tuple[int, bytes]] = []

    def json_topic(self, topic: str) -> None:
        self.topics[topic] = _SeriesBuilder()

    def json(self, topic: str, t_ns: int, row: dict) -> None:
        self.topics[topic].add(t_ns, row)

    def pose(self, robot_id: int, t_ns: int, x: float, y: float, theta: float) -> None:
        buf = self.poses.get(robot_id)
        if buf is None:
            buf = self.poses[robot_id] = (array("q"), array("d"), array("d"), array("d"))
        buf[0].append(t_ns)
        buf[1].append(x)
        buf[2].append(y)
        buf[3].append(theta)

    def image(self, t_ns: int, jpeg: bytes) -> None:
        self.images.append((t_ns, jpeg))


def read_log(path: Path | str, images: bool = False, bulk: bool = False) -> Log:
    """Read an MCAP run log, tolerating a missing footer or a cut/corrupt tail.

    Reads sequentially; a chunk that does not read is skipped (``damaged`` counts them,
    ``problem`` says where), a cut ends the walk, and what was readable is kept with
    ``truncated`` True. Raises UserError (naming the file) only if neither the scenario nor
    a single message could be read, or no message could and some chunk was damaged. ``images=True`` keeps the JPEGs;
    ``bulk=True`` keeps the BULK_KINDS topics' rows too (the I2C transfers).
    """
    path = Path(path)
    b = _LogBuilder()
    w = walk_log(path, b, images=images, bulk=bulk)
    poses: dict[int, PoseTrack] = {}
    for rid, (tb, xb, yb, thb) in list(b.poses.items()):
        # views on the read buffers (no copy), in log-time order (a sort only if the log is not)
        t, x, y, th = (np.frombuffer(a, dtype=d) for a, d in ((tb, np.int64), (xb, float), (yb, float), (thb, float)))
        if len(t) > 1 and not bool(np.all(t[1:] >= t[:-1])):
            order = np.argsort(t, kind="stable")   # ties as logged
            t, x, y, th = t[order], x[order], y[order], th[order]
        del b.poses[rid]
        poses[rid] = PoseTrack(t.astype(float) / NS, x, y, np.unwrap(th))
    topics: dict[str, Series] = {topic: sb.series() for topic, sb in b.topics.items()}
    b.topics.clear()
    image_rows = sorted(b.images, key=lambda r: r[0])
    all_t = [s.t[-1] for s in topics.values() if len(s)] + [p.t[-1] for p in poses.values() if len(p)]
    if image_rows:
        all_t.append(image_rows[-1][0] / NS)
    return Log(path=path, scenario=w.scenario or {}, run=w.run, truncated=w.problem is not None, problem=w.problem,
               footer=w.footer, recovered=w.recovered, poses=poses, topics=topics, topic_counts=w.counts,
               image_t=np.array([r[0] for r in image_rows], dtype=float) / NS,
               images=[r[1] for r in image_rows] if images else None,
               t_end=max(all_t) if all_t else 0.0, damaged=w.damaged)


def arena_walls(arena: str = "lab") -> list[tuple[float, float, float, float]]:
    """The arena's walls as (cx, cy, size_x, size_y) boxes, read from its MJCF."""
    path = names.ARENAS.get(arena)
    if path is None:
        return []
    walls = []
    for geom in ET.parse(path).getroot().iter("geom"):
        if geom.get("name") in names.WALL_GEOMS:
            pos = [float(v) for v in geom.get("pos", "0 0 0").split()]
            size = [float(v) for v in geom.get("size").split()]
            walls.append((pos[0], pos[1], 2 * size[0], 2 * size[1]))
    return walls
