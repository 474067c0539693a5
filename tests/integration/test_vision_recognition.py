"""Marker recognition (SIFT, and the ArUco baseline) against the rendered truth.

Robots carrying the markers of rain_twin.vision.markers are put at known poses with
World.place, rendered by the overhead camera, and recognised with a calibration made
by `rain-twin calibrate` (never the renderer's true camera). Tolerances are what the
datagram can carry: mean position error <= 0.5 cm (under two of its 3 mm floor pixels), mean
heading error <= 1 deg (its resolution), every robot found, none confused. Speeds are printed
(``pytest -s``), not asserted.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from rain_twin.core import names
from rain_twin.vision import markers as mk
from rain_twin.vision.recognizer import ArucoRecognizer, SiftRecognizer, Tracker, rigid_fit_2d, wrap_angle
from rain_twin.world.assembly import RobotSpec
from rain_twin.engine.calib_scene import calibrate
from rain_twin.hardware.camera import OverheadCamera, project_world
from rain_twin.world.lighting import ShadowPattern, compile_lit_world

pytestmark = pytest.mark.render

IDS = tuple(range(1, mk.MAX_MARKER_ID + 1))
PARK = (5.0, 5.0)          # out of the camera's view


def _park(world) -> None:
    for rid in world.robot_ids:
        world.place(rid, PARK[0] + 0.3 * rid, PARK[1], 0.0)


def _single_poses() -> list[tuple[int, tuple[float, float, float]]]:
    """20 (id, pose) pairs spread over the arena, every id at least once, headings all round."""
    rng = np.random.default_rng(20)
    out = []
    for k in range(20):
        rid = IDS[k % len(IDS)]
        out.append((rid, (float(rng.uniform(-0.75, 0.75)), float(rng.uniform(-0.5, 0.5)),
                          float(wrap_angle(2 * math.pi * k / 20 + rng.uniform(-0.1, 0.1))))))
    return out


def _four_robot_frames(n_frames: int, seed: int = 4) -> list[dict[int, tuple[float, float, float]]]:
    """Frames of 4 robots, one per quadrant of the arena; the ids change from frame to frame."""
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n_frames):
        ids = [IDS[(4 * k + j) % len(IDS)] for j in range(4)]
        poses = {}
        for j, rid in enumerate(ids):
            cx, cy = (-0.42 if j % 2 == 0 else 0.42), (-0.27 if j < 2 else 0.27)
            poses[rid] = (cx + float(rng.uniform(-0.3, 0.3)), cy + float(rng.uniform(-0.2, 0.2)),
                          float(rng.uniform(-math.pi, math.pi)))
        frames.append(poses)
    return frames


class Scene:
    """A compiled world with all 16 robots (one marker kind), its camera, and a pose setter."""

    def __init__(self, folder, kind: str, pattern: ShadowPattern | None = None) -> None:
        specs = [RobotSpec(rid, PARK[0] + 0.3 * rid, PARK[1], 0.0,
                           marker_png=mk.write_marker_png(rid, folder, kind)) for rid in IDS]
        self.world = compile_lit_world(specs, pattern=pattern)
        self.camera = OverheadCamera(self.world.model)

    def render(self, poses: dict[int, tuple[float, float, float]]) -> np.ndarray:
        _park(self.world)
        for rid, (x, y, th) in poses.items():
            self.world.place(rid, x, y, th)
        return self.camera.render(self.world.data)


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    return calibrate(tmp_path_factory.mktemp("calib") / "camera.yaml").calibration


@pytest.fixture(scope="module")
def textures(tmp_path_factory):
    return tmp_path_factory.mktemp("markers")


@pytest.fixture(scope="module")
def sift_scene(textures):
    scene = Scene(textures, "sift")
    yield scene
    scene.camera.close()


@pytest.fixture(scope="module")
def sift(calibration):
    return SiftRecognizer({rid: mk.marker_views(rid) for rid in IDS}, calibration)


def _score(fixes_by_frame, truth_by_frame):
    """Found count, wrong-id count, position errors (m), heading errors (rad)."""
    found = wrong = 0
    pos, head = [], []
    for fixes, truth in zip(fixes_by_frame, truth_by_frame):
        assert len({f.robot_id for f in fixes}) == len(fixes), "two fixes for one robot"
        for f in fixes:
            if f.robot_id not in truth:
                wrong += 1
                continue
            x, y, th = truth[f.robot_id]
            e = math.hypot(f.x_m - x, f.y_m - y)
            if e > 0.05:          # right id, wrong place: a confusion too
                wrong += 1
                continue
            found += 1
            pos.append(e)
            head.append(abs(wrap_angle(f.theta_rad - th)))
    return found, wrong, np.array(pos), np.array(head)


# --- markers --------------------------------------------------------------------------
@pytest.mark.unit
def test_markers_are_deterministic_distinct_and_not_rotationally_symmetric():
    designs = {rid: mk.marker_design(rid) for rid in IDS}
    np.testing.assert_array_equal(designs[7], mk.marker_design(7))
    for a in IDS:
        assert mk.rotational_self_similarity(designs[a]) < 0.4
        for b in IDS:
            if a < b:
                diff = np.mean(np.abs(designs[a].astype(int) - designs[b].astype(int)))
                assert diff > 30, f"markers {a} and {b} look alike"
    for bad in (0, mk.MAX_MARKER_ID + 1):
        with pytest.raises(ValueError):
            mk.marker_design(bad)


@pytest.mark.unit
def test_views_put_the_front_bar_ahead_of_the_robot():
    """In a view at heading a, the design's front bar lies at +4.7 cm along the heading."""
    views = mk.marker_views(3, angles_deg=(0.0, 45.0, 90.0, 200.0))
    views += [(a, mk.marker_view(mk.marker_texture(3), a, 83)) for a in (-90.0, 30.0)]   # any size
    for angle, view in views:
        c = (view.shape[0] - 1) / 2
        s = mk.view_scale_m_per_px(view)
        a = math.radians(angle)
        for along in np.linspace(-0.035, 0.035, 8):    # across the bar
            bx, by = 0.047, along
            u = c + (bx * math.cos(a) - by * math.sin(a)) / s
            v = c - (bx * math.sin(a) + by * math.cos(a)) / s
            assert view[int(round(v)), int(round(u))] < 60
            back = mk.view_pixels_to_marker(view, angle, np.array([[u, v]]))[0]
            np.testing.assert_allclose(back, [bx, by], atol=1e-9)


def test_rendered_texture_up_is_the_robots_heading(sift_scene):
    """The design's top (its front bar) appears on the robot's +x side in the overhead frame."""
    w = sift_scene.world
    for theta in (0.0, 1.0, -2.3):
        frame = sift_scene.render({9: (0.2, -0.1, theta)})
        gray = frame.mean(axis=2)

        def side_mean(ax, ay):       # mean grey along a strip 4.7 cm out on the marker's (ax, ay) side
            vals = []
            for t in np.linspace(-0.035, 0.035, 8):
                mx, my = 0.047 * ax - t * ay, 0.047 * ay + t * ax
                wx = 0.2 + mx * math.cos(theta) - my * math.sin(theta)
                wy = -0.1 + mx * math.sin(theta) + my * math.cos(theta)
                u, v = project_world(w.model, w.data, [wx, wy, names.MARKER_TOP_Z_M])
                vals.append(gray[int(round(v)), int(round(u))])
            return float(np.mean(vals))

        front, left, back, right = side_mean(1, 0), side_mean(0, 1), side_mean(-1, 0), side_mean(0, -1)
        assert front < 50 and front < min(left, back, right) - 40, (theta, front, left, back, right)


@pytest.mark.unit
def test_aruco_textures_decode_to_their_robot_id():
    import cv2
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(mk.ARUCO_DICT))
    for rid in IDS:
        img = cv2.copyMakeBorder(mk.aruco_design(rid), 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
        _, ids, _ = det.detectMarkers(img)
        assert ids is not None and ids.ravel().tolist() == [rid]


@pytest.mark.unit
def test_rigid_fit_recovers_a_known_motion():
    rng = np.random.default_rng(0)
    src = rng.uniform(-0.06, 0.06, (12, 2))
    th, t = 0.8, np.array([0.3, -0.2])
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    tx, ty, got, rms = rigid_fit_2d(src, src @ rot.T + t)
    assert (tx, ty) == pytest.approx(tuple(t)) and got == pytest.approx(th) and rms < 1e-12


# --- SIFT localisation ---------------------------------------------------------------------
def test_sift_localises_20_single_robot_poses(sift_scene, sift):
    cases = _single_poses()
    truths = [{rid: pose} for rid, pose in cases]
    frames = [sift_scene.render(t) for t in truths]
    t0 = time.perf_counter()
    fixes = [sift.detect(f) for f in frames]
    dt = (time.perf_counter() - t0) / len(frames)
    found, wrong, pos, head = _score(fixes, truths)
    print(f"\nSIFT 1 robot, full frame, 16 in DB: found {found}/20, wrong {wrong}, position mean "
          f"{1000 * pos.mean():.2f} mm (max {1000 * pos.max():.2f}), heading mean "
          f"{math.degrees(head.mean()):.2f} deg (max {math.degrees(head.max()):.2f}), {1000 * dt:.0f} ms/frame")
    assert all(len(f) == 1 for f in fixes)
    assert found == 20 and wrong == 0
    assert pos.mean() <= 0.005 and math.degrees(head.mean()) <= 1.0
    assert pos.max() <= 0.015 and math.degrees(head.max()) <= 5.0


def test_sift_localises_4_robots_per_frame(sift_scene, sift):
    truths = _four_robot_frames(5)
    frames = [sift_scene.render(t) for t in truths]
    t0 = time.perf_counter()
    fixes = [sift.detect(f) for f in frames]
    dt = (time.perf_counter() - t0) / len(frames)
    found, wrong, pos, head = _score(fixes, truths)
    print(f"\nSIFT 4 robots, full frame: found {found}/20, wrong {wrong}, position mean "
          f"{1000 * pos.mean():.2f} mm, heading mean {math.degrees(head.mean()):.2f} deg, {1000 * dt:.0f} ms/frame")
    assert found == 20 and wrong == 0
    assert pos.mean() <= 0.005 and math.degrees(head.mean()) <= 1.0


def test_sift_finds_all_16_robots_in_one_frame_without_confusion(sift_scene, sift):
    truth = {rid: (-0.66 + 0.44 * ((rid - 1) % 4), -0.42 + 0.28 * ((rid - 1) // 4), 0.4 * rid) for rid in IDS}
    fixes = sift.detect(sift_scene.render(truth))
    found, wrong, pos, head = _score([fixes], [truth])
    inliers = sorted(f.inliers for f in fixes)
    print(f"\nSIFT 16 robots in one frame: found {found}/16, inliers min {inliers[0]} median {inliers[8]}")
    assert found == 16 and wrong == 0
    assert pos.mean() <= 0.005 and math.degrees(head.mean()) <= 1.0


def test_fix_reports_the_marker_centre_pixel(sift_scene, sift):
    frame = sift_scene.render({2: (-0.3, 0.25, 0.5)})
    (fix,) = sift.detect(frame)
    w = sift_scene.world
    np.testing.assert_allclose([fix.u_px, fix.v_px], project_world(w.model, w.data, [-0.3, 0.25, names.MARKER_TOP_Z_M]),
                               atol=1.5)
    assert fix.inliers >= 8 and fix.matches >= fix.inliers and fix.source == "full"


# --- light and shadow ----------------------------------------------------------------------
def test_shadow_pattern_cuts_the_recognition_rate(textures, sift_scene, sift):
    """§6.1: light/shadow areas cut recognitions. Measured: SIFT 100 % -> 70 % (28 of 40 poses).

    Misses are markers in the dark between light pools, burnt out in a pool, or cut by
    a pool's edge; no recognition is ever wrong. Asserted: 55 % .. 95 % (margin around
    the measured 70 %), never a confusion. ArUco's binarisation keeps 95 % (measured).
    """
    truths = _four_robot_frames(10, seed=11)
    shadow = Scene(textures, "sift", ShadowPattern())
    try:
        uniform_fixes = [sift.detect(sift_scene.render(t)) for t in truths]
        shadow_fixes = [sift.detect(shadow.render(t)) for t in truths]
        aruco = ArucoRecognizer(sift.calibration)
        aruco_shadow = Scene(textures, "aruco", ShadowPattern())
        try:
            aruco_fixes = [aruco.detect(aruco_shadow.render(t)) for t in truths]
        finally:
            aruco_shadow.camera.close()
    finally:
        shadow.camera.close()
    n = 4 * len(truths)
    fu, wu, _, _ = _score(uniform_fixes, truths)
    fs, ws, pos, head = _score(shadow_fixes, truths)
    fa, wa, _, _ = _score(aruco_fixes, truths)
    print(f"\nrecognition rate, uniform light {fu}/{n} = {fu / n:.0%}; shadow pattern SIFT {fs}/{n} = {fs / n:.0%}"
          f" (position mean {1000 * pos.mean():.2f} mm), ArUco {fa}/{n} = {fa / n:.0%}")
    assert fu == n and wu == 0
    assert 0.55 * n <= fs <= 0.95 * n
    assert ws == 0 and wa == 0
    assert pos.mean() <= 0.005       # what is recognised is still accurate


# --- tracking in regions of interest -----------------------------------------------------
def _predicted(truth, rng):
    """Where each robot was a frame ago: up to 3 cm and 6 deg from where it is."""
    return {rid: (x + rng.uniform(-0.03, 0.03), y + rng.uniform(-0.03, 0.03), th + rng.uniform(-0.1, 0.1))
            for rid, (x, y, th) in truth.items()}


def _timed(recognizer, frames, predictions, repeat: int = 3):
    """Fixes of each frame and the mean seconds per frame (best of ``repeat`` passes)."""
    best, out = math.inf, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = [recognizer.detect(f, p) for f, p in zip(frames, predictions)]
        best = min(best, (time.perf_counter() - t0) / len(frames))
    return out, best


def _speed_table(name, recognizer, scene, truths4, rng):
    """Print full-frame vs ROI speed for 1 and 4 robots; return the 4-robot fixes of both."""
    rows, kept = [], None
    for n in (1, 4):
        truths = [dict(list(t.items())[:n]) for t in truths4]
        frames = [scene.render(t) for t in truths]
        full, t_full = _timed(recognizer, frames, [None] * len(frames))
        roi, t_roi = _timed(recognizer, frames, [_predicted(t, rng) for t in truths])
        rows.append(f"{name} {n} robot(s): full frame {1000 * t_full:5.1f} ms/frame = {n / t_full:6.1f} fixes/s; "
                    f"ROI {1000 * t_roi:5.1f} ms/frame = {n / t_roi:6.1f} fixes/s")
        kept = (truths, full, roi)
    print("\n" + "\n".join(rows))
    return kept


def test_roi_tracking_gives_the_full_frame_poses_faster(sift_scene, sift):
    truths, full, roi = _speed_table("SIFT", sift, sift_scene, _four_robot_frames(5, seed=7),
                                     np.random.default_rng(1))
    for a_list, b_list in zip(full, roi):
        assert [f.robot_id for f in a_list] == [f.robot_id for f in b_list]
        for a, b in zip(a_list, b_list):
            assert a.source == "full" and b.source == "roi"
            assert math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) < 0.002
            assert abs(wrap_angle(a.theta_rad - b.theta_rad)) < math.radians(1.0)
    found, wrong, pos, head = _score(roi, truths)
    assert found == 4 * len(truths) and wrong == 0


def test_a_robot_lost_in_its_roi_is_found_in_the_full_frame(sift_scene, sift):
    truth = {5: (0.3, 0.2, 1.0), 6: (-0.4, -0.3, -0.5)}
    frame = sift_scene.render(truth)
    predicted = {5: (0.3, 0.2, 1.0), 6: (0.2, 0.3, 0.0), 7: (0.0, 0.0, 0.0)}   # 6 moved away, 7 absent
    fixes = {f.robot_id: f for f in sift.detect(frame, predicted)}
    assert set(fixes) == {5, 6}
    assert fixes[5].source == "roi" and fixes[6].source == "full"
    assert math.hypot(fixes[6].x_m + 0.4, fixes[6].y_m + 0.3) < 0.005
    # robots not predicted are not searched
    assert [f.robot_id for f in sift.detect(frame, {5: truth[5]})] == [5]


def test_tracker_acquires_then_tracks(sift_scene, sift):
    tracker = Tracker(sift, acquire_every=5)
    sources = []
    for k in range(7):
        truth = {1: (-0.5 + 0.02 * k, 0.1, 0.3), 12: (0.4, -0.2 - 0.02 * k, 2.0 + 0.05 * k)}
        fixes = tracker.update(sift_scene.render(truth))
        found, wrong, pos, _ = _score([fixes], [truth])
        assert found == 2 and wrong == 0 and pos.max() < 0.005
        sources.append({f.source for f in fixes})
    assert sources == [{"full"}, {"roi"}, {"roi"}, {"roi"}, {"roi"}, {"full"}, {"roi"}]


# --- ArUco baseline --------------------------------------------------------------------------
def test_aruco_baseline_localises_the_same_20_poses(textures, calibration):
    scene = Scene(textures, "aruco")
    try:
        aruco = ArucoRecognizer(calibration)
        truths = [{rid: pose} for rid, pose in _single_poses()]
        fixes = [aruco.detect(scene.render(t)) for t in truths]
        four, full4, roi4 = _speed_table("ArUco", aruco, scene, _four_robot_frames(5), np.random.default_rng(2))
    finally:
        scene.camera.close()
    found, wrong, pos, head = _score(fixes, truths)
    f4, w4, _, _ = _score(full4, four)
    r4, wr4, _, _ = _score(roi4, four)
    print(f"ArUco 1 robot: found {found}/20, position mean {1000 * pos.mean():.2f} mm, heading mean "
          f"{math.degrees(head.mean()):.2f} deg (max {math.degrees(head.max()):.2f}); 4 robots found {f4}/20")
    assert found == 20 and wrong == 0 and f4 == 20 and w4 == 0 and r4 == 20 and wr4 == 0
    assert pos.mean() <= 0.005 and math.degrees(head.mean()) <= 1.0
