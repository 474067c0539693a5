"""A calibration file is read whole or refused in one line naming the key: every number finite and in range."""

from __future__ import annotations

import math
import os
import re

import cv2
import numpy as np
import pytest

from rain_twin.apps import vision_cli
from rain_twin.core.errors import UserError
from rain_twin.vision.calibration import Calibration


@pytest.fixture
def good(tmp_path):
    K = np.array([[659.0, 0, 319.5], [0, 659.0, 239.5], [0, 0, 1]])
    path = Calibration(K, np.zeros(4), np.array([math.pi, 0, 0]), np.array([0.0, 0.0, 2.0]), (640, 480)).save(
        tmp_path / "cal.yaml")
    return path, path.read_text()


def test_the_file_it_writes_reads_back(good):
    cal = Calibration.load(good[0])
    assert cal.image_size == (640, 480) and math.isnan(cal.rms_px) and cal.K[0, 0] == 659.0


@pytest.mark.parametrize("old, new, match", [
    ("image_width: 640", "image_width: .nan", "key 'image_width' = nan: expected a whole number of pixels"),
    ("image_width: 640", "image_width: .inf", "key 'image_width' = inf"),
    ("image_width: 640", "image_width: -640", "key 'image_width' = -640"),
    ("image_width: 640", "image_width: 640.5", "key 'image_width' = 640.5"),
    ("image_width: 640", "image_width: 1e9", "key 'image_width' = 1e\\+09"),
    ("image_width: 640", "image_width: wide", "key 'image_width': expected a number"),
    ("image_height: 480", "image_height: 0", "image size 640x0 px: expected both >= 1"),
    ("image_width: 640\nimage_height: 480", "image_width: 60000\nimage_height: 60000",
     "image size 60000x60000 px: expected both >= 1, at most 8.3 megapixels"),
    ("data: [ 659., 0., 319.5", "data: [ .nan, 0., 319.5", "key 'camera_matrix': holds a value that is not a finite"),
    ("data: [ 659., 0., 319.5", "data: [ -659., 0., 319.5", "focal lengths fx = -659, fy = 659 px, expected both > 0"),
    ("239.5, 0., 0., 1. ]", "239.5, 0., 0., 0. ]", "key 'camera_matrix': expected \\[\\[fx, s, cx\\]"),
    ("data: [ 0., 0., 0., 0. ]", "data: [ 0., .inf, 0., 0. ]", "key 'distortion_coefficients': holds a value"),
    ("cols: 4", "cols: 3", ""),          # a matrix whose data does not match its shape: FileStorage's own error
    ("data: [ 0., 0., 2. ]", "data: [ 0., 0., -2. ]", "put the camera at z = -2 m, expected above the floor"),
    ("data: [ 0., 0., 2. ]", "data: [ 0., .nan, 2. ]", "key 'tvec': holds a value that is not a finite"),
    ("rms_reprojection_error_px: .Nan", "rms_reprojection_error_px: -1.", "key 'rms_reprojection_error_px' = -1"),
    ("n_views: 0", "n_views: 1e300", "key 'n_views' = 1e\\+300"),
])
def test_a_bad_field_is_one_line_naming_its_key(good, capsys, old, new, match):
    path, text = good
    assert old in text
    path.write_text(text.replace(old, new, 1))
    frames = path.parent / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "a.png"), np.zeros((48, 64), np.uint8))
    code = vision_cli.main(["visual-server", "--images", str(frames), "--calibration", str(path),
                            "--db", str(path.parent / "none.db")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("rain-twin: error: ")
    assert "calibration" in err and (match == "" or re.search(match, err)), err


def test_a_matrix_given_as_a_number_and_a_huge_file(good):
    path, text = good
    path.write_text(text.replace("rvec: !!opencv-matrix", "rvec: 3\nignored: !!opencv-matrix"))
    with pytest.raises(UserError, match="key 'rvec': expected an opencv-matrix of 3 numbers"):
        Calibration.load(path)
    path.write_bytes(b"%YAML:1.0\n" + b"#" * 300_000)
    with pytest.raises(UserError, match="300010 bytes, more than the 256 kB"):
        Calibration.load(path)
    with pytest.raises(UserError, match="is a folder"):
        Calibration.load(path.parent)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc (no files can be made there)")
def test_a_calibration_it_cannot_write_is_one_line_before_any_rendering(good, capsys, monkeypatch):
    from rain_twin.apps import cli
    from rain_twin.engine import calib_scene

    cal = Calibration.load(good[0])
    with pytest.raises(UserError, match="calibration file /proc/cal.yaml: cannot open it for writing"):
        cal.save("/proc/cal.yaml")              # was a cv2.error from FileStorage's first write
    monkeypatch.setattr(calib_scene, "calibrate", lambda *a, **k: pytest.fail("rendered"))
    assert cli.main(["calibrate", "--out", "/proc/cal.yaml"]) == 2
    assert capsys.readouterr().err == ("rain-twin: error: --out /proc/cal.yaml: cannot write it "
                                       "(No such file or directory)\n")
