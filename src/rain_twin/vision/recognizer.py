"""Marker recognition on overhead frames: robot id and world pose of every visible marker.

The thesis's visual server recognised each robot's marker with SIFT features (ERSP
ViPR, §5.4), matching the features of camera frames against marker images stored at
several orientations in its database (§5.3). :class:`SiftRecognizer` does that with
OpenCV: SIFT features of every database view (computed once), Lowe's ratio test, then
the calibrated pinhole: the matched image points are back-projected onto the marker
plane (``names.MARKER_TOP_Z_M`` above the floor), RANSAC keeps the matches that one
metric similarity explains (its scale must be 1), and a rigid 2-D least-squares fit of
the inliers gives x, y and heading. (A full image homography was tried first: with the
features of a 41 px marker bunched on its shapes, its 8 degrees of freedom extrapolate
badly to the marker's corners; the plane is parallel to the image, so 3 suffice.)
:class:`ArucoRecognizer` is a fiducial baseline on the same interface.

Both see only images and the calibration file (docs/design/layout.md); they return world-frame
poses (metres, radians CCW from +x). The datagram is made elsewhere (the server).

Speed: a full-frame search finds every robot; with ``predicted`` poses each robot is
searched in a small region of interest around its prediction, which is several times
faster, and a robot not found there falls back to the full frame.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import cv2
import numpy as np

from rain_twin.core import names
from rain_twin.vision import markers as mk
from rain_twin.vision.calibration import Calibration

Pose = tuple[float, float, float]          # (x_m, y_m, theta_rad) in the world frame

# --- SIFT matching parameters (chosen; docs/design/vision.md has the measurements) -------
SIFT_CONTRAST_THRESHOLD = 0.04   # OpenCV's default; 0.02-0.03 found no more markers, only slowed it
RATIO = 0.8                      # Lowe's ratio test
RANSAC_PX = 2.0                  # RANSAC inlier threshold, in pixels at the marker plane
MIN_INLIERS = 8                  # fewer inliers than this is no recognition
# A marker view with fewer SIFT features than this is refused by `rain-twin robots add`: a fix
# needs MIN_INLIERS RANSAC inliers among the features that also pass the ratio test, and the
# camera's blur and noise lose some; twice MIN_INLIERS leaves that room. (Chosen; the
# generated marker views hold 27-45 features each, a blank image none.)
MIN_MARKER_FEATURES = 2 * MIN_INLIERS
ROI_MARGIN_PX = 28               # ROI = marker's half-diagonal + this margin on every side
# The marker-to-plane similarity is metric, so its scale must be 1: +-10 % covers the
# calibration and feature noise; another robot's chance matches are far outside it.
SCALE_TOLERANCE = 0.10
ARUCO_SIDE_TOLERANCE = 0.15      # the 4 ArUco corners must make a 9 cm square +- 15 %
# Two fixes closer than this (m) are the same marker: the one with more inliers wins.
SAME_PLACE_M = 0.08


@dataclass(frozen=True)
class Fix:
    """One recognised robot: world pose of its marker centre, and how well it was matched."""

    robot_id: int
    x_m: float
    y_m: float
    theta_rad: float
    inliers: int              # RANSAC inliers (ArUco: its 4 corners)
    matches: int              # correspondences that passed the ratio test
    u_px: float               # marker centre in the image
    v_px: float
    residual_m: float = 0.0   # RMS residual of the rigid fit on the marker plane
    source: str = "full"      # "full" (full-frame search) or "roi" (tracked in a region of interest)
    camera: str = ""          # which camera's frame (vision/multicam.py); "" with one camera

    @property
    def pose(self) -> Pose:
        return (self.x_m, self.y_m, self.theta_rad)


def wrap_angle(a: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def _gray(image: np.ndarray) -> np.ndarray:
    """HxW grayscale from an HxWx3 RGB frame (what the renderer gives) or a grayscale one."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an HxW or HxWx3 image, got shape {image.shape}")


# OpenCV's SIFT doubles the image first (bilinear, pixel centres aligned) and halves the
# keypoint positions it finds there, which puts every keypoint this far right of and
# below where it is. Marker views and frames differ in scale, so the offsets do not
# cancel: uncorrected, they bias every fix by ~0.8 mm (measured, docs/design/vision.md).
SIFT_KEYPOINT_OFFSET_PX = 0.25


def _keypoint_xy(kps: Sequence[cv2.KeyPoint]) -> np.ndarray:
    """Keypoint positions (N x 2, pixel centres at integers), SIFT's half-octave offset removed."""
    return np.array([k.pt for k in kps], float).reshape(-1, 2) - SIFT_KEYPOINT_OFFSET_PX


def rigid_fit_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, float, float, float]:
    """Least-squares rotation + translation taking ``src`` (N x 2) onto ``dst``: (tx, ty, theta, rms)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    h = a.T @ b
    theta = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    t = md - rot @ ms
    rms = float(np.sqrt(np.mean(np.sum((src @ rot.T + t - dst) ** 2, axis=1))))
    return float(t[0]), float(t[1]), theta, rms


class Recognizer(abc.ABC):
    """Finds robots' markers in a frame and returns their world poses."""

    calibration: Calibration

    @abc.abstractmethod
    def detect(self, image: np.ndarray, predicted: Mapping[int, Pose] | None = None) -> list[Fix]:
        """Fixes for the robots seen in ``image`` (HxWx3 RGB or HxW grey), at most one per id.

        ``predicted`` maps robot ids to their expected poses (e.g. the last fixes): those
        robots are searched near their predictions first (fast), and in the whole frame
        if not found there. Robots not in ``predicted`` are not searched; with
        ``predicted=None`` every known robot is searched in the whole frame.
        """

    @property
    @abc.abstractmethod
    def robot_ids(self) -> tuple[int, ...]:
        """The ids this recogniser knows."""

    # geometry shared by both recognisers --------------------------------------------
    def _plane(self) -> float:
        return names.MARKER_TOP_Z_M

    def _marker_px(self) -> float:
        return names.MARKER_SIZE_M * self.calibration.pixels_per_metre(self._plane())

    def _fix_from_plane(self, robot_id: int, marker_xy: np.ndarray, plane_xy: np.ndarray, inliers: int,
                        matches: int, source: str) -> Fix:
        """Rigid least-squares fit of marker-frame points onto their back-projections: the fix."""
        x, y, th, rms = rigid_fit_2d(marker_xy, plane_xy)
        u, v = self.calibration.project(np.array([[x, y, self._plane()]]))[0]
        return Fix(robot_id, x, y, wrap_angle(th), inliers, matches, float(u), float(v), rms, source)

    def _roi(self, pose: Pose, shape: tuple[int, ...], margin_px: float) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) of the region of interest around a predicted pose, or None if off-frame."""
        uv = self.calibration.project(np.array([[pose[0], pose[1], self._plane()]]))[0]
        half = int(math.ceil(self._marker_px() / math.sqrt(2.0) + margin_px))
        hgt, wid = shape[:2]
        x0, y0 = int(round(uv[0])) - half, int(round(uv[1])) - half
        x1, y1 = x0 + 2 * half, y0 + 2 * half
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(wid, x1), min(hgt, y1)
        if x1 - x0 < half or y1 - y0 < half:
            return None
        return x0, y0, x1, y1


def _resolve(fixes: list[Fix]) -> list[Fix]:
    """At most one fix per id and one id per place: more inliers win."""
    best: dict[int, Fix] = {}
    for f in fixes:
        if f.robot_id not in best or f.inliers > best[f.robot_id].inliers:
            best[f.robot_id] = f
    kept: list[Fix] = []
    for f in sorted(best.values(), key=lambda f: -f.inliers):
        if all(math.hypot(f.x_m - k.x_m, f.y_m - k.y_m) > SAME_PLACE_M for k in kept):
            kept.append(f)
    return sorted(kept, key=lambda f: f.robot_id)


@dataclass
class _MarkerModel:
    """The SIFT features of one robot's database views, pooled, with marker-frame positions."""

    robot_id: int
    descriptors: np.ndarray   # N x 128 float32
    marker_xy: np.ndarray     # N x 2, metres, marker frame (x forward, y left)


def sift_feature_count(image: np.ndarray, contrast_threshold: float = SIFT_CONTRAST_THRESHOLD) -> int:
    """SIFT keypoints in a marker image (grayscale, BGR or BGRA), found as the recogniser finds them."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return len(cv2.SIFT_create(contrastThreshold=contrast_threshold).detect(gray, None))


class SiftRecognizer(Recognizer):
    """SIFT + ratio test + calibrated back-projection + RANSAC rigid fit (the thesis's method).

    ``markers_by_id`` is what ``RobotDB.markers(id)`` returns for each robot: a list of
    ``(orientation_deg, image)`` database views made by :func:`markers.marker_views`
    (the view convention fixes each feature's position on the marker). The features of
    all views of a robot are pooled into one model, so one RANSAC per robot finds it
    whatever its heading.
    """

    def __init__(self, markers_by_id: Mapping[int, Sequence[tuple[float, np.ndarray]]],
                 calibration: Calibration, *, ratio: float = RATIO, ransac_px: float = RANSAC_PX,
                 min_inliers: int = MIN_INLIERS, roi_margin_px: float = ROI_MARGIN_PX,
                 contrast_threshold: float = SIFT_CONTRAST_THRESHOLD) -> None:
        if not markers_by_id:
            raise ValueError("SiftRecognizer needs the marker views of at least one robot")
        self.calibration = calibration
        self.ratio = ratio
        self.ransac_px = ransac_px
        self.min_inliers = min_inliers
        self.roi_margin_px = roi_margin_px
        self.sift = cv2.SIFT_create(contrastThreshold=contrast_threshold)
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.models: dict[int, _MarkerModel] = {}
        for rid, views in markers_by_id.items():
            descs, xys = [], []
            for angle, view in views:
                view = np.asarray(view)       # the DB gives grayscale or BGR (OpenCV's order)
                gray = view if view.ndim == 2 else cv2.cvtColor(view, cv2.COLOR_BGR2GRAY)
                kps, desc = self.sift.detectAndCompute(gray, None)
                if desc is None:
                    continue
                uv = _keypoint_xy(kps)
                descs.append(desc)
                xys.append(mk.view_pixels_to_marker(gray, angle, uv))
            if not descs:
                raise ValueError(f"robot {rid}: no SIFT features in its marker views")
            self.models[int(rid)] = _MarkerModel(int(rid), np.concatenate(descs).astype(np.float32),
                                                 np.concatenate(xys))

    @property
    def robot_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self.models))

    def features(self, gray: np.ndarray, roi: tuple[int, int, int, int] | None = None
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """SIFT keypoint positions (N x 2, full-frame pixels) and descriptors of a frame or ROI."""
        if roi is not None:
            x0, y0, x1, y1 = roi
            kps, desc = self.sift.detectAndCompute(np.ascontiguousarray(gray[y0:y1, x0:x1]), None)
            uv = _keypoint_xy(kps) + (x0, y0)
        else:
            kps, desc = self.sift.detectAndCompute(gray, None)
            uv = _keypoint_xy(kps)
        return uv, desc

    def _match(self, model: _MarkerModel, uv: np.ndarray, desc: np.ndarray | None,
               source: str) -> Fix | None:
        """One robot's marker among a frame's features, or None.

        Ratio-test matches (marker feature -> frame feature, one per frame feature) are
        back-projected onto the marker plane; RANSAC fits a similarity from the marker
        frame to the plane. Being metric, its scale must be 1 (within ``SCALE_TOLERANCE``)
        -- chance matches of another robot's marker never pass that -- and the inliers'
        rigid fit is the pose.
        """
        if desc is None or len(desc) < 2:
            return None
        pairs = self.matcher.knnMatch(model.descriptors, desc, k=2)
        best: dict[int, tuple[float, int]] = {}   # frame keypoint -> (distance, model feature)
        for p in pairs:
            if len(p) == 2 and p[0].distance < self.ratio * p[1].distance:
                m = p[0]
                if m.trainIdx not in best or m.distance < best[m.trainIdx][0]:
                    best[m.trainIdx] = (m.distance, m.queryIdx)
        if len(best) < self.min_inliers:
            return None
        frame_idx = np.fromiter(best.keys(), int, len(best))
        model_idx = np.array([best[i][1] for i in frame_idx])
        src = np.ascontiguousarray(model.marker_xy[model_idx])
        plane = np.ascontiguousarray(self.calibration.image_to_plane(uv[frame_idx], self._plane())[:, :2])
        # the threshold is RANSAC_PX seen at the marker plane, in metres
        thresh_m = self.ransac_px / self.calibration.pixels_per_metre(self._plane())
        sim, mask = cv2.estimateAffinePartial2D(src, plane, method=cv2.RANSAC,
                                                ransacReprojThreshold=thresh_m, maxIters=2000,
                                                confidence=0.999, refineIters=10)
        if sim is None:
            return None
        inl = mask.ravel().astype(bool)
        scale = math.hypot(sim[0, 0], sim[1, 0])
        if inl.sum() < self.min_inliers or abs(scale - 1.0) > SCALE_TOLERANCE:
            return None
        return self._fix_from_plane(model.robot_id, src[inl], plane[inl], int(inl.sum()), len(best), source)

    def detect(self, image: np.ndarray, predicted: Mapping[int, Pose] | None = None) -> list[Fix]:
        gray = _gray(np.asarray(image))
        fixes: list[Fix] = []
        if predicted is None:
            todo = list(self.models)
        else:
            todo = []
            for rid, pose in predicted.items():
                if rid not in self.models:
                    continue
                roi = self._roi(pose, gray.shape, self.roi_margin_px)
                fix = None
                if roi is not None:
                    uv, desc = self.features(gray, roi)
                    fix = self._match(self.models[rid], uv, desc, "roi")
                if fix is None:
                    todo.append(rid)
                else:
                    fixes.append(fix)
        if todo:
            uv, desc = self.features(gray)
            for rid in todo:
                fix = self._match(self.models[rid], uv, desc, "full")
                if fix is not None:
                    fixes.append(fix)
        return _resolve(fixes)


class ArucoRecognizer(Recognizer):
    """Baseline: ArUco fiducials (DICT_4X4_50, marker id = robot id) on the same interface.

    The four detected corners are back-projected onto the marker plane, must make a
    9 cm square, and their rigid fit is the pose, as for SIFT. ``predicted`` only restricts
    the search to regions of interest (with full-frame fallback), as for SIFT.
    """

    def __init__(self, calibration: Calibration, robot_ids: Sequence[int] = tuple(range(1, mk.MAX_MARKER_ID + 1)),
                 *, roi_margin_px: float = ROI_MARGIN_PX) -> None:
        self.calibration = calibration
        self._ids = tuple(sorted(int(i) for i in robot_ids))
        self.roi_margin_px = roi_margin_px
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(mk.ARUCO_DICT), params)
        self._corners_marker = mk.aruco_corners_marker()

    @property
    def robot_ids(self) -> tuple[int, ...]:
        return self._ids

    def _detect_in(self, gray: np.ndarray, offset: tuple[int, int], wanted: set[int], source: str) -> list[Fix]:
        corners, ids, _ = self.detector.detectMarkers(gray)
        fixes: list[Fix] = []
        if ids is None:
            return fixes
        for c, i in zip(corners, ids.ravel()):
            rid = int(i)
            if rid not in wanted:
                continue
            img = c.reshape(4, 2).astype(float) + offset
            plane = self.calibration.image_to_plane(img, self._plane())[:, :2]
            sides = np.linalg.norm(np.roll(plane, -1, axis=0) - plane, axis=1)
            if np.any(np.abs(sides / mk.ARUCO_SIDE_M - 1.0) > ARUCO_SIDE_TOLERANCE):
                continue
            fixes.append(self._fix_from_plane(rid, self._corners_marker, plane, 4, 4, source))
        return fixes

    def detect(self, image: np.ndarray, predicted: Mapping[int, Pose] | None = None) -> list[Fix]:
        gray = _gray(np.asarray(image))
        wanted = set(self._ids)
        fixes: list[Fix] = []
        if predicted is None:
            return _resolve(self._detect_in(gray, (0, 0), wanted, "full"))
        lost: set[int] = set()
        for rid, pose in predicted.items():
            if rid not in wanted:
                continue
            roi = self._roi(pose, gray.shape, self.roi_margin_px)
            got: list[Fix] = []
            if roi is not None:
                x0, y0, x1, y1 = roi
                got = self._detect_in(np.ascontiguousarray(gray[y0:y1, x0:x1]), (x0, y0), {rid}, "roi")
            if got:
                fixes.extend(got)
            else:
                lost.add(rid)
        if lost:
            fixes.extend(self._detect_in(gray, (0, 0), lost, "full"))
        return _resolve(fixes)


class Tracker:
    """Acquire every robot in the full frame, then track each one in its region of interest.

    ``update(frame)`` searches the full frame on the first call, every
    ``acquire_every``-th call and whenever nothing is tracked; otherwise it passes the
    last fixes as predictions (a robot lost in its ROI falls back to the full frame
    inside :meth:`Recognizer.detect`). A robot not found at all is dropped until the next
    acquisition finds it.
    """

    def __init__(self, recognizer: Recognizer, acquire_every: int = 10) -> None:
        if acquire_every < 1:
            raise ValueError(f"acquire_every={acquire_every}: must be >= 1")
        self.recognizer = recognizer
        self.acquire_every = acquire_every
        self.tracked: dict[int, Pose] = {}
        self._frames = 0

    def update(self, image: np.ndarray) -> list[Fix]:
        acquire = not self.tracked or self._frames % self.acquire_every == 0
        self._frames += 1
        fixes = self.recognizer.detect(image, None if acquire else dict(self.tracked))
        found = {f.robot_id: f.pose for f in fixes}
        if acquire:
            self.tracked = found
        else:
            self.tracked = {rid: found[rid] for rid in self.tracked if rid in found}
        return fixes
