"""The §5.3 visual server: slot semantics, the circular sender, both drivers, goals, the CLI.

The recogniser here is a tiny scripted fake: a "frame" is a one-element array holding the
frame index, and the fake returns the fixes scripted for that index. No assertion reads
the wall clock; thread joins carry timeouts only as a safety net.
"""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass

import numpy as np
import pytest

from rain_twin.apps import vision_cli
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import Localization, MsgType
from rain_twin.core.units import cm_to_world, px_to_world
from rain_twin.vision.robot_db import RobotDB
from rain_twin.vision.server import (
    RECOGNITION_LATENCY_S,
    SlotTable,
    StateVector,
    VisualServer,
    marker_recognised_at,
    vector_from_world,
)

SAFETY_TIMEOUT_S = 30.0   # a safety net for thread joins, never part of an assertion


@dataclass(frozen=True)
class FakeFix:
    robot_id: int
    x_m: float
    y_m: float
    theta_rad: float


class ScriptedRecognizer:
    """``detect(frame)`` returns ``script[frame index]``; records the predictions it was given."""

    def __init__(self, script: dict[int, list[FakeFix]]) -> None:
        self.script = script
        self.predicted: list[dict | None] = []

    def detect(self, image, predicted):
        self.predicted.append(predicted)
        return list(self.script.get(int(np.asarray(image).flat[0]), []))


def frame(k: int) -> np.ndarray:
    return np.array([k], dtype=np.int64)


def noisy_script(n_frames: int, seed: int, every: dict[int, int]) -> dict[int, list[FakeFix]]:
    """Robot r recognised every ``every[r]``-th frame, with seeded pose noise."""
    rng = np.random.default_rng(seed)
    script: dict[int, list[FakeFix]] = {}
    for k in range(n_frames):
        fixes = []
        for r, period in every.items():
            if k % period == 0:
                x, y = -0.5 + 0.1 * r + 0.01 * k, 0.2 - 0.05 * r
                fixes.append(FakeFix(r, x + rng.normal(0, 0.003), y + rng.normal(0, 0.003),
                                     0.3 * r + rng.normal(0, 0.02)))
        script[k] = fixes
    return script


def vec(n: int) -> StateVector:
    return StateVector(n, n, n % 360, n, n)


# --- the shared structure -----------------------------------------------------------------
def test_unsent_result_is_overwritten_by_newer():
    table = SlotTable([1, 2])
    table.write([(1, vec(10), False)], stamp=0.0)
    table.write([(1, vec(11), False)], stamp=0.1)   # sender had no time to send the first
    item = table.take_next()
    assert item.robot_id == 1 and item.state == vec(11) and item.stamp == 0.1
    table.sent()
    assert table.take_next() is None                 # the overwritten one is gone
    s1 = table.snapshot()[0]
    assert (s1.written, s1.overwritten, s1.sent, s1.valid) == (2, 1, 1, False)


def test_status_does_not_overwrite_an_unsent_goal():
    table = SlotTable([1])
    table.write([(1, vec(5), True)], stamp=0.0)
    table.write([(1, vec(6), False)], stamp=0.1)
    item = table.take_next()
    assert item.goal and item.state == vec(5)
    table.sent()
    table.write([(1, vec(7), False)], stamp=0.2)     # once the goal is out, statuses flow again
    assert table.take_next().state == vec(7)
    assert table.snapshot()[0].dropped_behind_goal == 1


def test_take_before_sent_is_a_bug():
    table = SlotTable([1, 2])
    table.write([(1, vec(1), False), (2, vec(2), False)], 0.0)
    table.take_next()
    with pytest.raises(RuntimeError, match="sent"):
        table.take_next()


def test_circular_scan_does_not_starve_a_robot_seen_rarely():
    """Sender slower than the recogniser: robot 1 rewritten before every take, robot 3 every 10th.

    A scan that always started at slot 0 would send robot 1 forever; the circular scan
    sends every one of robot 3's results (one take late at most).
    """
    table = SlotTable([1, 2, 3])
    sent: list[int] = []
    written_3 = 0
    for k in range(30):
        batch = [(1, vec(k), False)]
        if k % 10 == 0:
            batch.append((3, vec(100 + k), False))
            written_3 += 1
        table.write(batch, stamp=float(k))
        item = table.take_next()          # one send per recognition
        sent.append(item.robot_id)
        table.sent()
    assert sent.count(3) == written_3 == 3
    s3 = table.snapshot()[2]
    assert s3.overwritten == 0 and s3.sent == 3
    # robot 3 waits one take the first time (the scan starts at slot 1), none afterwards:
    # the last sent is robot 1, so the scan starts past it
    assert [i for i, r in enumerate(sent) if r == 3] == [1, 10, 20]
    # robot 1 pays for it: on the three takes that went to robot 3, its unsent result was overwritten
    assert sent.count(1) == 27 and table.snapshot()[0].overwritten == 3


def test_lockstep_rare_robot_every_fix_sent_in_circular_order():
    script = noisy_script(30, seed=0, every={1: 1, 3: 10})
    server = VisualServer(ScriptedRecognizer(script), [1, 2, 3])
    out = []
    for k in range(30):
        out.append([e.robot_id for e in server.step(frame(k), k * RECOGNITION_LATENCY_S)])
    assert sum(ids.count(3) for ids in out) == 3 and sum(ids.count(1) for ids in out) == 30
    # one marker recognised, one write, one send: a frame's datagrams go out in recognition order
    assert out[0] == [1, 3] and out[10] == [1, 3] and out[20] == [1, 3]
    assert all(ids == [1] for k, ids in enumerate(out) if k % 10)


def test_lockstep_spreads_a_frames_datagrams_over_its_recognition_time():
    """§5.1/§5.3: the server sends at each marker recognition, so 4 robots' datagrams of one
    frame leave 25 ms apart (an equal share of the 100 ms frame per marker model), not as a
    burst; an unrecognised robot keeps its share of the time."""
    script = {0: [FakeFix(i, 0.1 * i, 0, 0) for i in (4, 2, 1)]}      # robot 3 not found
    server = VisualServer(ScriptedRecognizer(script), [1, 2, 3, 4], latency_s=0.1, send_gap_s=0.001)
    out = server.step(frame(0), 2.0)
    assert [e.robot_id for e in out] == [1, 2, 4]
    assert [e.t_s for e in out] == pytest.approx([2.025, 2.05, 2.1])
    assert marker_recognised_at(2.0, 3, 4, 0.1) == pytest.approx(2.1)
    # with no recognition time the sender is the bottleneck: send_gap_s apart
    instant = VisualServer(ScriptedRecognizer(script), [1, 2, 3, 4], latency_s=0.0, send_gap_s=0.001)
    assert [e.t_s for e in instant.step(frame(0), 2.0)] == pytest.approx([2.0, 2.001, 2.002])


# --- lock-step mode -----------------------------------------------------------------------
def run_lockstep(script, n_frames, ids=(1, 2, 3), period=RECOGNITION_LATENCY_S):
    sink: list[bytes] = []
    server = VisualServer(ScriptedRecognizer(script), ids, sink.append)
    emitted = []
    for k in range(n_frames):
        emitted += server.step(frame(k), k * period)
    assert [e.datagram for e in emitted] == sink
    return emitted


def test_lockstep_is_deterministic():
    a = run_lockstep(noisy_script(50, seed=7, every={1: 1, 2: 3, 3: 7}), 50)
    b = run_lockstep(noisy_script(50, seed=7, every={1: 1, 2: 3, 3: 7}), 50)
    assert a == b and len(a) > 50
    c = run_lockstep(noisy_script(50, seed=8, every={1: 1, 2: 3, 3: 7}), 50)
    assert [e.datagram for e in a] != [e.datagram for e in c]


def test_lockstep_times_and_skipped_frames():
    script = {0: [FakeFix(1, 0, 0, 0), FakeFix(2, 0.2, 0, 0)], 1: [FakeFix(1, 0, 0, 0)],
              3: [FakeFix(2, 0.2, 0, 0)]}
    server = VisualServer(ScriptedRecognizer(script), [1, 2], latency_s=0.1, send_gap_s=0.002)
    e0 = server.step(frame(0), 1.0)
    assert [(e.robot_id, e.t_s, e.frame_t_s) for e in e0] == [(1, 1.05, 1.0), (2, 1.1, 1.0)]
    assert server.step(frame(1), 1.05) == []          # recogniser still busy with frame 0: skipped
    assert server.frames_skipped == 1
    e3 = server.step(frame(3), 1.1)
    assert [(e.robot_id, e.t_s) for e in e3] == [(2, pytest.approx(1.2))]


def test_recogniser_gets_last_poses_as_prediction():
    """Whole-frame search (None) until every robot was seen once, then the last poses."""
    script = {0: [FakeFix(1, 0.1, 0.2, 0.3)], 1: [], 2: [FakeFix(2, -0.1, 0, 1.0)], 3: []}
    rec = ScriptedRecognizer(script)
    server = VisualServer(rec, [1, 2])
    for k in range(4):
        server.step(frame(k), k * 0.1)
    assert rec.predicted == [None, None, None, {1: (0.1, 0.2, 0.3), 2: (-0.1, 0.0, 1.0)}]


def test_status_datagram_bytes():
    """World (0, 0) is the floor's centre pixel (320, 240); heading -pi/2 world = 90 deg firmware.

    Disc centre in the firmware frame: (97 + 15 sin 90, 72.75 - 15 cos 90) cm = (112, 72.75) cm
    -> 112 * 640/194 = 369.48 -> 369 px, 240 px.
    """
    server = VisualServer(ScriptedRecognizer({0: [FakeFix(2, 0.0, 0.0, -math.pi / 2)]}), [2])
    (em,) = server.step(frame(0), 0.0)
    assert em.datagram == bytes([0x02, 0x01, 0x01, 0x40, 0x00, 0xF0, 0x00, 0x5A, 0x01, 0x71, 0x00, 0xF0])
    assert em.localization() == Localization(2, MsgType.STATUS, 320, 240, 90, 369, 240)
    assert em.t_s == RECOGNITION_LATENCY_S


def test_fields_are_clamped_into_u16():
    # a robot on the top-left corner heading +x (firmware 0 deg): its disc centre is above the image
    x, y = px_to_world(2.0, 10.0)
    v = vector_from_world(x, y, 0.0)
    assert (v.sx, v.sy, v.orientation, v.cx) == (2, 10, 0, 2) and v.cy == 0


def test_server_refuses_ids_beyond_the_firmware_masks():
    with pytest.raises(UserError, match=r"\[9, 12\] outside 1..8"):
        VisualServer(ScriptedRecognizer({}), [1, 9, 12])
    with pytest.raises(UserError, match="no robots"):
        VisualServer(ScriptedRecognizer({}), [])


# --- goals ---------------------------------------------------------------------------------
# Hand-computed: PX_PER_CM = 640/194; R_C = 15 cm = 49.485 px.
GOAL_320_240_0 = bytes([0x01, 0x02, 0x01, 0x40, 0x00, 0xF0, 0x00, 0x00, 0x01, 0x40, 0x00, 0xBF])
# (320, 240) px at 0 deg: disc centre (320, 240 - 49.485) = (320, 190.52) -> (320, 191) = 0x00BF


def test_goal_by_pixels():
    sink: list[bytes] = []
    server = VisualServer(ScriptedRecognizer({}), [1, 3], sink.append)
    server.set_goal_px(1, 320, 240, 0.0)
    server.set_goal_px(3, 100, 400, 90.0)
    out = server.drain(0.0)
    assert [e.datagram for e in out] == sink
    assert out[0].datagram == GOAL_320_240_0
    # (100, 400) at 90 deg: disc centre (100 + 49.485, 400) = (149.48, 400) -> (149, 400)
    assert out[1].datagram == bytes([0x03, 0x02, 0x00, 0x64, 0x01, 0x90, 0x00, 0x5A,
                                     0x00, 0x95, 0x01, 0x90])
    assert server.drain(0.1) == []                  # a goal goes out once ...
    server.resend_goals()
    assert [e.datagram for e in server.drain(0.2)] == [GOAL_320_240_0, out[1].datagram]   # ... or on demand


def test_goal_by_cm():
    """(100, 50) cm at 90 deg: S = (329.90, 164.95) -> (330, 165) px; C = (115, 50) cm -> (379.38, 164.95)."""
    server = VisualServer(ScriptedRecognizer({}), [4])
    v = server.set_goal_cm(4, 100, 50, 90.0)
    assert v == StateVector(330, 165, 90, 379, 165)
    (em,) = server.drain(0.0)
    assert em.datagram == bytes([0x04, 0x02, 0x01, 0x4A, 0x00, 0xA5, 0x00, 0x5A, 0x01, 0x7B, 0x00, 0xA5])


def test_goals_from_fixes_and_photo():
    centre = (0.0, 0.0)                                  # world origin = pixel (320, 240)
    rec = ScriptedRecognizer({5: [FakeFix(1, *centre, 0.0), FakeFix(2, *cm_to_world(100, 50), -math.pi / 2)]})
    server = VisualServer(rec, [1, 2])
    assert server.set_goals_from_image(frame(5)) == [1, 2]
    assert rec.predicted == [None]
    out = server.drain(0.0)
    assert out[0].datagram == GOAL_320_240_0
    assert out[1].localization() == Localization(2, MsgType.FINAL_STATUS, 330, 165, 90, 379, 165)
    # the same from a list of fixes
    server2 = VisualServer(ScriptedRecognizer({}), [1, 2])
    server2.set_goals_from_fixes(rec.script[5])
    assert [e.datagram for e in server2.drain(0.0)] == [e.datagram for e in out]


def test_bad_goals_are_user_errors():
    server = VisualServer(ScriptedRecognizer({}), [1])
    with pytest.raises(UserError, match=r"goal for robot 7: no robot 7 \(robots: \[1\]\)"):
        server.set_goal_px(7, 10, 10)
    with pytest.raises(UserError, match="outside the image"):
        server.set_goal_px(1, 640, 10)
    with pytest.raises(UserError, match="outside the image"):
        server.set_goal_cm(1, -1, 10)


def test_goal_pending_then_streaming():
    """A goal set before streaming goes out first; that frame's status for the robot is dropped."""
    script = {0: [FakeFix(1, 0, 0, 0), FakeFix(2, 0.3, 0, 0)], 1: [FakeFix(1, 0, 0, 0)]}
    server = VisualServer(ScriptedRecognizer(script), [1, 2])
    server.set_goal_px(1, 320, 240)
    e0 = server.step(frame(0), 0.0)
    assert [(e.robot_id, e.localization().mt) for e in e0] == [(1, MsgType.FINAL_STATUS), (2, MsgType.STATUS)]
    e1 = server.step(frame(1), 0.1)
    assert [(e.robot_id, e.localization().mt) for e in e1] == [(1, MsgType.STATUS)]


# --- threaded mode ------------------------------------------------------------------------
def per_robot(datagrams):
    out: dict[int, list[bytes]] = {}
    for d in datagrams:
        out.setdefault(d[0], []).append(d)
    return out


def test_threaded_mode_matches_lockstep_when_paced():
    """Producer paced on the sender (each frame after the previous one is sent): the same
    datagrams, each robot's in the same order (within a frame the threads may interleave)."""
    n = 40
    script = noisy_script(n, seed=3, every={1: 1, 2: 4, 3: 10})
    expected = [e.datagram for e in run_lockstep(script, n)]
    sink: list[bytes] = []
    server = VisualServer(ScriptedRecognizer(script), [1, 2, 3], sink.append)

    def paced_frames():
        for k in range(n):
            assert server.slots.wait_drained(SAFETY_TIMEOUT_S)
            yield frame(k)

    server.start(paced_frames())
    server.join(SAFETY_TIMEOUT_S)
    assert sorted(sink) == sorted(expected) and per_robot(sink) == per_robot(expected)
    assert server.frames_processed == n


def test_threaded_mode_free_running_keeps_newest():
    """Unpaced threads may overwrite unsent results, but never invent or reorder them.

    Per robot the threaded datagrams are a subsequence of lock-step's, and the newest
    result of each robot always goes out.
    """
    n = 300
    script = noisy_script(n, seed=11, every={1: 1, 2: 2, 3: 5})
    expected = per_robot(e.datagram for e in run_lockstep(script, n))
    sink: list[bytes] = []
    server = VisualServer(ScriptedRecognizer(script), [1, 2, 3], sink.append)
    server.start(frame(k) for k in range(n))
    server.join(SAFETY_TIMEOUT_S)
    got = per_robot(sink)
    assert sorted(got) == sorted(expected)
    for r, seq in got.items():
        it = iter(expected[r])
        assert all(any(d == e for e in it) for d in seq), f"robot {r}: not a subsequence"
        assert seq[-1] == expected[r][-1]
    snap = server.slots.snapshot()
    assert sum(s.sent for s in snap) == len(sink)
    assert all(s.written == s.sent + s.overwritten for s in snap)


def test_threaded_errors_are_reraised():
    class Broken:
        def detect(self, image, predicted):
            raise ValueError("boom")

    server = VisualServer(Broken(), [1])
    server.start([frame(0)])
    with pytest.raises(ValueError, match="boom"):
        server.join(SAFETY_TIMEOUT_S)

    def bad_sink(d):
        raise OSError("radio down")

    server = VisualServer(ScriptedRecognizer({0: [FakeFix(1, 0, 0, 0)]}), [1], bad_sink)
    server.start(frame(k) for k in range(1000))
    with pytest.raises(OSError, match="radio down"):
        server.join(SAFETY_TIMEOUT_S)


def test_lockstep_refused_while_threads_run():
    server = VisualServer(ScriptedRecognizer({}), [1])
    gate = threading.Event()

    def frames():
        gate.wait(SAFETY_TIMEOUT_S)
        yield frame(0)

    server.start(frames())
    try:
        with pytest.raises(RuntimeError, match="lock-step"):
            server.step(frame(0), 0.0)
    finally:
        gate.set()
        server.join(SAFETY_TIMEOUT_S)


# --- the CLI (vision_cli) --------------------------------------------------------------------


def _calibration_yaml(path):
    from rain_twin.vision.calibration import Calibration

    K = np.array([[659.0, 0, 319.5], [0, 659.0, 239.5], [0, 0, 1]])
    rvec = np.array([math.pi, 0.0, 0.0])          # R = diag(1, -1, -1), §5.2
    return Calibration(K, np.zeros(4), rvec, np.array([0.0, 0.0, 2.0]), (640, 480)).save(path)


@pytest.fixture
def lab(tmp_path):
    """A robot DB with robots 1 and 3, a calibration, and a folder of 4 frames whose pixel (0,0) is k."""
    import cv2

    db = tmp_path / "robots.db"
    with RobotDB(db) as d:
        d.add_robot(1, "172.16.1.1", [(0.0, np.zeros((8, 8), np.uint8))])
        d.add_robot(3, "172.16.1.3", [(0.0, np.full((8, 8), 200, np.uint8))])
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(4):
        img = np.full((480, 640, 3), 90, np.uint8)
        img[0, 0] = k
        cv2.imwrite(str(frames / f"frame_{k:03d}.png"), img)
    return {"db": db, "cal": _calibration_yaml(tmp_path / "cal.yaml"), "frames": frames, "tmp": tmp_path}


class PixelScriptRecognizer(ScriptedRecognizer):
    """The CLI's fake: the frame index is pixel (0, 0); checks it is built from the DB's markers."""

    def __init__(self, markers_by_id, calibration):
        assert sorted(markers_by_id) == [1, 3] and calibration.image_size == (640, 480)
        super().__init__({0: [FakeFix(1, 0.0, 0.0, -math.pi / 2)],
                          1: [FakeFix(1, 0.01, 0.0, -math.pi / 2), FakeFix(3, 0.3, 0.1, 0.0)],
                          3: [FakeFix(3, 0.3, 0.1, 0.0)]})

    def detect(self, image, predicted):
        return super().detect(np.asarray(image)[0, 0, :1], predicted)


def _run(argv, capsys):
    code = vision_cli.main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.integration
def test_cli_robots_add_list_remove(tmp_path, capsys):
    import cv2

    db = str(tmp_path / "r.db")
    assert _run(["robots", "add", "--db", db, "--id", "2", "--ip", "172.16.1.2"], capsys)[0] == 0
    from rain_twin.vision.markers import marker_views
    from rain_twin.vision.recognizer import MIN_MARKER_FEATURES

    pngs = []
    for k, (_, view) in enumerate(marker_views(5)[:2]):
        pngs += ["--marker", str(tmp_path / f"m{k}.png")]
        cv2.imwrite(pngs[-1], view)
    code, out, _ = _run(["robots", "add", "--db", db, "--id", "5", "--ip", "172.16.1.5", *pngs,
                         "--orientations", "0,180"], capsys)
    assert code == 0 and "2 marker files" in out
    # a blank marker can never be matched: refused with its feature count
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((96, 96), 255, np.uint8))
    code, _, err = _run(["robots", "add", "--db", db, "--id", "7", "--ip", "172.16.1.7", "--marker",
                         str(tmp_path / "blank.png"), "--orientations", "0"], capsys)
    assert code == 2 and f"blank.png: 0 SIFT features; expected at least {MIN_MARKER_FEATURES}" in err
    code, out, _ = _run(["robots", "list", "--db", db], capsys)
    from rain_twin.vision.markers import VIEW_ANGLES_DEG

    assert code == 0 and out.split("\n")[1:3] == [f"  2  172.16.1.2       {len(VIEW_ANGLES_DEG)}",
                                                  "  5  172.16.1.5       2"]
    assert _run(["robots", "modify", "--db", db, "--id", "5", "--ip", "172.16.1.55"], capsys)[0] == 0
    assert _run(["robots", "remove", "--db", db, "--id", "2"], capsys)[0] == 0
    with RobotDB(db, create=False) as d:
        assert [(r.robot_id, r.ip) for r in d.robots()] == [(5, "172.16.1.55")]
    code, _, err = _run(["robots", "remove", "--db", db, "--id", "2"], capsys)
    assert code == 2 and "no robot 2" in err
    code, _, err = _run(["robots", "add", "--db", db, "--id", "6", "--ip", "1.2.3.4", *pngs,
                         "--orientations", "0"], capsys)
    assert code == 2 and "1 angles for 2 --marker files" in err
    code, _, err = _run(["robots", "list", "--db", str(tmp_path / "none.db")], capsys)
    assert code == 2 and "no such file" in err
    with pytest.raises(SystemExit) as exc:          # argparse: id out of range
        vision_cli.main(["robots", "add", "--db", db, "--id", "17", "--ip", "1.2.3.4"])
    assert exc.value.code == 2


@pytest.mark.integration
def test_cli_visual_server_prints_and_sends(lab):
    import io

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(SAFETY_TIMEOUT_S)
    port = rx.getsockname()[1]
    try:
        args = vision_cli.build_parser().parse_args(
            ["visual-server", "--images", str(lab["frames"]), "--calibration", str(lab["cal"]),
             "--db", str(lab["db"]), "--send", f"udp://127.0.0.1:{port}", "--print", "--fps", "10",
             "--goal-px", "3,320,240"])
        out = io.StringIO()
        assert vision_cli.run_visual_server(args, PixelScriptRecognizer, out=out) == 0
        received = [rx.recv(64) for _ in range(5)]
    finally:
        rx.close()
    lines = out.getvalue().splitlines()
    rows = [ln for ln in lines if ln.startswith("t=")]
    assert all(" px sy=" in r and " deg cx=" in r for r in rows), rows       # the fields name their units
    assert [r.split()[0:4] for r in rows] == [
        ["t=", "0.000", "s", "id=3"],      # the typed goal, before the first frame
        # robots 1 and 3 in the database: each marker a half of the 100 ms frame
        ["t=", "0.050", "s", "id=1"], ["t=", "0.150", "s", "id=1"], ["t=", "0.200", "s", "id=3"],
        ["t=", "0.400", "s", "id=3"]]
    assert "FINAL_STATUS" in rows[0] and rows[0].endswith(GOAL_320_240_0.hex(" ").replace("01 02", "03 02", 1))
    assert rows[1].endswith("01 01 01 40 00 f0 00 5a 01 71 00 f0")
    assert [bytes.fromhex(r.split("  ")[-1]) for r in rows] == received
    assert lines[-1].startswith("# 4 frames recognised, 0 skipped")


@pytest.mark.integration
@pytest.mark.parametrize("case, match", [
    ("missing_video", "--video .*: no such file"),
    ("bad_video", "OpenCV cannot open it as a video|no frame could be read"),
    ("empty_images", "no image files"),
    ("bad_image", "not a PNG, JPEG, BMP, TIFF or PNM .*image"),
    ("missing_cal", "calibration file .* does not exist"),
    ("incomplete_cal", "calibration file .*: key 'camera_matrix' is missing"),
    ("garbage_cal", "--calibration .*: not an OpenCV FileStorage YAML calibration"),
    ("missing_db", "no such file"),
    ("empty_db", "empty.db: the file is empty"),
    ("bad_db", "not an SQLite robot database"),
    ("bad_send", "expected udp://HOST:PORT"),
    ("size_mismatch", "calibrated for 640x480 px, but the frames are 320x240"),
    ("later_size_mismatch", "frame_009.png: 320x240 px, but the first frame \\(frame_000.png\\) is 640x480 px"),
])
def test_cli_visual_server_user_errors(lab, capsys, case, match):
    import cv2

    tmp = lab["tmp"]
    argv = {"src": ["--images", str(lab["frames"])], "cal": str(lab["cal"]), "db": str(lab["db"]), "extra": []}
    if case == "missing_video":
        argv["src"] = ["--video", str(tmp / "nope.avi")]
    elif case == "bad_video":
        (tmp / "junk.avi").write_bytes(b"not a video" * 100)
        argv["src"] = ["--video", str(tmp / "junk.avi")]
    elif case == "empty_images":
        (tmp / "empty").mkdir()
        argv["src"] = ["--images", str(tmp / "empty")]
    elif case == "bad_image":
        (tmp / "broken").mkdir()
        (tmp / "broken" / "a.png").write_bytes(b"\x89PNG but not really")
        argv["src"] = ["--images", str(tmp / "broken")]
    elif case == "missing_cal":
        argv["cal"] = str(tmp / "nope.yaml")
    elif case == "incomplete_cal":
        (tmp / "bad.yaml").write_text("%YAML:1.0\n---\nimage_width: 640\n")
        argv["cal"] = str(tmp / "bad.yaml")
    elif case == "garbage_cal":
        (tmp / "bad.yaml").write_text("garbage")
        argv["cal"] = str(tmp / "bad.yaml")
    elif case == "missing_db":
        argv["db"] = str(tmp / "nope.db")
    elif case == "empty_db":
        (tmp / "empty.db").write_bytes(b"")
        argv["db"] = str(tmp / "empty.db")
    elif case == "bad_db":
        (tmp / "bad.db").write_text("garbage " * 100)
        argv["db"] = str(tmp / "bad.db")
    elif case == "bad_send":
        argv["extra"] = ["--send", "tcp://127.0.0.1:1010"]
    elif case == "size_mismatch":
        (tmp / "small").mkdir()
        cv2.imwrite(str(tmp / "small" / "a.png"), np.zeros((240, 320, 3), np.uint8))
        argv["src"] = ["--images", str(tmp / "small")]
    elif case == "later_size_mismatch":
        cv2.imwrite(str(lab["frames"] / "frame_009.png"), np.zeros((240, 320, 3), np.uint8))
    code, out, err = _run(["visual-server", *argv["src"], "--calibration", argv["cal"], "--db", argv["db"],
                           *argv["extra"]], capsys)
    assert code == 2, (out, err)
    assert err.startswith("rain-twin: error: ") and len(err.strip().splitlines()) == 1
    assert re.search(match, err), err


@pytest.mark.system
def test_cli_visual_server_error_exit_code_in_a_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "rain_twin.apps.vision_cli", "visual-server", "--video",
                           str(tmp_path / "missing.mp4"), "--calibration", "c.yaml", "--db", "r.db"],
                          check=False, capture_output=True, text=True, timeout=SAFETY_TIMEOUT_S)
    assert proc.returncode == 2
    assert "--video" in proc.stderr and "no such file" in proc.stderr and "Traceback" not in proc.stderr


def test_udp_target_parsing():
    assert vision_cli.parse_udp_target("udp://127.0.0.1:1010") == ("127.0.0.1", 1010)
    assert vision_cli.parse_udp_target("udp://localhost:5000") == ("localhost", 5000)
    for bad in ("udp://127.0.0.1", "127.0.0.1:1010", "udp://robot.lan:1010", "udp://127.0.0.1:99999"):
        with pytest.raises(UserError, match="--send"):
            vision_cli.parse_udp_target(bad)


# --- end to end with the real SIFT recogniser, on a synthetic recording ------------------------
def _paste_marker(frame_rgb, calibration, robot_id, x, y, theta):
    """Draw robot ``robot_id``'s marker view, projected through the calibration, at a world pose."""
    import cv2

    from rain_twin.core import names
    from rain_twin.vision import markers as mk

    z = names.MARKER_TOP_Z_M
    view = mk.marker_view(mk.marker_texture(robot_id), math.degrees(theta),
                          round(2 * names.MARKER_SIZE_M * calibration.pixels_per_metre(z)))
    n = view.shape[0]
    c, s = (n - 1) / 2, mk.view_scale_m_per_px(view)
    src = np.array([[0, 0], [n - 1, 0], [n - 1, n - 1], [0, n - 1]], np.float32)
    world = np.column_stack([x + (src[:, 0] - c) * s, y - (src[:, 1] - c) * s, np.full(4, z)])
    H = cv2.getPerspectiveTransform(src, calibration.project(world).astype(np.float32))
    h, w = frame_rgb.shape[:2]
    warped = cv2.warpPerspective(view, H, (w, h), flags=cv2.INTER_LINEAR)
    inside = cv2.warpPerspective(np.full_like(view, 255), H, (w, h), flags=cv2.INTER_NEAREST) > 0
    frame_rgb[inside] = warped[inside][:, None]


@pytest.mark.integration
def test_cli_visual_server_with_the_sift_recogniser_on_a_video(tmp_path, capsys):
    pytest.importorskip("rain_twin.vision.recognizer")
    import cv2

    from rain_twin.vision.calibration import Calibration
    from rain_twin.vision.markers import VIEW_BACKGROUND

    cal_path = _calibration_yaml(tmp_path / "cal.yaml")
    cal = Calibration.load(cal_path)
    db = str(tmp_path / "robots.db")
    for rid in (1, 3):
        assert vision_cli.main(["robots", "add", "--db", db, "--id", str(rid), "--ip", f"172.16.1.{rid}"]) == 0
    poses = [{1: (0.02 * k, 0.0, -math.pi / 2), 3: (0.3, 0.1, 0.4)} for k in range(4)]
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"png "), 10, (640, 480))   # lossless
    assert writer.isOpened()
    for p in poses:
        img = np.full((480, 640, 3), VIEW_BACKGROUND, np.uint8)
        for rid, pose in p.items():
            _paste_marker(img, cal, rid, *pose)
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    capsys.readouterr()
    code = vision_cli.main(["visual-server", "--video", str(video), "--calibration", str(cal_path),
                            "--db", db, "--print", "--latency", "0"])
    out = capsys.readouterr().out
    assert code == 0, out
    rows = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(rows) == 8, out                       # both robots in each of the 4 frames
    for k in range(4):
        got = {bytes.fromhex(r.split("  ")[-1])[0]: Localization.decode(bytes.fromhex(r.split("  ")[-1]))
               for r in rows[2 * k:2 * k + 2]}
        assert float(rows[2 * k].split()[1]) == pytest.approx(k / 10)
        for rid, pose in poses[k].items():
            want, loc = vector_from_world(*pose), got[rid]
            assert loc.mt == MsgType.STATUS
            # tolerance: 2 px (6 mm) in position and disc centre, 2 deg in heading
            assert abs(loc.sx - want.sx) <= 2 and abs(loc.sy - want.sy) <= 2, (rid, k, loc, want)
            assert abs(loc.cx - want.cx) <= 2 and abs(loc.cy - want.cy) <= 2, (rid, k, loc, want)
            assert abs((loc.orientation - want.orientation + 180) % 360 - 180) <= 2


@pytest.mark.integration
def test_cli_send_to_an_address_it_cannot_reach_is_one_line(lab, capsys):
    # a broadcast address without SO_BROADCAST: connect(2) and sendto(2) fail with EACCES
    code, _, err = _run(["visual-server", "--images", str(lab["frames"]), "--calibration", str(lab["cal"]),
                         "--db", str(lab["db"]), "--send", "udp://255.255.255.255:1010"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("rain-twin: error: --send udp://255.255.255.255:1010: cannot send to "
                          "255.255.255.255:1010 (Permission denied)"), err


@pytest.mark.integration
def test_cli_sends_that_fail_later_are_counted_and_warned_once(lab, capsys, monkeypatch):
    import io

    def refused(self, data, address):
        raise ConnectionRefusedError(111, "Connection refused")     # the ICMP answer to an earlier datagram

    monkeypatch.setattr(socket.socket, "sendto", refused)
    args = vision_cli.build_parser().parse_args(
        ["visual-server", "--images", str(lab["frames"]), "--calibration", str(lab["cal"]), "--db", str(lab["db"]),
         "--send", "udp://127.0.0.1:9", "--fps", "10"])
    out = io.StringIO()
    assert vision_cli.run_visual_server(args, PixelScriptRecognizer, out=out) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["rain-twin: warning: --send udp://127.0.0.1:9: a datagram was not sent (Connection refused); "
                   "going on, the failures are counted"]
    assert out.getvalue().splitlines()[-1].endswith("; sent to udp://127.0.0.1:9 (4 not sent)")
