"""`rain-twin calibrate`: K and the floor extrinsics recovered from rendered checkerboards.

Ground truth (the rendered camera's ideal K and its pose) is only used here to judge
the calibration; the visual server sees the YAML file alone.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from rain_twin.core import names, units
from rain_twin.core.errors import UserError
from rain_twin.vision import calibration as vcal
from rain_twin.vision.calibration import Calibration
from rain_twin.engine import calib_scene
from rain_twin.engine.calib_scene import BoardPose, CalibrationRig, calibrate
from rain_twin.hardware.camera import pinhole_intrinsics, project_world

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    res = calibrate(tmp_path_factory.mktemp("calib") / "camera.yaml", n_poses=calib_scene.DEFAULT_N_POSES)
    print("\n" + res.summary())
    return res


def test_recovers_focal_length_within_1_percent_and_principal_point_within_3_px(result):
    K, K_true = result.calibration.K, result.truth_K
    assert result.n_used == result.n_views >= 12
    assert abs(K[0, 0] / K_true[0, 0] - 1) < 0.01 and abs(K[1, 1] / K_true[1, 1] - 1) < 0.01
    assert math.hypot(K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2]) < 3.0
    assert result.focal_error_rel < 0.01 and result.principal_point_error_px < 3.0
    # the renderer has no lens distortion; the estimate must find next to none
    assert np.all(np.abs(result.calibration.dist) < 0.05)
    assert 0 < result.calibration.rms_px < 0.3


def test_floor_extrinsics_put_the_camera_2m_up_looking_down(result):
    cal = result.calibration
    # §5.2: R = diag(1, -1, -1); the camera 2 m above the arena centre (§6.1)
    np.testing.assert_allclose(cal.R, np.diag([1.0, -1.0, -1.0]), atol=0.01)
    np.testing.assert_allclose(cal.camera_position, [0.0, 0.0, units.CAMERA_HEIGHT_M], atol=0.01)
    assert result.camera_position_error_m < 0.01
    assert 0 < cal.extrinsic_rms_px < 0.3


def test_yaml_reads_back_with_plain_opencv_and_round_trips(result):
    fs = cv2.FileStorage(str(result.path), cv2.FILE_STORAGE_READ)
    try:
        np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), result.calibration.K)
        assert fs.getNode("distortion_coefficients").mat().size == 5
        assert fs.getNode("rvec").mat().shape == (3, 1) and fs.getNode("tvec").mat().shape == (3, 1)
        assert int(fs.getNode("image_width").real()) == units.RESOLUTION_X
        assert int(fs.getNode("image_height").real()) == units.RESOLUTION_Y
        assert fs.getNode("rms_reprojection_error_px").real() == pytest.approx(result.calibration.rms_px)
    finally:
        fs.release()
    back = Calibration.load(result.path)
    for key in ("K", "dist", "rvec", "tvec"):
        np.testing.assert_allclose(getattr(back, key), getattr(result.calibration, key))
    assert back.image_size == (units.RESOLUTION_X, units.RESOLUTION_Y)


def test_image_to_plane_agrees_with_the_true_camera(result):
    """Points at marker height, projected by the true camera, come back within 1 mm."""
    cal = result.calibration
    with CalibrationRig() as rig:
        import mujoco
        mujoco.mj_forward(rig.model, rig.data)
        rng = np.random.default_rng(3)
        pts = np.column_stack([rng.uniform(-0.8, 0.8, 50), rng.uniform(-0.6, 0.6, 50),
                               np.full(50, names.MARKER_TOP_Z_M)])
        uv = np.array([project_world(rig.model, rig.data, p) for p in pts])
    back = cal.image_to_plane(uv, names.MARKER_TOP_Z_M)
    assert np.max(np.linalg.norm(back - pts, axis=1)) < 1e-3
    np.testing.assert_allclose(cal.project(back), uv, atol=1e-6)


def test_extrinsics_do_not_depend_on_which_corner_the_detector_starts_from(result):
    """A board turned half round on the floor reads its grid from the other end; still the same pose."""
    cal = result.calibration
    places = [(0.0, 0.0, math.pi), (-0.5, 0.3, math.pi + 0.2), (0.5, -0.3, -0.3)]
    with CalibrationRig() as rig:
        views = [(rig.render(p), p.corners_world()) for p in (BoardPose.on_floor(*q) for q in places)]
    rvec, tvec, rms = vcal.calibrate_extrinsics(views, cal.K, cal.dist)
    moved = Calibration(cal.K, cal.dist, rvec, tvec, cal.image_size)
    np.testing.assert_allclose(moved.camera_position, cal.camera_position, atol=0.005)
    assert rms < 0.3


@pytest.mark.unit
def test_missing_or_incomplete_file_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        Calibration.load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    fs = cv2.FileStorage(str(bad), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.release()
    with pytest.raises(UserError, match="'distortion_coefficients' is missing"):
        Calibration.load(bad)


@pytest.mark.unit
def test_too_few_board_views_is_a_user_error():
    blank = np.zeros((units.RESOLUTION_Y, units.RESOLUTION_X, 3), np.uint8)
    with pytest.raises(UserError, match="found in only 0 views"):
        vcal.calibrate_intrinsics([blank] * 8, (units.RESOLUTION_X, units.RESOLUTION_Y))


def test_truth_used_for_judging_is_the_renderers_camera(result):
    with CalibrationRig() as rig:
        np.testing.assert_allclose(result.truth_K, pinhole_intrinsics(rig.model))


def test_calibrate_writes_the_yaml_names_the_guide_gives(tmp_path, capsys):
    """`--out NAME` writes NAME.yaml, a scenario's cameras NAME-<camera>.yaml; a .yml name is kept
    (docs/guide/cli.md, rain-twin calibrate)."""
    from rain_twin.apps import cli

    assert cli.main(["calibrate", "--poses", "12", "--out", str(tmp_path / "cal"),
                     "--scenario", "lost_localization_two_cameras"]) == 0
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == ["cal-east.yaml", "cal-west.yaml"], written
    assert all(Calibration.load(tmp_path / n).image_size == (640, 480) for n in written)
    assert cli.main(["calibrate", "--poses", "12", "--out", str(tmp_path / "one.yml"),
                     "--scenario", "lost_localization_two_cameras", "--camera", "west"]) == 0
    assert (tmp_path / "one.yml").read_text().startswith("%YAML")
    assert cli.yaml_path(tmp_path / "c.xml") == tmp_path / "c.xml.yaml"
    capsys.readouterr()
    assert cli.main(["calibrate", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a folder, expected the YAML file" in err[0]


def test_a_failed_calibration_is_one_line_naming_the_file_and_camera_and_leaves_no_markers(tmp_path, monkeypatch,
                                                                                           capsys):
    """A camera whose calibration fails (here made to) ends the run in one line naming the scenario
    file and the camera; the build leaves no markers/ or calibration behind, and a folder that holds
    only what a run made (markers/ from an older failed run) is reused with --force."""
    from rain_twin.apps import cli
    from rain_twin.apps.run import run_scenario
    from rain_twin.scenario import schema

    def fails(out_path, **kw):
        raise UserError("calibration: the checkerboard lying on the floor was not found")
    monkeypatch.setattr(calib_scene, "calibrate", fails)
    sc = schema.load("lost_localization_two_cameras")
    out = tmp_path / "run"
    with pytest.raises(UserError) as err:
        run_scenario(sc, out, progress=False)
    assert str(err.value) == ("scenario 'lost_localization_two_cameras': cameras[0] 'west' could not be calibrated: "
                              "calibration: the checkerboard lying on the floor was not found")
    assert sorted(p.name for p in out.iterdir()) == [], "the build left its files"
    (out / "markers").mkdir()                     # what an older failed run left
    (out / "markers" / "rain1.png").write_bytes(b"")
    monkeypatch.undo()
    assert cli.main(["scenario", "gap_passage", "--localization", "truth", "--duration", "0.5", "--no-render",
                     "--no-progress", "--out", str(out)]) == 2
    assert "holds 1 entry and no run" in capsys.readouterr().err
    assert cli.main(["scenario", "gap_passage", "--localization", "truth", "--duration", "0.5", "--no-render",
                     "--no-progress", "--out", str(out), "--force"]) == 0
    assert not (out / "markers").exists() and (out / "run.mcap").is_file()


def test_every_camera_the_limits_admit_calibrates_at_its_edges(tmp_path):
    """Two cameras at the edge of what vision/rig.py admits calibrate: a 0.5 m, 100 deg camera (seed 1
    found no held pose at its highest height and raised; the rig now tries lower), and one whose
    floor boards lie beyond the lab's walls (calibrated on the open floor instead)."""
    from rain_twin.hardware.camera import CameraMount
    from rain_twin.vision import rig
    low = CameraMount("low", 0.0, 0.0, 0.5, 100.0, 640, 480)
    side = CameraMount("side", 1.5, 0.0, 2.0, 40.0, 640, 480)
    for mount, seed, n in ((low, 1, 20), (side, 0, 8)):
        assert rig.calibration_problem(mount.height_m, mount.fovy_deg, mount.width, mount.height) is None
        res = calibrate(tmp_path / f"{mount.name}.yaml", n_poses=n, seed=seed, mount=mount)
        assert res.focal_error_rel < 0.01 and res.camera_position_error_m < 0.02, (mount, res.summary())
