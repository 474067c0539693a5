"""The overhead camera renders 640x480 through EGL, and the image obeys the pinhole model."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from rain_twin.core import names, units
from rain_twin.world.assembly import RobotSpec, compile_world
from rain_twin.hardware.camera import OverheadCamera, project_world

POSES = [(0.0, 0.0, 0.0), (0.45, 0.3, 1.0), (-0.6, -0.35, -2.0), (0.7, -0.4, 0.3)]


def _marker_centroid(frame: np.ndarray) -> np.ndarray:
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    mask = (r > 120) & (b > 120) & (g < 60)
    assert mask.sum() > 300, "the marker plate is not visible"
    vs, us = np.nonzero(mask)
    return np.array([us.mean(), vs.mean()])


@pytest.mark.render
def test_overhead_renders_640x480_and_matches_the_pinhole_model():
    world = compile_world([RobotSpec(1, 0.0, 0.0)])
    m = world.model
    gid = m.geom(names.robot(1, names.MARKER_GEOM)).id
    m.geom_matid[gid] = -1                       # paint the marker plate plain magenta
    m.geom_rgba[gid] = (1.0, 0.0, 1.0, 1.0)
    with OverheadCamera(m) as cam:
        for x, y, th in POSES:
            world.place(1, x, y, th)
            frame = cam.render(world.data)
            assert frame.shape == (units.RESOLUTION_Y, units.RESOLUTION_X, 3) and frame.dtype == np.uint8
            predicted = project_world(m, world.data, [x, y, names.MARKER_TOP_Z_M])
            np.testing.assert_allclose(_marker_centroid(frame), predicted, atol=2.0)
            # and the floor-plane map used by the datagrams agrees to within perspective
            u, v = units.world_to_px(x, y)
            assert abs(u - predicted[0]) < 12 and abs(v - predicted[1]) < 12


@pytest.mark.system
def test_missing_gl_backend_is_a_clear_error_not_a_traceback():
    env = dict(os.environ, MUJOCO_GL="nonsense")
    proc = subprocess.run([sys.executable, "-m", "rain_twin.apps.cli", "drive", "--out", os.devnull],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2
    assert "MUJOCO_GL" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.render
def test_marker_texture_is_set_per_robot(tmp_path):
    import cv2

    pngs = []
    for rid, colour in ((1, (0, 0, 255)), (2, (0, 255, 0))):   # BGR: red marker, green marker
        img = np.zeros((64, 64, 3), np.uint8)
        img[:] = colour
        path = tmp_path / f"m{rid}.png"
        cv2.imwrite(str(path), img)
        pngs.append(path)
    world = compile_world([RobotSpec(1, -0.3, 0.0, 0.0, marker_png=pngs[0]),
                           RobotSpec(2, 0.3, 0.0, 0.0, marker_png=pngs[1])])
    with OverheadCamera(world.model) as cam:
        frame = cam.render(world.data).astype(int)
    for rid, channel in ((1, 0), (2, 1)):
        u, v = project_world(world.model, world.data, [*world.pose(rid)[:2], names.MARKER_TOP_Z_M])
        patch = frame[int(v) - 5:int(v) + 5, int(u) - 5:int(u) + 5]
        means = patch.reshape(-1, 3).mean(axis=0)
        assert means[channel] > 2 * max(means[(channel + 1) % 3], means[(channel + 2) % 3]), (rid, means)


def test_video_writer_encodes_every_frame_in_order_from_its_own_copy(tmp_path):
    import av

    from rain_twin.analysis.render import VideoWriter
    levels = [10 * k for k in range(1, 21)]
    buf = np.zeros((48, 64, 3), np.uint8)
    with VideoWriter(tmp_path / "v.mp4", 10, (64, 48)) as w:
        for v in levels:
            buf[:] = v              # one buffer, reused at once: the writer must have copied it
            w.write(buf)
    with av.open(str(tmp_path / "v.mp4")) as c:
        got = [float(f.to_ndarray(format="rgb24").mean()) for f in c.decode(video=0)]
    assert len(got) == len(levels)
    np.testing.assert_allclose(got, levels, atol=3.0)


def test_video_writer_hands_the_encoders_error_to_the_caller(tmp_path):
    from rain_twin.analysis.render import VideoWriter

    class Broken:
        def encode(self, frame=None):
            raise RuntimeError("x264 refused the frame")

    w = VideoWriter(tmp_path / "v.mp4", 10, (64, 48))
    real, w._stream = w._stream, Broken()
    w.write(np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(RuntimeError, match="x264 refused"):
        for _ in range(50):                 # the error surfaces at a later write at the latest
            w.write(np.zeros((48, 64, 3), np.uint8))
            w._worker.join(0.01)
        w.close()
    w._stream = real
    w.close()                                # the error was told once: close only closes
    with pytest.raises(ValueError, match="closed"):
        w.write(np.zeros((48, 64, 3), np.uint8))
    w = VideoWriter(tmp_path / "w.mp4", 10, (64, 48))
    real, w._stream = w._stream, Broken()
    w.write(np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(RuntimeError, match="x264 refused"):
        w.close()                            # not yet told: close tells it
