"""The MCAP run log: a synthetic run written with RunLog (no twin) reads back exactly.

The file has its summary, the channels and schemas the contract names, the message
counts written; protobuf messages decode to the values written; JSON records obey their
jsonschemas; a log left by an exception or a Ctrl-C is complete (a killed run: test_recovery.py).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from rain_twin.core import units
from rain_twin.analysis import read_log
from rain_twin.core.protocol import Localization, State
from rain_twin.runlog.writer import (
    IMAGE_CODEC,
    IMAGE_TOPIC,
    POSE_CODEC,
    RESERVED_RADIUS_M,
    STATE_RGBA,
    RunLog,
    codec_for_topic,
    localization_payload,
    pose_topic,
    reserved_disc_world,
    split_robot_topic,
)
from rain_twin.world.assembly import Obstacle

from fakes import full_disk_after

NS = 1_000_000_000
SCENARIO = {
    "name": "synthetic", "seed": 7, "arena": "lab", "coac": "grp_apf", "camera_hz": 10.0,
    "robots": [{"robot_id": 1, "start": [-0.6, -0.3, 0.0], "goal": [0.5, -0.3]},
               {"robot_id": 2, "start": [0.6, 0.3, 180.0], "goal": [-0.5, 0.3]}],
    "obstacles": [{"name": "box_a", "center": [0.0, 0.0], "size": [0.1, 0.2], "yaw_deg": 30.0}],
    "faults": {"localization_dropout": 0.1},
}
OBSTACLES = [Obstacle("box_a", 0.0, 0.0, 0.1, 0.2, math.radians(30.0))]
STATES = [State.STRAIGHT, State.HOLD, State.ROLL, State.ROLL2]


def truth(rid: int, t: float) -> tuple[float, float, float]:
    """Robot 1 east along y=-0.3, robot 2 west along y=+0.3 with a wobble in heading, 0.3 m/s."""
    if rid == 1:
        return -0.6 + 0.3 * t, -0.3, 0.1 * math.sin(t)
    return 0.6 - 0.3 * t, 0.3, math.pi + 0.2 * math.sin(2 * t)


def write_run(path: Path, duration_s: float = 3.0, pose_hz: int = 50, chunk_size: int | None = None,
              finish: bool = True) -> dict[str, int]:
    """A two-robot run on every topic; returns the message count per topic."""
    kw = {} if chunk_size is None else {"chunk_size": chunk_size}
    rng = np.random.default_rng(0)
    log = RunLog(path, SCENARIO, **kw)
    try:
        n = int(duration_s * pose_hz)
        for k in range(n + 1):
            t = k / pose_hz
            t_ns = k * NS // pose_hz
            robots = []
            for rid in (1, 2):
                x, y, th = truth(rid, t)
                log.pose(t_ns, rid, x, y, th)
                robots.append({"robot_id": rid, "x": x, "y": y, "theta": th, "state": STATES[(k // 25) % 4]})
            if k % 5 == 0:                                           # 10 Hz: the camera and the firmware
                log.scene(t_ns, robots, OBSTACLES)
                img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
                log.image(t_ns, img)
                for rid in (1, 2):
                    x, y, th = truth(rid, t)
                    raw = Localization.from_world_pose(rid, x, y, th).encode()
                    log.json(f"/rain{rid}/localization", t_ns, localization_payload(raw, received=k % 15 != 0))
                    log.json(f"/rain{rid}/coac/state", t_ns, {"state": STATES[(k // 25) % 4].name,
                                                               "apf_state": "STRAIGHT", "grp_state": None,
                                                               "halted": False})
                    log.json(f"/rain{rid}/grp/guards", t_ns, {"ThetaInCone": True, "ThetaEqPhi": False,
                                                               "ThetaEqMax": False, "PhiInCone": True,
                                                               "DistNull": False, "touchers": np.int64(1)})
                    log.json(f"/rain{rid}/ir", t_ns, {"bytes": np.array([255, 200, 100 + k % 50, 255, 255])})
                    log.json(f"/rain{rid}/wheels", t_ns, {"ref_dx": 800, "ref_sx": 800, "ticks_dx": 790.0,
                                                           "ticks_sx": np.float32(805.0), "duty_dx": 120,
                                                           "duty_sx": -3})
                    log.json(f"/rain{rid}/i2c", t_ns, {"addr": 0x12, "rw": "w",
                                                        "data": bytes([0x7D, 0x12, 80, 80, 0x7E]),
                                                        "acked": True, "t_end_ns": t_ns + 500_000})
                log.json("/vision/fixes", t_ns, {"robot_id": 1, "x": truth(1, t)[0], "y": -0.3, "theta": 0.0,
                                                  "inliers": 42})
            if k in (40, 41, 90):
                log.json("/rain1/contacts", t_ns, {"other": "box_a", "force_n": 1.5})
        log.json("/faults", NS, {"kind": "localization_dropout", "robot_id": 2, "detail": {"p": 0.1}})
        log.json("/events", NS, {"kind": "rebind", "detail": "rain1 coac -> apf_only"})
        if finish:
            log.finish({"wall_time_s": 0.5, "sim_time_s": duration_s, "interrupted": False, "seed": 7,
                        "rtf": duration_s / 0.5})
    finally:
        log.close()
    return dict(log.message_counts)


@pytest.fixture(scope="module")
def run_file(tmp_path_factory) -> tuple[Path, dict[str, int]]:
    p = tmp_path_factory.mktemp("runlog") / "run.mcap"
    return p, write_run(p)


# --- a tiny jsonschema checker (the subset the log's schemas use) -------------------------------
_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def check(value, schema: dict, where: str = "$") -> None:
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        ok = False
        for t in types:
            if t == "integer":
                ok |= isinstance(value, int) and not isinstance(value, bool)
            elif t == "number":
                ok |= isinstance(value, (int, float)) and not isinstance(value, bool)
            else:
                ok |= isinstance(value, _TYPES[t])
        assert ok, f"{where}: {value!r} is not {types}"
    if "enum" in schema:
        assert value in schema["enum"], f"{where}: {value!r} not in {schema['enum']}"
    if "pattern" in schema:
        assert re.search(schema["pattern"], value), f"{where}: {value!r} !~ {schema['pattern']}"
    if "minimum" in schema:
        assert value >= schema["minimum"]
    if "maximum" in schema:
        assert value <= schema["maximum"]
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                check(value[key], sub, f"{where}.{key}")
    if isinstance(value, list):
        assert len(value) >= schema.get("minItems", 0) and len(value) <= schema.get("maxItems", 10**9)
        for i, item in enumerate(value):
            check(item, schema.get("items", {}), f"{where}[{i}]")


# --- tests ---------------------------------------------------------------------------------------
def test_summary_channels_schemas_and_counts(run_file):
    path, counts = run_file
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        expected = {"/overhead/image", "/scene", "/vision/fixes", "/faults", "/events", "/rain1/contacts"}
        for rid in (1, 2):
            expected |= {pose_topic(rid)} | {f"/rain{rid}/{k}" for k in
                                             ("localization", "coac/state", "grp/guards", "ir", "wheels", "i2c")}
        assert set(topics) == expected
        schema_of = {t: summary.schemas[c.schema_id] for t, c in topics.items()}
        assert schema_of["/overhead/image"].name == "foxglove.CompressedImage"
        assert schema_of["/scene"].name == "foxglove.SceneUpdate"
        assert schema_of["/rain2/truth/pose"].name == "foxglove.PoseInFrame"
        assert all(schema_of[t].encoding == "protobuf" and topics[t].message_encoding == "protobuf"
                   for t in ("/overhead/image", "/scene", "/rain1/truth/pose"))
        assert schema_of["/rain1/ir"].encoding == "jsonschema" and topics["/rain1/ir"].message_encoding == "json"
        assert schema_of["/rain1/ir"].id == schema_of["/rain2/ir"].id     # one schema per kind of topic
        by_id = summary.statistics.channel_message_counts
        assert {t: by_id[c.id] for t, c in topics.items()} == counts
        assert counts[pose_topic(1)] == 151 and counts["/overhead/image"] == 31
        assert summary.statistics.chunk_count > 1                      # 64 KiB chunks, not one big one
        meta = {m.name: m for m in reader.iter_metadata()}
        assert set(meta) == {"scenario", "run"}
        assert json.loads(meta["scenario"].metadata["json"]) == SCENARIO
        assert json.loads(meta["run"].metadata["json"])["interrupted"] is False


def test_protobuf_messages_decode_to_the_values_written(run_file):
    path, _ = run_file
    with open(path, "rb") as f:
        reader = make_reader(f)
        poses = [(m.log_time, PoseInFrame.FromString(m.data))
                 for _, _, m in reader.iter_messages(topics=[pose_topic(2)])]
    assert len(poses) == 151
    for t_ns, msg in poses[::17]:
        t = t_ns / NS
        x, y, th = truth(2, t)
        assert msg.frame_id == "world"
        assert msg.timestamp.seconds * NS + msg.timestamp.nanos == t_ns
        assert msg.pose.position.x == pytest.approx(x, abs=1e-12) and msg.pose.position.y == pytest.approx(y)
        q = msg.pose.orientation
        assert math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z) == pytest.approx(math.atan2(math.sin(th), math.cos(th)))
        assert q.x == q.y == 0.0 and q.w ** 2 + q.z ** 2 == pytest.approx(1.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        img = next(CompressedImage.FromString(m.data) for _, _, m in reader.iter_messages(topics=["/overhead/image"]))
        scenes = [SceneUpdate.FromString(m.data) for _, _, m in reader.iter_messages(topics=["/scene"])]
    assert img.format == "jpeg" and img.frame_id == "overhead" and img.data[:2] == b"\xff\xd8"
    first = {e.id: e for e in scenes[0].entities}
    assert set(first) == {"obstacle/box_a", "rain1", "rain2", "goal/1", "goal/2"}
    assert first["obstacle/box_a"].cubes[0].size.x == pytest.approx(0.1)
    disc = first["rain1"].cylinders[0]
    assert disc.size.x == pytest.approx(2 * RESERVED_RADIUS_M)
    assert (disc.pose.position.x, disc.pose.position.y) == pytest.approx(reserved_disc_world(*truth(1, 0.0)))
    ring = first["rain1"].lines[0]
    assert (ring.color.r, ring.color.g, ring.color.b) == pytest.approx(STATE_RGBA["STRAIGHT"][:3])
    later = {e.id: e for e in scenes[5].entities}                        # k = 25: HOLD
    assert (later["rain1"].lines[0].color.g) == pytest.approx(STATE_RGBA["HOLD"][1])


def test_one_codec_per_topic_is_what_the_file_holds(run_file):
    """The writer encodes and the reader decodes with runlog's codec table: each message in the
    file has the schema its codec names, decodes with it, and encodes back to the same bytes
    (the pose to the same values: its yaw goes through a quaternion)."""
    path, counts = run_file
    seen = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            codec = codec_for_topic(channel.topic)
            assert codec is not None, channel.topic
            assert (schema.name, schema.encoding, schema.data, channel.message_encoding) == (
                codec.schema_name, codec.schema_encoding, codec.schema_data, codec.message_encoding)
            value = codec.decode(message.data)
            if codec is POSE_CODEC:
                assert codec.decode(codec.encode(message.log_time, value)) == pytest.approx(value, abs=1e-12)
                assert value == pytest.approx(truth(split_robot_topic(channel.topic)[0], message.log_time / NS)[:2]
                                              + (value[2],))
            else:
                assert codec.encode(message.log_time, value) == message.data, channel.topic
            seen.add(channel.topic)
    assert seen == set(counts)
    lg = read_log(path, images=True)
    with open(path, "rb") as f:
        first_jpeg = next(m.data for _, _, m in make_reader(f).iter_messages(topics=[IMAGE_TOPIC]))
    assert lg.images[0] == IMAGE_CODEC.decode(first_jpeg) and lg.images[0][:2] == b"\xff\xd8"


def test_json_records_obey_their_schemas(run_file):
    path, _ = run_file
    n = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json":
                continue
            check(json.loads(message.data), json.loads(schema.data), channel.topic)
            n += 1
    assert n > 300
    with pytest.raises(ValueError, match="lacks"):
        with RunLog(path.with_name("bad.mcap"), SCENARIO) as log:
            log.json("/rain1/ir", 0, {"bytez": [1, 2, 3, 4, 5]})
    with pytest.raises(ValueError, match="no JSON schema"):
        with RunLog(path.with_name("bad2.mcap"), SCENARIO) as log:
            log.json("/rain1/nonsense", 0, {})


def test_localization_payload_round_trips_and_the_disc_sits_on_the_left():
    x, y, th = 0.31, -0.22, 0.7
    raw = Localization.from_world_pose(3, x, y, th).encode()
    rec = localization_payload(raw, received=False)
    assert bytes.fromhex(rec["raw"]) == raw and rec["id"] == 3 and rec["received"] is False
    # the datagram's CX/CY, back in the world, is the world-frame disc centre (to within rounding)
    cx, cy = units.px_to_world(rec["cx"], rec["cy"])
    assert (cx, cy) == pytest.approx(reserved_disc_world(x, y, th), abs=0.5 / units.PX_PER_CM / 100 * 1.5)
    # ... which is R_C to the robot's physical left: +90 deg from the heading
    lx, ly = reserved_disc_world(0.0, 0.0, 0.0)
    assert (lx, ly) == pytest.approx((0.0, units.R_C_CM / 100))


def test_a_log_closed_by_an_exception_is_complete(tmp_path):
    p = tmp_path / "boom.mcap"
    with pytest.raises(RuntimeError), RunLog(p, SCENARIO) as log:
        for k in range(100):
            log.pose(k * 10_000_000, 1, 0.01 * k, 0.0, 0.0)
        raise RuntimeError("the runner crashed")
    log.close()                                                   # idempotent
    with open(p, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 100
    lg = read_log(p)
    assert not lg.truncated and lg.run is None and len(lg.poses[1]) == 100
    # Ctrl-C in the runner: the runner's finally closes it
    p2 = tmp_path / "ctrl_c.mcap"
    log = RunLog(p2, SCENARIO)
    with pytest.raises(KeyboardInterrupt):
        try:
            log.pose(0, 1, 0.0, 0.0, 0.0)
            raise KeyboardInterrupt
        finally:
            log.close()
    assert not read_log(p2).truncated


def test_flushing_means_bytes_reach_the_os_before_close(tmp_path):
    p = tmp_path / "open.mcap"
    log = RunLog(p, SCENARIO)
    try:
        size0 = os.path.getsize(p)
        assert size0 > 0                                     # header and scenario metadata are on disk
        rng = np.random.default_rng(0)
        for k in range(20):
            log.image(k, rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
        assert os.path.getsize(p) > size0 + 64 * 1024       # finished chunks are on disk, unclosed
    finally:
        log.close()


def test_unwritable_path_is_a_user_error(tmp_path):
    from rain_twin.core.errors import UserError
    with pytest.raises(UserError, match="cannot create the run log"):
        RunLog(tmp_path / "no" / "such" / "dir" / "x.mcap", SCENARIO)


def test_a_full_disk_is_one_line_naming_it_and_the_log_keeps_what_was_written(tmp_path, monkeypatch):
    """The disk fills up mid-chunk: the write that fails (and every later one, the footer's too)
    raises one UserError naming the file system; the file is cut back to its last whole write,
    so it reads back as a killed run's log does."""
    from rain_twin.core.errors import UserError

    full_disk_after(monkeypatch, 30_000)
    p = tmp_path / "full.mcap"
    log = RunLog(p, SCENARIO, chunk_size=4096)
    with pytest.raises(UserError) as exc:
        try:
            for k in range(2000):
                log.pose(k * 10_000_000, 1, 0.001 * k, 0.0, 0.0)
        finally:
            with pytest.raises(UserError):
                log.close()                                      # the footer does not fit either
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{p}: the disk is full (no space left on the file system mounted at ")
    kept = int(re.search(r"keeps the (\d+) bytes", msg).group(1))
    assert os.path.getsize(p) == kept <= 30_000
    lg = read_log(p)
    assert lg.truncated and not lg.footer and lg.problem.startswith("truncated: no footer after the last record")
    assert 100 < len(lg.poses[1]) < 2000


def test_threads_may_log_concurrently(tmp_path):
    import threading
    p = tmp_path / "threads.mcap"
    with RunLog(p, SCENARIO) as log:
        def fixes() -> None:
            for k in range(2000):
                log.json("/vision/fixes", k * 1000, {"robot_id": 1, "x": 0.0, "y": 0.0, "theta": 0.0, "inliers": k})

        th = threading.Thread(target=fixes)
        th.start()
        for k in range(2000):
            log.pose(k * 1000, 1, 0.0, 0.0, 0.0)
        th.join()
    lg = read_log(p)
    assert not lg.truncated and len(lg.poses[1]) == 2000 and len(lg.fixes) == 2000


def test_the_pose_codec_gives_the_bytes_of_a_freshly_built_message():
    """POSE_CODEC fills one reusable message in place; its bytes are those of building the
    PoseInFrame afresh, for zero, negative-zero, whole-second and ordinary values."""
    import math as _math

    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    from rain_twin.runlog.writer import POSE_CODEC, WORLD_FRAME, _pose, _stamp

    rng = np.random.default_rng(0)
    cases = [(0, (0.0, 0.0, 0.0)), (5, (1.0, -0.0, 3.0)), (1_000_000_000, (-0.3, 0.2, -1.0)),
             (20_000_000, (0.0, 1e-300, _math.pi))]
    cases += [(int(rng.integers(0, 4 * 10 ** 12)), tuple(rng.uniform(-2, 2, 3))) for _ in range(200)]
    for t, (x, y, th) in cases:
        fresh = PoseInFrame(timestamp=_stamp(t), frame_id=WORLD_FRAME, pose=_pose(x, y, 0.0, th)).SerializeToString()
        assert POSE_CODEC.encode(t, (x, y, th)) == fresh, (t, x, y, th)
        assert POSE_CODEC.decode(fresh)[:2] == (x, y)


def test_scene_robot_entities_filled_from_templates_are_the_bytes_of_building_them_afresh(tmp_path):
    """A robot's /scene entity is copied from its template and filled in place; its bytes are
    those of building it field by field, scene after scene (states, colours, zero and negative
    zero coordinates, two robots)."""
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from mcap.reader import make_reader

    from rain_twin.core import names
    from rain_twin.runlog.writer import (_RING, RESERVED_RADIUS_M, WORLD_FRAME, Color, RunLog, _color, _pose, _stamp,
                                  reserved_disc_world, state_name, state_rgba)

    def fresh(t, r):
        rid, x, y, th = r["robot_id"], r["x"], r["y"], r["theta"]
        rgba = state_rgba(r.get("state"), bool(r.get("near_obstacle", False)))
        e = SceneEntity(timestamp=_stamp(t), frame_id=WORLD_FRAME, id=names.robot_prefix(rid))
        e.metadata.add(key="state", value=state_name(r.get("state")))
        e.cubes.add(pose=_pose(x, y, names.CHASSIS_HEIGHT_M / 2 + 0.005, th),
                    size=Vector3(x=names.CHASSIS_LENGTH_M, y=names.CHASSIS_WIDTH_M, z=names.CHASSIS_HEIGHT_M),
                    color=Color(r=0.25, g=0.35, b=0.55, a=1.0))
        cx, cy = reserved_disc_world(x, y, th)
        d = 2 * RESERVED_RADIUS_M
        e.cylinders.add(pose=_pose(cx, cy, 0.001), size=Vector3(x=d, y=d, z=0.002), color=_color(rgba, 0.25))
        ring = [Point3(x=cx + RESERVED_RADIUS_M * c, y=cy + RESERVED_RADIUS_M * s, z=0.003) for c, s in _RING]
        e.lines.add(type=LinePrimitive.LINE_LOOP, pose=_pose(0, 0), thickness=0.006, points=ring, color=_color(rgba))
        e.texts.add(pose=_pose(x, y, 0.15), billboard=True, font_size=14.0, scale_invariant=True,
                    color=Color(r=1, g=1, b=1, a=1), text=f"{rid} {state_name(r.get('state'))}")
        return e.SerializeToString()

    scenes = [(100_000_000, [{"robot_id": 1, "x": 0.0, "y": 0.0, "theta": 0.0, "state": 1},
                             {"robot_id": 2, "x": -0.0, "y": 0.3, "theta": -0.0, "state": None}]),
              (2_300_000_000, [{"robot_id": 1, "x": 0.41, "y": -0.2, "theta": 3.0, "state": 4, "near_obstacle": True},
                               {"robot_id": 2, "x": 1e-9, "y": -0.7, "theta": -2.5, "state": 2}]),
              (5_000_000_000, [{"robot_id": 1, "x": -0.5, "y": 0.25, "theta": 1.0, "state": 0}])]
    path = tmp_path / "r.mcap"
    log = RunLog(path, {"robots": []})
    try:
        for t, robots in scenes:
            log.scene(t, robots)
    finally:
        log.close()
    with open(path, "rb") as f:
        got = [SceneUpdate.FromString(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/scene"]
    assert len(got) == len(scenes)
    for upd, (t, robots) in zip(got, scenes):
        ents = {e.id: e.SerializeToString() for e in upd.entities}
        for r in robots:
            assert ents[names.robot_prefix(r["robot_id"])] == fresh(t, r), (t, r)


def test_scene_entities_built_once_carry_each_scenes_own_timestamp(tmp_path):
    """/scene copies the static obstacle and goal entities from templates: every scene's
    copies carry that scene's timestamp, and their bytes are a freshly built entity's."""
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    from rain_twin.runlog.writer import WORLD_FRAME, RunLog, _pose, _stamp

    obstacles = ({"name": "b", "cx": 0.1, "cy": -0.2, "size_x": 0.1, "size_y": 0.3, "yaw": 0.4},)
    scen = {"robots": [{"id": 1, "start": [0, 0, 0], "goal": [0.5, 0.2]}]}
    path = tmp_path / "s.mcap"
    log = RunLog(path, scen)
    try:
        for t in (100_000_000, 2_300_000_000):
            log.scene(t, [{"robot_id": 1, "x": 0.0, "y": 0.0, "theta": 0.0, "state": 1}], obstacles)
    finally:
        log.close()
    with open(path, "rb") as f:
        scenes = [(m.log_time, SceneUpdate.FromString(m.data)) for _, ch, m in make_reader(f).iter_messages()
                  if ch.topic == "/scene"]
    assert len(scenes) == 2
    for t, upd in scenes:
        ob = next(e for e in upd.entities if e.id == "obstacle/b")
        fresh = SceneEntity(timestamp=_stamp(t), frame_id=WORLD_FRAME, id="obstacle/b")
        fresh.cubes.add(pose=_pose(0.1, -0.2, 0.06, 0.4), size=ob.cubes[0].size, color=ob.cubes[0].color)
        assert ob.SerializeToString() == fresh.SerializeToString()
        goal = next(e for e in upd.entities if e.id == "goal/1")
        assert goal.timestamp.seconds * 10 ** 9 + goal.timestamp.nanos == t
