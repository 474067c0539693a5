"""Mosaics, annotations and the offscreen re-render of a logged run (EGL)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from rain_twin.core import names

from rain_twin.analysis import render
from rain_twin.core.errors import UserError
from rain_twin.runlog.writer import RunLog
from rain_twin.vision.markers import write_marker_png
from rain_twin.world.assembly import Obstacle, RobotSpec, compile_world
from rain_twin.hardware.camera import OverheadCamera, project_world

NS = 1_000_000_000
GOAL = (0.25, 0.2)
TINY = {"name": "tiny", "seed": 1, "arena": "lab", "recognizer": "sift",
        "robots": [{"robot_id": 1, "start": [-0.5, -0.2, 30.0], "goal": list(GOAL)}],
        "obstacles": [{"name": "block", "center": [0.0, 0.35], "size": [0.2, 0.1], "yaw_deg": 20.0}]}


def tiny_pose(t: float) -> tuple[float, float, float]:
    """2 s along a gentle left curve at 0.3 m/s."""
    th = math.radians(30.0) + 0.3 * t
    return -0.5 + 0.3 * t * math.cos(th), -0.2 + 0.3 * t * math.sin(th), th


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("render") / "tiny.mcap"
    with RunLog(p, TINY) as log:
        for k in range(101):                      # 50 Hz for 2 s
            log.pose(k * NS // 50, 1, *tiny_pose(k / 50))
    return p


def test_mosaic_is_in_time_order_left_to_right_top_to_bottom():
    h, w, gap = 60, 80, 4
    frames = [np.full((h, w, 3), 10 + 20 * k, np.uint8) for k in range(12)]
    m = render.mosaic(frames, grid=(3, 4), labels=[f"t={k}" for k in range(12)], gap=gap)
    assert m.shape == (3 * h + 2 * gap, 4 * w + 3 * gap, 3)

    def tile_centre(r: int, c: int) -> np.ndarray:
        return m[r * (h + gap) + h - 10, c * (w + gap) + w // 2]    # below the label box

    assert (tile_centre(0, 0) == 10).all()                            # the first frame
    assert (tile_centre(0, 1) == 30).all()                            # then to the right
    assert (tile_centre(1, 0) == 10 + 20 * 4).all()                   # next row
    assert (tile_centre(2, 3) == 10 + 20 * 11).all()                  # the last frame
    # a label sits in each tile's top-left corner
    assert (m[0:16, 0:30] == 0).any() and (m[0:16, 0:30] > 120).any()
    # fewer frames leave blank tiles; more than fit is an error
    m9 = render.mosaic(frames[:9], grid=(3, 3))
    assert m9.shape == (3 * h + 2 * TILE_GAP(), 3 * w + 2 * TILE_GAP(), 3)
    assert (render.mosaic(frames[:5], grid=(2, 3))[h + TILE_GAP() + h // 2, 2 * (w + TILE_GAP()) + w // 2] == 0).all()
    with pytest.raises(ValueError, match="do not fit"):
        render.mosaic(frames, grid=(3, 3))
    assert render.pick_frames(100, 12)[0] == 0 and render.pick_frames(100, 12)[-1] == 99
    assert render.pick_frames(5, 12) == [0, 1, 2, 3, 4]


def TILE_GAP() -> int:
    return render.TILE_GAP_PX


def test_annotate_draws_a_green_goal_x_and_the_path():
    frame = np.full((240, 320, 3), 128, np.uint8)
    def w2p(x: float, y: float) -> tuple[float, float]:
        return 160 + 100 * x, 120 - 100 * y

    out = render.annotate(frame, w2p, goal_xy=(0.5, 0.5), path_xy=[(-1.0, -0.5), (0.0, -0.5)])
    assert (frame == 128).all()                                       # the input is not modified
    r, g, b = out[70, 210].astype(int)                                # the goal at pixel (210, 70)
    assert g > 150 and r < 80 and b < 80
    assert out[70 - 7, 210 - 7, 1] > 150 and out[70 + 7, 210 - 7, 1] > 150   # an X: arms on both diagonals
    assert (out[70, 200] == 128).all() and (out[60, 210] == 128).all()      # ... and not a plus
    pr, pg, pb = out[170, 110].astype(int)                            # the path along v = 170
    assert pr > 200 and 100 < pg < 180 and pb < 60


@pytest.mark.render
def test_renderer_projector_matches_the_pinhole_model_and_the_free_camera():
    world = compile_world([RobotSpec(1, 0.0, 0.0)])
    m = world.model
    gid = m.geom(names.robot(1, names.MARKER_GEOM)).id
    m.geom_matid[gid] = -1
    m.geom_rgba[gid] = (1.0, 0.0, 1.0, 1.0)
    with OverheadCamera(m, width=400, height=300) as cam:
        cam.render(world.data)
        proj = render.renderer_projector(cam.renderer)
        for p in [(0.0, 0.0), (0.5, 0.3), (-0.8, -0.6)]:
            np.testing.assert_allclose(proj(*p), project_world(m, world.data, [p[0], p[1], 0.0], width=400, height=300),
                                       atol=1e-3)
        # the free camera: the magenta plate's centroid lands where the projector puts it
        world.place(1, 0.3, -0.2, 0.5)
        cam.renderer.update_scene(world.data, camera=render._free_camera(3, 10), scene_option=cam.option)
        img = cam.renderer.render()
        top = render.renderer_projector(cam.renderer, z=names.MARKER_TOP_Z_M)
        r, g, b = (img[..., i].astype(int) for i in range(3))
        vs, us = np.nonzero((r > 120) & (b > 120) & (g < 60))
        assert len(us) > 50
        np.testing.assert_allclose([us.mean(), vs.mean()], top(0.3, -0.2), atol=3.0)


@pytest.mark.integration
@pytest.mark.render
def test_render_log_makes_a_mosaic_and_a_readable_video(tiny_log, tmp_path):
    out = tmp_path / "out"
    res = render.render_log(tiny_log, out, width=320, height=240, fps=10, frames=True)
    assert res["n_frames"] == 21 and len(res["frames"]) == 21            # 0.0, 0.1, ... 2.0 s
    cap = cv2.VideoCapture(str(res["video"]))
    n, shape = 0, None
    while True:
        ok, f = cap.read()
        if not ok:
            break
        n, shape = n + 1, f.shape
    cap.release()
    assert n == 21 and shape == (240, 320, 3)
    m = cv2.cvtColor(cv2.imread(str(res["mosaic"])), cv2.COLOR_BGR2RGB)
    gap = render.TILE_GAP_PX
    assert m.shape == (3 * 240 + 2 * gap, 4 * 320 + 3 * gap, 3)
    # the first tile shows the robot at its start, the last at its end: the robot moved
    first = cv2.cvtColor(cv2.imread(str(res["frames"][0])), cv2.COLOR_BGR2RGB)
    last_tile = m[2 * (240 + gap):, 3 * (320 + gap):]
    last = cv2.cvtColor(cv2.imread(str(res["frames"][-1])), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(last_tile[30:], last[30:])             # tile (2, 3) is the last frame
    np.testing.assert_array_equal(m[30:240, :320], first[30:])            # tile (0, 0) the first
    # the goal X is green where the overhead camera sees the goal
    world = compile_world([RobotSpec(1, 0.0, 0.0)])
    u, v = project_world(world.model, world.data, [GOAL[0], GOAL[1], 0.0], width=320, height=240)
    r, g, b = last[round(v), round(u)].astype(int)
    assert g > 150 and r < 90 and b < 90
    # without annotations, a re-rendered frame is the frame a direct render of that pose gives
    plain = render.render_log(tiny_log, tmp_path / "plain", width=320, height=240, fps=1, video=False,
                              mosaic=False, frames=True, annotate_frames=False)
    assert plain["n_frames"] == 3 and plain["mosaic"] is None
    again = cv2.cvtColor(cv2.imread(str(plain["frames"][-1])), cv2.COLOR_BGR2RGB)
    ob = Obstacle("block", 0.0, 0.35, 0.2, 0.1, math.radians(20.0))
    direct = compile_world([RobotSpec(1, *tiny_pose(0.0), marker_png=write_marker_png(1, tmp_path))], [ob])
    direct.place(1, *tiny_pose(2.0))
    with OverheadCamera(direct.model, width=320, height=240) as cam:
        expected = cam.render(direct.data)
    diff = np.abs(again.astype(int) - expected.astype(int))
    assert diff.mean() < 0.05 and (diff.max(axis=2) > 10).mean() < 1e-3
    start = cv2.imread(str(plain["frames"][0]))
    # it moved
    assert (np.abs(cv2.cvtColor(start, cv2.COLOR_BGR2RGB).astype(int) - again).max(axis=2) > 30).mean() > 0.005


@pytest.mark.integration
@pytest.mark.render
def test_render_log_free_camera_and_errors(tiny_log, tmp_path):
    res = render.render_log(tiny_log, tmp_path / "free", camera="free", width=240, height=180, fps=3, video=False)
    assert res["video"] is None and res["n_frames"] == 7 and res["mosaic"].is_file()
    with pytest.raises(UserError, match="camera 'nope'"):
        render.render_log(tiny_log, tmp_path / "x", camera="nope", video=False)
    empty = tmp_path / "empty.mcap"
    with RunLog(empty, TINY) as log:
        log.json("/events", 0, {"kind": "start", "detail": None})
    with pytest.raises(UserError, match="no /rain<id>/truth/pose"):
        render.render_log(empty, tmp_path / "y")


def test_render_refuses_an_unbounded_fps_and_a_file_where_a_folder_goes(tiny_log, tmp_path):
    with pytest.raises(UserError, match=r"fps=1000000.0: expected frames per second > 0 and <= 50"):
        render.render_log(tiny_log, tmp_path / "fast", fps=1e6)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(UserError, match=f"{a_file}: is a file, expected the render folder"):
        render.render_log(tiny_log, a_file, video=False)
    with pytest.raises(UserError, match="cannot create the render folder"):
        render.render_log(tiny_log, a_file / "under", video=False)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "frames").write_text("x")
    with pytest.raises(UserError, match="frames: is a file, where the render writes a folder"):
        render.render_log(tiny_log, tmp_path / "r", video=False, frames=True)
    (tmp_path / "v" / "video.mp4").mkdir(parents=True)
    with pytest.raises(UserError, match="video.mp4: is a folder, where the render writes a file"):
        render.render_log(tiny_log, tmp_path / "v")


@pytest.mark.parametrize("flags, line", [
    (["--fps", "1e6"], "rain-twin: error: --fps 1e+06: expected at most 50 frames per second"),
    (["--out", "{file}"], "rain-twin: error: --out {file}: is a file, expected the folder to render into"),
    (["--out", ""], "rain-twin render: error: argument --out: expected a folder, got an empty path"),
    (["--camera", "../../etc"], "rain-twin render: error: argument --camera: expected overhead, free or a "
                                "camera's name (1..80 letters, digits or _), got '../../etc'"),
    (["--camera", "c" * 100000], "rain-twin render: error: argument --camera: expected overhead, free or a "
                                 "camera's name (1..80 letters, digits or _), got '" + "c" * 60 + "...'"),
])
def test_render_command_refusals_are_one_line(tiny_log, tmp_path, capsys, flags, line):
    from rain_twin.apps import cli

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    flags = [f.replace("{file}", str(a_file)) for f in flags]
    try:
        code = cli.main(["render", str(tiny_log), *flags])
    except SystemExit as stop:          # argparse's refusals
        code = stop.code
    err = capsys.readouterr().err.strip().splitlines()
    if err[0].startswith("usage:"):     # argparse's own refusals print the usage before their one line
        err = err[-1:]
    assert code == 2 and len(err) == 1 and err[0].startswith(line.replace("{file}", str(a_file))), err


def test_a_logged_marker_png_is_checked_before_mujoco_decodes_it(tmp_path):
    from test_images import png_bomb

    bomb = tmp_path / "plate.png"
    bomb.write_bytes(png_bomb())
    with pytest.raises(UserError, match="marker_png .*plate.png: the image declares 30000x30000 px"):
        render._marker_png({"id": 1, "marker_png": str(bomb)}, "sift", tmp_path / "markers")
