"""Tests of the PSoC_GRP port (thesis §2.1, listing A.2.1), derived from the C.

Frames are built with protocol.py's encoders, answers read through ``on_read`` as the
TMote would. Geometry is in floor pixels of the firmware frame (X right, Y down,
degrees from +X towards +Y); the own disc centre sits at C1 = (800, 600) px.
"""

from __future__ import annotations

import ast
import math
import random
from pathlib import Path

import pytest

from rain_twin.core import units
from rain_twin.psoc import psoc_grp
from rain_twin.psoc.psoc_grp import (
    SCALING,
    SOGLIA_DIST_NULL,
    SOGLIA_THETA_EQ_PHI,
    SOGLIA_THETA_MAX,
    SOGLIA_ZERO,
    TOUCH_DISTANCE_PX,
    DistNull_MASK,
    PsocGrp,
    distance,
    normalize_vett,
    p_scal,
    p_vett,
    vett_orto_ccw,
    vett_orto_cw,
)
from rain_twin.apps.policy import mode_curvature
from rain_twin.core.protocol import I2C_START_BYTE, GrpFinalStatus, GrpStatus, MsgType, State

RC_PX = units.R_C_CM * SCALING
C1 = (800, 600)


# --- frame builders -------------------------------------------------------------------
def _pose_from_centre(cx: float, cy: float, theta_deg: float) -> tuple[float, float]:
    th = math.radians(theta_deg)
    return cx - RC_PX * math.sin(th), cy + RC_PX * math.cos(th)


def status(theta_deg: float, nbrs=(), centre=C1) -> bytes:
    """STATUS of a robot whose reserved disc is centred at ``centre`` px, heading theta."""
    x, y = _pose_from_centre(*centre, theta_deg)
    return GrpStatus(round(x), round(y), round(theta_deg) % 360, round(centre[0]), round(centre[1]),
                     tuple((round(a), round(b)) for a, b in nbrs)).encode()


def final_towards(bearing_deg: float, dist_px: float = 600.0, theta_deg: float | None = None,
                  centre=C1) -> bytes:
    """FINAL_STATUS whose disc centre lies ``dist_px`` from ``centre`` along ``bearing_deg``."""
    b = math.radians(bearing_deg)
    gcx, gcy = centre[0] + dist_px * math.cos(b), centre[1] + dist_px * math.sin(b)
    th = bearing_deg if theta_deg is None else theta_deg
    gx, gy = _pose_from_centre(gcx, gcy, th)
    return GrpFinalStatus(round(gx), round(gy), round(th) % 360, round(gcx), round(gcy)).encode()


def at(bearing_deg: float, dist_px: float, centre=C1) -> tuple[float, float]:
    b = math.radians(bearing_deg)
    return centre[0] + dist_px * math.cos(b), centre[1] + dist_px * math.sin(b)


def send(grp: PsocGrp, frame: bytes) -> int:
    grp.on_write(frame)
    return grp.on_read(1)[0]


# The three canonical set-ups (all with C1 = (800, 600)):
#  * goal ahead along 0 deg;
#  * a toucher on the -X side at 150 px: cone = {w_x >= 0}, max = +90 deg, min = -90 deg;
#    goal along 180 deg (behind the toucher, outside the cone): the head-on case.
LEFT_TOUCHER = at(180, 150)


def grp_in(state: State) -> PsocGrp:
    """A PSoC driven into ``state`` through the C's own transitions."""
    grp = PsocGrp()
    if state == State.HOLD:
        assert send(grp, final_towards(0)) == State.HOLD
    elif state == State.STRAIGHT:
        send(grp, final_towards(0))
        assert send(grp, status(0)) == State.STRAIGHT
    elif state in (State.ROLL, State.ROLL2):
        send(grp, final_towards(180))
        assert send(grp, status(90, [LEFT_TOUCHER])) == State.ROLL
        if state == State.ROLL2:
            assert send(grp, status(90)) == State.ROLL2     # contact lost: in cone, not at max
    else:
        raise AssertionError(state)
    return grp


# --- the module sees only bytes --------------------------------------------------------
def test_firmware_imports_only_protocol_units_and_stdlib():
    tree = ast.parse(Path(psoc_grp.__file__).read_text())
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            mods.update({f"{node.module}.{a.name}" for a in node.names}
                        if node.module in ("rain_twin", "rain_twin.core") else {node.module})
    assert mods <= {"__future__", "math", "dataclasses", "typing", "collections.abc", "rain_twin.core.units",
                    "rain_twin.core.protocol"}, mods


# --- vector helpers, as in the C ----------------------------------------------------------
def test_vector_helpers():
    assert p_vett((1, 0), (0, 1)) == 1 and p_vett((0, 1), (1, 0)) == -1
    assert p_scal((2, 3), (4, -1)) == 5
    assert vett_orto_ccw((3, 4)) == (-4, 3)
    assert vett_orto_cw((3, 4)) == (4, -3)
    assert vett_orto_ccw((0, 0)) == (0, 0)            # the empty-cone mark of the C
    assert normalize_vett((3, 4)) == pytest.approx((0.6, 0.8))
    assert normalize_vett((0, 0)) == (0, 0)           # the C would give NaN


def test_distance_sentinel_for_missing_neighbour():
    assert distance((100, 100), (0, 0)) == 65535
    assert distance((0, 0), (3, 4)) == 5


def test_constants_are_consistent():
    assert SOGLIA_ZERO == SOGLIA_THETA_MAX                        # EqMax => InCone
    assert TOUCH_DISTANCE_PX == pytest.approx(2 * (units.R_S_CM + units.R_C_CM) * units.PX_PER_CM)
    assert SOGLIA_DIST_NULL == pytest.approx(10.0 * units.PX_PER_CM)
    # one HOLD step at 10 Hz (v/R_C * 0.1 s = 0.2 rad) fits in the windows
    hold_step = units.CRUISE_SPEED_MPS / (units.R_C_CM / 100) * 0.1
    assert math.asin(SOGLIA_THETA_EQ_PHI) >= hold_step * 0.99
    assert 2 * math.asin(SOGLIA_THETA_MAX) > hold_step


# --- the I2C slave face ------------------------------------------------------------------
def test_first_read_is_zero_then_control():
    grp = PsocGrp()
    assert grp.on_read(1) == b"\x00"                 # main(): outBuffer[0] = 0x00
    assert grp.on_read(1) == bytes([State.HOLD])     # read cycle: outBuffer[0] = Control


@pytest.mark.parametrize("frame", [b"", b"\x00", b"\x7e\x01\x7e", bytes([0x7C]) + status(0)[1:],
                                   status(0)[1:]])
def test_frames_without_start_byte_are_rejected(frame):
    grp = grp_in(State.STRAIGHT)
    grp.on_write(frame)
    assert grp.rejected == 1 and grp.decisions == 1
    assert grp.on_read(1) == bytes([State.STRAIGHT])


@pytest.mark.parametrize("frame", [
    status(0)[:-1],                                  # no stop byte
    status(0)[:-1] + b"\x00",                        # wrong stop byte
    status(0, [LEFT_TOUCHER])[:-5] + b"\x7e",        # N = 1 but no pair
    final_towards(0)[:-2] + b"\x7e",                 # short FINAL_STATUS
    bytes([I2C_START_BYTE]),                         # start byte only
])
def test_malformed_frames_are_counted_and_ignored(frame):
    grp = grp_in(State.STRAIGHT)
    grp.on_write(frame)
    assert grp.malformed == 1 and grp.rejected == 0 and grp.decisions == 1
    assert grp.on_read(1) == bytes([State.STRAIGHT])


def test_unknown_type_answers_hold_once():
    grp = grp_in(State.STRAIGHT)
    grp.on_write(bytes([I2C_START_BYTE, 0x33, 0x7E]))
    assert grp.unknown == 1
    assert grp.on_read(1) == bytes([State.HOLD])          # default: outBuffer[0] = HOLD
    assert grp.control == State.STRAIGHT                   # Control itself untouched
    assert grp.on_read(1) == bytes([State.STRAIGHT])       # read cycle copies Control back


def test_read_past_the_buffer_is_undriven():
    grp = grp_in(State.HOLD)
    assert grp.on_read(3) == bytes([State.HOLD, 0xFF, 0xFF])


def test_random_bytes_never_raise():
    rnd = random.Random(1234)
    grp = PsocGrp()
    for k in range(3000):
        n = rnd.randrange(0, 40)
        frame = bytearray(rnd.randrange(256) for _ in range(n))
        if n and k % 2:
            frame[0] = I2C_START_BYTE
        if n > 1 and k % 4 == 1:
            frame[1] = rnd.choice([MsgType.STATUS, MsgType.FINAL_STATUS])
        grp.on_write(bytes(frame))
        assert len(grp.on_read(1)) == 1
    assert grp.rejected + grp.malformed + grp.unknown + grp.decisions > 0
    assert grp.rejected > 0 and grp.malformed > 0 and grp.unknown > 0


# --- FINAL_STATUS and GOAL_REACHED ----------------------------------------------------------
@pytest.mark.parametrize("state", [State.STRAIGHT, State.ROLL, State.ROLL2])
def test_final_status_resets_to_hold(state):
    grp = grp_in(state)
    assert send(grp, final_towards(45)) == State.HOLD
    assert grp.final_center == (round(C1[0] + 600 * math.cos(math.radians(45))),
                                round(C1[1] + 600 * math.sin(math.radians(45))))


def test_goal_reached_sticks_until_a_new_goal():
    grp = grp_in(State.STRAIGHT)
    # the robot 5 cm from its goal position: DistNull -> GOAL_REACHED on this very STATUS
    goal = GrpFinalStatus.decode(final_towards(0))
    near = GrpStatus(goal.sx - round(5 * SCALING), goal.sy, 0, goal.cx - round(5 * SCALING), goal.cy)
    assert send(grp, near.encode()) == State.GOAL_REACHED
    assert grp.guardie & DistNull_MASK
    decisions = grp.decisions
    # far away again, pointing at the goal: still GOAL_REACHED, algorithm not run
    assert send(grp, status(0)) == State.GOAL_REACHED
    assert grp.decisions == decisions
    # a new goal: HOLD, DistNull cleared, and the algorithm runs again
    assert send(grp, final_towards(0)) == State.HOLD
    assert not grp.guardie & DistNull_MASK
    assert send(grp, status(0)) == State.STRAIGHT
    assert grp.decisions == decisions + 1


def test_dist_null_threshold():
    goal = GrpFinalStatus.decode(final_towards(0))
    for d_cm, expected in ((9.5, State.GOAL_REACHED), (10.5, State.STRAIGHT)):
        grp = grp_in(State.STRAIGHT)
        frame = GrpStatus(goal.sx - round(d_cm * SCALING), goal.sy, 0,
                          goal.cx - round(d_cm * SCALING), goal.cy).encode()
        assert send(grp, frame) == expected, d_cm


def test_no_goal_yet_is_pixel_origin_and_never_reached():
    """Globals are zero in C: before FINAL_STATUS the goal is (0, 0), which Distance()
    reads as "no vehicle" (65535), so a robot at the origin is not at its goal."""
    grp = PsocGrp()
    assert send(grp, GrpStatus(0, 0, 0, 0, 10).encode()) != State.GOAL_REACHED
    assert grp.dist_to_goal == 65535


def test_heading_degrees_to_radians():
    grp = grp_in(State.HOLD)
    send(grp, status(359))
    assert grp.theta_v == pytest.approx((math.cos(math.radians(359)), math.sin(math.radians(359))))


# --- transitions, state by state (DecisionMaking's switch) ---------------------------------
# One STATUS to a PSoC driven into ``start``: the state it answers and the guards it computed.
@pytest.mark.parametrize("start, theta_deg, touchers, expected, guards", [
    # ThetaEqPhi: -0.25 < sin(theta - phi) < SOGLIA_THETA_EQ_PHI and cos > 0.25.
    # HOLD turns the heading towards decreasing angles, so it meets phi from above.
    *(pytest.param(State.HOLD, dtheta, [], expected, {},
                   id=f"hold_to_straight_when_heading_meets_phi_window_{dtheta:+d}")
      for dtheta, expected in ((0, State.STRAIGHT), (10, State.STRAIGHT), (13, State.HOLD),
                               (-14, State.STRAIGHT), (-15, State.HOLD), (180, State.HOLD))),
    pytest.param(State.STRAIGHT, 0, [at(0, 150)], State.HOLD, {"theta_in_cone": False},
                 id="straight_to_hold_when_toucher_ahead"),
    pytest.param(State.STRAIGHT, 20, [], State.HOLD, {"theta_in_cone": True, "theta_eq_phi": False},
                 id="straight_to_hold_when_heading_leaves_phi"),
    pytest.param(State.ROLL, 95, [LEFT_TOUCHER], State.ROLL, {}, id="roll_stays_roll_along_max"),
    pytest.param(State.ROLL, 60, [LEFT_TOUCHER], State.ROLL2, {},          # inside, not at max
                 id="roll_to_roll2_when_heading_inside"),
    pytest.param(State.ROLL, 90, [], State.ROLL2, {},                      # no toucher: full cone
                 id="roll_to_roll2_when_contact_is_lost"),
    # Bug (a): the C's third term ``Guardie & DistNull_MASK == DistNull_MASK`` is
    # ``Guardie & 1``, i.e. ThetaInCone with the twin's masks, which would send ROLL2 to
    # HOLD on every STATUS. The intent (DistNull) keeps ROLL2 here.
    pytest.param(State.ROLL2, 120, [], State.ROLL2, {"theta_in_cone": True, "dist_null": False},
                 id="roll2_stays_while_in_cone_and_off_phi"),
    pytest.param(State.ROLL2, 120, [LEFT_TOUCHER], State.HOLD, {}, id="roll2_to_hold_when_toucher_is_regained_ahead"),
    pytest.param(State.ROLL2, 175, [], State.HOLD, {}, id="roll2_to_hold_when_heading_meets_phi"),
])
def test_transition(start, theta_deg, touchers, expected, guards):
    grp = grp_in(start)
    assert send(grp, status(theta_deg, touchers)) == expected
    for guard, value in guards.items():
        assert bool(getattr(grp.last_guards, guard)) is value, guard


def test_hold_to_roll_at_cone_max_when_phi_is_blocked():
    grp = grp_in(State.HOLD)
    send(grp, final_towards(180))
    assert send(grp, status(90, [LEFT_TOUCHER])) == State.ROLL
    g = grp.last_guards
    assert g.num_touchers == 1 and g.theta_eq_max and g.theta_in_cone and not g.theta_eq_phi
    assert normalize_vett(g.max_theta) == pytest.approx((0, 1))
    assert normalize_vett(g.min_theta) == pytest.approx((0, -1))


def test_hold_stays_hold_off_max_and_off_phi():
    grp = grp_in(State.HOLD)
    send(grp, final_towards(180))
    assert send(grp, status(60, [LEFT_TOUCHER])) == State.HOLD       # 30 deg inside the cone
    assert send(grp, status(120, [LEFT_TOUCHER])) == State.HOLD      # pointing into the toucher


def test_hold_prefers_straight_over_roll():
    """At max with phi along max, the C's first branch (STRAIGHT) wins."""
    grp = PsocGrp()
    send(grp, final_towards(90))
    assert send(grp, status(90, [LEFT_TOUCHER])) == State.STRAIGHT


def test_straight_stays_with_free_or_receding_neighbourhood():
    grp = grp_in(State.STRAIGHT)
    assert send(grp, status(0)) == State.STRAIGHT
    assert send(grp, status(0, [LEFT_TOUCHER])) == State.STRAIGHT           # toucher behind
    assert send(grp, status(0, [at(0, TOUCH_DISTANCE_PX + 3)])) == State.STRAIGHT  # not touching


def test_roll_to_straight_when_heading_meets_phi():
    grp = PsocGrp()
    send(grp, final_towards(160))
    assert send(grp, status(90, [LEFT_TOUCHER])) == State.ROLL
    assert send(grp, status(155)) == State.STRAIGHT                  # toucher gone, theta ~ phi


def test_roll_to_straight_when_heading_leaves_cone_as_the_c_does():
    """The C leaves ROLL for STRAIGHT when theta is out of the cone; the
    next STATUS then takes STRAIGHT to HOLD. Kept as printed (see docs/design/firmware.md, PSoC_GRP)."""
    grp = grp_in(State.ROLL)
    assert send(grp, status(120, [LEFT_TOUCHER])) == State.STRAIGHT
    assert send(grp, status(120, [LEFT_TOUCHER])) == State.HOLD


# --- the cone ----------------------------------------------------------------------------------
def test_compute_cono_a2_quarter_plane():
    """Touchers on -X and on -Y: cone = {w_x >= 0, w_y >= 0}; ComputeConoA2 gives
    Min = VettOrtoCW(v1) (+X), Max = VettOrtoCCW(v0) (+Y)."""
    nbrs = [at(180, 150), at(270, 150)]
    cases = {45: True, -10: False, 100: False, 90: True, 0: False, 95: True}
    for theta, inside in cases.items():
        grp = grp_in(State.HOLD)
        send(grp, status(theta, nbrs))
        g = grp.last_guards
        assert g.num_touchers == 2
        assert normalize_vett(g.max_theta) == pytest.approx((0, 1))
        assert normalize_vett(g.min_theta) == pytest.approx((1, 0))
        assert g.theta_in_cone == inside, theta
    # 95 deg is 5 deg past max: in the cone only through the twin's max-side tolerance
    # (deviation), consistent with ThetaEqMax there
    assert grp.last_guards.theta_eq_max


def test_cone_sentinel_collision_is_fixed():
    """A toucher at offset (-1, +1) px gives MaxTheta = (1, 1), which the C reads as
    "no toucher, whole circle". The twin counts the toucher."""
    grp = grp_in(State.HOLD)
    send(grp, status(135, [(C1[0] - 1, C1[1] + 1)]))
    g = grp.last_guards
    assert g.num_touchers == 1 and g.max_theta == (1, 1)
    assert not g.theta_in_cone


def test_coincident_toucher_gives_empty_cone():
    grp = grp_in(State.HOLD)
    for theta in range(0, 360, 30):
        send(grp, status(theta, [C1]))
        assert not grp.last_guards.theta_in_cone
        assert grp.control == State.HOLD


def test_neighbour_at_origin_means_none():
    centre = (100, 100)               # 141 px from (0, 0): would touch
    grp = PsocGrp()
    send(grp, final_towards(0, centre=centre))
    assert send(grp, status(0, [(0, 0)], centre=centre)) == State.STRAIGHT
    assert grp.last_guards.num_touchers == 0


def test_second_neighbour_used_when_more_than_two_are_sent():
    """The C reads C3 only when N == 2; the twin reads the first two whenever N >= 2."""
    far = at(90, 400)
    grp = grp_in(State.STRAIGHT)
    assert send(grp, status(0, [far, at(0, 150), far])) == State.HOLD
    assert grp.last_guards.num_touchers == 1 and grp.toucher_id == psoc_grp.TERZO


def test_phi_in_cone_is_computed_in_roll_too():
    """Bug (b): the C forces pMin = PVett(Phi, Phi) = 0 in ROLL, so PhiInCone is false
    there; the twin evaluates it as in every other state."""
    grp = PsocGrp()
    send(grp, final_towards(30))                   # phi = 30 deg, inside the cone {w_x >= 0}
    assert send(grp, status(90, [LEFT_TOUCHER])) == State.ROLL   # the C rolls: not ThetaEqPhi
    assert send(grp, status(95, [LEFT_TOUCHER])) == State.ROLL
    assert grp.last_guards.phi_in_cone


# --- the firmware in a kinematic loop --------------------------------------------------------
def _fw_loop(starts_cm, goals_cm, period_s=0.1, t_max=40.0, substeps=10, v_cms=30.0):
    """Two PSoC_GRP in the firmware frame (cm): each period a STATUS built from the true
    poses (pixels, integer degrees), the answered mode's curvature for one period
    (GOAL_REACHED stops). Neighbours sent: the other robot if its disc centre is closer
    than the PSoC's touching distance plus 20 cm."""
    rc, rs = units.R_C_CM, units.R_S_CM
    px = units.PX_PER_CM

    def disc(x, y, th):
        return units.reserved_disc_centre(x, y, th, rc)

    grps = [PsocGrp() for _ in starts_cm]
    poses = [list(s) for s in starts_cm]
    for grp, (gx, gy, gth) in zip(grps, goals_cm):
        cx, cy = disc(gx, gy, gth)
        send(grp, GrpFinalStatus(round(gx * px), round(gy * px), round(math.degrees(gth)) % 360,
                                 round(cx * px), round(cy * px)).encode())
    d_disc, d_robot = math.inf, math.inf
    arrival = [None] * len(grps)
    for k in range(int(t_max / period_s)):
        centres = [disc(*p) for p in poses]
        modes = []
        for i, grp in enumerate(grps):
            x, y, th = poses[i]
            nbrs = [(round(c[0] * px), round(c[1] * px)) for j, c in enumerate(centres)
                    if j != i and math.dist(c, centres[i]) * px < TOUCH_DISTANCE_PX + 20 * px]
            frame = GrpStatus(round(x * px), round(y * px), round(math.degrees(th)) % 360,
                              round(centres[i][0] * px), round(centres[i][1] * px), tuple(nbrs))
            modes.append(send(grp, frame.encode()))
            if modes[-1] == State.GOAL_REACHED and arrival[i] is None:
                arrival[i] = k * period_s
        if all(a is not None for a in arrival):
            break
        h = period_s / substeps
        for _ in range(substeps):
            for i, mode in enumerate(modes):
                kappa = mode_curvature(mode, rc, rs)
                if kappa is None:
                    continue
                x, y, th = poses[i]
                if kappa == 0:
                    poses[i] = [x + v_cms * h * math.cos(th), y + v_cms * h * math.sin(th), th]
                else:
                    th2 = th + v_cms * kappa * h
                    poses[i] = [x + (math.sin(th2) - math.sin(th)) / kappa,
                                y - (math.cos(th2) - math.cos(th)) / kappa, th2]
            cs = [disc(*p) for p in poses]
            d_disc = min(d_disc, math.dist(cs[0], cs[1]))
            d_robot = min(d_robot, math.dist(poses[0][:2], poses[1][:2]))
    return arrival, d_disc, d_robot


@pytest.mark.parametrize("offset_cm", [0, 10, -10, 20, -20])
def test_two_psoc_grp_head_on_resolve(offset_cm):
    """Head-on at the thesis's ~10 Hz localisation: both reach GOAL_REACHED.

    Tolerance: the PSoC sees contact only at the first STATUS after it, by when the two
    discs have closed by up to 2 v T (6 cm at 10 Hz) plus pixel rounding; reserved discs
    may overlap by at most that, and so may the robots' safety discs (each robot sits R_C
    inside its reserved disc). The faithful C does use most of it (docs/design/firmware.md, PSoC_GRP)."""
    period = 0.1
    starts = [(20.0, 70.0, 0.0), (180.0, 70.0 + offset_cm, math.pi)]
    goals = [(180.0, 70.0, 0.0), (20.0, 70.0 + offset_cm, math.pi)]
    arrival, d_disc, d_robot = _fw_loop(starts, goals, period_s=period)
    assert all(a is not None and a < 20.0 for a in arrival), arrival
    tol = 2 * 30.0 * period + 2 / units.PX_PER_CM
    assert d_disc >= 2 * (units.R_C_CM + units.R_S_CM) - tol, d_disc
    assert d_robot >= 2 * units.R_S_CM - tol, d_robot
