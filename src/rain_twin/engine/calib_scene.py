"""The calibration rig: a checkerboard held under the overhead camera, rendered at many poses.

A real user calibrates the webcam by showing it a printed checkerboard at a dozen or
more poses -- tilted, near and far -- and then lays the board flat on the floor at
marked places to fix where the floor is. This module does that in the twin: it adds a
thin textured box (a mocap body, so it can be put anywhere without physics) to the
arena with ``dm_control.mjcf``, renders it, and hands the *images* and the board's
known floor placement to :mod:`rain_twin.vision.calibration`, which sees nothing else.

It may read MuJoCo (it is world-side); the ground truth it knows (the camera's ideal K,
its true pose) is only used to report how close the calibration came.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import mujoco
import numpy as np

from rain_twin.core import names
from rain_twin.core.errors import UserError
from rain_twin.hardware.camera import (
    OVERHEAD_MOUNT,
    CameraMount,
    OverheadCamera,
    add_camera,
    pinhole_intrinsics,
    project_world,
)
from rain_twin.world.assembly import mjcf      # dm_control.mjcf, imported without GL (core/gl.py)
from rain_twin.vision import calibration as vcal
from rain_twin.vision import rig
from rain_twin.vision.calibration import Calibration
from rain_twin.vision.rig import (  # noqa: F401 - the rig's geometry, as this module has always named it
    BOARD_BORDER_SQUARES,
    BOARD_INNER_CORNERS,
    BOARD_SQUARE_M,
    BOARD_THICKNESS_M,
    FLOOR_PLACES,
    HELD_LOWEST_M,
    HELD_MIN_VIEW_M,
    board_size_m,
)

BOARD_BODY = "calib_board"
BOARD_GEOM = "calib_board"
BOARD_TEXTURE = "calib_board"
_TEX_PX_PER_SQUARE = 32

# Held views: 20 poses give focal length ~0.1 % and the principal point ~1 px from the
# truth in 0.7 s of rendering and solving (docs/design/vision.md).
DEFAULT_N_POSES = 20
# A held height at which no pose of the board fits the view in 200 draws is tried again this
# many times, each a quarter of the way further down to HELD_LOWEST_M (more floor in view there):
# a narrow camera's highest held board has only HELD_MIN_VIEW_M of room (0.5 m and 100 deg: no pose
# at 0.23 m for seed 1). A height where a pose is found is never moved, so those poses do not change.
HELD_RETRIES = 4


def floor_places(mount: CameraMount = OVERHEAD_MOUNT) -> list[tuple[float, float, float]]:
    """:data:`FLOOR_PLACES` (laid out for the 2 m overhead camera) moved under ``mount``, scaled to its
    footprint and turned with it: the same three places in its image (exactly FLOOR_PLACES for the
    overhead camera)."""
    return rig.floor_places(mount.x, mount.y, mount.height_m, mount.fovy_deg, mount.width, mount.height,
                            mount.yaw_deg)


def _board_dims() -> tuple[int, int]:
    """Squares across and down, including the white border."""
    cols, rows = BOARD_INNER_CORNERS
    return cols + 1 + 2 * BOARD_BORDER_SQUARES, rows + 1 + 2 * BOARD_BORDER_SQUARES


def checkerboard_png() -> bytes:
    """The board texture as PNG bytes: black/white squares inside a white border."""
    nx, ny = _board_dims()
    p = _TEX_PX_PER_SQUARE
    img = np.full((ny * p, nx * p), 255, np.uint8)
    b = BOARD_BORDER_SQUARES
    for j in range(b, ny - b):
        for i in range(b, nx - b):
            if (i + j) % 2 == 0:
                img[j * p:(j + 1) * p, i * p:(i + 1) * p] = 0
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def board_corners_local() -> np.ndarray:
    """Inner corners in the board body's frame (m), shape (rows, cols, 3), on the top face.

    MuJoCo maps the PNG onto the box's +z face with the image's right edge along the
    body's +x and its top edge along +y (checked in a render), so corner (i, j) -- i-th
    across, j-th down the PNG -- sits at x = (i - (cols-1)/2) s, y = ((rows-1)/2 - j) s.
    """
    cols, rows = BOARD_INNER_CORNERS
    s = BOARD_SQUARE_M
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    x = (i - (cols - 1) / 2) * s
    y = ((rows - 1) / 2 - j) * s
    z = np.full_like(x, BOARD_THICKNESS_M / 2, dtype=float)
    return np.stack([x, y, z], axis=-1)


def _quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, float).ravel())
    return q


def _rot_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle)[0]


@dataclass(frozen=True)
class BoardPose:
    """Where the board's centre is (world, m) and its orientation (3 x 3, body -> world)."""

    pos: np.ndarray
    rot: np.ndarray

    def corners_world(self) -> np.ndarray:
        """Inner corners in world coordinates, (rows * cols) x 3 in findChessboardCorners order."""
        local = board_corners_local().reshape(-1, 3)
        return local @ self.rot.T + self.pos

    @classmethod
    def on_floor(cls, x: float, y: float, yaw: float) -> "BoardPose":
        return cls(np.array([x, y, BOARD_THICKNESS_M / 2]), _rot_axis_angle(np.array([0, 0, 1.0]), yaw))


class CalibrationRig:
    """The arena with a checkerboard on a mocap body, and the camera ``mount`` to render it
    (the arena's ``overhead`` by default; another mount is added to the arena as the twin adds it)."""

    def __init__(self, arena: str = "lab", mount: CameraMount = OVERHEAD_MOUNT) -> None:
        root = mjcf.from_path(str(names.ARENAS[arena]))
        if mount.name != names.OVERHEAD_CAMERA:
            add_camera(root, mount)
        self.mount = mount
        root.asset.add("texture", name=BOARD_TEXTURE, type="2d",
                       file=mjcf.Asset(checkerboard_png(), ".png"))
        root.asset.add("material", name=BOARD_TEXTURE, texture=BOARD_TEXTURE, texuniform=False,
                       specular=0.0, shininess=0.0, reflectance=0.0)
        wx, wy = board_size_m()
        body = root.worldbody.add("body", name=BOARD_BODY, mocap=True, pos=[0, 0, -1.0])
        body.add("geom", name=BOARD_GEOM, type="box", size=[wx / 2, wy / 2, BOARD_THICKNESS_M / 2],
                 material=BOARD_TEXTURE, contype=0, conaffinity=0)
        self.model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
        self.data = mujoco.MjData(self.model)
        self._mocap = int(self.model.body_mocapid[self.model.body(BOARD_BODY).id])
        self.camera = OverheadCamera(self.model, mount.name, mount.width, mount.height)

    def close(self) -> None:
        self.camera.close()

    def __enter__(self) -> "CalibrationRig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(self, pose: BoardPose) -> np.ndarray:
        """An RGB overhead frame with the board at ``pose``."""
        self.data.mocap_pos[self._mocap] = pose.pos
        self.data.mocap_quat[self._mocap] = _quat_from_matrix(pose.rot)
        mujoco.mj_forward(self.model, self.data)
        return self.camera.render(self.data)

    def fully_visible(self, pose: BoardPose, margin_px: float = 12.0) -> bool:
        """The whole board (its outer edge) is inside the frame -- the user's own check."""
        wx, wy = board_size_m()
        outer = np.array([[sx * wx / 2, sy * wy / 2, BOARD_THICKNESS_M / 2] for sx in (-1, 1) for sy in (-1, 1)])
        self.data.mocap_pos[self._mocap] = pose.pos
        mujoco.mj_forward(self.model, self.data)
        for p in outer @ pose.rot.T + pose.pos:
            mt = self.mount
            u, v = project_world(self.model, self.data, p, mt.name, mt.width, mt.height)
            if not (margin_px <= u <= mt.width - 1 - margin_px and margin_px <= v <= mt.height - 1 - margin_px):
                return False
        return True

    def held_poses(self, n: int, seed: int = 0) -> list[BoardPose]:
        """``n`` hand-held board poses: tilted 15-45 deg about varied axes, 0.15-1.1 m up under
        the 2 m overhead camera (the same fraction of the way up under another mount).

        Heights and tilts are spread evenly and the rest drawn from ``seed``; a pose whose
        board leaves the frame is drawn again, as a user would move the board back into view.
        """
        rng = np.random.default_rng(seed)
        poses: list[BoardPose] = []
        mt = self.mount
        # the highest board: 0.45 of the way down from the camera (1.1 m under the 2 m camera),
        # or lower where a narrow or low camera could not hold the whole board in view there
        top = min(0.55 * mt.height_m, mt.height_m - HELD_MIN_VIEW_M / math.tan(math.radians(mt.fovy_deg / 2)))
        heights = np.linspace(HELD_LOWEST_M, top, n)
        tilts = np.radians(np.linspace(15.0, 45.0, n))
        rng.shuffle(tilts)
        for k in range(n):
            pose = self._held_pose(rng, heights[k], tilts[k])
            for j in range(1, HELD_RETRIES + 1):
                if pose is not None or heights[k] <= HELD_LOWEST_M:
                    break
                pose = self._held_pose(rng, heights[k] - j / HELD_RETRIES * (heights[k] - HELD_LOWEST_M), tilts[k])
            if pose is None:
                raise UserError(f"no pose of the held checkerboard {heights[k]:.2f} m up fits its view "
                                f"({mt.height_m:g} m up, fovy {mt.fovy_deg:g} deg)")
            poses.append(pose)
        return poses

    def _held_pose(self, rng: np.random.Generator, z: float, tilt: float) -> BoardPose | None:
        """A held pose ``z`` up, tilted ``tilt``, that the camera sees whole (200 draws), or None."""
        mt = self.mount
        for _ in range(200):
            tilt_axis_angle = rng.uniform(0, 2 * np.pi)
            axis = np.array([math.cos(tilt_axis_angle), math.sin(tilt_axis_angle), 0.0])
            turn = rng.uniform(-0.6, 0.6) + math.radians(mt.yaw_deg)      # as it looks in the image
            rot = _rot_axis_angle(axis, tilt) @ _rot_axis_angle(np.array([0, 0, 1.0]), turn)
            # half the height of the view at this distance: the board may go to the edges
            reach = (mt.height_m - z) * math.tan(math.radians(mt.fovy_deg / 2))
            du, dv = rng.uniform(-reach, reach) * mt.width / mt.height, rng.uniform(-reach, reach)
            a = math.radians(mt.yaw_deg)
            pos = np.array([mt.x + (math.cos(a) * du - math.sin(a) * dv),
                            mt.y + (math.sin(a) * du + math.cos(a) * dv), z])
            pose = BoardPose(pos, rot)
            if self.fully_visible(pose):
                return pose
        return None


@dataclass(frozen=True)
class CalibrationResult:
    """What ``rain-twin calibrate`` found, and how far it is from the rendered camera's truth."""

    calibration: Calibration
    path: Path
    n_views: int                    # held views rendered
    n_used: int                     # views where the board was found
    truth_K: np.ndarray
    truth_camera_position: np.ndarray
    focal_error_rel: float          # max |f_est / f_true - 1| over fx, fy
    principal_point_error_px: float # |(cx, cy)_est - (cx, cy)_true|
    camera_position_error_m: float

    def summary(self) -> str:
        c = self.calibration
        return (f"calibrated from {self.n_used}/{self.n_views} views: fx={c.K[0, 0]:.2f} fy={c.K[1, 1]:.2f} "
                f"cx={c.K[0, 2]:.2f} cy={c.K[1, 2]:.2f} px, RMS {c.rms_px:.3f} px; floor extrinsics RMS "
                f"{c.extrinsic_rms_px:.3f} px; vs truth: focal {100 * self.focal_error_rel:.2f} %, "
                f"principal point {self.principal_point_error_px:.2f} px, camera position "
                f"{1000 * self.camera_position_error_m:.1f} mm; wrote {self.path}")


def calibrate(out_path: Path | str, n_poses: int = DEFAULT_N_POSES, seed: int = 0, arena: str = "lab",
              mount: CameraMount = OVERHEAD_MOUNT) -> CalibrationResult:
    """Render the checkerboard at ``n_poses`` held poses and 3 floor places under the camera
    ``mount`` (the arena's ``overhead`` by default), calibrate, save YAML.

    Intrinsics from the held views (``cv2.calibrateCamera``), extrinsics from the floor
    views (``cv2.solvePnP``); the result is written with ``cv2.FileStorage`` to ``out_path``.

    The room is ``arena``; a camera the lab cannot calibrate (its floor places beyond the lab's
    walls, or its squares too small on the lab's darker floor) is calibrated again on the open
    floor, the same floor plane without walls: every camera vision/rig.calibration_problem admits
    calibrates there, and one the lab calibrates is calibrated in the lab as before.
    """
    if n_poses < 6:
        raise ValueError(f"n_poses={n_poses}: calibrateCamera needs at least 6 views")
    try:
        return _calibrate(out_path, n_poses, seed, arena, mount)
    except UserError:
        if arena != "lab":
            raise
        return _calibrate(out_path, n_poses, seed, "open_floor", mount)


def _calibrate(out_path: Path | str, n_poses: int, seed: int, arena: str, mount: CameraMount) -> CalibrationResult:
    size = (mount.width, mount.height)
    with CalibrationRig(arena, mount) as rig:
        held = [rig.render(p) for p in rig.held_poses(n_poses, seed)]
        floor_poses = [BoardPose.on_floor(*p) for p in floor_places(mount)]
        floor = [(rig.render(p), p.corners_world()) for p in floor_poses]
        K_true = pinhole_intrinsics(rig.model, mount.name, mount.width, mount.height)
        cam_true = rig.data.cam_xpos[rig.model.camera(mount.name).id].copy()
    K, dist, rms, n_used = vcal.calibrate_intrinsics(held, size)
    rvec, tvec, ext_rms = vcal.calibrate_extrinsics(floor, K, dist)
    cal = Calibration(K, dist, rvec, tvec, size, rms_px=rms, extrinsic_rms_px=ext_rms, n_views=n_used)
    path = cal.save(out_path)
    f_err = max(abs(K[0, 0] / K_true[0, 0] - 1.0), abs(K[1, 1] / K_true[1, 1] - 1.0))
    pp_err = float(np.hypot(K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2]))
    pos_err = float(np.linalg.norm(cal.camera_position - cam_true))
    return CalibrationResult(cal, path, n_poses, n_used, K_true, cam_true, float(f_err), pp_err, pos_err)
