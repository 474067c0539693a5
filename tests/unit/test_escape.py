"""The APF's escape, ``[policy] apf_escape = "follow_edge"`` (tmote/escape.py), piece by piece.

The geometry on hand-placed points, the obstacle memory and the pose prediction on hand-made
poses and bytes, and the COAC on recording I2C slaves (as tests/unit/test_coac.py), without physics;
then a band in truth mode: three family layouts (validation.family_layout), two seeds each, where
the twin profile arrives without a visible push and the veto alone halts.
"""

from __future__ import annotations

import math

import pytest

from rain_twin.tmote import escape as E
from rain_twin.apps.run import run_layout
from rain_twin.tmote.coac import CoacStub
from rain_twin.hardware.i2c import I2CBus
from rain_twin.core.protocol import ApfReply, I2CAddress, Localization, MsgType, State
from rain_twin.sim.contiki import ProcessClock

from fakes import Recorder

FAR = E.IR_NOTHING


def byte(cm: float) -> int:
    return int(cm * E.IR_BYTES_PER_CM)


def robot_at(robot_id: int, cx: int, cy: int) -> bytes:
    """The visual server's status datagram of a robot at pixel (cx, cy) heading 0, its disc centre there too."""
    return Localization(robot_id, MsgType.STATUS, cx, cy, 0, cx, cy).encode()


# --- geometry ----------------------------------------------------------------------------------
def test_a_pivot_sweeps_the_front_but_not_the_side_it_turns_away_from():
    # HOLD pivots on the left wheel to the left: the front-right corner swings forward and left,
    # the right face slides forward along itself (r + = right)
    ahead_of_front_right = (E.HALF_LENGTH_CM + 3.0, 4.0)
    beside_right_face = (0.0, E.HALF_WIDTH_CM + 4.0)
    assert E.swept(State.HOLD, [ahead_of_front_right])
    assert not E.swept(State.HOLD, [beside_right_face])
    # ROLL2 is the mirror image
    assert E.swept(State.ROLL2, [(E.HALF_LENGTH_CM + 3.0, -4.0)])
    assert not E.swept(State.ROLL2, [(0.0, -E.HALF_WIDTH_CM - 4.0)])
    # STRAIGHT: the box ahead of the front face, the chassis' width and a margin
    assert E.swept(State.STRAIGHT, [(E.HALF_LENGTH_CM + E.AHEAD_CM - 1.0, 0.0)])
    assert not E.swept(State.STRAIGHT, [(E.HALF_LENGTH_CM + E.AHEAD_CM + 1.0, 0.0)])
    assert not E.swept(State.STRAIGHT, [(10.0, E.HALF_WIDTH_CM + E.SIDE_MARGIN_CM + 1.0)])
    assert not E.swept(State.HALT, [(8.0, 0.0)])


def test_a_turn_on_the_robots_own_table_sweeps_about_its_own_centre():
    """grp_radii's HOLD is a 15 cm arc to the left, not A.1.2's pivot on the left wheel: the chassis
    runs forward into a point ahead of its front-left corner, which the pivot does not reach; the
    pivot sweeps a point beside the left face that the arc leaves (r - = left)."""
    from rain_twin.tmote.motor_stub import GRP_RADII_TABLE
    arcs = E.motion_on(GRP_RADII_TABLE)
    ahead_left, beside_left = (9.0, -9.0), (3.0, -9.0)
    assert E.swept(State.HOLD, [ahead_left], motion=arcs) and not E.swept(State.HOLD, [ahead_left])
    assert E.swept(State.HOLD, [beside_left]) and not E.swept(State.HOLD, [beside_left], motion=arcs)
    # on A.1.2's own table the motion gives the pivots' centres: the same answers as without it
    for state, pt in ((State.HOLD, (E.HALF_LENGTH_CM + 3.0, 4.0)), (State.ROLL2, (E.HALF_LENGTH_CM + 3.0, -4.0)),
                      (State.ROLL, (E.HALF_LENGTH_CM + 2.0, 3.0)), (State.HOLD, (0.0, E.HALF_WIDTH_CM + 4.0))):
        assert E.swept(state, [pt], motion=E.MOTION) is E.swept(state, [pt])


def test_to_robot_puts_the_physical_right_at_plus_r_in_the_mirrored_firmware_frame():
    # heading 0 fw = +X; the firmware frame's +Y is down (south), the right of a robot heading east
    assert E.to_robot((100.0, 100.0, 0.0), (110.0, 100.0)) == pytest.approx((10.0, 0.0))
    assert E.to_robot((100.0, 100.0, 0.0), (100.0, 110.0)) == pytest.approx((0.0, 10.0))
    assert E.to_robot((100.0, 100.0, 90.0), (100.0, 110.0)) == pytest.approx((10.0, 0.0), abs=1e-9)


def test_ir_points_place_each_beam_from_its_mount():
    pose = (100.0, 100.0, 0.0)
    (p,) = E.ir_points(pose, (FAR, FAR, byte(20.0), FAR, FAR))
    assert E.to_robot(pose, p) == pytest.approx((E.HALF_LENGTH_CM + 20.0, 0.0), abs=0.2)
    (p,) = E.ir_points(pose, (byte(10.0), FAR, FAR, FAR, FAR))
    assert E.to_robot(pose, p) == pytest.approx((0.0, E.HALF_WIDTH_CM + 10.0), abs=0.2)   # S1: right


# --- memory and prediction ---------------------------------------------------------------------
def test_memory_keeps_a_changed_byte_from_the_previous_pose_and_not_an_unchanged_one():
    e = E.EdgeFollow()
    ir = (FAR, FAR, byte(20.0), FAR, FAR)
    e.observe((100.0, 100.0, 0.0), ir)
    # a front beam's point is kept with a patch across the beam (PATCH_CM either side): 3 points
    assert 2 in E.PATCH_BEAMS and len(e.points) == 3
    (f0, r0), (f1, r1), (f2, r2) = (E.to_robot((100.0, 100.0, 0.0), q) for q in e.points)
    assert (f0, r0) == pytest.approx((E.HALF_LENGTH_CM + 20.0, 0.0), abs=0.3)
    assert sorted((r1, r2)) == pytest.approx([-E.PATCH_CM, E.PATCH_CM], abs=0.01)
    e.observe((110.0, 100.0, 0.0), ir)          # the same byte: not measured again
    assert len(e.points) == 3
    e.observe((120.0, 100.0, 0.0), (FAR, FAR, byte(15.0), FAR, FAR))
    # the new byte is placed from the pose one cycle before (POSE_LAG_CYCLES = 1)
    assert E.POSE_LAG_CYCLES == 1 and len(e.points) == 6
    assert e.points[3][0] == pytest.approx(110.0 + E.HALF_LENGTH_CM + 15.0, abs=0.3)
    # a far byte (beyond RECORD_MAX) and a point on another robot are not kept
    e.observe((120.0, 100.0, 0.0), (FAR, FAR, E.RECORD_MAX, FAR, FAR))
    e.observe((120.0, 100.0, 0.0), (FAR, FAR, byte(12.0), FAR, FAR), on_robot=lambda p: True)
    assert len(e.points) == 6



def test_the_memory_keeps_no_point_inside_the_own_chassis():
    """A byte the round robin has not measured yet reads 0 (under lockstep the first COAC cycle can
    read one): its point lies at the sensor's mount, on the chassis, and is no block."""
    e = E.EdgeFollow()
    e.observe((100.0, 100.0, 0.0), (FAR, FAR, FAR, FAR, 0))
    assert e.points == []
    e.observe((100.0, 100.0, 0.0), (FAR, FAR, FAR, FAR, byte(10.0)))     # S5 measures a block 10 cm off
    assert len(e.points) == 1

def test_the_prediction_carries_the_pose_forward_by_the_commands_not_yet_seen():
    e = E.EdgeFollow()
    assert e.predict((100.0, 100.0, 0.0)) == (100.0, 100.0, 0.0)
    for _ in range(4):
        e.commanded(State.HOLD)                  # a left pivot: the firmware heading decreases
    _, _, th = e.predict((100.0, 100.0, 0.0))
    turn = math.degrees(E.MOTION[State.HOLD][1] * E.CYCLE_S) * sum(E.PREDICT_WEIGHTS)
    assert th == pytest.approx(turn % 360.0)
    assert turn < -20.0
    e = E.EdgeFollow()
    for _ in range(4):
        e.commanded(State.STRAIGHT)
    x, y, th = e.predict((100.0, 100.0, 0.0))
    assert (y, th) == (100.0, 0.0) and x == pytest.approx(100.0 + 29.8 * E.CYCLE_S * sum(E.PREDICT_WEIGHTS), rel=0.01)


# --- the follow --------------------------------------------------------------------------------
def _follow(points_robot, side=E.RIGHT, pose=(100.0, 100.0, 0.0)):
    e = E.EdgeFollow()
    e.points = [(pose[0] + f, pose[1] + r) for f, r in points_robot]     # heading 0: (f, r) = (dx, dy)
    e.encounter = E.Encounter(side, (pose[0], pose[1]), 200.0)
    return e, pose


def _wall(r: float, f0: float = -20.0, f1: float = 40.0, step: float = 3.0):
    return [(f0 + k * step, r) for k in range(int((f1 - f0) / step) + 1)]


def test_along_a_wall_on_the_right_the_follow_goes_straight():
    e, pose = _follow(_wall(E.HALF_WIDTH_CM + E.WIDE_CLEARANCE_CM + 2.0))
    assert e.command(pose, (FAR,) * 5) == State.STRAIGHT


def test_a_wall_across_the_way_turns_the_right_follower_left_on_the_spot():
    e, pose = _follow([(E.HALF_LENGTH_CM + 12.0, r) for r in range(-30, 31, 3)])
    assert e.command(pose, (FAR,) * 5) == State.HOLD
    e, pose = _follow([(E.HALF_LENGTH_CM + 12.0, r) for r in range(-30, 31, 3)], side=E.LEFT)
    assert e.command(pose, (FAR,) * 5) == State.ROLL2


def test_past_a_convex_corner_the_follow_turns_round_it():
    corner = [(-12.0 - 3.0 * k, E.HALF_WIDTH_CM + 9.0) for k in range(6)]     # the edge ends behind
    e, pose = _follow(corner)
    assert e.command(pose, (FAR,) * 5) in (State.ROLL, State.ROLL2)


def test_no_move_into_a_point_the_memory_holds():
    # a point just ahead of the front face, dead ahead: every move sweeps it
    e, pose = _follow([(E.HALF_LENGTH_CM + 2.0, 0.0), (E.HALF_LENGTH_CM + 2.0, 5.0),
                       (E.HALF_LENGTH_CM + 2.0, -5.0)])
    assert e.command(pose, (FAR,) * 5) == State.HALT


def test_leave_needs_progress_and_a_free_corridor_to_the_goal():
    e, pose = _follow([])
    e.encounter.hit_goal_cm = 100.0
    goal = (190.0, 100.0)                              # 90 cm ahead: 10 cm closer than the hit point
    assert e.may_leave(pose, goal)
    e.encounter.hit_goal_cm = 95.0                    # only 5 cm closer
    assert not e.may_leave(pose, goal)
    e.encounter.hit_goal_cm = 100.0
    e.points = [(120.0, 103.0)]                        # a remembered point on the way
    assert not e.may_leave(pose, goal)


@pytest.mark.parametrize("pose, command, pressing", [
    pytest.param(lambda k: (100.0, 100.0, 0.0), lambda k: State.STRAIGHT, True, id="held_straight"),
    pytest.param(lambda k: (100.0 + 3.0 * k, 100.0, 0.0), lambda k: State.STRAIGHT, False,
                 id="moving_as_commanded"),
    pytest.param(lambda k: (100.0, 100.0, 0.0), lambda k: State.HOLD if k % 2 else State.ROLL2, False,
                 id="pivots_that_undo_each_other"),
    pytest.param(lambda k: (100.0, 100.0, 0.0), lambda k: State.ROLL if k % 3 == 2 else State.ROLL2, True,
                 id="both_turn_right_one_held_move"),
])
def test_pressing_fires_on_a_held_move_that_does_not_move_the_chassis(pose, command, pressing):
    """Cycle ``k`` sees the chassis at ``pose(k)`` after ``command(k)``, with nothing in range."""
    e = E.EdgeFollow()
    for k in range(E.DEFICIT_CYCLES + E.DEFICIT_SHIFT + 2):
        e.observe(pose(k), (FAR,) * 5)
        e.commanded(command(k))
    assert e.pressing() is pressing


def _wheel_run(step, command, wheels=None):
    """A follow fed WHEEL_WINDOW + the largest lag + 1 cycles: the pose moves by ``step(pose)`` a cycle."""
    e = E.EdgeFollow(wheels=wheels)
    pose = (100.0, 100.0, 0.0)
    for k in range(E.WHEEL_WINDOW + E.WHEEL_STALE_STEPS + E.WHEEL_LAG_WEIGHTS[-1][0] + 1):
        e.observe(pose, (FAR,) * 5)
        e.commanded(command(k))
        pose = step(pose)
    return e


def _straight(cm):
    return lambda p: (p[0] + cm * math.cos(math.radians(p[2])), p[1] + cm * math.sin(math.radians(p[2])), p[2])


def _turn(deg):
    return lambda p: (p[0], p[1], (p[2] + deg) % 360.0)


@pytest.mark.parametrize("step, command, behind", [
    pytest.param(_straight(2.9), lambda k: State.STRAIGHT, False, id="straight_as_commanded"),
    # the centre crawls and a face turns the chassis right 10 deg a cycle: the right wheel stands
    pytest.param(lambda p: _turn(10.0)(_straight(1.0)(p)), lambda k: State.STRAIGHT, True,
                 id="straight_turned_by_a_face"),
    # HOLD on A.1.2's table drives the right wheel alone: a left turn of 11 deg a cycle is the move
    pytest.param(_turn(-11.0), lambda k: State.HOLD, False, id="hold_pivots_as_commanded"),
    pytest.param(_straight(0.3), lambda k: State.HOLD, True, id="hold_that_does_not_turn"),
    # the follow's alternation, which the pressing test's held move never sees, the chassis creeping
    pytest.param(_straight(0.3), lambda k: (State.STRAIGHT, State.HOLD)[k % 2], True,
                 id="alternating_moves_creeping"),
    # the same pose again brings no news (two fixes near one frame, then none): the stall test's
    pytest.param(lambda p: p, lambda k: State.STRAIGHT, False, id="stale_poses_are_skipped"),
    pytest.param(_straight(0.3), lambda k: State.HALT, False, id="halted"),
])
def test_the_wheel_test_fires_where_a_wheel_lags_what_its_commands_drove(step, command, behind):
    e = _wheel_run(step, command)
    assert e.wheels_behind() is behind
    assert e.pressed() is (behind or e.pressing())



def test_the_wheel_test_does_not_judge_a_span_with_the_goal_in_it():
    """A robot that stopped on its goal and drives again (it coasted out of the goal test) has
    lagged commands that still count the drive before the stop: that span is not judged."""
    n = E.WHEEL_WINDOW + E.WHEEL_STALE_STEPS + E.WHEEL_LAG_WEIGHTS[-1][0] + 1
    assert _wheel_run(_straight(0.3), lambda k: State.STRAIGHT).wheels_behind()
    goal = _wheel_run(_straight(0.3), lambda k: State.GOAL_REACHED if k == n - 4 else State.STRAIGHT)
    assert not goal.wheels_behind()

def test_a_pose_step_no_wheel_drives_is_a_gap_in_the_fixes_not_a_lagging_wheel():
    """The robot left the camera's view and came back 12 cm behind, turned 49 deg (a 3-robot ring under
    lockstep): the wheel test, judging that one step against STRAIGHT, read a wheel travelling backwards.
    The pose history and the track start again from the new pose."""
    n = E.WHEEL_WINDOW + E.WHEEL_STALE_STEPS + E.WHEEL_LAG_WEIGHTS[-1][0] + 1
    e = E.EdgeFollow()
    pose = (100.0, 100.0, 335.0)
    for _ in range(n):
        e.observe(pose, (FAR,) * 5)
        e.commanded(State.STRAIGHT)
        pose = _straight(2.9)(pose)
    assert not e.wheels_behind()
    back = (pose[0] - 12.0, pose[1], 24.0)
    assert E.pose_gap(pose, back) and not E.pose_gap(pose, _straight(2.9)(pose))
    assert E.pose_gap(pose, (pose[0], pose[1], pose[2] + E.POSE_GAP_DEG + 1.0))
    e.observe(back, (FAR,) * 5)
    assert len(e.track) == 1 and list(e.poses) == [back]
    e.commanded(State.STRAIGHT)
    assert not e.wheels_behind() and not e.pressing()


def test_the_wheel_test_needs_a_full_window_and_reads_the_robots_wheel_table():
    e = _wheel_run(_straight(0.3), lambda k: State.STRAIGHT)
    assert e.wheels_behind()
    while len(e.track) >= E.WHEEL_WINDOW + E.WHEEL_LAG_WEIGHTS[-1][0]:
        e.track.popleft()
    assert not e.wheels_behind()            # too few cycles to judge
    from rain_twin.tmote.motor_stub import GRP_RADII_TABLE, WHEEL_TABLE
    assert E.EdgeFollow().wheels == WHEEL_TABLE
    rig = Rig(bytes((FAR,) * 5 + (State.STRAIGHT,)), apf_veto=True, apf_escape="follow_edge", wheel_table="grp_radii")
    assert rig.coac.edge.wheels == GRP_RADII_TABLE



def _arc_run(wheels, rate):
    """A follow fed a held HOLD on ``wheels``' table (None: A.1.2's), the chassis moving ``rate`` of
    that table's HOLD motion: its centre along the heading, its heading turned."""
    from rain_twin.tmote.motor_stub import GRP_RADII_TABLE
    v, om = E._wheel_motion(*GRP_RADII_TABLE[State.HOLD])      # the chassis follows grp_radii's arc
    e = E.EdgeFollow(wheels=wheels)
    x, y, th = 100.0, 100.0, 0.0
    for _ in range(E.DEFICIT_CYCLES + E.DEFICIT_SHIFT + 2):
        e.observe((x, y, th), (FAR,) * 5)
        e.commanded(State.HOLD)
        a = math.radians(th)
        x, y = x + rate * v * E.CYCLE_S * math.cos(a), y + rate * v * E.CYCLE_S * math.sin(a)
        th = (th + math.degrees(rate * om * E.CYCLE_S)) % 360.0
    return e


@pytest.mark.parametrize("rate, on_pivots, on_arcs", [
    (1.0, False, False),     # the arc as commanded
    (0.7, True, False),      # slowed to 70 %: A.1.2's pivot would have turned the chassis 2.6x as far
    (0.1, True, True),       # hardly moving: pressing on something under either table
])
def test_the_pressing_test_reads_the_robots_wheel_table(rate, on_pivots, on_arcs):
    """grp_radii's HOLD is a 15 cm arc at half the pivot's turn rate, its centre moving: judged on
    A.1.2's pivot (MOTION) a slowed arc looks pressed; on the robot's own table it does not."""
    from rain_twin.tmote.motor_stub import GRP_RADII_TABLE
    assert _arc_run(None, rate).pressing() is on_pivots
    assert _arc_run(GRP_RADII_TABLE, rate).pressing() is on_arcs
    assert E.EdgeFollow(wheels=GRP_RADII_TABLE).motion[State.HOLD] != E.MOTION[State.HOLD]
    assert E.EdgeFollow().motion == E.MOTION

# --- in the COAC -------------------------------------------------------------------------------
class Rig:
    def __init__(self, apf_answer: bytes, grp_answer: int = State.STRAIGHT, **kw):
        self.clock = ProcessClock()
        self.bus = I2CBus(self.clock)
        self.apf = Recorder(apf_answer)
        self.bus.attach(I2CAddress.APF, self.apf)
        self.bus.attach(I2CAddress.GRP, Recorder(bytes((grp_answer,))))
        self.bus.attach(I2CAddress.MOTOR, Recorder(b"\x05\x06\x07"))
        self.coac = CoacStub(self.bus, **kw)
        self.coac.construct(None)
        self.coac.COAC_initParam(1, 8)
        # robot 1 at pixel (200, 240) heading 0 (east), its goal 120 cm further east
        self.coac.COAC_robPositionInt(1, bytes.fromhex("01 01 00c8 00f0 0000 00c8 00a2"), 12)
        self.clock.run(self.coac.COAC_setGoalInt(bytes.fromhex("02 0258 00f0 0000 0258 00a2"), 10, 11))

    def cycle(self) -> int:
        return self.clock.run(self.coac.COAC_start())


def test_where_the_veto_halts_the_apf_the_escape_turns_away_and_follows():
    # the APF says STRAIGHT into a block 12 cm ahead that S2, S3 and S4 see: with apf_veto alone the
    # blocked STRAIGHT has no clear pivot (S3 below the pivots' 13 cm) and the COAC halts; with the
    # escape the COAC starts a follow (the edge on the right) and pivots away while it still can
    ir = bytes((FAR, byte(16.0), byte(14.0), byte(16.0), FAR))
    apf = ir + bytes((State.STRAIGHT,))
    assert ApfReply.decode(apf).state == State.STRAIGHT
    halted = Rig(apf, apf_veto=True)
    assert halted.cycle() == State.HALT
    rig = Rig(apf, apf_veto=True, apf_escape="follow_edge")
    cmd = rig.cycle()
    assert cmd in (State.HOLD, State.ROLL2)
    assert rig.coac.follow_state() in ("right", "left")
    assert rig.coac.last.follow == rig.coac.follow_state()



@pytest.mark.parametrize("away_cm, follows", [
    (60.0, True),        # another robot's disc centre this far beyond the points: they are a block
    (30.0, False),       # within the robot's reach widened by both poses' age: it may be that robot
    (10.0, False),       # on that robot's chassis (on_robot itself)
])
def test_the_follow_neither_remembers_nor_starts_on_what_another_robot_may_be(away_cm, follows):
    """ESCAPE_ROBOT_MARGIN_CM: a point seen within it of another robot's chassis is not remembered,
    and where it is all the beams see the COAC waits as the veto does instead of following it."""
    from rain_twin.core import units
    ir = bytes((FAR, byte(16.0), byte(14.0), byte(16.0), FAR))

    def cycle(**kw):
        rig = Rig(ir + bytes((State.STRAIGHT,)), apf_veto=True, **kw)
        pts = E.ir_points(rig.coac.own_pose_cm(), tuple(ir))
        fx = sum(p[0] for p in pts) / len(pts)
        fy = sum(p[1] for p in pts) / len(pts)
        cx, cy = round((fx + away_cm) * units.PX_PER_CM), round(fy * units.PX_PER_CM)     # ahead
        rig.coac.COAC_robPositionInt(2, robot_at(2, cx, cy), 12)
        rig.coac.mem.recognized |= 0b11
        seen = E.ir_points(rig.coac.own_pose_cm(), tuple(ir))
        if away_cm == 30.0:        # the margin is what tells: no point on the chassis, all within reach
            assert not any(rig.coac.on_robot(p) for p in seen) and all(rig.coac.maybe_robot(p) for p in seen)
        if away_cm == 10.0:
            assert all(rig.coac.on_robot(p) for p in seen)
        return rig, rig.cycle()

    rig, cmd = cycle(apf_escape="follow_edge")
    _, vetoed = cycle()
    if follows:
        assert cmd in (State.HOLD, State.ROLL2) and rig.coac.follow_state() in ("right", "left")
        assert rig.coac.edge.points
    else:
        assert cmd == vetoed and rig.coac.follow_state() == "off"      # the veto alone's command
        assert rig.coac.edge.points == []


def test_on_its_goal_a_follow_is_over():
    ir = bytes((FAR, byte(16.0), byte(14.0), byte(16.0), FAR))
    rig = Rig(ir + bytes((State.STRAIGHT,)), apf_veto=True, apf_escape="follow_edge")
    rig.cycle()
    assert rig.coac.follow_state() in ("right", "left")
    # robot 1 on its goal (pixel 600, 240; Rig's goal): GOAL_REACHED, and the encounter ends with it,
    # so that a robot which coasts out of the goal test does not drive on along the old edge
    rig.coac.COAC_robPositionInt(1, bytes.fromhex("01 01 0258 00f0 0000 0258 00a2"), 12)
    assert rig.cycle() == State.GOAL_REACHED
    assert rig.coac.follow_state() == "off"

@pytest.mark.parametrize("remembered, command", [
    (None, State.HOLD),                                   # nothing remembered: the GRP's HOLD
    ((E.HALF_LENGTH_CM + 3.0, 4.0), State.HALT),          # a block the pivot's front-right corner swings into
    ((0.0, E.HALF_WIDTH_CM + 4.0), State.HOLD),           # beside the face the pivot turns away from
])
def test_a_grp_move_that_sweeps_a_remembered_block_halts(remembered, command):
    """The GRP's moves see only A.1.1's byte thresholds: a block the memory holds beside or behind
    the beams (every byte reads nothing now) halts the GRP's move that would sweep it, for the cycle."""
    from rain_twin.core import units
    rig = Rig(bytes((FAR,) * 5 + (State.STRAIGHT,)), grp_answer=State.HOLD, apf_veto=True,
              apf_escape="follow_edge")
    # robot 2's disc 40 cm south of robot 1's: a neighbour (the GRP answers), beyond every IR point
    cx, cy = 200, 162 + round(40 * units.PX_PER_CM)
    rig.coac.COAC_robPositionInt(2, robot_at(2, cx, cy), 12)
    if remembered is not None:
        x, y, th = rig.coac.own_pose_cm()
        a = math.radians(th)
        f, r = remembered        # robot frame -> firmware floor (to_robot's inverse)
        rig.coac.edge.points.append((x + f * math.cos(a) - r * math.sin(a), y + f * math.sin(a) + r * math.cos(a)))
        assert E.to_robot((x, y, th), rig.coac.edge.points[0]) == pytest.approx(remembered)
    assert rig.cycle() == command
    assert rig.coac.last.grp_state == State.HOLD and rig.coac.mem.neighbours


def test_a_byte_not_yet_measured_is_no_block():
    """PSoC_APF's first round robin writes a 0 for a sensor not read yet; a COAC cycle that early (lockstep's
    first) must not place a block at the sensor's mount, nor start a follow round it."""
    assert E.measured((E.IR_UNMEASURED, byte(10.0), FAR, FAR, FAR)) == (FAR, byte(10.0), FAR, FAR, FAR)
    unmeasured = bytes((E.IR_UNMEASURED, E.IR_UNMEASURED, E.IR_UNMEASURED, E.IR_UNMEASURED, FAR))
    rig = Rig(unmeasured + bytes((State.STRAIGHT,)), apf_veto=True, apf_escape="follow_edge")
    rig.cycle()
    assert rig.coac.follow_state() == "off" and rig.coac.edge.points == []


@pytest.mark.parametrize("other_cm, held", [
    (40.0, False),       # its disc centre 40 cm off: its chassis may be the one pressing (the GRP's to answer)
    (80.0, True),        # beyond the reach of both chassis and both poses' age: something else presses
])
def test_a_grp_move_pressed_where_another_robot_may_touch_is_not_held_off(other_cm, held, monkeypatch):
    """CoacBase.robot_may_touch: with a robot whose chassis may touch this one, a GRP move that does not
    follow its commands is that robot's pressing, which the GRP answers; it is not held off for as long
    as the GRP answers it, as it is where no robot can be touching."""
    from rain_twin.core import units
    from rain_twin.tmote import coac as C
    rig = Rig(bytes((FAR,) * 5 + (State.STRAIGHT,)), grp_answer=State.HOLD, apf_veto=True,
              apf_escape="follow_edge", rs_px=300.0)        # a wide neighbourhood: the GRP answers either way
    x, y, _ = rig.coac.own_pose_cm()
    cx, cy = round(x * units.PX_PER_CM), round((y + other_cm) * units.PX_PER_CM)
    rig.coac.COAC_robPositionInt(2, robot_at(2, cx, cy), 12)
    assert rig.coac.robot_may_touch() is (other_cm * units.PX_PER_CM < C.ROBOT_BODY_PX
                                          + (C.CHASSIS_REACH_CM + C.ESCAPE_ROBOT_MARGIN_CM) * units.PX_PER_CM)
    monkeypatch.setattr(rig.coac.edge, "pressed", lambda: True)     # the chassis does not follow the HOLD
    assert rig.cycle() == (State.HALT if held else State.HOLD)
    monkeypatch.setattr(rig.coac.edge, "pressed", lambda: False)
    assert rig.cycle() == (State.HALT if held else State.HOLD)      # held: while the GRP answers HOLD


def test_the_escape_needs_the_veto_and_refuses_unknown_names():
    apf = bytes((FAR, byte(16.0), byte(14.0), byte(16.0), FAR, State.STRAIGHT))
    rig = Rig(apf, apf_veto=False, apf_escape="follow_edge")
    assert rig.cycle() == State.STRAIGHT               # no veto: the APF's state, as the C
    with pytest.raises(ValueError, match="apf_escape"):
        Rig(apf, apf_escape="bug3")


# --- on the obstacle families (truth mode, physics) --------------------------------------------
# Layouts of validation's families where the twin profile without the escape halts in front of the
# block (halted_clear / halted_touching) and the escape goes round it; two seeds each, so that one
# seed's timing is not the claim. docs/results/validation.md "Obstacles: both profiles" has the families.
ESCAPE_BAND = ("pocket_008", "across_001", "across_003")


@pytest.mark.system
@pytest.mark.parametrize("name", ESCAPE_BAND)
def test_the_escape_goes_round_where_the_veto_alone_halts(name, tmp_path):
    from dataclasses import replace

    from rain_twin.scenario import schema as scenario

    from rain_twin.analysis import validation as V
    from rain_twin.analysis.beams import PUSH_LIMIT_S

    family, index = name.rsplit("_", 1)
    d = V.family_layout(family, int(index))
    base = scenario.parse(d, d["name"]).with_policy(profile="twin", apf_escape="follow_edge")
    for k in range(2):
        sc = replace(base, seed=base.seed + k)
        r = run_layout(sc, tmp_path / f"escape{k}")
        assert r.outcomes == {1: "arrived"} and r.worst_visible_push_s <= PUSH_LIMIT_S, (k, r)
        halted = run_layout(sc.with_policy(apf_escape="none"), tmp_path / f"veto{k}")
        assert halted.outcomes[1] in ("halted_clear", "halted_touching"), (k, halted)
        assert halted.worst_visible_push_s <= PUSH_LIMIT_S
