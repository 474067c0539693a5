"""A run's metrics from its :class:`~rain_twin.analysis.reader.Log`: geometry, outcome words, summary.json.

The rules, written over whole arrays; :func:`summarize_arrays` is summary.json computed
from a Log in memory. summary.json itself comes from :mod:`rain_twin.analysis.summary`,
which folds the same rules over the log's records in bounded memory (the runner folds
the closed MCAP, a replay its Log) and is tested against :func:`summarize_arrays` bit
for bit. Each robot gets one outcome word (:data:`OUTCOMES`); the geometry of the
clearance metric and the outcome rules are in docs/design/engine.md, the run log.
"""

from __future__ import annotations

import math
from array import array
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rain_twin.core import names, units
from rain_twin.analysis.beams import static_rects, visible_pushes
from rain_twin.analysis.intervals import contact_intervals, state_at, true_runs  # noqa: F401  (re-exported)
from rain_twin.analysis.runaway import runaway_of
from rain_twin.analysis.reader import (
    arena_walls,
    CONTACT_PERIOD_S,
    CONTACT_REPEAT_S,
    Log,
    PoseTrack,
    Series,
    _f,
    scenario_goals,
    scenario_obstacles,
)
from rain_twin.core.protocol import MsgType
from rain_twin.engine.task import STOPPED_SPEED_M_S, STOPPED_WINDOW_S, STOPPED_YAW_RATE_RAD_S
from rain_twin.runlog.writer import FAULTS_TOPIC, RESERVED_RADIUS_M, reserved_disc_world, state_name
from rain_twin.scenario.schema import POLICY_KEYS, twin_choices

CONTACT_EPISODE_GAP_S = 0.25     # contact records further apart than this are two episodes

# --- outcomes: one word per robot (docs/design/engine.md, "Outcomes") ---------------
# "Stopped": engine.task's STOPPED_* (the engine ends a run on the same rule).
# "Pinned": in contact (any geom but the floor and its own) for more than PINNED_MIN_S
# of the run's last PINNED_WINDOW_S. Not "without a break": a robot driving into a wall
# rocks on its caster and its contact chatters (gap_passage, the C as printed, seed 1:
# 10 contacts of 40-180 ms in its last second, 80 % of the time in contact).
PINNED_WINDOW_S = 2.0
PINNED_MIN_S = 1.0
# "Not progressing": over the last PROGRESS_WINDOW_S of the run the distance to the goal
# fell by less than PROGRESS_MIN_M. Deadlock: the GRP was in charge for at least
# GRP_SHARE_MIN of that window. Local minimum: the APF was in charge for at least
# APF_SHARE_MIN of it, the robot moved at least MOVING_MIN_M along its path (it
# oscillates, it is not parked), and it touched nothing.
PROGRESS_WINDOW_S = 10.0
PROGRESS_MIN_M = 0.05
GRP_SHARE_MIN = 0.8
APF_SHARE_MIN = 0.8
MOVING_MIN_M = 0.10
# "Touching at the end" (halted_touching against halted_clear): the chassis rectangle at the
# last pose is within TOUCH_CLEARANCE_M of a static geom (an obstacle or a wall,
# beams.static_rects), or a contact span ends within CONTACT_EPISODE_GAP_S of the run's end
# (still on: a shorter release does not end an episode). The clearance is needed because a
# chassis at rest against a block has no contact record: MuJoCo reports a contact only while
# the geoms interpenetrate, and once the wheels stop the solver leaves the chassis a hair off
# the block (truth mode, both profiles, 2026-12-24: 16 halted robots ended 0.0-3.4 mm from a
# block or wall they had hit, 13 of them with no contact in their last 2 s; the closest halt
# that never touched anything stood 10 mm off its block, the next 20 mm).
TOUCH_CLEARANCE_M = 0.005
# "Stuck" (pinned against grinding): the centre's path over the poses of the last
# PINNED_WINDOW_S is under PINNED_MAX_PATH_M. A robot pushing a block rocks on its caster and
# pivots a little (0-2.7 cm in 2 s, 37 pinned robots); one circling a block in HOLD with its
# side on it moves its centre 9 cm in 2 s, one pivoting in HOLD about 12 cm, one at cruise 60 cm.
PINNED_MAX_PATH_M = 0.05
# "Grinding": not stuck, and over the window (the last PROGRESS_WINDOW_S) in contact in at
# least GRIND_MIN_EPISODES episodes (spans closer than CONTACT_EPISODE_GAP_S are one) or for
# at least GRIND_MIN_CONTACT_S: it keeps touching while it moves. One bump is neither: a robot
# that drives into something and turns off it touches it once, for tens of ms (angled_gap,
# thesis profile: 20 ms on wall_east); 0.5 s is twice the contact log's 0.25 s re-log period.
# Measured grinders: 3-5 episodes, or one episode of 2.0-4.2 s of chattering contact.
GRIND_MIN_EPISODES = 3
GRIND_MIN_CONTACT_S = 0.5
# The words, in order of precedence: the first that applies is the robot's outcome.
OUTCOMES = ("arrived", "lost", "halted_touching", "halted_clear", "pinned", "grinding", "deadlock",
            "local_minimum", "timeout")
GRP_STATES = ("HOLD", "ROLL", "ROLL2")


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


def obstacle_clearance(track: PoseTrack, obstacles: list[dict]) -> tuple[float | None, str | None]:
    """Minimum over the logged poses of the chassis-rectangle to obstacle-rectangle distance, and which."""
    if len(track) == 0 or not obstacles:
        return None, None
    # in blocks of poses: the pairwise corner arrays of a whole long run would be a transient
    # of ~100 bytes per pose per obstacle (benchmarks/bench_memory.py)
    per_obstacle = np.min([chassis_obstacle_distances(track.x[i:i + POSE_BLOCK], track.y[i:i + POSE_BLOCK],
                                                      track.theta[i:i + POSE_BLOCK], obstacles).min(axis=1)
                           for i in range(0, len(track), POSE_BLOCK)], axis=0)
    k = int(np.argmin(per_obstacle))
    return float(per_obstacle[k]), obstacles[k]["name"]


def contact_episodes(contacts: Series, robot_id: int, gap_s: float = CONTACT_EPISODE_GAP_S) -> dict[str, int]:
    """Contact episodes per geom touched, the floor and the robot's own geoms excluded.

    A record with force > 0 opens an episode unless the previous record for the same geom
    is less than ``gap_s`` old and was not a release (force 0).
    """
    own = names.robot_prefix(robot_id) + "/"
    last: dict[str, tuple[float, bool]] = {}
    episodes: dict[str, int] = {}
    for t, row in zip(contacts.t, contacts.rows):
        other = str(row.get("other", ""))
        if other == names.FLOOR_GEOM or other.endswith("/" + names.FLOOR_GEOM) or other.startswith(own):
            continue
        touching = float(row.get("force_n", 1.0) or 0.0) > 0.0
        prev = last.get(other)
        if touching and (prev is None or not prev[1] or t - prev[0] > gap_s):
            episodes[other] = episodes.get(other, 0) + 1
        last[other] = (float(t), touching)
    return episodes


def state_share(states: Series, t_end: float) -> dict[str, float]:
    """Fraction of time in each COAC state, the log read as a step function until ``t_end``."""
    if len(states) == 0:
        return {}
    t = np.append(states.t, max(t_end, states.t[-1]))
    dur = np.diff(t)
    total = float(dur.sum())
    share: dict[str, float] = {}
    for row, d in zip(states.rows, dur):
        name = state_name(row.get("state"))
        share[name] = share.get(name, 0.0) + float(d)
    if total <= 0:
        return {state_name(states.rows[-1].get("state")): 1.0}
    return {k: v / total for k, v in sorted(share.items())}


def localization_errors(log: Log, robot_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per STATUS datagram about this robot: t (s), position error (m), heading error (rad), received.

    The datagram's SX/SY are turned back into the world with ``units.px_to_world`` and OR
    with ``units.heading_fw_deg_to_world``; truth is the logged pose interpolated at t.
    """
    s, track = log.localizations(robot_id), log.poses.get(robot_id)
    # one record at a time into typed arrays: a long run's records are never all dicts at once
    ts, wx, wy, th, rec = array("d"), array("d"), array("d"), array("d"), array("b")
    for t, r in zip(s.t, s.rows):
        if int(r.get("id", robot_id)) == robot_id and int(r.get("mt", MsgType.STATUS)) == MsgType.STATUS:
            ts.append(t)
            px, py = units.px_to_world(r["sx"], r["sy"])
            wx.append(px)
            wy.append(py)
            th.append(units.heading_fw_deg_to_world(r["or"]))
            rec.append(bool(r.get("received", True)))
    if not ts or track is None or len(track) == 0:
        z = np.zeros(0)
        return z, z, z, np.zeros(0, dtype=bool)
    t = np.frombuffer(ts, dtype=float)
    x, y, tht = track.at(t)
    dth = np.angle(np.exp(1j * (np.frombuffer(th, dtype=float) - tht)))
    return (t, np.hypot(np.frombuffer(wx, dtype=float) - x, np.frombuffer(wy, dtype=float) - y), dth,
            np.frombuffer(rec, dtype=np.int8).astype(bool))


def reserved_disc_min_distance(log: Log) -> tuple[float | None, tuple[int, int] | None, float | None]:
    """Minimum over time of the centre-to-centre distance of two robots' reserved discs.

    Poses are interpolated onto the union of all pose times within the span every robot
    covers. Returns (distance m, (id_a, id_b), time s); Nones for fewer than two robots.
    """
    ids = [rid for rid in sorted(log.poses) if len(log.poses[rid])]
    if len(ids) < 2:
        return None, None, None
    lo = max(log.poses[r].t[0] for r in ids)
    hi = min(log.poses[r].t[-1] for r in ids)
    if hi < lo:
        return None, None, None
    t = np.unique(np.concatenate([log.poses[r].t for r in ids]))
    t = t[(t >= lo) & (t <= hi)]
    centres = {}
    for r in ids:
        x, y, th = log.poses[r].at(t)
        centres[r] = np.array(reserved_disc_world(x, y, th))      # (2, N)
    best, pair, when = math.inf, None, None
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            d = np.hypot(*(centres[a] - centres[b]))
            k = int(np.argmin(d))
            if d[k] < best:
                best, pair, when = float(d[k]), (a, b), float(t[k])
    return best, pair, when


def policy_summary(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """What policy ran: the scenario's profile, its resolved [policy] keys and the twin choices
    among them (the keys whose values are not the thesis's); None for keys the log lacks."""
    policy = {"profile": scenario.get("profile"), "coac": scenario.get("coac"),
              **{k: scenario.get(k) for k in POLICY_KEYS}}
    policy["twin_choices"] = sorted(twin_choices({k: v for k, v in policy.items() if v is not None}))
    return policy


def _fault_counts(log: Log) -> dict[str, int]:
    """Injected faults by kind, from /faults (a dropout counts once per lost localisation)."""
    counts: dict[str, int] = {}
    for rec in log.topics.get(FAULTS_TOPIC, Series()).rows:
        kind = str(rec.get("kind", "?")) if isinstance(rec, dict) else "?"
        counts[kind] = counts.get(kind, 0) + 1
    return dict(sorted(counts.items()))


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
    marker's top (names.MARKER_TOP_Z_M), as truth mode's ``unseen`` test takes it (engine/twin.py): a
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


def stopped_at_end(track: PoseTrack, window: float = STOPPED_WINDOW_S) -> bool:
    """True if every pose-to-pose step in the last ``window`` s of the track is below
    STOPPED_SPEED_M_S and STOPPED_YAW_RATE_RAD_S (see :func:`step_rates`)."""
    if len(track) < 2:
        return False
    speed, yaw_rate = step_rates(track)
    sel = track.t[:-1] >= track.t[-1] - window - 1e-9     # steps that start inside the window
    return bool(np.all(speed[sel] < STOPPED_SPEED_M_S) and np.all(yaw_rate[sel] < STOPPED_YAW_RATE_RAD_S))


def step_rates(track: PoseTrack) -> tuple[np.ndarray, np.ndarray]:
    """Centre speed (m/s) and turn rate (rad/s) on each step between consecutive poses."""
    dt = np.maximum(np.diff(track.t), 1e-12)
    return np.hypot(np.diff(track.x), np.diff(track.y)) / dt, np.abs(np.diff(track.theta)) / dt


def _guards_touching(log: Log, robot_id: int, t: np.ndarray) -> np.ndarray:
    """Per time: did the GRP's last STATUS before it have a touching neighbour (touchers >= 1)?"""
    g = log.robot_series(robot_id, "grp/guards")
    if len(g) == 0:
        return np.zeros(len(t), dtype=bool)
    idx = np.searchsorted(g.t, t, side="right") - 1
    touchers = g.column("touchers", 0.0)
    return np.array([i >= 0 and touchers[i] >= 1 for i in idx], dtype=bool)


def control_shares(log: Log, robot_id: int, t0: float, t1: float) -> tuple[float, float]:
    """Shares of [t0, t1] in which the GRP and the APF decided the robot's COAC state.

    The GRP decides when its last STATUS had a touching neighbour and the COAC state is
    its HOLD, ROLL or ROLL2 (coac.decide); the APF when the state is the APF's STRAIGHT,
    HOLD or ROLL2 and the GRP does not decide. The states are a step function.
    """
    st = log.states(robot_id)
    if len(st) == 0 or t1 <= t0:
        return 0.0, 0.0
    touching = _guards_touching(log, robot_id, st.t)
    states = [(state_name(r.get("state")), state_name(r.get("grp_state")), state_name(r.get("apf_state")))
              for r in st.rows]
    return shares_of_control(st.t, states, touching, t0, t1)


def shares_of_control(t: np.ndarray, states: Sequence[tuple[str, str, str]], touching: Sequence[bool],
                      t0: float, t1: float) -> tuple[float, float]:
    """:func:`control_shares` on COAC records given as times, (state, grp_state, apf_state) names
    and touching flags: the last records of a run will do, from the one in force at ``t0``."""
    ends = np.append(t[1:], max(t1, t[-1]))
    grp = apf = 0.0
    for k, (state, grp_state, apf_state) in enumerate(states):
        a, b = max(float(t[k]), t0), min(float(ends[k]), t1)
        if b <= a:
            continue
        if touching[k] and state in GRP_STATES and state == grp_state:
            grp += b - a
        elif state in ("STRAIGHT", "HOLD", "ROLL2") and state == apf_state:
            apf += b - a
    return grp / (t1 - t0), apf / (t1 - t0)


def robot_outcome(log: Log, robot_id: int, goal: tuple[float, float] | None, t_end: float,
                  rects: Mapping[str, tuple[float, float, float, float, float]] | None = None) -> dict[str, Any]:
    """Where the robot ended and why, from its poses, contacts and COAC states (one outcome word).

    Keys: goal_reached, first_within_s, time_to_goal_s (when it entered the goal disc for
    the last time, if goal_reached), final_distance_m, stopped, contact_s,
    longest_contact_s, end_contact_s (contact in the last PINNED_WINDOW_S), left_arena, left_camera_view, progress_m,
    grp_share, apf_share (the last three over the last PROGRESS_WINDOW_S), last_state,
    outcome (:data:`OUTCOMES`, None without a goal or poses). ``rects``: the static geoms
    (beams.static_rects of the log, computed when not given).
    """
    if rects is None:
        rects = static_rects(log)
    track = log.poses.get(robot_id, PoseTrack(*(np.zeros(0),) * 4))
    thr = log.goal_threshold_m
    spans = contact_intervals(log.contacts(robot_id), robot_id, t_end, *log.contact_sampling)
    contact_s = sum(b - a for a, b in spans)
    at_end = sum(max(0.0, min(b, t_end) - max(a, t_end - PINNED_WINDOW_S)) for a, b in spans)
    states = log.states(robot_id)
    last_state = state_name(states.rows[-1].get("state")) if len(states) else None
    out: dict[str, Any] = {
        "goal_reached": None, "first_within_s": None, "time_to_goal_s": None, "final_distance_m": None,
        "stopped": None, "contact_s": contact_s, "longest_contact_s": max((b - a for a, b in spans), default=0.0),
        "end_contact_s": at_end, "left_arena": None, "left_camera_view": None,
        "progress_m": None, "grp_share": None, "apf_share": None, "last_state": last_state, "outcome": None,
    }
    if len(track) == 0:
        return out
    ax, ay = arena_bounds(str(log.scenario.get("arena", "lab")))
    views = CameraViews(log.scenario)
    out["left_arena"] = bool(np.any((np.abs(track.x) > ax) | (np.abs(track.y) > ay)))
    out["left_camera_view"] = bool(np.any(views.outside(track.x, track.y)))
    out_of_view_at_end = bool(views.outside(track.x[-1:], track.y[-1:])[0])
    out["stopped"] = stopped = stopped_at_end(track)
    if goal is None:
        return out
    d = np.hypot(track.x - goal[0], track.y - goal[1])
    out["final_distance_m"] = final = float(d[-1])
    out["first_within_s"] = time_to_goal(track, goal, thr)
    reached = final <= thr and stopped
    out["goal_reached"] = reached
    if reached:
        outside = np.nonzero(d > thr)[0]
        if len(outside) == 0:
            out["time_to_goal_s"] = float(track.t[0])
        else:            # the last entry into the goal disc, solved on its segment
            k = int(outside[-1])
            sub = PoseTrack(track.t[k:], track.x[k:], track.y[k:], track.theta[k:])
            out["time_to_goal_s"] = time_to_goal(sub, goal, thr)
    t1 = min(t_end, float(track.t[-1])) if t_end >= track.t[0] else float(track.t[-1])
    t0 = max(float(track.t[0]), t1 - PROGRESS_WINDOW_S)
    x0, y0, _ = track.at(t0)
    out["progress_m"] = progress = float(math.hypot(x0 - goal[0], y0 - goal[1]) - final)
    grp_share, apf_share = control_shares(log, robot_id, t0, t1)
    out["grp_share"], out["apf_share"] = grp_share, apf_share
    out["outcome"] = outcome_word(end_of_run(
        track, spans, t0, t1, t_end, rects, reached=reached, lost=bool(out["left_arena"] or out_of_view_at_end),
        last_state=last_state, end_contact_s=at_end, progress_m=progress, grp_share=grp_share, apf_share=apf_share))
    return out


@dataclass(frozen=True)
class EndOfRun:
    """What the outcome words read of one robot's end of run, all from its log. Both summaries
    build it with :func:`end_of_run` and name it with :func:`outcome_word`, the one copy of the rules."""

    reached: bool                 # goal_reached: within the threshold and stopped at the end
    lost: bool                    # left the arena's floor, or outside the camera's view at the end
    last_state: str | None        # the last COAC state
    end_contact_s: float          # contact in the run's last PINNED_WINDOW_S
    progress_m: float             # how much the distance to the goal fell over the window
    grp_share: float              # the window's shares decided by the GRP and the APF
    apf_share: float
    moved_m: float                # path along the poses of the window
    touched_in_window: bool       # a contact span overlaps the window
    end_path_m: float             # path along the poses of the last PINNED_WINDOW_S
    window_contact_s: float       # contact in the window
    window_episodes: int          # contact episodes in the window (spans closer than CONTACT_EPISODE_GAP_S: one)
    end_clearance_m: float | None  # chassis rectangle at the last pose to the nearest static geom
    touching_at_end: bool         # end_clearance_m <= TOUCH_CLEARANCE_M, or a contact still on at the end


def end_clearance(track: PoseTrack, rects: Mapping[str, tuple[float, float, float, float, float]]) -> float | None:
    """Distance (m) from the chassis rectangle at the last pose to the nearest of ``rects``
    ((cx, cy, length, width, yaw) by name: the obstacles and walls); None without either."""
    if len(track) == 0 or not rects:
        return None
    chassis = chassis_corners(track.x[-1], track.y[-1], track.theta[-1])
    return min(float(convex_quad_distance(chassis, rect_corners(*r))) for r in rects.values())


def end_of_run(track: PoseTrack, spans: Sequence[tuple[float, float]], t0: float, t1: float, t_end: float,
               rects: Mapping[str, tuple[float, float, float, float, float]], **facts: Any) -> EndOfRun:
    """:class:`EndOfRun` from the window [t0, t1] (the last PROGRESS_WINDOW_S of the poses) of
    ``track``, the merged contact ``spans`` (sorted; poses and spans that end before the window
    may be missing), the run's end ``t_end``, the static geoms ``rects``, and the ``facts`` both
    summaries keep themselves (the other fields)."""
    win = track.t >= t0 - 1e-9
    moved = path_length(PoseTrack(track.t[win], track.x[win], track.y[win], track.theta[win]))
    last = track.t >= t1 - PINNED_WINDOW_S - 1e-9
    end_path = path_length(PoseTrack(track.t[last], track.x[last], track.y[last], track.theta[last]))
    in_window = [(a, b) for a, b in spans if b > t0 and a < t1]
    episodes: list[list[float]] = []
    for a, b in in_window:
        if episodes and a - episodes[-1][1] < CONTACT_EPISODE_GAP_S:
            episodes[-1][1] = max(episodes[-1][1], b)
        else:
            episodes.append([a, b])
    clearance = end_clearance(track, rects)
    touching = ((clearance is not None and clearance <= TOUCH_CLEARANCE_M)
                or any(b >= t_end - CONTACT_EPISODE_GAP_S for a, b in spans))
    return EndOfRun(moved_m=moved, touched_in_window=bool(in_window), end_path_m=end_path,
                    window_contact_s=sum((min(b, t1) - max(a, t0) for a, b in in_window), 0.0),
                    window_episodes=len(episodes), end_clearance_m=clearance, touching_at_end=touching, **facts)


def outcome_word(e: EndOfRun) -> str:
    """The robot's outcome: the first word of :data:`OUTCOMES` whose rule holds
    (docs/design/engine.md, "Outcomes")."""
    stuck = e.end_path_m < PINNED_MAX_PATH_M
    if e.reached:
        return "arrived"
    if e.lost:
        return "lost"
    if e.last_state == "HALT":
        return "halted_touching" if e.touching_at_end else "halted_clear"
    if e.end_contact_s > PINNED_MIN_S and stuck:
        return "pinned"
    if not stuck and (e.window_episodes >= GRIND_MIN_EPISODES or e.window_contact_s >= GRIND_MIN_CONTACT_S):
        return "grinding"
    if e.progress_m < PROGRESS_MIN_M and e.grp_share >= GRP_SHARE_MIN:
        return "deadlock"
    if (e.progress_m < PROGRESS_MIN_M and e.apf_share >= APF_SHARE_MIN and e.moved_m >= MOVING_MIN_M
            and not e.touched_in_window):
        return "local_minimum"
    return "timeout"


def _push_fields(pushes: list, rid: int) -> dict:
    """The longest *visible push* of robot ``rid`` (rain_twin.analysis.beams): pushing, motors driven, a
    static geom its IR beams could see; with the geom, when, and the sensors that saw it."""
    mine = [p for p in pushes if p.robot_id == rid]
    worst = max(mine, key=lambda p: p.duration_s, default=None)
    return {
        "visible_push_s": _f(worst.duration_s) if worst else 0.0,
        "visible_push_total_s": _f(sum(p.duration_s for p in mine)),
        "visible_push": ({"other": worst.other, "start_s": _f(worst.start_s), "sensors": list(worst.sensors)}
                         if worst else None),
    }


def summarize_arrays(log: Log) -> dict:
    """summary.json computed from the whole arrays of a Log in memory: the reference that
    :func:`rain_twin.analysis.summary.summarize` (the fold summary.json comes from, bounded in
    memory) is tested against, bit for bit (tests/test_summary.py).

    Per robot: goal, goal_threshold_m, the outcome keys of :func:`robot_outcome`
    (goal_reached = within the threshold and stopped at the end; outcome, one of
    :data:`OUTCOMES`), path_length_m, min_obstacle_clearance_m (+ closest_obstacle),
    collisions (contact episodes, + by geom), localizations_received/_logged,
    localization_error_mean_m, rx_fifo_dropped(_from: the sender ids of the datagrams the
    RX FIFO dropped), state_share. Overall: policy (the scenario's profile and resolved
    [policy] keys, and which of them are twin choices), outcomes (robots per word),
    min_reserved_disc_distance_m and _gap_m (null for one robot), sim_time_s,
    wall_time_s, real_time_factor, seed, interrupted (null when the log has no run record, as
    a truncated one), truncated.
    """
    run = log.run or {}
    goals = scenario_goals(log.scenario)
    obstacles = scenario_obstacles(log.scenario)
    thr = log.goal_threshold_m
    sim_time = _f(run.get("sim_time_s")) if run.get("sim_time_s") is not None else log.t_end
    t_end = log.duration_s
    pushes = visible_pushes(log)
    rects = static_rects(log)
    robots: dict[str, dict] = {}
    for rid in log.robot_ids:
        track = log.poses.get(rid, PoseTrack(*(np.zeros(0),) * 4))
        goal = goals.get(rid)
        oc = robot_outcome(log, rid, goal, t_end, rects)
        clear, closest = obstacle_clearance(track, obstacles)
        eps = contact_episodes(log.contacts(rid), rid)
        n_logged = n_received = 0             # one record at a time (a long run's records are many)
        for r in log.localizations(rid).rows:
            if int(r.get("id", rid)) == rid:
                n_logged += 1
                n_received += bool(r.get("received", True))
        _, err, _, received = localization_errors(log, rid)
        drops = log.robot_series(rid, "rx_fifo_drop").rows
        robots[str(rid)] = robot_record(
            goal, thr, oc, path_length(track), len(track), clear, closest, eps, n_received, n_logged,
            _f(err[received].mean()) if received.any() else None,
            len(drops), Counter(str(r.get("from_id")) for r in drops),
            state_share(log.states(rid), t_end), _push_fields(pushes, rid),
            runaway_of(zip(wheels.t, wheels.rows)) if len(wheels := log.robot_series(rid, "wheels")) else None,
            blind_exit(_view_exit(log, track), _last_fix(log, rid), _blind_halt(log, rid)))
    from rain_twin.analysis.rx import matrix_from_log
    return run_record(log, robots, reserved_disc_min_distance(log), sim_time, _fault_counts(log),
                      matrix_from_log(log))


def _view_exit(log: Log, track: PoseTrack) -> float | None:
    """The first pose of the stretch out of every camera's view the track ends in (None: ends in view)."""
    if len(track) == 0:
        return None
    outside = CameraViews(log.scenario).outside(track.x, track.y)
    if not outside[-1]:
        return None
    inside = np.flatnonzero(~outside)
    return float(track.t[int(inside[-1]) + 1]) if len(inside) else float(track.t[0])


def _last_fix(log: Log, rid: int) -> float | None:
    """The time of the robot's last own status datagram that reached it."""
    loc = log.localizations(rid)
    t = [tt for tt, r in zip(loc.t, loc.rows) if int(r.get("id", rid)) == rid
         and int(r.get("mt", MsgType.STATUS)) == MsgType.STATUS and r.get("received", True)]
    return float(t[-1]) if t else None


def _blind_halt(log: Log, rid: int) -> float | None:
    """The time of the robot's last watchdog HALT (``fix_timeout_s``: /rain<id>/watchdog)."""
    t = log.robot_series(rid, "watchdog").t
    return float(t[-1]) if len(t) else None


def robot_record(goal: Any, thr: float, oc: dict, path_m: float, pose_samples: int, clear: float | None,
                 closest: Any, episodes: dict, n_received: int, n_logged: int, error_mean_m: float | None,
                 n_drops: int, drops_from: Mapping[str, int], share: dict, push_fields: dict,
                 runaway: dict | None, blind: dict) -> dict:
    """One robot's entry of summary.json, key for key (both summaries build it here): ``oc`` is
    :func:`robot_outcome`'s dict (its ``outcome`` is taken out); ``runaway`` PSoC_MOTOR's reverse
    runaway (analysis/runaway.py) or None; ``blind`` :func:`blind_exit`'s keys."""
    return {
        "goal": list(goal) if goal is not None else None,
        "goal_threshold_m": thr,
        "outcome": oc.pop("outcome"),
        **{k: (_f(v) if isinstance(v, float) else v) for k, v in oc.items()},
        "final_distance_to_goal_m": _f(oc["final_distance_m"]),     # the older name, for older readers
        "path_length_m": path_m,
        "pose_samples": pose_samples,
        "min_obstacle_clearance_m": _f(clear),
        "closest_obstacle": closest,
        "collisions": int(sum(episodes.values())),
        "collisions_by_geom": episodes,
        "localizations_received": int(n_received),
        "localizations_logged": n_logged,
        "localization_error_mean_m": error_mean_m,
        "rx_fifo_dropped": n_drops,
        "rx_fifo_dropped_from": dict(sorted(drops_from.items())),
        "state_share": share,
        **push_fields,
        "reverse_runaway": runaway,
        **blind,
    }


def blind_exit(view_exit_s: float | None, last_fix_s: float | None, blind_halt_s: float | None = None) -> dict:
    """Where a robot went blind for good: ``out_of_view_from_s``, when it left every camera's view
    for the last time (None if it ends in view), and ``last_fix_s``, its last own status datagram
    that reached it. A robot that ends out of view with no fix after it left drove on blind on its
    last command: nobody can localise it there, and pisa.c runs its COAC only on a datagram (§5.1's
    open loop, docs/design/timing.md). ``blind_halt_s``: when the twin's watchdog
    (``[policy] fix_timeout_s``) last halted it for want of its own fixes (None: never)."""
    return {"out_of_view_from_s": _f(view_exit_s), "last_fix_s": _f(last_fix_s), "blind_halt_s": _f(blind_halt_s)}


def run_record(log: Log, robots: dict[str, dict], disc: tuple, sim_time: float | None,
               faults: dict[str, int], rx_matrix: dict) -> dict:
    """summary.json around its robots' entries (both summaries build it here): ``disc`` is
    (min reserved-disc distance, pair, time), as :func:`reserved_disc_min_distance` gives it;
    ``rx_matrix`` the drop matrix (analysis/rx.py)."""
    run = log.run or {}
    dmin, pair, when = disc
    wall = _f(run.get("wall_time_s"))
    rtf = _f(run.get("rtf", run.get("real_time_factor")))
    if rtf is None and wall and sim_time is not None:
        rtf = sim_time / wall
    return {
        "robots": robots,
        "policy": policy_summary(log.scenario),
        "outcomes": dict(sorted(Counter(r["outcome"] for r in robots.values() if r["outcome"]).items())),
        "min_reserved_disc_distance_m": _f(dmin),
        "min_reserved_disc_gap_m": _f(dmin - 2 * RESERVED_RADIUS_M) if dmin is not None else None,
        "min_reserved_disc_pair": list(pair) if pair else None,
        "min_reserved_disc_time_s": _f(when),
        "reserved_disc_radius_m": RESERVED_RADIUS_M,
        "sim_time_s": _f(sim_time),
        "wall_time_s": wall,
        "setup_s": _f(run.get("setup_s")),
        "loop_wall_s": _f(run.get("loop_wall_s")),
        "real_time_factor": _f(rtf),
        "seed": run.get("seed", log.scenario.get("seed")),
        "mujoco_warnings": dict(run.get("mujoco_warnings", {}) or {}),
        # unknown (null) without the run record: a log cut before its end cannot say how the run ended
        "interrupted": bool(run.get("interrupted", False)) if log.run is not None else None,
        "truncated": bool(log.truncated),
        "faults": faults,
        "rx_matrix": rx_matrix,
        "messages": dict(sorted(log.topic_counts.items())),
    }


