"""The thesis's figures as checks of their claims, computed from run logs alone.

Each thesis figure says something a test can check. This module turns each
claim into measurements over a :class:`~rain_twin.analysis.Log`, so a live run, a replay
and ``benchmarks/validate.py`` (five seeds each, docs/results/validation.md) all judge the same
way; ``tests/system/test_figures.py`` keeps one seed of each in ``make test``.

* Fig. 6.1 ``gap_passage``: "tenta di raggiungere l'obiettivo seguendo una linea retta.
  Ogni avvicinamento agli ostacoli provoca un cambio di traiettoria ... il robot riesce a
  trovare il varco": the straight start-goal line is blocked by an obstacle; the state
  changes on each approach to an obstacle; the robot arrives with no contact.
* Fig. 6.2 ``lost_localization``: the light/shadow areas cut the recognition rate; "passa
  sul goal ma non si arresta a causa della mancata localizzazione. Quindi è costretto ad
  una rotazione supplementare": it crosses its goal without stopping, turns, comes back
  and stops on it.
* Fig. 6.3 ``clean_run``: "grazie un sufficiente numero di localizzazioni ... molto più
  lineare": straighter than Fig. 6.1's run, by path ratio and by lateral deviation.
* Fig. 2.8 ``two_agents_three_obstacles``: see :func:`fig_2_8`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rain_twin.analysis import (
    Log,
    chassis_obstacle_distances,
    contact_intervals,
    scenario_goals,
    scenario_obstacles,
    scenario_starts,
    state_at,
    time_to_goal,
    true_runs,
)
from rain_twin.runlog.writer import state_name

APPROACH_M = 0.12        # an "approach": the chassis comes within 12 cm of an obstacle
COURSE_CHANGE_LEAD_S = 1.0   # the state change may come this long before the closest point
PASS_MARGIN_M = 0.05     # "passes over its goal": leaves the goal disc by at least this much again
EXTRA_TURN_RAD = math.pi     # "una rotazione supplementare": at least half a turn between pass and return
RECOGNITION_CUT = 0.75   # Fig. 6.2's rate must be below this fraction of Fig. 6.3's
# Fig. 6.2's robot drives open loop in the shadow (§5.1: "Se il server di visione non riesce a
# identificare il marker del robot l'anello si apre"): no fix of it in the run's last BLIND_S and
# still moving at the end is the loop left open for good, a named way for the figure to fail.
BLIND_S = 10.0


@dataclass(frozen=True)
class Check:
    """One measured claim: what the thesis says, what the twin measured, and whether it holds."""

    figure: str
    claim: str
    measured: str
    passed: bool


def _goal_start(log: Log, rid: int) -> tuple[np.ndarray, np.ndarray]:
    s = scenario_starts(log.scenario)[rid]
    g = scenario_goals(log.scenario)[rid]
    return np.array(s[:2], float), np.array(g[:2], float)


def straight_line_blocker(log: Log, rid: int) -> str | None:
    """The first obstacle the chassis would touch driving the straight start->goal line, or None."""
    a, b = _goal_start(log, rid)
    heading = math.atan2(*(b - a)[::-1])
    s = np.linspace(0.0, 1.0, 200)
    pts = a[None] + s[:, None] * (b - a)[None]
    obs = scenario_obstacles(log.scenario)
    best = None
    for ob, d in zip(obs, chassis_obstacle_distances(pts[:, 0], pts[:, 1], np.full(len(s), heading), obs)):
        hit = np.flatnonzero(d <= 0.0)
        if len(hit) and (best is None or hit[0] < best[0]):
            best = (int(hit[0]), ob["name"])
    return best[1] if best else None


def clearance_track(log: Log, rid: int) -> tuple[np.ndarray, np.ndarray]:
    """Times and the chassis' distance (m) to the nearest obstacle along the logged path."""
    tr = log.poses[rid]
    obs = scenario_obstacles(log.scenario)
    if not obs:
        return tr.t, np.full(len(tr), np.inf)
    return tr.t, chassis_obstacle_distances(tr.x, tr.y, tr.theta, obs).min(axis=0)


def approaches(log: Log, rid: int, near_m: float = APPROACH_M) -> list[tuple[float, float, bool]]:
    """Each approach to an obstacle: (start s, time of closest point s, state changed during it)."""
    t, d = clearance_track(log, rid)
    st = log.states(rid)
    change_t = np.array([st.t[i] for i in range(1, len(st))
                         if st.rows[i].get("state") != st.rows[i - 1].get("state")])
    out = []
    for i, j in true_runs(d < near_m):
        k = i + int(np.argmin(d[i:j + 1]))
        changed = bool(np.any((change_t >= t[i] - COURSE_CHANGE_LEAD_S) & (change_t <= t[j])))
        out.append((float(t[i]), float(t[k]), changed))
    return out


def straightness(log: Log, rid: int) -> tuple[float, float]:
    """Path length to the goal disc over the straight distance to it, and the largest lateral deviation (m)."""
    a, b = _goal_start(log, rid)
    tr = log.poses[rid]
    t_goal = time_to_goal(tr, tuple(b), log.goal_threshold_m)
    keep = tr.t <= (t_goal if t_goal is not None else tr.t[-1])
    x, y = tr.x[keep], tr.y[keep]
    length = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
    u = (b - a) / np.linalg.norm(b - a)
    lateral = np.abs((x - a[0]) * u[1] - (y - a[1]) * u[0])
    straight = max(float(np.linalg.norm(b - a)) - log.goal_threshold_m, 1e-9)
    return length / straight, float(lateral.max())


def recognition_rate(log: Log, rid: int) -> float | None:
    """Recognitions of robot ``rid`` per rendered frame (None without frames)."""
    frames = (log.run or {}).get("frames_rendered") or len(log.image_t)
    if not frames:
        return None
    n = sum(1 for r in log.fixes.rows if int(r.get("robot_id", -1)) == rid)
    return n / float(frames)


def pass_and_return(log: Log, rid: int) -> dict:
    """Fig. 6.2's manoeuvre: first entry into the goal disc, leaving it again, the turn, the return."""
    _, g = _goal_start(log, rid)
    tr = log.poses[rid]
    thr = log.goal_threshold_m
    d = np.hypot(tr.x - g[0], tr.y - g[1])
    first = np.flatnonzero(d <= thr)
    out = {"crossed": False, "left_by_m": 0.0, "turn_rad": 0.0, "returned": False}
    if not len(first):
        return out
    i0 = int(first[0])
    later = np.flatnonzero(d[i0:] > thr + PASS_MARGIN_M)
    if not len(later):
        return out
    i1 = i0 + int(later[0])
    back = np.flatnonzero(d[i1:] <= thr)
    out["crossed"] = True
    out["left_by_m"] = float(d[i1:].max() - thr)
    if len(back):
        i2 = i1 + int(back[0])
        out["returned"] = True
        out["turn_rad"] = float(np.max(np.abs(tr.theta[i0:i2 + 1] - tr.theta[i0])))
    return out


def _outcome(summary: dict, rid: int) -> tuple[bool, str]:
    r = summary["robots"][str(rid)]
    word = r.get("outcome")
    reached = bool(r.get("goal_reached"))
    return (reached and (word in (None, "arrived"))), (word or ("arrived" if reached else "not arrived"))


def _contact_s(summary: dict, rid: int) -> float:
    r = summary["robots"][str(rid)]
    if r.get("contact_s") is not None:
        return float(r["contact_s"])
    return float(r.get("collisions", 0))


def fig_6_1(log: Log, summary: dict, rid: int = 1) -> list[Check]:
    blocker = straight_line_blocker(log, rid)
    aps = approaches(log, rid)
    arrived, word = _outcome(summary, rid)
    contact = _contact_s(summary, rid)
    return [
        Check("6.1", "the straight line from start to goal meets an obstacle",
              f"blocked by {blocker}" if blocker else "the straight line is free", blocker is not None),
        Check("6.1", "each approach to an obstacle changes the course (a state switch)",
              f"{sum(c for *_, c in aps)} of {len(aps)} approaches (< {APPROACH_M * 100:.0f} cm) with a switch",
              bool(aps) and all(c for *_, c in aps)),
        Check("6.1", "the robot finds the gap and reaches its goal, no contact",
              f"{word}, contact {contact:.2f} s", arrived and contact == 0),
    ]


def fig_6_2(log: Log, summary: dict, clean_rate: float | None, rid: int = 1) -> list[Check]:
    rate = recognition_rate(log, rid)
    scripted = float(log.scenario.get("localization_dropout", 0.0) or 0.0) > 0.0
    pr = pass_and_return(log, rid)
    arrived, word = _outcome(summary, rid)
    rate_ok = rate is not None and clean_rate is not None and rate < RECOGNITION_CUT * clean_rate
    return [
        Check("6.2", "light/shadow areas cut the recognition rate (well below Fig. 6.3's), from the images",
              f"{rate:.2f} fixes/frame vs clean_run {clean_rate:.2f}" if rate is not None and clean_rate
              else "no frames", rate_ok and not scripted),
        Check("6.2", "the robot passes over its goal without stopping",
              f"left the goal disc again by {pr['left_by_m'] * 100:.0f} cm" if pr["crossed"] else "never crossed",
              pr["crossed"]),
        Check("6.2", "it makes an extra rotation and comes back",
              f"turned {math.degrees(pr['turn_rad']):.0f} deg, {'returned' if pr['returned'] else 'did not return'}",
              pr["returned"] and pr["turn_rad"] >= EXTRA_TURN_RAD),
        Check("6.2", "it stops on its goal", word, arrived),
    ]


def fig_6_2_cause(log: Log, summary: dict, rid: int = 1) -> str | None:
    """Why Fig. 6.2's manoeuvre did not happen on a run, when the log says so; None when it did,
    or when no known cause explains it. The causes, each the thesis's (the C and the lab as the
    thesis describes them), in this order:

    * ``"reverse_runaway"``: PSoC_MOTOR's reverse runaway (summary ``reverse_runaway``): a restart
      after the robot coasted out of its goal locked a wheel in reverse (the C's direction-less
      encoders, docs/design/firmware.md, PSoC_APF and PSoC_MOTOR);
    * ``"blind"``: no fix of the robot in the last :data:`BLIND_S` and not stopped at the end: the
      control loop left open in the shadow (§5.1), its last command driving on;
    * ``"localised_on_goal"``: a fix came while it crossed its goal, so its COAC's goal test said
      GOAL_REACHED and it stopped there without leaving (the figure's pass needs the missed
      localisation); the test reads the pose in whole centimetres, so the robot may rest a few
      millimetres beyond the summary's 10 cm on its true pose."""
    checks = fig_6_2(log, summary, None, rid)
    if all(c.passed for c in checks[1:]):
        return None
    r = summary["robots"][str(rid)]
    if r.get("reverse_runaway"):
        return "reverse_runaway"
    fixes = [t for t, row in zip(log.fixes.t, log.fixes.rows) if int(row.get("robot_id", -1)) == rid]
    if not r.get("stopped") and (not fixes or fixes[-1] < log.duration_s - BLIND_S):
        return "blind"
    pr = pass_and_return(log, rid)
    if not pr["crossed"] and r.get("stopped") and r.get("last_state") == "GOAL_REACHED":
        return "localised_on_goal"
    return None


def fig_6_3(log: Log, summary: dict, ref: tuple[float, float], rid: int = 1) -> list[Check]:
    ratio, lateral = straightness(log, rid)
    arrived, word = _outcome(summary, rid)
    return [
        Check("6.3", "the path is more linear than Fig. 6.1's: path length / straight distance",
              f"{ratio:.3f} vs gap_passage {ref[0]:.3f}", ratio < ref[0]),
        Check("6.3", "... and the largest lateral deviation",
              f"{lateral * 100:.1f} cm vs gap_passage {ref[1] * 100:.1f} cm", lateral < ref[1]),
        Check("6.3", "it reaches its goal, no contact", f"{word}, contact {_contact_s(summary, rid):.2f} s",
              arrived and _contact_s(summary, rid) == 0),
    ]


SLIDE_NEAR_M = 0.10      # "slides along an obstacle": the chassis within 10 cm of one ...
SLIDE_MIN_S = 1.0        # ... for at least this long while moving
ROUND_SWEEP_RAD = math.pi / 2   # "goes round": its bearing from the obstacles' centre turns a quarter turn


def slide_time(log: Log, rid: int, near_m: float = SLIDE_NEAR_M) -> tuple[float, str | None]:
    """Time (s) spent sliding along one obstacle (moving within ``near_m`` of it), and which.

    Sliding is the reserved disc following the edge with the chassis off it (§2.2: straight
    along the tangent, roll/roll2 restoring the contact): time in contact, and time in HOLD
    (the disc stands still; a robot grinding round a block in HOLD), does not count.
    """
    tr = log.poses[rid]
    if len(tr) < 2:
        return 0.0, None
    v = np.hypot(np.gradient(tr.x, tr.t), np.gradient(tr.y, tr.t))
    dt = np.diff(tr.t, append=tr.t[-1])
    excluded = np.zeros(len(tr.t), dtype=bool)
    period, repeat = log.contact_sampling
    for a, b in contact_intervals(log.contacts(rid), rid, float(tr.t[-1]), period, repeat):
        excluded |= (tr.t >= a) & (tr.t <= b)
    excluded |= np.array([st == "HOLD" for st in state_at(log.states(rid), tr.t)], dtype=bool)
    obs = scenario_obstacles(log.scenario)
    best = (0.0, None)
    for ob, d in zip(obs, chassis_obstacle_distances(tr.x, tr.y, tr.theta, obs)):
        s = float(dt[(d < near_m) & (v > 0.05) & ~excluded].sum())
        if s > best[0]:
            best = (s, ob["name"])
    return best


def sweep_round_obstacles(log: Log, rid: int) -> float:
    """Angle (rad) the robot's path sweeps round the centroid of the obstacles, start to end.

    "Goes round the obstacles" (Fig. 2.8): the bearing of the robot from the obstacle
    cluster's centre turns by a large angle while it drives, instead of the robot passing by.
    """
    obs = scenario_obstacles(log.scenario)
    tr = log.poses[rid]
    if not obs or len(tr) < 2:
        return 0.0
    cx = float(np.mean([o["cx"] for o in obs]))
    cy = float(np.mean([o["cy"] for o in obs]))
    a = np.unwrap(np.arctan2(tr.y - cy, tr.x - cx))
    return float(abs(a[-1] - a[0]))


def fig_2_8(log: Log, summary: dict) -> list[Check]:
    """Fig. 2.8: agent 0 (robot 1) goes round the obstacles, agent 1 (robot 2) slides along one."""
    ids = sorted(int(k) for k in summary["robots"])
    a0, a1 = ids[0], ids[1]
    out = []
    for rid in (a0, a1):
        arrived, word = _outcome(summary, rid)
        out.append(Check("2.8", f"agent {ids.index(rid)} reaches its goal without contact",
                         f"{word}, contact {_contact_s(summary, rid):.2f} s",
                         arrived and _contact_s(summary, rid) == 0))
    sweep = sweep_round_obstacles(log, a0)
    out.append(Check("2.8", "agent 0 goes round the obstacles",
                     f"its bearing from the obstacles' centre turned {math.degrees(sweep):.0f} deg",
                     sweep >= ROUND_SWEEP_RAD))
    slid, which = slide_time(log, a1)
    out.append(Check("2.8", "agent 1 slides along an obstacle",
                     f"{slid:.1f} s moving within {SLIDE_NEAR_M * 100:.0f} cm of {which}, out of HOLD and contact",
                     slid >= SLIDE_MIN_S))
    dmin = summary.get("min_reserved_disc_gap_m")
    out.append(Check("2.8", "the reserved discs never overlap",
                     f"closest gap {dmin * 100:.1f} cm" if dmin is not None else "n/a",
                     dmin is not None and dmin >= 0.0))
    return out


def states_of(log: Log, rid: int) -> set[str]:
    """Every COAC state the robot was in."""
    return {state_name(r.get("state")) for r in log.states(rid).rows}


def state_time_near(log: Log, rid: int, states: tuple[str, ...], near_m: float) -> float:
    """Seconds spent in ``states`` while within ``near_m`` of an obstacle."""
    t, d = clearance_track(log, rid)
    if len(t) < 2:
        return 0.0
    s = state_at(log.states(rid), t)
    dt = np.diff(t, append=t[-1])
    return float(sum(dt[i] for i in range(len(t)) if s[i] in states and d[i] < near_m))


__all__ = ["Check", "fig_6_1", "fig_6_2", "fig_6_3", "fig_2_8", "slide_time", "sweep_round_obstacles",
           "straight_line_blocker", "approaches", "straightness", "recognition_rate", "pass_and_return",
           "states_of", "state_time_near"]


# --- rates over seeds --------------------------------------------------------------------------
def wilson_interval(successes: int, trials: int) -> tuple[float, float]:
    """The Wilson score 95 % interval of ``successes`` in ``trials``, the interval every rate over
    seeds in docs/results/validation.md carries (scipy.stats.binomtest's ``proportion_ci``);
    (nan, nan) for no trials, which have none."""
    if trials == 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest        # here, not at import: a run's replay never needs it
    ci = binomtest(int(successes), int(trials)).proportion_ci(confidence_level=0.95, method="wilson")
    return (float(ci.low), float(ci.high))


# --- layouts nobody tuned ---------------------------------------------------------------------
RANDOM_BLOCKS = (1, 3)            # blocks per random layout
RANDOM_BLOCK_SIDE_M = (0.08, 0.40)
RANDOM_CLEAR_M = 0.22             # start and goal this far from every block (a chassis and a margin)


def random_layout(rng: np.random.Generator, index: int = 0) -> dict:
    """A scenario dict (as a TOML file would hold) for one random single-robot lab layout.

    1-3 boxes of random size and yaw in the middle of the lab, a start on the west side
    facing a random way, a goal on the east side; start and goal at least
    :data:`RANDOM_CLEAR_M` from every box. Nothing here was tuned to the twin.
    """
    from rain_twin.analysis import rect_rect_distance
    while True:
        blocks = []
        for k in range(int(rng.integers(RANDOM_BLOCKS[0], RANDOM_BLOCKS[1] + 1))):
            blocks.append({"name": f"block{k}",
                           "center": [float(rng.uniform(-0.45, 0.45)), float(rng.uniform(-0.45, 0.45))],
                           "size": [float(rng.uniform(*RANDOM_BLOCK_SIDE_M)), float(rng.uniform(*RANDOM_BLOCK_SIDE_M))],
                           "yaw_deg": float(rng.uniform(0.0, 180.0))})
        start = [float(rng.uniform(-0.75, -0.55)), float(rng.uniform(-0.45, 0.45)), float(rng.uniform(-180.0, 180.0))]
        goal = [float(rng.uniform(0.50, 0.72)), float(rng.uniform(-0.45, 0.45))]

        def clear(p: list[float], blocks: list[dict] = blocks) -> bool:
            return all(rect_rect_distance((p[0], p[1], 0.0, 0.0, 0.0),
                                          (b["center"][0], b["center"][1], b["size"][0], b["size"][1],
                                           math.radians(b["yaw_deg"]))) >= RANDOM_CLEAR_M for b in blocks)
        if clear(start) and clear(goal):
            break
    return {"name": f"random_{index:03d}", "description": "a random untuned layout", "seed": 1000 + index,
            "duration_s": 60.0, "arena": "lab", "localization": {"mode": "truth"},
            "obstacles": blocks, "robots": [{"id": 1, "start": start, "goal": goal}]}


# The multi-robot family with obstacles (benchmarks/bench_multirobot.py): N robots crossing the
# open floor among one or two blocks. Each robot starts on a circle and goes to the far side of it,
# so every pair's straight paths cross near the blocks: traffic the GRP must sort out while the
# APF and the HALT veto see the blocks. Nothing here was tuned to the twin.
CROSSING_RADIUS_M = (0.42, 0.58)   # the starts' circle: inside the camera's floor view
CROSSING_BLOCKS = (1, 2)
CROSSING_BLOCK_SIDE_M = (0.08, 0.22)
CROSSING_BLOCK_REACH_M = 0.22      # block centres within this of the circle's centre
CROSSING_JITTER_RAD = 0.25         # each robot's place on the circle, and its goal's, turned by up to this


def crossing_layout(rng: np.random.Generator, robots: int, index: int = 0) -> dict:
    """A scenario dict for one random multi-robot crossing among blocks (open floor, truth mode).

    ``robots`` (2..8) start evenly round a circle of random radius, each turned by a random angle,
    facing its goal: the circle's far side, turned again. One or two blocks of random size and
    yaw lie near the centre. Layouts the scenario checks refuse (a start too close to a block or
    another robot, a goal too close to a block) are drawn again.
    """
    from rain_twin.core.errors import UserError
    from rain_twin.scenario import schema as scen
    while True:
        radius = float(rng.uniform(*CROSSING_RADIUS_M))
        base = float(rng.uniform(0.0, 2 * math.pi))
        rob = []
        for k in range(robots):
            a = base + 2 * math.pi * k / robots + float(rng.uniform(-CROSSING_JITTER_RAD, CROSSING_JITTER_RAD))
            g = a + math.pi + float(rng.uniform(-CROSSING_JITTER_RAD, CROSSING_JITTER_RAD))
            sx, sy = radius * math.cos(a), radius * math.sin(a)
            gx, gy = radius * math.cos(g), radius * math.sin(g)
            rob.append({"id": k + 1, "start": [round(sx, 4), round(sy, 4),
                                               round(math.degrees(math.atan2(gy - sy, gx - sx)), 2)],
                        "goal": [round(gx, 4), round(gy, 4)]})
        blocks = []
        for k in range(int(rng.integers(CROSSING_BLOCKS[0], CROSSING_BLOCKS[1] + 1))):
            r, b = float(rng.uniform(0.0, CROSSING_BLOCK_REACH_M)), float(rng.uniform(0.0, 2 * math.pi))
            blocks.append({"name": f"block{k}", "center": [round(r * math.cos(b), 4), round(r * math.sin(b), 4)],
                           "size": [round(float(rng.uniform(*CROSSING_BLOCK_SIDE_M)), 4),
                                    round(float(rng.uniform(*CROSSING_BLOCK_SIDE_M)), 4)],
                           "yaw_deg": round(float(rng.uniform(0.0, 180.0)), 1)})
        d = {"name": f"crossing_{robots}_{index:03d}", "description": "a random untuned multi-robot crossing",
             "seed": 2000 + index, "duration_s": 60.0, "arena": "open_floor", "localization": {"mode": "truth"},
             "obstacles": blocks, "robots": rob}
        try:
            scen.parse(d, d["name"])
        except UserError:
            continue
        return d


LAYOUT_DIR_NAME = "layouts"       # tests/layouts/*.toml: the hand-written family


@dataclass(frozen=True)
class LayoutResult:
    """One layout run: per robot the outcome word, final distance and contact time; the worst visible push."""

    name: str
    outcomes: dict[int, str]
    final_distance_m: dict[int, float | None]
    contact_s: dict[int, float]
    worst_visible_push_s: float
    worst_push: str


def layout_result(name: str, summary: dict) -> LayoutResult:
    """A layout run judged from its summary.json (rain_twin.apps.run.run_layout runs one)."""
    rob = summary["robots"]
    worst_id = max(rob, key=lambda k: rob[k].get("visible_push_s") or 0.0)
    w = rob[worst_id]
    return LayoutResult(
        name,
        {int(k): str(v.get("outcome", "arrived" if v.get("goal_reached") else "not_arrived")) for k, v in rob.items()},
        {int(k): v.get("final_distance_to_goal_m") for k, v in rob.items()},
        {int(k): float(v.get("contact_s", v.get("collisions", 0)) or 0.0) for k, v in rob.items()},
        float(w.get("visible_push_s") or 0.0),
        f"robot {worst_id} on {w['visible_push']['other']} at {w['visible_push']['start_s']:.1f} s seen by "
        f"{', '.join(w['visible_push']['sensors'])}" if w.get("visible_push") else "",
    )


# --- families of obstacle layouts ---------------------------------------------------------------
# Seeded generators of one kind of obstacle problem each, to judge a policy on many layouts of a
# kind rather than on one. Layout ``index`` of a family is drawn from its own generator
# (``numpy.random.default_rng((FAMILY_SEEDS[family], index))``), so it is the same layout
# whatever the count asked for. Every layout is checked solvable before it is kept: a disc of
# radius FAMILY_PASSABLE_M (half the chassis' width and 2.5 cm) can get from every start to its
# goal between the blocks and the lab's walls (:func:`passable`). Nothing here was tuned to a
# policy: the ranges are the lab's (1.80 x 1.30 m) and the chassis' (14 x 13 cm).
FAMILIES = ("gap", "pocket", "across", "corridor", "clutter", "crowd")
FAMILY_SEEDS = {name: 7100 + k for k, name in enumerate(FAMILIES)}
FAMILY_DESCRIPTIONS = {
    "gap": "a wall across the lab from wall to wall, one gap of 30-60 cm at a random height",
    "pocket": "a U-shaped pocket open toward the robot, the goal behind its back wall",
    "across": "one long block (30-80 cm) across the straight line, offset along it and tilted",
    "corridor": "two blocks from the lab's walls leave one long passage of 32-55 cm",
    "clutter": "3-6 small blocks (6-20 cm) scattered at least 22 cm apart",
    "crowd": "2-3 robots crossing the lab among 1-3 blocks",
}
FAMILY_PASSABLE_M = 0.09          # the solvability test's disc: half the chassis' 13 cm + 2.5 cm
FAMILY_START_CLEAR_M = 0.12       # a start's chassis this far from every block and wall: a pivot's
                                  # front corner swings 7.1 cm past the front face (docs/design/firmware.md)
FAMILY_GOAL_CLEAR_M = 0.22        # as random_layout: a goal this far from every block ...
FAMILY_GOAL_WALL_M = 0.15         # ... and this far from the walls
FAMILY_DURATION_S = 60.0
_LAB_HALF_M = (0.90, 0.65)        # inner faces of the lab's walls (scenario.WALL_INNER_M)


def _box(name: str, cx: float, cy: float, sx: float, sy: float, yaw: float = 0.0) -> dict:
    return {"name": name, "center": [float(cx), float(cy)], "size": [float(sx), float(sy)], "yaw_deg": float(yaw)}


def _rect(b: dict) -> tuple[float, float, float, float, float]:
    return (b["center"][0], b["center"][1], b["size"][0], b["size"][1], math.radians(b.get("yaw_deg", 0.0)))


def _clear_of(blocks: list[dict], rect: tuple[float, float, float, float, float]) -> float:
    """Distance from ``rect`` to the nearest block and to the lab's walls (m)."""
    from rain_twin.core import geometry
    d = min((geometry.rect_distance(rect, _rect(b)) for b in blocks), default=math.inf)
    cs = geometry.corners(rect) if rect[2] or rect[3] else [(rect[0], rect[1])]
    wall = min(min(_LAB_HALF_M[0] - abs(x), _LAB_HALF_M[1] - abs(y)) for x, y in cs)
    return min(d, wall)


def passable(blocks: list[dict], start: tuple[float, float], goal: tuple[float, float],
             radius: float = FAMILY_PASSABLE_M, cell: float = 0.01) -> bool:
    """Whether a disc of ``radius`` can move from ``start`` to ``goal`` in the lab among ``blocks``.

    A flood fill on a ``cell``-metre grid of the floor whose free cells are the disc centres at
    least ``radius`` from every block and wall (start and goal cells count as free).
    """
    hx, hy = _LAB_HALF_M
    xs = np.arange(-hx + cell / 2, hx, cell)
    ys = np.arange(-hy + cell / 2, hy, cell)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    free = np.minimum(hx - np.abs(X), hy - np.abs(Y)) >= radius
    for b in blocks:
        cx, cy, sx, sy, yaw = _rect(b)
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = (X - cx) * c + (Y - cy) * s, -(X - cx) * s + (Y - cy) * c
        free &= np.hypot(np.maximum(np.abs(lx) - sx / 2, 0.0), np.maximum(np.abs(ly) - sy / 2, 0.0)) >= radius

    def cell_of(p: tuple[float, float]) -> tuple[int, int]:
        return (min(len(xs) - 1, max(0, int((p[0] + hx) / cell))), min(len(ys) - 1, max(0, int((p[1] + hy) / cell))))

    a, g = cell_of(start), cell_of(goal)
    if not free[a] or not free[g]:
        return False
    reach = np.zeros_like(free)
    reach[a] = True
    while True:
        grown = reach.copy()
        grown[1:] |= reach[:-1]
        grown[:-1] |= reach[1:]
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown &= free
        if grown[g]:
            return True
        if np.array_equal(grown, reach):
            return False
        reach = grown


def _start_goal(rng: np.random.Generator, west: bool = True, y: tuple[float, float] = (-0.45, 0.45),
                heading: float | None = None) -> tuple[list[float], list[float]]:
    """A start on one side of the lab (facing a random way, or ``heading`` +- 45 deg) and a goal on the other."""
    sx = float(rng.uniform(0.55, 0.75))
    gx = float(rng.uniform(0.50, 0.72))
    th = float(rng.uniform(-180.0, 180.0)) if heading is None else float(heading + rng.uniform(-45.0, 45.0))
    if not west:
        sx, gx, th = -sx, -gx, (th + 180.0 + 180.0) % 360.0 - 180.0
    return [-sx, float(rng.uniform(*y)), th], [gx, float(rng.uniform(*y))]


def _family_gap(rng: np.random.Generator) -> tuple[list[dict], list]:
    x0, t = float(rng.uniform(-0.15, 0.15)), float(rng.uniform(0.06, 0.14))
    w = float(rng.uniform(0.30, 0.60))
    hy = _LAB_HALF_M[1]
    yg = float(rng.uniform(-hy + w / 2 + 0.10, hy - w / 2 - 0.10))
    lo, hi = yg - w / 2, yg + w / 2
    blocks = [_box("barrier_south", x0, (-hy + lo) / 2, t, lo + hy),
              _box("barrier_north", x0, (hi + hy) / 2, t, hy - hi)]
    return blocks, [_start_goal(rng)]


def _family_pocket(rng: np.random.Generator) -> tuple[list[dict], list]:
    W, D, t = float(rng.uniform(0.30, 0.55)), float(rng.uniform(0.15, 0.35)), float(rng.uniform(0.06, 0.10))
    xb, yc, yaw = float(rng.uniform(0.05, 0.30)), float(rng.uniform(-0.20, 0.20)), float(rng.uniform(-20.0, 20.0))
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))

    def place(name: str, lx: float, ly: float, sx: float, sy: float) -> dict:   # in the pocket's frame
        return _box(name, xb + lx * c - ly * s, yc + lx * s + ly * c, sx, sy, yaw)

    blocks = [place("back", 0.0, 0.0, t, W + 2 * t),
              place("arm_north", -D / 2, W / 2 + t / 2, D + t, t),
              place("arm_south", -D / 2, -W / 2 - t / 2, D + t, t)]
    start = [float(-rng.uniform(0.55, 0.75)), yc + float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-45.0, 45.0))]
    goal = [float(rng.uniform(xb + 0.25, 0.75)), yc + float(rng.uniform(-0.20, 0.20))]
    return blocks, [(start, goal)]


def _family_across(rng: np.random.Generator) -> tuple[list[dict], list]:
    start, goal = _start_goal(rng, y=(-0.40, 0.40))
    L, t = float(rng.uniform(0.30, 0.80)), float(rng.uniform(0.06, 0.20))
    x0 = float(rng.uniform(-0.15, 0.15))
    f = (x0 - start[0]) / (goal[0] - start[0])
    y_line = start[1] + f * (goal[1] - start[1])
    yc = y_line + float(rng.uniform(-0.35, 0.35)) * L
    return [_box("block", x0, yc, t, L, float(rng.uniform(-30.0, 30.0)))], [(start, goal)]


def _family_corridor(rng: np.random.Generator) -> tuple[list[dict], list]:
    w, L = float(rng.uniform(0.32, 0.55)), float(rng.uniform(0.40, 0.90))
    hy = _LAB_HALF_M[1]
    yc = float(rng.uniform(-hy + w / 2 + 0.12, hy - w / 2 - 0.12))
    x0 = float(rng.uniform(-0.10, 0.10))
    lo, hi = yc - w / 2, yc + w / 2
    blocks = [_box("side_south", x0, (-hy + lo) / 2, L, lo + hy), _box("side_north", x0, (hi + hy) / 2, L, hy - hi)]
    start = [float(-rng.uniform(0.62, 0.78)), yc + float(rng.uniform(-0.25, 0.25)), float(rng.uniform(-90.0, 90.0))]
    goal = [float(rng.uniform(0.60, 0.75)), yc + float(rng.uniform(-0.25, 0.25))]
    return blocks, [(start, goal)]


def _scatter(rng: np.random.Generator, n: int, side: tuple[float, float], apart: float,
             box: tuple[float, float, float, float]) -> list[dict]:
    from rain_twin.core import geometry
    blocks: list[dict] = []
    for _ in range(200):
        if len(blocks) == n:
            break
        b = _box(f"block{len(blocks)}", rng.uniform(box[0], box[1]), rng.uniform(box[2], box[3]),
                 rng.uniform(*side), rng.uniform(*side), rng.uniform(0.0, 180.0))
        if all(geometry.rect_distance(_rect(b), _rect(o)) >= apart for o in blocks):
            blocks.append(b)
    return blocks


def _family_clutter(rng: np.random.Generator) -> tuple[list[dict], list]:
    blocks = _scatter(rng, int(rng.integers(3, 7)), (0.06, 0.20), 0.22, (-0.42, 0.42, -0.50, 0.50))
    return blocks, [_start_goal(rng)]


def _family_crowd(rng: np.random.Generator) -> tuple[list[dict], list]:
    blocks = _scatter(rng, int(rng.integers(1, 4)), (0.08, 0.30), 0.25, (-0.30, 0.30, -0.40, 0.40))
    n = int(rng.integers(2, 4))
    ys = np.sort(rng.choice(np.array([-0.45, -0.15, 0.15, 0.45]), size=n, replace=False))
    pairs = []
    for k, y in enumerate(ys):
        west = k % 2 == 0
        start, goal = _start_goal(rng, west=west, y=(float(y) - 0.08, float(y) + 0.08),
                                  heading=0.0)
        goal[1] = float(-y + rng.uniform(-0.08, 0.08))     # across the lab: the paths cross
        pairs.append((start, goal))
    return blocks, pairs


_FAMILY_MAKERS = {"gap": _family_gap, "pocket": _family_pocket, "across": _family_across,
                  "corridor": _family_corridor, "clutter": _family_clutter, "crowd": _family_crowd}


def family_layout(family: str, index: int) -> dict:
    """Layout ``index`` of ``family`` (:data:`FAMILIES`): a scenario dict, as a TOML file would hold.

    Drawn until the draw is physical (``scenario.parse`` accepts it), every start's chassis is
    :data:`FAMILY_START_CLEAR_M` clear of blocks and walls, every goal :data:`FAMILY_GOAL_CLEAR_M`
    clear of blocks and :data:`FAMILY_GOAL_WALL_M` of the walls, and every goal can be reached
    (:func:`passable`). Truth mode, :data:`FAMILY_DURATION_S`; no [policy] table (the caller's
    profile decides).
    """
    from rain_twin.core import geometry, names
    from rain_twin.core.errors import UserError
    from rain_twin.scenario import schema as scen

    if family not in _FAMILY_MAKERS:
        raise ValueError(f"family {family!r}: expected one of {', '.join(FAMILIES)}")
    rng = np.random.default_rng((FAMILY_SEEDS[family], int(index)))
    L, W = names.CHASSIS_LENGTH_M, names.CHASSIS_WIDTH_M
    for _ in range(1000):
        blocks, pairs = _FAMILY_MAKERS[family](rng)
        ok = True
        for start, goal in pairs:
            ch = (start[0], start[1], L, W, math.radians(start[2]))
            g = (goal[0], goal[1], 0.0, 0.0, 0.0)
            goal_blocks = min((geometry.rect_distance(g, _rect(b)) for b in blocks), default=math.inf)
            goal_wall = min(_LAB_HALF_M[0] - abs(goal[0]), _LAB_HALF_M[1] - abs(goal[1]))
            if (_clear_of(blocks, ch) < FAMILY_START_CLEAR_M or goal_blocks < FAMILY_GOAL_CLEAR_M
                    or goal_wall < FAMILY_GOAL_WALL_M or not passable(blocks, start[:2], goal)):
                ok = False
                break
        for i in range(len(pairs)):
            for j in range(i):
                a = (pairs[i][0][0], pairs[i][0][1], L, W, math.radians(pairs[i][0][2]))
                b = (pairs[j][0][0], pairs[j][0][1], L, W, math.radians(pairs[j][0][2]))
                ok = ok and geometry.rect_distance(a, b) >= FAMILY_START_CLEAR_M \
                    and math.dist(pairs[i][1], pairs[j][1]) >= 0.25
        if not ok:
            continue
        d = {"name": f"{family}_{int(index):03d}", "description": FAMILY_DESCRIPTIONS[family],
             "seed": 2000 + 100 * FAMILIES.index(family) + int(index), "duration_s": FAMILY_DURATION_S,
             "arena": "lab", "localization": {"mode": "truth"}, "obstacles": blocks,
             "robots": [{"id": k + 1, "start": [float(v) for v in s], "goal": [float(v) for v in g]}
                        for k, (s, g) in enumerate(pairs)]}
        try:
            scen.parse(d, d["name"])
        except UserError:
            continue
        return d
    raise RuntimeError(f"family {family!r} layout {index}: no physical draw in 1000 tries")
