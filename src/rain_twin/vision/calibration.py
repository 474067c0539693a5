"""The overhead camera's calibration: intrinsics K and distortion from OpenCV, floor extrinsics.

The thesis models the webcam as a pinhole ``w = K [R|t] X`` (§5.2) with the camera
2 m above the floor and ``R = diag(1, -1, -1)``; its intrinsics came from a
calibration. The twin does the same with OpenCV, as a real user would:

1. a checkerboard seen at a dozen or more poses (tilted, at various heights) gives K and
   the distortion (``cv2.calibrateCamera``);
2. the same board lying flat on the floor at known world poses gives the extrinsics
   (``cv2.solvePnP``): ``X_cam = R X_world + t`` with ``X_world`` in the world frame of
   ``rain_twin.core.units`` (metres, x east, y north, z up).

The rendering rig that produces those views is ``rain_twin.engine.calib_scene``; this
module only sees images and board geometry (vision never reads MuJoCo: docs/design/layout.md).
:class:`Calibration` is what the visual server uses to map image points to a horizontal
plane -- the marker plane at ``names.MARKER_TOP_Z_M`` -- and back. It is stored with
``cv2.FileStorage`` (YAML), so any OpenCV program can read it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from rain_twin.core.errors import UserError
from rain_twin.vision.images import MAX_FRAME_PIXELS

# the checkerboard the calibration rig shows (vision/rig.py has it and where it is shown)
from rain_twin.vision.rig import BOARD_INNER_CORNERS, BOARD_SQUARE_M

# findChessboardCorners / cornerSubPix settings
_FIND_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
_SUBPIX_WIN = (5, 5)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
# A webcam lens is modelled with k1, k2, p1, p2; k3 is fixed at 0 because with a dozen
# views it only trades off against K (the rendered camera has no distortion at all,
# which the estimate should -- and does -- find).
CALIB_FLAGS = cv2.CALIB_FIX_K3


def board_object_points(inner: tuple[int, int] = BOARD_INNER_CORNERS,
                        square_m: float = BOARD_SQUARE_M) -> np.ndarray:
    """The board's inner corners in the board frame (metres, z = 0), in OpenCV's corner order.

    Row-major, ``inner[0]`` corners along the board's +x per row, rows along +y -- the
    order ``cv2.findChessboardCorners`` reports when the board is seen unrotated.
    """
    cols, rows = inner
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return grid


def find_board(image: np.ndarray, inner: tuple[int, int] = BOARD_INNER_CORNERS) -> np.ndarray | None:
    """Sub-pixel inner corners (N x 1 x 2 float32) of the checkerboard in an image, or None."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    ok, corners = cv2.findChessboardCorners(gray, inner, flags=_FIND_FLAGS)
    if not ok:
        return None
    return cv2.cornerSubPix(gray, corners, _SUBPIX_WIN, (-1, -1), _SUBPIX_CRITERIA)


@dataclass(frozen=True)
class Calibration:
    """A calibrated camera: intrinsics, distortion, world->camera extrinsics, with errors.

    ``rvec``/``tvec`` map world points (metres) to the OpenCV camera frame (x right,
    y down, z forward): ``X_cam = R(rvec) X_world + tvec``.
    """

    K: np.ndarray
    dist: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    image_size: tuple[int, int]          # (width, height) in pixels
    rms_px: float = float("nan")         # calibrateCamera's RMS reprojection error
    extrinsic_rms_px: float = float("nan")   # solvePnP's RMS reprojection error on the floor points
    n_views: int = 0
    _R: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, float).reshape(3, 3))
        object.__setattr__(self, "dist", np.asarray(self.dist, float).ravel())
        object.__setattr__(self, "rvec", np.asarray(self.rvec, float).reshape(3))
        object.__setattr__(self, "tvec", np.asarray(self.tvec, float).reshape(3))
        object.__setattr__(self, "_R", cv2.Rodrigues(self.rvec)[0])

    @property
    def R(self) -> np.ndarray:
        """World -> camera rotation; ~diag(1, -1, -1) for the thesis's downward camera."""
        return self._R

    @property
    def camera_position(self) -> np.ndarray:
        """The optical centre in the world frame (metres)."""
        return -self._R.T @ self.tvec

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """World points (N x 3, metres) -> pixels (N x 2), distortion included."""
        pts = np.asarray(points_world, float).reshape(-1, 3)
        uv, _ = cv2.projectPoints(pts, self.rvec, self.tvec, self.K, self.dist)
        return uv.reshape(-1, 2)

    def image_to_plane(self, uv: np.ndarray, z: float) -> np.ndarray:
        """Pixels (N x 2) -> world points (N x 3) on the horizontal plane at height ``z`` (m).

        Undistorts, turns each pixel into its viewing ray and intersects the ray with the
        plane: what a point at a known height (the marker plate) must be.
        """
        pts = np.asarray(uv, float).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(pts, self.K, self.dist).reshape(-1, 2)
        rays_cam = np.column_stack([norm, np.ones(len(norm))])
        rays = rays_cam @ self._R                  # = (R^T d) for each row d
        c = self.camera_position
        s = (z - c[2]) / rays[:, 2]
        return c + s[:, None] * rays

    def pixels_per_metre(self, z: float) -> float:
        """Approximate image scale (px per metre) of the plane at height ``z`` near the image centre."""
        f = float(np.sqrt(self.K[0, 0] * self.K[1, 1]))
        return f / abs(self.camera_position[2] - z)

    # --- storage -----------------------------------------------------------------------
    def save(self, path: Path | str) -> Path:
        """Write the calibration as OpenCV FileStorage YAML (readable by any OpenCV program)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():       # FileStorage does not raise; its first write would (a cv2.error)
            raise UserError(f"calibration file {path}: cannot open it for writing")
        try:
            fs.write("image_width", int(self.image_size[0]))
            fs.write("image_height", int(self.image_size[1]))
            fs.write("camera_matrix", self.K)
            fs.write("distortion_coefficients", self.dist.reshape(1, -1))
            fs.write("rvec", self.rvec.reshape(3, 1))
            fs.write("tvec", self.tvec.reshape(3, 1))
            fs.write("rotation_matrix", self._R)
            fs.write("rms_reprojection_error_px", float(self.rms_px))
            fs.write("extrinsic_rms_reprojection_error_px", float(self.extrinsic_rms_px))
            fs.write("n_views", int(self.n_views))
            fs.write("world_frame", "rain_twin.core.units world: metres, x east, y north, z up; "
                                    "X_cam = R X_world + tvec (OpenCV camera frame)")
        finally:
            fs.release()
        return path

    @classmethod
    def load(cls, path: Path | str) -> "Calibration":
        """Read a calibration written by :meth:`save`; a missing, incomplete or out-of-range file is a
        UserError naming the key (every number finite; see :func:`check_fields` for the ranges)."""
        path = Path(path)
        if path.is_dir():
            raise UserError(f"calibration file {path}: is a folder, expected a FileStorage YAML file")
        if not path.is_file():
            raise UserError(f"calibration file {path} does not exist (run `rain-twin calibrate`)")
        size = path.stat().st_size
        if size > MAX_CALIBRATION_BYTES:
            raise UserError(f"calibration file {path}: {size} bytes, more than the {MAX_CALIBRATION_BYTES // 1024} kB "
                            f"a calibration may have")
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            def need(key: str, shapes: tuple[int, ...]) -> np.ndarray:
                node = fs.getNode(key)
                if node.empty():
                    raise UserError(f"calibration file {path}: key {key!r} is missing")
                try:
                    mat = node.mat() if node.isMap() else None
                except cv2.error:
                    mat = None
                if mat is None or mat.size not in shapes:
                    raise UserError(f"calibration file {path}: key {key!r}: expected an opencv-matrix of "
                                    f"{' or '.join(str(n) for n in shapes)} numbers")
                mat = np.asarray(mat, float)
                if not np.isfinite(mat).all():
                    raise UserError(f"calibration file {path}: key {key!r}: holds a value that is not a finite "
                                    f"number ({mat.ravel().tolist()})")
                return mat

            def real(key: str, default: float) -> float:
                node = fs.getNode(key)
                if node.empty():
                    return default
                if not (node.isReal() or node.isInt()):
                    raise UserError(f"calibration file {path}: key {key!r}: expected a number")
                return float(node.real())

            K = need("camera_matrix", (9,))
            dist = need("distortion_coefficients", DISTORTION_SIZES)
            rvec, tvec = need("rvec", (3,)), need("tvec", (3,))
            numbers = {k: real(k, d) for k, d in (("image_width", 0.0), ("image_height", 0.0), ("n_views", 0.0),
                                                  ("rms_reprojection_error_px", float("nan")),
                                                  ("extrinsic_rms_reprojection_error_px", float("nan")))}
        finally:
            fs.release()
        check_fields(path, K.reshape(3, 3), rvec, tvec, numbers)
        return cls(K=K, dist=dist, rvec=rvec, tvec=tvec,
                   image_size=(int(numbers["image_width"]), int(numbers["image_height"])),
                   rms_px=numbers["rms_reprojection_error_px"],
                   extrinsic_rms_px=numbers["extrinsic_rms_reprojection_error_px"],
                   n_views=int(numbers["n_views"]))


# A calibration file is some 1.5 kB (the twin's, with every key); 256 kB is far above any
# FileStorage YAML of these keys and keeps a wrong file (a video given as --calibration) unread.
MAX_CALIBRATION_BYTES = 256 * 1024
# the lengths OpenCV's distortion models take: k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]
# (cv::calibrateCamera's documentation)
DISTORTION_SIZES = (4, 5, 8, 12, 14)
# A calibrated image's width and height: each a whole number of pixels, their product at most the
# frames the visual server reads (vision.images.MAX_FRAME_PIXELS); 0 for both (keys absent): unknown.
MAX_CALIBRATION_PIXELS = MAX_FRAME_PIXELS


def check_fields(path: Path, K: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, numbers: dict[str, float]) -> None:
    """The ranges of a calibration file's fields (all already finite matrices): positive focal lengths and
    the last row of K (0, 0, 1), a camera above the floor, whole image sizes, non-negative errors."""
    where = f"calibration file {path}"
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise UserError(f"{where}: key 'camera_matrix': focal lengths fx = {K[0, 0]:g}, fy = {K[1, 1]:g} px, "
                        f"expected both > 0")
    if not np.allclose(K[2], (0.0, 0.0, 1.0)) or K[1, 0] != 0:
        raise UserError(f"{where}: key 'camera_matrix': expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got "
                        f"{K.tolist()}")
    height = float((-cv2.Rodrigues(rvec.reshape(3))[0].T @ tvec.reshape(3))[2])
    if not height > 0:
        raise UserError(f"{where}: keys 'rvec', 'tvec' put the camera at z = {height:g} m, expected above the "
                        f"floor (z > 0)")
    w, h = numbers["image_width"], numbers["image_height"]
    for key, v in (("image_width", w), ("image_height", h)):
        if not (math.isfinite(v) and v == int(v) and 0 <= v <= MAX_CALIBRATION_PIXELS):
            raise UserError(f"{where}: key {key!r} = {v:g}: expected a whole number of pixels")
    if (w == 0) != (h == 0) or w * h > MAX_CALIBRATION_PIXELS:
        raise UserError(f"{where}: image size {w:g}x{h:g} px: expected both >= 1, at most "
                        f"{MAX_CALIBRATION_PIXELS / 1e6:.1f} megapixels")
    n = numbers["n_views"]
    if not (math.isfinite(n) and n == int(n) and 0 <= n <= MAX_CALIBRATION_VIEWS):
        raise UserError(f"{where}: key 'n_views' = {n:g}: expected a whole number 0..{MAX_CALIBRATION_VIEWS}")
    for key in ("rms_reprojection_error_px", "extrinsic_rms_reprojection_error_px"):
        v = numbers[key]
        if not (math.isnan(v) or (math.isfinite(v) and v >= 0)):    # NaN: not measured (the dataclass default)
            raise UserError(f"{where}: key {key!r} = {v:g}: expected a number >= 0 (or .nan: not measured)")


# `rain-twin calibrate --poses` takes 12..200 views; a file may count a few more (the floor views)
MAX_CALIBRATION_VIEWS = 1000


def calibrate_intrinsics(views: Iterable[np.ndarray], image_size: tuple[int, int],
                         inner: tuple[int, int] = BOARD_INNER_CORNERS,
                         square_m: float = BOARD_SQUARE_M) -> tuple[np.ndarray, np.ndarray, float, int]:
    """K, distortion, RMS reprojection error (px) and the number of views used.

    ``views`` are images of the board at varied poses; those where the board is not
    found are skipped. At least 6 usable views are required.
    """
    obj = board_object_points(inner, square_m)
    obj_pts, img_pts = [], []
    for image in views:
        corners = find_board(image, inner)
        if corners is not None:
            obj_pts.append(obj)
            img_pts.append(corners)
    if len(img_pts) < 6:
        raise UserError(f"calibration: the checkerboard was found in only {len(img_pts)} views, 6 needed")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, image_size, None, None, flags=CALIB_FLAGS)
    return K, dist.ravel(), float(rms), len(img_pts)


def _grid_orderings(corners: np.ndarray, inner: tuple[int, int]) -> list[np.ndarray]:
    """The four readings of a detected corner grid: as found, rows reversed, columns reversed, both.

    findChessboardCorners does not say which board corner it started from, so a board
    whose corners have known world coordinates can be read in any of these orders.
    """
    cols, rows = inner
    g = corners.reshape(rows, cols, 2)
    return [g.reshape(-1, 2), g[::-1].reshape(-1, 2), g[:, ::-1].reshape(-1, 2), g[::-1, ::-1].reshape(-1, 2)]


def _pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray, dist: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, float] | None:
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    reproj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((reproj.reshape(-1, 2) - img) ** 2, axis=1))))
    return rvec.ravel(), tvec.ravel(), rms


def calibrate_extrinsics(floor_views: Sequence[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                         dist: np.ndarray, inner: tuple[int, int] = BOARD_INNER_CORNERS
                         ) -> tuple[np.ndarray, np.ndarray, float]:
    """World->camera rvec, tvec and RMS error (px) from boards lying at known world poses.

    ``floor_views`` pairs an image with the world coordinates ((rows * cols) x 3, metres)
    of the board's inner corners in :func:`board_object_points` order. All views are
    solved together in one ``cv2.solvePnP`` (they share the world frame). Since the
    detector may read a grid from any corner, every combination of the four readings of
    each view is tried and the one that reprojects best with the camera above the floor
    wins; with two or more boards at different places only the true reading is consistent.
    """
    if not floor_views:
        raise UserError("calibration: no views of the board on the floor")
    readings, worlds = [], []
    for image, corners_world in floor_views:
        corners = find_board(image, inner)
        if corners is None:
            raise UserError("calibration: the checkerboard lying on the floor was not found")
        readings.append(_grid_orderings(corners.astype(np.float64), inner))
        worlds.append(np.asarray(corners_world, np.float64).reshape(-1, 3))
    obj = np.concatenate(worlds)
    best: tuple[np.ndarray, np.ndarray, float] | None = None
    for combo in itertools.product(range(4), repeat=len(readings)):
        img = np.concatenate([readings[v][k] for v, k in enumerate(combo)])
        got = _pnp(obj, img, K, dist)
        if got is None:
            continue
        rvec, tvec, rms = got
        centre = -cv2.Rodrigues(rvec)[0].T @ tvec
        if centre[2] <= float(obj[:, 2].max()):
            continue
        if best is None or rms < best[2]:
            best = got
    if best is None:
        raise UserError("calibration: solvePnP found no camera pose above the floor board")
    return best
