"""The APF's escape from a block it cannot pass: follow the block's edge (twin, ``[policy] apf_escape``).

With the COAC's APF veto (``apf_veto``, docs/design/firmware.md, the TMote side) a robot whose APF keeps
asking for a move into a block stops in front of it and stays there: the goal behind a block is a
local minimum of the APF, and the veto turns the push into a halt. ``apf_escape = "follow_edge"``
gives the COAC §2.2's answer to obstacles, "roll on obstacle": where the APF's move runs into a
block, the robot follows the block's edge until it is closer to its goal than where it met the
block and the way to the goal is free (Bug2's leave rule, per encounter), then the APF drives
again. docs/design/escape.md has the reasons and the measurements.

What the COAC knows: its own pose from the visual server, ten times a second and 0.26 s old when
it decides; and five IR bytes, each refreshed once per 335 ms and measured 0.27-0.6 s before it is
read (up to 18 cm of travel at 0.3 m/s, or 110 deg of a pivot), blind between the beams, and
folded back below the GP2D12's 9.5 cm peak. Rules on the bytes alone either stop far too early or
overshoot every turn, so the escape works on geometry:

* an **obstacle memory**, as the §2.2 COAC (``CoacGrpObstacle``) keeps one: when a byte changes (the
  PSoC has written a new measurement) its point is placed on the floor from the pose of
  :data:`POSE_LAG_CYCLES` cycle before, the one nearest the measurement in time; points that may lie
  on another recognised robot are left out (§2.2 hypothesis 1 by geometry);
* a **pose prediction**: the pose carried forward by the moves commanded since it was taken
  (:data:`PREDICT_WEIGHTS`);
* **move checks** (:func:`swept`): whether a move, for the next moments, sweeps a remembered point.

While the APF drives, its own move is checked on the memory and the bytes read now
(:meth:`EdgeFollow.move_clear`) instead of the veto's byte thresholds: a STRAIGHT between two walls
the corner beams see is clear if nothing lies across the way. Where the APF's move is not clear,
the follow begins (:meth:`EdgeFollow.start`): the edge on the right, §2.2's way round (its frame
is the world's mirror image: counter-clockwise there is clockwise here, the edge on the robot's
physical right), unless the nearest point ahead is on the left. Each cycle of the follow
(:meth:`EdgeFollow.command`):

* the heading: scanning from facing the nearest point on the edge's side toward the other side, the
  first heading whose chassis-wide corridor is free for :data:`FREE_CM` with
  :data:`WIDE_CLEARANCE_CM` beside the chassis, or, when only a narrower one is free
  (:data:`NARROW_CLEARANCE_CM`, a gap or a corridor), down the middle of the narrow headings;
* the state, from the heading error on the predicted pose: STRAIGHT within :data:`DEADBAND_DEG`,
  ROLL (or ROLL2) to the right, HOLD to the left; with the way ahead blocked, a pivot, kept until
  the way is clear; every move checked by :func:`swept`, HALT where none is clear;
* the edge's side beam at the GP2D12's peak (:data:`SIDE_NEAR`) with open floor on the other side:
  turn away (a nearer edge would read the same);
* all moves blocked for :data:`REFRESH_CYCLES` cycles: the memory round the chassis is read afresh
  (a point placed from a byte measured mid-turn can sit where nothing is).

It gives up (HALT for good, as the veto alone would halt) after going round on both sides back to
where it began, or after :data:`HALT_CYCLES` cycles blocked. The **pressing test**
(:meth:`EdgeFollow.pressing`) halts a robot whose pose does not follow a move it has held: a block
met in a blind sector, rubbed along or ground round, that the stall test (0.7 s without motion)
catches later or not at all; the COAC applies it to the APF's, the follow's and the GRP's moves.
The **wheel test** (:meth:`EdgeFollow.wheels_behind`), applied with it, reads each wheel's travel from
the own poses against what the commands of 4-6 cycles before drove: a chassis sliding along a face it
touches, or pressed on a corner while the follow alternates its moves, which no held move shows.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

from rain_twin.core.protocol import State
from rain_twin.psoc.psoc_apf import IR_BYTE_MAX, IR_RANGE_CM, SENSOR_FACING_DEG
from rain_twin.tmote.motor_stub import WHEEL_TABLE, wheel_bytes

# --- the robot, as the TMote's firmware believes it is (models/rain2.xml) ---------------------
# Robot frame: f forward, r toward the firmware frame's +90 deg: S1's side, the physical right.
HALF_LENGTH_CM = 7.0
HALF_WIDTH_CM = 6.5
WHEEL_R_CM = 5.75               # the wheels at r = +-5.75 on the centre axle
# ROLL: right wheel 26, left 53 (A.1.2): a right arc of 5.75 x (53 + 26) / (53 - 26) = 16.8 cm
ROLL_RADIUS_CM = WHEEL_R_CM * (53 + 26) / (53 - 26)
# Where the firmware believes its sensors are (models/rain2.xml sites): (f, r) of S1..S5, cm; the
# one copy, which coac.py's obstacle points use too. Their facings and the byte scale are PSoC_APF's.
SENSOR_MOUNT_CM = ((0.0, 6.5), (7.0, 4.5), (7.0, 0.0), (7.0, -4.5), (0.0, -6.5))
IR_BYTES_PER_CM = IR_BYTE_MAX / IR_RANGE_CM    # 255 / 50: PSoC_APF maps 0..50 cm onto 0..255
IR_NOTHING = IR_BYTE_MAX
# PSoC_APF's first round robin writes each byte from its sensor's reading before that sensor has
# been read (dist_exp starts at 0; psoc_apf.IR_BYTES_MEASURED_AFTER): 0, "touching". No reading is:
# the GP2D12's fit never reads under the 8.6 cm of its 9.5 cm peak (byte 43). The escape reads a 0
# as nothing (:func:`measured`): a COAC cycle before the round robin is done (lockstep's first) would
# otherwise place a block at the sensor's mount, or see one touching S3, and start a follow round it.
IR_UNMEASURED = 0

RIGHT, LEFT = 1, -1             # the side of the robot the followed edge is on (physical)
# Nominal motion of each state on A.1.2's table (the twin profile's): centre speed cm/s, turn
# rate rad/s (+ = to the right, clockwise in the firmware frame). Bytes x 10 ticks per 100 ms:
# 80 -> 29.8 cm/s; HOLD/ROLL2 60 on one wheel: 22.4 cm/s at the rim, 1.94 rad/s on the 11.5 cm
# track; ROLL 26/53: 14.7 cm/s and 0.88 rad/s.
def _wheel_motion(dx: int, sx: int) -> tuple[float, float]:
    vr, vl = dx * 0.298 / 80 * 100, sx * 0.298 / 80 * 100     # cm/s: V_STRAIGHT 80 is 0.298 m/s
    return (vr + vl) / 2, (vl - vr) / (2 * WHEEL_R_CM)


def motion_on(table: dict[int, tuple[int, int]]) -> dict[State, tuple[float, float]]:
    """Each state's nominal motion (centre cm/s, turn rad/s) on a Motor stub wheel table."""
    return {State(st): _wheel_motion(dx, sx) for st, (dx, sx) in table.items()}


MOTION = motion_on(WHEEL_TABLE)     # A.1.2's
ESCAPES = ("none", "follow_edge")

# --- the obstacle memory ------------------------------------------------------------------------
MEMORY_POINTS = 48              # x, y in 2 bytes each: 192 bytes of the TMote's 10 KB
MERGE_CM = 2.0                  # a new point this close to a remembered one is not kept
# A byte the COAC reads was measured 0.27-0.6 s earlier (one sensor per 67 ms, written four
# interrupts late, then held 335 ms); one that changed since the last cycle was written within
# that cycle, so it was measured about 0.3-0.4 s before the read. The own pose the COAC holds
# when it decides is 0.26 s old (measured: the visual server's 0.1 s, the frame's wait, the radio,
# the 77 ms cycle), so the pose of one cycle before (10 Hz) is the one nearest the measurement.
POSE_LAG_CYCLES = 1
# ... and the pose the follow decides on is that pose carried forward by the moves the COAC has
# commanded since, each for a share of its 0.1 s cycle: the weights of the commands 1, 2, 3 and 4
# cycles back, fitted by least squares to the true heading at the decision (five layouts, truth
# mode, 1200 cycles: mean heading error 4.4 deg without, 1.1 deg with; p90 22 -> 3.7 deg). The
# newest command has hardly started (the PID's 0.1 s sample and the motor's 0.12 s constant).
PREDICT_WEIGHTS = (0.15, 0.65, 0.9, 0.8)
CYCLE_S = 0.1
# Only readings this close are kept: the thesis's fit reads a typical GP2D12 up to 15 % short over
# 10-40 cm and beyond ~30 cm its noise spreads a byte over +-6 cm (docs/design/plant.md), while the follow
# looks at most LOOK_CM around the centre.
RECORD_MAX = int(45.0 * IR_BYTES_PER_CM)     # byte 229
PATCH_BEAMS = (1, 2, 3)         # S2, S3, S4
PATCH_CM = 3.0

# --- the follow ---------------------------------------------------------------------------------
LOOK_CM = 45.0                  # remembered points this close to the centre are looked at
SCAN_FROM_DEG = 135.0           # headings scanned from this far toward the edge's side ...
SCAN_STEP_DEG = 10.0            # ... to the other side, in these steps
FREE_CM = 30.0                  # a heading is free if the chassis' corridor along it is clear this far
WIDE_CLEARANCE_CM = 8.0         # the corridor's clearance beyond the chassis' sides, preferred ...
NARROW_CLEARANCE_CM = 5.0       # ... and accepted when no heading is free with the wide one (a gap)
LOST_TURN_DEG = 45.0            # nothing on the edge's side: start the scan this far toward it
WIDE_WITHIN_DEG = 30.0          # the wide corridor's heading is taken if within this of the narrow one's
DEADBAND_DEG = 12.0             # a pivot turns 11 deg per 0.1 s cycle; the pose is ~0.1 s old
PIVOT_RIGHT_DEG = 75.0          # beyond this, ROLL2 (a pivot) instead of ROLL (an arc) to the right
STRAIGHT_FRONT = int(30.0 * IR_BYTES_PER_CM)   # byte 153: the APF veto's front threshold (coac.APF_STRAIGHT_FRONT_CM)
ENTER_MARGIN_CM = 5.0           # the APF's turn is not clear if it sweeps a point within this
AHEAD_CM = 18.0                 # STRAIGHT: 0.3 m/s x (0.1 s pose + 0.1 s cycle + 0.1 s braking), 5 cm of memory error
SIDE_MARGIN_CM = 3.0
FRONT_NEAR = int(13.0 * IR_BYTES_PER_CM)    # byte 66: S3 this close blocks whatever the memory says
# the edge's side beam (S1 or S5) below 11 cm: at the GP2D12's 9.5 cm peak the fit reads 8.6 cm, and
# 6 to 12 cm all read 8.6-11 cm (docs/design/plant.md): the edge may be as near as 6 cm, and nearer reads far
SIDE_NEAR = int(11.0 * IR_BYTES_PER_CM)     # byte 56
SIDE_OPEN = int(30.0 * IR_BYTES_PER_CM)     # ... unless the other side beam sees a wall within 30 cm
PIVOT_CHECK_DEG = 25.0          # what a pivot sweeps before the next decision can stop it: 2 cycles and the braking
ROLL_CHECK_DEG = 20.0
SWEEP_MARGIN_CM = 1.5
LEAVE_GAIN_CM = 10.0
LEAVE_LOOK_CM = 45.0
LEAVE_MARGIN_CM = 5.0
# The pressing test: the robot moved less than DEFICIT_RATIO of what the commands of the window
# should have moved it (its path, and its turn as the arc of the far corner, 14.1 cm from a pivot
# wheel), over DEFICIT_CYCLES own poses, each command taken DEFICIT_SHIFT cycles before the pose
# step it shows in (the pose's 0.26 s age and the motors' start). It catches what the stall test
# (0.7 s without any motion) lets through: a chassis rubbing along a block it met in a blind
# sector, or a pivot grinding a corner round.
# moves that do not undo each other (a pivot one way then the other barely moves the chassis);
# ROLL then ROLL2 both turn the chassis right, so a follow alternating them is one held move too
STEADY_GROUPS = ({State.STRAIGHT, State.ROLL}, {State.HOLD}, {State.ROLL2}, {State.ROLL, State.ROLL2})
DEFICIT_CYCLES = 2
DEFICIT_SHIFT = 3
DEFICIT_RATIO = 0.4
DEFICIT_MIN_CM = 5.0
REVERSAL_CYCLES = 2             # a pivot the other way first: the PID takes ~0.3 s to reverse the wheels
CORNER_ARC_CM_PER_DEG = 14.1 * math.pi / 180
LOOP_CM = 15.0
LOOP_PATH_CM = 60.0
# The wheel test: each wheel's travel between two own poses (from the pose step: the centre's path
# along the heading, and the turn times the wheel's 5.75 cm arm) against what the commands of
# WHEEL_LAG_WEIGHTS cycles before should have made it travel, on the robot's own wheel table. The
# weights are a least-squares fit of the observed wheel travel to the commands 0-8 cycles back
# (non-negative; 14 layouts of the six families in truth mode under the lab's timing, 6,184 pose
# steps without contact, twin profile with the follow: 4-6 cycles back, the pose's 0.26 s age, the
# PID's 0.1 s sample and the motor's 0.12 s constant; the other weights fit to under 0.01, and the
# three sum to 0.97). It fires when over the last WHEEL_WINDOW pose steps that bring news one wheel
# should have travelled at least WHEEL_MIN_CM and travelled under WHEEL_RATIO of it. A step that
# brings none (the same pose again: under the lab's timing two fixes can come from one frame's
# neighbourhood, then none for 0.2-0.3 s) is skipped, at most WHEEL_STALE_STEPS of them; a robot
# that does not move at all is the stall test's. Unlike the pressing test it needs no held move: it
# catches a chassis rubbing along a face, or pressed on a corner, while the follow alternates its
# moves, and a STRAIGHT whose chassis a face turns (one wheel held back). The window, the floor and
# the ratio were chosen on the pose logs of 100 layouts of five families (gap, pocket, across,
# corridor, clutter; 0-19 each) run without the test: the largest ratio at which it fired in no
# cycle without a contact in the 0.8 s before (docs/design/escape.md has the other settings tried).
WHEEL_LAG_WEIGHTS = ((4, 0.27), (5, 0.49), (6, 0.21))
WHEEL_WINDOW = 3
WHEEL_STALE_STEPS = 3
WHEEL_MIN_CM = 6.0
WHEEL_RATIO = 0.4
WHEEL_CM_PER_BYTE = _wheel_motion(1, 1)[0] * CYCLE_S      # cm a wheel travels in one cycle per speed byte
# A step of the own pose that no wheel table drives between two fixes (STRAIGHT's 29.8 cm/s and a
# pivot's 111 deg/s are 3 cm and 11 deg a 0.1 s cycle; this is three cycles of either and more): the
# fixes stopped in between (the robot was out of the camera's view) or one is off. The pose history
# and the tests' track start again from it: the step is the localisation's, not the wheels'.
POSE_GAP_CM = 10.0
POSE_GAP_DEG = 45.0
HALT_CYCLES = 20
REFRESH_CYCLES = 5              # after this many blocked cycles in a row, the memory round the chassis ...
REFRESH_CM = 25.0               # ... (this far from the centre) is read afresh, at most REFRESHES times
REFRESHES = 3


def _wrap(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def pose_gap(a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    """Whether own pose ``b`` follows ``a`` by more than the wheels drive between two fixes (POSE_GAP_*)."""
    return math.hypot(b[0] - a[0], b[1] - a[1]) > POSE_GAP_CM or abs(_wrap(b[2] - a[2])) > POSE_GAP_DEG


def to_robot(pose: tuple[float, float, float], p: tuple[float, float]) -> tuple[float, float]:
    """A floor point (firmware cm) in the robot frame of ``pose`` (x cm, y cm, theta deg): (f, r)."""
    th = math.radians(pose[2])
    c, s = math.cos(th), math.sin(th)
    dx, dy = p[0] - pose[0], p[1] - pose[1]
    return dx * c + dy * s, -dx * s + dy * c


def beam_point(pose: tuple[float, float, float], i: int, d_cm: float) -> tuple[float, float, float]:
    """Sensor ``i``'s beam ``d_cm`` from its mount, from ``pose`` (firmware cm, deg): the floor point
    (x, y) and the beam's bearing (rad)."""
    th = math.radians(pose[2])
    c, s = math.cos(th), math.sin(th)
    (mf, mr), a = SENSOR_MOUNT_CM[i], th + math.radians(SENSOR_FACING_DEG[i])
    return pose[0] + mf * c - mr * s + d_cm * math.cos(a), pose[1] + mf * s + mr * c + d_cm * math.sin(a), a


def sensor_points(pose: tuple[float, float, float], ir: tuple[int, ...]) -> list[tuple[float, float] | None]:
    """Per sensor S1..S5, the floor point (firmware cm) it reads from ``pose``, None for nothing in range."""
    return [None if b >= IR_NOTHING else beam_point(pose, i, b / IR_BYTES_PER_CM)[:2] for i, b in enumerate(ir)]


def ir_points(pose: tuple[float, float, float], ir: tuple[int, ...],
              which: tuple[int, ...] = (0, 1, 2, 3, 4)) -> list[tuple[float, float]]:
    """Floor points (firmware cm) of the sensors in ``which`` that read something in range, from ``pose``."""
    return [beam_point(pose, i, ir[i] / IR_BYTES_PER_CM)[:2] for i in which if ir[i] < IR_NOTHING]


def measured(ir: tuple[int, ...]) -> tuple[int, ...]:
    """The IR bytes as the escape reads them: one not yet measured (IR_UNMEASURED) reads nothing."""
    return ir if IR_UNMEASURED not in ir else tuple(IR_NOTHING if b == IR_UNMEASURED else b for b in ir)


def _patch(pose: tuple[float, float, float], i: int, d: float, half: float) -> list[tuple[float, float]]:
    """The two floor points ``half`` cm to either side of sensor ``i``'s beam at ``d`` cm along it."""
    x, y, a = beam_point(pose, i, d)
    return [(x - k * half * math.sin(a), y + k * half * math.cos(a)) for k in (-1, 1)]


def _in_chassis(f: float, r: float, margin: float) -> bool:
    return abs(f) <= HALF_LENGTH_CM + margin and abs(r) <= HALF_WIDTH_CM + margin


def swept(state: int, pts: list[tuple[float, float]], margin: float = SWEEP_MARGIN_CM,
          motion: dict[State, tuple[float, float]] | None = None) -> bool:
    """Whether ``state``'s motion from here (the next moments of it) sweeps a robot-frame point.

    HOLD pivots on the left wheel (r = -5.75) to the left, ROLL2 on the right one to the right,
    each checked over PIVOT_CHECK_DEG; ROLL turns right on ROLL_RADIUS_CM over ROLL_CHECK_DEG;
    STRAIGHT moves the front face AHEAD_CM (sides widened by SIDE_MARGIN_CM). That is A.1.2's
    table, the follow's; with ``motion`` (a wheel table's, :func:`motion_on`) each turn is about
    its own centre, v / omega to the side (``grp_radii``'s HOLD and ROLL2 are 15 cm arcs).
    """
    if state == State.STRAIGHT:
        return any(0.0 <= f <= HALF_LENGTH_CM + AHEAD_CM and abs(r) <= HALF_WIDTH_CM + SIDE_MARGIN_CM
                   for f, r in pts)
    if state == State.HOLD:
        centre, sign, span = (0.0, -WHEEL_R_CM), -1.0, PIVOT_CHECK_DEG
    elif state == State.ROLL2:
        centre, sign, span = (0.0, WHEEL_R_CM), 1.0, PIVOT_CHECK_DEG
    elif state == State.ROLL:
        centre, sign, span = (0.0, ROLL_RADIUS_CM), 1.0, ROLL_CHECK_DEG
    else:
        return False
    if motion is not None:
        v, om = motion[State(state)]
        centre, sign = (0.0, v / om), math.copysign(1.0, om)
    steps = max(1, int(span // 10))
    for k in range(steps + 1):
        a = math.radians(sign * span * k / steps)       # the chassis turned by a (+: to the right)
        c, s = math.cos(a), math.sin(a)
        for f, r in pts:
            # the point in the frame of the chassis turned by a about ``centre``
            df, dr = f - centre[0], r - centre[1]
            lf, lr = df * c + dr * s, -df * s + dr * c
            if _in_chassis(lf + centre[0], lr + centre[1], margin):
                return True
    return False


@dataclass
class Encounter:
    """One follow of one block: the side the edge is on, where it began."""

    side: int
    hit: tuple[float, float]
    hit_goal_cm: float
    path_cm: float = 0.0
    last: tuple[float, float] | None = None
    sides_tried: int = 1
    halted: int = 0
    refreshed: int = 0
    turning: int | None = None      # the pivot chosen while the way ahead is blocked


class EdgeFollow:
    """The follow's state on the TMote: the obstacle memory, the pose history, the encounter."""

    def __init__(self, memory_points: int = MEMORY_POINTS,
                 wheels: dict[int, tuple[int, int]] | None = None) -> None:
        self.memory_points = int(memory_points)
        # the wheel test's speed bytes (DXV, SXV) per state: the robot's Motor stub table (A.1.2's by default)
        self.wheels = dict(wheels if wheels is not None else WHEEL_TABLE)
        # each state's nominal motion on that table, for the pressing test and the pose prediction
        # (MOTION on A.1.2's; grp_radii's HOLD and ROLL2 are 15 cm arcs, not pivots)
        self.motion = motion_on(self.wheels)
        self.points: list[tuple[float, float]] = []
        self.poses: deque[tuple[float, float, float]] = deque(maxlen=POSE_LAG_CYCLES + 1)
        self.last_bytes: tuple[int, ...] | None = None
        self.encounter: Encounter | None = None
        self.gave_up = False
        self.gave_up_reason = ""
        self.commands: deque[int] = deque(maxlen=len(PREDICT_WEIGHTS))   # newest last
        # entries: [pose, command], as long as the pressing test's window (its tail) or the wheel test's
        # (WHEEL_WINDOW pose steps, WHEEL_STALE_STEPS skipped, the commands up to the largest lag before them)
        self.track: deque[list] = deque(maxlen=max(DEFICIT_CYCLES + DEFICIT_SHIFT + 1 + REVERSAL_CYCLES + 1,
                                                   WHEEL_WINDOW + WHEEL_STALE_STEPS + WHEEL_LAG_WEIGHTS[-1][0] + 1))

    def reset(self) -> None:
        self.points.clear()
        self.poses.clear()
        self.commands.clear()
        self.track.clear()
        self.last_bytes = None
        self.encounter = None
        self.gave_up = False
        self.gave_up_reason = ""

    # --- what the COAC sees --------------------------------------------------------------------
    def commanded(self, state: int) -> None:
        """The state this cycle sent to the motors (whoever decided it): for the pose prediction."""
        self.commands.append(int(state))
        if self.track:
            self.track[-1][1] = int(state)

    def pressing(self) -> bool:
        """The pressing test (DEFICIT_*): one held move (a run of commands in one of STEADY_GROUPS,
        the longest the last command is in) long enough for the window's pose steps to show it
        (DEFICIT_SHIFT more cycles, and REVERSAL_CYCLES more after the opposite pivot), and the
        chassis moved under DEFICIT_RATIO of what it should have."""
        tr = list(self.track)
        cmds = [c for _, c in tr]
        if cmds and cmds[-1] is None:          # this cycle's command is not sent yet
            cmds = cmds[:-1]
        if not cmds:
            return False
        def run_in(g: set) -> int:
            n = 0
            while n < len(cmds) and cmds[-1 - n] in g:
                n += 1
            return n

        groups = [g for g in STEADY_GROUPS if cmds[-1] in g]
        group = max(groups, key=run_in, default=None)     # the longest held move the last command is in
        run = run_in(group) if group is not None else 0
        need = DEFICIT_CYCLES + DEFICIT_SHIFT + 1
        if run < len(cmds) and {cmds[-1 - run], cmds[-1]} == {State.HOLD, State.ROLL2}:
            need += REVERSAL_CYCLES
        if group is None or run < need or len(tr) < DEFICIT_CYCLES + DEFICIT_SHIFT + 1:
            return False
        expected = observed = 0.0
        for j in range(len(tr) - DEFICIT_CYCLES, len(tr)):
            state = tr[j - DEFICIT_SHIFT][1]
            v, om = self.motion[state]
            (x0, y0, t0), (x1, y1, t1) = tr[j - 1][0], tr[j][0]
            moved, turned = math.hypot(x1 - x0, y1 - y0), abs(_wrap(t1 - t0)) * CORNER_ARC_CM_PER_DEG
            if state == State.STRAIGHT:          # a slide that turns the chassis is not progress
                expected, observed = expected + v * CYCLE_S, observed + moved
            elif min(self.wheels[state]) > 0:    # both wheels turn (ROLL; grp_radii's HOLD, ROLL2): an arc
                expected += v * CYCLE_S + abs(math.degrees(om * CYCLE_S)) * CORNER_ARC_CM_PER_DEG
                observed += moved + turned
            else:                                # a pivot's centre moves little: its turn is the motion
                expected += abs(math.degrees(om * CYCLE_S)) * CORNER_ARC_CM_PER_DEG
                observed += turned
        return expected >= DEFICIT_MIN_CM and observed < DEFICIT_RATIO * expected

    def pressed(self) -> bool:
        """The pressing test or the wheel test: the pose does not follow the commands."""
        return self.pressing() or self.wheels_behind()

    def wheels_behind(self) -> bool:
        """The wheel test (WHEEL_*): over the last WHEEL_WINDOW own pose steps that bring news, a wheel
        that the commands WHEEL_LAG_WEIGHTS cycles before each step should have driven at least
        WHEEL_MIN_CM forward travelled under WHEEL_RATIO of that."""
        tr = self.track
        lag = WHEEL_LAG_WEIGHTS[-1][0]
        steps: list[int] = []
        j = len(tr) - 1
        while len(steps) < WHEEL_WINDOW and j >= len(tr) - WHEEL_WINDOW - WHEEL_STALE_STEPS:
            # a span with the goal in it is not judged: the lags were fitted on runs that end on their
            # goal, and a stop there brakes the wheels the lagged commands still count as driving
            if j - lag < 0 or any(tr[q][1] is None or tr[q][1] == State.GOAL_REACHED for q in range(j - lag, j)):
                return False
            if tr[j][0] != tr[j - 1][0]:
                steps.append(j)
            j -= 1
        if len(steps) < WHEEL_WINDOW:
            return False
        expected, observed = [0.0, 0.0], [0.0, 0.0]         # right (DX), left (SX)
        for j in steps:
            (x0, y0, t0), (x1, y1, t1) = tr[j - 1][0], tr[j][0]
            h = math.radians(t0)
            along = (x1 - x0) * math.cos(h) + (y1 - y0) * math.sin(h)
            arc = math.radians(_wrap(t1 - t0)) * WHEEL_R_CM      # + = a right turn: the left wheel ahead
            observed[0] += along - arc
            observed[1] += along + arc
            for k, w in WHEEL_LAG_WEIGHTS:
                dx, sx = wheel_bytes(tr[j - k][1], self.wheels)
                expected[0] += w * dx * WHEEL_CM_PER_BYTE
                expected[1] += w * sx * WHEEL_CM_PER_BYTE
        return any(e >= WHEEL_MIN_CM and o < WHEEL_RATIO * e for e, o in zip(expected, observed))

    def predict(self, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """The own pose carried forward by the recent commands (PREDICT_WEIGHTS, oldest first)."""
        x, y, th = pose
        a = math.radians(th)
        recent = list(self.commands)[::-1]                 # newest first, as the weights
        for w, state in reversed(list(zip(PREDICT_WEIGHTS, recent))):
            v, om = self.motion.get(state, (0.0, 0.0))
            dt = w * CYCLE_S
            if abs(om) < 1e-9:
                x, y = x + v * dt * math.cos(a), y + v * dt * math.sin(a)
            else:
                b = a + om * dt
                x, y = x + v / om * (math.sin(b) - math.sin(a)), y - v / om * (math.cos(b) - math.cos(a))
                a = b
        return x, y, math.degrees(a) % 360.0

    def observe(self, pose: tuple[float, float, float], ir: tuple[int, ...],
                on_robot: Callable[[tuple[float, float]], bool] = lambda p: False) -> None:
        """One cycle's own pose and IR bytes: the pose history and the obstacle memory."""
        if self.poses and pose_gap(self.poses[-1], pose):
            self.poses.clear()        # no byte is placed from, and no test judges, a pose before the gap
            self.track.clear()
        self.poses.append(pose)
        self.track.append([pose, None])
        changed = tuple(i for i in range(5) if ir[i] < RECORD_MAX
                        and (self.last_bytes is None or ir[i] != self.last_bytes[i]))
        self.last_bytes = tuple(ir)
        found = []
        for i in changed:
            found += ir_points(self.poses[0], ir, (i,))
            if i in PATCH_BEAMS and found:
                # a front or corner beam sees a surface whose slant one ray cannot tell: remember it
                # as a patch across the beam (a slanted face reaches toward the chassis beside the ray)
                found += _patch(self.poses[0], i, ir[i] / IR_BYTES_PER_CM, PATCH_CM)
        for p in found:
            f, r = to_robot(self.poses[0], p)
            if _in_chassis(f, r, 0.0):     # a point there cannot be a block (the COAC reads a byte not
                continue                   # yet measured, which would put one at the mount, as nothing)
            if on_robot(p) or any(math.hypot(p[0] - q[0], p[1] - q[1]) < MERGE_CM for q in self.points):
                continue
            self.points.append(p)
        del self.points[:-self.memory_points]

    def local(self, pose: tuple[float, float, float], look: float = LOOK_CM) -> list[tuple[float, float]]:
        """Remembered points within ``look`` of the centre, in the robot frame."""
        out = []
        for p in self.points:
            f, r = to_robot(pose, p)
            if f * f + r * r <= look * look:
                out.append((f, r))
        return out

    def straight_clear(self, pose: tuple[float, float, float], ir: tuple[int, ...]) -> bool:
        """STRAIGHT is clear: S3 beyond the APF veto's 30 cm, and no point, remembered or read now,
        in the box AHEAD_CM ahead of the front face and SIDE_MARGIN_CM beside the chassis."""
        if ir[2] < STRAIGHT_FRONT:
            return False
        pose = self.predict(pose)
        pts = self.local(pose) + [to_robot(pose, p) for p in ir_points(pose, ir)]
        return not swept(State.STRAIGHT, pts)

    def sweeps_memory(self, pose: tuple[float, float, float], state: int) -> bool:
        """Whether ``state``, on the robot's own wheel table, sweeps a remembered point from the
        predicted pose: the COAC's check of the GRP's moves (``CoacBase.veto_grp_press``)."""
        pose = self.predict(pose)
        return swept(state, self.local(pose), SWEEP_MARGIN_CM, self.motion)

    # --- the follow ----------------------------------------------------------------------------
    def move_clear(self, pose: tuple[float, float, float], state: int, ir: tuple[int, ...]) -> bool:
        """Whether the APF's ``state`` is clear of what the memory holds and the bytes read now:
        STRAIGHT by :meth:`straight_clear`, a turn if it sweeps no point within ENTER_MARGIN_CM
        (and, for ROLL, S3 beyond FRONT_NEAR). Where it is not, the follow begins, while both
        pivots can still turn (no move of A.1.2's table reverses)."""
        if state == State.STRAIGHT:
            return self.straight_clear(pose, ir)
        pose = self.predict(pose)
        pts = self.local(pose) + [to_robot(pose, p) for p in ir_points(pose, ir)]
        if state == State.ROLL and ir[2] < FRONT_NEAR:
            return False
        return not swept(state, pts, ENTER_MARGIN_CM)

    def start(self, pose: tuple[float, float, float], goal: tuple[float, float], ir: tuple[int, ...]) -> None:
        """Begin following, the edge on the side of the nearest point ahead of the axle (read now or
        remembered): on the right when it is dead ahead or on the right (§2.2's way round), on the left
        when it is on the left (keeping it on the right would turn the chassis across it)."""
        pose = self.predict(pose)
        dg = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        pts = self.local(pose) + [to_robot(pose, p) for p in ir_points(pose, ir)]
        ahead = [(f, r) for f, r in pts if f >= 0.0]
        side = RIGHT
        if ahead:
            f, r = min(ahead, key=lambda q: q[0] * q[0] + q[1] * q[1])
            side = LEFT if r < -HALF_WIDTH_CM / 2 else RIGHT
        self.encounter = Encounter(side, (pose[0], pose[1]), dg, sides_tried=1)

    def step(self, pose: tuple[float, float, float], goal: tuple[float, float], ir: tuple[int, ...]) -> int | None:
        """One cycle of the follow: the state to drive, or None when it hands back to the APF."""
        enc = self.encounter
        if enc is None:
            return None
        pose = self.predict(pose)
        x, y, _ = pose
        if enc.last is not None:
            enc.path_cm += math.hypot(x - enc.last[0], y - enc.last[1])
        enc.last = (x, y)
        if self.may_leave(pose, goal):
            self.encounter = None
            return None
        if enc.path_cm >= LOOP_PATH_CM and math.hypot(x - enc.hit[0], y - enc.hit[1]) < LOOP_CM:
            if enc.sides_tried >= 2:
                self.encounter, self.gave_up = None, True
                self.gave_up_reason = "loop"
                return int(State.HALT)
            enc.side, enc.sides_tried, enc.path_cm = -enc.side, 2, 0.0
        cmd = self.command(pose, ir)
        enc.halted = enc.halted + 1 if cmd == State.HALT else 0
        if enc.halted and enc.halted % REFRESH_CYCLES == 0 and enc.refreshed < REFRESHES:
            # every move blocked while standing still: forget what the memory holds round the chassis
            # (a point placed from a byte measured mid-turn can sit where nothing is); the bytes read
            # standing still, pose and all, put back what is there
            enc.refreshed += 1
            self.points = [p for p in self.points if math.hypot(*to_robot(pose, p)) > REFRESH_CM]
        if enc.halted >= HALT_CYCLES:
            self.encounter, self.gave_up = None, True
            self.gave_up_reason = "blocked"
        return cmd

    def may_leave(self, pose: tuple[float, float, float], goal: tuple[float, float]) -> bool:
        """Bug2's leave test: LEAVE_GAIN_CM closer than where the follow began, and no remembered
        point in the chassis' corridor toward the goal (LEAVE_LOOK_CM of it)."""
        enc = self.encounter
        dg = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        if enc is None or dg > enc.hit_goal_cm - LEAVE_GAIN_CM:
            return False
        look = min(dg, LEAVE_LOOK_CM)
        to_goal = (pose[0], pose[1], math.degrees(math.atan2(goal[1] - pose[1], goal[0] - pose[0])))
        for p in self.points:
            f, r = to_robot(to_goal, p)
            if -HALF_LENGTH_CM <= f <= look and abs(r) <= HALF_WIDTH_CM + LEAVE_MARGIN_CM:
                return False
        return True

    def free_length(self, pts: list[tuple[float, float]], heading: float, half_width: float) -> float:
        """How far (cm, from the centre, up to LOOK_CM) the chassis' corridor of ``half_width`` along
        ``heading`` (deg from the current heading, + = right) runs before a remembered point."""
        a = math.radians(heading)
        c, s = math.cos(a), math.sin(a)
        best = LOOK_CM
        for f, r in pts:
            fa, ra = f * c + r * s, -f * s + r * c       # the point in the frame turned by ``heading``
            if fa >= 0.0 and abs(ra) <= half_width and fa < best:
                best = fa
        return best

    def heading_error(self, pts: list[tuple[float, float]]) -> float:
        """Where to head, relative to the heading (deg, + = right): scanning from facing the nearest
        point on the edge's side (or LOST_TURN_DEG toward it when that side is empty) to the other
        side, the first heading whose corridor is free for FREE_CM with WIDE_CLEARANCE_CM beside the
        chassis if it lies within WIDE_WITHIN_DEG of the first free with NARROW_CLEARANCE_CM, else the
        middle of the narrow headings; with none free, the one that runs freest."""
        side = self.encounter.side
        # the edge: points on the edge's side, and those ahead within the chassis' width
        edge = [(f, r) for f, r in pts if side * r >= 0.0 or (f > 0.0 and abs(r) <= HALF_WIDTH_CM)]
        if edge:      # never turn past facing the nearest point on the edge's side
            f, r = min(edge, key=lambda q: q[0] * q[0] + q[1] * q[1])
            start = min(SCAN_FROM_DEG, side * math.degrees(math.atan2(r, f)))
        else:         # the edge's side is empty (a convex corner passed): turn toward it, gently
            start = LOST_TURN_DEG
        headings = [side * (start - k * SCAN_STEP_DEG) for k in range(int((start + 180.0) // SCAN_STEP_DEG) + 1)]
        wide = narrow = None
        best, best_len = 0.0, -1.0
        for h in headings:
            if narrow is None:
                length = self.free_length(pts, h, HALF_WIDTH_CM + NARROW_CLEARANCE_CM)
                if length >= FREE_CM:
                    narrow = h
                elif length > best_len:
                    best, best_len = h, length
            if narrow is not None and self.free_length(pts, h, HALF_WIDTH_CM + WIDE_CLEARANCE_CM) >= FREE_CM:
                wide = h
                break
        if narrow is None:
            return _wrap(best)          # nothing free: the heading that runs freest
        if wide is not None and side * (narrow - wide) <= WIDE_WITHIN_DEG:
            return _wrap(wide)          # a comfortable heading near the hugging one
        # hugging the edge takes a narrow way (a gap, a corridor): down its middle, the headings free
        # with the narrow corridor from the first on; hugging one side of it would bring the chassis
        # within the GP2D12's fold-back of that wall, where a nearer wall reads farther
        # (the narrow headings end where open floor begins: a wide one)
        k = headings.index(narrow)
        run = [narrow]
        for h in headings[k + 1:]:
            if (self.free_length(pts, h, HALF_WIDTH_CM + NARROW_CLEARANCE_CM) < FREE_CM
                    or self.free_length(pts, h, HALF_WIDTH_CM + WIDE_CLEARANCE_CM) >= FREE_CM):
                break
            run.append(h)
        return _wrap((run[0] + run[-1]) / 2)

    def _blocked(self, state: int, pts: list[tuple[float, float]], ir: tuple[int, ...]) -> bool:
        if swept(state, pts):
            return True
        # S3's byte, however old, blocks any move that carries the front face forward
        return ir[2] < FRONT_NEAR and state in (State.STRAIGHT, State.ROLL)

    def command(self, pose: tuple[float, float, float], ir: tuple[int, ...]) -> int:
        """The follow's state for this cycle (the rules in the module docstring)."""
        pts = self.local(pose)
        e = self.heading_error(pts)
        right = State.ROLL if e < PIVOT_RIGHT_DEG else State.ROLL2
        side = self.encounter.side
        if not self._blocked(State.STRAIGHT, pts, ir):
            self.encounter.turning = None
        own, other = (ir[0], ir[4]) if side == RIGHT else (ir[4], ir[0])
        near = own < SIDE_NEAR and other >= SIDE_OPEN      # not between two walls (a corridor)
        if near:
            # the edge's side beam reads at the GP2D12's peak, where a nearer edge reads the same: turn away
            want = [State.HOLD, State.HALT] if side == RIGHT else [State.ROLL2, State.HALT]
        elif self._blocked(State.STRAIGHT, pts, ir):
            # the way ahead is blocked: turn on the spot toward where the heading should go, and keep
            # turning that way until the way is clear (a pivot one way then the other only dithers)
            if self.encounter.turning is None:
                self.encounter.turning = int(State.ROLL2 if e > 0 else State.HOLD)
            want = [self.encounter.turning]           # blocked, it halts: the memory's refresh may free it
        elif abs(e) <= DEADBAND_DEG:
            want = [State.STRAIGHT]
        elif e > 0:
            want = [right, State.STRAIGHT]
        else:
            want = [State.HOLD, State.STRAIGHT]
        for state in want:
            if state == State.HALT or not self._blocked(state, pts, ir):
                return int(state)
        return int(State.HALT)
