"""The outcome rules, once: each robot's outcome word and the per-record counts of summary.json.

Every rule of a robot's end of run is written here once, as a function of small per-robot
facts: :func:`outcome_word` names an :class:`EndOfRun`, which :func:`end_of_run` collects from
the end-of-run windows; :func:`stopped_at_end` and :func:`shares_of_control` are the facts it
rests on; :class:`ContactEpisodes` and :class:`StateShares` are the counts kept record by
record (collisions, state_share). The rules and their constants: docs/design/engine.md, the run log,
"Outcomes"; the engine's own thresholds (when a robot is stopped, how contacts are sampled) are
read from :mod:`rain_twin.engine.task` and :mod:`rain_twin.engine.sensing`, which end a run on
the same numbers.

Which path computes what: summary.json has one implementation,
:class:`rain_twin.analysis.summary.SummaryFold`, which feeds these rules the log's records as
they are read (``summarize_mcap``: the runner's summary of its closed run.mcap, in bounded
memory) or as a :class:`~rain_twin.analysis.reader.Log` holds them (``summarize``: ``rain-twin
replay``): the same fold, so the same bytes. A whole-series function here
(:func:`contact_episodes`, :func:`state_share`) is its accumulator fed the whole series.

A sum of floats gives the same bits only in the same order: where summary.json holds one (the
state shares' total time), the values are kept, 8 bytes a record, and numpy sums the vector
once, at the end; nothing sums them a second way to be kept equal.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rain_twin.analysis.intervals import contact_record
from rain_twin.analysis.metrics import (
    chassis_corners,
    convex_quad_distance,
    path_length,
    rect_corners,
)
from rain_twin.analysis.reader import PoseTrack, Series
from rain_twin.core import names
from rain_twin.engine.task import (
    STOPPED_SPEED_M_S,
    STOPPED_WINDOW_S,
    STOPPED_YAW_RATE_RAD_S,
)
from rain_twin.runlog.writer import state_name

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
APF_STATES = ("STRAIGHT", "HOLD", "ROLL2")      # the states the APF decides (coac.decide)


# --- the facts the words read -------------------------------------------------------------------
def step_rates(track: PoseTrack) -> tuple[np.ndarray, np.ndarray]:
    """Centre speed (m/s) and turn rate (rad/s) on each step between consecutive poses."""
    dt = np.maximum(np.diff(track.t), 1e-12)
    return np.hypot(np.diff(track.x), np.diff(track.y)) / dt, np.abs(np.diff(track.theta)) / dt


def stopped_at_end(track: PoseTrack, window: float = STOPPED_WINDOW_S) -> bool:
    """True if every pose-to-pose step in the last ``window`` s of the track is below
    STOPPED_SPEED_M_S and STOPPED_YAW_RATE_RAD_S (see :func:`step_rates`)."""
    if len(track) < 2:
        return False
    speed, yaw_rate = step_rates(track)
    sel = track.t[:-1] >= track.t[-1] - window - 1e-9     # steps that start inside the window
    return bool(np.all(speed[sel] < STOPPED_SPEED_M_S) and np.all(yaw_rate[sel] < STOPPED_YAW_RATE_RAD_S))


def shares_of_control(t: np.ndarray, states: Sequence[tuple[str, str, str]], touching: Sequence[bool],
                      t0: float, t1: float) -> tuple[float, float]:
    """Shares of [t0, t1] in which the GRP and the APF decided the robot's COAC state, from COAC
    records given as times, (state, grp_state, apf_state) names and touching flags (the GRP's last
    STATUS before the record had a touching neighbour: touchers >= 1); the records are a step
    function, and the last ones of a run will do, from the one in force at ``t0``.

    The GRP decides when it had a touching neighbour and the state is its HOLD, ROLL or ROLL2
    (coac.decide); the APF when the state is the APF's STRAIGHT, HOLD or ROLL2 and the GRP does
    not decide.
    """
    ends = np.append(t[1:], max(t1, t[-1]))
    grp = apf = 0.0
    for k, (state, grp_state, apf_state) in enumerate(states):
        a, b = max(float(t[k]), t0), min(float(ends[k]), t1)
        if b <= a:
            continue
        if touching[k] and state in GRP_STATES and state == grp_state:
            grp += b - a
        elif state in APF_STATES and state == apf_state:
            apf += b - a
    return grp / (t1 - t0), apf / (t1 - t0)


@dataclass(frozen=True)
class EndOfRun:
    """What the outcome words read of one robot's end of run, all from its log: the summary fold
    builds it with :func:`end_of_run` and names it with :func:`outcome_word`."""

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


def end_contact(spans: Sequence[tuple[float, float]], t_end: float) -> float:
    """Contact (s) in the run's last PINNED_WINDOW_S, from merged contact ``spans`` (those that end
    before it add nothing and may be missing)."""
    return sum((max(0.0, min(b, t_end) - max(a, t_end - PINNED_WINDOW_S)) for a, b in spans), 0)


def end_of_run(track: PoseTrack, spans: Sequence[tuple[float, float]], t0: float, t1: float, t_end: float,
               rects: Mapping[str, tuple[float, float, float, float, float]], **facts: Any) -> EndOfRun:
    """:class:`EndOfRun` from the window [t0, t1] (the last PROGRESS_WINDOW_S of the poses) of
    ``track``, the merged contact ``spans`` (sorted; poses and spans that end before the window
    may be missing), the run's end ``t_end``, the static geoms ``rects``, and the ``facts`` the
    fold keeps itself (the other fields)."""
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


# --- the counts kept record by record --------------------------------------------------------------
class ContactEpisodes:
    """Contact episodes per geom touched (summary.json's collisions): a touching record opens one
    unless the geom's previous record is less than ``gap_s`` old and was not a release."""

    def __init__(self, gap_s: float = CONTACT_EPISODE_GAP_S) -> None:
        self.gap_s = gap_s
        self.last: dict[str, tuple[float, bool]] = {}
        self.counts: dict[str, int] = {}

    def feed(self, t: float, other: str, touching: bool) -> None:
        prev = self.last.get(other)
        if touching and (prev is None or not prev[1] or t - prev[0] > self.gap_s):
            self.counts[other] = self.counts.get(other, 0) + 1
        self.last[other] = (float(t), touching)


def contact_episodes(contacts: Series, robot_id: int, gap_s: float = CONTACT_EPISODE_GAP_S) -> dict[str, int]:
    """:class:`ContactEpisodes` of a robot's whole contact series, the floor and its own geoms excluded."""
    own = names.robot_prefix(robot_id) + "/"
    episodes = ContactEpisodes(gap_s)
    for t, row in zip(contacts.t, contacts.rows):
        rec = contact_record(row, own)
        if rec is not None:
            episodes.feed(t, *rec)
    return episodes.counts


class StateShares:
    """The fraction of time in each COAC state, the records read as a step function until the
    run's end: each state's seconds are summed as the records come, their total once at the end
    (numpy's sum of the durations, kept one float a record)."""

    def __init__(self) -> None:
        self.last_t: float | None = None
        self.last: str | None = None
        self.seconds: dict[str, float] = {}
        self.durations = array("d")

    def feed(self, t: float, name: str) -> None:
        if self.last_t is not None:
            d = t - self.last_t
            self.seconds[self.last] = self.seconds.get(self.last, 0.0) + d
            self.durations.append(d)
        self.last_t, self.last = t, name

    def result(self, t_end: float) -> dict[str, float]:
        if self.last_t is None:
            return {}
        d = max(t_end, self.last_t) - self.last_t           # the last record lasts to the end
        seconds = dict(self.seconds)
        seconds[self.last] = seconds.get(self.last, 0.0) + d
        total = float(np.sum(np.append(np.frombuffer(self.durations, dtype=float), d)))
        if total <= 0:
            return {self.last: 1.0}
        return {k: v / total for k, v in sorted(seconds.items())}


def state_share(states: Series, t_end: float) -> dict[str, float]:
    """:class:`StateShares` of a robot's whole ``coac/state`` series until ``t_end``."""
    shares = StateShares()
    for t, row in zip(states.t, states.rows):
        shares.feed(float(t), state_name(row.get("state")))
    return shares.result(t_end)
