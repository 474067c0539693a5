"""Several cameras (the thesis's closing proposal, §6.1): [[cameras]] in a scenario, each camera in
the MJCF, calibrated, put through its own webcam model, and searched by the visual server, which
sends the best camera's fix. The behaviour test runs Fig. 6.2's lighting with one camera 2 m up and
with two 1.2 m up (benchmarks/bench_cameras.py measures seeds 1-5)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rain_twin.core import names

from rain_twin.scenario import schema as scenario
from rain_twin.core.errors import UserError

TWO = "lost_localization_two_cameras"
BASE = {"name": "t", "seed": 1, "duration_s": 5.0,
        "robots": [{"id": 1, "start": [-0.5, 0.0, 0.0], "goal": [0.5, 0.0]}]}
WEST = {"name": "west", "position": [-0.45, 0.0], "height_m": 1.2, "fovy_deg": 50.0, "yaw_deg": 90.0}
EAST = {**WEST, "name": "east", "position": [0.45, 0.0]}


def test_no_cameras_table_is_the_thesis_overhead_camera():
    from rain_twin.engine.sensing import camera_mounts
    from rain_twin.engine.calib_scene import FLOOR_PLACES, floor_places
    from rain_twin.hardware.camera import OVERHEAD_MOUNT

    sc = scenario.load("lost_localization")
    assert sc.cameras == ()
    assert camera_mounts(sc) == [OVERHEAD_MOUNT]
    assert (OVERHEAD_MOUNT.height_m, OVERHEAD_MOUNT.fovy_deg, OVERHEAD_MOUNT.width) == (2.0, 40.0, 640)
    assert floor_places() == list(FLOOR_PLACES)       # the overhead's calibration views are today's


def test_cameras_table_parses_with_the_thesis_defaults():
    sc = scenario.parse({**BASE, "cameras": [WEST, {"name": "east", "position": [0.45, 0.0]}]}, "t.toml")
    west, east = sc.cameras
    assert (west.name, west.position, west.height_m, west.fovy_deg, west.resolution, west.yaw_deg) == \
        ("west", (-0.45, 0.0), 1.2, 50.0, (640, 480), 90.0)
    assert (east.height_m, east.fovy_deg, east.resolution, east.yaw_deg) == (2.0, 40.0, (640, 480), 0.0)


@pytest.mark.parametrize("cameras, key", [
    ([{**WEST, "hieght_m": 1.0}], "cameras[0].hieght_m"),
    ([{**WEST, "name": "a/b"}], "cameras[0].name"),
    ([{**WEST, "name": "overhead"}], "cameras[0].name"),
    ([WEST, WEST], "cameras[].name"),
    ([{**WEST, "height_m": 3.0}], "cameras[0].height_m"),
    ([{**WEST, "height_m": 0.2}], "cameras[0].height_m"),
    ([{**WEST, "fovy_deg": 150.0}], "cameras[0].fovy_deg"),
    ([{**WEST, "resolution": [64, 48]}], "cameras[0].resolution"),
    ([{**WEST, "resolution": [640]}], "cameras[0].resolution"),
    ([{**WEST, "position": [9.0, 0.0]}], "cameras[0].position"),
    ([{**WEST, "yaw_deg": "north"}], "cameras[0].yaw_deg"),
    ([WEST] * 9, "cameras"),
    ([WEST], "cameras"),                 # the goal at x = 0.5 is in no camera's view
])
def test_a_bad_cameras_key_is_one_line_naming_it(cameras, key):
    with pytest.raises(UserError) as exc:
        scenario.parse({**BASE, "cameras": cameras}, "t.toml")
    msg = str(exc.value)
    assert f"'{key}'" in msg and "\n" not in msg


def test_each_camera_is_in_the_mjcf_where_the_scenario_hangs_it():
    from rain_twin.engine.sensing import camera_mounts
    from rain_twin.world.assembly import RobotSpec, compile_world
    from rain_twin.hardware.camera import pinhole_intrinsics, project_world

    mounts = camera_mounts(scenario.load(TWO))
    world = compile_world([RobotSpec(1, 0.0, 0.0)], cameras=mounts)
    m, d = world.model, world.data
    assert m.camera(names.OVERHEAD_CAMERA).id >= 0            # the arena's own camera stays
    for mount in mounts:
        cid = m.camera(mount.name).id
        np.testing.assert_allclose(d.cam_xpos[cid], [mount.x, mount.y, mount.height_m])
        assert float(m.cam_fovy[cid]) == mount.fovy_deg
        # straight down: the floor point under it is the image centre; and its footprint agrees with `sees`
        u, v = project_world(m, d, [mount.x, mount.y, 0.0], mount.name)
        assert abs(u - 319.5) < 1e-6 and abs(v - 239.5) < 1e-6
        for x, y in ((0.0, 0.6), (mount.x, -0.6), (-0.9, 0.0), (0.9, 0.3)):
            u, v = project_world(m, d, [x, y, 0.0], mount.name)
            assert mount.sees(x, y) == (0 <= u <= 639 and 0 <= v <= 479), (mount.name, x, y, u, v)
    assert pinhole_intrinsics(m, "west")[0, 0] == pytest.approx(240 / math.tan(math.radians(25)))


@pytest.mark.render
@pytest.mark.integration
def test_a_lower_camera_is_calibrated_as_well_as_the_overhead(tmp_path):
    """The calibration rig under the 1.2 m west camera: focal length within 0.2 %, principal point
    within 1 px, camera position within 3 mm of the rendered camera (the overhead: 0.05 %, 0.6 px, 1.3 mm)."""
    from rain_twin.engine.sensing import camera_mounts
    from rain_twin.engine.calib_scene import calibrate

    west = camera_mounts(scenario.load(TWO))[0]
    res = calibrate(tmp_path / "west.yaml", mount=west)
    assert res.n_used == res.n_views
    assert res.focal_error_rel < 0.002 and res.principal_point_error_px < 1.0
    assert res.camera_position_error_m < 0.003
    assert res.calibration.image_size == (640, 480)


class _Cal:
    """A straight-down calibration stand-in: 100 px/m, image centre over ``x0``."""

    image_size = (640, 480)

    def __init__(self, x0: float) -> None:
        self.x0 = x0

    def project(self, pts):
        p = np.asarray(pts, float)
        return np.column_stack([319.5 + 100 * (p[:, 0] - self.x0), 239.5 - 100 * p[:, 1]])

    def pixels_per_metre(self, z):
        return 100.0


class _Rec:
    def __init__(self, x0: float, answers: dict[int, int]) -> None:
        self.calibration = _Cal(x0)
        self.answers = answers            # robot id -> inliers it finds
        self.asked: list = []

    robot_ids = (1, 2)

    def detect(self, frame, predicted):
        from rain_twin.vision.recognizer import Fix
        self.asked.append(None if predicted is None else sorted(predicted))
        wanted = self.answers if predicted is None else {i: n for i, n in self.answers.items() if i in predicted}
        return [Fix(i, 0.0, 0.0, 0.0, n, n, 0.0, 0.0) for i, n in wanted.items()]


def test_the_server_gets_one_fix_per_robot_from_the_camera_with_most_inliers():
    from rain_twin.vision.multicam import MultiCameraRecognizer

    west, east = _Rec(-2.0, {1: 20, 2: 9}), _Rec(2.0, {1: 12, 2: 30})
    multi = MultiCameraRecognizer([("west", west), ("east", east)])
    fixes = multi.detect([None, None], None)                 # nothing predicted: every camera, full frame
    assert [(f.robot_id, f.camera, f.inliers) for f in fixes] == [(1, "west", 20), (2, "east", 30)]
    assert west.asked == [None] and east.asked == [None]
    # predicted poses: a robot is searched only by the cameras that could see it ...
    multi.detect([None, None], {1: (-2.0, 0.0, 0.0), 2: (2.5, 0.0, 0.0)})
    assert west.asked[-1] == [1] and east.asked[-1] == [2]
    # ... and one predicted where no camera looks, by every camera
    multi.detect([None, None], {1: (-2.0, 0.0, 0.0), 2: (0.0, 9.0, 0.0)})
    assert west.asked[-1] == [1, 2] and east.asked[-1] == [2]
    with pytest.raises(ValueError):
        multi.detect([None], None)


@pytest.mark.render
@pytest.mark.integration
def test_adding_a_camera_changes_no_other_random_stream():
    """The first camera's webcam noise is the one-camera run's stream; the second camera's is new;
    the radio's and the robots' are the same (one seeded tree, each camera a child of the first's)."""
    from rain_twin import Twin

    def states(name):
        with Twin(replace(scenario.load(name), seed=1)) as tw:
            return ([ch.webcam.rng.bit_generator.state["state"]["state"] for ch in tw.channels],
                    [r.ir.rng.bit_generator.state["state"]["state"] for r in tw.robots.values()],
                    tw.loc_rng.bit_generator.state["state"]["state"])

    one, two = states("lost_localization"), states(TWO)
    assert two[0][0] == one[0][0] and two[0][1] != one[0][0]
    assert two[1] == one[1] and two[2] == one[2]


@pytest.fixture(scope="module")
def fig_6_2_runs(vision_run):
    """Fig. 6.2 with one camera and with two, vision mode, seed 1 (the one-camera run is the one
    tests/system/test_figures.py judges: conftest's vision_run runs it once)."""
    from rain_twin.analysis import read_log

    got = {}
    for name in (TWO, "lost_localization"):      # its own run first: the shared one may be done by then
        res = vision_run(name)
        got[name] = (res, read_log(res.mcap))
    return got


@pytest.mark.render
@pytest.mark.system
def test_two_lower_cameras_recognise_more_than_one_at_2_m_and_the_run_still_arrives(fig_6_2_runs):
    """Fig. 6.2's lighting, seed 1, vision: two webcams 1.2 m up recognise the robot on more frames
    than the one 2 m up, and each run passes over the goal, comes back and arrives, or fails for a
    reason the log names (validation.fig_6_2_cause: Fig. 6.2's manoeuvre is the blur at cruise speed
    in the deep shadow, which a lower camera does not remove). Both cameras contribute fixes; the
    table is printed with ``-s``."""
    from rain_twin.analysis import validation as V

    rate, outcome = {}, {}
    for name, (res, log) in fig_6_2_runs.items():
        rate[name] = V.recognition_rate(log, 1)
        outcome[name] = res.summary["robots"]["1"]["outcome"]
        pr = V.pass_and_return(log, 1)
        print(f"{name}: {rate[name]:.2f} fixes/frame, {outcome[name]}, crossed {pr['crossed']}, "
              f"returned {pr['returned']}")
        assert (pr["crossed"] and pr["returned"] and outcome[name] == "arrived"
                or V.fig_6_2_cause(log, res.summary) is not None), (name, pr, outcome[name])
    assert rate[TWO] > rate["lost_localization"]
    cams = [r.get("camera") for r in fig_6_2_runs[TWO][1].fixes.rows]
    assert cams.count("west") >= 10 and cams.count("east") >= 10, cams


@pytest.mark.render
@pytest.mark.system
def test_each_camera_has_its_calibration_and_its_image_topic_in_the_run_folder(fig_6_2_runs):
    from mcap.reader import make_reader

    topics = {}
    for name, (res, _) in fig_6_2_runs.items():
        with open(res.mcap, "rb") as f:
            topics[name] = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/overhead/image" in topics["lost_localization"]
    assert not any(t.startswith("/camera/") for t in topics["lost_localization"])
    assert {"/camera/west/image", "/camera/east/image"} <= topics[TWO] and "/overhead/image" not in topics[TWO]
    two = fig_6_2_runs[TWO][0].out_dir
    assert (two / "calibration-west.yaml").is_file() and (two / "calibration-east.yaml").is_file()
    assert (fig_6_2_runs["lost_localization"][0].out_dir / "calibration.yaml").is_file()
    end = fig_6_2_runs[TWO][1].run
    assert set(end["webcams"]) == {"west", "east"}
    assert all(w["frames"] == end["frames_rendered"] for w in end["webcams"].values())


@pytest.mark.render
@pytest.mark.system
def test_two_cameras_same_seed_same_run():
    """Two cameras, seed 1, 1.6 s of vision twice: the same fixes (pose, inliers, camera) and the same
    true poses, array-equal."""
    from rain_twin import Twin, TwinObserver

    class Rec(TwinObserver):
        def __init__(self):
            self.fixes, self.poses = [], []

        def on_fix(self, twin, f):
            self.fixes.append((twin.now, f.robot_id, f.x_m, f.y_m, f.theta_rad, f.inliers, f.camera))

        def on_poses(self, twin, poses):
            self.poses.append([twin.now, *poses[1]])

    got = []
    for _ in range(2):
        rec = Rec()
        with Twin(replace(scenario.load(TWO), seed=1, duration_s=1.6), observers=[rec]) as tw:
            tw.run()
        got.append(rec)
    assert len(got[0].fixes) >= 8 and got[0].fixes == got[1].fixes
    np.testing.assert_array_equal(np.array(got[0].poses), np.array(got[1].poses))


@pytest.mark.parametrize("camera, lacks", [
    ({"height_m": 0.5, "fovy_deg": 10.0}, "a view of the 44 x 36 cm calibration checker"),
    ({"height_m": 2.4, "fovy_deg": 100.0, "resolution": [160, 120]}, "squares on the floor at least 10 px wide"),
    ({"resolution": [320, 240]}, "(here 8.6 px"),
])
def test_a_camera_the_rig_cannot_calibrate_is_refused_naming_the_file_and_the_camera(camera, lacks):
    """Inside every key's bounds, a camera whose view cannot show the calibration board (vision/rig.py)
    is refused in one line when the file is read: it ended in a traceback (RuntimeError) or a line
    naming neither the file nor the camera during the run's calibration."""
    low = {**WEST, "name": "low", "position": [0.4, 0.3], **camera}
    with pytest.raises(UserError) as err:
        scenario.parse({**BASE, "arena": "open_floor", "cameras": [WEST, EAST, low]}, "cams.toml")
    msg = str(err.value)
    assert msg.startswith("cams.toml: key 'cameras[2]' (camera 'low': ") and lacks in msg and "\n" not in msg


def test_the_rig_admits_the_built_in_cameras_and_its_criterion_matches_its_measurements():
    """The thesis's camera and the built-ins' pass; the floor squares are what a render measures:
    13.2 px at 2 m, 40 deg, 480 px (9 x 7 corners 4 cm apart, vision/rig.py)."""
    from rain_twin.vision import rig
    assert rig.calibration_problem(2.0, 40.0, 640, 480) is None
    for cam in scenario.load(TWO).cameras:
        assert rig.calibration_problem(cam.height_m, cam.fovy_deg, *cam.resolution) is None
    assert rig.floor_square_px(2.0, 40.0, 480) == pytest.approx(13.2, abs=0.05)
