"""Figures of a run: thesis-style mosaics, annotated frames, and offscreen re-renders of a log.

The thesis shows its experiments (§6.1, Fig. 2.8, 6.1-6.3) as 3x3 or 3x4 mosaics of
overhead frames in time order, left to right, top to bottom, with the goal as a green X.
:func:`mosaic` and :func:`annotate` make those from any frames (the runner's live
frames); :func:`render_log` rebuilds the world from a log's scenario and re-renders the
run from its logged true poses, from the overhead webcam or a free orbiting camera,
into a mosaic and an mp4 (rain_twin.runlog.video.VideoWriter). Rendering is a consumer of states:
nothing here steps physics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from rain_twin.core import names, units
from rain_twin.core.errors import UserError
from rain_twin.runlog.video import VideoWriter, count_video_frames  # noqa: F401  (count_video_frames: re-exported)

if TYPE_CHECKING:
    import mujoco

GOAL_RGB = (0, 200, 0)          # the thesis's green X
PATH_RGB = (255, 140, 0)        # orange: visible on the grey floor and apart from the state colours
LABEL_FG = (255, 255, 255)
LABEL_BG = (0, 0, 0)
TILE_GAP_PX = 4
GAP_RGB = (255, 255, 255)

WorldToPixel = Callable[[float, float], tuple[float, float]]


# --- mosaics and annotations ---------------------------------------------------------------
def pick_frames(n_frames: int, n_tiles: int) -> list[int]:
    """Indices of ``n_tiles`` frames evenly spread over ``n_frames`` (first and last included)."""
    if n_frames <= 0:
        return []
    if n_frames <= n_tiles:
        return list(range(n_frames))
    return [int(round(i)) for i in np.linspace(0, n_frames - 1, n_tiles)]


def _label(img: np.ndarray, text: str) -> None:
    scale = max(0.4, img.shape[0] / 900.0)
    thick = 1 if scale < 0.8 else 2
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    cv2.rectangle(img, (0, 0), (w + 8, h + base + 6), LABEL_BG, -1)
    cv2.putText(img, text, (4, h + 3), cv2.FONT_HERSHEY_SIMPLEX, scale, LABEL_FG, thick, cv2.LINE_AA)


def mosaic(frames: Sequence[np.ndarray], grid: tuple[int, int] = (3, 4), labels: Sequence[str] | None = None,
           gap: int = TILE_GAP_PX) -> np.ndarray:
    """Tile frames in time order left to right, top to bottom, with a small label on each.

    ``grid`` is (rows, cols); tile (r, c) holds ``frames[r * cols + c]`` and starts at
    pixel ``(r * (h + gap), c * (w + gap))``. Frames of another size are resized to the
    first one's; missing tiles stay blank; more frames than tiles is an error (use
    :func:`pick_frames`). ``labels`` default to ``#1, #2, ...``.
    """
    rows, cols = grid
    if not frames:
        raise ValueError("mosaic of no frames")
    if len(frames) > rows * cols:
        raise ValueError(f"{len(frames)} frames do not fit a {rows}x{cols} mosaic; pick_frames() first")
    if labels is not None and len(labels) != len(frames):
        raise ValueError(f"{len(labels)} labels for {len(frames)} frames")
    h, w = frames[0].shape[:2]
    out = np.empty((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), np.uint8)
    out[:] = GAP_RGB
    for k, f in enumerate(frames):
        tile = np.ascontiguousarray(f[..., :3], dtype=np.uint8)
        if tile.ndim == 2:
            tile = np.repeat(tile[..., None], 3, axis=2)
        if tile.shape[:2] != (h, w):
            tile = cv2.resize(tile, (w, h), interpolation=cv2.INTER_AREA)
        tile = tile.copy()
        _label(tile, labels[k] if labels is not None else f"#{k + 1}")
        r, c = divmod(k, cols)
        out[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w] = tile
    for k in range(len(frames), rows * cols):
        r, c = divmod(k, cols)
        out[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w] = 0
    return out


_make_mosaic = mosaic   # render_log's ``mosaic`` flag shadows the name


def annotate(frame: np.ndarray, world_to_pixel: WorldToPixel, goal_xy: tuple[float, float] | None = None,
             path_xy: Iterable[tuple[float, float]] | np.ndarray | None = None) -> np.ndarray:
    """A copy of an RGB frame with the path drawn (orange) and a green X at the goal.

    ``world_to_pixel(x, y) -> (u, v)`` maps floor points (m) to pixels, e.g.
    :func:`camera_projector` or :func:`renderer_projector`.
    """
    img = np.ascontiguousarray(frame[..., :3], dtype=np.uint8).copy()
    scale = max(1.0, img.shape[0] / 480.0)
    if path_xy is not None:
        pts = np.array([world_to_pixel(float(x), float(y)) for x, y in np.asarray(path_xy, float).reshape(-1, 2)])
        pts = pts.reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]             # points behind the camera
        if len(pts) >= 2:
            cv2.polylines(img, [np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2)], False, PATH_RGB,
                          max(1, round(2 * scale)), cv2.LINE_AA, shift=4)
    goal_uv = world_to_pixel(float(goal_xy[0]), float(goal_xy[1])) if goal_xy is not None else None
    if goal_uv is not None and all(math.isfinite(c) for c in goal_uv):
        u, v = goal_uv
        s, t = 9 * scale, max(2, round(3 * scale))
        for a, b in (((u - s, v - s), (u + s, v + s)), ((u - s, v + s), (u + s, v - s))):
            cv2.line(img, (round(a[0] * 16), round(a[1] * 16)), (round(b[0] * 16), round(b[1] * 16)),
                     GOAL_RGB, t, cv2.LINE_AA, shift=4)
    return img


def camera_projector(model: mujoco.MjModel, data: mujoco.MjData, camera: str = names.OVERHEAD_CAMERA,
                     width: int = units.RESOLUTION_X, height: int = units.RESOLUTION_Y,
                     z: float = 0.0) -> WorldToPixel:
    """world (x, y, z) -> pixel for a named camera, by its true pose and ideal K (floor plane by default)."""
    from rain_twin.hardware.camera import project_world

    def f(x: float, y: float) -> tuple[float, float]:
        u, v = project_world(model, data, np.array([x, y, z]), camera, width, height)
        return float(u), float(v)
    return f


def renderer_projector(renderer: mujoco.Renderer, z: float = 0.0) -> WorldToPixel:
    """world (x, y, z) -> pixel for whatever camera ``renderer`` last updated its scene with.

    Uses the OpenGL camera MuJoCo built (the average of ``scene.camera[0..1]``: position,
    forward, up and frustum), so it serves the free camera too. Pixel (0, 0) is the top-left pixel's centre.
    """
    import mujoco
    # the scene holds a stereo pair ipd apart; a mono render uses their average
    cam = mujoco.mjv_averageCamera(renderer.scene.camera[0], renderer.scene.camera[1])
    pos, fwd, up = (np.array(cam.pos, float), np.array(cam.forward, float), np.array(cam.up, float))
    right = np.cross(fwd, up)
    near, bottom, top, centre = cam.frustum_near, cam.frustum_bottom, cam.frustum_top, cam.frustum_center
    w, h = renderer.width, renderer.height
    half_w = cam.frustum_width / 2 if cam.frustum_width > 0 else 0.5 * (top - bottom) * w / h

    def f(x: float, y: float) -> tuple[float, float]:
        d = np.array([x, y, z]) - pos
        zc = float(d @ fwd)
        if zc <= 1e-9:
            return (math.nan, math.nan)
        xn = (float(d @ right) * near / zc - centre) / half_w
        yn = (float(d @ up) * near / zc - (top + bottom) / 2) / ((top - bottom) / 2)
        return ((xn + 1) / 2 * w - 0.5, (1 - yn) / 2 * h - 0.5)
    return f


# --- re-rendering a log -------------------------------------------------------------------------
def write_mosaic(media: Any, log: Any) -> Path | None:
    """A 3x4 mosaic of a :class:`~rain_twin.runlog.recorders.MediaRecorder`'s kept frames in time order,
    goal X and path (from ``log``, the run's Log) drawn (Fig. 6.1-6.3 style); None without frames."""
    if not media.keyframes:
        return None
    projs = [(x0, w, h, camera_projector(media.model, media.data, name, w, h)) for name, x0, w, h in media.tiles]
    tiles, labels = [], []
    for k in pick_frames(len(media.keyframes), 12):
        t, jpg = media.keyframes[k]
        frame = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        for rid, (gx, gy) in media.goals.items():
            p = log.poses.get(rid)
            path = None
            if p is not None and len(p.t):
                sel = p.t <= t + 1e-9
                path = np.column_stack([p.x[sel], p.y[sel]])
            for x0, w, h, proj in projs:      # each camera's part of the frame with its own projection
                frame[:h, x0:x0 + w] = annotate(frame[:h, x0:x0 + w], proj, (gx, gy), path)
        tiles.append(frame)
        labels.append(f"t = {t:.1f} s")
    out = media.out_dir / "mosaic.png"
    cv2.imwrite(str(out), cv2.cvtColor(mosaic(tiles, (3, 4), labels), cv2.COLOR_RGB2BGR))
    return out


PATH_RADIUS_M = 0.005           # the drawn path: a chain of thin capsules on the floor
GOAL_ARM_M = 0.055              # half-length of each arm of the goal X
MAX_PATH_SEGMENTS = 400         # per robot and frame: the scene has a fixed geom budget
# A re-render's frame rate: the true poses it places the robots at are logged at 50 Hz
# (engine.twin.POSE_PERIOD_S); a faster render only interpolates between the same samples,
# and an unbounded one (--fps 1e6) would render a million frames per simulated second.
MAX_RENDER_FPS = 50.0


def add_scene_overlays(scene: mujoco.MjvScene, paths: Iterable[np.ndarray],
                       goals: Iterable[tuple[float, float]]) -> None:
    """Draw paths (orange) and goal Xs (green) *into* a MuJoCo scene, on the floor.

    Unlike :func:`annotate` (a 2-D overlay), these are 3-D decor geoms: robots occlude
    them and any camera sees them in perspective. Call after ``update_scene``.
    """
    import mujoco

    def new_geom(kind: int, rgba: tuple[int, int, int]) -> mujoco.MjvGeom | None:
        if scene.ngeom >= scene.maxgeom:
            return None
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, kind, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                            np.array([*(c / 255 for c in rgba), 1.0], np.float32))
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        g.emission = 0.25
        g.specular = 0.0
        scene.ngeom += 1
        return g

    capsule = mujoco.mjtGeom.mjGEOM_CAPSULE
    for path in paths:
        pts = np.asarray(path, float).reshape(-1, 2)
        if len(pts) > MAX_PATH_SEGMENTS + 1:
            idx = np.unique(np.linspace(0, len(pts) - 1, MAX_PATH_SEGMENTS + 1).round().astype(int))
            pts = pts[idx]
        for a, b in zip(pts[:-1], pts[1:]):
            if np.hypot(*(b - a)) < 1e-6:
                continue
            g = new_geom(capsule, PATH_RGB)
            if g is None:
                return
            mujoco.mjv_connector(g, capsule, PATH_RADIUS_M, np.array([a[0], a[1], 0.002]),
                                 np.array([b[0], b[1], 0.002]))
    for gx, gy in goals:
        for sign in (1.0, -1.0):
            g = new_geom(capsule, GOAL_RGB)
            if g is None:
                return
            d = GOAL_ARM_M / math.sqrt(2)
            mujoco.mjv_connector(g, capsule, 0.008, np.array([gx - d, gy - sign * d, 0.003]),
                                 np.array([gx + d, gy + sign * d, 0.003]))


def _free_camera(k: int, n: int) -> mujoco.MjvCamera:
    """An oblique camera orbiting 60 deg around the arena centre over the run."""
    import mujoco
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.0, 0.0, 0.0)
    cam.distance = 2.7
    cam.elevation = -48.0
    cam.azimuth = -120.0 + 60.0 * (k / max(n - 1, 1))
    return cam


def _marker_png(robot: dict, default_kind: str, folder: Path) -> Path | None:
    """The marker texture the live run used: ``marker_png`` if it exists, else the recogniser's kind."""
    from rain_twin.vision.images import MAX_MARKER_PIXELS, check_declared
    from rain_twin.vision.markers import write_marker_png
    png = robot.get("marker_png")
    if png and Path(png).is_file():
        try:
            with open(png, "rb") as f:          # MuJoCo decodes the texture whole: its size is checked first
                head = f.read(65536)
        except OSError as exc:
            raise UserError(f"marker_png {png}: cannot read it ({exc.strerror or exc})") from None
        check_declared(head, f"marker_png {png}", MAX_MARKER_PIXELS)
        return Path(png)
    kind = robot.get("marker", default_kind)
    if kind in (None, "none", "default"):
        return None
    if kind not in ("sift", "aruco"):
        kind = "sift"           # a plug-in localiser's run: the twin's robots wear the SIFT plate
    return write_marker_png(int(robot.get("id", robot.get("robot_id"))), folder, kind)


def render_log(mcap_path: Path | str, out_dir: Path | str, camera: str = "overhead",
               width: int = units.RESOLUTION_X, height: int = units.RESOLUTION_Y, fps: float = 10.0,
               mosaic: bool = True, video: bool = True, frames: bool = False,
               grid: tuple[int, int] = (3, 4), annotate_frames: bool = True, log: Any = None) -> dict:
    """Re-render a logged run offscreen from its true poses: mosaic.png, video.mp4, frames/.

    ``log``: the run's log as :func:`rain_twin.analysis.read_log` gave it, when the caller has
    read it already (it is read from ``mcap_path`` otherwise).

    The world is rebuilt from the scenario metadata (arena, obstacles; robots at their
    first logged poses) with ``compile_world``; every output frame at ``fps`` places each
    robot at its pose interpolated at that time. ``camera`` is ``"overhead"``, any named
    camera, or ``"free"`` (an oblique camera orbiting the arena). With ``annotate_frames``
    the goal Xs and the paths so far are drawn on the floor in 3-D
    (:func:`add_scene_overlays`), so robots pass over them. Returns the paths written.
    """
    from rain_twin import analysis
    from rain_twin.hardware.camera import OverheadCamera
    from rain_twin.runlog.writer import scenario_goals
    from rain_twin.world.assembly import Obstacle, RobotSpec, compile_world

    mcap_path, out = Path(mcap_path), Path(out_dir)
    if not (0 < fps <= MAX_RENDER_FPS):
        raise UserError(f"fps={fps}: expected frames per second > 0 and <= {MAX_RENDER_FPS:g} (the rate the "
                        f"true poses are logged at)")
    if width < 16 or height < 16:
        raise UserError(f"resolution {width}x{height}: expected at least 16x16")
    log = log if log is not None else analysis.read_log(mcap_path)
    tracks = {rid: tr for rid, tr in log.poses.items() if len(tr)}
    if not tracks:
        raise UserError(f"{mcap_path}: no /rain<id>/truth/pose messages to re-render")
    _make_folder(out, "the render folder")
    for name, is_dir in (("markers", True), ("frames", True), ("video.mp4", False), ("mosaic.png", False)):
        p = out / name
        if (p.is_dir() and not is_dir) or (p.exists() and not p.is_dir() and is_dir):
            raise UserError(f"{p}: is {'a folder' if p.is_dir() else 'a file'}, where the render writes "
                            f"{'a folder' if is_dir else 'a file'}; remove it or choose another --out")
    scen_robots = {int(r.get("id", r.get("robot_id"))): r for r in log.scenario.get("robots", []) or []
                   if r.get("id", r.get("robot_id")) is not None}
    try:
        specs = [RobotSpec(rid, float(tr.x[0]), float(tr.y[0]), float(tr.theta[0]),
                           _marker_png(scen_robots.get(rid, {"id": rid}), str(log.scenario.get("recognizer", "sift")),
                                       out / "markers"))
                 for rid, tr in sorted(tracks.items())]
        obstacles = [Obstacle(o["name"], o["cx"], o["cy"], o["size_x"], o["size_y"], o["yaw"],
                              **({"height": o["height"]} if "height" in o else {}))
                     for o in analysis.scenario_obstacles(log.scenario)]
        world = compile_world(specs, obstacles, str(log.scenario.get("arena", "lab")))
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{mcap_path}: the scenario metadata cannot rebuild the world ({exc})") from None

    t0 = min(tr.t[0] for tr in tracks.values())
    t1 = max(tr.t[-1] for tr in tracks.values())
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    times = t0 + np.arange(n) / fps
    keep = set(pick_frames(n, grid[0] * grid[1])) if mosaic else set()
    goals = scenario_goals(log.scenario)
    named = names.OVERHEAD_CAMERA if camera == "free" else camera
    try:
        world.model.camera(named)
    except KeyError:
        raise UserError(f"camera {camera!r}: not in the model (use 'overhead', 'free' or a named camera)") from None

    result: dict = {"mosaic": None, "video": None, "frames": [], "n_frames": n, "fps": fps,
                    "camera": camera, "width": width, "height": height}
    tiles: list[np.ndarray] = []
    tile_t: list[float] = []
    writer = None
    video_path = out / "video.mp4"
    frames_dir = out / "frames"
    if frames:
        _make_folder(frames_dir, "the frames folder")
    cam = OverheadCamera(world.model, named, width, height)
    try:
        if video:
            try:
                writer = VideoWriter(video_path, float(fps), (width, height))
            except OSError as exc:
                raise UserError(f"{video_path}: cannot write the video ({exc.strerror or exc})") from None
        for k, t in enumerate(times):
            if not (video or frames or k in keep):
                continue            # a mosaic alone needs only its tiles
            for rid, tr in tracks.items():
                x, y, th = tr.at(t)
                world.place(rid, float(x), float(y), float(th))
            view = _free_camera(k, n) if camera == "free" else named
            cam.renderer.update_scene(world.data, camera=view, scene_option=cam.option)
            if annotate_frames:
                paths = []
                for tr in tracks.values():
                    sel = tr.t <= t
                    x, y, _ = tr.at(t)
                    paths.append(np.vstack([np.column_stack([tr.x[sel], tr.y[sel]]), [[x, y]]]))
                add_scene_overlays(cam.renderer.scene, paths, [goals[r] for r in tracks if r in goals])
            img = cam.renderer.render()
            if writer is not None:
                writer.write(img)
            if frames:
                bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
                p = frames_dir / f"frame_{k:05d}.png"
                _write_image(p, bgr)
                result["frames"].append(p)
            if k in keep:
                tiles.append(img)
                tile_t.append(float(t))
    finally:
        cam.close()
        if writer is not None:
            writer.close()

    if video:
        cap = cv2.VideoCapture(str(video_path))
        try:
            if not cap.isOpened():
                raise UserError(f"{video_path}: written but OpenCV cannot read it back")
            result["video_frames"] = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
        result["video"] = video_path
    if mosaic and tiles:
        m = _make_mosaic(tiles, grid, [f"t = {t:.1f} s" for t in tile_t])
        p = out / "mosaic.png"
        _write_image(p, cv2.cvtColor(m, cv2.COLOR_RGB2BGR))
        result["mosaic"] = p
    return result


def _make_folder(path: Path, what: str) -> None:
    if path.exists() and not path.is_dir():
        raise UserError(f"{path}: is a file, expected {what} (a folder); choose another --out")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{path}: cannot create {what} ({exc.strerror or exc})") from None


def _write_image(path: Path, bgr: np.ndarray) -> None:
    if not cv2.imwrite(str(path), bgr):
        raise UserError(f"{path}: OpenCV could not write it (a full disk, or no permission?)")
