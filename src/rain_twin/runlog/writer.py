"""The run log: one MCAP file per run, readable in Foxglove and by :mod:`rain_twin.analysis`.

Everything the twin records goes through :class:`RunLog`: the overhead webcam frames
(``foxglove.CompressedImage``), the true poses (``foxglove.PoseInFrame``), a 3-D scene of
obstacles, chassis and reserved discs coloured by state (``foxglove.SceneUpdate``), and
the firmware's view of the run as JSON channels with a jsonschema each (localisation
datagrams, COAC state, GRP guards, IR bytes, wheels, I2C transfers, contacts, visual
fixes, faults, events). Timestamps are simulated-time nanoseconds (``log_time`` =
``publish_time`` = the message's own timestamp field).

Durability (docs/design/engine.md, the run log): small chunks (64 KiB), every record the MCAP writer
emits goes straight to the OS (a flushing file wrapper), so a process killed outright
leaves a file whose chunks up to the last 64 KiB are readable without a footer;
:meth:`RunLog.close` writes the summary and footer and is safe to call from ``finally``
(the mcap writer has no context manager; RunLog is one).
"""

from __future__ import annotations

import json as _json
import math
import os
import re
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer

from rain_twin.core import names, units
from rain_twin.core.errors import UserError, disk_full
from rain_twin.core.protocol import Localization, State

CHUNK_SIZE = 64 * 1024          # small chunks: a killed run loses at most ~64 KiB of tail
PROFILE = ""                    # no ROS profile: protobuf + json channels
LIBRARY = "rain-twin runlog"
# the metadata record `rain-twin recover` adds to a log it rewrote (rain_twin.runlog.recovery)
RECOVERY_METADATA = "recovery"

# --- topics -----------------------------------------------------------------------------
IMAGE_TOPIC = "/overhead/image"
SCENE_TOPIC = "/scene"
FIXES_TOPIC = "/vision/fixes"
FAULTS_TOPIC = "/faults"
EVENTS_TOPIC = "/events"
CONTROL_TOPIC = "/control/events"        # a user's inputs (engine/control.py), each at its simulated time
RADIO_FRAMES_TOPIC = "/radio/frames"     # analysis/rx.py reads it (and its loss topics) into the drop matrix
IMAGE_FRAME = "overhead"
WORLD_FRAME = "world"


def camera_image_topic(camera: str) -> str:
    """A camera's image topic: /overhead/image for the arena's camera (the one-camera run),
    /camera/<name>/image for a scenario's [[cameras]]."""
    return IMAGE_TOPIC if camera == IMAGE_FRAME else f"/camera/{camera}/image"


def pose_topic(robot_id: int) -> str:
    """``/rain<id>/truth/pose``: the chassis centre's true pose (foxglove.PoseInFrame)."""
    return f"/{names.robot_prefix(robot_id)}/truth/pose"


def robot_topic(robot_id: int, kind: str) -> str:
    """A per-robot JSON topic, e.g. ``robot_topic(1, "ir") == "/rain1/ir"`` (kinds: :data:`ROBOT_KINDS`)."""
    if kind not in ROBOT_KINDS:
        raise ValueError(f"unknown per-robot topic kind {kind!r}; known: {', '.join(ROBOT_KINDS)}")
    return f"/{names.robot_prefix(robot_id)}/{kind}"


_ROBOT_TOPIC_RE = re.compile(r"^/rain(\d+)/(.+)$")


def split_robot_topic(topic: str) -> tuple[int, str] | None:
    """``"/rain3/coac/state" -> (3, "coac/state")``; None for a topic that is not per robot."""
    m = _ROBOT_TOPIC_RE.match(topic)
    return (int(m.group(1)), m.group(2)) if m else None


# --- JSON schemas: one per kind of topic, registered on first use -------------------------
def _obj(props: Mapping[str, Any], required: Iterable[str] | None = None, title: str = "") -> dict:
    return {"$schema": "http://json-schema.org/draft-07/schema#", "title": title, "type": "object",
            "properties": dict(props), "required": list(props if required is None else required)}


_INT = {"type": "integer"}
_NUM = {"type": "number"}
_BOOL = {"type": "boolean"}
_STR = {"type": "string"}
_HEX = {"type": "string", "pattern": "^([0-9a-f]{2})*$"}
_STATE_NAMES = [s.name for s in State]
GUARD_NAMES = ("ThetaInCone", "ThetaEqPhi", "ThetaEqMax", "PhiInCone", "DistNull")

# kind -> (schema name, jsonschema). Per-robot kinds live under /rain<id>/<kind>.
ROBOT_SCHEMAS: dict[str, tuple[str, dict]] = {
    "localization": ("rain_twin.Localization", _obj({
        "raw": {**_HEX, "description": "the 12-byte datagram ID MT SX SY OR CX CY, hex"},
        "id": _INT, "mt": _INT, "sx": _INT, "sy": _INT, "or": _INT, "cx": _INT, "cy": _INT,
        "received": {**_BOOL, "description": "false if the radio dropped it for this robot"},
    }, title="localisation datagram as this robot's radio saw it")),
    "coac/state": ("rain_twin.CoacState", _obj({
        "state": {"type": "string", "enum": _STATE_NAMES, "description": "the COAC decision"},
        "apf_state": {"type": ["string", "null"]}, "grp_state": {"type": ["string", "null"]},
        "halted": _BOOL,
    }, title="COAC decision on one localisation")),
    "watchdog": ("rain_twin.Watchdog", _obj({
        "fix_age_s": {**_NUM, "description": "time since the robot's last own status datagram"},
        "command": {"type": "string", "enum": ["HOLD"],
                    "description": "HOLD ([policy] blind_hold_s); absent: HALT ([policy] fix_timeout_s)"},
    }, required=["fix_age_s"],
        title="the main process's watchdog held or halted the motors ([policy] blind_hold_s, fix_timeout_s)")),
    "grp/guards": ("rain_twin.GrpGuards", _obj(
        {**{g: _BOOL for g in GUARD_NAMES}, "touchers": _INT}, title="PSoC_GRP guards")),
    "ir": ("rain_twin.IrBytes", _obj({
        "bytes": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255},
                  "minItems": 5, "maxItems": 5, "description": "S1..S5, 255 = nothing within 50 cm"},
    }, title="PSoC_APF IR bytes")),
    "wheels": ("rain_twin.Wheels", _obj({
        "ref_dx": _NUM, "ref_sx": _NUM, "ticks_dx": _NUM, "ticks_sx": _NUM,
        "duty_dx": _NUM, "duty_sx": _NUM,
    }, title="PSoC_MOTOR PID sample: reference and measured ticks per 100 ms, signed duty")),
    "i2c": ("rain_twin.I2cTransfer", _obj({
        "addr": _INT, "rw": {"type": "string", "enum": ["r", "w"]}, "data": _HEX,
        "acked": _BOOL, "t_end_ns": _INT,
    }, title="one I2C transfer on the robot's bus")),
    "rx_fifo_drop": ("rain_twin.RxFifoDrop", _obj({
        "from_id": {**_INT, "description": "the robot id byte of the dropped datagram"},
        "mt": {**_INT, "description": "its message type byte"},
        "reason": {"type": "string", "enum": ["overflow", "flush", "superseded"],
                   "description": "overflow: it did not fit (or came while the FIFO was overflowed); "
                                  "flush: the driver's SFLUSHRX cleared it after an overflow; superseded: "
                                  "a newer datagram of the same robot replaced it (rx_driver isr_table)"},
        "seq": {**_INT, "description": "the frame's number on /radio/frames (-1: not from the radio)"},
    }, title="a datagram the CC2420's RX FIFO lost while the TMote was busy")),
    "radio_lost": ("rain_twin.RadioLost", _obj({
        "from_id": _INT, "mt": _INT, "seq": {**_INT, "description": "the frame's number on /radio/frames"},
    }, title="a frame the radio lost on its way to this robot (faults.radio_loss)")),
    "contacts": ("rain_twin.Contact", _obj({
        "other": {**_STR, "description": "the geom touched"}, "force_n": _NUM,
    }, title="chassis contact with something (force 0 = released)")),
}
GLOBAL_SCHEMAS: dict[str, tuple[str, dict]] = {
    FIXES_TOPIC: ("rain_twin.VisionFix", _obj({
        "robot_id": _INT, "x": _NUM, "y": _NUM, "theta": _NUM, "inliers": _INT,
    }, title="a recognition by the visual server (world m, rad)")),
    FAULTS_TOPIC: ("rain_twin.Fault", _obj({
        "kind": _STR, "robot_id": {"type": ["integer", "null"]}, "detail": {},
    }, title="an injected fault")),
    EVENTS_TOPIC: ("rain_twin.Event", _obj({"kind": _STR, "detail": {}}, title="a run event (e.g. a rebind)")),
    CONTROL_TOPIC: ("rain_twin.ControlEvent", _obj({
        "kind": {"type": "string", "enum": ["goal", "teleop", "release", "rebind", "pause", "resume", "step"]},
        "robot_id": {"type": ["integer", "null"]},
        "values": {"type": "object", "description": "goal: x, y (world m); teleop: linear (m/s), angular "
                                                    "(rad/s), dxv, sxv (the REMOTE bytes sent); rebind: coac; "
                                                    "step: seconds"},
    }, title="a user's input from the live view's control panel, applied at its log time")),
    RADIO_FRAMES_TOPIC: ("rain_twin.RadioFrame", _obj({
        "seq": {**_INT, "description": "the frame's number on the air"},
        "source": _STR, "id": {**_INT, "description": "the datagram's robot id byte"},
        "mt": {**_INT, "description": "its message type byte"},
        "t_start_ns": {"type": ["integer", "null"], "description": "on the air from (null: channel access failed)"},
        "t_end_ns": {"type": ["integer", "null"]}, "backoffs": _INT,
    }, title="a frame the gateway put on the air")),
}
ROBOT_KINDS = tuple(ROBOT_SCHEMAS)


def schema_for_topic(topic: str) -> tuple[str, dict]:
    """The (schema name, jsonschema) of a JSON topic; ValueError for a topic the log does not know."""
    if topic in GLOBAL_SCHEMAS:
        return GLOBAL_SCHEMAS[topic]
    split = split_robot_topic(topic)
    if split is not None and split[1] in ROBOT_SCHEMAS:
        return ROBOT_SCHEMAS[split[1]]
    known = ", ".join([*GLOBAL_SCHEMAS, *(f"/rain<id>/{k}" for k in ROBOT_SCHEMAS)])
    raise ValueError(f"no JSON schema for topic {topic!r}; known: {known}")


def localization_payload(raw: bytes, received: bool = True) -> dict:
    """The /rain<id>/localization record of one 12-byte datagram (decoded with protocol.Localization)."""
    loc = Localization.decode(raw)
    return {"raw": bytes(raw).hex(), "id": loc.robot_id, "mt": int(loc.mt), "sx": loc.sx, "sy": loc.sy,
            "or": loc.orientation, "cx": loc.cx, "cy": loc.cy, "received": bool(received)}


# --- state colours of Fig. 2.8 (RGBA 0..1) ------------------------------------------------
STATE_RGBA: dict[str, tuple[float, float, float, float]] = {
    "HOLD": (0.0, 0.39, 0.0, 1.0),            # dark green
    "HOLD_OBSTACLE": (0.95, 0.85, 0.0, 1.0),  # yellow: hold with an obstacle (Fig. 2.8)
    "STRAIGHT": (0.45, 0.9, 0.35, 1.0),       # light green
    "ROLL": (0.9, 0.1, 0.1, 1.0),             # red
    "ROLL2": (0.55, 0.15, 0.7, 1.0),          # purple
    "GOAL_REACHED": (0.15, 0.45, 0.95, 1.0),  # chosen: blue (not in Fig. 2.8)
    "HALT": (0.35, 0.35, 0.35, 1.0),          # chosen: grey
    "UNKNOWN": (0.7, 0.7, 0.7, 1.0),
}


def state_name(state: State | int | str | None) -> str:
    """A state as its name (``State.HOLD``, ``2`` and ``"hold"`` all give ``"HOLD"``; None -> ``"UNKNOWN"``)."""
    if state is None:
        return "UNKNOWN"
    if isinstance(state, str):
        return state.upper()
    try:
        return State(int(state)).name
    except ValueError:
        return "UNKNOWN"


def state_rgba(state: State | int | str | None, near_obstacle: bool = False) -> tuple[float, float, float, float]:
    """The Fig. 2.8 colour of a state (HOLD with an obstacle is yellow)."""
    name = state_name(state)
    if name == "HOLD" and near_obstacle:
        name = "HOLD_OBSTACLE"
    return STATE_RGBA.get(name, STATE_RGBA["UNKNOWN"])


def reserved_disc_world(x: Any, y: Any, theta: Any) -> tuple[Any, Any]:
    """World-frame centre of the reserved disc (:func:`units.reserved_disc_centre_world`)."""
    return units.reserved_disc_centre_world(x, y, theta)


RESERVED_RADIUS_M = units.RESERVED_RADIUS_CM / 100.0


# --- helpers ---------------------------------------------------------------------------
def _file_descriptor_set(message_class: Any) -> bytes:
    """The FileDescriptorSet of a protobuf message with its imports: an MCAP ``protobuf`` schema."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


def _stamp(t_ns: int) -> Timestamp:
    t_ns = int(t_ns)
    return Timestamp(seconds=t_ns // units.NS_PER_S, nanos=t_ns % units.NS_PER_S)


def _yaw_quat(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)), orientation=_yaw_quat(float(yaw)))


def _color(rgba: tuple[float, float, float, float], alpha: float | None = None) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a if alpha is None else alpha)


def _set_pose(p: Pose, x: float, y: float, z: float, yaw: float = 0.0) -> None:
    """Fill a Pose in place as :func:`_pose` builds it."""
    p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
    yaw = float(yaw)
    p.orientation.x, p.orientation.y = 0.0, 0.0
    p.orientation.z, p.orientation.w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def _set_color(c: Color, rgba: tuple[float, float, float, float], alpha: float | None = None) -> None:
    """Fill a Color in place as :func:`_color` builds it."""
    c.r, c.g, c.b, a = rgba
    c.a = a if alpha is None else alpha


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).hex()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__dataclass_fields__"):
        from dataclasses import asdict
        return asdict(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


# json.dumps with keyword arguments builds a new encoder on every call; one is enough
_ENCODER = _json.JSONEncoder(default=_json_default, allow_nan=False, separators=(",", ":"))


def dumps(obj: Any) -> str:
    """JSON with numpy scalars/arrays, bytes (as hex), paths and dataclasses allowed."""
    return _ENCODER.encode(obj)


def obstacle_dict(ob: Any, index: int = 0) -> dict:
    """An obstacle as ``{name, cx, cy, size_x, size_y, yaw[, height]}`` (m, rad).

    Takes a :class:`~rain_twin.world.assembly.Obstacle`, a scenario ``ObstacleConfig``,
    or a dict in either convention: ``{name, center: [x, y], size: [sx, sy], yaw_deg}``
    (``Scenario.to_dict()``) or ``{name, cx, cy, size_x, size_y, yaw}``.
    """
    if not isinstance(ob, Mapping):
        if hasattr(ob, "__dataclass_fields__"):
            from dataclasses import asdict
            ob = asdict(ob)
        else:
            ob = vars(ob)
    if "centre" in ob or "center" in ob:
        cx, cy = ob.get("centre", ob.get("center"))[:2]
    else:
        cx, cy = ob["cx"], ob["cy"]
    sx, sy = ob["size"][:2] if "size" in ob else (ob["size_x"], ob["size_y"])
    yaw = math.radians(float(ob["yaw_deg"])) if "yaw_deg" in ob else float(ob.get("yaw", 0.0))
    d = {"name": str(ob.get("name", f"obstacle_{index}")), "cx": float(cx), "cy": float(cy),
         "size_x": float(sx), "size_y": float(sy), "yaw": yaw}
    if ob.get("height") is not None:
        d["height"] = float(ob["height"])
    return d


class _FlushingFile:
    """A file whose every write reaches the OS at once: a killed process keeps its chunks.

    Unbuffered, each write whole or looped until it is (POSIX write(2) may write less than
    asked on a full disk). A write the disk refuses (ENOSPC, EDQUOT, EIO ...) truncates the
    file back to the end of the last whole write, so the log ends on a record boundary and
    reads back (footerless, as a killed run's: ``rain-twin recover``); that write and every
    later one raise the same one-line UserError naming the disk."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f = open(path, "wb", buffering=0)  # noqa: SIM115 -- closed by RunLog.close
        self._good = 0                           # bytes on the disk after the last whole write
        self.failed: UserError | None = None

    def write(self, data: bytes) -> int:
        if self.failed is not None:
            raise self.failed
        view = memoryview(data)
        try:
            done = 0
            while done < len(view):
                done += self._f.write(view[done:])
        except OSError as exc:
            self.failed = _write_failed(self.path, exc, self._good)
            try:
                os.ftruncate(self._f.fileno(), self._good)
            except OSError:
                pass
            raise self.failed from None
        self._good += done
        return done

    def tell(self) -> int:
        return self._good

    def close(self) -> None:
        self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed


def _write_failed(path: Path, exc: OSError, good: int) -> UserError:
    """The one line for a run log the disk stopped taking: which disk, and what the file keeps."""
    if disk_full(exc):
        mount = path.resolve().parent
        while not os.path.ismount(mount) and mount != mount.parent:
            mount = mount.parent
        why = f"the disk is full (no space left on the file system mounted at {mount})"
    else:
        why = f"the disk refused a write ({exc.strerror or exc})"
    return UserError(f"{path}: {why}; the log keeps the {good} bytes written before, readable "
                     f"(`rain-twin recover` completes it once there is room)")


class _NoFile:
    """The stream of a RunLog that writes through another writer (nothing to close)."""

    def close(self) -> None:
        pass


def _best_compression() -> CompressionType:
    """LZ4 first: the cheapest per chunk on the simulation's thread (JPEG payloads do not
    shrink further anyway); zstd if only it is installed; none as the last resort."""
    try:
        import lz4.frame  # noqa: F401
        return CompressionType.LZ4
    except ImportError:
        pass
    try:
        import zstandard  # noqa: F401
        return CompressionType.ZSTD
    except ImportError:
        return CompressionType.NONE


# --- one codec per topic: the writer encodes with it, the reader decodes with it -----------
@dataclass(frozen=True)
class Codec:
    """How one topic's messages are bytes: its MCAP schema and message encoding, and the pair
    ``encode(t_ns, value) -> bytes`` / ``decode(bytes) -> value`` (``decode(encode(t, v)) == v``).

    Values: a JSON topic's dict; a pose ``(x, y, theta)`` (m, rad); an image's JPEG bytes;
    the scene's ``SceneUpdate``. The MCAP ``log_time`` carries the time, so decode drops it.
    """

    schema_name: str
    schema_encoding: str            # "jsonschema" | "protobuf"
    schema_data: bytes
    message_encoding: str           # "json" | "protobuf"
    encode: Callable[[int, Any], bytes]
    decode: Callable[[bytes], Any]
    required: frozenset[str] = frozenset()     # JSON: the keys a record must have


def _json_codec(schema_name: str, schema: dict) -> Codec:
    required = frozenset(schema["required"])

    def encode(t_ns: int, obj: Mapping[str, Any]) -> bytes:
        missing = required.difference(obj)
        if missing:
            raise ValueError(f"record lacks {', '.join(sorted(missing))} (schema {schema_name})")
        return dumps(obj).encode()

    return Codec(schema_name, "jsonschema", _json.dumps(schema).encode(), "json", encode, _json.loads, required)


def _proto_codec(message_class: Any, encode: Callable[[int, Any], Any], decode: Callable[[Any], Any]) -> Codec:
    return Codec(message_class.DESCRIPTOR.full_name, "protobuf", _file_descriptor_set(message_class), "protobuf",
                 lambda t_ns, value: encode(t_ns, value).SerializeToString(),
                 lambda data: decode(message_class.FromString(data)))


def _yaw(q: Quaternion) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


_POSE_MSG = threading.local()       # one reusable PoseInFrame per thread (see _encode_pose)


def _encode_pose(t_ns: int, v: Any) -> bytes:
    """A pose as PoseInFrame bytes: the same bytes as building the message afresh
    (``PoseInFrame(timestamp=_stamp(t), frame_id=WORLD_FRAME, pose=_pose(x, y, 0, yaw))``, which
    tests/unit/test_runlog.py checks), three times faster by filling one message in place."""
    msg = getattr(_POSE_MSG, "msg", None)
    if msg is None:
        msg = _POSE_MSG.msg = PoseInFrame(frame_id=WORLD_FRAME)
    t_ns = int(t_ns)
    msg.timestamp.seconds, msg.timestamp.nanos = t_ns // units.NS_PER_S, t_ns % units.NS_PER_S
    _set_pose(msg.pose, v[0], v[1], 0.0, v[2])
    return msg.SerializeToString()


POSE_CODEC = replace(_proto_codec(
    PoseInFrame,
    lambda t_ns, v: PoseInFrame(timestamp=_stamp(t_ns), frame_id=WORLD_FRAME, pose=_pose(v[0], v[1], 0.0, v[2])),
    lambda m: (m.pose.position.x, m.pose.position.y, _yaw(m.pose.orientation))), encode=_encode_pose)
def image_codec(camera: str = IMAGE_FRAME) -> Codec:
    """A camera's JPEG frames as foxglove.CompressedImage, ``frame_id`` the camera's name."""
    return _proto_codec(
        CompressedImage,
        lambda t_ns, jpeg: CompressedImage(timestamp=_stamp(t_ns), frame_id=camera, data=bytes(jpeg), format="jpeg"),
        lambda m: m.data)


IMAGE_CODEC = image_codec(IMAGE_FRAME)
SCENE_CODEC = _proto_codec(SceneUpdate, lambda t_ns, update: update, lambda m: m)
JSON_CODEC = _json_codec("", {"type": "object", "required": []})   # a JSON topic this version does not know
GLOBAL_CODECS: dict[str, Codec] = {IMAGE_TOPIC: IMAGE_CODEC, SCENE_TOPIC: SCENE_CODEC,
                                   **{t: _json_codec(*v) for t, v in GLOBAL_SCHEMAS.items()}}
ROBOT_CODECS: dict[str, Codec] = {"truth/pose": POSE_CODEC, **{k: _json_codec(*v) for k, v in ROBOT_SCHEMAS.items()}}


def codec_for_topic(topic: str) -> Codec | None:
    """The codec of a topic the log writes (None for one it does not know)."""
    if topic in GLOBAL_CODECS:
        return GLOBAL_CODECS[topic]
    parts = topic.split("/")
    if len(parts) == 4 and parts[1] == "camera" and parts[3] == "image" and parts[2]:   # /camera/<name>/image
        return GLOBAL_CODECS.setdefault(topic, image_codec(parts[2]))
    split = split_robot_topic(topic)
    return ROBOT_CODECS.get(split[1]) if split is not None else None


# --- the writer ---------------------------------------------------------------------------
_RING = [(math.cos(a), math.sin(a)) for a in np.linspace(0.0, 2 * math.pi, 48, endpoint=False)]  # disc outline


def _robot_template(rid: int) -> SceneEntity:
    """A robot's /scene entity with every part that does not move (what RunLog.scene fills in:
    timestamp, state, the chassis' pose, the disc's pose, colour and outline, the label)."""
    d = 2 * RESERVED_RADIUS_M
    e = SceneEntity(frame_id=WORLD_FRAME, id=names.robot_prefix(rid))
    e.metadata.add(key="state", value="")
    e.cubes.add(pose=_pose(0, 0), size=Vector3(x=names.CHASSIS_LENGTH_M, y=names.CHASSIS_WIDTH_M,
                                                 z=names.CHASSIS_HEIGHT_M), color=Color(r=0.25, g=0.35, b=0.55, a=1.0))
    e.cylinders.add(pose=_pose(0, 0), size=Vector3(x=d, y=d, z=0.002), color=Color())
    e.lines.add(type=LinePrimitive.LINE_LOOP, pose=_pose(0, 0), thickness=0.006,
                points=[Point3(z=0.003) for _ in _RING], color=Color())
    e.texts.add(pose=_pose(0, 0), billboard=True, font_size=14.0, scale_invariant=True,
                color=Color(r=1, g=1, b=1, a=1), text="")
    return e


class RunLog:
    """An MCAP run log: ``RunLog(path, scenario)``, then messages, then :meth:`finish` (or :meth:`close`).

    The scenario (the resolved scenario as plain JSON-able data) is written first as
    the metadata record ``scenario`` (key ``json``); :meth:`finish` adds the record
    ``run``. Schemas and channels are registered on a topic's first message.
    Use as a context manager, or call :meth:`close` in ``finally``.
    """

    def __init__(self, path: Path | str, scenario: Mapping[str, Any], chunk_size: int = CHUNK_SIZE,
                 compression: CompressionType | None = None, *, writer: Any = None) -> None:
        """``writer``: something with the mcap ``Writer`` calls this class makes (``start``,
        ``register_schema``, ``register_channel``, ``add_message``, ``add_metadata``, ``finish``)
        to write through instead of a file of its own, e.g. rain_twin.runlog.live.FoxgloveWriter
        (the same topics, schemas and bytes to a Foxglove WebSocket server); ``path`` then
        only names the log in messages."""
        self.path = Path(path)
        self.scenario = dict(scenario)
        self._closed = False
        self._finished_run = False
        self._channels: dict[str, tuple[int, Codec]] = {}
        self._schemas: dict[str, int] = {}
        self.message_counts: dict[str, int] = {}
        self._scene_goals: dict | None = None
        self._scene_obstacles: tuple[tuple | None, list[dict]] = (None, [])
        self._scene_templates: dict[tuple, Any] = {}
        # the visual server's threads may log too: one writer call at a time
        self._lock = threading.RLock()
        try:
            self._stream = _FlushingFile(self.path) if writer is None else _NoFile()
        except OSError as exc:
            raise UserError(f"{self.path}: cannot create the run log ({exc.strerror})") from None
        try:
            self.compression = compression if compression is not None else _best_compression()
            self._writer = writer if writer is not None else Writer(self._stream, chunk_size=chunk_size,
                                                                    compression=self.compression)
            self._writer.start(profile=PROFILE, library=LIBRARY)
            meta = {"json": dumps(self.scenario)}
            for key in ("name", "seed", "policy", "coac", "arena", "localization", "recognizer"):
                if key in self.scenario and not isinstance(self.scenario[key], (dict, list)):
                    meta[key] = str(self.scenario[key])
            self._writer.add_metadata("scenario", meta)
        except BaseException:
            self._stream.close()
            raise

    # --- channels ------------------------------------------------------------------
    def _channel(self, topic: str) -> tuple[int, Codec]:
        """The channel of a topic (registered, with its schema, on first use) and its codec."""
        entry = self._channels.get(topic)
        if entry is not None:
            return entry
        codec = codec_for_topic(topic)
        if codec is None:
            schema_for_topic(topic)                  # a ValueError that names the topics the log knows
        with self._lock:
            entry = self._channels.get(topic)
            if entry is None:
                sid = self._schemas.get(codec.schema_name)
                if sid is None:
                    sid = self._writer.register_schema(name=codec.schema_name, encoding=codec.schema_encoding,
                                                       data=codec.schema_data)
                    self._schemas[codec.schema_name] = sid
                cid = self._writer.register_channel(topic=topic, message_encoding=codec.message_encoding,
                                                    schema_id=sid)
                entry = self._channels[topic] = (cid, codec)
        return entry

    def _add(self, topic: str, t_ns: int, value: Any) -> None:
        t_ns = int(t_ns)
        if t_ns < 0:
            raise ValueError(f"{topic}: negative timestamp {t_ns} ns")
        cid, codec = self._channel(topic)
        try:
            data = codec.encode(t_ns, value)
        except ValueError as exc:
            raise ValueError(f"{topic}: {exc}") from None
        with self._lock:
            if self._closed:
                raise RuntimeError(f"{self.path}: the run log is closed")
            self._writer.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data)
            self.message_counts[topic] = self.message_counts.get(topic, 0) + 1

    # --- messages ------------------------------------------------------------------
    def image(self, t_ns: int, rgb: np.ndarray, quality: int = 80, camera: str = IMAGE_FRAME) -> None:
        """A webcam frame (HxWx3 RGB uint8) as JPEG on :func:`camera_image_topic` (/overhead/image)."""
        ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:
            raise ValueError("cv2.imencode could not encode the frame as JPEG")
        self._add(camera_image_topic(camera), t_ns, jpg.tobytes())

    def pose(self, t_ns: int, robot_id: int, x: float, y: float, theta: float) -> None:
        """A robot's true pose (world frame, m, rad CCW) on /rain<id>/truth/pose."""
        self._add(pose_topic(robot_id), t_ns, (x, y, theta))

    def scene(self, t_ns: int, robots: Iterable[Mapping[str, Any]], obstacles: Iterable[Any] = ()) -> None:
        """The 3-D scene on /scene: obstacles, chassis, reserved discs coloured by state, goals.

        ``robots``: dicts with robot_id, x, y, theta, state (State, int or name) and
        optionally ``near_obstacle`` (HOLD then shows yellow, Fig. 2.8) and ``goal``
        ``(x, y)`` (default: the scenario's goal for that robot). ``obstacles``:
        anything :func:`obstacle_dict` takes (Obstacle, ObstacleConfig, scenario dicts).
        """
        stamp = _stamp(t_ns)
        if self._scene_goals is None:
            self._scene_goals = scenario_goals(self.scenario)
        goals = self._scene_goals
        if not isinstance(obstacles, tuple) or obstacles is not self._scene_obstacles[0]:
            obstacles = tuple(obstacles)       # the runner passes the same tuple each time: converted once
            self._scene_obstacles = (obstacles, [obstacle_dict(o, k) for k, o in enumerate(obstacles)])
            self._scene_templates = {}
        update = SceneUpdate()
        # Obstacles and goals do not move: each entity is built once, without its timestamp,
        # and copied into every scene (serialisation is by field number, so the bytes are
        # those of building it afresh; tests/unit/test_runlog.py checks).
        for ob in self._scene_obstacles[1]:
            key = ("obstacle", ob["name"])
            tmpl = self._scene_templates.get(key)
            if tmpl is None:
                h = float(ob.get("height", 0.12))
                tmpl = SceneEntity(frame_id=WORLD_FRAME, id=f"obstacle/{ob['name']}")
                tmpl.cubes.add(pose=_pose(ob["cx"], ob["cy"], h / 2, float(ob.get("yaw", 0.0))),
                               size=Vector3(x=float(ob["size_x"]), y=float(ob["size_y"]), z=h),
                               color=Color(r=0.55, g=0.3, b=0.2, a=1.0))
                self._scene_templates[key] = tmpl
            e = update.entities.add()
            e.CopyFrom(tmpl)
            e.timestamp.CopyFrom(stamp)
        for r in robots:
            rid = int(r["robot_id"])
            x, y, th = float(r["x"]), float(r["y"]), float(r["theta"])
            rgba = state_rgba(r.get("state"), bool(r.get("near_obstacle", False)))
            name = state_name(r.get("state"))
            # A robot's entity is copied from its template and filled in place: the bytes of
            # building it afresh (tests/unit/test_runlog.py checks), at a third of the cost (the
            # disc's 48-point outline is most of it).
            key = ("robot", rid)
            tmpl = self._scene_templates.get(key)
            if tmpl is None:
                tmpl = self._scene_templates[key] = _robot_template(rid)
            e = update.entities.add()
            e.CopyFrom(tmpl)
            e.timestamp.CopyFrom(stamp)
            e.metadata[0].value = name
            _set_pose(e.cubes[0].pose, x, y, names.CHASSIS_HEIGHT_M / 2 + 0.005, th)
            cx, cy = reserved_disc_world(x, y, th)
            cyl = e.cylinders[0]
            _set_pose(cyl.pose, cx, cy, 0.001)
            _set_color(cyl.color, rgba, 0.25)
            line = e.lines[0]
            for pt, (c, s) in zip(line.points, _RING):
                pt.x = cx + RESERVED_RADIUS_M * c
                pt.y = cy + RESERVED_RADIUS_M * s
            _set_color(line.color, rgba)
            text = e.texts[0]
            _set_pose(text.pose, x, y, 0.15)
            text.text = f"{rid} {name}"
            goal = r.get("goal", goals.get(rid))
            if goal is not None:
                gx, gy, s = float(goal[0]), float(goal[1]), 0.05
                key = ("goal", rid, gx, gy)
                tmpl = self._scene_templates.get(key)
                if tmpl is None:
                    tmpl = SceneEntity(frame_id=WORLD_FRAME, id=f"goal/{rid}")
                    tmpl.lines.add(type=LinePrimitive.LINE_LIST, pose=_pose(0, 0), thickness=0.012,
                                   points=[Point3(x=gx - s, y=gy - s, z=0.004), Point3(x=gx + s, y=gy + s, z=0.004),
                                           Point3(x=gx - s, y=gy + s, z=0.004), Point3(x=gx + s, y=gy - s, z=0.004)],
                                   color=Color(r=0.0, g=0.8, b=0.0, a=1.0))
                    self._scene_templates[key] = tmpl
                g = update.entities.add()
                g.CopyFrom(tmpl)
                g.timestamp.CopyFrom(stamp)
        self._add(SCENE_TOPIC, t_ns, update)

    def json(self, topic: str, t_ns: int, obj: Mapping[str, Any]) -> None:
        """A record on a JSON topic (the table :data:`ROBOT_SCHEMAS` / :data:`GLOBAL_SCHEMAS`).

        The required keys of the topic's schema must be present (ValueError otherwise),
        so a change of contract shows up at the first message rather than in analysis.
        """
        if self._channel(topic)[1].message_encoding != "json":
            raise ValueError(f"{topic}: not a JSON topic")
        self._add(topic, t_ns, obj)

    # --- end ------------------------------------------------------------------------
    def finish(self, stats: Mapping[str, Any]) -> None:
        """Write the metadata record ``run`` (wall_time_s, sim_time_s, interrupted, seed, rtf...) and close."""
        try:
            with self._lock:
                if not self._closed and not self._finished_run:
                    meta = {"json": dumps(dict(stats))}
                    meta.update({k: str(v) for k, v in stats.items() if not isinstance(v, (dict, list))})
                    self._writer.add_metadata("run", meta)
                    self._finished_run = True
        finally:
            self.close()

    def close(self) -> None:
        """Write the summary and footer and close the file; idempotent, safe in ``finally``."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._stream.close()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` (or :meth:`finish`) has run."""
        return self._closed

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def scenario_goals(scenario: Mapping[str, Any]) -> dict[int, tuple[float, float]]:
    """Robot id -> goal (x, y) in metres from a scenario dict (robots[i].goal as [x, y] or {x, y})."""
    out: dict[int, tuple[float, float]] = {}
    for r in scenario.get("robots", []) or []:
        rid = r.get("id", r.get("robot_id"))
        goal = r.get("goal")
        if rid is None or goal is None:
            continue
        if isinstance(goal, Mapping):
            out[int(rid)] = (float(goal["x"]), float(goal["y"]))
        else:
            out[int(rid)] = (float(goal[0]), float(goal[1]))
    return out
