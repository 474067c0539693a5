"""A run's geometry and per-sample series from its :class:`~rain_twin.analysis.reader.Log`.

The rectangles and distances of the clearance metrics (docs/design/engine.md, the run log), the
time a path enters the goal disc, its length, where the cameras see, and the per-datagram
localisation errors the plots draw. These are functions of samples; none of them is a summary.
summary.json's numbers have one implementation, the fold of :mod:`rain_twin.analysis.summary`,
which calls these on the poses it holds, and the outcome rules are in
:mod:`rain_twin.analysis.rules`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from array import array
from collections.abc import Mapping
from typing import Any

import numpy as np

from rain_twin.analysis.reader import Log, PoseTrack, arena_walls
from rain_twin.core import names, units
from rain_twin.core.protocol import MsgType
from rain_twin.scenario.schema import POLICY_KEYS, twin_choices


# --- geometry -------------------------------------------------------------------------------
def rect_corners(cx: Any, cy: Any, length: Any, width: Any, yaw: Any) -> np.ndarray:
    """Corners (..., 4, 2), counter-clockwise, of rectangles with ``length`` along ``yaw``."""
    cx, cy, length, width, yaw = np.broadcast_arrays(*(np.asarray(v, float) for v in (cx, cy, length, width, yaw)))
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2, width / 2
    out = np.empty(cx.shape + (4, 2))
    for k, (a, b) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        lx, ly = a * hl, b * hw
        out[..., k, 0] = cx + c * lx - s * ly
        out[..., k, 1] = cy + s * lx + c * ly
    return out


def _point_segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-30), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def convex_quad_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact distance between convex quadrilaterals (..., 4, 2); 0 where they overlap or touch.

    Overlap by the separating-axis test on the edge normals of both; otherwise the
    minimum is between a vertex of one and an edge of the other.
    """
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    separated = np.zeros(a.shape[:-2], dtype=bool)
    for poly in (a, b):
        for k in range(2):           # two edge directions suffice for a parallelogram
            e = poly[..., k + 1, :] - poly[..., k, :]
            n = np.stack([-e[..., 1], e[..., 0]], -1)[..., None, :]
            pa, pb = np.sum(a * n, -1), np.sum(b * n, -1)
            separated |= (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    d = np.full(a.shape[:-2], np.inf)
    for p, q in ((a, b), (b, a)):
        edges_a, edges_b = q, np.roll(q, -1, axis=-2)
        dist = _point_segment_dist(p[..., :, None, :], edges_a[..., None, :, :], edges_b[..., None, :, :])
        d = np.minimum(d, dist.min(axis=(-1, -2)))
    return np.where(separated, d, 0.0)


def rect_rect_distance(a: tuple[float, float, float, float, float],
                       b: tuple[float, float, float, float, float]) -> float:
    """Distance between two rectangles given as (cx, cy, length, width, yaw); 0 if they overlap."""
    return float(convex_quad_distance(rect_corners(*a), rect_corners(*b)))


def chassis_corners(x: Any, y: Any, theta: Any) -> np.ndarray:
    """The 14 x 13 cm chassis outline (names.CHASSIS_*) at poses, (..., 4, 2)."""
    return rect_corners(x, y, names.CHASSIS_LENGTH_M, names.CHASSIS_WIDTH_M, theta)


def time_to_goal(track: PoseTrack, goal: tuple[float, float], threshold: float) -> float | None:
    """First time (s) the path comes within ``threshold`` of the goal, solved on the linear segments."""
    if len(track) == 0:
        return None
    px, py = track.x - goal[0], track.y - goal[1]
    inside = px * px + py * py <= threshold * threshold
    if not inside.any():
        return None
    i = int(np.argmax(inside))
    if i == 0:
        return float(track.t[0])
    # |p0 + s (p1 - p0)| = r on the segment that enters the disc
    p0 = np.array([px[i - 1], py[i - 1]])
    dp = np.array([px[i] - px[i - 1], py[i] - py[i - 1]])
    a, b, c = dp @ dp, 2 * p0 @ dp, p0 @ p0 - threshold * threshold
    s = (-b - math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a) if a > 0 else 1.0
    s = min(max(s, 0.0), 1.0)
    return float(track.t[i - 1] + s * (track.t[i] - track.t[i - 1]))


def path_length(track: PoseTrack) -> float:
    """Length (m) of the polyline through the logged positions."""
    return float(np.sum(np.hypot(np.diff(track.x), np.diff(track.y)))) if len(track) > 1 else 0.0


POSE_BLOCK = 2048        # poses per block where a metric builds per-pose geometry arrays


def chassis_obstacle_distances(x: Any, y: Any, theta: Any, obstacles: list[dict]) -> np.ndarray:
    """Distance (m) of the chassis rectangle at each pose to each obstacle rectangle, (n_obstacles, N)."""
    chassis = chassis_corners(x, y, theta)                              # (N, 4, 2)
    return np.array([convex_quad_distance(chassis, rect_corners(ob["cx"], ob["cy"], ob["size_x"], ob["size_y"],
                                                               ob["yaw"])[None]) for ob in obstacles])


def obstacle_minima(x: Any, y: Any, theta: Any, obstacles: list[dict]) -> np.ndarray:
    """Per obstacle, the minimum over the poses of the chassis-rectangle to obstacle-rectangle
    distance (m), (n_obstacles,). In blocks of POSE_BLOCK poses: the pairwise corner arrays of a
    whole long run would be a transient of ~100 bytes per pose per obstacle
    (benchmarks/bench_memory.py)."""
    return np.min([chassis_obstacle_distances(x[i:i + POSE_BLOCK], y[i:i + POSE_BLOCK], theta[i:i + POSE_BLOCK],
                                              obstacles).min(axis=1)
                   for i in range(0, len(x), POSE_BLOCK)], axis=0)


def nearest_obstacle(minima: np.ndarray, obstacles: list[dict]) -> tuple[float, str]:
    """The least of :func:`obstacle_minima`'s distances, and the obstacle's name."""
    k = int(np.argmin(minima))
    return float(minima[k]), obstacles[k]["name"]


def obstacle_clearance(track: PoseTrack, obstacles: list[dict]) -> tuple[float | None, str | None]:
    """Minimum over the logged poses of the chassis-rectangle to obstacle-rectangle distance, and which."""
    if len(track) == 0 or not obstacles:
        return None, None
    return nearest_obstacle(obstacle_minima(track.x, track.y, track.theta, obstacles), obstacles)


def own_fix(row: Mapping[str, Any], robot_id: int) -> tuple[float, float, float, bool] | None:
    """A ``/rain<id>/localization`` record read as the robot's own fix: its world x, y (m) and
    heading (rad), and whether the datagram reached it; None for a datagram about another robot
    or one that is not a STATUS (a FINAL_STATUS is a goal). The datagram's SX/SY are turned back
    into the world with ``units.px_to_world`` and OR with ``units.heading_fw_deg_to_world``."""
    if int(row.get("id", robot_id)) != robot_id or int(row.get("mt", MsgType.STATUS)) != MsgType.STATUS:
        return None
    wx, wy = units.px_to_world(row["sx"], row["sy"])
    return wx, wy, units.heading_fw_deg_to_world(row["or"]), bool(row.get("received", True))


def localization_errors(log: Log, robot_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per STATUS datagram about this robot (:func:`own_fix`): t (s), position error (m), heading
    error (rad), received; truth is the logged pose interpolated at t."""
    s, track = log.localizations(robot_id), log.poses.get(robot_id)
    # one record at a time into typed arrays: a long run's records are never all dicts at once
    ts, wx, wy, th, rec = array("d"), array("d"), array("d"), array("d"), array("b")
    for t, r in zip(s.t, s.rows):
        fix = own_fix(r, robot_id)
        if fix is not None:
            ts.append(t)
            wx.append(fix[0])
            wy.append(fix[1])
            th.append(fix[2])
            rec.append(fix[3])
    if not ts or track is None or len(track) == 0:
        z = np.zeros(0)
        return z, z, z, np.zeros(0, dtype=bool)
    t = np.frombuffer(ts, dtype=float)
    x, y, tht = track.at(t)
    dth = np.angle(np.exp(1j * (np.frombuffer(th, dtype=float) - tht)))
    return (t, np.hypot(np.frombuffer(wx, dtype=float) - x, np.frombuffer(wy, dtype=float) - y), dth,
            np.frombuffer(rec, dtype=np.int8).astype(bool))


def policy_summary(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """What policy ran: the scenario's profile, its resolved [policy] keys and the twin choices
    among them (the keys whose values are not the thesis's); None for keys the log lacks."""
    policy = {"profile": scenario.get("profile"), "coac": scenario.get("coac"),
              **{k: scenario.get(k) for k in POLICY_KEYS}}
    policy["twin_choices"] = sorted(twin_choices({k: v for k, v in policy.items() if v is not None}))
    return policy


def arena_bounds(arena: str) -> tuple[float, float]:
    """Half-extents (m) of the floor a robot's centre can be on: inside the walls' inner
    faces, or, without walls, the floor plane (both read from the arena's MJCF)."""
    walls = arena_walls(arena)
    if walls:
        xs = [abs(cx) - sx / 2 for cx, cy, sx, sy in walls if sx < sy]      # east and west
        ys = [abs(cy) - sy / 2 for cx, cy, sx, sy in walls if sx >= sy]     # north and south
        return min(xs), min(ys)
    path = names.ARENAS.get(arena)
    if path is not None:
        for geom in ET.parse(path).getroot().iter("geom"):
            if geom.get("name") == names.FLOOR_GEOM:
                size = [float(v) for v in geom.get("size").split()]
                return size[0], size[1]
    return math.inf, math.inf


def camera_view_bounds() -> tuple[float, float]:
    """Half-extents (m) of the camera's floor view (units.FLOOR_W_CM x FLOOR_H_CM)."""
    return units.FLOOR_W_CM / 200.0, units.FLOOR_H_CM / 200.0


class CameraViews:
    """Where the run's cameras can see a robot: the arena's overhead camera, or the union of a
    scenario's [[cameras]] footprints (each straight down, turned by its yaw), each taken at the
    marker's top (names.MARKER_TOP_Z_M), as truth mode's ``unseen`` test takes it (engine.py): a
    robot whose centre is inside the floor's footprint but outside the marker's, 2-3 cm in from
    the edge, gets no fix."""

    def __init__(self, scenario: Mapping[str, Any]) -> None:
        from rain_twin.core import geometry
        self.cams = []
        z = names.MARKER_TOP_Z_M
        for c in scenario.get("cameras") or ():
            w, h = (c.get("resolution") or (units.RESOLUTION_X, units.RESOLUTION_Y))[:2]
            half = geometry.camera_half_extent(float(c.get("height_m", units.CAMERA_HEIGHT_M)),
                                               float(c.get("fovy_deg", units.CAMERA_FOVY_DEG)), int(w), int(h), z)
            pos = c.get("position") or (0.0, 0.0)
            a = math.radians(float(c.get("yaw_deg", 0.0)))
            self.cams.append((float(pos[0]), float(pos[1]), math.cos(a), math.sin(a), half))
        self.vx, self.vy = geometry.camera_half_extent(units.CAMERA_HEIGHT_M, units.CAMERA_FOVY_DEG,
                                                       units.RESOLUTION_X, units.RESOLUTION_Y, z)

    def outside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where no camera sees the floor point."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        if not self.cams:
            return (np.abs(x) > self.vx) | (np.abs(y) > self.vy)
        out = np.ones(x.shape, bool)
        for cx, cy, ca, sa, (hu, hv) in self.cams:
            dx, dy = x - cx, y - cy
            out &= ~((np.abs(ca * dx + sa * dy) <= hu) & (np.abs(-sa * dx + ca * dy) <= hv))
        return out
